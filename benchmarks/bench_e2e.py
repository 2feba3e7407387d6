"""End to end: ``shbake project MAP --order 3 -o c.json`` against a bare decode process.

Run from the repository root::

    python benchmarks/bench_e2e.py                       # 1K (shared HDRIs), 2K, 4K, 8K
    python benchmarks/bench_e2e.py --sizes 1K,2K --runs 9
    python benchmarks/bench_e2e.py --modes default       # no busy mode
    python benchmarks/bench_e2e.py --importtime          # what shbake imports beyond the decode
    python benchmarks/bench_e2e.py --baseline /tmp/old   # also another checkout, interleaved

Both commands run as fresh processes, interleaved (bare, shbake, bare, ...;
the order alternates every round) so that both see the same machine, with
the bytecode caches written (``PYTHONDONTWRITEBYTECODE`` is dropped from the
children's environment and one warm-up run of each writes them):

* **bare**: ``python -c "import OpenEXR; OpenEXR.File(MAP, separate_channels=True)"``,
  the decode and nothing else (the bindings' default: no decode threads);
* **bare, threaded**: the same with OpenEXR's thread pool at one thread per
  core, as shbake decodes (printed for context, not a target);
* **shbake**: ``python -m shbake project MAP --order 3 -o OUT`` with its
  summary line (stderr) captured;
* **baseline** (with ``--baseline DIR``): the same command run from another
  checkout (``DIR`` first on ``PYTHONPATH``, e.g. ``git archive HEAD | tar -x
  -C DIR``), in the same rounds, for a before/after that saw the same load.

Printed: the median wall time (ms) of each over ``--runs`` rounds and the
ratio of the medians, per map and load mode; ``default`` is the machine as
it is, ``busy`` adds one competing process spinning numpy work (single-
threaded BLAS and memory-bound passes).  Targets (issue 15): ≤ 1.1× the bare
decode at 1K, ≤ 1.05× at 2K–8K.

Maps: the shared HDRIs (``/work/shared/data/hdri``, 1024×512 float DWAB) at
1K; 2K, 4K and 8K are made once from ``sunset.exr`` by bilinear resampling
(cell-centred, longitude wrapping) and written with the source's compression
to ``$TMPDIR/shbake-e2e``.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from load import busy  # benchmarks/load.py: the competing busy processes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HDRI = os.environ.get("SHBAKE_HDRI", "/work/shared/data/hdri")
CACHE = os.path.join(tempfile.gettempdir(), "shbake-e2e")
SIZES = {"1K": 1024, "2K": 2048, "4K": 4096, "8K": 8192}
TARGETS = {"1K": 1.10, "2K": 1.05, "4K": 1.05, "8K": 1.05}

#: What the competing process spins (as bench_projection's busy mode, one process).


def _resample_axis(a: np.ndarray, n: int, axis: int, wrap: bool) -> np.ndarray:
    """Linear interpolation of ``a`` to ``n`` cell-centred samples along ``axis``."""
    m = a.shape[axis]
    x = (np.arange(n) + 0.5) * (m / n) - 0.5
    i0 = np.floor(x).astype(np.int64)
    f = (x - i0).astype(np.float32)
    i1 = i0 + 1
    if wrap:
        i0, i1 = i0 % m, i1 % m
    else:
        i0, i1 = np.clip(i0, 0, m - 1), np.clip(i1, 0, m - 1)
    shape = [1] * a.ndim
    shape[axis] = n
    f = f.reshape(shape)
    return np.take(a, i0, axis=axis) * (1 - f) + np.take(a, i1, axis=axis) * f


def make_map(width: int) -> str:
    """``sunset.exr`` resampled to ``width × width/2`` (written once), same compression."""
    import OpenEXR

    src = os.path.join(HDRI, "sunset.exr")
    if width == 1024:
        return src
    os.makedirs(CACHE, exist_ok=True)
    path = os.path.join(CACHE, f"sunset_{width}.exr")
    if os.path.exists(path):
        return path
    f = OpenEXR.File(src, separate_channels=True)
    head = f.header()
    chans = {}
    for name, ch in f.channels().items():
        p = np.asarray(ch.pixels, dtype=np.float32)
        p = _resample_axis(p, width // 2, 0, wrap=False)
        chans[name] = np.ascontiguousarray(_resample_axis(p, width, 1, wrap=True))
    header = {
        "compression": head["compression"],
        "type": OpenEXR.scanlineimage,
        "envmap": OpenEXR.ENVMAP_LATLONG,
    }
    if "dwaCompressionLevel" in head:
        header["dwaCompressionLevel"] = head["dwaCompressionLevel"]
    tmp = path + ".tmp.exr"
    OpenEXR.File(header, chans).write(tmp)
    os.replace(tmp, path)
    return path


def maps(sizes: list[str]) -> list[tuple[str, str]]:
    out = []
    for s in sizes:
        if s == "1K":
            hdris = sorted(glob.glob(os.path.join(HDRI, "*.exr")))
            out += [("1K " + os.path.basename(p)[:-4], p) for p in hdris]
        else:
            out.append((f"{s} sunset", make_map(SIZES[s])))
    return out


def commands(path: str, out: str, order: int, baseline: str | None = None) -> dict[str, list]:
    py = sys.executable
    decode = f"import OpenEXR; OpenEXR.File({path!r}, separate_channels=True)"
    threaded = (
        "import os, OpenEXR; OpenEXR.set_global_thread_count(len(os.sched_getaffinity(0))); "
        + decode.split("; ", 1)[1]
    )
    project = [py, "-m", "shbake", "project", path, "--order", str(order), "-o", out]
    cmds = {"bare": [py, "-c", decode], "bare thr": [py, "-c", threaded], "shbake": project}
    if baseline:
        cmds["baseline"] = (project, baseline)  # (command, checkout it runs from)
    return cmds


def child_env(root: str | None = None) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # caches are written, as after an install
    if root:
        env["PYTHONPATH"] = os.pathsep.join([root] + env.get("PYTHONPATH", "").split(os.pathsep))
    return env


def run(cmd, env: dict) -> float:
    root = ROOT
    if isinstance(cmd, tuple):  # (command, checkout)
        cmd, root = cmd
        env = child_env(root)
    t = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, cwd=root)
    dt = time.perf_counter() - t
    if res.returncode != 0:
        err = res.stderr.decode()[-2000:]
        raise SystemExit(f"failed ({res.returncode}): {' '.join(cmd)}\n{err}")
    return dt


def measure(items, runs: int, order: int, mode: str, baseline: str | None = None) -> None:
    env = child_env()
    out = os.path.join(CACHE, "c.json")
    os.makedirs(CACHE, exist_ok=True)
    cmds = {label: commands(path, out, order, baseline) for label, path in items}
    for c in cmds.values():  # warm-up: bytecode caches, page cache
        for cmd in c.values():
            run(cmd, env)
    times = {label: {k: [] for k in c} for label, c in cmds.items()}
    for i in range(runs):
        for label, c in cmds.items():
            names = list(c) if i % 2 == 0 else list(reversed(list(c)))
            for k in names:
                times[label][k].append(run(c[k], env))
    print()
    print(f"mode {mode}: median of {runs} interleaved fresh processes (ms), `--order {order}`")
    base = f" {'baseline':>8} {'÷ bare':>7}" if baseline else ""
    print(
        f"{'map':>16} {'bare':>7} {'bare thr':>8} {'shbake':>7} "
        f"{'÷ bare':>7} {'÷ thr':>6} {'target':>6}  (min ratio)" + base
    )
    for label, t in times.items():
        med = {k: statistics.median(v) for k, v in t.items()}
        ratio = med["shbake"] / med["bare"]
        best = min(t["shbake"]) / min(t["bare"])
        target = TARGETS[label.split()[0]]
        flag = "ok" if ratio <= target else "MISSED"
        line = (
            f"{label:>16} {med['bare'] * 1e3:7.1f} {med['bare thr'] * 1e3:8.1f} "
            f"{med['shbake'] * 1e3:7.1f} {ratio:7.3f} {med['shbake'] / med['bare thr']:6.3f} "
            f"{target:6.2f}  ({best:.3f}) {flag:>6}"
        )
        if baseline:
            line += f" {med['baseline'] * 1e3:8.1f} {med['baseline'] / med['bare']:7.3f}"
        print(line)


def _import_times(path: str) -> dict[str, int]:
    times = {}
    with open(path) as f:
        for line in f:
            if not line.startswith("import time:") or "self [us]" in line:
                continue
            self_us, _, name = line.split(":", 1)[1].split("|")
            times[name.strip()] = int(self_us)
    return times


def import_report(path: str, order: int, runs: int = 5, top: int = 30) -> None:
    """Modules ``shbake project`` imports that the bare decode does not (min self time)."""
    env = child_env()
    cmds = commands(path, os.path.join(CACHE, "c.json"), order)
    mins = {}
    for key in ("bare", "shbake"):
        found: dict[str, int] = {}
        for _ in range(runs):
            with tempfile.NamedTemporaryFile("w+", suffix=".txt") as log:
                cmd = [cmds[key][0], "-X", "importtime"] + cmds[key][1:]
                subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log, cwd=ROOT)
                log.seek(0)
                for name, us in _import_times(log.name).items():
                    found[name] = min(us, found.get(name, us))
        mins[key] = found
    extra = {k: v for k, v in mins["shbake"].items() if k not in mins["bare"]}
    total = sum(extra.values())
    print()
    print(
        f"imports of `shbake project` not in the bare decode: {len(extra)} modules, "
        f"{total / 1e3:.1f} ms (min self time of {runs} runs; the bare decode imports "
        f"{sum(mins['bare'].values()) / 1e3:.1f} ms)"
    )
    for name, us in sorted(extra.items(), key=lambda kv: -kv[1])[:top]:
        print(f"  {us / 1e3:6.2f} ms  {name}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1K,2K,4K,8K", help="comma-separated, of 1K,2K,4K,8K")
    ap.add_argument("--runs", type=int, default=7, help="interleaved rounds (≥ 5)")
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--modes", default="default,busy", help="default and/or busy")
    ap.add_argument("--importtime", action="store_true", help="also list the extra imports")
    ap.add_argument("--baseline", help="also time `shbake project` of the checkout at this path")
    args = ap.parse_args()
    items = maps([s.strip() for s in args.sizes.split(",") if s.strip()])
    print(f"python {sys.version.split()[0]}, {len(os.sched_getaffinity(0))} cores, maps:")
    for label, path in items:
        print(f"  {label}: {path} ({os.path.getsize(path) / 2**20:.1f} MiB)")
    for mode in [m for m in args.modes.split(",") if m]:
        with busy(1) if mode == "busy" else contextlib.nullcontext():
            measure(items, max(1, args.runs), args.order, mode, args.baseline)
    if args.importtime:
        import_report(items[0][1], args.order)


if __name__ == "__main__":
    main()
