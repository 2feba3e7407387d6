"""Ringing: where an SH irradiance goes negative, and what removing it costs.

Truncated SH irradiance of a map with a sun rings: it dips below zero
facing away from the sun (Ramamoorthi & Hanrahan 2001 truncate a clamped
cosine whose kink SH converge to slowly).  :func:`ringing_report` finds the
minimum over the sphere (the certified search of
:func:`shbake.core.windows.min_irradiance`; with disk lights, which are never
negative, a lattice plus pattern search of SH + lights);
:func:`window_costs` says, from the coefficients alone, what each remedy
costs: because the true irradiance minus its order-n projection is orthogonal
to every order-n function, replacing the projection ``E`` by ``E'`` makes the
relative RMS error ``√(e² + Δ²)``, with ``Δ = ‖E' − E‖ / mean`` exact
(Parseval, orthonormal basis) and ``e`` the truncation error.

Everything is float64 numpy in the conventions of :mod:`shbake.conventions`.
"""

from __future__ import annotations

import math

import numpy as np

from shbake.conventions import REC709_LUMINANCE
from shbake.core.lights import lights_irradiance
from shbake.core.lobe import radiance_to_irradiance
from shbake.core.models import reconstruct_directions
from shbake.core.windows import (
    apply_window,
    cross3,
    fibonacci_sphere,
    min_irradiance,
    resolve_window,
)

__all__ = [
    "luminance_coeffs",
    "ringing_report",
    "lattice_minimum",
    "window_costs",
    "window_delta",
    "remedies_text",
]


def luminance_coeffs(coeffs: np.ndarray, channels: list[str]) -> np.ndarray:
    """Luminance combination ``(n²,)`` of coefficient channels.

    R, G, B (in any order) with the Rec. 709 weights
    (:data:`shbake.conventions.REC709_LUMINANCE`); a single channel as
    it is; other channel sets by their mean.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    names = [str(n).upper() for n in channels]
    if sorted(names) == ["B", "G", "R"]:
        wts = dict(zip("RGB", REC709_LUMINANCE, strict=True))
        return c @ np.array([wts[n] for n in names])
    if c.shape[1] == 1:
        return c[:, 0]
    return c.mean(axis=1)


def ringing_report(
    irradiance: np.ndarray, channels: list[str], lights=(), quantity: str = "irradiance"
) -> dict:
    """Minimum over the sphere of the luminance irradiance, and where.

    Returns ``{"min": E_min, "mean": mean E, "direction": [x, y, z],
    "latitude_deg", "longitude_deg"}``, the direction in the world frame
    and its latitude/longitude in the lat-long convention of
    :mod:`shbake.conventions` (``lat = asin y``, ``lon = atan2(x, z)``).
    With ``lights`` (disk lights, never negative) the irradiance is the SH
    part plus the lights: its minimum is searched from a 16384-point Fibonacci
    lattice and the SH part's own (certified) minimum, refined by a pattern
    search (:func:`lattice_minimum`), and ``mean`` includes the lights.
    ``quantity`` names what the coefficients are (``irradiance``,
    ``lambertian`` or ``radiance``: the report is of the quantity written).
    """
    lum = luminance_coeffs(irradiance, channels)
    value, d = min_irradiance(lum)
    d = np.asarray(d, dtype=np.float64)
    mean = float(lum[0]) * 0.5 / math.sqrt(math.pi)
    if lights:
        w = luminance_coeffs(np.eye(len(channels)), channels)

        def total(p):
            return reconstruct_directions(lum, p) + lights_irradiance(lights, p) @ w

        value, d = lattice_minimum(total, d)
        mean += sum(float(np.asarray(li.power) @ w) for li in lights) / 4.0  # ⟨E⟩ = P/4
    return {
        "quantity": quantity,
        "min": float(value),
        "mean": mean,
        "direction": [float(v) for v in d],
        "latitude_deg": math.degrees(math.asin(max(-1.0, min(1.0, float(d[1]))))),
        "longitude_deg": math.degrees(math.atan2(float(d[0]), float(d[2]))),
    }


def lattice_minimum(f, start: np.ndarray, count: int = 16384, seeds: int = 8):
    """Minimum of ``f`` (directions ``(N, 3)`` -> ``(N,)``) over the sphere: a Fibonacci
    lattice plus ``start``, then a pattern search about the ``seeds`` lowest points with
    steps shrinking from the lattice spacing to 1e-7 rad."""
    pts = np.vstack([fibonacci_sphere(count), start[None, :]])
    v = f(pts)
    best = pts[np.argsort(v)[:seeds]]
    ang = np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (8, 2)
    for step in np.geomspace(math.sqrt(4.0 * math.pi / count), 1e-7, 40):
        a = np.where(np.abs(best[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
        t1 = cross3(best, a)
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        t2 = cross3(best, t1)
        cand = best[:, None, :] + step * (
            ring[None, :, 0:1] * t1[:, None, :] + ring[None, :, 1:2] * t2[:, None, :]
        )
        cand = np.concatenate([best[:, None, :], cand], axis=1)
        cand /= np.linalg.norm(cand, axis=2, keepdims=True)
        vals = f(cand.reshape(-1, 3)).reshape(cand.shape[:2])
        best = cand[np.arange(len(best)), np.argmin(vals, axis=1)]
    vals = f(best)
    j = int(np.argmin(vals))
    return float(vals[j]), best[j]


#: The optimal fit behind a ringing warning's figure: certified to 1e-4 of the mean (not
#: 1e-9 as --window optimal itself), so the advice costs ~20 ms, not ~0.5 s; its ``Δ`` is
#: then larger than the exact fit's by ~0.1% of itself (5.83% against 5.82% on the sky).
#: Its NNLS is the numpy one (:func:`shbake.core.windows.nnls`): no scipy import.
ADVICE_FIT = {"tolerance": 1e-4, "margin": 1e-4, "grid": 1024, "seeds": 8, "lowest": 64,
              "iterations": 10, "solver": "numpy"}  # fmt: skip


def window_costs(radiance, channels: list[str], irradiance, kinds=("optimal", "auto")) -> dict:
    """What each window would add to the relative RMS irradiance error, from coefficients.

    For each kind, ``Δ`` = RMS over the sphere of the luminance change ``E' − E`` over
    the mean irradiance, exactly (``‖ΔE_lm‖ / √(4π)``): the windowed error is
    ``√(e² + Δ²)`` when ``irradiance`` is the plain projection ``A_l L_lm`` (``e`` its
    truncation error).  ``auto`` is :func:`shbake.core.windows.resolve_window`'s
    window; ``optimal`` the closest non-negative fit certified to
    :data:`ADVICE_FIT`'s tolerance.  Returns ``{kind: {"delta": Δ, "min": luminance
    minimum after it}}``.
    """
    from shbake.core.windows import optimal_nonnegative

    rad = np.asarray(radiance, dtype=np.float64)
    cur = luminance_coeffs(np.asarray(irradiance, dtype=np.float64), channels)
    mean = float(cur[0]) * 0.5 / math.sqrt(math.pi)
    out = {}
    for kind in kinds:
        try:
            if kind == "optimal":
                fitted = optimal_nonnegative(radiance_to_irradiance(rad), **ADVICE_FIT)[0]
            else:
                fitted = apply_window(resolve_window(kind, None, rad), rad)
        except Exception as e:  # noqa: BLE001 - a remedy that cannot apply is reported as such
            out[kind] = {"error": str(e)}
            continue
        new = luminance_coeffs(fitted, channels)
        delta = float(np.linalg.norm(new - cur)) / math.sqrt(4.0 * math.pi) / mean
        out[kind] = {"delta": delta, "min": float(min_irradiance(new)[0])}
    return out


def window_delta(radiance, channels: list[str], irradiance) -> float:
    """``Δ`` of :func:`window_costs` for coefficients already windowed: the RMS change of
    ``irradiance`` from the plain projection ``A_l L_lm``, over the mean."""
    plain = luminance_coeffs(radiance_to_irradiance(radiance), channels)
    got = luminance_coeffs(np.asarray(irradiance, dtype=np.float64), channels)
    mean = float(plain[0]) * 0.5 / math.sqrt(math.pi)
    return float(np.linalg.norm(got - plain)) / math.sqrt(4.0 * math.pi) / mean


def remedies_text(costs: dict, lights: dict | None = None) -> str:
    """The remedies of a ringing warning, cheapest first, each with its measured cost.

    ``costs`` from :func:`window_costs`; ``lights`` (optional) ``{"with": p, "without": q,
    "count": k}``: the predicted relative RMS error with ``--lights auto`` and without.
    """
    items = []
    for kind, c in costs.items():
        if "delta" not in c:
            continue
        flag = "--window optimal" if kind == "optimal" else f"--window {kind}"
        items.append(
            (c["delta"], f"{flag} removes it for +{100 * c['delta']:.3g}% RMS of the mean "
             "(added in quadrature to the truncation error)")
        )  # fmt: skip
    if lights and lights.get("count"):
        gain = lights["without"] - lights["with"]
        items.append(
            (-gain, f"--lights auto ({lights['count']} light(s)) predicts ≤ "
             f"{100 * lights['with']:.3g}% RMS error where the SH alone is ≤ "
             f"{100 * lights['without']:.3g}%")
        )  # fmt: skip
    items.sort(key=lambda t: t[0])
    return "; ".join(text for _, text in items)
