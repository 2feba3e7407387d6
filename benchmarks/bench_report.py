"""``shbake report`` on the bundled assets and the real HDRIs: the Pareto tables.

Plain script, from the repository root::

    python benchmarks/bench_report.py                  # report/ folders under /tmp
    python benchmarks/bench_report.py --out bench-out --repeats 7
    python benchmarks/bench_report.py --only sunset.exr courtyard.exr
    python benchmarks/bench_report.py --memory-limit 64M   # every map read in blocks

Runs the report's study (:func:`shbake.report.study`, what ``shbake report``
runs) on ``assets/*.exr`` and on ``../shared/data/hdri/*.exr`` when present
(relative to the repository root), writes each report into its own folder
(``index.html`` and the rest), and prints, per map, the Pareto front of plain
SH and SH + lights (model, resolution, stored numbers, time, relative RMS
irradiance error in percent, predicted bound), each order at full resolution
plain against ``--lights auto`` (error, stored numbers, time), the
stored-numbers table of every model (L1, Hazel, ZH3-h, ZH3, SH, with and
without lights) and the smallest ratio predicted/measured over all measured
cells (≥ 1: the prediction held everywhere).

Times are medians of ``--repeats`` round-robin runs, with numpy's BLAS
limited to one thread (``--blas-threads``; 0 leaves it as it is), like the
other benchmarks: on a loaded machine multi-threaded OpenBLAS stalls in the
projection's matrix products.  The load average is printed with them.

``--memory-limit`` is the study's budget (default 1G, as ``shbake report``): a
lat-long map whose whole study would exceed it is read a block of rows at a
time; the heading of each map says which way it was read.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "hdri")


def maps(only: list[str] | None) -> list[str]:
    found = sorted(glob.glob(os.path.join(ROOT, "assets", "*.exr")))
    found += sorted(glob.glob(os.path.join(SHARED, "*.exr")))
    if only:
        found = [p for p in found if os.path.basename(p) in only]
    return found


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="folder for the reports (default: a temp dir)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--normals", default="64x32")
    ap.add_argument(
        "--blas-threads", type=int, default=1, help="BLAS threads while timing (0: as is)"
    )
    ap.add_argument("--only", nargs="*", default=None, help="file names to run, e.g. sunset.exr")
    ap.add_argument(
        "--memory-limit", default=None, help="the study's memory budget, e.g. 64M (default 1G)"
    )
    args = ap.parse_args(argv)

    from shbake.report import _pct, pareto_table, study, write_report

    out = args.out or tempfile.mkdtemp(prefix="shbake-bench-report-")
    grid = tuple(int(v) for v in args.normals.lower().split("x"))
    paths = maps(args.only)
    if not paths:
        print("no maps found", file=sys.stderr)
        return 1
    for path in paths:
        name = os.path.splitext(os.path.basename(path))[0]
        t = time.perf_counter()
        rep = study(
            path,
            normals=grid,
            repeats=args.repeats,
            blas_threads=args.blas_threads or None,
            memory_limit=args.memory_limit,
        )
        folder = os.path.join(out, name)
        write_report(rep, folder)
        ratio = min(c.predicted / c.relative_rms_error for c in rep.measured_cells())
        src = rep.source
        print(
            f"\n## {src['file']} ({src['width']}×{src['height']} {src['layout']}, "
            f"{src['pixel_type']}, read {rep.reading['mode']}), "
            f"decode {rep.decode_s * 1e3:.1f} ms, "
            f"truth {rep.truth['time_s']:.2f} s; study {time.perf_counter() - t:.1f} s; "
            f"load average {rep.machine.get('load_average')}\n"
        )
        print(pareto_table(rep))
        print("\n| order | plain RMS | numbers | ms | + lights RMS | lights | numbers | ms |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for lc in rep.light_cells:
            c = rep.cell(lc.order, 0)
            print(
                f"| {c.order} | {_pct(c.relative_rms_error)} | {c.stored_numbers} | "
                f"{c.time_s * 1e3:.1f} | {_pct(lc.relative_rms_error)} | {lc.lights} | "
                f"{lc.stored_numbers} | {lc.time_s * 1e3:.1f} |"
            )
        print("\n| model | stored numbers | RMS | max | min E |")
        print("|---|---:|---:|---:|---:|")
        for m in rep.models:
            print(
                f"| {m['label']} | {m['stored_numbers']} | {_pct(m['relative_rms_error'])} | "
                f"{_pct(m['relative_max_error'])} | {_pct(m['min_irradiance'])} |"
            )
        print(f"\nmin predicted/measured over all cells: {ratio:.3f}; report: {folder}/index.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())
