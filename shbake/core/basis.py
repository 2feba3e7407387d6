"""Real spherical harmonics with the Condon–Shortley phase, any order.

The basis, its normalisation and its index order are those stated in
:mod:`shbake.conventions`.  Values are computed in float64 by the
normalised associated-Legendre recurrence in ``z`` and the complex power
``(x + i y)^m`` for the azimuthal part, which has no division and is exact at
the poles.

References
----------
- Sloan, P.-P. (2008). Stupid Spherical Harmonics (SH) Tricks. GDC.
- Sloan, P.-P. (2013). Efficient Spherical Harmonic Evaluation. JCGT 2(2).
"""

from __future__ import annotations

import math

import numpy as np

from shbake.conventions import check_order

__all__ = [
    "legendre_normalized",
    "sh_eval",
    "sh_eval_band2",
    "sh_linear_map_matrix",
    "band_slices",
]

_INV_SQRT_4PI = 0.5 / math.sqrt(math.pi)


def band_slices(order: int) -> list[slice]:
    """Slices of the flat coefficient axis, one per band ``l = 0..order-1``."""
    return [slice(l * l, (l + 1) * (l + 1)) for l in range(order)]  # noqa: E741


def legendre_normalized(z: np.ndarray, order: int) -> np.ndarray:
    """Normalised associated Legendre values ``K_lm · P_l^m(z) / (1-z²)^(m/2)``.

    Parameters
    ----------
    z : array_like
        Cosine of the polar angle, any shape ``S``.
    order : int
        Bands ``l = 0 .. order-1``.

    Returns
    -------
    ndarray, shape ``S + (order, order)``
        ``out[..., l, m]`` for ``0 <= m <= l`` (zero above the diagonal),
        including the Condon–Shortley phase ``(-1)^m`` and the factor
        ``K_lm`` of :mod:`shbake.conventions`, but **not** ``sin^m θ`` nor the
        ``√2`` of the real basis.  Multiplying by ``Re/Im (x + i y)^m`` and
        ``√2`` (for ``m > 0``) gives ``Y_l±m``.
    """
    z = np.asarray(z, dtype=np.float64)
    n = check_order(order)
    # computed as [l, m, point] (each step one contiguous pass over the points), then laid
    # out as [..., l, m]
    zf = z.reshape(-1)
    t = np.zeros((n, n, zf.size), dtype=np.float64)
    pmm = np.full(zf.shape, _INV_SQRT_4PI)
    for m in range(n):
        if m > 0:
            pmm = pmm * (-math.sqrt((2 * m + 1) / (2 * m)))
        t[m, m] = pmm
        if m + 1 < n:
            t[m + 1, m] = zf * math.sqrt(2 * m + 3) * pmm
    # the three-term recurrence in l, every m < l - 1 at once (the same operations, in the
    # same order, as one m at a time: the values do not depend on the vectorisation)
    for l in range(2, n):  # noqa: E741
        m = np.arange(l - 1)
        a = np.sqrt((4 * l * l - 1) / (l * l - m * m))[:, None]
        b = np.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))[:, None]
        t[l, : l - 1] = a * (zf * t[l - 1, : l - 1] - b * t[l - 2, : l - 1])
    return np.ascontiguousarray(np.moveaxis(t, (0, 1), (-2, -1))).reshape(z.shape + (n, n))


def sh_eval(dirs: np.ndarray, order: int) -> np.ndarray:
    """Evaluate every basis function of ``order`` at unit directions.

    Parameters
    ----------
    dirs : array_like, shape ``(..., 3)``
        Unit vectors ``(x, y, z)`` in the world frame.  They are not
        renormalised: a non-unit input gives the homogeneous polynomial
        extension, as D3DX does.
    order : int
        ``n``; bands ``0 .. n-1``.

    Returns
    -------
    ndarray, shape ``(..., n²)``, float64
        ``Y_k(dir)`` at flat index ``k = l² + l + m``.
    """
    d = np.asarray(dirs, dtype=np.float64)
    n = check_order(order)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    leg = legendre_normalized(z, n)
    out = np.empty(d.shape[:-1] + (n * n,), dtype=np.float64)
    cm = np.ones_like(x)  # Re (x + iy)^m
    sm = np.zeros_like(x)  # Im (x + iy)^m
    sqrt2 = math.sqrt(2.0)
    for m in range(n):
        if m > 0:
            cm, sm = cm * x - sm * y, cm * y + sm * x
        for l in range(m, n):  # noqa: E741
            base = l * l + l
            if m == 0:
                out[..., base] = leg[..., l, 0]
            else:
                p = sqrt2 * leg[..., l, m]
                out[..., base + m] = p * cm
                out[..., base - m] = p * sm
    return out


def sh_eval_band2(dirs: np.ndarray) -> np.ndarray:
    """The nine functions of order 3 from the closed-form table.

    The table is the one in :mod:`shbake.conventions`; it is an independent
    check of :func:`sh_eval` and a fast path for the most common order.
    Returns shape ``(..., 9)``.
    """
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    pi = math.pi
    c0 = 0.5 * math.sqrt(1 / pi)
    c1 = 0.5 * math.sqrt(3 / pi)
    c2 = 0.5 * math.sqrt(15 / pi)
    c20 = 0.25 * math.sqrt(5 / pi)
    c22 = 0.25 * math.sqrt(15 / pi)
    return np.stack(
        [
            np.full_like(x, c0),
            -c1 * y,
            c1 * z,
            -c1 * x,
            c2 * x * y,
            -c2 * y * z,
            c20 * (3 * z * z - 1),
            -c2 * z * x,
            c22 * (x * x - y * y),
        ],
        axis=-1,
    )


def sh_linear_map_matrix(matrix: np.ndarray, order: int) -> np.ndarray:
    """Coefficient matrix ``T`` with ``Y(M d) = T · Y(d)`` for orthogonal ``M``.

    For an orthogonal 3×3 ``M`` (rotation or reflection), each band of real
    SH maps to itself, so ``T`` is block-diagonal with one orthogonal
    ``(2l+1)²`` block per band.  Each block is found by exact interpolation:
    both sides are evaluated at ``4(2n-1)`` fixed, well-spread directions and
    the linear system is solved by least squares, which reproduces the block
    to rounding (about 1e-15) because both sides lie in the same
    ``(2l+1)``-dimensional space.  Used for fixed frame changes (signed
    permutations); :mod:`shbake.core.rotation` builds general rotations.

    A coefficient vector ``c`` of ``f`` becomes ``T c`` for ``g(d) = f(Mᵀ d)``
    when ``M`` is a rotation: ``∫ f(Mᵀd) Y(d) dd = ∫ f(e) Y(M e) de = T c``.

    Returns
    -------
    ndarray, shape ``(n², n²)``
    """
    m = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
    n = check_order(order)
    # a Fibonacci spiral: deterministic, well spread, no random generator to import
    k = max(4 * (2 * n - 1), 16)
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    rxy = np.sqrt(1.0 - z * z)
    pts = np.stack([rxy * np.cos(phi), rxy * np.sin(phi), z], axis=1)
    ya = sh_eval(pts, n)
    yb = sh_eval(pts @ m.T, n)
    out = np.zeros((n * n, n * n))
    for s in band_slices(n):
        # yb[:, s] = ya[:, s] @ T_s.T
        t_t, *_ = np.linalg.lstsq(ya[:, s], yb[:, s], rcond=None)
        out[s, s] = t_t.T
    return out
