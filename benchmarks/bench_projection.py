"""Projection speed: decode, project, ratios to numpy.sum, peers, end to end, memory.

Run from the repository root::

    python benchmarks/bench_projection.py            # 1K, 2K, 4K, 8K lat-long; 256..1024 cubes
    python benchmarks/bench_projection.py --quick    # 1K and 2K, 256 and 512 only
    python benchmarks/bench_projection.py --sweep-only                 # orders 1-16 tables only
    python benchmarks/bench_projection.py --sweep-only --module /tmp/old_projection.py
    python benchmarks/bench_projection.py --sweep-only --baseline /tmp/old_projection.py

Everything is measured in this run on this machine.  The first part (decode,
orders 3 and 6, peers, end to end) runs with BLAS pinned to one thread
(threadpoolctl).  Times are the best of several repeats; every speed is also
given as a ratio to ``numpy.sum`` over the same decoded float32 array, which
is what the targets in the issue are stated against.

The sweep that follows times ``project_latlong`` (1K, 2K, 4K; 8K with
``--sweep-8k``) and ``project_cube`` (256², 512²) at every order 1-16 as a
ratio to ``numpy.sum`` of the same map measured in the same mode, in three
modes: ``default`` (BLAS threads as the machine sets them), ``pinned`` (one
BLAS thread, threadpoolctl) and ``busy`` (default threads while two other
processes spin single-threaded numpy work on the machine's cores).  It ends
with the first projection in a fresh interpreter (what one ``shbake project``
pays), per mode.  ``--module PATH`` times the projection module at ``PATH``
instead of the installed one (e.g. a copy of an older ``projection.py``);
``--baseline PATH`` times it *as well*, alternating with the installed one per
map and order, for before/after tables that saw the same load.

The projection's own threads (``shbake.core.projection.THREADS``: by default
the caller plus one helper per idle core, for calls heavy enough to gain) are
left as the library decides them in every mode; ``--threads N`` fixes them
(``--threads 1``: the projection on the calling thread alone).  The end-to-end
targets (``shbake project`` against a bare decode) are measured by
``benchmarks/bench_e2e.py``.

Test maps are written once to a cache folder (``$TMPDIR/shbake-bench``): a
smooth sky with noise, float32, ZIP compression, ``envmap`` set.  With the
optional ``bench`` extra (ducc0, pyshtools) the same arrays are projected by
those libraries too, and our time is printed as a ratio to theirs.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from load import busy  # benchmarks/load.py: the competing busy processes

try:
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import shbake.core.projection as PROJ  # noqa: E402
from shbake.core.basis import sh_eval  # noqa: E402
from shbake.core.layouts import (  # noqa: E402
    assemble_cube,
    cube_face_directions,
    latlong_directions,
    latlong_solid_angles,
)
from shbake.core.projection import CubeProjector, LatLongProjector, project_cube  # noqa: E402
from shbake.io.images import read_image, write_image  # noqa: E402

CACHE = os.path.join(tempfile.gettempdir(), "shbake-bench")


def best(f, repeats=5, budget=3.0):
    """Best wall time of ``f()`` over up to ``repeats`` runs within ``budget`` seconds."""
    times = []
    t_end = time.perf_counter() + budget
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
        if time.perf_counter() > t_end:
            break
    return min(times)


def sky(dirs):
    y = dirs[..., 1:2]
    rng = np.random.default_rng(0)
    base = 0.5 + 0.5 * np.clip(y, 0, 1) * np.array([0.3, 0.5, 1.0])
    noise = rng.random(dirs.shape[:-1] + (1,), dtype=np.float32) * 0.05
    return (base + noise).astype(np.float32)


def latlong_file(width):
    os.makedirs(CACHE, exist_ok=True)
    path = os.path.join(CACHE, f"latlong_{width}.exr")
    if not os.path.exists(path):
        h = width // 2
        img = np.empty((h, width, 3), np.float32)
        for r0 in range(0, h, 256):
            img[r0 : r0 + 256] = sky(latlong_directions(width, h)[r0 : r0 + 256])
        write_image(path, img, envmap="latlong")
    return path


def cube_file(size):
    os.makedirs(CACHE, exist_ok=True)
    path = os.path.join(CACHE, f"cube_{size}.exr")
    if not os.path.exists(path):
        img = assemble_cube(sky(cube_face_directions(size, "cube-strip")), "cube-strip")
        write_image(path, img, envmap="cube")
    return path


def decode_openexr(path):
    import OpenEXR

    f = OpenEXR.File(path, separate_channels=True)
    return [f.channels()[c].pixels for c in "RGB"]


def decode_oiio(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    a = inp.read_image(0, 0, 0, 3, "float")
    inp.close()
    return a


def load_planes(path):
    """The map's channel planes, each contiguous: what every projection here is timed on."""
    return [np.ascontiguousarray(p) for p in read_image(path).planes]


def decode_times(path):
    """``(t_openexr, t_oiio, planes, t_sum)``: the best decode times of ``path``, its planes
    (:func:`load_planes`) and the best time of ``numpy.sum`` over them (the yardstick)."""
    t_exr = best(lambda: decode_openexr(path), repeats=3)
    t_oiio = best(lambda: decode_oiio(path), repeats=3)
    planes = load_planes(path)
    stacked = np.stack(planes)
    t_sum = best(lambda: stacked.sum())
    return t_exr, t_oiio, planes, t_sum


def naive_projection(planes, order):
    """Per-pixel basis evaluation at texel centres times solid angle (the hand-rolled way)."""
    h, w = planes[0].shape
    out = np.zeros((order * order, len(planes)))
    dw = latlong_solid_angles(w, h)
    for r0 in range(0, h, 64):
        d = latlong_directions(w, h)[r0 : r0 + 64]
        y = sh_eval(d, order) * dw[r0 : r0 + 64, :, None]
        for c, p in enumerate(planes):
            out[:, c] += np.einsum("hwk,hw->k", y, p[r0 : r0 + 64])
    return out


def stream_cube(planes, size, order, block=64, six=False):
    """Project a strip ``block`` rows at a time: one face's (``add_face_rows``) or six's."""
    proj = CubeProjector(size, order, "cube-strip")
    proj.reset(len(planes))
    if six:  # rows start .. of all six faces at once
        faces = [p.reshape(6, size, size) for p in planes]
        for start in range(0, size, block):
            proj.add_rows(start, [f[:, start : start + block] for f in faces])
        return proj.result()
    for face in range(6):
        for start in range(0, size, block):
            y0, y1 = face * size + start, face * size + min(size, start + block)
            proj.add_face_rows(face, start, [p[y0:y1] for p in planes])
    return proj.result()


def stream_memory_mib(size, order, block=64):
    """Peak traced memory (MiB) of a CubeProjector fed one ``block``-row block of 3 channels."""
    import tracemalloc

    rows = [np.ones((block, size), np.float32) for _ in range(3)]
    tracemalloc.start()
    try:
        CubeProjector(size, order).add_face_rows(0, 0, rows)
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def peers(planes, order):
    """Times of ducc0 and pyshtools on the same array, where installed."""
    res = {}
    h, w = planes[0].shape
    try:
        import ducc0

        m = np.stack(planes).astype(np.float64)  # conversion not timed
        res["ducc0"] = best(
            lambda: [
                ducc0.sht.adjoint_synthesis_2d(
                    map=m[c : c + 1], spin=0, lmax=order - 1, geometry="F1", nthreads=1
                )
                for c in range(3)
            ]
        )
    except ImportError:
        pass
    try:
        import pyshtools

        if w == 2 * h and h <= 2048:
            m = [p.astype(np.float64) for p in planes]
            res["pyshtools"] = best(
                lambda: [
                    pyshtools.expand.SHExpandDH(x, norm=4, sampling=2, lmax_calc=order - 1)
                    for x in m
                ],
                repeats=3,
            )
    except ImportError:
        pass
    return res


def end_to_end(path):
    """`shbake project` wall time vs the faster reader's plain decode plus interpreter start.

    Both run in fresh interpreters with bytecode caches written, as after a
    normal install (PYTHONDONTWRITEBYTECODE is removed from the children's
    environment, and one warm-up run writes the caches).
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cmd = [sys.executable, "-m", "shbake", "project", path, "-o", os.devnull, "-q"]
    decode = f"import OpenEXR; OpenEXR.File({path!r}, separate_channels=True)"
    plain = [sys.executable, "-c", decode]

    def run(c):
        t = time.perf_counter()
        subprocess.run(c, check=True, env=env, capture_output=True)
        return time.perf_counter() - t

    run(cmd), run(plain)  # warm-up: bytecode caches, page cache
    ours = min(run(cmd) for _ in range(5))
    base = min(run(plain) for _ in range(5))
    return ours, base


def peak_rss_project(path):
    """Peak RSS (MiB) of `shbake project` in a child process, from its own VmHWM.

    (``ru_maxrss`` of a child forked from this large benchmark process would
    report the parent's high-water mark.)
    """
    code = (
        "from shbake.cli import main\n"
        f"try: main(['project', {path!r}, '-o', {os.devnull!r}, '-q'])\n"
        "except SystemExit: pass\n"
        "print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


def import_time():
    code = "import time; t=time.perf_counter(); import shbake.cli; print(time.perf_counter()-t)"
    runs = [
        float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout)
        for _ in range(3)
    ]
    return min(runs)


def _load_module(path):
    spec = importlib.util.spec_from_file_location("shbake_bench_projection", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _use_module(path):
    """Time the projection module at ``path`` (a copy of another version) in every part."""
    global PROJ, CubeProjector, LatLongProjector, project_cube
    PROJ = _load_module(os.path.abspath(path))
    CubeProjector, LatLongProjector = PROJ.CubeProjector, PROJ.LatLongProjector
    project_cube = PROJ.project_cube


#: Sweep modes: BLAS threads as set, one BLAS thread, as set with two competing processes.
MODES = ("default", "pinned", "busy")

#: What a competing process spins: single-threaded BLAS and memory-bound numpy work.


def mode_context(mode):
    if mode == "default":
        return contextlib.nullcontext()
    if mode == "pinned":
        if threadpool_limits is None:
            raise SystemExit("the pinned mode needs threadpoolctl (pip install threadpoolctl)")
        return threadpool_limits(1)
    if mode == "busy":
        return busy()
    raise SystemExit(f"unknown mode {mode!r} (one of {MODES})")


def _blas_threads():
    if threadpool_limits is None:
        return "?"
    from threadpoolctl import threadpool_info

    return ",".join(str(d["num_threads"]) for d in threadpool_info() if d["user_api"] == "blas")


#: The first projection in a fresh interpreter: what one `shbake project` pays for it.
COLD_CODE = """
import sys, time, importlib.util
import numpy as np
mode, module, path, order = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
if module:
    spec = importlib.util.spec_from_file_location("shbake_bench_projection", module)
    P = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(P)
else:
    import shbake.core.projection as P
from shbake.io.images import read_image

planes = [np.ascontiguousarray(p) for p in read_image(path).planes]
if mode == "pinned":
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)
t = time.perf_counter()
P.project_latlong(planes, order)
print(time.perf_counter() - t)
"""


def cold_projection(mode, path, order, mod=None, runs=3):
    """Times (s) of the first ``project_latlong`` call in ``runs`` fresh interpreters."""
    mod = PROJ if mod is None else mod
    module = "" if mod.__name__ == "shbake.core.projection" else mod.__file__
    cmd = [sys.executable, "-c", COLD_CODE, mode, module, path, str(order)]
    out = []
    for _ in range(runs):
        res = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
        out.append(float(res.stdout.strip().splitlines()[-1]))
    return out


def _project_fn(mod, cube):
    if cube:
        return lambda pl, n: mod.project_cube(pl, n, "cube-strip")
    return lambda pl, n: mod.project_latlong(pl, n)


def sweep(widths, faces, modes, orders=range(1, 17), baseline=None):
    """Projection ÷ numpy.sum at every order, per map and mode (see the module docstring).

    With ``baseline`` (another projection module) both are timed in the same
    run, alternating per map and order, so that both see the same load.
    """
    orders = list(orders)
    mods = [("", PROJ)] + ([("baseline ", baseline)] if baseline is not None else [])
    maps = []
    for w in widths:
        planes = load_planes(latlong_file(w))
        maps.append((f"latlong {w // 1024}K", planes, False))
    for s in faces:
        planes = load_planes(cube_file(s))
        maps.append((f"cube {s}²", planes, True))
    print()
    print(
        "projection ÷ numpy.sum of the same map, orders 1-16 (best of 7 each; the sum is "
        "the best of 10 taken next to every order)"
    )
    for tag, mod in mods:
        print(f"  {tag or 'timed '}module: {mod.__file__}")
    summary = []
    for mode in modes:
        with mode_context(mode):
            print()
            threads = getattr(PROJ, "THREADS", None)
            print(
                f"mode {mode}: BLAS threads {_blas_threads()}, projection threads "
                + ("auto (idle cores)" if threads is None else str(threads))
                + (", 2 busy processes" if mode == "busy" else "")
            )
            print(
                f"{'map':>21} {'sum ms':>7} "
                + " ".join(f"{n:>5}" for n in orders)
                + f" {'max':>5} {'9÷8':>5}"
            )
            for label, planes, cube in maps:
                stacked = np.stack(planes)
                fns = [(tag, _project_fn(mod, cube)) for tag, mod in mods]
                ratios = {tag: {} for tag, _ in fns}
                sums = []
                for n in orders:
                    for tag, f in fns:
                        f(planes, n)  # tables and caches of this order
                        t_sum = best(lambda s_=stacked: s_.sum(), repeats=10)
                        t_p = best(lambda pl=planes, n_=n, f_=f: f_(pl, n_), repeats=7)
                        sums.append(t_sum)
                        ratios[tag][n] = t_p / t_sum
                for tag, _ in fns:
                    r = ratios[tag]
                    nine = r[9] / r[8] if 8 in r and 9 in r else float("nan")
                    worst = max(r.values())
                    summary.append((mode, tag, label, worst, nine))
                    print(
                        f"{tag + label:>21} {min(sums) * 1e3:>7.2f} "
                        + " ".join(f"{r[n]:>5.1f}" for n in orders)
                        + f" {worst:>5.1f} {nine:>5.2f}"
                    )
            for tag, mod in mods:
                cold = {n: cold_projection(mode, latlong_file(1024), n, mod) for n in (3, 8, 9, 16)}
                print(
                    f"  {tag}first call in a fresh interpreter, latlong 1K (ms, 3 runs): "
                    + "; ".join(
                        f"order {n}: " + " ".join(f"{t * 1e3:.0f}" for t in ts)
                        for n, ts in cold.items()
                    )
                )
    print()
    for mode in modes:
        for tag, _ in mods:
            rows = [r for r in summary if r[0] == mode and r[1] == tag]
            worst = max(rows, key=lambda r: r[3])
            nine = max(rows, key=lambda r: r[4])
            print(
                f"{tag}mode {mode}: worst ratio {worst[3]:.1f} ({worst[2]}; target 6, stretch 3),"
                f" worst order 9 ÷ order 8 {nine[4]:.2f} ({nine[2]}; target 1.3)"
            )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--sweep-only", action="store_true", help="only the orders 1-16 sweep")
    ap.add_argument("--no-sweep", action="store_true", help="skip the orders 1-16 sweep")
    ap.add_argument("--sweep-8k", action="store_true", help="add 8K lat-long to the sweep")
    ap.add_argument(
        "--modes", default=",".join(MODES), help=f"sweep modes, comma-separated ({MODES})"
    )
    ap.add_argument(
        "--threads", type=int, help="fix the projection's threads (default: the library's)"
    )
    ap.add_argument("--module", help="time the projection module at this path instead")
    ap.add_argument(
        "--baseline", help="in the sweep, also time the projection module at this path (A/B)"
    )
    args = ap.parse_args()
    if args.module:
        _use_module(args.module)
    if args.threads is not None:
        PROJ.THREADS = args.threads
    print(f"projection module: {PROJ.__file__}")
    if not args.sweep_only:
        with threadpool_limits(1) if threadpool_limits else contextlib.nullcontext():
            fixed_orders(args)
    if not args.no_sweep:
        widths = [1024, 2048, 4096] + ([8192] if args.sweep_8k else [])
        base = _load_module(os.path.abspath(args.baseline)) if args.baseline else None
        sweep(widths, [256, 512], [m for m in args.modes.split(",") if m], baseline=base)


def fixed_orders(args):
    """Decode, orders 3 and 6, peers, end to end and memory, with BLAS pinned to one thread."""
    widths = [1024, 2048] if args.quick else [1024, 2048, 4096, 8192]
    faces = [256, 512] if args.quick else [256, 512, 1024]
    pinned = "1" if threadpool_limits else "as set (threadpoolctl missing)"
    print(f"shbake projection benchmark, numpy {np.__version__}, BLAS threads {pinned}")
    print(f"CLI import time: {import_time() * 1e3:.0f} ms")
    hdr = (
        f"{'map':>16} {'n':>2} {'decode exr':>10} {'decode oiio':>11} {'project':>9} "
        f"{'Mpix/s':>7} {'÷sum':>6} {'÷ducc0':>7} {'÷pysh':>6} {'÷naive':>7}"
    )
    print(hdr)
    rows = []
    for w in widths:
        t_exr, t_oiio, planes, t_sum = decode_times(latlong_file(w))
        for n in (3, 6):
            proj = LatLongProjector(w, w // 2, n)
            t_p = best(lambda pr=proj, pl=planes: pr.project(pl))
            pe = peers(planes, n) if w <= 4096 else {}
            naive = best(lambda pl=planes, n_=n: naive_projection(pl, n_), 1) if w <= 1024 else None
            mpix = w * (w // 2) / t_p / 1e6
            rows.append((f"latlong {w}x{w // 2}", n, t_p / t_sum))
            print(
                f"{'latlong ' + str(w) + 'x' + str(w // 2):>16} {n:>2} {t_exr * 1e3:>8.1f}ms "
                f"{t_oiio * 1e3:>9.1f}ms {t_p * 1e3:>7.1f}ms {mpix:>7.0f} {t_p / t_sum:>6.2f} "
                + (f"{t_p / pe['ducc0']:>7.3f}" if "ducc0" in pe else f"{'-':>7}")
                + " "
                + (f"{t_p / pe['pyshtools']:>6.3f}" if "pyshtools" in pe else f"{'-':>6}")
                + " "
                + (f"{t_p / naive:>7.3f}" if naive else f"{'-':>7}")
            )
    for s in faces:
        t_exr, t_oiio, planes, t_sum = decode_times(cube_file(s))
        for n in (3, 6):
            project_cube(planes, n, "cube-strip")  # warm the basis cache
            t_p = best(lambda pl=planes, n_=n: project_cube(pl, n_, "cube-strip"))
            mpix = 6 * s * s / t_p / 1e6
            rows.append((f"cube {s}", n, t_p / t_sum))
            print(
                f"{'cube ' + str(s) + '²':>16} {n:>2} {t_exr * 1e3:>8.1f}ms {t_oiio * 1e3:>9.1f}ms "
                f"{t_p * 1e3:>7.1f}ms {mpix:>7.0f} {t_p / t_sum:>6.2f} {'-':>7} {'-':>6} {'-':>7}"
            )
        # streamed in 64-row blocks (not a target): one face's rows at a time, as the pipeline
        # feeds a huge strip, or the same rows of all six faces (CubeProjector.add_rows)
        for label, six in (("stream", False), ("stream×6", True)):
            t_p = best(lambda pl=planes, s_=s, x=six: stream_cube(pl, s_, 6, six=x))
            print(
                f"{label + ' ' + str(s) + '²':>16} {6:>2} {'-':>10} {'-':>11} {t_p * 1e3:>7.1f}ms "
                f"{6 * s * s / t_p / 1e6:>7.0f} {t_p / t_sum:>6.2f} {'-':>7} {'-':>6} {'-':>7}"
            )
    print(
        f"cube 4096² streamed, order 6: {stream_memory_mib(4096, 6):.1f} MiB (tables, sums, block)"
    )
    print()
    print("end to end (`shbake project` vs plain OpenEXR decode, both in a fresh interpreter):")
    for w in widths[:3]:
        ours, base = end_to_end(latlong_file(w))
        print(f"  latlong {w}: {ours * 1e3:.0f} ms vs {base * 1e3:.0f} ms  ratio {ours / base:.2f}")
    big = latlong_file(widths[-1])
    decoded_mib = (widths[-1] * widths[-1] // 2) * 3 * 4 / 2**20
    rss = peak_rss_project(big)
    print(
        f"peak RSS of `shbake project` on {widths[-1]}x{widths[-1] // 2}: {rss:.0f} MiB "
        f"= {rss / decoded_mib:.2f}× the decoded image ({decoded_mib:.0f} MiB)"
    )
    print()
    for target, n in ((2.5, 3), (4.0, 6)):
        worst = max(r[2] for r in rows if r[1] == n)
        print(f"order {n}: worst ratio to numpy.sum {worst:.2f} (target {target})")


if __name__ == "__main__":
    main()
