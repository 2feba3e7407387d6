"""Throughput of ``shbake.bake_many`` for jobs = 1 .. CPUs and the default, 1K and 4K maps.

Run: ``python benchmarks/bench_batch.py [--rounds 3] [--copies-1k 100]
[--copies-4k 12] [--small 10] [--order 3] [--map-size 64x32] [--dask]
[--hog 1] [-v]`` (a count of 0 leaves that batch out; ``--hog N`` keeps N
CPUs busy with other processes every other round; ``-v`` prints every run).

Batches (each of copies of one map, hard links where possible):

* ``1K``: ``../shared/data/hdri/courtyard.exr`` (relative to the repository
  root; resampled to 1024×512 if it has another size), else a generated map;
* ``4K``: the same map resampled to 4096×2048, with 2 % multiplicative noise
  so that ZIP compresses it like a photograph rather than a smooth upscale
  (float, ZIP, ~95 MB, the size of a 4K HDRI download);
* ``1K small``: a few 1K maps, where starting a pool costs more than it saves.

Each measurement is a fresh Python process (as ``shbake batch`` is) that
imports shbake (not timed), then times ``bake_many`` from the call to the
return twice, into two new folders: the **first call** pays what a
``shbake batch`` run pays (starting the forkserver and the workers,
importing the pipeline, OpenEXR's first decode), the **second call** only
the workers' start (the forkserver is running) and shows the steady rate.
Hashing, reading, projecting, the ringing report and writing are included.

The runs are interleaved: every round measures every batch with every
``jobs`` (1 .. CPUs, then ``default`` = no ``jobs``), the order rotating from
round to round, so that a load from other processes falls on all of them.
Each run also measures the CPU other processes used meanwhile (the busy time
of this process's CPUs in ``/proc/stat`` less the CPU time of the run's
process tree, workers and forkserver included), and
the runs are tabled twice: **quiet** (others below 0.3 CPU) and **loaded**.
Each table gives the median maps/s and the ratio to the best of
jobs = 1 .. CPUs of the same batch in the same table (the criterion for the
default: at least 0.95), and how the default ran (``BatchResult.mode``).
``pool start`` is the time to start a pool of CPUs workers and run a no-op
on each, in a fresh process (forkserver included).  Every run's coeffs.json
must be byte-identical to the ``jobs=1`` run's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "hdri", "courtyard.exr")
sys.path.insert(0, ROOT)


def cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def make_maps(folder: str) -> tuple[str, str, str]:
    """Write the 1K and 4K maps into ``folder``; return their paths and where they came from."""
    import numpy as np

    from shbake.io.images import read_image, write_image
    from shbake.preview import resample_latlong

    p1, p4 = os.path.join(folder, "map1k.exr"), os.path.join(folder, "map4k.exr")
    if os.path.exists(SHARED):
        img = read_image(SHARED)
        a = img.pixels(np.float64)
        origin = f"{os.path.relpath(SHARED, ROOT)} ({img.width}×{img.height} {img.pixel_type})"
        if (img.width, img.height) == (1024, 512):
            shutil.copy(SHARED, p1)
        else:
            a = resample_latlong(a, 1024, 512)
            write_image(p1, a.astype(np.float32), envmap="latlong")
    else:
        rng = np.random.default_rng(1)
        y = np.linspace(1, 0, 512)[:, None, None]
        a = 0.2 + y * np.array([0.5, 0.7, 1.0]) + 0.05 * rng.random((512, 1024, 3))
        write_image(p1, a.astype(np.float32), envmap="latlong")
        origin = "generated (sky gradient + noise, float)"
    big = resample_latlong(a, 4096, 2048)
    big *= 1.0 + 0.02 * np.random.default_rng(2).standard_normal(big.shape)
    write_image(p4, big.astype(np.float32), envmap="latlong")
    return p1, p4, origin


def copies(src: str, folder: str, n: int) -> list[str]:
    os.makedirs(folder)
    paths = []
    for i in range(n):
        p = os.path.join(folder, f"map{i:03d}.exr")
        try:
            os.link(src, p)
        except OSError:
            shutil.copy(src, p)
        paths.append(p)
    return paths


# --------------------------------------------------------------------------- children


def child_batch(spec: dict) -> dict:
    """In a fresh process: two timed bake_many calls; the seconds, mode and folders.
    (The process exits right after, as ``shbake batch`` does: no traceback on stderr.)"""
    import shbake

    kw = dict(spec["options"], log=False)
    if spec["jobs"] == "dask":
        from distributed import LocalCluster

        cluster = LocalCluster(
            n_workers=spec["cpus"], threads_per_worker=1, processes=True, dashboard_address=None
        )
        kw["scheduler"] = cluster.scheduler_address
    elif spec["jobs"] != "default":
        kw["jobs"] = int(spec["jobs"])
    out = {"seconds": [], "modes": []}
    try:
        for k in range(2):
            folder = f"{spec['out']}-{k}"
            t = time.perf_counter()
            res = shbake.bake_many(spec["paths"], folder, **kw)
            out["seconds"].append(time.perf_counter() - t)
            assert res.exit_code == 0 and res.counts["ok"] == len(spec["paths"]), res.summary()
            out["modes"].append(res.mode)
    finally:
        if spec["jobs"] == "dask":
            cluster.close()
    return out


def child_pool_start(workers: int) -> dict:
    """In a fresh process: start a pool of ``workers`` as the batch does, a no-op on each."""
    from concurrent.futures import ProcessPoolExecutor

    from shbake.batch import runner

    t = time.perf_counter()
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=runner._pool_context(),
        initializer=runner._worker_init,
        initargs=(runner._decode_threads(workers),),
    )
    pids = set(pool.map(_pid, range(4 * workers)))
    dt = time.perf_counter() - t
    pool.shutdown()
    return {"seconds": [dt], "workers": len(pids)}


def _pid(_):
    time.sleep(0.05)  # long enough that every worker gets one
    return os.getpid()


def in_child(kind: str, spec) -> dict:
    """Run a child; its answer plus ``others``: the CPUs other processes used meanwhile
    (busy time of our CPUs less the child's own CPU time, over the wall time)."""
    b0, t0 = busy_seconds(), time.monotonic()
    r = subprocess.run(
        [sys.executable, os.path.abspath(__file__), "--child", kind, json.dumps(spec)],
        capture_output=True,
        text=True,
    )
    b1, t1 = busy_seconds(), time.monotonic()
    if r.returncode != 0 or "Traceback" in r.stderr:  # (a worker dying as the batch ends)
        raise SystemExit(f"benchmark child failed:\n{r.stderr}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["others"] = max(0.0, ((b1 - b0) - out.pop("cpu")) / (t1 - t0))
    return out


# --------------------------------------------------------------------------- driver


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--copies-1k", type=int, default=100)
    ap.add_argument("--copies-4k", type=int, default=12)
    ap.add_argument("--small", type=int, default=10, help="maps in the small 1K batch")
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--map-size", default=None, help="e.g. 64x32 (default: no irradiance map)")
    ap.add_argument("--dask", action="store_true", help="also a Dask LocalCluster of CPUs workers")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every round's seconds")
    ap.add_argument(
        "--hog",
        type=int,
        default=0,
        help="every other round, keep N CPUs busy with other processes (a loaded machine)",
    )
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind, spec = args.child[0], json.loads(args.child[1])
        out = child_batch(spec) if kind == "batch" else child_pool_start(spec)
        print(json.dumps({**out, "cpu": tree_cpu_seconds()}))
        return

    n_cpu = cpus()
    tmp = tempfile.mkdtemp(prefix="shbake-bench-batch-")
    try:
        t = time.perf_counter()
        p1, p4, origin = make_maps(tmp)
        made = time.perf_counter() - t
        batches = [
            ("1K", p1, args.copies_1k),
            ("4K", p4, args.copies_4k),
            ("1K small", p1, args.small),
        ]
        batches = [b for b in batches if b[2] > 0]
        paths = {name: copies(src, os.path.join(tmp, name.replace(" ", "_")), n)
                 for name, src, n in batches}  # fmt: skip
        configs = [str(j) for j in range(1, n_cpu + 1)] + ["default"]
        if args.dask:
            configs.append("dask")
        opts = {"order": args.order, "map_size": args.map_size}
        size4 = os.path.getsize(p4) / 1e6
        print(
            f"map: {origin}; 4K: resampled + 2 % noise, {size4:.0f} MB (made in {made:.1f} s); "
            f"order {args.order}, irradiance map {args.map_size or 'none'}; "
            f"CPUs {n_cpu}; {args.rounds} rounds, interleaved",
            flush=True,
        )
        runs = []  # {"batch", "jobs", "seconds": [1st, 2nd], "mode", "others"}
        starts = []
        for r in range(args.rounds):
            hogs = start_hogs(args.hog if r % 2 else 0)
            if not hogs:
                starts += in_child("pool", n_cpu)["seconds"]
            order = [(b, c) for b, _, _ in batches for c in configs]
            k = (r // 2 if args.hog else r) % len(configs)
            for b, c in order[k:] + order[:k]:
                out = os.path.join(tmp, f"out{len(runs)}")
                spec = {"paths": paths[b], "out": out, "jobs": c, "cpus": n_cpu, "options": opts}
                res = in_child("batch", spec)
                runs.append({"batch": b, "jobs": c, **res})
                if r == 0:  # (round 0 runs jobs=1 first for each batch)
                    ref = os.path.join(tmp, f"ref-{b}")
                    if c == "1":
                        shutil.copytree(f"{out}-0", ref)
                    check_same(ref, f"{out}-0", f"{b} jobs={c}")
                for i in range(2):
                    shutil.rmtree(f"{out}-{i}", ignore_errors=True)
            for h in hogs:
                h.kill()
                h.wait()
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)

        if args.verbose:
            for x in runs:
                secs = " ".join(f"{t:7.3f}" for t in x["seconds"])
                print(f"{x['batch']:9s} {x['jobs']:>8s} {secs}  others {x['others']:4.2f} CPU"
                      f"  {x['modes'][0] if x['jobs'] == 'default' else ''}")  # fmt: skip
        load = " ".join(f"{v:.1f}" for v in os.getloadavg())
        print(f"\nload average at the end (1, 5, 15 min): {load}")
        print(f"pool start (CPUs workers, cold, median): {statistics.median(starts):.2f} s")
        quiet = [x for x in runs if x["others"] < QUIET]
        loaded = [x for x in runs if x["others"] >= QUIET]
        for title, sel in (
            (f"quiet runs (other processes < {QUIET} CPU)", quiet),
            (f"loaded runs (other processes >= {QUIET} CPU)", loaded),
        ):
            table(title, sel, batches, configs, n_cpu)
        print("\ncoeffs.json byte-identical to the jobs=1 run's in every run: yes")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: A run is "quiet" when other processes used less CPU than this meanwhile (on average).
QUIET = 0.3


def busy_seconds() -> float:
    """CPU time used so far on the CPUs this process may run on (Linux), else nan."""
    try:
        mine = os.sched_getaffinity(0)
        with open("/proc/stat", encoding="ascii") as f:
            lines = f.readlines()
    except (AttributeError, OSError):
        return float("nan")
    busy = 0
    for line in lines:
        name, *vals = line.split()
        if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in mine:
            v = [int(x) for x in vals[:8]]
            busy += sum(v) - v[3] - v[4]  # all but idle and iowait
    return busy / os.sysconf("SC_CLK_TCK")


def tree_cpu_seconds() -> float:
    """CPU time of this process and all its descendants so far: its own, its reaped
    children's, and that of the living ones (a forkserver counts the workers it reaped)."""
    import resource

    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    parents, cpu = {}, {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat", encoding="ascii") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(pid)] = int(fields[1])
        cpu[int(pid)] = sum(int(v) for v in fields[11:15])  # utime stime cutime cstime
    mine, grew = {os.getpid()}, True
    while grew:
        new = {p for p, pp in parents.items() if pp in mine and p not in mine}
        mine |= new
        grew = bool(new)
    tick = os.sysconf("SC_CLK_TCK")
    return total + sum(cpu[p] for p in mine if p != os.getpid()) / tick


def table(title, runs, batches, configs, n_cpu) -> None:
    """Median maps/s per batch and jobs over ``runs``; ratio to the best of jobs=1..CPUs."""
    print(f"\n{title}: {len(runs)} runs")
    print(
        f"{'batch':13s} {'jobs':>8s} {'runs':>4s} | {'1st call':>8s} {'maps/s':>7s} {'ratio':>6s}"
        f" | {'2nd call':>8s} {'maps/s':>7s} {'ratio':>6s} | how the default ran (1st call)"
    )
    for b, _, n in batches:
        sel = {c: [x for x in runs if x["batch"] == b and x["jobs"] == c] for c in configs}
        if not all(sel[c] for c in configs):
            print(f"{b + f' ×{n}':13s} (not every jobs value has a run here)")
            continue
        med = {c: [statistics.median(x["seconds"][i] for x in sel[c]) for i in range(2)]
               for c in configs}  # fmt: skip
        best = [max(n / med[c][i] for c in configs[:n_cpu]) for i in range(2)]
        for c in configs:
            (s1, s2), (r1, r2) = med[c], (n / med[c][0], n / med[c][1])
            note = pool_note([x["modes"][0] for x in sel[c]]) if c == "default" else ""
            print(
                f"{b + f' ×{n}':13s} {c:>8s} {len(sel[c]):4d} | {s1:7.3f}s {r1:7.2f} "
                f"{r1 / best[0]:6.2f} | {s2:7.3f}s {r2:7.2f} {r2 / best[1]:6.2f} | {note}"
            )


def pool_note(modes: list[str]) -> str:
    """How the default ran: ``workers joined in 2/3 (from job 5, 7); else: <why not>``."""
    joined = [m for m in modes if "joined by" in m]
    here = sorted({m.split("no pool: ", 1)[-1].rstrip(")") for m in modes if "joined by" not in m})
    text = f"workers joined in {len(joined)}/{len(modes)}"
    if joined:
        text += " (from job " + ", ".join(m.rsplit(" ", 1)[-1] for m in joined) + ")"
    return text + ("; else: " + "; ".join(here) if here else "")


def start_hogs(n: int) -> list:
    """``n`` processes that keep a CPU busy each (another user's work)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def check_same(ref: str, other: str, label: str) -> None:
    for name in sorted(os.listdir(ref)):
        if name.endswith(".coeffs.json"):
            with open(os.path.join(ref, name), "rb") as a:
                with open(os.path.join(other, name), "rb") as b:
                    assert a.read() == b.read(), f"{name} differs in {label}"


if __name__ == "__main__":  # the process pool and Dask import this file in their workers
    main()
