"""Area-preserving downsampling of environment maps (energy exact).

Each output texel is the solid-angle-weighted mean of the 2×2 texels it
covers, so ``Σ L·ΔΩ`` (and with it ``L_00``, the total power) is the same
at every level to rounding — a sun that lives in one texel keeps its power
and moves by at most half a coarse texel.  Solid angles are those of
:mod:`shbake.core.layouts` (exact), and the coarse grid's texels are exactly
the unions of the fine ones, for lat-long maps and for cube faces alike.
A lat-long map read a block of rows at a time is downsampled block by block
(:func:`downsample_latlong_rows`) to the same values, bit for bit.

Results are float64, whatever the input type.
"""

from __future__ import annotations

import numpy as np

from shbake.core.layouts import cube_texel_solid_angles, latlong_row_solid_angles

__all__ = [
    "downsample_latlong",
    "downsample_latlong_rows",
    "downsample_cube_faces",
    "can_downsample",
    "pyramid_latlong",
]


def can_downsample(width: int, height: int, min_height: int = 32) -> bool:
    """Whether a 2×2 downsample is exact and keeps the map at least ``min_height`` high."""
    return width % 2 == 0 and height % 2 == 0 and height // 2 >= min_height


def downsample_latlong(plane: np.ndarray) -> np.ndarray:
    """One 2×2 area-weighted downsample of a lat-long plane ``(H, W)`` (H, W even).

    Returns ``(H/2, W/2)`` float64 with ``Σ L'·ΔΩ' = Σ L·ΔΩ`` exactly up to
    rounding: columns of a row share one solid angle, rows are weighted by
    theirs (:func:`downsample_latlong_rows` of every row at once).
    """
    p = np.asarray(plane)
    h, w = p.shape
    if h % 2 or w % 2:
        raise ValueError(f"a 2×2 downsample needs even sizes, got {w}×{h}")
    return downsample_latlong_rows(p, latlong_row_solid_angles(w, h))


def downsample_latlong_rows(rows: np.ndarray, row_solid_angles: np.ndarray) -> np.ndarray:
    """:func:`downsample_latlong` of a block of rows ``(2r, W)`` of a lat-long plane.

    ``row_solid_angles`` are the exact solid angles of those rows
    (``latlong_row_solid_angles(W, H)[y0 : y0 + 2r]`` of the whole map, the
    block starting at an even row ``y0``).  Coarse texel ``(i, j)`` is the
    solid-angle-weighted mean of fine texels ``(2i + a, 2j + b)``, ``a, b ∈
    {0, 1}``: ``(ΔΩ_2i (L_2i,2j + L_2i,2j+1) + ΔΩ_2i+1 (L_2i+1,2j + L_2i+1,2j+1))
    / (2 (ΔΩ_2i + ΔΩ_2i+1))`` (all texels of a row share its solid angle), so
    the block gives rows ``y0/2 .. y0/2 + r - 1`` of the coarse map, the same
    float64 values, bit for bit, as the whole plane's downsample: a map read
    a block of rows at a time is downsampled exactly.  Any pixel type in,
    float64 ``(r, W/2)`` out.
    """
    p = np.asarray(rows)
    h, w = p.shape
    om = np.asarray(row_solid_angles, dtype=np.float64).reshape(-1)
    if h % 2 or w % 2:
        raise ValueError(f"a 2×2 downsample needs an even number of rows and columns, got {w}×{h}")
    if om.shape != (h,):
        raise ValueError(f"{om.size} row solid angles for {h} rows")
    cols = p[:, 0::2].astype(np.float64)  # (2r, W/2): each the sum of two texels of a row
    cols += p[:, 1::2]
    top, bottom = cols[0::2], cols[1::2]
    wt, wb = om[0::2, None], om[1::2, None]
    return (top * wt + bottom * wb) / (2.0 * (wt + wb))


def downsample_cube_faces(faces: np.ndarray) -> np.ndarray:
    """One 2×2 area-weighted downsample of cube faces ``(6, s, s)`` (s even)."""
    f = np.asarray(faces)
    s = f.shape[1]
    if s % 2:
        raise ValueError(f"a 2×2 downsample needs an even face size, got {s}")
    om = cube_texel_solid_angles(s)
    weighted = f * om  # float64
    num = weighted.reshape(6, s // 2, 2, s // 2, 2).sum(axis=(2, 4))
    den = om.reshape(s // 2, 2, s // 2, 2).sum(axis=(1, 3))
    return num / den


def pyramid_latlong(planes: list[np.ndarray], min_height: int = 32) -> list[list[np.ndarray]]:
    """Levels ``[full, 1/2, 1/4, …]`` of channel planes, while the map stays ``min_height`` high."""
    levels = [list(planes)]
    while can_downsample(levels[-1][0].shape[1], levels[-1][0].shape[0], min_height):
        levels.append([downsample_latlong(p) for p in levels[-1]])
    return levels
