"""``--lights auto`` and the ringing advice, end to end: fresh ``shbake project`` processes.

Run from the repository root::

    python benchmarks/bench_lights.py                    # default threads, then busy
    python benchmarks/bench_lights.py --runs 7 --modes default
    python benchmarks/bench_lights.py --baseline /tmp/old  # also time another tree, interleaved

Every figure is the median wall time of ``--runs`` (default 5) fresh
``python -m shbake project MAP -o /dev/null`` processes, the cases of one map
interleaved run by run (so a swing of the machine's speed hits every case
alike), and every ratio is to the fixed ``--order 3`` bake of the same map
measured in the same run: the median over the rounds of the ratio of the two
runs of a round (paired, so that a slow round does not count against one case
only).  The cases:

``order 3``
    the fixed bake every ratio is to;
``lights auto``
    ``--order 3 --lights auto`` (issue 15 target: ≤ 1.2×);
``auto + lights``
    ``--order auto --lights auto`` (the same spirit: ≤ 1.2×);
``no advice``
    ``--order 3 --window gauss --window-width 1e9`` on a map that rings: the
    same bake and ringing report (``h_l = exp(-l(l+1)/2·10¹⁸)`` is 1 to
    rounding) without the measured remedies, so ``order 3 ÷ no advice`` is
    what the advice in the ringing warning costs.

First, in process (children with each tree on their path): the extraction's own
time for order 3 and for orders 1-9 against the projection of the same map at order 3
and 16 (the order ``--lights`` projects), and the parts of the ringing advice.

Modes: ``default`` (the machine as it is, BLAS threads as set) and ``busy``
(``--busy`` other interpreters, one by default, spinning single-threaded numpy
work for the duration).  ``--baseline DIR`` runs the same commands with
``PYTHONPATH=DIR`` as well (a checkout of another version, e.g.
``git archive HEAD | tar -x -C DIR``), interleaved with this tree, and prints
``after ÷ before`` per case.

The children run with bytecode caches written (``PYTHONDONTWRITEBYTECODE`` is
removed from their environment and one warm-up run per command writes them),
as after a normal install.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time

from load import busy  # benchmarks/load.py: the competing busy processes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "hdri")

#: (label, extra arguments) of the cases; ``order 3`` first: every ratio is to it.
CASES = (
    ("order 3", ["--order", "3"]),
    ("lights auto", ["--order", "3", "--lights", "auto"]),
    ("auto + lights", ["--order", "auto", "--lights", "auto"]),
)
#: The same bake without the measured remedies of the ringing warning.
NO_ADVICE = ("no advice", ["--order", "3", "--window", "gauss", "--window-width", "1e9"])

#: What a competing process spins: single-threaded BLAS and memory-bound numpy work.


def maps() -> list[tuple[str, str, bool]]:
    """``(name, path, rings at order 3)`` of the maps measured (the shared HDRIs if present)."""
    out = []
    for name in ("sunset", "courtyard"):
        p = os.path.join(SHARED, f"{name}.exr")
        if os.path.exists(p):
            out.append((name, p, False))
    assets = os.path.join(ROOT, "assets")
    out += [
        ("sky_latlong", os.path.join(assets, "sky_latlong.exr"), True),
        ("sky_cube", os.path.join(assets, "sky_cube.exr"), True),
        ("soft_latlong", os.path.join(assets, "soft_latlong.exr"), False),
    ]
    return out


def _env(tree: str | None) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = os.path.abspath(tree if tree is not None else ROOT)
    return env


def run_once(path: str, args: list[str], tree: str | None) -> float:
    """Wall seconds of one fresh ``shbake project`` process (run outside either tree, so
    that ``-m`` finds the tree ``PYTHONPATH`` names)."""
    cmd = [sys.executable, "-m", "shbake", "project", path, "-o", os.devnull, "-q", *args]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=_env(tree), capture_output=True, cwd=tempfile.gettempdir())
    return time.perf_counter() - t


def measure(path: str, cases, trees, runs: int) -> dict:
    """``{(tree, label): [seconds...]}``, every (tree, case) run once per round, interleaved."""
    jobs = [(tree, label, args) for label, args in cases for tree in trees]
    for tree, _, args in jobs:  # warm-up: bytecode caches, page cache
        run_once(path, args, tree)
    times = {(tree, label): [] for tree, label, _ in jobs}
    for r in range(runs):
        order = jobs if r % 2 == 0 else jobs[::-1]  # alternate the order of the round
        for tree, label, args in order:
            times[(tree, label)].append(run_once(path, args, tree))
    return times


def paired(a: list[float], b: list[float]) -> float:
    """Median over the rounds of ``a[r] / b[r]``: each ratio of two runs made one after the
    other, so a swing of the machine's speed between rounds cancels."""
    return statistics.median(x / y for x, y in zip(a, b, strict=True))


def table(mode: str, results: dict, trees, runs: int) -> None:
    names = {None: "this tree"}
    names.update({t: "baseline" for t in trees if t is not None})
    head = f"## mode: {mode} — median of {runs} fresh `shbake project` processes, ms"
    print(f"\n{head} (× the same tree's `--order 3` of that map: median of per-round ratios)")
    labels = [c[0] for c in CASES] + [NO_ADVICE[0]]
    print("| map | tree | " + " | ".join(labels) + " |")
    print("|---|---|" + "---|" * len(labels))
    for name, times in results.items():
        for tree in trees:
            base = times[(tree, "order 3")]
            cells = []
            for label in labels:
                v = times.get((tree, label))
                if v is None:
                    cells.append("")
                    continue
                m = statistics.median(v)
                ratio = "" if label == "order 3" else f" ({paired(v, base):.2f}×)"
                cells.append(f"{1e3 * m:.0f}{ratio}")
            print(f"| {name} | {names[tree]} | " + " | ".join(cells) + " |")
        if len(trees) > 1:
            cells = []
            for label in labels:
                a, b = times.get((None, label)), times.get((trees[1], label))
                cells.append("" if a is None else f"{paired(a, b):.2f}×")
            print(f"| {name} | after ÷ before | " + " | ".join(cells) + " |")
    if "sky_latlong" in results:
        t = results["sky_latlong"]
        for tree in trees:
            a, b = t[(tree, "order 3")], t[(tree, NO_ADVICE[0])]
            extra = statistics.median(x - y for x, y in zip(a, b, strict=True))
            what = f"{1e3 * extra:.0f} ms ({paired(a, b):.2f}× the same bake without it)"
            print(
                f"\nsky_latlong ({names[tree]}): the ringing warning's measured advice costs {what}"
            )


#: In-process timings, run in a child with the tree on its path (best of 7, one BLAS thread).
INPROCESS = r"""
import json, sys, time
import numpy as np
from threadpoolctl import threadpool_limits
from shbake.settings import BakeSettings
from shbake.source import open_envmap
from shbake.core import lights as LG
from shbake.core.projection import project_latlong


def best(f, k=7):
    f()
    ts = []
    for _ in range(k):
        t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
    return 1e3 * min(ts)

def orders(planes, c, ns):
    if hasattr(LG, "choose_lights_orders"):
        return LG.choose_lights_orders(planes, c, ns)
    return {n: LG.choose_lights(planes, c, n) for n in ns}

out = {}
s = BakeSettings.from_mapping({"order": 3})
with threadpool_limits(1):
    for name, path in json.loads(sys.argv[1]):
        with open_envmap(path, s.read, s.pixels) as env:
            planes = env.load().planes
        c16 = project_latlong(planes, 16)
        row = {"project 3": best(lambda: project_latlong(planes, 3)),
               "project 16": best(lambda: project_latlong(planes, 16)),
               "lights, order 3": best(lambda: orders(planes, c16, [3])),
               "lights, orders 1-9": best(lambda: orders(planes, c16, range(1, 10)))}
        if name == "sky_latlong":
            from shbake.core.ringing import window_costs
            from shbake.pipeline import _lights_advice, project_file
            cs = project_file(path, 3).coeffs
            with open_envmap(path, s.read, s.pixels) as env:
                pl = env.load().planes
                adv = (env, pl, cs.radiance, cs)
                row["advice: --lights auto"] = best(lambda: _lights_advice(*adv))
            for kind in ("optimal", "auto"):
                row[f"advice: --window {kind}"] = best(
                    lambda: window_costs(cs.radiance, cs.channels, cs.irradiance, kinds=(kind,))
                )
        out[name] = row
print(json.dumps(out))
"""


def inprocess(chosen, trees) -> None:
    """The extraction's own time against the projection's, and the advice's parts, in ms."""
    import json

    todo = [(name, path) for name, path, _ in chosen if name != "sky_cube"]
    rows = {}
    for tree in trees:
        res = subprocess.run(
            [sys.executable, "-c", INPROCESS, json.dumps(todo)],
            env=_env(tree), capture_output=True, text=True, check=True,
            cwd=tempfile.gettempdir(),
        )  # fmt: skip
        rows[tree] = json.loads(res.stdout.strip().splitlines()[-1])
    print("\n## in process (best of 7, one BLAS thread), ms; (× the order-16 projection)")
    keys = list(next(iter(rows[None].values())))
    print("| map | tree | " + " | ".join(keys[:4]) + " |")
    print("|---|---|" + "---|" * 4)
    for name, _ in todo:
        for tree in trees:
            r = rows[tree][name]
            cells = [f"{r[k]:.1f}" for k in keys[:2]]
            cells += [f"{r[k]:.1f} ({r[k] / r['project 16']:.2f}×)" for k in keys[2:4]]
            label = "this tree" if tree is None else "baseline"
            print(f"| {name} | {label} | " + " | ".join(cells) + " |")
    for tree in trees:
        r = rows[tree].get("sky_latlong", {})
        parts = [f"{k[8:]} {v:.1f}" for k, v in r.items() if k.startswith("advice")]
        if parts:
            label = "this tree" if tree is None else "baseline"
            print(f"\nsky_latlong order 3 ({label}), the advice's parts in ms: " + ", ".join(parts))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--modes", default="default,busy")
    ap.add_argument("--busy", type=int, default=1, help="competing processes in busy mode")
    ap.add_argument("--baseline", default=None, help="another tree to time (PYTHONPATH)")
    ap.add_argument("--maps", default=None, help="comma-separated names (default: all)")
    a = ap.parse_args(argv)
    trees = [None] + ([a.baseline] if a.baseline else [])
    chosen = maps()
    if a.maps:
        keep = set(a.maps.split(","))
        chosen = [m for m in chosen if m[0] in keep]
    print(f"# bench_lights: {os.cpu_count()} CPUs, python {sys.version.split()[0]}")
    inprocess(chosen, trees)
    for mode in a.modes.split(","):
        ctx = busy(a.busy) if mode == "busy" else contextlib.nullcontext()
        if mode not in ("default", "busy"):
            raise SystemExit(f"unknown mode {mode!r} (default, busy)")
        label = mode + (f" ({a.busy} competing process{'es' if a.busy > 1 else ''})"
                        if mode == "busy" else " (threads as set, no added load)")  # fmt: skip
        results = {}
        with ctx:
            for name, path, rings in chosen:
                cases = list(CASES) + ([NO_ADVICE] if rings else [])
                results[name] = measure(path, cases, trees, a.runs)
        table(label, results, trees, a.runs)


if __name__ == "__main__":
    main()
