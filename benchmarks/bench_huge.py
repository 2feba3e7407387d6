"""Huge maps: peak memory and time of every shbake command, and streamed vs whole-image.

Run: ``python benchmarks/bench_huge.py [--size 16384] [--face 4096] [--whole]
[--skip report,cube] [--report-repeats 1] [--before DIR] [--keep DIR]``.

Writes, in a temporary folder (about 3 GB of disk at 16384; removed afterwards):

* a ``size × size/2`` float32 RGB lat-long EXR (16384×8192: 1.5 GiB decoded),
* a float32 RGB cube strip of face ``face`` (4096: 4096×24576, 1.1 GiB decoded),
* a 4096×2048 lat-long (96 MiB decoded) for the whole-image comparisons,

all uncompressed with constant bands (fast to write), block by block through
OpenImageIO so this script itself stays small.  Each command runs in a fresh
subprocess; its peak RSS is ``getrusage(RUSAGE_CHILDREN).ru_maxrss`` of a
wrapper that runs only it, its time the wrapper's wall clock.

1. ``project`` (order 3), streamed vs whole-image, on the 4096 map, the huge
   map and the strip (``--whole`` forces the whole-image path on the huge ones
   too, ``--memory-limit 64G``, when there is the RAM).
2. Every command on the huge lat-long with the default ``--memory-limit``
   (1 GiB; the issue's bound is a peak RSS of 1 GiB): ``project --order 6``,
   ``project --irradiance-map --preview``, ``project --verify``, ``verify``,
   ``render-irradiance --preview-source``, ``report`` (``--repeats`` from
   ``--report-repeats``, default 1: the study times every cell that often) and
   ``batch --preview`` (``-j 1``, in one process).  ``--before DIR`` runs each
   command also with another checkout's package first on ``PYTHONPATH``
   (e.g. ``git archive HEAD shbake | tar -x -C DIR``) for a before/after table.
3. ``verify`` read in blocks equals the whole-map path: the figures of both
   (the API with ``memory_limit``, which the CLI does not take) on the 4096
   map, and with ``--whole`` on the huge one.
4. ``report`` read in blocks equals the whole-map study: ``shbake.report.study``
   with a 64G and a 64M ``memory_limit`` on the 4096 map (``--whole``: also a 64G
   study of the huge map against the default-budget one), every error figure,
   prediction and light of report.json compared, with both peak RSS and times
   (``--skip report-equal`` leaves it out).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))

_RSS = r"""
import resource, subprocess, sys, time
t = time.perf_counter()
r = subprocess.run(sys.argv[1:], capture_output=True, text=True)
dt = time.perf_counter() - t
sys.stderr.write(r.stderr)
print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, dt)
"""

#: verify through the API (the CLI has no --memory-limit): figures as JSON
_VERIFY = r"""
import json, sys
from shbake.io.coeffs import read_coeffs
from shbake.verify import json_safe, verify
r = verify(sys.argv[1], read_coeffs(sys.argv[2]), memory_limit=sys.argv[3])
with open(sys.argv[4], "w") as f:
    json.dump(json_safe(r), f)
"""

#: report through the API (the CLI has no --memory-limit): report.json in a folder
_REPORT = r"""
import sys
from shbake.report import study, write_report
r = study(sys.argv[1], repeats=int(sys.argv[4]), memory_limit=sys.argv[2])
write_report(r, sys.argv[3])
print(r.reading["mode"], file=sys.stderr)
"""

GIB = 1024.0  # MiB
#: working directory of the children (the benchmark's folder, set in main)
_CWD = [tempfile.gettempdir()]


def run(*args, before: str | None = None, timeout: float | None = None):
    """(exit code, peak RSS MiB, wall seconds, stderr) of ``shbake ARGS`` in a fresh child."""
    return run_python("-m", "shbake", *args, before=before, timeout=timeout)


def run_python(*args, before: str | None = None, timeout: float | None = None):
    """(exit code, peak RSS MiB, wall seconds, stderr) of ``python ARGS`` in a fresh child.

    The child runs in the temporary folder, so ``python -m shbake`` imports the package
    ``PYTHONPATH`` names (this checkout, or ``before``), not one in the working directory.
    """
    env = dict(os.environ)
    path = before or ROOT
    env["PYTHONPATH"] = path + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, "-c", _RSS, sys.executable, *map(str, args)]
    try:
        r = subprocess.run(
            cmd, capture_output=True, text=True, env=env, timeout=timeout, cwd=_CWD[0]
        )
    except subprocess.TimeoutExpired:
        return -1, float("nan"), float(timeout), f"timed out after {timeout:.0f} s"
    code, kib, dt = r.stdout.split()[-3:]
    return int(code), int(kib) / 1024.0, float(dt), r.stderr.strip()


def write_banded(path: str, width: int, height: int, envmap: str | None = None) -> float:
    """Write a float RGB, uncompressed, banded image block by block; return seconds."""
    import OpenImageIO as oiio

    t = time.perf_counter()
    spec = oiio.ImageSpec(width, height, 3, "float")
    spec.attribute("compression", "none")
    if envmap:
        spec.attribute("envmap", envmap)
    out = oiio.ImageOutput.create(path)
    if not out.open(path, spec):
        raise SystemExit(out.geterror())
    step = max(1, (64 << 20) // (width * 12))
    for y0 in range(0, height, step):
        y1 = min(height, y0 + step)
        v = 1.0 + (np.arange(y0, y1, dtype=np.float32) * 16 // height)
        block = np.empty((y1 - y0, width, 3), np.float32)
        block[...] = v[:, None, None]
        block[:, : width // 7] *= 0.5
        block[..., 1] *= 0.5
        block[..., 2] *= 0.25
        if not out.write_scanlines(y0, y1, 0, block):
            raise SystemExit(out.geterror())
    out.close()
    return time.perf_counter() - t


def rel(a: str, b: str) -> str:
    x, y = radiance(a), radiance(b)
    d = np.abs(x - y).max() / np.abs(x).max()
    return f"    streamed vs whole: max relative difference {d:.2e}"


def radiance(path: str) -> np.ndarray:
    with open(path) as f:
        return np.array(json.load(f)["radiance"])


def figures_difference(a: str, b: str) -> float:
    """Largest relative difference of the error figures of two verify JSON files."""
    with open(a) as f, open(b) as g:
        x, y = json.load(f), json.load(g)
    worst = abs(x["mean_irradiance"] - y["mean_irradiance"]) / abs(x["mean_irradiance"])
    for row in ("coefficients", "truncation_floor"):
        for k, v in x[row].items():
            if v is not None and y[row][k] is not None and v != 0:
                worst = max(worst, abs(v - y[row][k]) / abs(v))
    return worst


def report_difference(a: str, b: str) -> tuple[float, str]:
    """Largest relative difference of the figures of two report.json files (cells, light
    cells, models), and where it is; the cells and their lights must be the same."""
    from shbake.report import CELL_FIGURES

    with open(a) as f, open(b) as g:
        x, y = json.load(f), json.load(g)
    worst, where = 0.0, ""
    for key in ("cells", "light_cells", "models"):
        if len(x[key]) != len(y[key]):
            return float("inf"), f"{key}: {len(x[key])} vs {len(y[key])}"
        for p, q in zip(x[key], y[key], strict=True):
            if p.get("lights", 0) != q.get("lights", 0):
                return float("inf"), f"{key} {p.get('label')}: lights differ"
            for k in CELL_FIGURES:
                u, v = p.get(k), q.get(k)
                if u is None or v is None or v == 0:
                    continue
                d = abs(u - v) / abs(v)
                if d > worst:
                    worst, where = d, f"{key} {p.get('label')} {k}"
    return worst, where


def status(res) -> str:
    code, _, _, err = res
    return "ok" if code == 0 else f"exit {code}: {err.splitlines()[-1][-120:] if err else ''}"


def report(name: str, decoded: float, res, out_json: str | None = None):
    code, rss, dt, err = res
    print(
        f"  {name:<34} decoded {decoded:7.0f} MiB  peak RSS {rss:6.0f} MiB  {dt:6.2f} s  "
        f"{status(res)}"
    )
    return code == 0


COMMANDS = (
    "project", "preview", "project-verify", "verify", "render", "report", "batch", "strip-preview"
)  # fmt: skip


def command_rows(big: str, folder: str, args) -> list[tuple[str, str, list]]:
    """(key, label, shbake arguments) of every command measured on the huge map (and one
    on the cube strip, unless it is skipped)."""
    f = lambda name: os.path.join(folder, name)  # noqa: E731
    rep = str(args.report_repeats)
    strip = []
    if "cube" not in args.skip:
        strip = [
            (
                "strip-preview",
                f"strip {args.face}: project --preview",
                ["project", f(f"strip_{args.face}.exr"), "--order", "6", "-q", "-o",
                 f("cs6.json"), "--preview", f("sp.png")],
            ),
        ]  # fmt: skip
    return [
        (
            "project",
            "project --order 6",
            ["project", big, "--order", "6", "-q", "-o", f("c6.json")],
        ),
        (
            "preview",
            "project --irradiance-map --preview",
            [
                "project",
                big,
                "--order",
                "6",
                "-q",
                "-o",
                f("cp.json"),
                "--irradiance-map",
                f("irr.exr"),
                "--preview",
                f("p.png"),
            ],
        ),
        (
            "project-verify",
            "project --verify",
            ["project", big, "--order", "6", "-q", "-o", f("cv.json"), "--verify"],
        ),
        ("verify", "verify", ["verify", big, f("c6.json"), "-q", "--json", f("v.json")]),
        (
            "render",
            "render-irradiance --preview-source",
            [
                "render-irradiance",
                f("c6.json"),
                "-o",
                f("r.exr"),
                "--preview",
                f("rp.png"),
                "--preview-source",
                big,
                "-q",
            ],
        ),
        (
            "report",
            f"report --repeats {rep}",
            ["report", big, "-o", f("report"), "--repeats", rep, "-q"],
        ),
        (
            "batch",
            "batch --preview -j 1",
            ["batch", big, "-o", f("batch"), "--preview", "--order", "6", "-j", "1", "-q"],
        ),
    ] + strip


def commands(big: str, size: int, folder: str, args) -> None:
    """Section 2: every command on the huge lat-long, default --memory-limit."""
    decoded = size * (size // 2) * 12 / 2**20
    title = f"{size}×{size // 2} float RGB lat-long ({decoded:.0f} MiB decoded), default 1G budget"
    print(f"every command on the {title}:")
    rows = [r for r in command_rows(big, folder, args) if r[0] not in args.skip]
    results = []
    for _key, label, cmd in rows:
        prior = None
        if args.before:  # first, so the files the next commands read are this checkout's
            shutil.rmtree(os.path.join(folder, "batch"), ignore_errors=True)
            prior = run(*cmd, before=args.before, timeout=args.timeout)
        shutil.rmtree(os.path.join(folder, "batch"), ignore_errors=True)
        after = run(*cmd, timeout=args.timeout)
        results.append((label, after, prior))
        line = f"  {label:<38} peak RSS {after[1]:6.0f} MiB  {after[2]:7.2f} s  {status(after)}"
        print(line, flush=True)
    w = max(len(label) for label, _, _ in results)
    print(f"\n{title}")
    head = f"  {'command':<{w}}  {'peak RSS':>10}  {'time':>8}  {'<= 1 GiB':>8}"
    if args.before:
        head += f"  | {args.label + ': RSS':>11}  {'time':>8}  status"
    print(head)
    for label, a, b in results:
        ok = "yes" if a[0] == 0 and a[1] <= GIB else "NO"
        line = f"  {label:<{w}}  {a[1]:6.0f} MiB  {a[2]:6.1f} s  {ok:>8}"
        if a[0] != 0:
            line += f"  ({status(a)})"
        if b is not None:
            line += f"  | {b[1]:7.0f} MiB  {b[2]:6.1f} s  {status(b)}"
        print(line)


def verify_equal(path: str, coeffs: str, folder: str, tag: str, args) -> None:
    """Section 3: verify read in blocks against the whole-map path, through the API."""
    a, b = os.path.join(folder, f"v_{tag}_whole.json"), os.path.join(folder, f"v_{tag}_blocks.json")
    whole = run_python("-c", _VERIFY, path, coeffs, "64G", a, timeout=args.timeout)
    blocks = run_python("-c", _VERIFY, path, coeffs, "64M", b, timeout=args.timeout)
    for name, res in (("whole-map path (64G budget)", whole), ("in blocks (64M budget)", blocks)):
        print(f"  verify {tag} {name:<28} peak RSS {res[1]:6.0f} MiB  {res[2]:6.2f} s  "
              f"{status(res)}")  # fmt: skip
    if whole[0] == 0 and blocks[0] == 0:
        d = figures_difference(a, b)
        print(f"    in blocks vs whole: max relative difference of the figures {d:.2e}")


def report_equal(path: str, folder: str, tag: str, args, limits=("64G", "64M")) -> None:
    """Section 4: the report read in blocks against the whole-map study, through the API."""
    out = {lim: os.path.join(folder, f"report_{tag}_{lim}") for lim in limits}
    res = {}
    for lim in limits:
        res[lim] = run_python(
            "-c", _REPORT, path, lim, out[lim], str(args.report_repeats), timeout=args.timeout
        )
        mode = res[lim][3].splitlines()[-1] if res[lim][0] == 0 and res[lim][3] else "?"
        print(f"  report {tag} memory_limit {lim:<5} read {mode:<7} peak RSS {res[lim][1]:6.0f} "
              f"MiB  {res[lim][2]:6.2f} s  {status(res[lim])}")  # fmt: skip
    if all(r[0] == 0 for r in res.values()):
        a, b = (os.path.join(out[lim], "report.json") for lim in limits)
        d, where = report_difference(b, a)
        print(f"    in blocks vs whole: max relative difference of the figures {d:.2e} ({where})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=16384, help="lat-long width (height = size/2)")
    ap.add_argument("--face", type=int, default=4096, help="cube strip face size")
    ap.add_argument("--whole", action="store_true", help="also force the whole-image paths")
    ap.add_argument("--keep", default=None, help="write the files here and keep them")
    ap.add_argument(
        "--skip",
        default="",
        help="comma list of parts to skip: projection (section 1), cube (the strip), "
        "equal (section 3), report-equal (section 4), or commands: " + ", ".join(COMMANDS),
    )
    ap.add_argument("--report-repeats", type=int, default=1, help="report --repeats (default 1)")
    ap.add_argument("--before", default=None, help="a checkout to compare with (on PYTHONPATH)")
    ap.add_argument("--label", default="before", help="its name in the table (default before)")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per command")
    args = ap.parse_args()
    args.skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    if args.before:
        args.before = os.path.abspath(args.before)
    folder = os.path.abspath(args.keep or tempfile.mkdtemp(prefix="shbake-huge-"))
    os.makedirs(folder, exist_ok=True)
    _CWD[0] = folder
    try:
        small = os.path.join(folder, "latlong_4096.exr")
        big = os.path.join(folder, f"latlong_{args.size}.exr")
        strip = os.path.join(folder, f"strip_{args.face}.exr")
        print(f"writing test maps in {folder}")
        maps = [(small, 4096, 2048, "latlong"), (big, args.size, args.size // 2, "latlong")]
        if "cube" not in args.skip:
            maps.append((strip, args.face, 6 * args.face, "cube"))
        for path, w, h, env in maps:
            if not os.path.exists(path):
                dt = write_banded(path, w, h, env)
                mb = os.path.getsize(path) >> 20
                print(f"  {os.path.basename(path)}: {w}×{h}, {mb} MiB, {dt:.1f} s")
        base = run_python("-c", "import shbake.pipeline, OpenImageIO")
        print(f"  imports alone: peak RSS {base[1]:.0f} MiB")
        if "projection" not in args.skip:
            projection(small, big, strip, folder, args)
        commands(big, args.size, folder, args)
        if "equal" not in args.skip:
            print("verify in blocks vs the whole-map path:")
            c_small = os.path.join(folder, "c6_4096.json")
            run("project", small, "--order", "6", "-q", "-o", c_small)
            verify_equal(small, c_small, folder, "4096×2048", args)
            c_big = os.path.join(folder, "c6.json")
            if args.whole and os.path.exists(c_big):
                verify_equal(big, c_big, folder, f"{args.size}×{args.size // 2}", args)
        if "report-equal" not in args.skip:
            print("report in blocks vs the whole-map study:")
            report_equal(small, folder, "4096×2048", args)
            if args.whole:
                report_equal(big, folder, f"{args.size}×{args.size // 2}", args, ("64G", "1G"))
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)


def way(decoded_mib: float) -> str:
    """How project reads a map of this decode under the default 1 GiB budget."""
    return "streamed" if decoded_mib > 512 else "whole"


def projection(small: str, big: str, strip: str, folder: str, args) -> None:
    """Section 1: project, order 3, streamed vs whole-image."""
    print("shbake project, order 3:")
    mib = 12 / 2**20
    j = {k: os.path.join(folder, f"{k}.json") for k in ("sw", "ss", "bs", "bw", "cs", "cw")}
    report("4096×2048 whole-image", 4096 * 2048 * mib, run("project", small, "-q", "-o", j["sw"]))
    report(
        "4096×2048 streamed (64M budget)",
        4096 * 2048 * mib,
        run("project", small, "-q", "-o", j["ss"], "--memory-limit", "64M"),
    )
    print(rel(j["sw"], j["ss"]))
    decoded = args.size * (args.size // 2) * mib
    report(
        f"{args.size}×{args.size // 2} {way(decoded)} (default 1G)",
        decoded,
        run("project", big, "-q", "-o", j["bs"]),
    )
    cube = "cube" not in args.skip
    decoded_c = args.face * args.face * 6 * mib
    if cube:
        report(
            f"strip face {args.face} {way(decoded_c)} (default 1G)",
            decoded_c,
            run("project", strip, "-q", "-o", j["cs"]),
        )
    if args.whole:
        ok = report(
            f"{args.size}×{args.size // 2} whole-image (forced)",
            decoded,
            run("project", big, "-q", "-o", j["bw"], "--memory-limit", "64G"),
        )
        if ok:
            print(rel(j["bw"], j["bs"]))
        if cube:
            ok = report(
                f"strip face {args.face} whole-image (forced)",
                decoded_c,
                run("project", strip, "-q", "-o", j["cw"], "--memory-limit", "64G"),
            )
            if ok:
                print(rel(j["cw"], j["cs"]))


if __name__ == "__main__":
    main()
