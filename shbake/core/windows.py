"""Windows and deringing: per-band windows, the automatic window, the minimum over the sphere.

Everything is float64 numpy in the conventions of :mod:`shbake.conventions`:
real orthonormal SH with the Condon–Shortley phase, flat index
``k = l² + l + m``, coefficient arrays ``(n², C)``, world frame +y up and the
cell-centred lat-long / cube layouts of :mod:`shbake.core.layouts`.

Band windows ``h_l`` (Sloan 2008, 2017) multiply the irradiance
coefficients, ``E_lm = h_l A_l L_lm``; the automatic window is the weakest of
a family that makes the reconstruction non-negative over the whole sphere,
found with the certified minimum search :func:`min_irradiance`.

The ``optimal`` choice is not a window: :func:`optimal_nonnegative` finds the
order-n irradiance function that is non-negative over the whole sphere and
closest in L² to the projected irradiance (a small quadratic programme per
channel), and :func:`apply_window` turns any ``window`` record, this one
included, into the irradiance coefficients it stands for.

References
----------
- Sloan, P.-P. (2008). Stupid Spherical Harmonics (SH) Tricks. GDC 2008
  (section "Windowing").
- Sloan, P.-P. (2017). Deringing Spherical Harmonics. SIGGRAPH Asia 2017
  Technical Briefs.
- Lawson, C. L. & Hanson, R. J. (1974/1995). Solving Least Squares Problems,
  ch. 23 (NNLS), SIAM — the dual of the projection onto ``{E(n_j) ≥ 0}``.
- Hettich, R. & Kortanek, K. O. (1993). Semi-infinite programming: theory,
  methods, and applications. SIAM Review 35(3) — exchange (cutting-plane)
  methods for constraints over a continuum.
"""

from __future__ import annotations

import functools
import hashlib
import math

import numpy as np

from shbake.conventions import WINDOW_CHOICES, order_of
from shbake.core.basis import sh_eval
from shbake.core.lobe import (
    _check_bands,
    apply_band_factors,
    cosine_lobe_factors,
    expand_bands,
    radiance_to_irradiance,
)
from shbake.errors import NumericalError, UsageError

__all__ = [
    "WINDOW_KINDS",
    "WINDOW_CHOICES",
    "window_factors",
    "auto_window",
    "resolve_window",
    "factors_of_record",
    "apply_window",
    "optimal_nonnegative",
    "OPTIMAL_METHOD",
    "min_irradiance",
    "fibonacci_sphere",
    "nnls",
    "NNLS_SOLVERS",
]

#: Window kinds accepted by :func:`window_factors`.
WINDOW_KINDS = ("none", "hann", "lanczos", "gauss")

#: ``method`` of the ``optimal`` window record.
OPTIMAL_METHOD = "closest non-negative (QP)"

_Y00 = 0.5 / math.sqrt(math.pi)

_WINDOW_DEFINITION = (
    "E_lm = h_l A_l L_lm; h_l per band (shbake.core.irradiance.window_factors); "
    "applies to irradiance and rendered maps, radiance is the raw projection"
)

_OPTIMAL_DEFINITION = (
    "E = argmin ||E - A L||_2 over order-n irradiance functions (bands with A_l != 0) "
    "with E >= 0 on the whole sphere, per channel; not a per-band factor: "
    "coefficients from shbake.core.windows.apply_window(record, radiance); "
    "radiance is the raw projection"
)

_OPTIMAL_SOLVER = (
    "dual NNLS (scipy.optimize.nnls, Lawson-Hanson active set) of E(n_j) >= margin * mean "
    "on a Fibonacci lattice; exchange: violated minima of min_irradiance added until the "
    "certified minimum >= -tolerance * mean"
)


#: :func:`auto_window` skips the refined search of a width whose lattice minimum already
#: fails, and :func:`optimal_nonnegative` its first search when every channel's does (the
#: same answers, fewer searches); off only to test that equivalence.
_LATTICE_PRECHECK = True


def window_factors(kind: str, order: int, width: float | None = None) -> np.ndarray:
    """Per-band window ``h_l`` (same for every ``m`` of a band), ``l = 0 .. order-1``.

    Every window has ``h_0 = 1``, so the mean (``E00 · Y00``) is unchanged, and
    decreases with ``l``; a larger ``width`` means less smoothing, and
    ``width = inf`` (or ``None``) is no window at all.  With ``w = width``:

    ``"none"``
        ``h_l = 1``.
    ``"hann"``
        ``h_l = (1 + cos(π l / w)) / 2`` for ``l < w``, else 0 — the Hanning
        window of Sloan 2008 ("Stupid SH Tricks", Windowing) and Sloan 2017;
        ``w`` is the first band that is cut entirely.
    ``"lanczos"``
        ``h_l = sin(π l / w) / (π l / w)`` for ``0 < l < w``, ``h_0 = 1``, else 0
        — Lanczos σ factors (Sloan 2008, 2017), same cut-off band ``w``.
    ``"gauss"``
        ``h_l = exp(-l (l + 1) / (2 w²))`` — the spherical Gaussian (heat)
        kernel; ``w`` is its width in bands (``h_l ≈ exp(-l²/2w²)``), and
        nothing is cut.  The ``l(l+1)`` form (the Laplace–Beltrami eigenvalue)
        is shbake's parameterisation of the Gaussian of Sloan 2017.

    Parameters
    ----------
    kind : {"none", "hann", "lanczos", "gauss"}
    order : int
        Bands ``n``.
    width : float, optional
        Window parameter ``w > 0`` as above; ignored for ``"none"``.

    Returns
    -------
    ndarray, shape ``(order,)``, float64
    """
    n = _check_bands(order)
    if kind not in WINDOW_KINDS:
        raise ValueError(f"window kind must be one of {WINDOW_KINDS}, got {kind!r}")
    if kind == "none" or width is None or math.isinf(width):
        return np.ones(n)
    w = float(width)
    if not w > 0:
        raise ValueError(f"window width must be positive, got {width!r}")
    return _window_inv(kind, n, 1.0 / w)


def _window_inv(kind: str, n: int, u: float) -> np.ndarray:
    """Window as a function of ``u = 1/width`` (``u = 0``: no window)."""
    l = np.arange(n, dtype=np.float64)  # noqa: E741
    if kind == "none" or u == 0.0:
        return np.ones(n)
    x = l * u  # l / w
    if kind == "hann":
        return np.where(x < 1.0, 0.5 * (1.0 + np.cos(math.pi * x)), 0.0)
    if kind == "lanczos":
        px = math.pi * x
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(px > 0, np.sin(px) / px, 1.0)
        return np.where(x < 1.0, s, 0.0)
    if kind == "gauss":
        return np.exp(-0.5 * l * (l + 1.0) * u * u)
    raise ValueError(f"window kind must be one of {WINDOW_KINDS}, got {kind!r}")


def auto_window(
    radiance_coeffs: np.ndarray,
    kind: str = "hann",
    *,
    irradiance: bool = True,
    tolerance: float = 0.0,
    rtol: float = 1e-4,
    scan_ratio: float = 1.03,
    grid: int = 4096,
) -> tuple[np.ndarray, float]:
    """The weakest window of ``kind`` that makes the reconstruction non-negative.

    Follows Sloan 2017 (Deringing Spherical Harmonics): among the windows
    :func:`window_factors` of one kind, find the largest ``width`` (least
    smoothing) for which ``min_n E(n) ≥ -tolerance · mean(E)`` in every colour
    channel, ``E`` being the windowed irradiance ``Σ h_l A_l L_lm Y_lm`` (or the
    windowed radiance ``Σ h_l L_lm Y_lm`` with ``irradiance=False``).

    The minimum over the sphere is not monotonic in the width (a hard
    cut-off can make a *narrower* hann window ring more), so a plain
    bisection can stop at the wrong crossing.  Instead, with ``u = 1/width``:

    1. no window (``u = 0``) is tried first;
    2. ``u`` is scanned from the weak end ``1/(16 n)`` towards the strong end
       (``u = 1`` for hann/lanczos, which keeps band 0 only; ``u = 10`` for
       gauss, where ``h_1 = e^-100``) in steps of ``scan_ratio``, with the
       lattice minimum of :func:`min_irradiance` (all widths in one matrix
       product); the first ``u`` that passes is confirmed with the refined
       minimum;
    3. the crossing between it and the previous (failing) scan point is
       bisected in ``log u`` with the refined minimum, keeping the feasible
       end, down to ``rtol``.

    The returned window therefore passes the refined minimum test, and no
    scanned wider window does.  (A width whose lattice minimum is already below
    the floor fails without the refined search: the refined minimum is never
    above it.)

    Parameters
    ----------
    radiance_coeffs : array_like, shape ``(n², C)`` or ``(n²,)``
        Radiance coefficients ``L_lm`` (:mod:`shbake.conventions`).
    kind : {"hann", "lanczos", "gauss", "none"}
        Window family (:func:`window_factors`); ``"none"`` returns ones, ``inf``.
    irradiance : bool
        Test the irradiance (default) or the radiance itself.
    tolerance : float
        Allowed negative part relative to the channel mean ``E00 · Y00``.
    rtol : float
        Relative precision of the width.
    scan_ratio : float
        Ratio of successive scanned widths.
    grid : int
        Fibonacci points of the minimum finder.

    Returns
    -------
    factors : ndarray, shape ``(n,)``
        ``h_l`` (``h_0 = 1``) to pass to :func:`radiance_to_irradiance`.
    width : float
        The window parameter of :func:`window_factors` (``inf``: no window needed).

    Raises
    ------
    ValueError
        If a channel's mean is negative, so that no window can help.
    """
    c = np.asarray(radiance_coeffs, dtype=np.float64)
    c2 = c.reshape(c.shape[0], -1)
    n = order_of(c2)
    nc = c2.shape[1]
    if kind not in WINDOW_KINDS:
        raise ValueError(f"window kind must be one of {WINDOW_KINDS}, got {kind!r}")
    if kind == "none":
        return np.ones(n), math.inf
    a = cosine_lobe_factors(n) if irradiance else np.ones(n)
    mean = c2[0] * a[0] * _Y00
    if np.any(mean < 0):
        raise ValueError("a channel has negative mean; no window makes it non-negative")
    floor = -tolerance * mean
    _, lattice = _grid_basis(int(grid), n)

    def feasible(u: float) -> bool:
        e = apply_band_factors(c2, a * _window_inv(kind, n, u))
        # the refined minimum is never above the lattice's (the lowest lattice point is a
        # seed, and a step is kept only if it goes lower): a lattice minimum below the
        # floor by more than the rounding of re-evaluating that point (|Y_k| < 2) fails
        # without the refined search
        slack = 2e-12 * np.abs(e).sum(axis=0)
        if _LATTICE_PRECHECK and np.any((lattice @ e).min(axis=0) < floor - slack):
            return False
        v, _ = min_irradiance(e, grid=grid)
        return bool(np.all(np.atleast_1d(v) >= floor))

    if feasible(0.0):
        return np.ones(n), math.inf
    u_strong = 1.0 if kind in ("hann", "lanczos") else 10.0
    u_weak = 1.0 / (16.0 * n)
    count = int(math.ceil(math.log(u_strong / u_weak) / math.log(scan_ratio))) + 1
    us = np.geomspace(u_weak, u_strong, count)
    # lattice minima of every scanned window at once: (G, n²) @ (n², U·C)
    _, y = _grid_basis(int(grid), n)
    h = np.stack([_window_inv(kind, n, u) for u in us])  # (U, n)
    fac = np.repeat(h * a, 2 * np.arange(n) + 1, axis=1)  # (U, n²)
    e_all = (fac.T[:, :, None] * c2[:, None, :]).reshape(n * n, -1)
    gmin = (y @ e_all).min(axis=0).reshape(len(us), nc)
    ok = np.all(gmin >= floor, axis=1)
    u_bad, u_ok = 0.0, None
    for j in np.flatnonzero(ok):
        if feasible(float(us[j])):
            u_ok = float(us[j])
            u_bad = float(us[j - 1]) if j > 0 else 0.0
            break
    if u_ok is None:  # only band 0 left and still failing: rounding; return the strongest
        return _window_inv(kind, n, u_strong), 1.0 / u_strong
    while u_ok - u_bad > rtol * u_ok:
        # geometric bisection; halving while the failing end is u = 0
        mid = math.sqrt(u_bad * u_ok) if u_bad > 0 else 0.5 * u_ok
        if feasible(mid):
            u_ok = mid
        else:
            u_bad = mid
    return _window_inv(kind, n, u_ok), 1.0 / u_ok


def fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` nearly uniform unit vectors (Fibonacci lattice), shape ``(count, 3)``."""
    i = np.arange(count, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


@functools.lru_cache(maxsize=4)
def _grid_basis(count: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    pts = fibonacci_sphere(count)
    y = sh_eval(pts, order)
    pts.flags.writeable = False
    y.flags.writeable = False
    return pts, y


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (length 3), equal to :func:`numpy.cross` bit for bit
    (the same products and differences) without its per-call axis handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _tangents(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.zeros_like(p)
    use_x = np.abs(p[..., 0]) < 0.9
    a[use_x, 0] = 1.0
    a[~use_x, 1] = 1.0
    t1 = a - np.sum(a * p, axis=-1, keepdims=True) * p
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, cross3(p, t1)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _refine_step(p, fp, h, coef, order, h0, h_min):
    """One step of :func:`_refine` for seeds ``p`` (S, 3) at values ``fp`` with steps ``h``.

    The best of the current point, the 3×3 stencil around it and the Newton
    point: new points, values and steps.
    """
    t1, t2 = _tangents(p)
    off = h[:, None, None] * _STENCIL[None, 1:]  # (S, 8, 2): the centre is known
    q = _normalize(p[:, None] + off[..., :1] * t1[:, None] + off[..., 1:] * t2[:, None])
    fq = np.empty((len(p), 9))
    fq[:, 0] = fp
    fq[:, 1:] = np.einsum("skn,sn->sk", sh_eval(q, order), coef)
    hh = h * h
    gx = (fq[:, 1] - fq[:, 2]) / (2 * h)
    gy = (fq[:, 3] - fq[:, 4]) / (2 * h)
    hxx = (fq[:, 1] - 2 * fp + fq[:, 2]) / hh
    hyy = (fq[:, 3] - 2 * fp + fq[:, 4]) / hh
    hxy = (fq[:, 5] - fq[:, 6] - fq[:, 7] + fq[:, 8]) / (4 * hh)
    det = hxx * hyy - hxy * hxy
    pd = (hxx > 0) & (det > 0)
    safe = np.where(pd, det, 1.0)
    sx = np.where(pd, -(hyy * gx - hxy * gy) / safe, 0.0)
    sy = np.where(pd, -(hxx * gy - hxy * gx) / safe, 0.0)
    gn = np.hypot(gx, gy)
    sd = ~pd & (gn > 0)
    gsafe = np.where(gn > 0, gn, 1.0)
    sx = np.where(sd, -gx / gsafe * 2 * h, sx)
    sy = np.where(sd, -gy / gsafe * 2 * h, sy)
    sn = np.hypot(sx, sy)
    smax = 4.0 * h0
    scale = np.where(sn > smax, smax / np.where(sn > 0, sn, 1.0), 1.0)
    sx, sy, sn = sx * scale, sy * scale, sn * scale
    pn = _normalize(p + sx[:, None] * t1 + sy[:, None] * t2)
    fn = np.einsum("sn,sn->s", sh_eval(pn, order), coef)
    allf = np.concatenate([fq, fn[:, None]], axis=1)
    allp = np.concatenate([p[:, None], q, pn[:, None]], axis=1)
    best = np.argmin(allf, axis=1)
    idx = np.arange(len(p))
    took_newton = best == 9
    took_stencil = (best > 0) & (best < 9)
    newh = np.where(
        took_newton,
        np.clip(0.5 * sn, h_min, h),
        np.where(took_stencil, h, np.maximum(h_min, 0.25 * h)),
    )
    return allp[idx, best], allf[idx, best], newh


# 3×3 stencil in tangent coordinates, in units of the step h.
_STENCIL = np.array(
    [[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]],
    dtype=np.float64,
)


def _refine(p, coef, order, h0, iters, atol=0.0, h_min=1e-6, freeze=False):
    """Finite-difference Newton in the tangent plane, safeguarded, vectorised over seeds.

    ``p`` (S, 3) start points, ``coef`` (S, n²) the function of each seed.
    Stops after ``iters`` steps, when every step is at ``h_min``, or when no
    seed improves by more than ``atol`` in a step.  With ``freeze``, a seed
    whose step has reached ``h_min`` (its point known to 1e-6 rad, its value
    to ``~κ·1e-12``) is no longer stepped, so many seeds cost little more
    than the slowest ones.
    """
    p = np.array(p, dtype=np.float64)
    fp = np.einsum("sn,sn->s", sh_eval(p, order), coef)
    h = np.full(len(p), h0)
    live = np.arange(len(p))
    for _ in range(iters):
        fpl = fp[live]
        q, newf, newh = _refine_step(p[live], fpl, h[live], coef[live], order, h0, h_min)
        gain = np.max(fpl - newf) if len(live) else 0.0
        p[live], fp[live], h[live] = q, newf, newh
        if freeze:
            live = live[newh > h_min]
        if np.all(h <= h_min) or gain <= atol:
            break
    return fp, p


def _sphere_minima(
    c2: np.ndarray,
    grid: int,
    seeds: int,
    iterations: int,
    lowest: int = 0,
    freeze: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Refined low points of each channel of ``f = Σ c_k Y_k``: values (C, S), dirs (C, S, 3).

    The search of :func:`min_irradiance` without the final choice: the
    ``seeds`` lowest lattice points of each channel at least two lattice
    spacings apart, then the ``lowest`` lowest lattice points whatever their
    spacing, each refined by :func:`_refine`.
    """
    n = order_of(c2)
    nc = c2.shape[1]
    pts, y = _grid_basis(int(grid), n)
    vals = y @ c2  # (G, C)
    spacing = math.sqrt(4.0 * math.pi / grid)
    pool = min(len(pts), max(8 * seeds, 64))
    order_idx = np.argsort(vals, axis=0)[:pool]  # (pool, C)
    cos_sep = math.cos(2.0 * spacing)
    seed_idx = np.empty((nc, seeds), dtype=np.int64)
    for ch in range(nc):  # greedy: well-separated low points (small loops, not per pixel)
        cand = order_idx[:, ch]
        chosen = [cand[0]]
        for i in cand[1:]:
            if len(chosen) == seeds:
                break
            if np.all(pts[chosen] @ pts[i] < cos_sep):
                chosen.append(i)
        chosen += [chosen[0]] * (seeds - len(chosen))
        seed_idx[ch] = chosen
    lowest = min(int(lowest), len(pts))
    if lowest > 0:
        low = np.argsort(vals, axis=0)[:lowest] if lowest > pool else order_idx[:lowest]
        seed_idx = np.concatenate([seed_idx, low.T], axis=1)
    ns = seed_idx.shape[1]
    p0 = pts[seed_idx.reshape(-1)]
    coef = np.repeat(c2.T, ns, axis=0)  # (C*seeds, n²)
    atol = 1e-14 * float(np.max(np.abs(vals))) if vals.size else 0.0
    fv, pv = _refine(p0, coef, n, 0.5 * spacing, iterations, atol=atol, freeze=freeze)
    return fv.reshape(nc, ns), pv.reshape(nc, ns, 3)


def min_irradiance(
    coeffs: np.ndarray,
    *,
    grid: int = 4096,
    seeds: int = 6,
    iterations: int = 30,
    lowest: int = 0,
    freeze: bool = False,
) -> tuple[np.ndarray | float, np.ndarray]:
    """Global minimum over the sphere of ``f(d) = Σ c_k Y_k(d)``, per channel.

    A Fibonacci lattice of ``grid`` directions (spacing ≈ ``√(4π/grid)``,
    3.2° for 4096, fine against the ≥ 2π/15 ≈ 24° period of band 15)
    gives the coarse minimum; the ``seeds`` lowest lattice points of each
    channel that are at least two spacings apart are then refined by a
    safeguarded finite-difference Newton iteration in the tangent plane
    (3×3 stencil, step shrinking to 1e-6 rad; steepest descent where the
    Hessian is not positive definite; a step is kept only if it lowers
    ``f``).  The result is never above the lattice minimum.

    A function with a broad, nearly flat bottom (many shallow minima a few
    degrees apart, as the closest non-negative fit of
    :func:`optimal_nonnegative` has where it touches zero) needs more: the
    two-spacing separation can drop the lattice point next to a narrow dip
    because a slightly lower one lies 4° away.  ``lowest`` adds that many of
    the lowest lattice points as further seeds, however close together.

    Parameters
    ----------
    coeffs : array_like, shape ``(n², C)`` or ``(n²,)``
        SH coefficients (irradiance ``E_lm``, or a luminance combination),
        :mod:`shbake.conventions`.
    grid, seeds, iterations : int
        Lattice size, starting points per channel, refinement steps.
    lowest : int
        Further starting points: the lowest lattice points, unseparated.
    freeze : bool
        Stop stepping each seed once its step is at 1e-6 rad (cheaper with
        many seeds; the default steps every seed until all have converged).

    Returns
    -------
    value : float or ndarray ``(C,)``
        The minimum (per channel for 2-D input).
    direction : ndarray ``(3,)`` or ``(C, 3)``
        Where it is attained, a unit vector in the world frame.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    flat = c.ndim == 1
    c2 = c.reshape(c.shape[0], -1)
    nc = c2.shape[1]
    fv, pv = _sphere_minima(c2, grid, seeds, iterations, lowest, freeze)
    best = np.argmin(fv, axis=1)
    value = fv[np.arange(nc), best]
    direction = pv[np.arange(nc), best]
    if flat:
        return float(value[0]), direction[0]
    return value, direction


# --------------------------------------------------------------------------- optimal fit


def _free_mask(order: int, irradiance: bool) -> np.ndarray:
    """Coefficients the fit may use: bands with ``A_l ≠ 0`` (``l = 0, 1`` and even ``l``)."""
    if not irradiance:
        return np.ones(order * order, dtype=bool)
    return expand_bands(cosine_lobe_factors(order)) != 0.0


def _channel_scale(e: np.ndarray) -> float:
    """What the tolerance is relative to: the mean ``E00 · Y00``, else the RMS over the sphere."""
    mean = float(e[0]) * _Y00
    if mean > 0.0:
        return mean
    return float(np.linalg.norm(e)) / math.sqrt(4.0 * math.pi)


#: The NNLS solvers :func:`optimal_nonnegative` may use: ``scipy`` (the default, what
#: ``--window optimal`` records) and ``numpy`` (:func:`nnls`: the same algorithm without
#: scipy's import, ~0.2–0.7 s in a fresh process; the ringing advice's fit uses it).
NNLS_SOLVERS = ("scipy", "numpy")
_SOLVER_NAMES = {"scipy": "scipy.optimize.nnls", "numpy": "shbake.core.windows.nnls"}


def _nnls_solver(name: str):
    if name == "scipy":
        from scipy.optimize import nnls as solve  # here: scipy costs ~0.2 s at start-up

        return solve
    if name == "numpy":
        return nnls
    raise ValueError(f"NNLS solver must be one of {NNLS_SOLVERS}, got {name!r}")


def _fit_channels(e2, free, lattice, floors, margins, search, max_iterations, solver="scipy"):
    """The exchange method, every channel of ``e2`` (n², C) in lockstep.

    Each channel has its own constraint normals and QP; the minimum searches
    of the channels still running are batched into one call.  Returns per
    channel lists: fits ``x``, QP solves, certified minima, active normals,
    their multipliers, and the number of constraint normals of the last QP.
    """
    nnls_solve = _nnls_solver(solver)
    n = order_of(e2)
    nc = e2.shape[1]
    g0 = sh_eval(lattice, n)[:, free]  # (m, p): constraint rows Y_f(n_j)
    # E ≥ margin is u = x - (margin/Y00)·ê00 ≥ 0: the same cone, shifted target
    shifts, targets = [], []
    for ch in range(nc):
        shift = np.zeros(n * n)
        shift[0] = margins[ch] / _Y00
        shifts.append(shift)
        targets.append((e2[:, ch] - shift)[free])
    normals = [lattice] * nc
    rows = [g0] * nc
    xs = [None] * nc
    lams = [None] * nc
    mins = [0.0] * nc
    its = [0] * nc
    running = list(range(nc))
    while running:
        for ch in running:
            its[ch] += 1
            # dual of  min ½|u - t|²  s.t.  G u ≥ 0:  u = t + Gᵀλ,  min_{λ ≥ 0} |Gᵀλ + t|²
            try:
                lam, _ = nnls_solve(rows[ch].T, -targets[ch], maxiter=max(10 * len(rows[ch]), 1000))
            except RuntimeError as exc:  # Lawson–Hanson iteration limit
                msg = f"--window optimal: the QP did not converge ({exc})"
                raise NumericalError(msg) from None
            x = shifts[ch].copy()
            x[free] += targets[ch] + rows[ch].T @ lam
            xs[ch], lams[ch] = x, lam
        fv, pv = _sphere_minima(np.stack([xs[ch] for ch in running], axis=1), **search)
        still = []
        for k, ch in enumerate(running):
            mins[ch] = float(fv[k].min())
            bad = fv[k] < floors[ch]
            new = _distinct(pv[k][bad], fv[k][bad])
            # drop repeats (a seed that converged onto a normal already in the set)
            new = new[np.max(new @ normals[ch].T, axis=1) < math.cos(1e-9)]
            if len(new) and its[ch] < max_iterations:
                normals[ch] = np.concatenate([normals[ch], new])
                rows[ch] = np.concatenate([rows[ch], sh_eval(new, n)[:, free]])
                still.append(ch)
        running = still
    support = [normals[ch][lams[ch] > 0.0] for ch in range(nc)]
    mult = [lams[ch][lams[ch] > 0.0] for ch in range(nc)]
    return xs, its, mins, support, mult, [len(v) for v in normals]


def nnls(a: np.ndarray, b: np.ndarray, maxiter: int | None = None) -> tuple[np.ndarray, float]:
    """``argmin_{x ≥ 0} |A x - b|₂`` and the residual norm, by Lawson–Hanson's active set.

    The algorithm NNLS of Lawson & Hanson (1974/1995, ch. 23), as
    :func:`scipy.optimize.nnls` runs it (the same ``A x`` and residual to rounding,
    and ``x`` where it is unique; here in numpy so that a bake need not import
    scipy, ~0.2–0.7 s in a fresh process): start from ``x = 0`` with
    every variable held at its bound; repeatedly free the variable of largest
    gradient ``w = Aᵀ(b - A x)``, solve the least-squares problem on the free
    set, and, while that solution is not positive, step back to the boundary
    and hold the variables that reached zero.  Stops when no held variable has
    ``w_j > tol`` (``tol = 10 ε max(m, n) ‖A‖₁ ‖b‖∞``); the KKT conditions
    ``x ≥ 0``, ``w ≤ 0`` where ``x = 0``, ``w = 0`` where ``x > 0`` then hold to
    rounding.  A variable whose own least-squares value is not positive when
    freed is held again at once (the classical guard against cycling on
    rounding).  Raises ``RuntimeError`` after ``maxiter`` (default ``3 n``)
    outer iterations.

    Parameters
    ----------
    a : array_like ``(m, n)``
    b : array_like ``(m,)``
    maxiter : int, optional

    Returns
    -------
    x : ndarray ``(n,)``, ``x ≥ 0``
    rnorm : float, ``|A x - b|₂``
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64).reshape(-1)
    m, n = a.shape
    if b.shape != (m,):
        raise ValueError(f"b has {b.size} entries for {m} rows")
    maxiter = 3 * n if not maxiter else int(maxiter)
    eps = np.finfo(np.float64).eps
    norm_a = float(np.abs(a).sum(axis=0).max(initial=0.0))
    tol = 10.0 * eps * max(m, n) * max(norm_a * float(np.abs(b).max(initial=0.0)), 1e-300)
    x = np.zeros(n)
    free = np.zeros(n, dtype=bool)
    skip = np.zeros(n, dtype=bool)  # freed, not positive on its own: held until x moves
    w = a.T @ b
    steps = 0
    while True:
        cand = np.where(free | skip, -np.inf, w)
        j = int(np.argmax(cand)) if n else 0
        if not (n and cand[j] > tol):
            break
        steps += 1
        if steps > maxiter:
            raise RuntimeError(f"NNLS: no convergence in {maxiter} iterations")
        free[j] = True
        idx = np.flatnonzero(free)
        z = np.linalg.lstsq(a[:, idx], b, rcond=None)[0]
        if z[np.searchsorted(idx, j)] <= 0.0:
            free[j], skip[j] = False, True
            continue
        while idx.size and np.any(z <= 0.0):
            # step from x towards z until the first free variable reaches 0; hold those at 0
            q = np.flatnonzero(z <= 0.0)
            xq = x[idx[q]]
            ratio = xq / (xq - z[q])
            k = int(np.argmin(ratio))
            x[idx] += ratio[k] * (z - x[idx])
            x[idx[q[k]]] = 0.0
            held = idx[x[idx] <= 0.0]
            free[held] = False
            x[held] = 0.0
            idx = np.flatnonzero(free)
            z = np.linalg.lstsq(a[:, idx], b, rcond=None)[0] if idx.size else z[:0]
        x[:] = 0.0
        x[idx] = z
        skip[:] = False
        w = a.T @ (b - a @ x)
    return x, float(np.linalg.norm(a @ x - b))


def _distinct(p: np.ndarray, v: np.ndarray, angle: float = 1e-4) -> np.ndarray:
    """Points ``p``, lowest ``v`` first, without those within ``angle`` rad of a kept one."""
    keep: list[int] = []
    cos_a = math.cos(angle)
    for i in np.argsort(v):
        if not keep or np.max(p[keep] @ p[i]) < cos_a:
            keep.append(int(i))
    return p[keep]


def optimal_nonnegative(
    irradiance_coeffs: np.ndarray,
    *,
    tolerance: float = 1e-9,
    margin: float = 1e-7,
    irradiance: bool = True,
    grid: int = 4096,
    seeds: int = 32,
    lowest: int = 256,
    iterations: int = 30,
    max_iterations: int = 60,
    solver: str = "scipy",
) -> tuple[np.ndarray, dict]:
    """The closest non-negative order-n irradiance function, per channel.

    Among order-n SH functions ``E ≥ 0`` on the whole sphere, take the one
    closest to the projected irradiance ``Ê = Σ Ê_lm Y_lm`` (``Ê_lm = A_l L_lm``)
    in the solid-angle L² norm.  The true irradiance minus ``Ê`` is
    orthogonal to the order-n span, so this is also the non-negative function
    closest to the *true* irradiance, and in the orthonormal basis it is the
    Euclidean projection of the coefficient vector onto the convex cone
    ``{x : Σ x_k Y_k(n) ≥ 0 ∀ n}``.  The fit lives in the span of irradiance
    functions: bands with ``A_l = 0`` (odd ``l ≥ 3``) stay 0.

    Method (exact QP, then whole-sphere exchange):

    1. Constraints ``E(n_j) ≥ δ`` at the Fibonacci lattice of ``grid``
       normals, ``δ = margin · mean`` (see below).  With ``d`` the constant
       function ``δ`` (``δ/Y00`` in band 0) and ``u = x − d``, the QP is
       ``min ½|u − t|²`` s.t. ``G u ≥ 0`` with ``t = Ê − d`` and rows
       ``G_j = Y_f(n_j)`` (``f``: the free coefficients), whose Lagrange
       dual is ``min_{λ ≥ 0} |Gᵀλ + t|²`` with ``u = t + Gᵀλ`` — a
       non-negative least-squares problem, solved exactly (to rounding) by
       Lawson–Hanson's active-set NNLS (:func:`scipy.optimize.nnls`; :func:`nnls`
       with ``solver="numpy"``).  NNLS's
       optimality conditions are the QP's KKT conditions: ``λ ≥ 0``,
       ``G u ≥ 0``, ``λ_j (G u)_j = 0``.
    2. The refined low points of the fit (the search of
       :func:`min_irradiance` with ``seeds`` separated and ``lowest``
       unseparated starting points: the fit's minimum is a broad, nearly
       flat bottom with shallow dips a few degrees apart, which the default
       six seeds miss) that lie below ``-tolerance · mean`` are added as new
       constraint normals (one per 1e-4 rad) and step 1 is repeated, until
       the certified minimum — the same search — is ``≥ -tolerance · mean``.
       About 2–10 QP solves (a violated dip shrinks ~5× per solve).

    Every constraint set is a relaxation of the whole-sphere problem, so a
    fit that is feasible on the whole sphere is its optimum.  The returned
    multipliers are the certificate: ``x − Ê = Σ λ_j Y_f(n_j)`` with
    ``λ_j > 0`` only where ``E(n_j) = δ``, hence ``(y − x)·(x − Ê) ≥ 0`` for
    every ``y ≥ δ`` of the span: ``x`` is the projection onto ``{E ≥ δ}``.

    The margin ``δ`` (default ``1e-7`` of the mean) keeps the shallow dips a
    search can miss above zero; since ``{E ≥ δ} = {E ≥ 0} + d`` and the
    projection is 1-Lipschitz, the fit differs from the projection onto
    ``{E ≥ 0}`` by at most ``2δ`` RMS over the sphere (``2e-7`` of the mean).

    If ``max_iterations`` is reached first, band 0 is raised by the
    remaining deficit (a constant, so the certified minimum becomes 0) and
    ``info["lifted"]`` says by how much.

    Parameters
    ----------
    irradiance_coeffs : array_like, shape ``(n², C)`` or ``(n²,)``
        ``Ê_lm`` (e.g. :func:`shbake.core.lobe.radiance_to_irradiance`).
    tolerance : float
        Allowed negative part relative to the channel mean ``Ê00 · Y00``
        (the RMS over the sphere for a channel whose mean is not positive).
    margin : float
        The constraints are ``E(n_j) ≥ margin · mean`` (same scale).
    irradiance : bool
        Keep the bands with ``A_l = 0`` at zero (default).  ``False`` fits any
        order-n function with every band free.
    grid, seeds, lowest, iterations : int
        Lattice size (initial constraints and minimum search), separated
        and unseparated starting points and refinement steps of the minimum
        search (:func:`min_irradiance`).
    max_iterations : int
        QP solves per channel before the band-0 fallback.
    solver : {"scipy", "numpy"}
        The NNLS of step 1: :func:`scipy.optimize.nnls` (default) or :func:`nnls`, the
        same Lawson–Hanson algorithm in numpy (no scipy import; what the ringing
        advice uses).  Their fits agree to the method's precision (the certified
        minimum, and ``2δ`` RMS), not bit for bit.

    Returns
    -------
    coeffs : ndarray, same shape as the input
        The fitted irradiance coefficients.  A channel that is already
        non-negative is returned unchanged (bit for bit).
    info : dict
        ``method``, ``solver``, ``tolerance``, ``margin``; per channel lists
        ``iterations`` (QP solves, 0 = unchanged), ``certified_minimum``
        (irradiance, :func:`min_irradiance` of the fit with the search
        above), ``mean`` (``Ê00 · Y00``), ``band0_change`` (relative change
        of ``E00``), ``rms_change`` (RMS of ``E − Ê`` over the sphere over
        the mean), ``lifted`` (fallback raise of the minimum, 0 normally),
        ``constraints`` (normals in the final QP); ``support`` and
        ``multipliers`` (per channel arrays ``(k, 3)`` and ``(k,)``: the
        active normals and their ``λ_j``, the optimality certificate).
    """
    c = np.asarray(irradiance_coeffs, dtype=np.float64)
    flat = c.ndim == 1
    c2 = c.reshape(c.shape[0], -1)
    n = order_of(c2)
    if not np.all(np.isfinite(c2)):
        raise NumericalError("--window optimal: non-finite coefficients")
    free = _free_mask(n, irradiance)
    lattice, lattice_basis = _grid_basis(int(grid), n)
    search = {"grid": int(grid), "seeds": int(seeds), "iterations": int(iterations)}
    search.update(lowest=int(lowest), freeze=True)
    out = c2.copy()
    nc = c2.shape[1]
    scales = [_channel_scale(c2[:, ch]) for ch in range(nc)]
    floors = [-float(tolerance) * v for v in scales]
    x0 = np.where(free[:, None], c2, 0.0)
    # a channel whose lattice minimum is below its floor (by more than the rounding of
    # re-evaluating it) is fitted whatever the refined search finds, and its minimum is
    # then the fit's: when every channel is such, the first search is not needed
    slack = 2e-12 * np.abs(x0).sum(axis=0)
    if _LATTICE_PRECHECK and np.all((lattice_basis @ x0).min(axis=0) < np.array(floors) - slack):
        mins = [-math.inf] * nc
    else:
        v0, _ = min_irradiance(x0, **search)
        mins = [float(v) for v in v0]
    its, ncons = [0] * nc, [0] * nc
    support = [np.zeros((0, 3))] * nc
    mult = [np.zeros(0)] * nc
    out[:] = x0
    todo = [ch for ch in range(nc) if mins[ch] < floors[ch]]
    if todo:
        res = _fit_channels(
            c2[:, todo],
            free,
            lattice,
            [floors[ch] for ch in todo],
            [float(margin) * scales[ch] for ch in todo],
            search,
            max_iterations,
            solver,
        )
        for k, ch in enumerate(todo):
            out[:, ch] = res[0][k]
            its[ch], mins[ch], support[ch], mult[ch], ncons[ch] = (r[k] for r in res[1:])
    lifts = [0.0] * nc
    for ch in range(nc):
        if mins[ch] < floors[ch]:  # iteration limit: raise by the deficit (a constant)
            lifts[ch] = -mins[ch]
            out[0, ch] += lifts[ch] / _Y00
            mins[ch] = float(min_irradiance(out[:, ch], **search)[0])
    d = out - c2
    with np.errstate(divide="ignore", invalid="ignore"):
        band0 = np.where(c2[0] != 0, d[0] / np.where(c2[0] != 0, c2[0], 1.0), d[0])
    rms = np.linalg.norm(d, axis=0) / math.sqrt(4.0 * math.pi)
    info = {
        "method": OPTIMAL_METHOD,
        "solver": _OPTIMAL_SOLVER.replace("scipy.optimize.nnls", _SOLVER_NAMES[solver]),
        "tolerance": float(tolerance),
        "margin": float(margin),
        "iterations": [int(v) for v in its],
        "certified_minimum": [float(v) for v in mins],
        "mean": [float(v) * _Y00 for v in c2[0]],
        "band0_change": [float(v) for v in band0],
        "rms_change": [float(r / sc) if sc > 0 else 0.0 for r, sc in zip(rms, scales, strict=True)],
        "lifted": [float(v) for v in lifts],
        "constraints": [int(v) for v in ncons],
        "support": [np.asarray(v) for v in support],
        "multipliers": [np.asarray(v) for v in mult],
    }
    return (out[:, 0] if flat else out.reshape(c.shape)), info


# Fits by radiance fingerprint, so that resolve_window + apply_window solve once.
_OPTIMAL_CACHE: dict[tuple, tuple[np.ndarray, dict]] = {}
_OPTIMAL_CACHE_SIZE = 8


def _optimal_cached(radiance: np.ndarray, tolerance: float, margin: float):
    """:func:`optimal_nonnegative` of ``A_l L_lm``, remembered for the last few radiances."""
    c = np.ascontiguousarray(radiance, dtype=np.float64)
    key = (c.shape, hashlib.sha256(c.tobytes()).hexdigest(), float(tolerance), float(margin))
    hit = _OPTIMAL_CACHE.get(key)
    if hit is None:
        hit = optimal_nonnegative(radiance_to_irradiance(c), tolerance=tolerance, margin=margin)
        hit[0].flags.writeable = False
        if len(_OPTIMAL_CACHE) >= _OPTIMAL_CACHE_SIZE:
            _OPTIMAL_CACHE.pop(next(iter(_OPTIMAL_CACHE)))
        _OPTIMAL_CACHE[key] = hit
    return hit


def _optimal_record(radiance: np.ndarray, tolerance: float = 1e-9, margin: float = 1e-7) -> dict:
    c = np.asarray(radiance, dtype=np.float64)
    if c.ndim == 1:
        c = c[:, None]
    _, info = _optimal_cached(c, tolerance, margin)
    return {
        "kind": "optimal",
        "parameter": None,
        "auto": False,
        "method": OPTIMAL_METHOD,
        "solver": info["solver"],
        "tolerance": info["tolerance"],
        "margin": info["margin"],
        "iterations": list(info["iterations"]),
        "certified_minimum": list(info["certified_minimum"]),
        "band0_change": list(info["band0_change"]),
        "rms_change": list(info["rms_change"]),
        "lifted": list(info["lifted"]),
        "definition": _OPTIMAL_DEFINITION,
    }


def resolve_window(kind: str | None, width: float | None, radiance: np.ndarray) -> dict:
    """The ``window`` record of coeffs.json for a window choice.

    Parameters
    ----------
    kind : str
        One of :data:`WINDOW_CHOICES`.  ``hann``, ``lanczos`` and ``gauss``
        need ``width`` (:func:`shbake.core.windows.window_factors`);
        ``auto`` (= ``auto-hann``), ``auto-lanczos`` and ``auto-gauss`` find
        the weakest window of that kind that makes the irradiance
        non-negative over the whole sphere in every channel
        (:func:`shbake.core.windows.auto_window`); ``optimal`` is the closest
        non-negative irradiance (:func:`optimal_nonnegative`), which is not
        a per-band window.
    width : float, optional
        The window parameter ``w`` (bands); ignored by ``none``, ``auto``
        and ``optimal``.
    radiance : array_like, shape ``(n², C)``
        Radiance coefficients (the auto window and the optimal fit are found
        on them).

    Returns
    -------
    dict
        For the band windows: ``kind`` (the family), ``parameter`` (the
        width; ``None`` means no window, an infinite width), ``factors``
        (``h_l``, ``n`` floats), ``auto`` (bool) and ``definition``.

        For ``optimal``: ``kind = "optimal"``, ``parameter = None``,
        ``auto = False``, **no** ``factors`` (the fit is not ``h_l A_l L_lm``:
        a caller that still multiplies by ``record["factors"]`` fails
        instead of silently writing the unfitted irradiance), ``method``
        (:data:`OPTIMAL_METHOD`), ``solver``, ``tolerance``, ``margin``, per channel
        ``iterations``, ``certified_minimum`` (irradiance), ``band0_change``
        (relative change of ``E00``), ``rms_change`` (RMS change over the
        sphere relative to the mean), ``lifted`` (0 unless the iteration
        limit was hit), and ``definition``.  The coefficients themselves are
        :func:`apply_window` ``(record, radiance)``, for every kind.

    Raises
    ------
    UsageError
        Unknown kind, or a missing or non-positive width.
    NumericalError
        ``auto`` on a map with a negative mean channel (no window can help);
        ``optimal`` on non-finite coefficients or a QP that fails.
    """
    c = np.asarray(radiance, dtype=np.float64)
    n = math.isqrt(c.shape[0])
    kind = (kind or "none").lower()
    if kind not in WINDOW_CHOICES:
        raise UsageError(f"unknown window {kind!r} (one of {', '.join(WINDOW_CHOICES)})")
    if kind == "optimal":
        return _optimal_record(c)
    auto = kind.startswith("auto")
    family = (kind.split("-", 1)[1] if "-" in kind else "hann") if auto else kind
    if auto:
        try:
            factors, w = auto_window(c, family)
        except ValueError as e:
            raise NumericalError(f"--window {kind}: {e}") from None
        param = None if math.isinf(w) else float(w)
    elif family == "none":
        factors, param = np.ones(n), None
    else:
        if width is None:
            raise UsageError(f"--window {family} needs --window-width (in bands, e.g. {n + 1})")
        if not (math.isfinite(width) and width > 0):
            raise UsageError(f"--window-width must be a positive number, got {width!r}")
        param = float(width)
        factors = window_factors(family, n, param)
    return {
        "kind": family,
        "parameter": param,
        "factors": [float(v) for v in factors],
        "auto": bool(auto),
        "definition": _WINDOW_DEFINITION,
    }


def factors_of_record(rec, order: int) -> np.ndarray:
    """The per-band window ``h_l`` of a ``window`` record (ones when there is none).

    The recorded ``factors`` are used when they are ``order`` finite numbers,
    else they are recomputed from ``kind`` and ``parameter``.  An ``optimal``
    record has no factors and gives ones: its radiance is the raw projection
    and its irradiance is not a per-band product (use :func:`apply_window`).
    """
    n = int(order)
    if not isinstance(rec, dict):
        return np.ones(n)
    try:
        arr = np.asarray(rec.get("factors"), dtype=np.float64)
        if arr.shape == (n,) and np.all(np.isfinite(arr)):
            return arr
    except (TypeError, ValueError):
        pass
    kind, param = rec.get("kind", "none"), rec.get("parameter")
    if kind in WINDOW_KINDS and (param is None or isinstance(param, (int, float))):
        return window_factors(kind, n, None if param is None else float(param))
    return np.ones(n)


def apply_window(rec, radiance: np.ndarray) -> np.ndarray:
    """The irradiance coefficients a ``window`` record stands for, from radiance.

    For every band window (``none``, ``hann``, ``lanczos``, ``gauss``, the
    ``auto`` kinds, a custom ``factors`` list, or no record at all) this is
    ``E_lm = h_l A_l L_lm`` with ``h_l`` = :func:`factors_of_record`; for an
    ``optimal`` record it is :func:`optimal_nonnegative` of ``A_l L_lm`` with
    the record's ``tolerance`` and ``margin`` (deterministic: the same radiance gives the
    same fit; a fit just made by :func:`resolve_window` is reused, not
    solved again).  Callers need not tell the kinds apart.

    Parameters
    ----------
    rec : dict or None
        A record from :func:`resolve_window` (or read from coeffs.json).
    radiance : array_like, shape ``(n², C)`` or ``(n²,)``
        Radiance coefficients ``L_lm``.

    Returns
    -------
    ndarray, same shape as ``radiance``, float64
    """
    c = np.asarray(radiance, dtype=np.float64)
    n = order_of(c)
    if isinstance(rec, dict) and rec.get("kind") == "optimal":
        tol, mar = rec.get("tolerance"), rec.get("margin")
        tol = float(tol) if isinstance(tol, (int, float)) else 1e-9
        mar = float(mar) if isinstance(mar, (int, float)) else 1e-7
        c2 = c[:, None] if c.ndim == 1 else c
        fit, _ = _optimal_cached(c2, tol, mar)
        fit = np.array(fit)  # a writable copy of the cached fit
        return fit[:, 0] if c.ndim == 1 else fit
    return radiance_to_irradiance(c, window=factors_of_record(rec, n))
