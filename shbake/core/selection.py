"""Modelling only what a scene needs: the order and resolution an error budget allows.

Both choices steer by the relative RMS irradiance error on luminance
(:mod:`shbake.core.truncation` defines it and bounds it); neither needs a
brute-force pass, except where ``--order auto`` measures (below).

* :func:`choose_order` — the smallest order whose *predicted* (upper-bound)
  error is within the tolerance, from one projection of a few extra bands and
  the map's ``∫L²`` and ``∫|L|``.  Bands with ``A_l = 0`` never count, so for
  irradiance the answer is never 4, 6 or 8.
* :func:`measured_order_errors` — where the bound is loose, the measured
  error of every order against a brute-force truth of the map's energy-exact
  downsample to at most :data:`MEASURE_WIDTH` texels wide (cheap: tens of ms).
* :func:`choose_latlong_level` — the coarsest level of an energy-exact 2×2
  pyramid (:mod:`shbake.core.resample`) whose projection stays within the
  remaining budget of the full-resolution result.  The error of level ``k``
  against level 0 is estimated by ``|E_k − E_{k+1}|`` (coefficient difference,
  Parseval), which bounds it whenever the error at least doubles from one
  level to the next (first-order or better convergence: a texel-sized sun
  moves by up to half a coarse texel, first order; smooth maps converge at
  second order).  Level 0 is never projected unless no coarser level passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shbake.core.lobe import cosine_lobe_factors
from shbake.core.projection import project_latlong
from shbake.core.resample import can_downsample, downsample_latlong
from shbake.core.truncation import predict_irradiance_error

__all__ = [
    "MEASURE_WIDTH",
    "measured_order_errors",
    "luminance_moments_latlong",
    "irradiance_difference",
    "choose_order",
    "choose_latlong_level",
    "LevelChoice",
]


#: ``--order auto`` measures against the brute-force irradiance of the map downsampled
#: (energy-exact 2×2 steps, :func:`shbake.core.resample.downsample_latlong`) to at most this
#: width.  The irradiance is a cosine-smoothed integral, so the truth hardly moves: on the
#: shared 1024×512 HDRIs and the sunny asset the 512×256 truth is within 1.1e-5 to 8.4e-5 of
#: the full map's (relative RMS of the mean, 64×32 normals), 1e-4 at 256×128, while its
#: ring FFT costs 26–66 ms instead of 264 ms (1.7 s at 2K, 7 s at 4K).
MEASURE_WIDTH = 512


def measured_order_errors(
    radiance: np.ndarray,
    planes,
    luminance,
    *,
    layout: str = "latlong",
    normals: tuple[int, int] = (64, 32),
    max_width: int = MEASURE_WIDTH,
) -> tuple[dict[int, float], dict]:
    """Relative RMS irradiance error on luminance of every order of ``radiance``, measured.

    Parameters
    ----------
    radiance : ndarray, shape ``(N², C)``
        The full map's projection; order ``k`` is its first ``k²`` rows, and
        its irradiance ``E_lm = A_l L_lm`` (Ramamoorthi & Hanrahan 2001).
    planes : list of C arrays
        The map's planes in ``layout``: a lat-long map (or a level of its
        energy-exact pyramid) is downsampled further while wider than
        ``max_width`` and its size is even; a cube map is measured on its own
        texels (:func:`shbake.core.reference.map_irradiance` of its layout).
    luminance : sequence of C floats
        The channel weights of the error.
    normals : (width, height)
        The lat-long grid of normals the error is measured on (as ``verify``).

    Returns
    -------
    (errors, record)
        ``errors`` maps each order ``1..N`` to its error
        (:func:`shbake.core.reference.relative_rms_error`); ``record`` names
        the truth: ``width``, ``height`` and ``method`` (``ring-fft`` or
        ``direct``).
    """
    from shbake.core.basis import sh_eval
    from shbake.core.lobe import radiance_to_irradiance
    from shbake.core.reference import map_irradiance, normal_grid, relative_rms_error

    cur = list(planes)
    h, w = cur[0].shape[-2:]
    while layout == "latlong" and w > max_width and w % 2 == 0 and h % 2 == 0:
        cur = [downsample_latlong(p) for p in cur]
        h, w = cur[0].shape
    wn, hn = normals
    nrm, wts = normal_grid(wn, hn)
    truth, method = map_irradiance(np.stack(cur, axis=-1), layout, wn, hn)
    truth = truth.reshape(len(nrm), -1)
    top = math.isqrt(len(radiance))
    y = sh_eval(nrm, top)  # once: each order is a prefix of the bands
    e_lm = radiance_to_irradiance(np.asarray(radiance, dtype=np.float64))
    errors = {
        k: relative_rms_error(y[:, : k * k] @ e_lm[: k * k], truth, wts, tuple(luminance))
        for k in range(1, top + 1)
    }
    return errors, {"width": int(w), "height": int(h), "method": method}


def luminance_moments_latlong(planes, luminance, row_solid_angles) -> tuple[float, float]:
    """``(∫ Y² dω, ∫ |Y| dω)`` of the luminance ``Y = Σ w_c L_c`` of a lat-long map.

    Computed in blocks of rows in float64; ``row_solid_angles`` is
    :func:`shbake.core.layouts.latlong_row_solid_angles` of the map.
    """
    h = planes[0].shape[0]
    energy = power = 0.0
    step = max(1, (1 << 18) // planes[0].shape[1])
    for r0 in range(0, h, step):
        y = sum(
            w * p[r0 : r0 + step].astype(np.float64) for w, p in zip(luminance, planes, strict=True)
        )
        om = row_solid_angles[r0 : r0 + step]
        energy += float(np.sum(y * y, axis=1) @ om)
        power += float(np.sum(np.abs(y), axis=1) @ om)
    return energy, power


def irradiance_difference(a: np.ndarray, b: np.ndarray, luminance) -> float:
    """Relative RMS difference of the irradiance of two radiance coefficient sets.

    ``sqrt(Σ_l A_l² Σ_m (a_lm − b_lm)²) / (π b_00)`` on luminance (Parseval):
    the error measure of :mod:`shbake.core.truncation` between two results.
    """
    w = np.asarray(luminance, dtype=np.float64)
    da = (np.asarray(a) - np.asarray(b)) @ w
    n = math.isqrt(len(da))
    al = np.repeat(cosine_lobe_factors(n), 2 * np.arange(n) + 1)
    mean = math.pi * float(np.asarray(b)[0] @ w)
    if not mean > 0:
        return math.inf
    return math.sqrt(float(np.sum((al * da) ** 2))) / mean


def choose_order(
    radiance: np.ndarray,
    tolerance: float,
    *,
    luminance,
    energy: float | None = None,
    abs_power: float | None = None,
    reference_h: float = 0.0,
    max_order: int | None = None,
) -> tuple[int, dict[int, float]]:
    """Smallest order whose predicted irradiance error is at most ``tolerance``.

    Parameters
    ----------
    radiance : ndarray, shape ``(N², C)``
        A projection of order ``N`` (a few bands beyond the candidates).
    tolerance : float
        Budget for the relative RMS irradiance error.
    luminance : sequence of C floats
        Channel weights of the luminance the error is measured on.
    energy, abs_power, reference_h
        As in :func:`shbake.core.truncation.predict_irradiance_error`.
    max_order : int, optional
        Largest candidate (default ``N``).

    Returns
    -------
    (order, predictions)
        ``order`` is the smallest candidate within the budget, or ``max_order``
        when none is; ``predictions`` maps every candidate to its bound.
    """
    lum = np.asarray(radiance, dtype=np.float64) @ np.asarray(luminance, dtype=np.float64)
    pred = predict_irradiance_error(
        lum, energy=energy, abs_power=abs_power, reference_h=reference_h
    )
    top = max_order or max(pred)
    cands = {n: e for n, e in pred.items() if n <= top}
    for n in sorted(cands):
        if cands[n] <= tolerance:
            return n, cands
    return top, cands


@dataclass
class LevelChoice:
    """A resolution chosen from the pyramid: its planes, coefficients and estimates."""

    level: int
    planes: list
    radiance: np.ndarray
    estimates: dict = field(default_factory=dict)  # level -> estimated error vs level 0
    sizes: dict = field(default_factory=dict)  # level -> (width, height)


def choose_latlong_level(
    planes,
    order: int,
    budget: float,
    *,
    luminance,
    min_height: int = 32,
) -> LevelChoice:
    """Coarsest pyramid level whose projection is within ``budget`` of the full one.

    Levels are built and projected from level 1 down to the coarsest (each a
    quarter of the one before); the estimate for level ``k`` is the
    irradiance difference between levels ``k`` and ``k + 1``.  The coarsest
    level that passes, with every finer level passing too, is chosen; when
    none does, level 0 is projected and returned.
    """
    w, h = planes[0].shape[1], planes[0].shape[0]
    levels = [list(planes)]
    sizes = {0: (w, h)}
    while can_downsample(levels[-1][0].shape[1], levels[-1][0].shape[0], min_height):
        levels.append([downsample_latlong(p) for p in levels[-1]])
        sizes[len(levels) - 1] = (levels[-1][0].shape[1], levels[-1][0].shape[0])
    coeffs = {k: project_latlong(levels[k], order) for k in range(1, len(levels))}
    estimates = {0: 0.0}
    for k in range(1, len(levels) - 1):
        estimates[k] = irradiance_difference(coeffs[k], coeffs[k + 1], luminance)
    best = 0
    for k in range(1, len(levels) - 1):
        if estimates[k] <= budget:
            best = k
        else:
            break
    radiance = coeffs[best] if best else project_latlong(levels[0], order)
    return LevelChoice(best, levels[best], radiance, estimates, sizes)
