"""The sun as a light: uniform disk lights, their irradiance and SH, and extraction from a map.

A compact, very bright source (the sun, a lamp, a window) needs hundreds of
SH bands; modelled as a **uniform disk light** (a spherical cap of constant
radiance) it costs 7 numbers and its irradiance is exact in closed form.  The
SH sections then hold the *residual* map — the map with the lights taken
out — and the total irradiance is::

    E(n) = Σ_lm E_lm Y_lm(n) + Σ_i radiance_i · ∫_{cap(d_i, α_i)} max(0, n·ω) dω

Conventions are those of :mod:`shbake.conventions`: real orthonormal SH with
the Condon–Shortley phase (D3DX), order ``n`` = bands ``0..n-1`` = ``n²``
coefficients at ``k = l² + l + m``, coefficient arrays ``(n², C)``, world
frame +y up, cell-centred lat-long and the cube layouts of
:mod:`shbake.core.layouts` (faces in +X, -X, +Y, -Y, +Z, -Z order), exact
texel solid angles.  Everything is float64 numpy.

A light record in ``coeffs.json`` is::

    {"type": "disk", "direction": [x, y, z], "angular_radius": α,
     "radiance": [R, G, B], "irradiance": [R, G, B], "solid_angle": Ω}

``direction`` the unit vector towards the light (world frame), ``α`` the
half-angle (radians), ``radiance`` the disk's uniform radiance (map units),
``irradiance = π sin²α · radiance`` on a surface facing the light and
``solid_angle = 2π (1 - cos α)``.

Contents
--------
* :func:`cap_irradiance` — exact clamped-cosine integral of a unit cap, all
  three regimes (Snyder 1996; Lagarde & de Rousiers 2014).
* :func:`cap_zonal`, :func:`cap_sh` — SH of a unit cap (Funk–Hecke), to fold
  lights back into SH for formats that cannot hold a light.
* :class:`DiskLight`, :func:`rotate_lights`, :func:`lights_irradiance`,
  :func:`lights_sh` — light records.
* :func:`find_bright_texels`, :func:`extract_lights` — EEVEE-style
  brightness-clamp extraction with connected components on the sphere.
* :func:`light_model_error` — exact error of the disks against the texels
  they replace.
* :func:`choose_lights` — threshold and number of lights by predicted error
  per stored number (``--lights auto``), or a given threshold and count;
  :func:`choose_lights_orders` — the same for several orders from one scan
  (``--order auto --lights auto``).

The scan is cheap because it touches only the bright texels and works on them
by rows and tiles: components join runs of a row (not texels), the excess SH
is separable (per-row Fourier sums, then row integrals), and the model error's
clamped-cosine sums take a tile its normal wholly sees or wholly misses as one
moment (:meth:`_Grid.clamped_sums`); each is pinned to the direct computation
in ``tests/test_lights_fast.py``.

References
----------
- J. M. Snyder (1996). Area light sources for real-time graphics. Microsoft
  Research tech. report MSR-TR-96-11 (irradiance of a spherical cap, with
  the horizon).
- S. Lagarde, C. de Rousiers (2014). Moving Frostbite to Physically Based
  Rendering, SIGGRAPH course notes, §4.7.2 (sphere / disk illuminance with
  horizon clipping).
- Blender EEVEE (4.2) world "sun extraction": the world is clamped at a
  threshold and the excess becomes a sun whose direction is the
  excess-weighted mean direction and whose angle grows with its divergence
  (blender/blender pull request 121455).
- P. Debevec (2005). A Median Cut Algorithm for Light Probe Sampling.
  SIGGRAPH poster (lights at energy centroids, power conserved).
- Y. Hold-Geoffroy et al., ``skylibs`` ``envmap/sunutils`` (sun position
  from the brightest region of a panorama).
- R. Ramamoorthi, P. Hanrahan (2001). An Efficient Representation for
  Irradiance Environment Maps (``A_l``, Funk–Hecke).

The formulas here are derived in the docstrings, not copied from any of
these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from shbake.conventions import REC709_LUMINANCE, check_order, order_of
from shbake.core.basis import sh_eval
from shbake.core.layouts import (
    CUBE_LAYOUTS,
    LATLONG,
    cube_face_matrices,
    cube_texel_solid_angles,
    latlong_row_solid_angles,
)
from shbake.core.lobe import cosine_lobe_factors, expand_bands
from shbake.core.reference import brute_force_irradiance, normal_grid
from shbake.core.truncation import predict_irradiance_error

__all__ = [
    "find_bright_texels_in_blocks",
    "MAX_LIGHTS",
    "DEFAULT_THRESHOLD_FACTORS",
    "cap_irradiance",
    "cap_zonal",
    "cap_sh",
    "DiskLight",
    "rotate_lights",
    "lights_irradiance",
    "lights_sh",
    "stored_numbers",
    "BrightTexels",
    "find_bright_texels",
    "LightExtraction",
    "extract_lights",
    "light_model_error",
    "LightChoice",
    "choose_lights",
    "choose_lights_orders",
]

#: Largest number of lights ``--lights auto`` keeps.
MAX_LIGHTS = 8

#: Thresholds scanned by :func:`choose_lights`, as multiples of the mean
#: luminance radiance: geometric, ×2 from 4 to 1024.
DEFAULT_THRESHOLD_FACTORS = tuple(float(4 * 2**i) for i in range(9))

_TWO_PI = 2.0 * math.pi
_FOUR_PI = 4.0 * math.pi
_SQRT_4PI = math.sqrt(_FOUR_PI)


# --------------------------------------------------------------------------- caps


def _unit(v, what: str = "direction") -> np.ndarray:
    d = np.asarray(v, dtype=np.float64).reshape(-1)
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise ValueError(f"{what} must be 3 finite numbers, got {v!r}")
    r = math.sqrt(float(d @ d))
    if not r > 0:
        raise ValueError(f"{what} must not be the zero vector")
    return d / r


def _check_radius(angular_radius) -> float:
    a = float(angular_radius)
    if not (math.isfinite(a) and 0.0 <= a <= math.pi):
        raise ValueError(f"angular radius must be in [0, π] radians, got {angular_radius!r}")
    return a


def _cap_irradiance_small(g: np.ndarray, sb: np.ndarray, a: float) -> np.ndarray:
    # the cap of half-angle a <= π/2; g = cos β = n·d, sb = sin β = |n × d|
    s, k = math.sin(a), math.cos(a)
    out = np.where(g >= s, math.pi * s * s * g, 0.0)
    mid = np.abs(g) < s  # the cap straddles the horizon of n
    if np.any(mid):
        gm, sm = g[mid], sb[mid]
        # cos t0 = cot α cot β: the cap circle's parameter where it meets the horizon
        c = np.clip(k * gm / np.maximum(s * sm, 1e-300), -1.0, 1.0)
        q = np.sqrt((1.0 - c) * (1.0 + c))  # sin t0
        u = np.arctan2(q, -c)  # π - t0: half the visible arc of the cap circle
        # (π - t0) sin²α cos β - sinα cosα sinβ sin t0 + φ0, tan φ0 = tanα sinβ sin t0
        e = u * (s * s) * gm - (s * k) * sm * q + np.arctan2(s * sm * q, k)
        out[mid] = np.maximum(e, 0.0)
    return out


def cap_irradiance(normals, direction, angular_radius: float) -> np.ndarray:
    """Irradiance of a unit-radiance uniform cap: ``∫_cap max(0, n·ω) dω``, exact.

    The cap is ``{ω : ω·d ≥ cos α}`` (world frame, any frame in fact: only
    ``n·d`` matters).  With ``β`` the angle between ``n`` and ``d``:

    * fully above the horizon of ``n`` (``cos β ≥ sin α``): ``π sin²α cos β``;
    * fully below (``cos β ≤ -sin α``): ``0``;
    * straddling: ``(π - t₀) sin²α cos β - sin α cos α sin β sin t₀ + φ₀`` with
      ``cos t₀ = cot α cot β`` and ``tan φ₀ = tan α sin β sin t₀``.

    Derivation (Snyder 1996; the form of Lagarde & de Rousiers 2014, §4.7.2):
    the vector irradiance of a region is ``½ ∮ ω × dω`` along its boundary
    (counter-clockwise seen from outside).  The visible part of the cap is
    bounded by the arc ``t ∈ [t₀, 2π - t₀]`` of the cap circle
    ``ω(t) = cos α d + sin α (cos t e₁ + sin t e₂)`` (``e₁`` in the plane of
    ``n`` and ``d``), where ``n·ω ≥ 0 ⇔ cos t ≤ cot α cot β``, and by an arc of
    the horizon great circle of half-length ``φ₀`` (``cos φ₀ = cos α / sin β``).
    On the cap circle ``n·(ω × ω') = sin²α cos β + sin α cos α sin β cos t``;
    on the horizon it is 1.  Integrating gives the formula.  Computed with
    ``sin β = |n × d|`` and ``π - t₀ = atan2(sin t₀, -cos t₀)`` from one
    ``sin t₀``, so that ``dE/dt₀ = -sin²α cos β sin²t₀`` keeps the rounding of
    ``cos t₀`` harmless at the tangencies; the remaining cancellation (between
    two ``O(α)`` terms leaving ``O(α³)``) costs a relative ``ε/α`` of
    ``π sin²α``: ~1e-13 at α = 0.05°.  Caps wider than a hemisphere
    (``α > π/2``) use the complement: ``π - E(-d, π - α)``.

    Parameters
    ----------
    normals : array_like, shape ``(..., 3)``
        Unit surface normals.
    direction : array_like, shape ``(3,)``
        Cap centre (normalised here).
    angular_radius : float
        Half-angle ``α`` in radians, ``0 ≤ α ≤ π``.

    Returns
    -------
    ndarray, shape ``(...)``, float64, ``0 ≤ E ≤ π sin²α`` for ``α ≤ π/2``.
    """
    d = _unit(direction)
    a = _check_radius(angular_radius)
    n = np.asarray(normals, dtype=np.float64)
    if n.shape[-1:] != (3,):
        raise ValueError(f"normals must have shape (..., 3), got {n.shape}")
    flat = n.reshape(-1, 3)
    g = flat @ d
    # sin β = |n × d|, written out: what np.cross and norm compute, bit for bit, without
    # their per-call overhead (this runs for every light at every step of a minimum search)
    c0 = flat[:, 1] * d[2] - flat[:, 2] * d[1]
    c1 = flat[:, 2] * d[0] - flat[:, 0] * d[2]
    c2 = flat[:, 0] * d[1] - flat[:, 1] * d[0]
    sb = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if a <= 0.5 * math.pi:
        out = _cap_irradiance_small(g, sb, a)
    else:  # the cap is the sphere minus the cap of half-angle π - α about -d
        out = np.maximum(math.pi - _cap_irradiance_small(-g, sb, math.pi - a), 0.0)
    return out.reshape(n.shape[:-1])


def _legendre_p(t: np.ndarray, order: int) -> np.ndarray:
    # unnormalised P_l(t), l = 0..order-1, by Bonnet's recursion; shape (order,) + t.shape
    out = np.empty((order,) + t.shape)
    out[0] = 1.0
    if order > 1:
        out[1] = t
    for l in range(2, order):  # noqa: E741
        out[l] = ((2 * l - 1) * t * out[l - 1] - (l - 1) * out[l - 2]) / l
    return out


def cap_zonal(angular_radius: float, order: int) -> np.ndarray:
    """Funk–Hecke eigenvalues of a unit cap: ``λ_l = 2π ∫_{cos α}^1 P_l(t) dt``.

    ``λ_0 = 2π (1 - cos α) = Ω`` and ``λ_l`` for every ``l < order`` (any
    positive order, not limited to :data:`shbake.conventions.MAX_ORDER`).
    The integral is Gauss–Legendre on ``[cos α, 1]`` with ``⌊order/2⌋ + 1``
    nodes, exact for polynomials of degree ``order - 1``, on an interval of
    length ``2 sin²(α/2)`` computed without cancellation.  (The identity
    ``∫P_l = (P_{l-1} - P_{l+1})/(2l+1)`` cancels catastrophically for small
    ``α``: both terms are ≈1 while the result is ≈ ``α²/2``.)

    Returns
    -------
    ndarray, shape ``(order,)``
    """
    a = _check_radius(angular_radius)
    n = int(order)
    if n != order or n < 1:
        raise ValueError(f"order must be a positive integer, got {order!r}")
    length = 2.0 * math.sin(0.5 * a) ** 2  # 1 - cos α
    x, w = np.polynomial.legendre.leggauss(n // 2 + 1)
    t = 1.0 - 0.5 * length * (1.0 - x)
    return _TWO_PI * 0.5 * length * (_legendre_p(t, n) @ w)


def cap_sh(direction, angular_radius: float, order: int) -> np.ndarray:
    """Radiance SH coefficients of a unit-radiance uniform cap, shape ``(n²,)``.

    The cap's indicator is zonal about ``d``, so by Funk–Hecke (and the
    addition theorem) ``L_lm = λ_l · Y_lm(d)`` with ``λ_l`` of
    :func:`cap_zonal`; ``L_00 = Ω · Y_00``.  Basis and index as in
    :mod:`shbake.conventions`.  Multiply by a light's radiance per channel
    (:func:`lights_sh`) to fold a light into SH coefficients.
    """
    n = check_order(order)
    d = _unit(direction)
    return expand_bands(cap_zonal(angular_radius, n)) * sh_eval(d, n)


# --------------------------------------------------------------------------- records


_RECORD_KEYS = ("type", "direction", "angular_radius", "radiance", "irradiance", "solid_angle")


def _floats(v, what: str) -> tuple[float, ...]:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"light {what} must be a list of numbers, got {v!r}") from None
    if a.ndim != 1 or a.size < 1 or not np.all(np.isfinite(a)):
        raise ValueError(f"light {what} must be a non-empty list of finite numbers, got {v!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class DiskLight:
    """A uniform disk light: a spherical cap of constant radiance.

    Attributes
    ----------
    direction : tuple of 3 floats
        Unit vector towards the light, world frame (normalised on construction).
    angular_radius : float
        Half-angle ``α`` in radians, ``0 < α < π``.
    radiance : tuple of C floats
        Uniform radiance of the disk per channel, in map units.
    """

    direction: tuple
    angular_radius: float
    radiance: tuple

    def __post_init__(self):
        d = _unit(self.direction, "light direction")
        a = float(self.angular_radius)
        if not (math.isfinite(a) and 0.0 < a < math.pi):
            raise ValueError(
                f"light angular_radius must be in (0, π) radians, got {self.angular_radius!r}"
            )
        object.__setattr__(self, "direction", tuple(float(x) for x in d))
        object.__setattr__(self, "angular_radius", a)
        object.__setattr__(self, "radiance", _floats(self.radiance, "radiance"))

    @property
    def channels(self) -> int:
        """Number of colour channels ``C``."""
        return len(self.radiance)

    @property
    def solid_angle(self) -> float:
        """``Ω = 2π (1 - cos α) = 4π sin²(α/2)`` (no cancellation for small ``α``)."""
        return _FOUR_PI * math.sin(0.5 * self.angular_radius) ** 2

    @property
    def irradiance(self) -> tuple:
        """``π sin²α · radiance``: irradiance on a surface facing the light, per channel."""
        f = math.pi * math.sin(self.angular_radius) ** 2
        return tuple(f * r for r in self.radiance)

    @property
    def power(self) -> tuple:
        """``Ω · radiance``: the light's radiant power per channel (``∫ L dω``)."""
        om = self.solid_angle
        return tuple(om * r for r in self.radiance)

    def record(self) -> dict:
        """The ``coeffs.json`` light entry (plain floats), see the module docstring."""
        return {
            "type": "disk",
            "direction": [float(x) for x in self.direction],
            "angular_radius": float(self.angular_radius),
            "radiance": [float(x) for x in self.radiance],
            "irradiance": [float(x) for x in self.irradiance],
            "solid_angle": float(self.solid_angle),
        }

    @classmethod
    def from_record(cls, rec, channels: int | None = None) -> DiskLight:
        """Parse and validate a ``coeffs.json`` light entry.

        ``type`` must be ``"disk"``; ``direction`` three finite numbers of
        length 1 (within 1e-6; renormalised); ``angular_radius`` in
        ``(0, π)``; ``radiance`` finite numbers (``channels`` of them if
        given).  ``irradiance`` and ``solid_angle`` are derived quantities:
        optional, but when present they must agree with the others to 1e-6
        relative.  Unknown keys are refused.  Raises ``ValueError`` naming the
        offending field.
        """
        if not isinstance(rec, dict):
            raise ValueError(f"a light must be a JSON object, got {type(rec).__name__}")
        unknown = sorted(set(rec) - set(_RECORD_KEYS))
        if unknown:
            raise ValueError(f"unknown light field(s) {unknown}; a light has {list(_RECORD_KEYS)}")
        for key in ("type", "direction", "angular_radius", "radiance"):
            if key not in rec:
                raise ValueError(f"light is missing {key!r}")
        if rec["type"] != "disk":
            raise ValueError(f"light type must be 'disk', got {rec['type']!r}")
        d = _floats(rec["direction"], "direction")
        if len(d) != 3:
            raise ValueError(f"light direction must have 3 components, got {len(d)}")
        r = math.sqrt(sum(x * x for x in d))
        if abs(r - 1.0) > 1e-6:
            raise ValueError(f"light direction must be a unit vector, its length is {r!r}")
        a = rec["angular_radius"]
        if isinstance(a, bool) or not isinstance(a, (int, float)):
            raise ValueError(f"light angular_radius must be a number, got {a!r}")
        if not (math.isfinite(a) and 0.0 < a < math.pi):
            raise ValueError(f"light angular_radius must be in (0, π) radians, got {a!r}")
        rad = _floats(rec["radiance"], "radiance")
        if channels is not None and len(rad) != channels:
            raise ValueError(f"light radiance has {len(rad)} channels, expected {channels}")
        light = cls(d, float(a), rad)
        if "irradiance" in rec:
            e = _floats(rec["irradiance"], "irradiance")
            if len(e) != len(rad):
                raise ValueError(f"light irradiance has {len(e)} channels and radiance {len(rad)}")
            for got, want in zip(e, light.irradiance, strict=True):
                if abs(got - want) > 1e-6 * max(abs(want), 1e-300):
                    raise ValueError(
                        f"light irradiance {list(e)} is not π sin²α · radiance "
                        f"{list(light.irradiance)}"
                    )
        if "solid_angle" in rec:
            om = rec["solid_angle"]
            if isinstance(om, bool) or not isinstance(om, (int, float)) or not math.isfinite(om):
                raise ValueError(f"light solid_angle must be a finite number, got {om!r}")
            if abs(om - light.solid_angle) > 1e-6 * light.solid_angle:
                raise ValueError(
                    f"light solid_angle {om!r} is not 2π(1 - cos α) = {light.solid_angle!r}"
                )
        return light


def rotate_lights(lights, rotation) -> tuple[DiskLight, ...]:
    """Lights of the environment turned by ``R``: directions ``d → R d``.

    ``R`` is a 3×3 orthogonal matrix, proper or improper (a mirror maps a
    disk to the disk about the mirrored direction).  Active, as
    :mod:`shbake.conventions` says: the new radiance at ``e`` is the old at
    ``Rᵀ e``, so a light at ``d`` moves to ``R d``.  Raises ``ValueError``
    when ``RᵀR`` is not the identity to 1e-6.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"a 3×3 finite matrix is expected, got shape {r.shape}")
    dev = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if dev > 1e-6:
        raise ValueError(f"the matrix is not orthogonal (|RᵀR - I| = {dev:.3g})")
    return tuple(
        DiskLight(r @ np.asarray(li.direction), li.angular_radius, li.radiance) for li in lights
    )


def lights_irradiance(lights, normals, channels: int | None = None) -> np.ndarray:
    """``Σ_i radiance_i · cap_irradiance(n, d_i, α_i)``, shape ``(N, C)``.

    ``normals`` is ``(N, 3)``.  ``C`` is the lights' channel count; with no
    lights the result is zeros of ``channels`` columns (1 if not given, which
    broadcasts against any ``(N, C)``).
    """
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    lights = list(lights)
    cs = {li.channels for li in lights}
    if len(cs) > 1:
        raise ValueError(f"lights have different channel counts {sorted(cs)}")
    c = cs.pop() if cs else (channels or 1)
    if channels is not None and c != channels:
        raise ValueError(f"lights have {c} channels, expected {channels}")
    out = np.zeros((len(nrm), c))
    for li in lights:
        e = cap_irradiance(nrm, li.direction, li.angular_radius)
        out += e[:, None] * np.asarray(li.radiance)[None, :]
    return out


def lights_sh(lights, order: int, channels: int | None = None) -> np.ndarray:
    """Radiance SH coefficients ``(n², C)`` of the lights (:func:`cap_sh` × radiance).

    Adding them to the residual's coefficients folds the lights back into SH,
    for formats that cannot hold a light.
    """
    n = check_order(order)
    lights = list(lights)
    c = lights[0].channels if lights else (channels or 1)
    out = np.zeros((n * n, c))
    for li in lights:
        out += cap_sh(li.direction, li.angular_radius, n)[:, None] * np.asarray(li.radiance)
    return out


def stored_numbers(order: int, channels: int = 3, lights: int = 0) -> int:
    """Numbers a model stores: ``order² · C`` coefficients + ``(4 + C)`` per light.

    A light is a direction (3), an angular radius (1) and a radiance (``C``):
    7 numbers for RGB (its irradiance and solid angle are derived).
    """
    return order * order * channels + (4 + channels) * lights


# --------------------------------------------------------------------------- maps


def _luminance_weights(luminance, channels: int) -> np.ndarray:
    if luminance is None:
        if channels == 3:
            return np.asarray(REC709_LUMINANCE, dtype=np.float64)
        if channels == 1:
            return np.ones(1)
        raise ValueError(f"{channels} channels need luminance weights")
    w = np.asarray(luminance, dtype=np.float64).reshape(-1)
    if w.shape != (channels,) or not np.all(np.isfinite(w)):
        raise ValueError(f"{w.size} luminance weights for {channels} channels")
    return w


def _map_planes(image, layout: str) -> list[np.ndarray]:
    """Channel planes: ``(H, W)`` each for lat-long, ``(6, s, s)`` each for cube faces."""
    return _map_source(image, layout)[0]


def _map_source(image, layout: str) -> tuple[list[np.ndarray], np.ndarray | None]:
    """Channel planes, and the interleaved ``(..., C)`` array they are views of (if any)."""
    nd = 2 if layout == LATLONG else 3
    inter = None
    if isinstance(image, (list, tuple)):
        planes = [np.asarray(p) for p in image]
    else:
        a = np.asarray(image)
        if a.ndim == nd:
            planes = [a]
        elif a.ndim == nd + 1:
            planes = [a[..., c] for c in range(a.shape[-1])]
            inter = a
        else:
            raise ValueError(f"a map of {nd} or {nd + 1} dimensions is expected, got {a.shape}")
    if not planes or any(p.shape != planes[0].shape or p.ndim != nd for p in planes):
        raise ValueError("channel planes must be a non-empty list of equally shaped arrays")
    sh = planes[0].shape
    if layout == LATLONG:
        if min(sh) < 1:
            raise ValueError(f"empty map of shape {sh}")
    elif layout in CUBE_LAYOUTS:
        if sh[0] != 6 or sh[1] != sh[2] or sh[1] < 1:
            raise ValueError(f"cube maps are six square faces (6, s, s) per channel, got {sh}")
    else:
        raise ValueError(f"unknown layout {layout!r}")
    return planes, inter


@lru_cache(maxsize=16)
def _latlong_tables(width: int, height: int, order: int):
    """Exact per-row and per-column integrals of the aux-frame basis of a lat-long map.

    In the aux frame ``d' = (z, x, y)`` of :data:`shbake.conventions.AUX_FROM_WORLD`
    the lat-long rows are rings about the pole: ``Y_lm(Q d) = √2 K_lm P_l^m(sin lat)
    cos/sin(m lon)``, so the integral of a basis function over a texel is the
    product of a row integral ``∫ K P_l^m(sin lat) cos lat dlat`` (Gauss–Legendre,
    exact to rounding) and a column integral ``∫ cos/sin(m lon) dlon`` (closed
    form).  These are the tables of :class:`shbake.core.projection.LatLongProjector`
    (its cached :func:`~shbake.core.projection.latlong_row_weights` and
    :func:`~shbake.core.projection.latlong_column_weights`), so a few texels are
    integrated exactly as the projection integrates the whole map.

    Returns ``(rows (H, n²), cols (W, 2n-1), col_of (n²,), A (n², n²))``: ``rows``
    the row factor of flat index ``k`` (with the real basis' √2 for ``m ≠ 0``),
    ``cols`` the column integrals of ``cos(m lon)`` (``m = 0..n-1``) then
    ``sin(m lon)`` (``m = 1..n-1``), ``col_of[k]`` the column of ``cols`` that flat
    index ``k`` uses (``cos |m|`` for ``m ≥ 0``, ``sin |m|`` for ``m < 0``), and ``A``
    the fixed rotation from aux-frame to world-frame coefficients (``c = A c'``).
    """
    from shbake.core.projection import (  # here: most users of this module never project
        _aux_to_world,
        latlong_column_weights,
        latlong_row_weights,
    )

    n = order
    rw = latlong_row_weights(height, n)  # (H, n, n): [row, l, m]
    cos_w, sin_w = latlong_column_weights(width, n)
    ls = np.repeat(np.arange(n), 2 * np.arange(n) + 1)
    ms = np.arange(n * n) - ls * ls - ls  # flat k = l² + l + m
    am = np.abs(ms)
    rows = rw[:, ls, am] * np.where(am > 0, math.sqrt(2.0), 1.0)
    cols = np.ascontiguousarray(np.concatenate([cos_w, sin_w[:, 1:]], axis=1))
    col_of = np.where(ms >= 0, am, n - 1 + am)
    for a in (rows, cols, col_of):
        a.flags.writeable = False
    return rows, cols, col_of, _aux_to_world(n)


#: Side of the square blocks of texels the clamped-cosine sums are bounded by.
_TILE = 16
#: Fewer texels than this are summed directly (:func:`_clamped_sums_tiled` pays off above).
_TILED_MIN_TEXELS = 1024
#: (normal, tile) or (segment, coefficient) pairs per block of temporaries (8 MiB of float64).
_PAIRS = 1 << 20


def _clamped_sums_tiled(dirs, wv, normals, tiles) -> np.ndarray:
    """``Σ_t wv_t max(0, n·ω_t)`` at every normal, by tiles of nearby texels; shape ``(N,)``.

    For each tile (texels of equal ``tiles`` key) take the cap about the mean
    direction ``c`` of its texel centres that holds them all, of half-angle
    ``r`` (``cos r = min_t c·ω_t``).  A normal with ``n·c > sin r`` sees every
    texel of the tile, which then adds exactly ``n · Σ_t wv_t ω_t`` (one matrix
    product for all such pairs); with ``n·c < -sin r`` it sees none; only the
    pairs in between — the tiles its horizon may cross, a few per normal — are
    summed texel by texel.  Equal to the direct sum
    (:func:`shbake.core.reference.brute_force_irradiance`) to rounding: a
    texel classified by a cap bound that rounding moved has ``n·ω = 0`` to
    rounding, and adds nothing either way.
    """
    k = len(wv)
    o = np.argsort(tiles, kind="stable")
    d, w = dirs[o], wv[o]
    first = _segment_starts(tiles[o])
    nt = len(first)
    size = np.diff(np.concatenate([first, [k]]))
    tile_of = np.repeat(np.arange(nt), size)
    moment = np.add.reduceat(d * w[:, None], first, axis=0)  # (T, 3)
    centre = np.add.reduceat(d, first, axis=0)
    centre /= np.linalg.norm(centre, axis=1, keepdims=True)
    cos_r = np.minimum.reduceat(np.einsum("ij,ij->i", d, centre[tile_of]), first)
    # sin r, a little larger (rounding of cos r); a tile wider than a hemisphere: always crossed
    sin_r = np.where(cos_r > 0, np.sqrt(np.maximum(0.0, 1.0 - cos_r * cos_r)) + 1e-12, np.inf)
    out = np.zeros(len(normals))
    bounds = np.concatenate([first, [k]]).tolist()
    step = max(1, _PAIRS // max(1, len(normals)))  # tiles per block: (N, tiles) temporaries
    for t0 in range(0, nt, step):
        t1 = min(nt, t0 + step)
        g = normals @ centre[t0:t1].T  # (N, Tb)
        out += np.einsum("nt,nt->n", normals @ moment[t0:t1].T, g > sin_r[t0:t1])
        crossed = (np.abs(g) <= sin_r[t0:t1]).T  # (Tb, N)
        for t in np.flatnonzero(crossed.any(axis=1)).tolist():
            sel = np.flatnonzero(crossed[t])
            i, j = bounds[t0 + t], bounds[t0 + t + 1]
            b = normals[sel] @ d[i:j].T
            np.maximum(b, 0.0, out=b)
            out[sel] += b @ w[i:j]
    return out


def _segment_starts(keys: np.ndarray) -> np.ndarray:
    """First position of every run of equal values in sorted ``keys``."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))


class _Grid:
    """Texel geometry of one map: directions, solid angles, neighbours, basis integrals."""

    def __init__(self, layout: str, shape: tuple):
        self.layout = layout
        self.shape = tuple(int(x) for x in shape)
        self.size = int(np.prod(self.shape))
        if layout == LATLONG:
            self.height, self.width = self.shape
            self.row_sa = latlong_row_solid_angles(self.width, self.height)
            self.h = math.pi / self.height
        else:
            self.s = self.shape[1]
            self.mats = cube_face_matrices(layout)
            self.h = math.pi / (2 * self.s)

    # -- geometry of a few texels
    def directions(self, idx: np.ndarray) -> np.ndarray:
        if self.layout == LATLONG:
            y, x = np.divmod(idx, self.width)
            lat = -math.pi * ((y + 0.5) / self.height - 0.5)
            lon = -_TWO_PI * ((x + 0.5) / self.width - 0.5)
            cl = np.cos(lat)
            return np.stack([np.sin(lon) * cl, np.sin(lat), np.cos(lon) * cl], axis=1)
        s = self.s
        f, rc = np.divmod(idx, s * s)
        r, c = np.divmod(rc, s)
        p = np.stack([2.0 * (c + 0.5) / s - 1.0, 2.0 * (r + 0.5) / s - 1.0, np.ones(len(idx))], 1)
        v = np.einsum("kij,kj->ki", self.mats[f], p)
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def solid_angles(self, idx: np.ndarray) -> np.ndarray:
        if self.layout == LATLONG:
            return self.row_sa[idx // self.width]
        s = self.s
        r, c = np.divmod(idx % (s * s), s)

        def f(x, y):  # the exact formula of layouts.cube_texel_solid_angles
            return np.arctan2(x * y, np.sqrt(1.0 + x * x + y * y))

        x0, x1 = 2.0 * c / s - 1.0, 2.0 * (c + 1) / s - 1.0
        y0, y1 = 2.0 * r / s - 1.0, 2.0 * (r + 1) / s - 1.0
        return f(x1, y1) - f(x0, y1) - f(x1, y0) + f(x0, y0)

    def neighbours(self, idx: np.ndarray) -> np.ndarray:
        """Flat indices of the 8 neighbours on the sphere of every texel, ``(K, 8)``.

        Lat-long: columns wrap at the seam; above the top row (below the
        bottom row) lies the same row, half a turn round (``x + W/2``).  Cube:
        the neighbour's position on the face plane, extended past the face
        edge, is mapped to the texel of the face that contains its direction.
        """
        offs = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
        out = np.empty((len(idx), 8), dtype=np.int64)
        if self.layout == LATLONG:
            hh, ww = self.height, self.width
            y, x = np.divmod(idx, ww)
            for j, (dy, dx) in enumerate(offs):
                ny, nx = y + dy, x + dx
                over = (ny < 0) | (ny >= hh)
                ny = np.where(ny < 0, -1 - ny, np.where(ny >= hh, 2 * hh - 1 - ny, ny))
                nx = np.where(over, nx + ww // 2, nx) % ww
                out[:, j] = ny * ww + nx
            return out
        s = self.s
        f, rc = np.divmod(idx, s * s)
        r, c = np.divmod(rc, s)
        mf = self.mats[f]
        for j, (dy, dx) in enumerate(offs):
            p = np.stack(
                [2.0 * (c + dx + 0.5) / s - 1.0, 2.0 * (r + dy + 0.5) / s - 1.0, np.ones(len(idx))],
                1,
            )
            v = np.einsum("kij,kj->ki", mf, p)
            axis = np.argmax(np.abs(v), axis=1)
            neg = v[np.arange(len(v)), axis] < 0
            nf = 2 * axis + neg
            qv = np.einsum("kji,kj->ki", self.mats[nf], v)  # M_fᵀ v: (u w, v w, w)
            u = qv[:, 0] / qv[:, 2]
            w = qv[:, 1] / qv[:, 2]
            nc = np.clip(np.floor((u + 1.0) * 0.5 * s), 0, s - 1).astype(np.int64)
            nr = np.clip(np.floor((w + 1.0) * 0.5 * s), 0, s - 1).astype(np.int64)
            out[:, j] = nf * s * s + nr * s + nc
        return out

    def basis_sums(
        self, idx: np.ndarray, values: np.ndarray, order: int, groups=None, count: int = 0
    ) -> np.ndarray:
        """``Σ_t values_t ⊗ ∫_texel Y_k`` over texels ``idx``: shape ``(n², C)``.

        Lat-long: the exact texel integrals, as :mod:`shbake.core.projection`
        integrates a texel-constant map and by its separable route (per row,
        the ``2n - 1`` column integrals of ``cos/sin(m lon)`` summed over the
        row's texels; then the row integrals; then the fixed aux-to-world
        rotation): ``O(K n + rows · n²)`` for ``K`` texels instead of
        ``O(K n²)``.  Cube: ``Y_k(centre) · ΔΩ`` with the exact solid angle (as
        its cube projection does).

        With ``groups`` (``(K,)`` integers in ``0 .. count-1``) and one value per
        texel, the sums are taken per group: shape ``(n², count)``, column
        ``g`` the sum over the texels of group ``g`` (e.g. one light's excess).
        """
        n = order
        k = len(idx)
        vals = np.asarray(values, dtype=np.float64).reshape(k, -1)
        if groups is not None:
            g = np.asarray(groups, dtype=np.int64).reshape(k)
            if vals.shape[1] != 1:
                raise ValueError("grouped basis sums take one value per texel")
        if self.layout != LATLONG:
            if groups is not None:  # a column per group: zero outside it
                cols = np.zeros((k, int(count)))
                cols[np.arange(k), g] = vals[:, 0]
                vals = cols
            out = np.zeros((n * n, vals.shape[1]))
            for b in range(0, k, 8192):
                i = idx[b : b + 8192]
                basis = sh_eval(self.directions(i), n) * self.solid_angles(i)[:, None]
                out += basis.T @ vals[b : b + 8192]
            return out
        rows, cols, col_of, a = _latlong_tables(self.width, self.height, n)
        y, x = np.divmod(np.asarray(idx, dtype=np.int64), self.width)
        key = y if groups is None else g * self.height + y
        if np.any(key[1:] < key[:-1]):
            o = np.argsort(key, kind="stable")
            key, x, vals = key[o], x[o], vals[o]
        # per (group, row) segment, the Fourier sums Σ_t v_t ∫cos/sin(m lon) of its texels
        # (one small product per segment: there are about as many as the rows spanned)
        first = _segment_starts(key)
        kk = key[first]
        seg = np.empty((len(first), cols.shape[1], vals.shape[1]))
        bounds = np.concatenate([first, [k]]).tolist()
        for s, (i, j) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
            np.matmul(cols[x[i:j]].T, vals[i:j], out=seg[s])
        # then the row integrals, a block of segments at a time: (segments, n², C), summed
        # over the rows of each group
        out = np.zeros((n * n, vals.shape[1]) if groups is None else (int(count), n * n))
        step = max(1, _PAIRS // (n * n * vals.shape[1]))
        for s0 in range(0, len(kk), step):
            kb = kk[s0 : s0 + step]
            part = rows[kb % self.height][:, :, None] * seg[s0 : s0 + step][:, col_of, :]
            if groups is None:
                out += part.sum(axis=0)
                continue
            gk = kb // self.height
            gs = _segment_starts(gk)
            out[gk[gs]] += np.add.reduceat(part[:, :, 0], gs, axis=0)
        return a @ (out if groups is None else out.T)

    def tiles(self, idx: np.ndarray) -> np.ndarray:
        """Tile of every texel ``idx``: blocks of ``_TILE × _TILE`` texels of a lat-long map
        (rows × columns) or of one cube face, numbered in flat order."""
        t = _TILE
        if self.layout == LATLONG:
            y, x = np.divmod(idx, self.width)
            return (y // t) * -(-self.width // t) + x // t
        s = self.s
        f, rc = np.divmod(idx, s * s)
        r, c = np.divmod(rc, s)
        per = -(-s // t)
        return (f * per + r // t) * per + c // t

    def clamped_sums(
        self,
        idx: np.ndarray,
        values: np.ndarray,
        normals: np.ndarray,
        directions=None,
        solid_angles=None,
    ) -> np.ndarray:
        """``Σ_t values_t ΔΩ_t max(0, n·ω_t)`` at ``normals (N, 3)``: shape ``(N,)``.

        The brute-force irradiance of the texels ``idx`` with one radiance each
        (:func:`shbake.core.reference.brute_force_irradiance`: texel centres
        ``ω_t``, exact solid angles ``ΔΩ_t`` — ``directions`` and ``solid_angles``
        if given, as :class:`BrightTexels` holds them), equal to it to rounding,
        by tiles (:func:`_clamped_sums_tiled`) when the texels are many.
        """
        nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        idx = np.asarray(idx, dtype=np.int64)
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        d = self.directions(idx) if directions is None else np.asarray(directions, np.float64)
        sa = self.solid_angles(idx) if solid_angles is None else np.asarray(solid_angles)
        if len(idx) < _TILED_MIN_TEXELS:
            return brute_force_irradiance(v[:, None], d, sa, nrm)[:, 0]
        return _clamped_sums_tiled(d, v * sa, nrm, self.tiles(idx))

    # -- one pass over the whole map
    def blocks(self):
        """``(flat offset, index, solid angles)`` per block of rows; ``plane[index]`` is 2-D."""
        if self.layout == LATLONG:
            hh, ww = self.height, self.width
            step = max(1, (1 << 16) // ww)
            for r0 in range(0, hh, step):
                r1 = min(hh, r0 + step)
                yield r0 * ww, (slice(r0, r1),), self.row_sa[r0:r1]
            return
        s = self.s
        sa = cube_texel_solid_angles(s)
        step = max(1, (1 << 16) // s)
        for f in range(6):
            for r0 in range(0, s, step):
                r1 = min(s, r0 + step)
                yield f * s * s + r0 * s, (f, slice(r0, r1)), sa[r0:r1]


@dataclass(frozen=True, eq=False)
class BrightTexels:
    """Texels whose luminance exceeds a threshold, and the map's luminance moments.

    Found in one pass over the map (:func:`find_bright_texels`); every later
    step works on these few texels only.  Arrays are aligned, texels in
    ascending flat index (lat-long ``y·W + x``; cube ``f·s² + r·s + c``).
    """

    layout: str
    shape: tuple  # (H, W) or (6, s, s)
    threshold: float
    luminance_weights: np.ndarray  # (C,)
    indices: np.ndarray  # (K,) int64
    radiance: np.ndarray  # (K, C) float64, the map's texel values
    luminance: np.ndarray  # (K,)
    directions: np.ndarray  # (K, 3)
    solid_angles: np.ndarray  # (K,)
    luminance_power: float  # ∫ Y dω over the whole map (float32-summed if screened)
    luminance_energy: float | None = None  # ∫ Y² dω (when moments were asked for)
    luminance_abs_power: float | None = None  # ∫ |Y| dω

    @property
    def channels(self) -> int:
        return self.radiance.shape[1]

    def above(self, threshold: float) -> BrightTexels:
        """The subset above a higher ``threshold`` (no new pass over the map)."""
        t = float(threshold)
        if t < self.threshold:
            raise ValueError(f"threshold {t} is below the scanned {self.threshold}")
        k = self.luminance > t
        return BrightTexels(
            self.layout,
            self.shape,
            t,
            self.luminance_weights,
            self.indices[k],
            self.radiance[k],
            self.luminance[k],
            self.directions[k],
            self.solid_angles[k],
            self.luminance_power,
            self.luminance_energy,
            self.luminance_abs_power,
        )


def find_bright_texels(
    image,
    threshold: float,
    *,
    layout: str = LATLONG,
    luminance=None,
    moments: bool = False,
) -> BrightTexels:
    """One vectorised pass: the texels with luminance ``Y > threshold``.

    Parameters
    ----------
    image : array or list of planes
        Lat-long: ``(H, W, C)``, ``(H, W)`` or ``C`` planes ``(H, W)``.  Cube
        (``layout`` one of :data:`shbake.core.layouts.CUBE_LAYOUTS`): the six
        faces as :func:`shbake.core.layouts.split_cube` returns them,
        ``(6, s, s, C)``, ``(6, s, s)`` or ``C`` planes ``(6, s, s)``; the
        layout names the faces' orientation.
    threshold : float
        Luminance threshold ``T > 0`` (map units).
    luminance : sequence of C floats, optional
        Channel weights of ``Y``; Rec. 709 for 3 channels, 1 for one.
    moments : bool
        Also accumulate ``∫ Y² dω`` and ``∫ |Y| dω`` (for the truncation bound).

    The map is read once, in cache-sized blocks of rows; only the bright
    texels' values are kept, in float64, with their exact float64 luminance.
    Maps of float32 or narrower (and ``moments=False``) are screened in
    float32 at ``T·(1 - 1e-5)`` — half the memory traffic of a float64
    conversion — and the candidates tested again exactly, so the set is
    ``Y > T`` except, at worst, a texel within float32 rounding of ``T``
    whose channels nearly cancel (negative channels).  ``luminance_power``
    is then summed in float32 (~1e-7 relative; it only feeds the
    ``power_share`` facts).  Interleaved ``(..., C)`` arrays are reduced by
    one matrix product per block.  Raises ``ValueError`` for a non-finite
    map power.
    """
    planes, inter = _map_source(image, layout)
    grid = _Grid(layout, planes[0].shape)

    def items():
        for off, sl, sa in grid.blocks():
            yield off, [p[sl] for p in planes], sa, None if inter is None else inter[sl]

    return _scan_blocks(items(), grid, planes, threshold, luminance, moments)


def find_bright_texels_in_blocks(
    blocks, shape: tuple, threshold: float, *, luminance=None, moments: bool = False
) -> BrightTexels:
    """:func:`find_bright_texels` of a lat-long map read a block of rows at a time.

    ``blocks`` yields ``(first_row, planes (r, W) per channel)`` covering the
    map once (e.g. :func:`shbake.source.traverse`); ``shape`` is ``(H, W)``.
    The same texels and moments as the whole-map pass, without the whole map.
    """
    grid = _Grid(LATLONG, tuple(shape))
    w = shape[1]

    def items():
        for y0, planes in blocks:
            r = planes[0].shape[0]
            yield y0 * w, list(planes), grid.row_sa[y0 : y0 + r], None

    first = None
    gen = items()
    try:
        first = next(gen)
    except StopIteration:
        raise ValueError("no rows in the map") from None

    def chain():
        yield first
        yield from gen

    return _scan_blocks(chain(), grid, first[1], threshold, luminance, moments)


def _scan_blocks(items, grid, planes, threshold, luminance, moments) -> BrightTexels:
    """The one pass of :func:`find_bright_texels` over ``(offset, planes, solid angles,
    interleaved or None)`` blocks; ``planes`` tells the channels and pixel types."""
    layout = grid.layout
    t = float(threshold)
    if not (math.isfinite(t) and t > 0):
        raise ValueError(f"the threshold must be a positive number, got {threshold!r}")
    lw = _luminance_weights(luminance, len(planes))
    # float32 (and narrower) maps are screened in float32, half the traffic of a
    # float64 conversion; the few candidates are then tested again exactly
    screen = not moments and all(
        p.dtype.kind in "fiu" and p.dtype.itemsize <= 4 and p.dtype != np.float64 for p in planes
    )
    wdt = np.float32 if screen else np.float64
    lwd = lw.astype(wdt)
    t_screen = float(np.float32(t * (1.0 - 1e-5))) if screen else t
    power = energy = absp = 0.0
    found_idx, found_val = [], []
    buf = tmp = None
    for off, blk, sa, inter in items:
        if inter is not None and inter.dtype.kind != "f":
            inter = None
        r, w = blk[0].shape
        if buf is None or buf.size < r * w:
            buf, tmp = np.empty(r * w, wdt), np.empty(r * w, wdt)
        y = buf[: r * w].reshape(r, w)
        z = tmp[: r * w].reshape(r, w)
        if inter is not None:  # channels interleaved: one product, no strided passes
            np.matmul(inter.astype(wdt, copy=False), lwd, out=y)
        else:
            np.multiply(blk[0], lwd[0], out=y, dtype=wdt)
            for p, wc in zip(blk[1:], lwd[1:], strict=True):
                np.multiply(p, wc, out=z, dtype=wdt)
                y += z
        if sa.ndim == 1:  # lat-long: one solid angle per row
            power += float(np.sum(sa.astype(wdt) @ y, dtype=np.float64))
            if moments:
                energy += float(np.einsum("ij,ij->i", y, y) @ sa)
                absp += float(np.abs(y, out=z).sum(axis=1) @ sa)
        else:
            power += float(np.einsum("ij,ij->", y, sa))
            if moments:
                energy += float(np.einsum("ij,ij,ij->", y, y, sa))
                absp += float(np.einsum("ij,ij->", np.abs(y, out=z), sa))
        loc = np.flatnonzero(y > t_screen)
        if loc.size:
            rr, cc = np.divmod(loc, w)
            val = np.stack([p[rr, cc] for p in blk], axis=1).astype(np.float64)
            if screen:
                keep = val @ lw > t
                loc, val = loc[keep], val[keep]
            found_idx.append(loc + off)
            found_val.append(val)
    if not math.isfinite(power):
        raise ValueError("the map's luminance power is not finite (inf or NaN texels)")
    if found_idx:
        idx = np.concatenate(found_idx).astype(np.int64)
        val = np.concatenate(found_val)
    else:
        idx = np.zeros(0, dtype=np.int64)
        val = np.zeros((0, len(planes)))
    return BrightTexels(
        layout,
        grid.shape,
        t,
        lw,
        idx,
        val,
        val @ lw,
        grid.directions(idx),
        grid.solid_angles(idx),
        power,
        energy if moments else None,
        absp if moments else None,
    )


def _union_labels(count: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of ``count`` nodes joined by edges ``(a, b)``: each node's label
    is the smallest node of its component.

    Roots are hooked onto the smaller neighbouring root, with full path
    compression, until every edge joins equal labels (a few vectorised rounds).
    """
    a, b = np.minimum(a, b), np.maximum(a, b)  # undirected
    lab = np.arange(count)
    while a.size:
        la, lb = lab[a], lab[b]
        ne = la != lb
        if not ne.any():
            break
        a, b, la, lb = a[ne], b[ne], la[ne], lb[ne]
        np.minimum.at(lab, np.maximum(la, lb), np.minimum(la, lb))
        while True:
            nxt = lab[lab]
            if np.array_equal(nxt, lab):
                break
            lab = nxt
    return lab


def _label_components(grid: _Grid, idx: np.ndarray) -> np.ndarray:
    """Connected-component labels (``0..n-1``) of texels ``idx`` (ascending), 8-connected.

    Labels are numbered in the order of each component's first texel.  Lat-long
    maps: by runs of consecutive texels in a row (:func:`_label_runs_latlong`);
    cube maps: every texel's neighbours (:meth:`_Grid.neighbours`) are looked
    up among the given texels by binary search.  Both join exactly the pairs
    :meth:`_Grid.neighbours` makes neighbours.
    """
    k = len(idx)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    if grid.layout == LATLONG:
        return _label_runs_latlong(grid, idx)
    return _label_texels(grid, idx)


def _label_texels(grid: _Grid, idx: np.ndarray) -> np.ndarray:
    """:func:`_label_components` texel by texel (any layout; the reference of the runs)."""
    k = len(idx)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    nb = grid.neighbours(idx)
    pos = np.searchsorted(idx, nb)
    ok = idx[np.minimum(pos, k - 1)] == nb
    src = np.broadcast_to(np.arange(k)[:, None], nb.shape)[ok]
    # undirected: across a cube edge the neighbour relation need not be symmetric
    lab = _union_labels(k, src, pos[ok])
    return np.unique(lab, return_inverse=True)[1].astype(np.int64)


def _label_runs_latlong(grid: _Grid, idx: np.ndarray) -> np.ndarray:
    """:func:`_label_components` of lat-long texels, joining runs instead of texels.

    A run is a maximal set of bright texels at consecutive columns of one row.
    Two runs touch (8-connected, :meth:`_Grid.neighbours`) when they are in
    adjacent rows and their column ranges, widened by one, overlap — columns
    wrap at the seam (column 0 touches column ``W-1``, in its own row and the
    rows beside it) — or, in the top (bottom) row, when one overlaps the other
    turned half a turn round (columns ``x + W//2 - 1 .. x + W//2 + 1``, across
    the pole).  Runs are found among the runs of the queried row by binary
    search of their start and end columns, so the cost grows with the number of
    runs (about the rows a light spans), not with its texels.
    """
    ww, hh = grid.width, grid.height
    k = len(idx)
    y, x = np.divmod(idx, ww)
    brk = np.ones(k, dtype=bool)
    brk[1:] = (idx[1:] != idx[:-1] + 1) | (y[1:] != y[:-1])
    rs = np.flatnonzero(brk)  # first texel of each run
    re = np.concatenate([rs[1:], [k]]) - 1  # last texel of each run
    ry, rx0, rx1 = y[rs], x[rs], x[re]
    nr = len(rs)
    # the queries (run, row, first column, last column): runs of ``row`` meeting those
    # columns (-1 .. W allowed) touch the run
    every = np.arange(nr)
    last = np.full(nr, ww - 1)
    zero = np.zeros(nr, dtype=np.int64)
    nxt = ry < hh - 1
    left, right = rx0 == 0, rx1 == ww - 1
    q = [
        (nxt, ry + 1, rx0 - 1, rx1 + 1),  # the next row, diagonals too
        (left, ry, last, last),  # column 0 touches column W-1: in the same row,
        (left & nxt, ry + 1, last, last),  # and in the next
        (right & nxt, ry + 1, zero, zero),  # column W-1 touches column 0 of the next row
    ]
    for pole in {0, hh - 1}:  # across a pole: the same row, half a turn round
        at = ry == pole
        length = rx1 - rx0 + 3
        whole = at & (length >= ww)
        lo = (rx0 + ww // 2 - 1) % ww
        hi = lo + length - 1
        part = at & ~whole
        q += [
            (whole, ry, zero, last),
            (part, ry, lo, np.minimum(hi, ww - 1)),
            (part & (hi >= ww), ry, zero, hi - ww),
        ]
    which = np.concatenate([every[m] for m, _, _, _ in q])
    row = np.concatenate([r[m] for m, r, _, _ in q])
    lo = np.concatenate([a[m] for m, _, a, _ in q])
    hi = np.concatenate([b[m] for m, _, _, b in q])
    # keys with room for columns -1 .. W in every row: K(y, x) = y (W + 2) + x + 1; the runs
    # meeting a query are those from the first that ends at or after its first column to
    # the last that starts at or before its last column
    span = ww + 2
    s_key, e_key = ry * span + rx0 + 1, ry * span + rx1 + 1
    p0 = np.searchsorted(e_key, row * span + lo + 1, "left")
    p1 = np.searchsorted(s_key, row * span + hi + 1, "right")
    cnt = np.maximum(p1 - p0, 0)
    total = int(cnt.sum())
    off = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    src, dst = np.repeat(which, cnt), np.repeat(p0, cnt) + off
    lab = _union_labels(nr, src, dst) if total else np.arange(nr)
    texel_lab = np.repeat(lab, re - rs + 1)
    return np.unique(texel_lab, return_inverse=True)[1].astype(np.int64)


@dataclass(frozen=True)
class _Component:
    members: np.ndarray  # positions in the BrightTexels arrays
    light: DiskLight
    luminance_power: float
    excess_luminance_sq: float  # Σ (Y² - T²) dΩ: the energy it takes out of ∫Y²


def _components(
    bright: BrightTexels, min_angular_radius: float, limit: int | None = None, labels=None
) -> list[_Component]:
    """Components of the bright texels as disk lights, largest luminance power first
    (the first ``limit`` of them only, when given; ``labels``: their
    :func:`_label_components`, when known)."""
    grid = _Grid(bright.layout, bright.shape)
    t = bright.threshold
    k = len(bright.indices)
    if k == 0:
        return []
    lab = _label_components(grid, bright.indices) if labels is None else labels
    ncomp = int(lab.max()) + 1
    y = bright.luminance
    sa = bright.solid_angles
    r = bright.radiance
    # residual texel L·T/Y keeps the chroma; the excess is the rest
    res = r * (t / y)[:, None]
    exc = r - res
    wts = (y - t) * sa  # excess luminance power of each texel (> 0)
    wsum = np.bincount(lab, wts, ncomp)
    mvec = np.stack([np.bincount(lab, wts * bright.directions[:, i], ncomp) for i in range(3)], 1)
    mlen = np.linalg.norm(mvec, axis=1)
    mhat = np.where(
        mlen[:, None] > 0, mvec / np.where(mlen > 0, mlen, 1.0)[:, None], [0.0, 1.0, 0.0]
    )
    # 1 - |mean| = Σ w (1 - ω·m̂)/Σw = Σ w |ω - m̂|²/2 / Σw: no cancellation for small caps
    dev = bright.directions - mhat[lab]
    spread = np.bincount(lab, wts * 0.5 * np.einsum("ij,ij->i", dev, dev), ncomp) / wsum
    ex_power = np.stack([np.bincount(lab, exc[:, c] * sa, ncomp) for c in range(r.shape[1])], 1)
    esq = np.bincount(lab, (y * y - t * t) * sa, ncomp)
    order = np.lexsort((np.arange(ncomp), -wsum))
    by_label = np.argsort(lab, kind="stable")
    starts = np.concatenate([[0], np.cumsum(np.bincount(lab, None, ncomp))[:-1]])
    sa_max = np.maximum.reduceat(sa[by_label], starts)  # the largest texel of each
    members = np.split(by_label, starts[1:])
    out = []
    for j in order if limit is None else order[: max(0, int(limit))]:
        # a uniform cap's mean direction has length (1 + cos α)/2: 1 - cos α = 2 (1 - |m|)
        alpha = 2.0 * math.asin(math.sqrt(min(1.0, max(0.0, spread[j]))))
        # floor: the cap of one texel's solid angle (the finest source the map can hold)
        alpha_texel = 2.0 * math.asin(math.sqrt(min(1.0, sa_max[j] / _FOUR_PI)))
        alpha = min(max(alpha, alpha_texel, float(min_angular_radius)), math.pi * (1 - 1e-12))
        omega = _FOUR_PI * math.sin(0.5 * alpha) ** 2
        light = DiskLight(mhat[j], alpha, ex_power[j] / omega)
        out.append(_Component(members[j], light, float(wsum[j]), float(esq[j])))
    return out


@dataclass(frozen=True, eq=False)
class LightExtraction:
    """Lights taken out of a map, and exactly what was taken.

    The residual map is the map with ``excess`` subtracted at ``indices``
    (:meth:`residual_planes`); every light's power is exactly the excess
    power of its texels, so ``∫ residual + Σ power = ∫ map`` to rounding.

    Attributes
    ----------
    lights : tuple of :class:`DiskLight`
        Largest luminance power first.
    threshold : float
        Luminance threshold ``T``; a removed texel's residual is ``L · T/Y(L)``.
    indices : ndarray ``(K,)``
        Flat indices of the removed texels (lat-long ``y·W + x``; cube faces
        ``f·s² + r·s + c``), ascending.
    excess, residual : ndarray ``(K, C)``
        The part of each removed texel given to a light, and the part left.
    owner : ndarray ``(K,)``
        Index into ``lights`` of each removed texel.
    directions, solid_angles : ndarray
        Texel-centre directions ``(K, 3)`` and solid angles ``(K,)``.
    facts : tuple of dict
        Per light: ``texel_count``, ``power`` (per channel), ``luminance_power``,
        ``power_share`` (of the map's luminance power ``∫ Y dω``).
    """

    layout: str
    shape: tuple
    threshold: float
    lights: tuple
    indices: np.ndarray
    excess: np.ndarray
    residual: np.ndarray
    owner: np.ndarray
    directions: np.ndarray
    solid_angles: np.ndarray
    luminance_power: float
    facts: tuple = field(default_factory=tuple)

    @property
    def channels(self) -> int:
        return self.excess.shape[1]

    def residual_planes(self, image) -> list[np.ndarray]:
        """The residual map as float64 planes (copies): the map minus the excess texels."""
        planes = _map_planes(image, self.layout)
        if planes[0].shape != self.shape:
            raise ValueError(f"a map of shape {self.shape} expected, got {planes[0].shape}")
        out = []
        for c, p in enumerate(planes):
            q = np.array(p, dtype=np.float64)
            q.reshape(-1)[self.indices] = self.residual[:, c]
            out.append(q)
        return out

    def excess_sh(self, order: int, lights=None) -> np.ndarray:
        """Radiance SH ``(n², C)`` of the removed excess (of ``lights``, indices; all by default).

        Integrated per texel as the layout's projection does (exact texel
        integrals for lat-long, centre × exact solid angle for cube faces),
        so ``project(map) - excess_sh`` is the projection of the residual map.
        """
        n = check_order(order)
        grid = _Grid(self.layout, self.shape)
        sel = slice(None) if lights is None else np.isin(self.owner, list(lights))
        return grid.basis_sums(self.indices[sel], self.excess[sel], n)

    def residual_coeffs(self, coeffs) -> np.ndarray:
        """``coeffs - excess_sh``: the residual's radiance SH from the map's ``(n², C)``."""
        c = np.asarray(coeffs, dtype=np.float64)
        return c - self.excess_sh(order_of(c))


def _extraction(bright: BrightTexels, comps: list[_Component]) -> LightExtraction:
    t = bright.threshold
    if comps:
        members = np.concatenate([c.members for c in comps])
        owner = np.concatenate([np.full(len(c.members), i) for i, c in enumerate(comps)])
        o = np.argsort(members)
        members, owner = members[o], owner[o]
    else:
        members = np.zeros(0, dtype=np.int64)
        owner = np.zeros(0, dtype=np.int64)
    r = bright.radiance[members]
    res = r * (t / bright.luminance[members])[:, None]
    exc = r - res
    facts = []
    for c in comps:
        facts.append(
            {
                "texel_count": int(len(c.members)),
                "power": [float(x) for x in c.light.power],
                "luminance_power": c.luminance_power,
                "power_share": c.luminance_power / bright.luminance_power
                if bright.luminance_power > 0
                else math.nan,
            }
        )
    return LightExtraction(
        bright.layout,
        bright.shape,
        t,
        tuple(c.light for c in comps),
        bright.indices[members],
        exc,
        res,
        owner,
        bright.directions[members],
        bright.solid_angles[members],
        bright.luminance_power,
        tuple(facts),
    )


def extract_lights(
    image,
    threshold: float,
    *,
    layout: str = LATLONG,
    luminance=None,
    max_lights: int | None = None,
    min_angular_radius: float = 0.0,
    bright: BrightTexels | None = None,
) -> LightExtraction:
    """Take the compact bright sources out of a map as disk lights (EEVEE-style clamp).

    1. **Threshold** on luminance ``Y = Σ w_c L_c`` (Rec. 709 unless given):
       texels with ``Y > T`` are bright (one pass, :func:`find_bright_texels`).
    2. **Brightness clamp** (Blender EEVEE sun extraction): a bright texel
       keeps ``L · T/Y(L)`` — its chroma, and no negative value the map did
       not have — and the excess ``L · (1 - T/Y)`` goes to a light.
    3. **Components on the sphere**, 8-connected: lat-long columns wrap at the
       seam and the top (bottom) row touches itself half a turn round across
       the pole; cube texels touch across face edges.  One component is one
       light, so a clipped, flat-topped sun or a sun across a seam or a face
       edge is one light.  The ``max_lights`` components of largest luminance
       excess power are kept; the others stay in the residual.
    4. **Per light** (Debevec 2005: lights at energy centroids):
       ``direction`` is the normalised excess-luminance-power-weighted mean
       ``m`` of the texel directions.  A uniform cap's mean direction has
       length ``(1 + cos α)/2``, so ``1 - cos α = 2(1 - |m|)`` gives ``α``
       (computed as ``Σ w |ω - m̂|²/2`` without cancellation).  With this
       ``α`` the disk has exactly the texels' first moment, so its irradiance
       equals theirs (in luminance) at every normal that sees all of both.
       Lower bound: the cap whose solid angle is the component's largest
       texel (``4π sin²(α/2) = ΔΩ``), the finest source the map can hold —
       a one-texel component becomes a disk of that texel's size and
       radiance; also ``min_angular_radius``.  ``radiance = Σ excess·ΔΩ /
       Ω_disk`` per channel, so power is conserved exactly.

    Parameters
    ----------
    image : array or list of planes
        As in :func:`find_bright_texels` (lat-long planes ``(H, W)`` or cube
        faces ``(6, s, s)`` per channel).  May be ``None`` with ``bright``.
    threshold : float
        ``T`` in luminance units.
    layout : str
        ``"latlong"`` or a cube layout (faces' orientation).
    max_lights : int, optional
        Keep at most this many lights (all components by default).
    min_angular_radius : float
        Smallest disk half-angle (radians).
    bright : BrightTexels, optional
        A pass at a threshold ``≤ T`` to reuse (no new pass over the map).

    Returns
    -------
    LightExtraction
    """
    if bright is None:
        bright = find_bright_texels(image, threshold, layout=layout, luminance=luminance)
    elif float(threshold) != bright.threshold:
        bright = bright.above(threshold)
    comps = _components(bright, min_angular_radius)
    if max_lights is not None:
        comps = comps[: max(0, int(max_lights))]
    return _extraction(bright, comps)


def light_model_error(extraction: LightExtraction, normals, lights=None) -> np.ndarray:
    """Exact error of the disks against the texels they replace, ``(N, C)``.

    ``Σ_i radiance_i · cap_irradiance(n, d_i, α_i) - Σ_t excess_t max(0, n·ω_t) ΔΩ_t``
    at ``normals (N, 3)``: the brute-force irradiance of (disks − removed
    excess) in the texel model of :func:`shbake.core.reference.brute_force_irradiance`
    (texel centres, exact solid angles).  Only the removed texels are summed,
    so it is cheap.  ``lights`` selects light indices (all by default).
    """
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    ids = range(len(extraction.lights)) if lights is None else list(lights)
    sel = np.isin(extraction.owner, list(ids))
    disks = lights_irradiance(
        [extraction.lights[i] for i in ids], nrm, channels=extraction.channels
    )
    if not sel.any():
        return disks
    texels = brute_force_irradiance(
        extraction.excess[sel], extraction.directions[sel], extraction.solid_angles[sel], nrm
    )
    return disks - texels


# --------------------------------------------------------------------------- choosing


@dataclass(frozen=True, eq=False)
class LightChoice:
    """What :func:`choose_lights` picked, and why.

    Attributes
    ----------
    lights : tuple of DiskLight
    extraction : LightExtraction
        The removed texels (its ``lights`` are ``lights``).
    threshold : float or None
        Luminance threshold used (``None`` when no light is kept).
    order : int
        SH order the errors are predicted for.
    predicted_error : float
        Predicted relative RMS irradiance error of the chosen model: the
        residual's truncation bound plus the lights' own error (relative to
        the whole map's mean irradiance).
    predicted_error_without_lights : float
        The truncation bound of the plain map at ``order``.
    residual_coeffs : ndarray ``(N², C)``
        Radiance SH of the residual at the order of the coefficients given.
    candidates : tuple of dict
        Every ``(threshold, lights)`` evaluated: ``threshold``, ``factor``
        (multiple of the mean luminance radiance), ``lights``, ``truncation``,
        ``light_error``, ``predicted_error``, ``stored_numbers``, ``score``.
    facts : tuple of dict
        The extraction's facts plus ``irradiance_share``: the light's share
        of the total irradiance on a surface facing it (residual SH at the
        coefficients' order + all lights).
    """

    lights: tuple
    extraction: LightExtraction
    threshold: float | None
    order: int
    predicted_error: float
    predicted_error_without_lights: float
    residual_coeffs: np.ndarray
    candidates: tuple
    facts: tuple


def _disk_minus_texels(comp, ey, sub, m, nrm, lw, grid) -> np.ndarray:
    """Luminance irradiance of a light's disk minus that of the texels it replaces, at ``nrm``.

    The disk has exactly the texels' first moment (:func:`extract_lights`), so
    the two are equal (``n · M``) at every normal that sees all of both, and both
    0 where none is seen: only normals with ``|n·d| ≤ sin ε`` — ``ε`` the largest
    angle from ``d`` of a texel centre or of the cap's rim — are summed by brute
    force (:meth:`_Grid.clamped_sums`); elsewhere the difference is 0 (to rounding).
    """
    d = np.asarray(comp.light.direction, dtype=np.float64)
    cosines = sub.directions[m] @ d
    eps = max(math.acos(max(-1.0, min(1.0, float(cosines.min())))), comp.light.angular_radius)
    out = np.zeros(len(nrm))
    band = np.ones(len(nrm), bool) if eps >= 0.5 * math.pi else np.abs(nrm @ d) <= math.sin(eps)
    if band.any():
        nb = nrm[band]
        disk = (np.asarray(comp.light.radiance) @ lw) * cap_irradiance(
            nb, comp.light.direction, comp.light.angular_radius
        )
        tex = grid.clamped_sums(sub.indices[m], ey, nb, sub.directions[m], sub.solid_angles[m])
        out[band] = disk - tex
    return out


def _weighted_rms(v: np.ndarray, w: np.ndarray) -> float:
    return math.sqrt(float(np.sum(w * v * v) / np.sum(w)))


def choose_lights(
    image,
    coeffs,
    order: int,
    *,
    layout: str = LATLONG,
    luminance=None,
    count: int | None = None,
    threshold: float | None = None,
    factors=DEFAULT_THRESHOLD_FACTORS,
    max_lights: int = MAX_LIGHTS,
    min_angular_radius: float = 0.0,
    normals=None,
    weights=None,
    bright: BrightTexels | None = None,
) -> LightChoice:
    """``--lights auto``: the threshold and lights that minimise predicted error per number.

    For each threshold ``T`` (``factors`` × the mean luminance radiance,
    geometric from 4× to 1024× by default; or the given ``threshold``) and
    each number ``k`` of lights (``0 .. max_lights``, largest power first; or
    exactly ``count``), the predicted relative RMS irradiance error at
    ``order`` is

    * the residual's truncation bound
      (:func:`shbake.core.truncation.predict_irradiance_error` on the
      residual's luminance coefficients ``SH(map) - SH(excess)``, with its
      ``∫Y²`` and ``∫|Y|`` updated exactly from the removed texels), rescaled
      to the whole map's mean irradiance, plus
    * the lights' own relative RMS error (:func:`light_model_error` on
      ``normals``, default :func:`shbake.core.reference.normal_grid` 64×32).

    The choice minimises ``error × stored numbers`` (``order² C + (4 + C) k``,
    :func:`stored_numbers`): a light must lower the error by more than its
    share of the numbers it adds.  Then any kept light whose removal does not
    raise the score is dropped, so a light that does not lower the error is
    never kept; on a map with no compact source none is.  The map is read
    once (at the lowest threshold); everything else works on its bright
    texels.  :func:`choose_lights_orders` makes the same choice for several
    orders at once, sharing everything but the scoring.

    Parameters
    ----------
    image : array or list of planes
        The map, as in :func:`find_bright_texels`.
    coeffs : array_like ``(N², C)``
        Its radiance SH (:func:`shbake.core.projection.project_latlong` /
        ``project_cube``), ``N ≥ order``: bands ``order..N-1`` sharpen the bound.
    order : int
        The SH order that will be stored.
    count, threshold
        Fix the number of lights and/or the luminance threshold (map units).
    factors : sequence of float
        Thresholds to scan, as multiples of the mean luminance radiance.
    bright : BrightTexels, optional
        The map's bright texels and moments found already (with ``moments=True``,
        at or below the lowest threshold scanned), e.g. by
        :func:`find_bright_texels_in_blocks` for a map read in blocks; ``image``
        is then not read (it may be ``None``).

    Returns
    -------
    LightChoice
    """
    n = check_order(order)
    return choose_lights_orders(
        image, coeffs, (n,), layout=layout, luminance=luminance, count=count,
        threshold=threshold, factors=factors, max_lights=max_lights,
        min_angular_radius=min_angular_radius, normals=normals, weights=weights, bright=bright,
    )[n]  # fmt: skip


def choose_lights_orders(
    image,
    coeffs,
    orders,
    *,
    layout: str = LATLONG,
    luminance=None,
    count: int | None = None,
    threshold: float | None = None,
    factors=DEFAULT_THRESHOLD_FACTORS,
    max_lights: int = MAX_LIGHTS,
    min_angular_radius: float = 0.0,
    normals=None,
    weights=None,
    bright: BrightTexels | None = None,
) -> dict[int, LightChoice]:
    """:func:`choose_lights` for every order in ``orders``: ``{order: LightChoice}``.

    Each choice is the one :func:`choose_lights` makes for that order alone
    (the same thresholds, lights, errors and candidates).  What does not
    depend on the order is computed once: the pass over the map, the
    components and disks at every threshold, their excess SH (to the
    coefficients' order ``N``), their exact model error, the truncation bound
    of every combination tried (one bound gives every order) and the residual
    of every distinct choice.  (``--order auto --lights auto`` scores orders
    1..9 this way.)  Parameters as for :func:`choose_lights`.  Runs with BLAS on one
    thread (:func:`shbake.core.projection.one_blas_thread`): its products are small, and
    a second thread only waits on a busy machine.
    """
    from shbake.core.projection import one_blas_thread

    with one_blas_thread():
        return _choose_lights_orders(
            image, coeffs, orders, layout=layout, luminance=luminance, count=count,
            threshold=threshold, factors=factors, max_lights=max_lights,
            min_angular_radius=min_angular_radius, normals=normals, weights=weights,
            bright=bright,
        )  # fmt: skip


def _choose_lights_orders(
    image, coeffs, orders, *, layout, luminance, count, threshold, factors, max_lights,
    min_angular_radius, normals, weights, bright,
) -> dict[int, LightChoice]:  # fmt: skip
    """The body of :func:`choose_lights_orders`."""
    ns = sorted({check_order(o) for o in orders})
    if not ns:
        raise ValueError("no order to choose lights for")
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim == 1:
        c = c[:, None]
    big_n = order_of(c)
    if big_n < ns[-1]:
        raise ValueError(f"coefficients of order {big_n} cannot predict order {ns[-1]}")
    planes = _map_planes(image, layout) if bright is None else None
    nch = len(planes) if bright is None else bright.channels
    if c.shape[1] != nch:
        raise ValueError(f"coefficients have {c.shape[1]} channels, the map {nch}")
    lw = _luminance_weights(luminance, nch)
    cy = c @ lw
    mean_rad = cy[0] / _SQRT_4PI  # mean luminance radiance ∫Y/4π
    if normals is None:
        nrm, nw = normal_grid(64, 32)
    else:
        nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        nw = np.ones(len(nrm)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
    mean_e = math.pi * cy[0] / _SQRT_4PI  # mean irradiance of the whole map
    kmax = max_lights if count is None else int(count)
    if threshold is not None:
        ts = [float(threshold)]
        fs = [float(threshold) / mean_rad if mean_rad > 0 else math.inf]
    elif mean_rad > 0:
        fs = sorted(float(f) for f in factors)
        ts = [f * mean_rad for f in fs]
    else:
        ts, fs = [], []
    t_scan = min(ts) if ts else 1.0
    if bright is None:
        bright = find_bright_texels(planes, t_scan, layout=layout, luminance=lw, moments=True)
    elif bright.luminance_energy is None or t_scan < bright.threshold * (1 - 1e-12):
        raise ValueError(
            f"the bright texels were found above {bright.threshold:g} without moments; "
            f"the scan starts at {t_scan:g}"
        )
    energy, absp = bright.luminance_energy, bright.luminance_abs_power
    base_bound = predict_irradiance_error(cy, energy=energy, abs_power=absp)
    grid = _Grid(layout, bright.shape)
    # per threshold, once for every order: the subset, its components (at most kmax) and
    # per light the luminance SH of its excess, its share of ∫Y² and ∫|Y|, its model error
    per_t = []
    last = (None, None)  # the texels of the previous threshold and their components
    for t in ts:
        sub = bright.above(t) if t != bright.threshold else bright
        comps = []
        if kmax > 0 and len(sub.indices):
            # nested sets: as many texels as at the threshold below means the same texels
            same = last[0] is not None and len(last[0]) == len(sub.indices)
            labels = last[1] if same else _label_components(grid, sub.indices)
            last = (sub.indices, labels)
            comps = _components(sub, min_angular_radius, limit=kmax, labels=labels)
        if not comps:
            per_t.append(None)
            continue
        members = np.concatenate([comp.members for comp in comps])
        owner = np.repeat(np.arange(len(comps)), [len(comp.members) for comp in comps])
        sh_all = grid.basis_sums(
            sub.indices[members], sub.luminance[members] - t, big_n, owner, len(comps)
        )  # the luminance SH of every light's excess at once: a column per light
        info = []
        for j, comp in enumerate(comps):
            m = comp.members
            ey = sub.luminance[m] - t
            info.append(
                (sh_all[:, j], comp.excess_luminance_sq, comp.luminance_power,
                 _disk_minus_texels(comp, ey, sub, m, nrm, lw, grid))
            )  # fmt: skip
        per_t.append((sub, comps, info))

    bounds = {}  # (threshold index, kept lights) -> (bound of every order, c_00, light error)

    def combination(ti, kept):
        key = (ti, tuple(kept))
        if key not in bounds:
            info = per_t[ti][2]
            cres = cy.copy()
            e2, ap = energy, absp
            delta = np.zeros(len(nrm))
            for j in kept:
                sh_y, esq, pw, dlt = info[j]
                cres -= sh_y
                e2 -= esq
                ap -= pw
                delta += dlt
            trunc = predict_irradiance_error(cres, energy=max(e2, 0.0), abs_power=max(ap, 0.0))
            le = _weighted_rms(delta, nw) / mean_e if kept else 0.0
            bounds[key] = (trunc, cres[0], le)
        return bounds[key]

    def evaluate(ti, kept, n):
        trunc, c00, le = combination(ti, kept)
        tr = trunc[n] * c00 / cy[0] if c00 > 0 else math.inf
        err = tr + le
        sn = stored_numbers(n, nch, len(kept))
        return {
            "threshold": ts[ti],
            "factor": fs[ti],
            "lights": len(kept),
            "truncation": tr,
            "light_error": le,
            "predicted_error": err,
            "stored_numbers": sn,
            "score": err * sn,
        }

    residuals = {}  # (threshold index or None, kept lights) -> (extraction, residual, facts)

    def residual(ti, kept):
        key = (ti, tuple(kept))
        if key not in residuals:
            if ti is None:
                ext = _extraction(bright.above(max(ts)) if ts else bright, [])
            else:
                sub, comps, _ = per_t[ti]
                ext = _extraction(sub, [comps[j] for j in kept])
            res = ext.residual_coeffs(c) if ext.lights else c.copy()
            residuals[key] = (ext, res, _irradiance_shares(ext, res, lw))
        return residuals[key]

    out = {}
    for n in ns:
        base = base_bound[n]
        s0 = stored_numbers(n, nch, 0)
        cands = [
            {
                "threshold": None,
                "factor": None,
                "lights": 0,
                "truncation": base,
                "light_error": 0.0,
                "predicted_error": base,
                "stored_numbers": s0,
                "score": base * s0,
            }
        ]
        best = (base * s0, None, [])  # (score, T index, kept positions)
        for ti, entry in enumerate(per_t):
            if entry is None:
                continue
            ncomp = len(entry[1])
            for k in range(1, ncomp + 1) if count is None else [ncomp]:
                kept = list(range(k))
                row = evaluate(ti, kept, n)
                cands.append(row)
                if row["score"] < best[0] or (count is not None and best[1] is None):
                    best = (row["score"], ti, kept)
        score, ti, kept = best
        if ti is not None and count is None:
            # drop any light whose removal does not raise the score
            changed = True
            while changed and kept:
                changed = False
                for j in list(kept):
                    trial = [i for i in kept if i != j]
                    sc = evaluate(ti, trial, n)["score"] if trial else base * s0
                    if sc <= score:
                        kept, score, changed = trial, sc, True
                        break
            if not kept:
                ti = None
        if ti is None:
            chosen_t, err = None, base
            ext, res, facts = residual(None, [])
        else:
            chosen_t = ts[ti]
            err = evaluate(ti, kept, n)["predicted_error"]
            ext, res, facts = residual(ti, kept)
        out[n] = LightChoice(
            ext.lights, ext, chosen_t, n, err, base, res.copy(), tuple(cands), facts
        )
    return out


def _irradiance_shares(ext: LightExtraction, res: np.ndarray, lw: np.ndarray) -> tuple:
    if not ext.lights:
        return ()
    big_n = order_of(res)
    dirs = np.array([li.direction for li in ext.lights])
    al = expand_bands(cosine_lobe_factors(big_n))
    e_sh = (sh_eval(dirs, big_n) * al[None, :]) @ res
    e_li = lights_irradiance(ext.lights, dirs, channels=ext.channels)
    total = (e_sh + e_li) @ lw
    out = []
    for i, (li, f) in enumerate(zip(ext.lights, ext.facts, strict=True)):
        own = float(np.asarray(li.irradiance) @ lw)
        g = dict(f)
        g["irradiance_share"] = own / float(total[i]) if total[i] > 0 else math.nan
        out.append(g)
    return tuple(out)
