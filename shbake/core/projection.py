"""Projection of environment maps onto real SH, exact per texel, in float64.

Conventions (basis, index order, frame, face orientation, pixel centres)
are those of :mod:`shbake.conventions`.  A map is taken as constant over
each texel, so the coefficient ``L_lm = ∫ L Y_lm dω`` becomes
``Σ_texels L_texel · ∫_texel Y_lm dω``.

Lat-long maps
-------------
Rows of a lat-long map are rings about the image's vertical axis (+y) while
the SH pole is +z.  The projection is therefore done in an auxiliary frame
``d' = Q d = (z, x, y)`` whose pole is +y, where each texel is a rectangle in
``(θ', φ')`` with ``cos θ' = sin lat`` and ``φ' = lon`` and the basis is
separable:

* per column, the exact integrals ``∫ cos(mφ) dφ`` and ``∫ sin(mφ) dφ``
  (closed form), contracted with each row by one matrix product;
* per row, ``∫ K_lm P_l^m(sin lat) cos lat dlat`` by Gauss–Legendre
  quadrature in latitude with enough nodes for the integrand (a
  trigonometric polynomial of degree ≤ l + 1) to be integrated to rounding;
* one fixed, exact band-wise rotation from the auxiliary frame back to the
  world frame (:func:`shbake.core.basis.sh_linear_map_matrix` of ``Q``).

Rows are converted to float64 in blocks of about 1 MiB per thread (they
stay in cache for the matrix products that follow), so the working memory
is ``O(W · n)`` beyond the input.  The products take two layouts
(:class:`_LatLongTables`): orders up to 8 on maps up to 1024 wide keep the
products of the first release, bit for bit (coeffs.json bytes are promised
stable there); other maps and orders pad the ``2n - 1`` Fourier columns to a
multiple of 8, cut wide rows into chunks whose weights stay in cache, and
contract the rows band by band with batched products (equal to the first
layout within a few 1e-16 of max|c|).  Either way a texel costs one float64
conversion and ``2n - 1`` multiply-adds; the folds that exploit the column
grid's symmetries (``φ → -φ``, ``φ → φ + π``) halve the multiply-adds but
each costs a pass over the block, which here costs as much as it saves.

Cube maps
---------
The six faces share one texel grid; face ``f`` maps the canonical face
direction ``u ∝ (b(c), b(r), 1)`` to ``M_f u`` with a signed permutation
``M_f`` (:func:`shbake.core.layouts.cube_face_matrices`), and
``Y(M_f u) = T_f Y(u)`` exactly.  On the canonical face every basis function
of band ``l`` is a polynomial in ``(b(c), b(r))`` divided by ``|v|^D``
(``D`` the largest degree below ``n`` of the parity of ``l``), so each face
is reduced to Chebyshev moments of two parities.  The weights of a texel row
times the column polynomials form one per-row kernel shared by the row and
its mirror image in all six faces, so a block of rows of every face is
converted to float64 once and reduced by one row-batched matrix product
(:class:`CubeProjector`).  The basis is taken at texel centres and weighted
by exact texel solid angles, computed for a block of rows at a time.  (The
band polynomials make high orders ill-conditioned: at order 16 any other
rounding of these sums moves the result by up to ~5e-14 of max|c|, within
the method's own ~1e-13 of the brute-force sums; so the cube products are
kept as first released, bit for bit, at every order.)

BLAS threads
------------
Every product here is tall and skinny (``2n - 1`` columns) and takes tens of
microseconds: splitting it between BLAS threads gains little on an idle
machine and, on a loaded one, makes each product wait for a thread that is
not scheduled (OpenBLAS crosses its threading threshold at order 9 with the
blocks above: 10-100× slower under load, and a slow first call).  So the
projectors run their products with **one BLAS thread by design**: each public
call that computes (``add_rows``, ``add_face_rows``, ``add_faces``,
``result``, ``project``) limits BLAS to one thread for its duration with
threadpoolctl (:func:`one_blas_thread`, one limit per call, not per block;
concurrent calls from several threads share one limit, which the last to
finish lifts), and the block products are sized to at most ``100³``
multiply-adds, which OpenBLAS runs through its single-threaded small-matrix
kernel where it has one (faster than its blocked path for these shapes).
Without threadpoolctl the products run with BLAS's own setting; a process
that started BLAS with one thread (:data:`BLAS_ONE_THREAD`, as ``shbake
project`` does) has nothing to limit.

Threads of the projection
-------------------------
Parallelism comes from the projection itself instead: the blocks of rows of
one call are independent (each writes its own rows of Fourier sums), so
:func:`_run_blocks` hands them out, one at a time, to the calling thread and
to helper threads (numpy releases the GIL in the conversions and products).
Nothing waits at a barrier: a helper the machine does not schedule delays
only the block it holds, and the caller does every block no helper has taken.
Helpers are used only where they pay (:func:`_thread_count`): calls of at
least ~0.5 ms of products with 8 or more multiply-adds per value read (a
pass at memory speed gains nothing from a second core) and, by default, one
helper per core that is idle at that moment — on a loaded machine a helper
would wait for a core, and one descheduled while it holds the GIL stalls the
caller.  :data:`THREADS` fixes the count.  The coefficients do not depend on
the threads: every block is the same product on whichever thread.

References
----------
- Ramamoorthi, R. & Hanrahan, P. (2001). An Efficient Representation for
  Irradiance Environment Maps. SIGGRAPH.
- Sloan, P.-P. (2008). Stupid Spherical Harmonics (SH) Tricks. GDC.
- OpenEXR ``ImfEnvmap.cpp`` for the pixel → direction conventions.
"""

from __future__ import annotations

import functools
import math
import os
import queue
import threading
from contextlib import contextmanager
from functools import lru_cache

import numpy as np

from shbake.conventions import AUX_FROM_WORLD, check_order
from shbake.core.basis import legendre_normalized, sh_eval, sh_linear_map_matrix
from shbake.core.layouts import (
    cube_face_coords,
    cube_face_matrices,
    latlong_lat_edges,
    latlong_lon_edges,
    split_cube,
)

__all__ = [
    "LatLongProjector",
    "CubeProjector",
    "project_latlong",
    "project_cube",
    "latlong_column_weights",
    "latlong_row_weights",
    "one_blas_thread",
    "clear_caches",
    "prepare_latlong",
]

#: Target size, in float64 values, of one block of rows (512 KiB: it stays in cache).
_BLOCK_VALUES = 1 << 16

#: Largest ``m·n·k`` of one block product: OpenBLAS runs products up to ``100³``
#: through its small-matrix kernel (SkylakeX and later), single-threaded and faster
#: than its blocked path for these shapes.
_GEMM_MNK = 100**3

#: The variables OpenBLAS, MKL, BLIS and OpenMP read their thread count from when they
#: start (``shbake.cli`` sets them to 1 for ``shbake project``).
BLAS_THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "OMP_NUM_THREADS",
)

#: Whether BLAS runs one thread in this process: ``None`` (the default) decides at the
#: first projection, by every one of :data:`BLAS_THREAD_VARIABLES` being 1 (the process
#: started BLAS so: set the variables before the first ``import numpy``).  Then
#: :func:`one_blas_thread` has nothing to limit and does not import threadpoolctl (~10 ms
#: with its scan of the loaded libraries).  ``False`` always limits.
BLAS_ONE_THREAD: bool | None = None


def _blas_one_thread() -> bool:
    global BLAS_ONE_THREAD
    if BLAS_ONE_THREAD is None:
        BLAS_ONE_THREAD = all(
            os.environ.get(var, "").strip() == "1" for var in BLAS_THREAD_VARIABLES
        )
    return BLAS_ONE_THREAD


_blas_lock = threading.Lock()
_blas_users = 0  # calls inside one_blas_thread, in every thread of the process
_blas_limiter = None  # threadpoolctl's limiter while _blas_users > 0
_blas_controller = None  # threadpoolctl.ThreadpoolController, or False without threadpoolctl


def _controller():
    global _blas_controller
    if _blas_controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            _blas_controller = False
        else:
            # scanning the loaded libraries costs ~0.2 ms: once per process; numpy's
            # BLAS is loaded before any projection
            _blas_controller = ThreadpoolController()
    return _blas_controller


@contextmanager
def one_blas_thread():
    """Run the block with BLAS limited to one thread (threadpoolctl), then restore it.

    Calls may nest and may overlap from several threads: the first to enter
    sets the limit, the last to leave restores what BLAS had before (so one
    thread's exit never lifts the limit under another's products).  Other
    BLAS work in the process runs single-threaded meanwhile.  Costs a few
    microseconds; a no-op without threadpoolctl or when BLAS runs one thread anyway
    (:data:`BLAS_ONE_THREAD`).
    """
    global _blas_users, _blas_limiter
    if _blas_one_thread():
        yield
        return
    with _blas_lock:
        if _blas_users == 0:
            ctl = _controller()
            _blas_limiter = ctl.limit(limits=1, user_api="blas") if ctl else None
        _blas_users += 1
    try:
        yield
    finally:
        with _blas_lock:
            _blas_users -= 1
            if _blas_users == 0 and _blas_limiter is not None:
                _blas_limiter.restore_original_limits()
                _blas_limiter = None


def _single_blas_thread(method):
    """Decorator: ``method`` runs inside :func:`one_blas_thread`."""

    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return method(*args, **kwargs)

    return wrapper


#: Threads the blocks of one projection call run on; ``None`` (the default): the
#: calling thread, plus one helper per core idle at that moment for a call heavy enough
#: to gain (:func:`_thread_count`), at most :data:`MAX_THREADS` in all.  The
#: coefficients do not depend on it.
THREADS: int | None = None

#: The most threads ``THREADS = None`` runs a call on.
MAX_THREADS = 4

#: Calls with fewer multiply-adds than this (about 0.5 ms of products) run on the
#: calling thread alone: waking a helper and handing blocks over costs more than it saves.
_PARALLEL_MIN_MACS = 1 << 24

_pool_lock = threading.Lock()
_pool_jobs: queue.SimpleQueue | None = None  # callables for the helper threads
_pool_size = 0  # helper threads started


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _idle_cores() -> int:
    """Cores running nothing at this moment, by the runnable count of ``/proc/loadavg``.

    The count includes the calling thread; where it cannot be read (not
    Linux) every other core is taken as idle.
    """
    try:
        with open("/proc/loadavg", "rb") as f:
            running = int(f.read().split()[3].split(b"/")[0])
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return _cores() - 1
    return max(0, _cores() - running)


def _thread_count(macs: int, dense: bool) -> int:
    """Threads for a call of ``macs`` multiply-adds (``dense``: at least 8 per value read).

    :data:`THREADS` if set; else 1 for a small or memory-bound call (a second
    thread does not speed up a pass at memory speed, and the handing over of
    the GIL between two threads costs more than such blocks take), else the
    calling thread plus one helper per idle core (:func:`_idle_cores`), at
    most :data:`MAX_THREADS` in all: on a loaded machine a helper would wait
    for a core, and a helper descheduled while it holds the GIL stalls the
    caller too.
    """
    if THREADS is not None:
        return max(1, int(THREADS))
    if macs < _PARALLEL_MIN_MACS or not dense:
        return 1
    return max(1, min(MAX_THREADS, _cores(), 1 + _idle_cores()))


def _helper_loop(jobs: queue.SimpleQueue) -> None:
    while True:
        jobs.get()()


def _submit(job, count: int) -> None:
    """Queue ``job`` ``count`` times for the helper threads, starting helpers as needed."""
    global _pool_jobs, _pool_size
    with _pool_lock:
        if _pool_jobs is None:
            _pool_jobs = queue.SimpleQueue()
        while _pool_size < count:
            threading.Thread(
                target=_helper_loop, args=(_pool_jobs,), name="shbake-project", daemon=True
            ).start()
            _pool_size += 1
        for _ in range(count):
            _pool_jobs.put(job)


def _forget_helpers() -> None:
    # in a forked child the helper threads did not come along: start new ones when needed
    global _pool_lock, _pool_jobs, _pool_size
    _pool_lock, _pool_jobs, _pool_size = threading.Lock(), None, 0


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_helpers)


def _run_blocks(count: int, work, state, macs: int, dense: bool = True) -> None:
    """Call ``work(i, s)`` for every block ``i < count``, on up to :func:`_thread_count` threads.

    ``s = state()`` is made once per thread that takes a block (its buffers).
    Blocks are handed out one at a time to whichever thread is free — the
    caller takes them too — so a thread that the machine does not schedule
    delays only the block it holds, and the caller never waits for a helper
    that has not started: once the caller finds no block left it closes the
    queue and waits only for blocks in progress.  No block depends on another,
    so the result does not depend on the threads.  The BLAS thread limit
    (:func:`one_blas_thread`) is process-wide, so it holds in the helpers too.
    """
    threads = min(_thread_count(macs, dense), count)
    if threads <= 1:
        s = state()
        for i in range(count):
            work(i, s)
        return
    cond = threading.Condition()
    box = {"next": 0, "busy": 0, "closed": False, "error": None}

    def take():
        with cond:
            if box["closed"] or box["next"] >= count:
                return None
            i = box["next"]
            box["next"] += 1
            box["busy"] += 1
            return i

    def drain():
        s = None
        try:
            while (i := take()) is not None:
                try:
                    if s is None:
                        s = state()
                    work(i, s)
                finally:
                    with cond:
                        box["busy"] -= 1
                        cond.notify_all()
        except BaseException as e:  # noqa: BLE001 - handed to the caller
            with cond:
                box["closed"] = True
                box["error"] = box["error"] or e

    _submit(drain, threads - 1)
    try:
        drain()
    finally:
        with cond:
            box["closed"] = True
            while box["busy"]:
                cond.wait()
    if box["error"] is not None:
        raise box["error"]


def _as_image(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3:
        raise ValueError(f"an image of shape (H, W, C) is expected, got shape {a.shape}")
    if a.shape[0] < 1 or a.shape[1] < 1 or a.shape[2] < 1:
        raise ValueError(f"empty image of shape {a.shape}")
    return a


def as_planes(image) -> list[np.ndarray]:
    """Channel planes ``[(H, W), …]`` of an ``(H, W, C)`` array or a list of planes.

    A list (or tuple) of equally shaped 2-D arrays is returned as it is: it is
    how the EXR reader hands over channels without interleaving them.
    """
    if isinstance(image, (list, tuple)):
        planes = [np.asarray(p) for p in image]
        if not planes or any(p.ndim != 2 or p.shape != planes[0].shape for p in planes):
            raise ValueError("channel planes must be a non-empty list of equally shaped 2-D arrays")
        if planes[0].size == 0:
            raise ValueError(f"empty image of shape {planes[0].shape}")
        return planes
    a = _as_image(image)
    return [a[:, :, c] for c in range(a.shape[2])]


@lru_cache(maxsize=16)
def _aux_to_world(order: int) -> np.ndarray:
    # c'_k = ∫ f Y_k(Q d) = (T c)_k with Y(Q d) = T Y(d); so c = Tᵀ c'.
    t = sh_linear_map_matrix(np.array(AUX_FROM_WORLD), order)
    return np.ascontiguousarray(t.T)


@lru_cache(maxsize=32)
def latlong_column_weights(width: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact column integrals of ``cos(mφ)`` and ``sin(mφ)`` over each column.

    Returns ``(cos_w, sin_w)`` of shape ``(width, order)``; column ``i`` spans
    longitudes ``[lon_{i+1}, lon_i]`` (:func:`latlong_lon_edges`) and
    ``∫ cos(mφ) dφ = 2 cos(m φ_c) sin(m Δ/2) / m`` with ``φ_c`` its centre
    and ``Δ = 2π/width`` (``Δ`` for ``m = 0``); likewise for the sine.
    """
    e = latlong_lon_edges(width)
    centre = 0.5 * (e[:-1] + e[1:])
    half = math.pi / width
    m = np.arange(order, dtype=np.float64)
    # 2 sin(m Δ/2) / m, which is Δ at m = 0
    amp = np.where(m > 0, 2.0 * np.sin(m * half) / np.where(m > 0, m, 1.0), 2.0 * half)
    arg = centre[:, None] * m[None, :]
    cos_w, sin_w = np.cos(arg) * amp, np.sin(arg) * amp
    cos_w.flags.writeable = False  # cached: shared by every caller
    sin_w.flags.writeable = False
    return cos_w, sin_w


def _gauss_nodes(height: int, order: int) -> int:
    # Gauss–Legendre with q nodes integrates a trigonometric polynomial of
    # degree k over an interval of length h with error ~ (k h / 2)^(2q) / (2q)!.
    x = order * (math.pi / height) / 2.0
    q = 2
    while q < 200 and (2 * q) * math.log(max(x, 1e-300)) - math.lgamma(2 * q + 1) > -40.0:
        q += 1
    return q


@lru_cache(maxsize=32)
def latlong_row_weights(height: int, order: int) -> np.ndarray:
    """Per-row integrals ``∫ K_lm P_l^m(sin lat) cos lat dlat`` (with CS phase).

    Returns shape ``(height, order, order)``, ``[j, l, m]`` for ``m <= l``,
    row ``j`` spanning ``[lat_{j+1}, lat_j]`` (:func:`latlong_lat_edges`).
    Gauss–Legendre in latitude with enough nodes to integrate the (trigonometric
    polynomial) integrand to rounding.
    """
    q = _gauss_nodes(height, order)
    t, w = np.polynomial.legendre.leggauss(q)
    e = latlong_lat_edges(height)
    mid = 0.5 * (e[:-1] + e[1:])
    half = 0.5 * (e[:-1] - e[1:])
    lat = mid[:, None] + half[:, None] * t[None, :]  # (H, q)
    cl = np.cos(lat)
    leg = legendre_normalized(np.sin(lat), order)  # (H, q, n, n)
    m = np.arange(order)
    # P_l^m(z) = K·Q(z)·(1 - z²)^(m/2) and (1 - sin² lat)^(1/2) = cos lat
    powers = cl[..., None] ** m  # (H, q, n)
    integrand = leg * powers[:, :, None, :] * cl[:, :, None, None]
    out = np.einsum("q,hqlm->hlm", w, integrand) * half[:, None, None]
    out.flags.writeable = False  # cached: shared by every caller
    return out


#: Lat-long orders up to this one keep the block products and the row contraction that
#: their coefficients were first published with (coeffs.json bytes are promised stable);
#: higher orders use the faster layout of :class:`_LatLongTables`.
_STABLE_ORDER = 8

#: Columns up to which lat-long orders up to :data:`_STABLE_ORDER` keep their first
#: products (all the bundled assets and shared HDRIs are this wide or narrower).
_STABLE_WIDTH = 1024

#: Most column weights (float64 values, 256 KiB) one block product of the faster layout
#: contracts with: wider rows are cut into chunks (the products of the chunks are
#: added), so that a chunk's weights stay in cache while the kernel sweeps the rows.
_CHUNK_VALUES = 1 << 15

#: Rows × channels of one block product in the faster layout (OpenBLAS's small-matrix
#: kernel is fastest here with 24 rows of 1024 columns and 32 weight columns).
_GEMM_ROWS = 24

#: Target size, in float64 values, of the buffer a thread converts a block of rows
#: into (1 MiB: it stays in the core's cache for the products that follow).
_CONVERT_VALUES = 1 << 17


class _LatLongTables:
    """The weights of one ``(width, height, order)``, laid out for the block products.

    ``col`` holds the column integrals ``∫ cos(mφ)`` (``m = 0..n-1``) then
    ``∫ sin(mφ)`` (``m = 1..n-1``), ``k = 2n - 1`` columns
    (:func:`latlong_column_weights`); ``row`` the per-row integrals times the
    real basis' ``√2`` for ``m > 0`` (:func:`latlong_row_weights`), ``[j, l, m]``.

    Orders up to :data:`_STABLE_ORDER` on maps up to :data:`_STABLE_WIDTH`
    wide (``stable``) keep the products of the first release:
    ``(rows·C, W) @ (W, k)`` over blocks of at most ``100³`` multiply-adds,
    contracted with ``row`` by ``einsum``.  Other maps and orders pad ``k`` to
    ``kp``, a multiple of 8 (whole vector registers; the padding is zero), cut
    the columns into ``len(spans)`` chunks of at most ``kc`` columns
    (``col[i]``: the weights of columns ``spans[i]``, at most 256 KiB, so that
    they stay in cache while a block of rows sweeps them; a chunk's product is
    added to the previous ones'), take :data:`_GEMM_ROWS` rows × channels per
    product, and contract the rows by one batched product per Fourier column
    (``row_m``: ``[m, j, l]``).  ``gather[k]`` is the row of the stacked
    ``[(Fourier column, l), channel]`` sums that aux-frame coefficient
    ``k = l² + l + m`` is (``cos m`` for ``m ≥ 0``, ``sin |m|`` for ``m < 0``).
    """

    def __init__(self, width: int, height: int, order: int):
        n = order
        k = 2 * n - 1
        self.width, self.height, self.order, self.k = width, height, n, k
        self.stable = n <= _STABLE_ORDER and width <= _STABLE_WIDTH
        cos_w, sin_w = latlong_column_weights(width, n)
        col = np.concatenate([cos_w, sin_w[:, 1:]], axis=1)  # (W, k)
        scale = np.where(np.arange(n) > 0, math.sqrt(2.0), 1.0)
        self.row = latlong_row_weights(height, n) * scale[None, None, :]
        ls = np.repeat(np.arange(n), 2 * np.arange(n) + 1)
        ms = np.arange(n * n) - ls * ls - ls  # flat k = l² + l + m
        self.gather = np.where(ms >= 0, ms, n - 1 - ms) * n + ls
        if self.stable:
            self.kp, self.kc = k, width
            self.spans = [(0, width)]
            self.col = [np.ascontiguousarray(col)]
            self.row_m = None
        else:
            self.kp = k if k < 8 else -(-k // 8) * 8
            chunks = -(-width * self.kp // _CHUNK_VALUES)
            self.kc = -(-width // chunks)
            self.spans = [(c0, min(width, c0 + self.kc)) for c0 in range(0, width, self.kc)]
            padded = np.zeros((width, self.kp))
            padded[:, :k] = col
            self.col = [np.ascontiguousarray(padded[c0:c1]) for c0, c1 in self.spans]
            self.row_m = np.ascontiguousarray(self.row.transpose(2, 0, 1))  # [m, j, l]
        for a in (*self.col, self.row, self.row_m, self.gather):
            if a is not None:
                a.flags.writeable = False  # cached: shared by every caller

    def product_rows(self, channels: int) -> int:
        """Rows of one block product (each ``channels`` rows of the product)."""
        if self.stable:  # as first released: at most 64 Ki values and 100³ multiply-adds
            return max(1, min(_BLOCK_VALUES, _GEMM_MNK // self.k) // (channels * self.width))
        return max(1, -(-_GEMM_ROWS // channels))

    def block_rows(self, channels: int) -> int:
        """Rows a thread converts to float64 at a time (a chunk of columns at a time in
        the chunked layout): whole block products, ~1 MiB."""
        sub = self.product_rows(channels)
        return sub * max(1, _CONVERT_VALUES // (sub * channels * self.kc))


@lru_cache(maxsize=8)
def _latlong_tables(width: int, height: int, order: int) -> _LatLongTables:
    return _LatLongTables(width, height, order)


class LatLongProjector:
    """Reusable lat-long projection for one map size and order.

    Holds the column and row weights so that many maps of the same size (a
    batch, a video, a block-by-block reader) are projected without
    recomputing them (they are cached per size and order).  Feed rows in any
    order with :meth:`add_rows`, then read :meth:`result`; or call
    :meth:`project` on a whole image.

    :meth:`add_rows` converts a block of rows to float64 (a cache-sized
    buffer per thread) and reduces every row and channel to its ``2n - 1``
    Fourier sums by matrix products with the column weights; the blocks of
    one call run on :data:`THREADS` threads (:func:`_run_blocks`).
    :meth:`result` contracts the Fourier sums of all rows with the row
    weights, band by band (see :class:`_LatLongTables` for the layouts).
    """

    def __init__(self, width: int, height: int, order: int):
        self.width = int(width)
        self.height = int(height)
        self.order = check_order(order)
        if self.width < 1 or self.height < 1:
            raise ValueError(f"empty lat-long map ({width}×{height})")
        self._t = _latlong_tables(self.width, self.height, self.order)
        self._g = None

    def reset(self, channels: int) -> None:
        """Start a new map with ``channels`` channels."""
        # per-row Fourier sums [row, channel, cos m | sin m | zero padding]; contracted with
        # the row weights in result()
        self._g = np.zeros((self.height, channels, self._t.kp))
        self._rows_done = np.zeros(self.height, dtype=bool)

    @_single_blas_thread
    def add_rows(self, start: int, rows: np.ndarray) -> None:
        """Accumulate rows ``start .. start + len(rows) - 1`` of shape ``(r, W, C)``.

        Each row may be added once per map; rows may come in any order.
        """
        planes = as_planes(rows)
        nrows, width = planes[0].shape
        if width != self.width:
            raise ValueError(f"rows of width {self.width} expected, got {width}")
        if start < 0 or start + nrows > self.height:
            raise ValueError(f"rows {start}..{start + nrows - 1} outside the map")
        c = len(planes)
        if self._g is None or self._g.shape[1] != c:
            self.reset(c)
        t, g = self._t, self._g
        sub, block = t.product_rows(c), min(nrows, t.block_rows(c))
        chunked = len(t.spans) > 1

        def state():
            # float64 rows (channel, column) of one chunk; the chunked layout adds the
            # chunks' products in `acc`
            return np.empty((block, c, t.kc)), np.empty((block, c, t.kp)) if chunked else None

        def work(i, bufs):
            buf, acc = bufs
            j0 = i * block
            r = min(block, nrows - j0)
            out = g[start + j0 : start + j0 + r]
            for ck, ((c0, c1), col) in enumerate(zip(t.spans, t.col, strict=True)):
                blk = buf[:r, :, : c1 - c0]
                for ci, p in enumerate(planes):  # float64 conversion
                    blk[:, ci, :] = p[j0 : j0 + r, c0:c1]
                dest = out if ck == 0 else acc[:r]
                full = r - r % sub
                if full:
                    self._products(blk[:full], col, dest[:full], sub)
                if full < r:
                    self._products(blk[full:], col, dest[full:], r - full)
                if ck:
                    np.add(out, dest, out=out)

        nblocks = -(-nrows // block)
        _run_blocks(nblocks, work, state, nrows * c * t.width * t.kp, t.kp >= 8)
        self._rows_done[start : start + nrows] = True

    @staticmethod
    def _products(blk: np.ndarray, col: np.ndarray, out: np.ndarray, sub: int) -> None:
        # out[r, c, :] = blk[r, c, :] @ col, one product per `sub` rows (batched)
        r, c, w = blk.shape
        m = sub * c
        np.matmul(blk.reshape(r // sub, m, w), col, out=out.reshape(r // sub, m, col.shape[1]))

    @_single_blas_thread
    def result(self) -> np.ndarray:
        """Coefficients in the world frame, shape ``(n², C)``, float64."""
        if self._g is None:
            raise ValueError("no rows were added")
        if not self._rows_done.all():
            raise ValueError(f"{int((~self._rows_done).sum())} rows of the map were never added")
        t, n = self._t, self.order
        c = self._g.shape[1]
        if t.stable:  # as first released (bit for bit)
            acc_c = np.einsum("jlm,jcm->clm", t.row, self._g[:, :, :n]).transpose(2, 1, 0)
            acc_s = np.einsum("jlm,jcm->clm", t.row[:, :, 1:], self._g[:, :, n:]).transpose(2, 1, 0)
        else:  # per Fourier column m: (C, H) @ (H, n)
            gm = np.ascontiguousarray(self._g.transpose(2, 1, 0)[: t.k])  # [column, c, j]
            acc_c = np.matmul(gm[:n], t.row_m).transpose(0, 2, 1)
            acc_s = np.matmul(gm[n:], t.row_m[1:]).transpose(0, 2, 1)
        sums = np.concatenate([acc_c, acc_s]).reshape(t.k * n, c)  # [(column, l), c]
        return _aux_to_world(n) @ sums[t.gather]

    @_single_blas_thread
    def project(self, image: np.ndarray) -> np.ndarray:
        """Project a whole ``(H, W, C)`` image (or list of planes); returns ``(n², C)``."""
        planes = as_planes(image)
        if planes[0].shape != (self.height, self.width):
            h, w = planes[0].shape
            raise ValueError(f"a {self.width}×{self.height} map expected, got {w}×{h}")
        self.reset(len(planes))
        self.add_rows(0, planes)
        return self.result()


def prepare_latlong(width: int, height: int, order: int) -> None:
    """Build (and cache) every table a :class:`LatLongProjector` of this size and order
    uses: column and row weights, their block layout and the aux-to-world rotation.

    Safe from any thread (e.g. one started while the map decodes, which OpenEXR does
    without the GIL); the projection then finds them built, and its result is the same.
    """
    n = check_order(order)
    _latlong_tables(int(width), int(height), n)
    _aux_to_world(n)


def clear_caches() -> None:
    """Forget every weight table this module keeps between calls (a cold, one-shot
    projection follows: what a timing study of single bakes wants)."""
    for table in (
        latlong_column_weights,
        latlong_row_weights,
        _latlong_tables,
        _aux_to_world,
        _cube_tables,
        _face_transforms,
    ):
        table.cache_clear()


def project_latlong(image: np.ndarray, order: int) -> np.ndarray:
    """Project a lat-long map onto real SH of ``order``.

    Parameters
    ----------
    image : ndarray, shape ``(H, W, C)`` or ``(H, W)``, or list of ``(H, W)`` planes
        Radiance in the default frame of :mod:`shbake.conventions`, row 0
        at the top, any float or integer dtype, any strides.  Contiguous
        channel planes (as the EXR reader returns them) are the fastest input.
    order : int
        ``n``; bands ``0 .. n-1``.

    Returns
    -------
    ndarray, shape ``(n², C)``, float64
        ``L_lm = Σ_texels L · ∫_texel Y_lm dω``, exact for a map that is
        constant over each texel (up to rounding).
    """
    planes = as_planes(image)
    h, w = planes[0].shape
    return LatLongProjector(w, h, order).project(planes)


def _cube_degrees(order: int) -> dict[int, int]:
    # parity p -> the degree D_p of the homogenised band polynomials (largest l < n of parity p)
    return {p: order - 1 - ((order - 1 - p) % 2) for p in (0, 1) if order - 1 >= p}


#: Per-row cube kernels are kept between calls up to this size (faces to 1024 at order 6).
_CUBE_KERNEL_CACHE_BYTES = 48 << 20

#: Target size, in float64 values, of one block of cube rows (1 MiB: it stays in cache).
_CUBE_BLOCK_VALUES = 1 << 17


def _ipow(a: np.ndarray, k: int) -> np.ndarray:
    # a**k for an integer k >= 1 by repeated squaring: a few products instead of pow()
    out = None
    while True:
        if k & 1:
            out = a if out is None else out * a
        k >>= 1
        if not k:
            return out
        a = a * a


def _cube_solid_angles(size: int, r0: int, r1: int, c0: int) -> np.ndarray:
    """Exact texel solid angles of rows ``r0 .. r1-1`` and columns ``c0 ..`` of a face.

    The formula of :func:`shbake.core.layouts.cube_texel_solid_angles` on a
    sub-grid of the edges, so that no full-face table is needed:
    ``F(x1,y1) - F(x0,y1) - F(x1,y0) + F(x0,y0)`` with
    ``F(x, y) = atan(x y / √(1 + x² + y²))``.
    """
    e = 2.0 * np.arange(size + 1, dtype=np.float64) / size - 1.0
    x = e[None, c0:]
    y = e[r0 : r1 + 1, None]
    f = np.arctan2(x * y, np.sqrt(1.0 + x * x + y * y))
    dx = f[:, 1:] - f[:, :-1]
    return dx[1:] - dx[:-1]


class _CubeTables:
    """Everything a face needs that depends only on ``(size, order)`` (see ``_cube_tables``)."""

    def __init__(self, size: int, order: int):
        self.size, self.order = size, order
        self.degrees = _cube_degrees(order)
        self.polys = {}  # parity -> (flat indices of its bands, Chebyshev coefficients [k, a, b])
        self.cols = {}  # parity -> its columns of the kernel
        start = 0
        for p, deg in self.degrees.items():
            ks = [k for k in range(order * order) if math.isqrt(k) % 2 == p]
            nodes = np.cos(math.pi * (np.arange(deg + 1) + 0.5) / (deg + 1))
            cheb = np.polynomial.chebyshev.chebvander(nodes, deg)  # [node, a]
            v = np.empty((deg + 1, deg + 1, 3))
            v[..., 0] = nodes[:, None]  # x at axis 0
            v[..., 1] = nodes[None, :]  # y at axis 1
            v[..., 2] = 1.0
            rn = np.linalg.norm(v, axis=-1)
            vals = sh_eval(v / rn[..., None], order)[..., ks] * (rn**deg)[..., None]  # [i, j, k]
            inv = np.linalg.inv(cheb)
            self.polys[p] = (ks, np.einsum("ai,ijk,bj->kab", inv, vals, inv))
            self.cols[p] = slice(start, start + deg + 1)
            start += deg + 1
        self.ncols = start
        self.coords = cube_face_coords(size)
        self.cheb = np.polynomial.chebyshev.chebvander(self.coords, order - 1)  # [c or r, a]
        self.cheb_t = np.ascontiguousarray(self.cheb.T)
        self.half = (size + 1) // 2  # rows 0 .. half-1 have kernels; row s-1-i mirrors row i
        self.kernel = None
        if self.half * size * self.ncols * 8 <= _CUBE_KERNEL_CACHE_BYTES:
            self.kernel = self.kernel_rows(0, self.half)
        for t in (self.cheb, self.cheb_t, self.kernel):
            if t is not None:
                t.flags.writeable = False  # cached: shared by every caller

    def weights(self, r0: int, r1: int) -> np.ndarray:
        """``W_p = ΔΩ · |v|^-D_p`` of rows ``r0 .. r1-1 < half``, shape ``(r, parities, s)``.

        The weights are even in ``b(c)``: computed for ``b(c) >= 0``, mirrored
        (the solid-angle formula's own rounding, about ``ε s²`` relative, is not
        symmetric; either side is as exact).  With cached kernels they are a
        view of them (``T_0 = 1``).
        """
        if self.kernel is not None:
            last = self.cols[len(self.cols) - 1].start  # the T_0 columns: 0 and last
            return self.kernel[r0:r1, 0 : last + 1 : max(1, last)]
        s, hc = self.size, self.size // 2
        b = self.coords
        rinv = 1.0 / np.sqrt((1.0 + b[hc:] ** 2)[None, :] + (b[r0:r1] ** 2)[:, None])
        lo = min(self.degrees.values())
        w = np.empty((r1 - r0, len(self.degrees), s))
        w_lo = _cube_solid_angles(s, r0, r1, hc)
        if lo:
            w_lo *= _ipow(rinv, lo)
        for i, deg in enumerate(self.degrees.values()):
            w[:, i, hc:] = w_lo if deg == lo else w_lo * rinv
        w[:, :, :hc] = w[:, :, s - hc :][:, :, ::-1]
        return w

    def kernel_rows(self, r0: int, r1: int) -> np.ndarray:
        """``K[i, j, c] = W_p(i, c) · T_a(b(c))`` of rows ``r0 .. r1-1 < half``.

        Column ``j`` is ``cols[p].start + a``; shape ``(r, 2n-1, s)``.
        """
        if self.kernel is not None:
            return self.kernel[r0:r1]
        w = self.weights(r0, r1)
        k = np.empty((r1 - r0, self.ncols, self.size))
        for i, (p, deg) in enumerate(self.degrees.items()):
            np.multiply(w[:, i, None, :], self.cheb_t[: deg + 1], out=k[:, self.cols[p]])
        return k


@lru_cache(maxsize=4)
def _cube_tables(size: int, order: int) -> _CubeTables:
    """Band-polynomial coefficients, Chebyshev tables and (if small) the per-row kernels.

    On the canonical face ``v = (x, y, 1)`` the harmonic ``Y_k(v/|v|)`` of band
    ``l`` equals ``G_k(x, y) / |v|^D`` with ``G_k = H_k(v) |v|^(D - l)`` a
    polynomial of degree ``D`` (``H_k`` the harmonic polynomial of ``Y_k``;
    ``D ≡ l`` mod 2, so ``|v|^(D-l)`` is a polynomial).  ``G_k`` is stored in
    the tensor Chebyshev basis ``T_a(x) T_b(y)``, found by interpolation at
    Chebyshev nodes (exact for such polynomials, well conditioned).
    """
    return _CubeTables(size, order)


@lru_cache(maxsize=16)
def _face_transforms(layout: str, order: int) -> np.ndarray:
    # [k, (f, j)]: world coefficient k from canonical coefficient j of face f
    t = np.stack([sh_linear_map_matrix(m, order) for m in cube_face_matrices(layout)])
    t = np.ascontiguousarray(t.transpose(1, 0, 2).reshape(order * order, -1))
    t.flags.writeable = False  # cached: shared by every caller
    return t


def _face_planes(faces) -> list[np.ndarray]:
    # C planes (6, r, s) from a list of them or from one array (6, r, s, C) or (6, r, s)
    if isinstance(faces, (list, tuple)):
        return [np.asarray(p) for p in faces]
    f = np.asarray(faces)
    return [f[..., ci] for ci in range(f.shape[-1])] if f.ndim == 4 else [f]


class CubeProjector:
    """Cube-map projection, face by face and block of rows by block of rows.

    Each face texel ``(c, r)`` has the canonical direction ``v = (b(c), b(r), 1)``
    mapped to the world by the face matrix ``M_f``
    (:func:`shbake.core.layouts.cube_face_matrices`), and
    ``Y(M_f u) = T_f Y(u)`` exactly.  On the canonical face the basis is a
    polynomial in ``(b(c), b(r))`` over ``|v|^D`` (see ``_cube_tables``), so a
    face contributes through the Chebyshev moments
    ``Σ F · ΔΩ · |v|^-D · T_a(b(c)) T_b(b(r))`` of two parities.

    Per texel row ``r`` the weights and the column polynomials of both parities
    form one kernel ``K_r`` (``s × (2n-1)``): a block of rows is converted to
    float64 once, in a cache-sized buffer, and reduced to per-row sums
    ``F_r · K_r`` by one row-batched matrix product; :meth:`result` contracts
    the rows with ``T_b(b(r))``.  The weights are even in ``b(c)`` and
    ``b(r)``, so kernels are computed for half the columns and half the rows
    (row ``s-1-r`` uses ``K_r``), and :meth:`add_faces` puts rows ``r`` and
    ``s-1-r`` of all six faces and all channels through one product (rows
    of one face, :meth:`add_face_rows`, share no kernel: there each parity's
    weights multiply the block before one product with ``T_a(b(c))``).
    Kernels are cached per ``(size, order)`` up to 48 MiB (faces up to 1024
    at order 6) and otherwise computed per block, so the memory is
    ``O(s · n · C)`` plus a block.  The basis is taken at texel centres,
    weighted by exact texel solid angles.  (Folding the mirror symmetry into
    the data, to halve the product, costs more passes over the block than it
    saves: measured slower here at orders 3 and 6.)
    """

    def __init__(self, size: int, order: int, layout: str = "cube-strip"):
        self.size = int(size)
        self.order = check_order(order)
        self.layout = layout
        if self.size < 1:
            raise ValueError(f"empty cube face ({size})")
        self._t = _cube_tables(self.size, self.order)
        self._transforms = _face_transforms(layout, self.order)
        self._sums = None

    def reset(self, channels: int) -> None:
        """Start a new map with ``channels`` channels."""
        # per-row sums F_r · K_r: [row, face, channel, kernel column]
        self._sums = np.zeros((self.size, 6, channels, self._t.ncols))
        self._done = np.zeros((6, self.size), dtype=bool)

    def _start(self, channels: int) -> None:
        if self._sums is None or self._sums.shape[2] != channels:
            self.reset(channels)

    def _reduce(self, kernel: np.ndarray, groups, buf: np.ndarray) -> np.ndarray:
        # groups: G lists of C arrays (faces, r, s) whose rows share the kernel rows;
        # returns the sums [row, (group, face, channel), kernel column]
        ng, nc, (nf, r, s) = len(groups), len(groups[0]), groups[0][0].shape
        blk = buf[: ng * nf * nc * r * s].reshape(ng, nf, nc, r, s)
        for g, planes in enumerate(groups):
            for ci, p in enumerate(planes):
                blk[g, :, ci] = p  # float64 conversion
        return np.matmul(blk.reshape(-1, r, s).transpose(1, 0, 2), kernel.transpose(0, 2, 1))

    def _spans(self, start: int, end: int, step: int) -> list[tuple[int, int]]:
        # blocks of rows start .. end-1 of at most `step` rows, each within one half
        half = self._t.half
        return [
            (i0, min(a1, i0 + step))
            for a0, a1 in ((start, min(end, half)), (max(start, half), end))
            for i0 in range(a0, a1, step)
        ]

    def _table_rows(self, table, i0: int, i1: int) -> np.ndarray:
        # rows i0 .. i1-1 of `table` (kernel_rows or weights); the bottom half runs over
        # the table rows backwards
        s, half = self.size, self._t.half
        return table(i0, i1) if i0 < half else table(s - i1, s - i0)[::-1]

    @_single_blas_thread
    def add_face_rows(self, face: int, start: int, rows) -> None:
        """Accumulate rows ``start ..`` of face ``face`` (0..5, +X -X +Y -Y +Z -Z).

        ``rows`` is ``(r, s, C)`` or a list of ``C`` planes ``(r, s)``, in the
        orientation :func:`shbake.core.layouts.split_cube` returns for the layout.
        Rows of one face share no kernel, so here each parity's weights multiply
        the block and one matrix product with ``T_a(b(c))`` follows (prefer
        :meth:`add_rows` when the same rows of all six faces are at hand).
        """
        planes = as_planes(rows)
        nrows, width = planes[0].shape
        s, t = self.size, self._t
        if width != s or start < 0 or start + nrows > s:
            raise ValueError(f"rows {start}..{start + nrows - 1} do not fit a {s}² face")
        c, npar = len(planes), len(t.degrees)
        self._start(c)
        step = max(1, min(_CUBE_BLOCK_VALUES, _GEMM_MNK // self.order) // (npar * c * s))
        spans = self._spans(start, start + nrows, step)

        def state():
            buf = np.empty((c, min(step, nrows), s))
            return buf, np.empty((npar, c) + buf.shape[1:])

        def work(i, bufs):
            (i0, i1), (buf, weighted) = spans[i], bufs
            w = self._table_rows(t.weights, i0, i1)
            r = i1 - i0
            for ci, p in enumerate(planes):
                buf[ci, :r] = p[i0 - start : i1 - start]  # float64 conversion
            g = weighted[:, :, :r]
            np.multiply(buf[None, :, :r], w.transpose(1, 0, 2)[:, None], out=g)
            sums = (g.reshape(-1, s) @ t.cheb).reshape(npar, c, r, -1)  # [p, c, row, a]
            for k, (p, deg) in enumerate(t.degrees.items()):
                self._sums[i0:i1, face, :, t.cols[p]] = sums[k, :, :, : deg + 1].transpose(1, 0, 2)

        _run_blocks(len(spans), work, state, nrows * s * c * npar * self.order, t.ncols >= 8)
        self._done[face, start : start + nrows] = True

    @_single_blas_thread
    def add_rows(self, start: int, rows) -> None:
        """Accumulate rows ``start ..`` of all six faces: ``C`` planes ``(6, r, s)``.

        ``rows`` may also be one array ``(6, r, s, C)``, faces as :meth:`add_faces`.

        The same rows of every face share their kernels: a huge strip read as
        rows ``f·s + start ..`` of each face ``f`` costs one kernel per row,
        where :meth:`add_face_rows` weights every face's rows separately.
        """
        planes = _face_planes(rows)
        s, t = self.size, self._t
        nrows = planes[0].shape[1]
        if any(p.shape != (6, nrows, s) for p in planes) or start < 0 or start + nrows > s:
            raise ValueError(f"rows {start}..{start + nrows - 1} of six {s}² faces expected")
        c = len(planes)
        self._start(c)
        step = max(1, _CUBE_BLOCK_VALUES // (6 * c * s))
        spans = self._spans(start, start + nrows, step)

        def work(i, buf):
            i0, i1 = spans[i]
            kernel = self._table_rows(t.kernel_rows, i0, i1)
            part = [[p[:, i0 - start : i1 - start] for p in planes]]
            self._sums[i0:i1] = self._reduce(kernel, part, buf).reshape(i1 - i0, 6, c, -1)

        def state():
            return np.empty(6 * c * min(step, nrows) * s)

        _run_blocks(len(spans), work, state, 6 * nrows * s * c * t.ncols, t.ncols >= 8)
        self._done[:, start : start + nrows] = True

    @_single_blas_thread
    def add_faces(self, faces) -> None:
        """Accumulate whole faces: ``C`` planes of shape ``(6, s, s)`` or ``(6, s, s, C)``."""
        faces = _face_planes(faces)
        s, t = self.size, self._t
        if any(p.shape != (6, s, s) for p in faces):
            raise ValueError(f"faces of shape (6, {s}, {s}) expected")
        c = len(faces)
        self._start(c)
        h = s // 2
        step = max(1, _CUBE_BLOCK_VALUES // (12 * c * s))
        spans = [(i0, min(h, i0 + step)) for i0 in range(0, h, step)]

        def state():
            return np.empty(12 * c * max(1, min(step, h)) * s)

        def work(i, buf):  # rows i and s-1-i of every face share K_i
            i0, i1 = spans[i]
            j0, j1 = s - 1 - i0, s - 1 - i1
            top, bottom = [p[:, i0:i1] for p in faces], [p[:, j0:j1:-1] for p in faces]
            sums = self._reduce(t.kernel_rows(i0, i1), [top, bottom], buf)
            sums = sums.reshape(i1 - i0, 2, 6, c, -1)
            self._sums[i0:i1], self._sums[j0:j1:-1] = sums[:, 0], sums[:, 1]

        _run_blocks(len(spans), work, state, 6 * s * s * c * t.ncols, t.ncols >= 8)
        if s % 2:  # the middle row
            middle = [[p[:, h : h + 1] for p in faces]]
            sums = self._reduce(t.kernel_rows(h, h + 1), middle, state())
            self._sums[h] = sums.reshape(6, c, -1)
        self._done[:] = True

    @_single_blas_thread
    def result(self) -> np.ndarray:
        """Coefficients in the world frame, shape ``(n², C)``, float64."""
        if self._sums is None:
            raise ValueError("no rows were added")
        if not self._done.all():
            raise ValueError(f"{int((~self._done).sum())} face rows were never added")
        t, n = self._t, self.order
        s, _, c, nk = self._sums.shape
        mom = (t.cheb.T @ self._sums.reshape(s, -1)).reshape(n, 6, c, nk)  # [b, f, c, j]
        canon = np.zeros((n * n, 6, c))
        for p, (ks, q) in t.polys.items():
            d = t.degrees[p] + 1
            m = mom[:d, :, :, t.cols[p]].transpose(3, 0, 1, 2).reshape(d * d, 6 * c)  # [(a, b), ..]
            canon[ks] = (q.reshape(len(ks), d * d) @ m).reshape(len(ks), 6, c)
        return self._transforms @ canon.transpose(1, 0, 2).reshape(-1, c)


def project_cube(image: np.ndarray, order: int, layout: str = "cube-strip") -> np.ndarray:
    """Project a cube map onto real SH of ``order``.

    Parameters
    ----------
    image : ndarray or list of planes
        ``(H, W, C)``, or ``C`` planes ``(H, W)``, for ``"cube-strip"``,
        ``"cross-h"`` or ``"cross-v"``;
        ``(6, s, s, C)`` for ``"faces"`` (faces in +X, -X, +Y, -Y, +Z, -Z
        order, OpenGL orientation).
    order : int
        ``n``; bands ``0 .. n-1``.
    layout : str
        One of :data:`shbake.core.layouts.CUBE_LAYOUTS`.

    Returns
    -------
    ndarray, shape ``(n², C)``, float64
        ``Σ_texels L · Y_lm(centre) · ΔΩ_texel`` with exact texel solid angles.
    """
    n = check_order(order)
    if layout == "faces":
        faces = split_cube(np.asarray(image), layout)
        if faces.ndim == 3:
            faces = faces[..., None]
        faces_c = [faces[..., ci] for ci in range(faces.shape[-1])]
    else:
        faces_c = [split_cube(p, layout) for p in as_planes(image)]  # C × (6, s, s)
    proj = CubeProjector(faces_c[0].shape[1], n, layout)
    proj.reset(len(faces_c))
    with one_blas_thread():  # one limit for both calls
        proj.add_faces(faces_c)
        return proj.result()
