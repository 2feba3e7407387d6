"""Speed against error for one environment map (issues 5, 12, 13, 14): what ``shbake report`` runs.

For every order ``1 … 9`` and every resolution the tool could work at — the
full map and its energy-exact 2×2 box downsamples (:mod:`shbake.core.resample`)
while the map stays at least ``min_height`` pixels high (cube faces at least
``min_height / 2``, the same angular texel size) — :func:`study` measures

* the **time** a one-shot bake pays: decode (the median of ``repeats``
  re-reads of the file) + the downsamples down to that level (medians, added
  up level by level) + the projection at that order (median of ``repeats``
  runs, with the projection's cached weight tables cleared before each run),
  timed round-robin (each round runs every step once);
* the **irradiance error** against a brute-force truth
  ``E_true(n) = Σ_texels L max(0, n·ω) ΔΩ`` computed once, at full
  resolution, on a lat-long grid of normals (64×32 by default);
* the **predicted** error, an upper bound computed from coefficients alone
  (:func:`shbake.core.truncation.predict_irradiance_error`, see
  :func:`_predictions`), next to the measured one.

Next to these plain SH cells, for every measured order at full resolution, a
**SH + lights** cell (issue 12): ``project --lights auto`` — an order-16
projection, then :func:`shbake.core.lights.choose_lights` at that order —
timed in the same rounds (decode + order-16 projection + extraction) and
measured against the same truth, its irradiance the residual's SH plus the
disks' closed form.  Every cell records its **stored numbers**
(:func:`shbake.core.lights.stored_numbers`).

The few-number models of :data:`shbake.core.models.MODELS` (L1, Hazel,
ZH3-hallucinated, ZH3) are measured too, with and without lights, for the
**stored numbers against error** plot (issue 13).

The Pareto fronts are **noise-aware**: two cells whose times differ by less
than the round-to-round spread of their paired difference (at least 3% of
the slower, 10% with fewer than 3 rounds) count as equally fast, so the
lower error wins and near-equal times are not drawn as a staircase; the
front is swept from the most accurate cell up, each cell joining it when it
is faster beyond the noise than every cell already on it
(:func:`pareto_front`).

The error measure, fixed for the whole report
----------------------------------------------
All three figures are on luminance ``Y = w_R R + w_G G + w_B B``, with the
weights the Y row of the normalised primary matrix (SMPTE RP 177; the RGB→XYZ
matrix, :mod:`shbake.core.colorimetry`, equal to colour-science's to 1e-12) of
the file's ``chromaticities``, or Rec. 709 (0.2126, 0.7152, 0.0722) when the
file has none:

``relative_rms_error`` (the one the report steers by)
    ``sqrt(Σ w (E_SH − E_true)² / Σ w) / mean(E_true)``, over the normals with
    weights ``w`` their solid angles (uniform over the sphere), ``mean`` the
    solid-angle-weighted mean of ``E_true``.
``relative_mean_error``
    ``(Σ w |E_SH − E_true| / Σ w) / mean(E_true)``.
``relative_max_error``
    ``max |E_SH − E_true| / mean(E_true)``.
``per_normal_max_relative_error``
    ``max |E_SH − E_true| / E_true``: it explodes in the dark directions that
    face away from a sun (``E_true`` near 0), so it is shown, flagged, and
    never used to choose.

``report.json`` holds them as fractions (0.01 = 1%); the pages, the plots
and the command's summary show percentages.

Bands ``l = 3, 5, 7`` have ``A_l = 0`` and add nothing to irradiance: orders
4, 6 and 8 give exactly the irradiance of orders 3, 5 and 7, so they are not
measured again but listed as aliases with the lower order's error and time
(:func:`shbake.core.truncation.irradiance_order`).

Maps too large to study whole
-----------------------------
The study of a decoded map holds about :data:`WHOLE_PATH_FACTOR` times its
decode (the planes, a re-read per round, the float64 pyramid, the truth's and
the panel's float64 copies).  A lat-long map for which that would exceed the
memory limit (``memory_limit``, 1 GiB by default) is never decoded: it is
read a block of rows at a time (:func:`shbake.source.traverse`, the
traversal ``project`` streams with), and each block is projected at every
order as it arrives and downsampled exactly into the same rows of the next
levels (:func:`shbake.core.resample.downsample_latlong_rows`, equal bit for
bit to the whole plane's downsample) — the levels too large to hold are
never held either; the first level that takes at most
:data:`HELD_FRACTION` of the memory limit is collected whole and the
coarser ones are made from it as for a decoded map (:class:`_Streamed`).
The truth is summed block by block
(:class:`~shbake.core.reference.LatLongRings`,
:class:`~shbake.core.reference.LatLongBruteForce`, as ``verify`` does), the
light extraction finds the bright texels in a second pass
(:func:`shbake.core.lights.find_bright_texels_in_blocks`, as ``project
--lights`` does on such a map) and the source panel is
:func:`shbake.outputs.source_panel`.  Every figure equals the whole-map
study's to rounding (tests/test_report_memory.py): the coefficients and the
panel to the last bits, the truth to ~1e-15, the error figures — differences
of near-equal irradiances — to ~1e-12 relative.  The times are those of a
bake that reads the map in blocks (see :func:`_time_rounds_streamed`), and the
report says that it was read so (``reading`` in report.json, a note on the
pages).  Cube maps are always studied whole.

:func:`write_report` writes ``index.html`` (self-contained: every picture
embedded), ``index.md``, ``report.json``, ``pareto.png`` (speed against
error with its Pareto front), ``models.png`` (stored numbers against error)
and ``strip.png`` (source, irradiance per order, error heat maps) into a
folder, atomically; :func:`check_output_folder` checks the folder before a
study is started.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from shbake.conventions import DEFAULT_MEMORY_LIMIT, MAX_ORDER, MIN_ORDER, REC709_CHROMATICITIES
from shbake.core import layouts
from shbake.core import projection as _projection
from shbake.core.colorimetry import luminance_weights as colorimetry_luminance
from shbake.core.lights import (
    DEFAULT_THRESHOLD_FACTORS,
    choose_lights,
    find_bright_texels_in_blocks,
    lights_irradiance,
    stored_numbers,
)
from shbake.core.lobe import cosine_lobe_factors, radiance_to_irradiance
from shbake.core.models import reconstruct_directions, reconstruct_latlong
from shbake.core.projection import LatLongProjector
from shbake.core.reference import (
    LatLongBruteForce,
    LatLongRings,
    irradiance_error,
    map_irradiance,
    normal_grid,
    rings_apply,
)
from shbake.core.resample import (
    can_downsample,
    downsample_cube_faces,
    downsample_latlong,
    downsample_latlong_rows,
)
from shbake.core.truncation import irradiance_order, predict_irradiance_error
from shbake.errors import NumericalError, OutputError, UsageError
from shbake.io.atomic import atomic_path, write_text_atomic
from shbake.io.images import read_image
from shbake.outputs import source_panel
from shbake.settings import PixelPolicy, ReadOptions, parse_byte_size
from shbake.source import EnvMap, open_envmap, row_blocks, traverse

__all__ = [
    "SCHEMA",
    "ERROR_MEASURE",
    "MODEL_NAMES",
    "Cell",
    "Report",
    "study",
    "write_report",
    "check_output_folder",
    "luminance_weights",
    "pareto_front",
    "pareto_table",
    "machine_info",
    "library_versions",
]

#: Schema identifier written in report.json.
SCHEMA = "shbake.report/1"

#: The error measure the report steers by, and how every figure is defined.
ERROR_MEASURE = {
    "name": "relative_rms_error",
    "definition": "sqrt(sum_n w_n (E_SH(n) - E_true(n))^2 / sum_n w_n) / mean(E_true), "
    "on luminance, w_n = solid angle of normal n (uniform over the sphere), "
    "mean(E_true) = sum_n w_n E_true(n) / sum_n w_n",
    "also_reported": {
        "relative_mean_error": "(sum_n w_n |E_SH - E_true| / sum_n w_n) / mean(E_true)",
        "relative_max_error": "max_n |E_SH - E_true| / mean(E_true)",
        "per_normal_max_relative_error": "max_n |E_SH - E_true| / E_true(n); explodes where "
        "E_true is near 0 (facing away from a sun): shown, never used to choose",
    },
    "truth": "brute force E_true(n) = sum_texels L max(0, n.w) dOmega at full resolution, "
    "float64, on a lat-long grid of normals (texel centres, exact solid angles)",
    "luminance": "Y = sum_c w_c L_c, weights the Y row of the normalised primary matrix "
    "(SMPTE RP 177) of the file's chromaticities (Rec. 709 0.2126, 0.7152, 0.0722 when absent)",
    "units": "fractions of mean(E_true) in report.json (0.01 = 1%); percent in index.html, "
    "index.md, the plots and the command's summary",
}

#: How the noise-aware Pareto fronts treat times (see :func:`pareto_front`).
TIME_NOISE = {
    "definition": "two cells are equally fast when their times differ by no more than "
    "max(1.4826 * MAD of their per-round time differences, floor * the slower time); "
    "the front is swept from the lowest error up: a cell joins it when it is faster, "
    "beyond that noise, than every cell already on it",
    "floor": 0.03,
    "floor_fewer_than_3_rounds": 0.10,
}

#: Few-number models of the stored-numbers plot, in :data:`shbake.core.models.MODELS`.
MODEL_NAMES = ("l1", "hazel", "zh3-hallucinated", "zh3")
_MODEL_LABELS = {
    "l1": "L1",
    "hazel": "Hazel",
    "zh3-hallucinated": "ZH3-h",
    "zh3": "ZH3",
    "sh": "SH",
}

_DEFAULT_ORDERS = range(1, 10)
#: Order of the (untimed) projection behind the prediction: bands below it are known
#: exactly, only the tail beyond is bounded, so the most the tool allows.
_PREDICT_ORDER = 16
#: Order of the projection ``project --lights`` runs before extracting lights.
_LIGHTS_PROJECT_ORDER = 16

SH = "sh"
SH_LIGHTS = "sh+lights"

#: Peak memory of the study of a decoded map in units of its decode: the decoded planes,
#: the re-read of every timing round, the float64 pyramid, the truth's stacked float64 copy
#: and its spectra, the panel's float64 copy — measured 6.6× (790 MiB peak RSS, 96 MiB
#: decoded) on a 4096×2048 float RGB map and 7.9× (11.8 GiB) on a 16384×8192 one.  A
#: lat-long map whose study would exceed the memory limit is read in blocks.
WHOLE_PATH_FACTOR = 8

#: A level of a map read in blocks is held whole (float64 planes) when it takes at most this
#: fraction of the memory limit; the finer levels are streamed (never held).
HELD_FRACTION = 1 / 8


# --------------------------------------------------------------------------- data


@dataclass
class Cell:
    """One (order, resolution) of the study, plain SH or SH + lights."""

    order: int
    level: int  # 0 = full, k = downsampled k times by 2×2
    width: int  # lat-long width or cube face size
    height: int  # lat-long height or cube face size
    irradiance_order: int  # the order with the same irradiance (4→3, 6→5, 8→7)
    alias_of: int | None  # the measured order this row copies, or None
    decode_s: float
    downsample_s: float
    project_s: float
    time_s: float  # decode + downsample + project (+ extract_s for SH + lights)
    relative_rms_error: float
    relative_mean_error: float
    relative_max_error: float
    per_normal_max_relative_error: float
    predicted: float  # bound on relative_rms_error (see _predictions)
    predicted_truncation: float  # predict_irradiance_error of this level's own coefficients
    pareto: bool = False  # on the front of its own kind (plain SH, or SH + lights)
    layout: str = "latlong"
    kind: str = SH  # "sh" or "sh+lights"
    lights: int = 0  # disk lights of an SH + lights cell
    stored_numbers: int = 0  # order² C + (4 + C) per light
    extract_s: float = 0.0  # light extraction (SH + lights; its projection is of order 16)
    time_spread_s: float = 0.0  # 1.4826 · MAD of the per-round totals (0 below 3 rounds)
    pareto_all: bool = False  # on the front of plain SH and SH + lights together
    min_irradiance: float = math.nan  # min over the normals of E_Y / mean(E_true)
    predicted_without_lights: float | None = None
    threshold: float | None = None  # luminance threshold of the extraction
    light_records: list = field(default_factory=list)
    round_times_s: list = field(default_factory=list)  # the per-round totals, round by round

    @property
    def prediction_holds(self) -> bool:
        return self.predicted >= self.relative_rms_error

    @property
    def resolution(self) -> str:
        """``W×H`` of a lat-long map, ``6×s²`` for cube faces."""
        if self.layout != layouts.LATLONG:
            return f"6×{self.width}²"
        return f"{self.width}×{self.height}"

    @property
    def label(self) -> str:
        """``order 3``, ``order 4 (= 3)``, ``order 3 + 1 light``."""
        if self.kind == SH_LIGHTS:
            return f"order {self.order} + {_count(self.lights, 'light')}"
        return f"order {self.order} (= {self.alias_of})" if self.alias_of else f"order {self.order}"


def _count(k: int, word: str) -> str:
    return f"{k} {word}" + ("" if k == 1 else "s")


@dataclass
class Report:
    """Everything :func:`study` measured; :func:`write_report` writes it out."""

    source: dict
    luminance: dict
    normals: tuple[int, int]
    repeats: int
    min_height: int
    orders: list[int]
    levels: list[dict]
    decode_s: float
    truth: dict
    cells: list[Cell]
    machine: dict
    versions: dict
    error_measure: dict = field(default_factory=lambda: dict(ERROR_MEASURE))
    notes: list[str] = field(default_factory=list)
    light_cells: list[Cell] = field(default_factory=list)  # SH + lights, full resolution
    models: list[dict] = field(default_factory=list)  # stored numbers against error
    time_noise: dict = field(default_factory=lambda: dict(TIME_NOISE))
    reading: dict = field(default_factory=dict)  # how the map was read (whole or in blocks)
    # arrays for the pictures (not in report.json)
    truth_values: np.ndarray | None = field(default=None, repr=False)
    irradiance_coeffs: dict = field(default_factory=dict, repr=False)  # (order, level) -> E_lm
    light_values: dict = field(default_factory=dict, repr=False)  # order -> E at the normals
    source_panel: np.ndarray | None = field(default=None, repr=False)

    def cell(self, order: int, level: int = 0) -> Cell:
        """The plain SH cell of ``order`` at ``level``."""
        for c in self.cells:
            if c.order == order and c.level == level:
                return c
        raise KeyError((order, level))

    def light_cell(self, order: int) -> Cell:
        """The SH + lights cell of ``order`` (full resolution)."""
        for c in self.light_cells:
            if c.order == order:
                return c
        raise KeyError(order)

    def measured_cells(self) -> list[Cell]:
        """Every measured cell (no alias): plain SH, then SH + lights."""
        return [c for c in self.cells if c.alias_of is None] + list(self.light_cells)

    def pareto_cells(self) -> list[Cell]:
        """The plain SH Pareto front, fastest first."""
        return sorted((c for c in self.cells if c.pareto), key=lambda c: c.time_s)

    def front_cells(self) -> list[Cell]:
        """The Pareto front of plain SH and SH + lights together, fastest first."""
        return sorted((c for c in self.measured_cells() if c.pareto_all), key=lambda c: c.time_s)

    def to_json(self) -> dict:
        def cell_json(c: Cell) -> dict:
            d = asdict(c)
            d["resolution"] = c.resolution
            d["prediction_holds"] = c.prediction_holds
            d["label"] = c.label
            return d

        return {
            "schema": SCHEMA,
            "source": self.source,
            "error_measure": self.error_measure,
            "luminance": self.luminance,
            "normals": {"width": self.normals[0], "height": self.normals[1]},
            "repeats": self.repeats,
            "min_height": self.min_height,
            "orders": self.orders,
            "levels": self.levels,
            "reading": self.reading,
            "decode_s": self.decode_s,
            "truth": self.truth,
            "machine": self.machine,
            "versions": self.versions,
            "notes": self.notes,
            "cells": [cell_json(c) for c in self.cells],
            "pareto": [{"order": c.order, "level": c.level} for c in self.pareto_cells()],
            "light_cells": [cell_json(c) for c in self.light_cells],
            "pareto_all": [
                {"order": c.order, "level": c.level, "kind": c.kind, "lights": c.lights}
                for c in self.front_cells()
            ],
            "models": self.models,
            "time_noise": self.time_noise,
            "stored_numbers": "order^2 * channels per SH cell, + (4 + channels) per disk light "
            "(direction 3, angular radius 1, radiance channels)",
        }


# --------------------------------------------------------------------------- environment


def luminance_weights(channels: list[str], chromaticities=None) -> dict:
    """Luminance weights of the channels and how they were obtained.

    R, G, B: the Y row of the normalised primary matrix of the OpenEXR
    ``chromaticities`` ``(rx, ry, gx, gy, bx, by, wx, wy)`` (SMPTE RP 177,
    :func:`shbake.core.colorimetry.luminance_weights`), Rec. 709 when ``None``
    (or Rec. 709 within 5e-4). A single channel (Y) has weight 1.
    """
    if list(channels) != ["R", "G", "B"]:
        return {"weights": [1.0] * len(channels), "method": "single channel, used as is"}
    c = np.asarray(chromaticities if chromaticities else REC709_CHROMATICITIES, np.float64)
    where = (
        "the file's chromaticities"
        if chromaticities
        else "Rec. 709 primaries, D65 (the file has no chromaticities)"
    )
    return {
        "weights": list(colorimetry_luminance(chromaticities)),
        "primaries": [float(v) for v in c[:6]],
        "whitepoint": [float(v) for v in c[6:8]],
        "method": f"normalised primary matrix (SMPTE RP 177) of {where}",
    }


def _cpu_name() -> str:
    name = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return name or platform.machine()


def machine_info() -> dict:
    """Platform, CPU count and processor of this machine."""
    return {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "processor": _cpu_name(),
        "machine": platform.machine(),
        "python": sys.version.split()[0],
        "load_average": [round(v, 2) for v in os.getloadavg()]
        if hasattr(os, "getloadavg")
        else None,
    }


def library_versions() -> dict:
    """Versions of numpy, OpenEXR, OpenImageIO, colour-science, matplotlib and shbake."""
    from importlib import metadata

    out = {}
    for key, dist in (
        ("numpy", "numpy"),
        ("OpenEXR", "OpenEXR"),
        ("OpenImageIO", "OpenImageIO"),
        ("colour", "colour-science"),
        ("matplotlib", "matplotlib"),
        ("shbake", "shbake"),
    ):
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out


# --------------------------------------------------------------------------- helpers


def _timed(fn, before=None):
    """``(seconds, result)`` of one call of ``fn`` (``before`` runs untimed first)."""
    if before is not None:
        before()
    t = time.perf_counter()
    result = fn()
    return time.perf_counter() - t, result


def blas_info() -> list[dict]:
    """The BLAS/OpenMP thread pools numpy uses (threadpoolctl, when installed)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    keys = ("user_api", "internal_api", "num_threads", "version")
    return [{k: d.get(k) for k in keys} for d in threadpool_info()]


def _blas_limit(threads: int | None):
    """A context limiting BLAS threads to ``threads`` (nothing when ``None``)."""
    import contextlib

    if threads is None:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        raise UsageError(
            "limiting BLAS threads needs threadpoolctl (pip install threadpoolctl)"
        ) from None
    return threadpool_limits(limits=int(threads), user_api="blas")


def _clear_projection_caches() -> None:
    """Forget the projection's weight tables: every timed run is a cold, one-shot bake."""
    _projection.clear_caches()


def pareto_front(points: list[tuple[float, float]], noise=None) -> list[bool]:
    """Which ``(time, error)`` points are on the Pareto front.

    A sweep from the lowest error up (ties: fastest first): a point joins
    the front when it is faster than every point already on it, by more than
    ``noise(i, j)`` seconds (0 without ``noise``: the classic front, where no
    point is ≤ another in both and < in one).  Times within the noise count
    as equal, so the more accurate point wins and two front points are never
    equally fast; only front points can keep a point off, so a dominated
    point with a noisy time cannot knock a good one off.
    """
    order = sorted(range(len(points)), key=lambda i: (points[i][1], points[i][0]))
    front: list[int] = []
    for i in order:
        t = points[i][0]
        if all(t < points[j][0] - (noise(i, j) if noise is not None else 0.0) for j in front):
            front.append(i)
    flags = [False] * len(points)
    for i in front:
        flags[i] = True
    return flags


def _spread(samples) -> float:
    """``1.4826 · MAD``: the standard deviation of normal samples, robust to outliers."""
    x = np.asarray(samples, dtype=np.float64)
    if x.size < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _pair_noise(a: Cell, b: Cell, repeats: int) -> float:
    """Seconds within which cells ``a`` and ``b`` count as equally fast (:data:`TIME_NOISE`).

    The spread of the per-round differences of their totals (each round
    times every cell once, so a slow round slows both), never below a floor
    of the slower time.
    """
    if repeats < 3 or len(a.round_times_s) < 3 or len(a.round_times_s) != len(b.round_times_s):
        return TIME_NOISE["floor_fewer_than_3_rounds"] * max(a.time_s, b.time_s)
    d = np.asarray(a.round_times_s, dtype=np.float64) - np.asarray(b.round_times_s, np.float64)
    return max(_spread(d), TIME_NOISE["floor"] * max(a.time_s, b.time_s))


def _mark_front(cells: list[Cell], repeats: int, attr: str) -> None:
    """Set ``attr`` (``pareto`` or ``pareto_all``) on the noise-aware front of ``cells``."""
    pts = [(c.time_s, c.relative_rms_error) for c in cells]
    noise = lambda i, j: _pair_noise(cells[i], cells[j], repeats)  # noqa: E731
    for c, on in zip(cells, pareto_front(pts, noise), strict=True):
        setattr(c, attr, on)


class _Map:
    """One resolution of the environment: projection, moments, truth, panel."""

    def __init__(self, planes: list[np.ndarray], layout: str):
        self.layout = layout
        self.planes = planes  # lat-long: C × (H, W); cube: C × (6, s, s)
        if layout == layouts.LATLONG:
            self.height, self.width = planes[0].shape
            self.size = (self.width, self.height)
            self.omega = layouts.latlong_row_solid_angles(self.width, self.height)[:, None]
            self.texel_h = math.pi / self.height
        else:
            s = planes[0].shape[1]
            self.width = self.height = s
            self.size = (s, s)
            self.omega = layouts.cube_texel_solid_angles(s)[None]
            self.texel_h = math.pi / (2 * s)

    def can_downsample(self, min_height: int) -> bool:
        if self.layout == layouts.LATLONG:
            return can_downsample(self.width, self.height, min_height)
        return self.width % 2 == 0 and self.width // 2 >= max(1, min_height // 2)

    def downsample(self) -> list[np.ndarray]:
        if self.layout == layouts.LATLONG:
            return [downsample_latlong(p) for p in self.planes]
        return [downsample_cube_faces(p) for p in self.planes]

    def project(self, order: int) -> np.ndarray:
        if self.layout == layouts.LATLONG:
            return _projection.project_latlong(self.planes, order)
        proj = _projection.CubeProjector(self.width, order, self.layout)
        proj.reset(len(self.planes))
        proj.add_faces(self.planes)
        return proj.result()

    def moments(self, weights) -> tuple[float, float]:
        """``(∫ Y² dω, ∫ |Y| dω)`` of the luminance."""
        return _luminance_moments(self.planes, weights, self.omega)

    def truth(self, nw: int, nh: int) -> tuple[np.ndarray, str]:
        img = np.stack([p.astype(np.float64) for p in self.planes], axis=-1)
        truth, method = map_irradiance(img, self.layout, nw, nh)
        return truth, _truth_method(method, self.layout)


def _truth_method(method: str, layout: str) -> str:
    """The report's name of a truth of :func:`~shbake.core.reference.map_irradiance`
    (``ring-fft`` or ``direct``), whether summed whole or block by block."""
    if method == "ring-fft":
        return _TRUTH_METHODS["ring-fft"]
    return _TRUTH_METHODS["direct-latlong" if layout == layouts.LATLONG else "direct-cube"]


#: float64 values per chunk of :func:`_luminance_moments` (8 MiB temporaries).
_MOMENT_VALUES = 1 << 20


def _luminance_moments(planes, weights, omega) -> tuple[float, float]:
    """``(Σ Y² ΔΩ, Σ |Y| ΔΩ)`` over texels: ``(∫ Y² dω, ∫ |Y| dω)`` of a texel-constant map.

    ``planes``: ``C`` planes with rows on axis -2 (lat-long ``(r, W)``, cube
    faces ``(6, s, s)``); ``Y = Σ_c w_c L_c`` in float64 with ``weights``
    ``w_c``; ``omega``: the texels' solid angles, broadcastable to a plane,
    rows on its axis -2 too (a lat-long block's ``(r, 1)`` row solid angles,
    cube faces' ``(1, s, s)``).  Summed a chunk of rows at a time, so the
    temporaries stay small whatever the block; sums of blocks add up to the
    whole map's to rounding.
    """
    rows = planes[0].shape[-2]
    per_row = max(1, planes[0].size // max(1, rows))
    step = max(1, _MOMENT_VALUES // per_row)
    e2 = a1 = 0.0
    for i0 in range(0, rows, step):
        sl = (..., slice(i0, i0 + step), slice(None))
        y = sum(w * p[sl].astype(np.float64) for w, p in zip(weights, planes, strict=True))
        om = omega[sl]
        e2 += float(np.sum(y * y * om))
        a1 += float(np.sum(np.abs(y) * om))
    return e2, a1


def _relative_mean_error(e_sh, e_true, w, lum) -> float:
    a, b = np.asarray(e_sh) @ lum, np.asarray(e_true) @ lum
    mean = float(np.sum(w * b) / np.sum(w))
    return float(np.sum(w * np.abs(a - b)) / np.sum(w)) / mean


def _predictions(
    full_lum: np.ndarray, level_lum: np.ndarray, full_bound: dict, ref_h: float, margin: float
) -> dict[int, float]:
    """Bound on the relative RMS error of a level's order-``n`` irradiance vs the full map.

    With ``f_lm`` the full map's and ``c_lm`` this level's (luminance)
    coefficients, the order-``n`` irradiance of the level differs from the
    full map's exact irradiance by ``Σ_{l<n} A_l (c_lm − f_lm) Y_lm −
    Σ_{l≥n} A_l f_lm Y_lm``: two parts in disjoint bands, so (Parseval) their
    squared RMS add.  The second is the full map's truncation error, bounded
    by :func:`predict_irradiance_error` (``full_bound``, with the reference
    allowance ``0.25 h²``, ``h = π/H`` of the full map); the first is known
    exactly from the coefficients.  At full resolution it is
    ``predict_irradiance_error`` itself.
    """
    al = cosine_lobe_factors(math.isqrt(len(full_lum)))
    mean_scale = math.pi * float(full_lum[0])
    d = np.asarray(level_lum) - np.asarray(full_lum)
    out = {}
    allowance = 0.25 * ref_h**2
    for n, bound in full_bound.items():
        kept = sum(float(al[l] ** 2 * np.sum(d[l * l : (l + 1) * (l + 1)] ** 2)) for l in range(n))
        if not mean_scale > 0 or not math.isfinite(bound):
            out[n] = math.inf
            continue
        trunc = max(0.0, bound - allowance)  # margin · RMS_trunc / mean
        res = margin * math.sqrt(kept) / mean_scale
        out[n] = math.hypot(trunc, res) + allowance
    return out


# --------------------------------------------------------------------------- the study


def _open(path: str, layout: str | None, memory_limit: int) -> EnvMap:
    """The map of a study, opened: decoded (planes with the pixel checks), or, when it is a
    lat-long map whose whole study would not fit ``memory_limit`` (:func:`_in_blocks`), left
    on disk to be read a block of rows at a time (``streamed``)."""
    if "{face}" in path:
        raise UsageError(
            f"{path}: the report reads one image; assemble six face files into a cube strip "
            "or cross first"
        )
    if layout == "faces":
        raise UsageError(f"unknown layout {layout!r} for a report (one of {', '.join(_LAYOUTS)})")
    read = ReadOptions(layout=layout, memory_limit=memory_limit)
    env = open_envmap(path, read, PixelPolicy(), decode=False, hash_now=False)
    if _in_blocks(env):
        return dataclasses.replace(env, streamed=True)
    env = dataclasses.replace(env, streamed=False)
    try:
        return env.load()
    except NumericalError:
        env.close()
        raise _nonfinite(path) from None
    except BaseException:
        env.close()
        raise


def _nonfinite(path: str) -> NumericalError:
    return NumericalError(f"{path}: holds NaN or Inf texels; the report needs finite maps")


def _in_blocks(env: EnvMap) -> bool:
    """Whether the study reads ``env`` a block of rows at a time: a lat-long map whose whole
    decode exceeds half the memory limit (``project`` streams it too), or whose whole study
    (:data:`WHOLE_PATH_FACTOR` × its decode) would exceed the limit.  Cube maps are decoded."""
    if env.layout != layouts.LATLONG:
        return False
    return env.streamed or env.header.whole_bytes * WHOLE_PATH_FACTOR > env.read.memory_limit


def _planes(env: EnvMap) -> list[np.ndarray]:
    """The decoded map's planes as the study takes them: lat-long planes or cube faces."""
    if env.layout == layouts.LATLONG:
        return list(env.planes)
    return [layouts.split_cube(p, env.layout) for p in env.planes]


_LAYOUTS = [x for x in layouts.LAYOUTS if x != "faces"]


def check_output_folder(folder: str) -> None:
    """Raise :class:`~shbake.errors.OutputError` unless the report can be written to ``folder``.

    ``folder`` may exist (a writable folder) or not (its nearest existing
    ancestor must be a writable folder, so it can be created), tried by
    creating a temporary file there.  Nothing is left: the command calls
    this before the study, so a bad ``-o`` fails at once instead of after
    minutes of work.
    """
    if not folder:
        raise OutputError("no output folder given")
    path = os.path.abspath(folder)
    if os.path.exists(path):
        if not os.path.isdir(path):
            raise OutputError(f"{folder}: exists and is not a folder")
        if not os.access(path, os.W_OK | os.X_OK) or not _can_create_in(path):
            raise OutputError(f"{folder}: the folder is not writable")
        return
    parent = path
    while not os.path.exists(parent):
        up = os.path.dirname(parent)
        if up == parent:
            break
        parent = up
    if not os.path.isdir(parent):
        raise OutputError(f"{folder}: cannot create the folder, {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK) or not _can_create_in(parent):
        raise OutputError(f"{folder}: cannot create the folder, {parent} is not writable")


def _can_create_in(folder: str) -> bool:
    """Whether a file can be created in ``folder``, tried (and removed at once): ``os.access``
    alone says yes to root on a read-only or virtual file system such as /proc."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def study(
    path: str,
    orders=_DEFAULT_ORDERS,
    normals: tuple[int, int] = (64, 32),
    repeats: int = 5,
    min_height: int = 32,
    *,
    layout: str | None = None,
    margin: float = 1.05,
    blas_threads: int | None = None,
    lights: bool = True,
    progress=None,
    memory_limit: int | str | None = None,
) -> Report:
    """Measure speed against irradiance error for every (order, resolution) of one map.

    Parameters
    ----------
    path : str
        A lat-long or cube-map image (EXR, HDR; cube strip or cross).
    orders : iterable of int
        Orders to report (1..16); orders 4, 6, 8 are reported as 3, 5, 7.
    normals : (int, int)
        Width × height of the lat-long grid of normals for the truth.
    repeats : int
        Timed runs per figure; the median is kept.
    min_height : int
        Downsample while the lat-long map stays at least this high (cube
        faces at least ``min_height // 2``).
    layout : str, optional
        Force a layout (default: detected as ``shbake project`` does).
    margin : float
        Quadrature allowance of the prediction (see
        :func:`shbake.core.truncation.predict_irradiance_error`).
    blas_threads : int, optional
        Limit numpy's BLAS to this many threads during the study
        (threadpoolctl); ``None`` times the library as it runs.  On a loaded
        machine multi-threaded OpenBLAS can stall in the projection's matrix
        products, so benchmarks use 1.
    lights : bool
        Also study ``--lights auto`` at full resolution for every measured
        order (the ``light_cells``), and the few-number models with lights.
    progress : callable, optional
        Called with a short message at each stage, each timing round and
        each order.
    memory_limit : int or str, optional
        Memory budget in bytes or as ``"512M"``, ``"2G"`` (default 1 GiB, as
        ``--memory-limit``): a lat-long map whose whole study would exceed it
        is read a block of rows at a time (see the module docstring), with
        the same figures to rounding.

    Returns
    -------
    Report
    """
    limit = DEFAULT_MEMORY_LIMIT if memory_limit is None else memory_limit
    try:
        limit = parse_byte_size(limit)
    except ValueError as e:
        raise UsageError(f"memory limit: {e}") from None
    args = (orders, normals, repeats, min_height, layout, margin, lights, progress, limit)
    with _blas_limit(blas_threads):
        rep = _study(path, *args)
    rep.machine["blas"] = blas_info()
    rep.machine["blas_threads_limit"] = blas_threads
    return rep


def _study(
    path, orders, normals, repeats, min_height, layout, margin, lights, progress, memory_limit
) -> Report:
    say = progress or (lambda msg: None)
    orders = sorted({int(n) for n in orders})
    if not orders or orders[0] < MIN_ORDER or orders[-1] > MAX_ORDER:
        raise UsageError(f"orders must be in {MIN_ORDER}..{MAX_ORDER}, got {orders}")
    nw, nh = (int(v) for v in normals)
    if nw < 1 or nh < 1:
        raise UsageError(f"the normal grid must be at least 1×1, got {nw}×{nh}")
    repeats = max(1, int(repeats))
    with _open(path, layout, memory_limit) as env:
        return _study_map(env, path, orders, (nw, nh), repeats, min_height, margin, lights, say)


def _study_map(env: EnvMap, path, orders, grid_size, repeats, min_height, margin, lights, say):
    """:func:`study` of an opened map (decoded, or read in blocks when ``env.streamed``)."""
    nw, nh = grid_size
    lay = env.layout
    lum = luminance_weights(env.channels, env.chromaticities)
    lw = np.asarray(lum["weights"])
    nch = len(env.channels)
    measured = sorted({irradiance_order(n) for n in orders})
    light_orders = measured if lights else []
    lum_lights = lw if nch == 3 else None
    nrm, wts = normal_grid(nw, nh)
    big = max(max(orders), _PREDICT_ORDER)
    what = f"{len(measured)} projections per level" + (
        f", light extraction for {len(light_orders)} order(s)" if light_orders else ""
    )
    if env.streamed:
        st = _Streamed(env, min_height)
        say(
            f"{env.width}×{env.height} {lay}, read a block of rows at a time "
            f"({_mib(env.header.whole_bytes)} decoded; its whole study would exceed the "
            f"{_mib(env.read.memory_limit)} memory limit); resolutions "
            + ", ".join(f"{lv.width}×{lv.height}" for lv in st.levels)
            + " streamed"
            + (
                f", {st.held_size[0]}×{st.held_size[1]} and coarser held whole"
                if st.held_size
                else ""
            )
        )
        say(
            f"brute-force truth on {nw}×{nh} normals and order-{big} projections, "
            "one pass over the file"
        )
        first = st.first_pass(nw, nh, nrm, big, lw)
        truth, truth_method, truth_s = first["truth"], first["method"], first["truth_s"]
        _check_mean(path, truth, wts, lw)
        held = _pyramid(st.held, lay, min_height) if st.held is not None else []
        levels = list(st.levels) + held
        say(f"{repeats} timing round(s), each one pass over the file; {what}")
        timing = _time_rounds_streamed(st, held, measured, repeats, light_orders, lum_lights, say)
        big_full = first["big"][0]
        big_lum = [b @ lw for b in first["big"]] + [m.project(big) @ lw for m in held]
        moments = list(first["moments"]) + [m.moments(lw) for m in held]

        def choose(coeffs, order):
            return choose_lights(
                None, coeffs, order, layout=lay, luminance=lum_lights, bright=timing.bright
            )

        def panel():
            read = dataclasses.replace(env.read, layout=lay)
            return source_panel(path, read, env.pixels, *_PANEL)[0]

        reading = st.record(timing, held)
    else:
        planes = _planes(env)
        maps = _pyramid(planes, lay, min_height)
        levels = maps
        say(
            f"{env.width}×{env.height} {lay}; resolutions "
            + ", ".join(f"{m.width}×{m.height}" for m in maps)
            + f"; {repeats} timing round(s) of decode, {len(maps) - 1} downsample(s), "
            f"{len(maps) * len(measured)} projections"
            + (f", light extraction for {len(light_orders)} order(s)" if light_orders else "")
        )
        timing = _time_rounds(path, maps, measured, repeats, light_orders, lay, lum_lights, say)
        say(f"brute-force truth on {nw}×{nh} normals (every texel of the full map)")
        t0 = time.perf_counter()
        truth, truth_method = maps[0].truth(nw, nh)
        truth_s = time.perf_counter() - t0
        _check_mean(path, truth, wts, lw)
        say(f"predicted bounds (order-{big} projections, untimed)")
        big_full = maps[0].project(big)
        big_lum = [big_full @ lw] + [m.project(big) @ lw for m in maps[1:]]
        moments = [m.moments(lw) for m in maps]

        def choose(coeffs, order):
            return choose_lights(maps[0].planes, coeffs, order, layout=lay, luminance=lum_lights)

        def panel():
            return _panel(env.width, env.planes, lay)

        reading = _whole_reading(env)
    preds, preds_trunc = _bounds(big_lum, moments, levels[0].texel_h, margin)
    grid = (truth, nrm, wts, lw)
    cells, coeffs_out = _measure(
        levels, orders, measured, timing, grid, preds, preds_trunc, lay, nch
    )
    light_cells, light_values = _measure_lights(light_orders, timing, grid, lay, nch, levels[0])
    for n in measured:
        say(_order_line(n, cells, light_cells))
    canon = [c for c in cells if c.alias_of is None]
    _mark_front(canon, repeats, "pareto")
    if light_cells:
        _mark_front(light_cells, repeats, "pareto")
    _mark_front(canon + light_cells, repeats, "pareto_all")
    say("models: " + ", ".join(_MODEL_LABELS[k] for k in MODEL_NAMES) + ", with and without lights")
    models = _models(big_full, cells, light_cells, timing, grid, nch, choose)
    level_records = [
        {
            "level": k,
            "width": m.width,
            "height": m.height,
            "factor": 2**k,
            "texel_angle_rad": m.texel_h,
            "downsample_step_s": float(timing.step_s[k]),
            "downsample_total_s": float(timing.cum_s[k]),
            "streamed": isinstance(m, _StreamedLevel),
        }
        for k, m in enumerate(levels)
    ]
    if env.streamed:
        say(f"the source panel ({_PANEL[0]}×{_PANEL[1]}), one pass over the file")
    return Report(
        source=_source_record(path, env),
        luminance=lum,
        normals=(nw, nh),
        repeats=repeats,
        min_height=min_height,
        orders=orders,
        levels=level_records,
        decode_s=timing.decode_s,
        truth={
            "method": truth_method,
            "description": _TRUTH_TEXT.get(truth_method.split()[0], truth_method),
            "time_s": truth_s,
            "normals": [nw, nh],
        },
        cells=cells,
        machine=machine_info(),
        versions=library_versions(),
        notes=_notes(repeats, lay, min_height, bool(light_cells), reading),
        light_cells=light_cells,
        models=models,
        reading=reading,
        truth_values=truth,
        irradiance_coeffs=coeffs_out,
        light_values=light_values,
        source_panel=panel(),
    )


def _check_mean(path: str, truth: np.ndarray, wts: np.ndarray, lw: np.ndarray) -> None:
    if not float(np.sum(wts * (truth @ lw))) > 0:
        raise NumericalError(f"{path}: the mean irradiance is not positive; no relative error")


def _mib(n: float) -> str:
    """Bytes in binary units, 3 significant digits: ``1.5 MiB``, ``1 GiB``, ``64 KiB``."""
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


#: Size of the source panel of the strip picture.
_PANEL = (256, 128)

_TRUTH_METHODS = {
    "ring-fft": "brute_force_irradiance_latlong_rings (exact sum by ring FFTs)",
    "direct-latlong": "brute_force_irradiance_latlong (direct sum)",
    "direct-cube": "brute_force_irradiance_cube (direct sum, exact texel solid angles)",
}


_TRUTH_TEXT = {
    "brute_force_irradiance_latlong_rings": "the exact sum over every texel, by FFTs along "
    "the rings of the map",
    "brute_force_irradiance_latlong": "the direct sum over every texel",
    "brute_force_irradiance_cube": "the direct sum over every texel, exact texel solid angles",
}


def _order_line(n: int, cells: list[Cell], light_cells: list[Cell]) -> str:
    own = sorted((c for c in cells if c.order == n), key=lambda c: c.level)
    text = f"order {n}: RMS {_pct(own[0].relative_rms_error)} at {own[0].resolution}"
    if len(own) > 1:
        text += f" … {_pct(own[-1].relative_rms_error)} at {own[-1].resolution}"
    text += f" ({own[0].stored_numbers} numbers)"
    for c in light_cells:
        if c.order == n and c.lights:
            text += (
                f"; with {_count(c.lights, 'light')} {_pct(c.relative_rms_error)} "
                f"({c.stored_numbers} numbers)"
            )
        elif c.order == n:
            text += "; --lights auto picks no light"
    return text


def _pyramid(planes, lay: str, min_height: int) -> list[_Map]:
    """The full map and its energy-exact 2×2 downsamples while they stay ``min_height`` high."""
    maps = [_Map(planes, lay)]
    while maps[-1].can_downsample(min_height):
        maps.append(_Map(maps[-1].downsample(), lay))
    return maps


@dataclass
class _Timing:
    decode_s: float
    step_s: list[float]  # per level: the downsample step to it (0 for the full map)
    cum_s: list[float]  # per level: all the downsample steps to it
    project_s: dict  # (order, level) -> median projection seconds
    radiance: dict  # (order, level) -> radiance coefficients
    rounds: dict  # per-round samples: "decode", "down" {k}, "project" {(n, k)}, "p16", "extract"
    lights_project_s: float = 0.0  # median of the order-16 projection of --lights
    extract_s: dict = field(default_factory=dict)  # order -> median light extraction seconds
    choices: dict = field(default_factory=dict)  # order -> LightChoice
    bright: object = None  # a map read in blocks: its BrightTexels (the last round's pass)
    bright_pass_s: float = 0.0  # and the median seconds of that pass (in every extract_s)


def _clear_lights_caches() -> None:
    """A cold light extraction: the order-16 projection's and the extraction's tables cleared."""
    from shbake.core import lights as _lights

    _clear_projection_caches()
    for name in ("_latlong_tables", "_aux_matrix"):
        fn = getattr(_lights, name, None)
        if hasattr(fn, "cache_clear"):
            fn.cache_clear()


def _time_rounds(
    path: str,
    maps: list[_Map],
    measured: list[int],
    repeats: int,
    light_orders=(),
    lay: str = layouts.LATLONG,
    lum_lights=None,
    say=None,
) -> _Timing:
    """Round-robin timing: each round re-reads the file, redoes every downsample step and
    every projection once (and, for the lights, the order-16 projection and one extraction
    per order), so a burst of load on the machine hits every cell alike."""
    say = say or (lambda msg: None)
    t_dec, t_down = [], {k: [] for k in range(1, len(maps))}
    t_proj = {(n, k): [] for k in range(len(maps)) for n in measured}
    t_p16, t_ext = [], {n: [] for n in light_orders}
    radiance, choices = {}, {}
    for r in range(repeats):
        say(f"timing round {r + 1} of {repeats}")
        t_dec.append(_timed(lambda: read_image(path))[0])
        for k in range(1, len(maps)):
            t_down[k].append(_timed(maps[k - 1].downsample)[0])
        for (n, k), ts in t_proj.items():
            t, radiance[(n, k)] = _timed(
                lambda m=maps[k], n=n: m.project(n), _clear_projection_caches
            )
            ts.append(t)
        if light_orders:
            t, c16 = _timed(lambda: maps[0].project(_LIGHTS_PROJECT_ORDER), _clear_lights_caches)
            t_p16.append(t)
            for n in light_orders:
                t, choices[n] = _timed(
                    lambda n=n, c16=c16: choose_lights(
                        maps[0].planes, c16, n, layout=lay, luminance=lum_lights
                    ),
                    _clear_lights_caches,
                )
                t_ext[n].append(t)
    return _medians(t_dec, t_down, len(maps), t_proj, radiance, t_p16, t_ext, choices)


def _medians(t_dec, t_down, nlev, t_proj, radiance, t_p16, t_ext, choices, **extra) -> _Timing:
    """The :class:`_Timing` of timing rounds: the median of each figure's rounds, the
    rounds themselves (``rounds``), the cumulative downsample time per level."""
    step_s = [0.0] + [statistics.median(t_down[k]) for k in range(1, nlev)]
    return _Timing(
        decode_s=statistics.median(t_dec),
        step_s=step_s,
        cum_s=[float(v) for v in np.cumsum(step_s)],
        project_s={key: statistics.median(ts) for key, ts in t_proj.items()},
        radiance=radiance,
        rounds={"decode": t_dec, "down": t_down, "project": t_proj, "p16": t_p16, "extract": t_ext},
        lights_project_s=statistics.median(t_p16) if t_p16 else 0.0,
        extract_s={n: statistics.median(ts) for n, ts in t_ext.items()},
        choices=choices,
        **extra,
    )


# --------------------------------------------------------------------------- read in blocks


class _StreamedLevel:
    """A lat-long level of a map read in blocks: its size and row solid angles, never its
    texels (they exist a block of rows at a time, in :meth:`_Streamed.traverse`)."""

    layout = layouts.LATLONG

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        self.size = (self.width, self.height)
        self.omega = layouts.latlong_row_solid_angles(self.width, self.height)
        self.texel_h = math.pi / self.height


def _projector(width: int, height: int, order: int, channels: int) -> LatLongProjector:
    p = LatLongProjector(width, height, order)
    p.reset(channels)
    return p


class _Streamed:
    """The pyramid of a lat-long map read a block of rows at a time (``env.streamed``).

    ``levels`` are the streamed levels: the full map and every 2×2 downsample
    whose float64 planes would take more than :data:`HELD_FRACTION` of the
    memory limit.  No streamed level is ever held: each pass over the file
    (:meth:`traverse`, one :func:`shbake.source.traverse`) hands a block of
    the full map's rows to a visitor, downsamples it exactly into the same
    rows of the next level (:func:`~shbake.core.resample.downsample_latlong_rows`),
    hands those on, and so on; the first level small enough to hold
    (``held``, float64 planes, ``held_size``) is filled row block by row
    block, and the coarser levels are made from it as for a decoded map.
    Blocks are a multiple of ``align`` = 2^(downsample steps) full-map rows,
    so each level's block is a whole number of coarse rows.
    """

    def __init__(self, env: EnvMap, min_height: int):
        self.env = env
        self.width, self.height = env.width, env.height
        self.channels = c = len(env.channels)
        held_bytes = env.read.memory_limit * HELD_FRACTION
        self.levels = [_StreamedLevel(env.width, env.height)]
        self.held_size = None
        while can_downsample(self.levels[-1].width, self.levels[-1].height, min_height):
            w, h = self.levels[-1].width // 2, self.levels[-1].height // 2
            if w * h * c * 8 <= held_bytes:
                self.held_size = (w, h)
                break
            self.levels.append(_StreamedLevel(w, h))
        self.align = 1 << (len(self.levels) - 1 + (self.held_size is not None))
        self.held = None
        if self.held_size is not None:
            w, h = self.held_size
            self.held = [np.zeros((h, w)) for _ in range(c)]
        self.block_rows = 0  # the largest block of full-map rows a pass handed on

    def traverse(self, visit, spent: dict) -> tuple[float, float]:
        """One pass over the file: ``visit(k, first_row, planes)`` for every block of rows of
        every streamed level ``k`` (level 0 in the file's pixel type, the others float64),
        the held level's rows filled in.  The seconds of downsample step ``k`` (to level
        ``k``) are added to ``spent[("down", k)]``.  Returns ``(seconds of the pass, seconds
        in the kernel)``: the rest is reading and the pixel checks."""
        levels, held = self.levels, self.held
        inside = 0.0

        def kernel(start, blocks):
            nonlocal inside
            t_in = time.perf_counter()
            planes, y = blocks[0][1], start
            self.block_rows = max(self.block_rows, planes[0].shape[0])
            for k, lv in enumerate(levels):
                visit(k, y, planes)
                if k + 1 == len(levels) and held is None:
                    break
                t = time.perf_counter()
                om = lv.omega[y : y + planes[0].shape[0]]
                planes = [downsample_latlong_rows(p, om) for p in planes]
                y //= 2
                if k + 1 == len(levels):  # the held level's rows
                    for dst, p in zip(held, planes, strict=True):
                        dst[y : y + p.shape[0]] = p
                spent[("down", k + 1)] = spent.get(("down", k + 1), 0.0) + (time.perf_counter() - t)
            inside += time.perf_counter() - t_in

        t0 = time.perf_counter()
        try:
            traverse(self.env, kernel, align=self.align)
        except NumericalError:
            raise _nonfinite(self.env.path) from None
        return time.perf_counter() - t0, inside

    def first_pass(self, nw: int, nh: int, normals, order: int, lw) -> dict:
        """The untimed pass: the brute-force truth at the ``nw × nh`` normal grid (ring FFT
        where it applies, else the direct sum, block by block), each streamed level's
        order-``order`` radiance coefficients and luminance moments, and the held level.

        Returns ``truth`` (N, C), ``method`` (the report's name), ``truth_s`` (seconds in
        the truth), ``big`` (per streamed level, ``(order², C)``) and ``moments`` (per
        streamed level, ``(∫ Y² dω, ∫ |Y| dω)``)."""
        w, h, c = self.width, self.height, self.channels
        if rings_apply(w, nw):
            method, truth = "ring-fft", LatLongRings(w, h, nw, nh)
        else:
            method, truth = "direct", LatLongBruteForce(w, h, normals)
        truth.reset(c)
        projs = [_projector(lv.width, lv.height, order, c) for lv in self.levels]
        moments = np.zeros((len(self.levels), 2))
        truth_s = 0.0

        def visit(k, y, planes):
            nonlocal truth_s
            if k == 0:
                t = time.perf_counter()
                truth.add_rows(y, planes)
                truth_s += time.perf_counter() - t
            projs[k].add_rows(y, planes)
            om = self.levels[k].omega[y : y + planes[0].shape[0], None]
            moments[k] += _luminance_moments(planes, lw, om)

        self.traverse(visit, {})
        t = time.perf_counter()
        e = truth.result()
        truth_s += time.perf_counter() - t
        return {
            "truth": e,
            "method": _truth_method(method, layouts.LATLONG),
            "truth_s": truth_s,
            "big": [p.result() for p in projs],
            "moments": [(float(a), float(b)) for a, b in moments],
        }

    def bright_texels(self, c16: np.ndarray, lum_lights):
        """The bright texels and luminance moments of the map
        (:func:`~shbake.core.lights.find_bright_texels_in_blocks`), by a second pass over
        the rows (:func:`shbake.source.row_blocks`), above the lowest threshold that
        :func:`~shbake.core.lights.choose_lights` scans with the coefficients ``c16``
        (``min(DEFAULT_THRESHOLD_FACTORS)`` × the mean luminance radiance, a hair lower so
        that rounding cannot leave the scan above it)."""
        c = np.asarray(c16, dtype=np.float64)
        lw = np.ones(1) if lum_lights is None else np.asarray(lum_lights, dtype=np.float64)
        mean = float((c @ lw)[0]) / math.sqrt(4.0 * math.pi)
        t = min(DEFAULT_THRESHOLD_FACTORS) * mean * (1.0 - 1e-9) if mean > 0 else 1.0
        shape = (self.height, self.width)
        return find_bright_texels_in_blocks(
            row_blocks(self.env), shape, t, luminance=lum_lights, moments=True
        )

    def record(self, timing: _Timing, held: list[_Map]) -> dict:
        """``reading`` of report.json (``held``: the levels held whole)."""
        return {
            "mode": "blocks",
            "memory_limit": int(self.env.read.memory_limit),
            "decode_bytes": int(self.env.header.whole_bytes),
            "whole_path_factor": WHOLE_PATH_FACTOR,
            "block_rows": int(self.block_rows),
            "streamed_levels": [f"{x.width}×{x.height}" for x in self.levels],
            "held_levels": [f"{m.width}×{m.height}" for m in held],
            "held_fraction": HELD_FRACTION,
            "passes_per_round": 2 if timing.bright is not None else 1,
            "bright_pass_s": timing.bright_pass_s,
            "description": "read a block of rows at a time (never decoded whole): the "
            "streamed levels are projected and downsampled block by block, the first level "
            "within held_fraction of memory_limit is held whole; the truth is summed block "
            "by block, the lights' bright texels are found in a second pass",
        }


def _time_rounds_streamed(
    st: _Streamed,
    held: list[_Map],
    measured: list[int],
    repeats: int,
    light_orders=(),
    lum_lights=None,
    say=None,
) -> _Timing:
    """:func:`_time_rounds` of a map read in blocks: each round is one pass over the file
    (:meth:`_Streamed.traverse`) that projects every streamed level at every order (and the
    full map at order 16 for the lights) and downsamples each block as it arrives, then the
    held levels as a decoded map's, then the light extraction: a second pass for the bright
    texels and one :func:`~shbake.core.lights.choose_lights` per order.

    A cell's parts are those of a one-shot bake that reads the map so: ``decode`` the pass's
    seconds outside the kernel (reading, the pixel checks), ``downsample`` each step's
    seconds summed over the blocks, ``project`` the projector's construction (cold: the
    weight tables cleared first), its row blocks and its result; ``extract`` the bright
    pass plus the choice.
    """
    say = say or (lambda msg: None)
    ns, c = len(st.levels), st.channels
    nlev = ns + len(held)
    t_dec, t_down = [], {k: [] for k in range(1, nlev)}
    t_proj = {(n, k): [] for k in range(nlev) for n in measured}
    t_p16, t_ext, t_bright = [], {n: [] for n in light_orders}, []
    radiance, choices, bright = {}, {}, None
    for r in range(repeats):
        say(f"timing round {r + 1} of {repeats}")
        spent: dict = {}
        projs = {}
        for k, lv in enumerate(st.levels):
            for n in measured:
                t, projs[(n, k)] = _timed(
                    lambda lv=lv, n=n: _projector(lv.width, lv.height, n, c),
                    _clear_projection_caches,
                )
                spent[("project", n, k)] = t
        p16 = None
        if light_orders:
            t, p16 = _timed(
                lambda: _projector(st.width, st.height, _LIGHTS_PROJECT_ORDER, c),
                _clear_lights_caches,
            )
            spent["p16"] = t

        def visit(k, y, planes, projs=projs, p16=p16, spent=spent):
            for n in measured:
                t = time.perf_counter()
                projs[(n, k)].add_rows(y, planes)
                spent[("project", n, k)] += time.perf_counter() - t
            if k == 0 and p16 is not None:
                t = time.perf_counter()
                p16.add_rows(y, planes)
                spent["p16"] += time.perf_counter() - t

        wall, inside = st.traverse(visit, spent)
        t_dec.append(wall - inside)
        for k in range(1, ns + (st.held is not None)):
            t_down[k].append(spent[("down", k)])
        for (n, k), proj in projs.items():
            t, radiance[(n, k)] = _timed(proj.result, _clear_projection_caches)
            t_proj[(n, k)].append(spent[("project", n, k)] + t)
        for k in range(ns + 1, nlev):
            t_down[k].append(_timed(held[k - ns - 1].downsample)[0])
        for k in range(ns, nlev):
            for n in measured:
                t, radiance[(n, k)] = _timed(
                    lambda m=held[k - ns], n=n: m.project(n), _clear_projection_caches
                )
                t_proj[(n, k)].append(t)
        if light_orders:
            t, c16 = _timed(p16.result, _clear_projection_caches)
            t_p16.append(spent["p16"] + t)
            t_b, bright = _timed(
                lambda c16=c16: st.bright_texels(c16, lum_lights), _clear_lights_caches
            )
            t_bright.append(t_b)
            for n in light_orders:
                t, choices[n] = _timed(
                    lambda n=n, c16=c16, b=bright: choose_lights(
                        None, c16, n, layout=layouts.LATLONG, luminance=lum_lights, bright=b
                    ),
                    _clear_lights_caches,
                )
                t_ext[n].append(t_b + t)
    return _medians(
        t_dec, t_down, nlev, t_proj, radiance, t_p16, t_ext, choices,
        bright=bright, bright_pass_s=statistics.median(t_bright) if t_bright else 0.0,
    )  # fmt: skip


def _bounds(big_lum: list, moments: list, ref_h: float, margin: float):
    """Predicted bounds per level and order (:func:`_predictions`) and each level's own
    truncation bound, from the levels' order-16 luminance coefficients ``big_lum`` and
    luminance moments ``(∫ Y² dω, ∫ |Y| dω)``; ``ref_h`` is the full map's texel size."""
    full_bound = predict_irradiance_error(
        big_lum[0], energy=moments[0][0], abs_power=moments[0][1], margin=margin, reference_h=ref_h
    )
    preds, preds_trunc = [], []
    for k in range(len(big_lum)):
        preds.append(_predictions(big_lum[0], big_lum[k], full_bound, ref_h, margin))
        preds_trunc.append(
            predict_irradiance_error(
                big_lum[k],
                energy=moments[k][0],
                abs_power=moments[k][1],
                margin=margin,
                reference_h=ref_h,
            )
        )
    return preds, preds_trunc


def _errors(e, truth, wts, lw) -> dict:
    errs = irradiance_error(e, truth, wts, lw)
    errs["relative_mean_error"] = _relative_mean_error(e, truth, wts, lw)
    mean = float(np.sum(wts * (truth @ lw)) / np.sum(wts))
    errs["min_irradiance"] = float(np.min(np.asarray(e) @ lw)) / mean
    return errs


def _measure(maps, orders, measured, timing: _Timing, truth_grid, preds, preds_trunc, lay, nch):
    """Every (order, level) cell: its time and its error against the truth.

    Returns the cells and the irradiance coefficients per (order, level).
    """
    truth, nrm, wts, lw = truth_grid
    rounds = timing.rounds
    cells: list[Cell] = []
    coeffs_out = {}
    for k, m in enumerate(maps):
        got = {}
        base_rounds = np.asarray(rounds["decode"]) + sum(
            (np.asarray(rounds["down"][j]) for j in range(1, k + 1)),
            np.zeros(len(rounds["decode"])),
        )
        for n in measured:
            e_lm = radiance_to_irradiance(timing.radiance[(n, k)])
            errs = _errors(reconstruct_directions(e_lm, nrm), truth, wts, lw)
            got[n] = (
                timing.project_s[(n, k)],
                errs,
                base_rounds + np.asarray(rounds["project"][(n, k)]),
            )
            coeffs_out[(n, k)] = e_lm
        for n in orders:
            base = irradiance_order(n)
            proj_s, errs, per_round = got[base]
            c = Cell(
                order=n,
                level=k,
                width=m.width,
                height=m.height,
                irradiance_order=base,
                alias_of=base if base != n else None,
                decode_s=timing.decode_s,
                downsample_s=timing.cum_s[k],
                project_s=proj_s,
                time_s=timing.decode_s + timing.cum_s[k] + proj_s,
                relative_rms_error=errs["relative_rms_error"],
                relative_mean_error=errs["relative_mean_error"],
                relative_max_error=errs["relative_max_error"],
                per_normal_max_relative_error=errs["per_normal_max_relative_error"],
                predicted=preds[k][base],
                predicted_truncation=preds_trunc[k][base],
                layout=lay,
                stored_numbers=stored_numbers(n, nch, 0),
                time_spread_s=_spread(per_round),
                min_irradiance=errs["min_irradiance"],
                round_times_s=[float(v) for v in per_round],
            )
            cells.append(c)
    return cells, coeffs_out


def _measure_lights(light_orders, timing: _Timing, truth_grid, lay, nch, full):
    """The SH + lights cell of every order: residual SH + disks against the same truth."""
    truth, nrm, wts, lw = truth_grid
    rounds = timing.rounds
    out, values = [], {}
    for n in light_orders:
        ch = timing.choices[n]
        res = ch.residual_coeffs[: n * n]
        e = reconstruct_directions(radiance_to_irradiance(res), nrm) + lights_irradiance(
            ch.lights, nrm, channels=nch
        )
        errs = _errors(e, truth, wts, lw)
        values[n] = e
        extract_s = timing.extract_s[n]
        per_round = (
            np.asarray(rounds["decode"])
            + np.asarray(rounds["p16"])
            + np.asarray(rounds["extract"][n])
        )
        c = Cell(
            order=n,
            level=0,
            width=full.width,
            height=full.height,
            irradiance_order=n,
            alias_of=None,
            decode_s=timing.decode_s,
            downsample_s=0.0,
            project_s=timing.lights_project_s,
            time_s=timing.decode_s + timing.lights_project_s + extract_s,
            relative_rms_error=errs["relative_rms_error"],
            relative_mean_error=errs["relative_mean_error"],
            relative_max_error=errs["relative_max_error"],
            per_normal_max_relative_error=errs["per_normal_max_relative_error"],
            predicted=float(ch.predicted_error),
            predicted_truncation=float(ch.predicted_error),
            layout=lay,
            kind=SH_LIGHTS,
            lights=len(ch.lights),
            stored_numbers=stored_numbers(n, nch, len(ch.lights)),
            extract_s=extract_s,
            time_spread_s=_spread(per_round),
            min_irradiance=errs["min_irradiance"],
            predicted_without_lights=float(ch.predicted_error_without_lights),
            threshold=None if ch.threshold is None else float(ch.threshold),
            light_records=[li.record() for li in ch.lights],
            round_times_s=[float(v) for v in per_round],
        )
        out.append(c)
    return out, values


def _models(big_full, cells, light_cells, timing: _Timing, truth_grid, nch, choose):
    """Stored numbers against error: the few-number models and SH orders 3–9, ± lights.

    The models are fitted to the full map's order-16 radiance coefficients
    (with lights: to the residual's).  Their lights are those ``--lights
    auto`` picks at order 2 (the models hold bands 0–1, ZH3 one zonal
    coefficient more); where it picks none there, those it picks at the
    lowest measured order that has any (the sun a bake with lights would
    have), so the with-lights models show what a light adds to them.
    ``choose(coeffs, order)`` is the study's :func:`~shbake.core.lights.choose_lights`
    on the map (its planes, or the bright texels of a map read in blocks).
    """
    from shbake.core.models import MODELS

    truth, nrm, wts, lw = truth_grid
    rows = []

    def row(name, label, kind, lights, stored, errs, **extra):
        r = {
            "name": name,
            "label": label,
            "kind": kind,
            "lights": lights,
            "stored_numbers": int(stored),
            "relative_rms_error": errs["relative_rms_error"],
            "relative_mean_error": errs["relative_mean_error"],
            "relative_max_error": errs["relative_max_error"],
            "per_normal_max_relative_error": errs["per_normal_max_relative_error"],
            "min_irradiance": errs["min_irradiance"],
        }
        r.update(extra)
        rows.append(r)

    def fit_all(coeffs, lights, from_order):
        for name in MODEL_NAMES:
            m = MODELS.get(name)
            if m is None:
                continue
            try:
                e = m.evaluate(m.fit(coeffs, lw), nrm)
            except ValueError:
                continue
            e = np.asarray(e, dtype=np.float64).reshape(len(nrm), -1)
            label = _MODEL_LABELS[name]
            if lights:
                e = e + lights_irradiance(lights, nrm, channels=nch)
                label += f" + {_count(len(lights), 'light')}"
            stored = m.stored(nch, 2) + (4 + nch) * len(lights)
            extra = {"order": None, "lights_from_order": from_order}
            row(name, label, "model", len(lights), stored, _errors(e, truth, wts, lw), **extra)

    fit_all(big_full, (), None)
    for c in cells:
        if c.level == 0 and c.order >= 3:
            errs = {k: getattr(c, k) for k in _ERROR_KEYS}
            label = f"SH order {c.order}" + (f" (= {c.alias_of})" if c.alias_of else "")
            row(SH, label, SH, 0, c.stored_numbers, errs, order=c.order, alias_of=c.alias_of)
    choice = None
    if light_cells:
        choice = timing.choices.get(2)
        if choice is None:
            choice = choose(big_full, 2)
        from_order = 2
        if not choice.lights:
            with_lights = [c for c in light_cells if c.lights]
            if with_lights:
                from_order = min(c.order for c in with_lights)
                choice = timing.choices[from_order]
        if choice.lights:
            fit_all(choice.residual_coeffs, choice.lights, from_order)
    for c in light_cells:
        if c.order >= 3:
            errs = {k: getattr(c, k) for k in _ERROR_KEYS}
            row(
                SH,
                f"SH order {c.order} + {_count(c.lights, 'light')}",
                SH_LIGHTS,
                c.lights,
                c.stored_numbers,
                errs,
                order=c.order,
            )
    return rows


_ERROR_KEYS = (
    "relative_rms_error",
    "relative_mean_error",
    "relative_max_error",
    "per_normal_max_relative_error",
    "min_irradiance",
)

#: The figures of a cell (a row of report.json's ``cells``, ``light_cells``): the measured
#: errors and the predicted bounds; what two studies of one map are compared by.
CELL_FIGURES = _ERROR_KEYS[:4] + ("predicted", "predicted_truncation", "min_irradiance")


def _panel(width: int, image_planes, lay: str) -> np.ndarray:
    """The source, decoded (the image's planes, strip or cross as in the file), as a
    256×128 lat-long panel for the strip (a map read in blocks: :func:`source_panel`)."""
    if lay == layouts.LATLONG:
        from shbake.preview import resample_latlong

        src = np.stack([p.astype(np.float64) for p in image_planes], axis=-1)
        return resample_latlong(src, *_PANEL) if width > _PANEL[0] else src
    from shbake.preview import to_latlong

    return to_latlong(list(image_planes), lay, *_PANEL)


def _source_record(path: str, env: EnvMap) -> dict:
    """What the file is; ``negative_texels`` from the scan of the decode or of the blocks."""
    h = env.header
    return {
        "path": os.path.abspath(path),
        "file": os.path.basename(path),
        "width": env.width,
        "height": env.height,
        "layout": env.layout,
        "channels": list(env.channels),
        "pixel_type": env.pixel_type,
        "chromaticities": list(env.chromaticities) if env.chromaticities else None,
        "compression": h.attributes.get("compression"),
        "file_size": int(env.file_size),
        "negative_texels": int(env.stats["negative_values"]),
    }


def _whole_reading(env: EnvMap) -> dict:
    """``reading`` of report.json for a decoded map."""
    decode = int(getattr(env.header, "whole_bytes", 0) or sum(p.nbytes for p in env.planes))
    limit = int(env.read.memory_limit)
    rec = {
        "mode": "whole",
        "memory_limit": limit,
        "decode_bytes": decode,
        "whole_path_factor": WHOLE_PATH_FACTOR,
        "description": "decoded whole: the study holds about whole_path_factor × decode_bytes",
    }
    if decode * WHOLE_PATH_FACTOR > limit:  # a cube map: never read in blocks
        rec["over_memory_limit"] = True
        rec["description"] += (
            "; that exceeds memory_limit, but a cube map is not read in blocks by the report"
        )
    return rec


def _notes(
    repeats: int, lay: str, min_height: int, lights: bool = False, reading: dict | None = None
) -> list[str]:
    notes = _reading_notes(reading or {}) + [
        "Orders 4, 6 and 8 give the same irradiance as 3, 5 and 7: the bands l = 3, 5, 7 add "
        "nothing to irradiance (their cosine-lobe factors are 0). They are listed with the lower "
        "order's error and time, not measured again.",
        "The per-normal max relative error divides by the true irradiance at each normal and "
        "explodes in dark directions facing away from a sun: it is shown but never used to "
        "choose.",
        "Times are one-shot costs: decode (re-reading the file) + the downsamples to that "
        "level + the projection, with its cached weight tables cleared before every run; "
        f"medians of {repeats} round(s), every step timed once per round.",
        "The predicted error bounds the RMS error from coefficients alone: the full map's "
        "truncation bound (from an order-16 projection, with an allowance for the truth's own "
        "texel size, π/H of the full map or π/(2s) for cube faces) combined by Parseval with "
        "the exact difference of the level's coefficients from the full map's in the kept "
        "bands. report.json also gives each level's own truncation bound, which ignores what "
        "the downsampling changed and is not a bound at coarse levels.",
        "The Pareto fronts count two times as equal when they differ by less than the "
        "round-to-round spread of their difference (1.4826 × its median absolute deviation), "
        "and never by less than 3% of the slower (10% with fewer than 3 rounds): among equally "
        "fast cells the lower error wins, so near-equal times are not drawn as steps. The "
        "front is built from the most accurate cell up; a cell joins it when it is faster, "
        "beyond that noise, than every cell already on it.",
    ]
    if lights:
        notes.append(
            "SH + lights cells are what `shbake project --order n --lights auto` bakes: an "
            "order-16 projection, then the compact bright sources taken out as disk lights, "
            "with the threshold and count that minimise predicted error × stored numbers. Their "
            "time is decode + the order-16 projection + the extraction (cold, medians of the "
            "same rounds); their irradiance is the residual's order-n SH plus the disks' exact "
            "irradiance, against the same truth. Stored numbers: n² per channel, + 4 + "
            "channels per light (direction, angular radius, radiance)."
        )
    if lay != layouts.LATLONG:
        notes.append(
            "Cube map: faces are downsampled 2×2 by exact solid angle while they stay at least "
            f"{max(1, min_height // 2)} px; the cube projection samples the basis at texel "
            "centres, so its coefficients, and the prediction built on them, are quadratures."
        )
    return notes


def _reading_notes(reading: dict) -> list[str]:
    """The notes that say how the map was read (first: they qualify every time)."""
    if reading.get("mode") == "blocks":
        streamed = ", ".join(reading["streamed_levels"])
        held = reading.get("held_levels") or []
        kept = f"; {', '.join(held)} were held whole and made as for a decoded map" if held else ""
        return [
            "This map was read a block of rows at a time, never decoded whole: its decode "
            f"({_mib(reading['decode_bytes'])}) times {reading['whole_path_factor']}, what a "
            f"whole-map study holds, exceeds the memory limit "
            f"({_mib(reading['memory_limit'])}). Blocks of {reading['block_rows']} rows were "
            f"projected at every order as they were read and downsampled exactly into the "
            f"same rows of the coarser levels ({streamed} streamed{kept}). Times are those "
            "of a bake that reads the map so: decode = each pass's reading with its pixel "
            "checks, downsample and projection summed over the blocks; an SH + lights cell's "
            "extraction includes a second pass over the file for the bright texels, as "
            "`project --lights auto` does on such a map. The truth is the same brute-force "
            "sum, accumulated block by block; every figure equals the whole-map study's to "
            "rounding."
        ]
    if reading.get("over_memory_limit"):
        return [
            "This cube map was decoded whole although its study (about "
            f"{reading['whole_path_factor']} × its {_mib(reading['decode_bytes'])} decode) "
            f"exceeds the memory limit ({_mib(reading['memory_limit'])}): the report reads "
            "only lat-long maps in blocks."
        ]
    return []


# --------------------------------------------------------------------------- output


def _pct(v) -> str:
    """A fraction as a percentage with 3 significant digits: ``0.013`` → ``1.30%``."""
    if v is None:
        return "—"
    v = float(v)
    if not math.isfinite(v):
        return "∞"
    p = 100.0 * v
    a = abs(p)
    if a == 0:
        return "0%"
    if a >= 1000:
        return f"{p:,.0f}%"
    if a < 1e-3:
        return f"{p:.2e}%"
    return f"{p:.{max(0, 2 - math.floor(math.log10(a)))}f}%"


def _budget(b: float) -> str:
    """A budget as a short percentage: ``0.003`` → ``0.3%``."""
    return f"{100 * b:g}%"


def _ms(s: float) -> str:
    return f"{s * 1e3:.1f}"


class _Table:
    """Headers, alignments (``l`` / ``r``), rows of plain strings, per-row data attributes."""

    def __init__(self, headers, aligns, rows, attrs=None, emphasis=None):
        self.headers = list(headers)
        self.aligns = list(aligns)
        self.rows = [list(r) for r in rows]
        self.attrs = list(attrs) if attrs is not None else [{} for _ in self.rows]
        self.emphasis = list(emphasis) if emphasis is not None else [False for _ in self.rows]

    def markdown(self) -> str:
        sep = ["---:" if a == "r" else ":---:" if a == "c" else "---" for a in self.aligns]
        lines = ["| " + " | ".join(self.headers) + " |", "|" + "|".join(sep) + "|"]
        for r, em in zip(self.rows, self.emphasis, strict=True):
            cells = [f"**{x}**" if em and x else x for x in r]
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        return "\n".join(lines)

    def html(self, table_id: str) -> str:
        cls = {"r": "num", "c": "mid", "l": ""}
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.headers)
        body = []
        for r, attrs, em in zip(self.rows, self.attrs, self.emphasis, strict=True):
            a = "".join(f' data-{k}="{html.escape(str(v))}"' for k, v in attrs.items())
            if em:
                a += ' class="front"'
            tds = "".join(
                f'<td class="{cls[al]}">{html.escape(x)}</td>'
                if cls[al]
                else f"<td>{html.escape(x)}</td>"
                for x, al in zip(r, self.aligns, strict=True)
            )
            body.append(f"<tr{a}>{tds}</tr>")
        return (
            f'<table id="{table_id}"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table>"
        )


def _front_table(report: Report) -> _Table:
    rows, attrs = [], []
    for c in report.front_cells():
        rows.append(
            [
                c.label,
                c.resolution,
                str(c.stored_numbers),
                _ms(c.time_s),
                _pct(c.relative_rms_error),
                _pct(c.predicted),
            ]
        )
        attrs.append(_cell_attrs(c))
    return _Table(
        ["model", "resolution", "stored numbers", "time ms", "relative RMS error", "predicted"],
        "lrrrrr",
        rows,
        attrs,
    )


def pareto_table(report: Report) -> str:
    """Markdown table of the Pareto front (plain SH and SH + lights): model, time, error."""
    return _front_table(report).markdown()


def _cell_attrs(c: Cell) -> dict:
    return {"kind": c.kind, "order": c.order, "level": c.level, "lights": c.lights}


def _table_rows(report: Report) -> list[Cell]:
    """Plain cells by level then order, each full-resolution order followed by its lights."""
    by_order = {c.order: c for c in report.light_cells}
    out = []
    for c in sorted(report.cells, key=lambda c: (c.level, c.order)):
        out.append(c)
        if c.level == 0 and c.alias_of is None and c.order in by_order:
            out.append(by_order[c.order])
    return out


def _cells_table(report: Report) -> _Table:
    rows, attrs, em = [], [], []
    for c in _table_rows(report):
        parts = f"{_ms(c.decode_s)} + {_ms(c.downsample_s)} + {_ms(c.project_s)}"
        if c.kind == SH_LIGHTS:
            parts = f"{_ms(c.decode_s)} + {_ms(c.project_s)} + {_ms(c.extract_s)}"
        check = "yes" if c.prediction_holds else "NO"
        front = "★" if c.pareto_all else ("☆" if c.pareto else "")
        rows.append(
            [
                c.label,
                c.resolution,
                str(c.stored_numbers),
                _ms(c.time_s),
                parts,
                _pct(c.relative_rms_error),
                _pct(c.relative_mean_error),
                _pct(c.relative_max_error),
                f"{_pct(c.predicted)} {check}",
                _pct(c.per_normal_max_relative_error),
                front,
            ]
        )
        attrs.append(_cell_attrs(c))
        em.append(c.pareto_all)
    return _Table(
        [
            "model",
            "resolution",
            "stored numbers",
            "time ms",
            "decode + downsample + project (SH + lights: decode + order-16 project + extract) ms",
            "RMS (steer)",
            "mean",
            "max",
            "predicted ≥ RMS",
            "per-normal max rel. ⚠",
            "front",
        ],
        "lrrrlrrrlrc",
        rows,
        attrs,
        em,
    )


#: Error budgets of the "cheapest within a budget" table.
BUDGETS = (0.1, 0.03, 0.01, 0.003, 0.001)


def cheapest_within(report: Report, budget: float, by: str = "relative_rms_error") -> Cell | None:
    """The fastest measured cell (plain SH or SH + lights) whose ``by`` is within ``budget``."""
    ok = [c for c in report.measured_cells() if getattr(c, by) <= budget]
    return min(ok, key=lambda c: (c.time_s, c.order)) if ok else None


def _budget_table(report: Report) -> _Table:
    rows = []
    for b in BUDGETS:
        row = [_budget(b)]
        for by in ("relative_rms_error", "predicted"):
            c = cheapest_within(report, b, by)
            row += [f"{c.label} @ {c.resolution}", _ms(c.time_s)] if c else ["none", ""]
        rows.append(row)
    return _Table(
        [
            "budget (RMS)",
            "cheapest measured",
            "time ms",
            "cheapest by the prediction",
            "time ms",
        ],
        "rlrlr",
        rows,
    )


def _models_table(report: Report) -> _Table:
    rows, attrs = [], []
    for m in report.models:
        rows.append(
            [
                m["label"],
                str(m["lights"]),
                str(m["stored_numbers"]),
                _pct(m["relative_rms_error"]),
                _pct(m["relative_mean_error"]),
                _pct(m["relative_max_error"]),
                _pct(m["min_irradiance"]),
            ]
        )
        attrs.append({"name": m["name"], "lights": m["lights"], "order": m.get("order") or ""})
    return _Table(
        [
            "model",
            "lights",
            "stored numbers",
            "RMS error",
            "mean error",
            "max error",
            "min E (of the mean; < 0: negative)",
        ],
        "lrrrrrr",
        rows,
        attrs,
    )


def _machine_table(report: Report) -> _Table:
    m, v = report.machine, report.versions
    blas = (
        "; ".join(
            f"{b['internal_api']} {b['version']}, {b['num_threads']} thread(s)"
            for b in m.get("blas", [])
        )
        or "unknown (no threadpoolctl)"
    )
    blas += (
        f"; limited to {m['blas_threads_limit']} thread(s) during the study"
        if m.get("blas_threads_limit")
        else "; not limited"
    )
    rows = [
        ["platform", str(m.get("platform"))],
        ["CPUs", str(m.get("cpu_count"))],
        ["processor", str(m.get("processor"))],
        ["Python", str(m.get("python"))],
        ["BLAS", blas],
        ["load average at the end", str(m.get("load_average"))],
    ] + [[k, str(val)] for k, val in v.items()]
    return _Table(["", ""], "ll", rows)


# -- the pages: one list of blocks, written as Markdown and as HTML


def _blocks(report: Report) -> list[tuple]:
    s, lum = report.source, report.luminance
    nw, nh = report.normals
    measured = report.measured_cells()
    held = sum(c.prediction_holds for c in measured)
    chroma = (
        "none (Rec. 709 assumed)"
        if s["chromaticities"] is None
        else (", ".join(f"{x:.4f}" for x in s["chromaticities"]))
    )
    weights = ", ".join(f"{x:.4f}" for x in lum["weights"])
    lv = ", ".join(f"{d['width']}×{d['height']}" for d in report.levels)
    unit = "faces" if s["layout"] != layouts.LATLONG else "map"
    front = report.front_cells()
    blocks = [
        ("h1", f"Speed against error: {s['file']}"),
        (
            "p",
            f"`{s['file']}`: {s['width']}×{s['height']} {s['layout']}, {s['pixel_type']} "
            f"{','.join(s['channels'])}, {s['compression'] or 'uncompressed'}; "
            f"chromaticities {chroma}; {s['negative_texels']} negative texels (kept). "
            f"Resolutions ({unit}): {lv}: the full map and energy-exact 2×2 box downsamples "
            f"while it stays ≥ {report.min_height} px high"
            + (f" (faces ≥ {max(1, report.min_height // 2)} px)" if unit == "faces" else "")
            + "."
            + (
                " The map was read a block of rows at a time, never decoded whole (its whole "
                "study would exceed the memory limit): see the notes."
                if report.reading.get("mode") == "blocks"
                else ""
            ),
        ),
        ("h2", "At a glance"),
        ("ul", _glance(report)),
        ("h2", "Speed against error"),
        (
            "p",
            "One point per measured cell: x the time of a one-shot bake, y the relative RMS "
            "irradiance error in percent, both log scales. Colour is the order, marker shape "
            "the resolution; stars are SH + lights at full resolution. The **Pareto front** "
            "(ringed, red staircase, labelled) holds the cells that no other beats on both time "
            "and error, times within the measured noise counting as equal. Read it from the "
            "left: each step down is the cheapest way to buy that much less error.",
        ),
        ("img", "pareto", "speed against error with the Pareto front"),
        ("h3", f"Pareto front, fastest first ({len(front)} cells)"),
        ("table", "front", _front_table(report)),
        ("h2", "Cheapest within a budget"),
        (
            "p",
            "The fastest cell whose measured RMS error is within the budget, and the fastest "
            "whose *predicted* bound is (what a tool can choose without a brute-force pass).",
        ),
        ("table", "budgets", _budget_table(report)),
        ("h2", "Stored numbers against error"),
        (
            "p",
            "What a probe stores against how far its irradiance is from the truth: the "
            "few-number models L1 (bands 0–1), Hazel's non-linear L1, ZH3 with its zonal "
            "coefficient hallucinated from L1 (ZH3-h) and ZH3, and SH orders 3–9, each with "
            "and without disk lights. Stored numbers count floats for all channels "
            f"({len(s['channels'])} here): n² per channel for SH, + "
            f"{4 + len(s['channels'])} per light. A negative min E means the model "
            "rings below zero somewhere." + _model_lights_text(report),
        ),
        ("img", "models", "stored numbers against error for every model"),
        ("table", "models", _models_table(report)),
        ("h2", "All cells"),
        (
            "p",
            "★: on the Pareto front of all cells; ☆: on the front of its own kind only (plain "
            f"SH, or SH + lights). The predicted bound holds (≥ measured) in {held} of "
            f"{len(measured)} measured cells.",
        ),
        ("table", "cells", _cells_table(report)),
        ("h2", "Pictures"),
        (
            "p",
            "Top: the source (tone-mapped) and the brute-force irradiance on the normal grid. "
            "Then the irradiance of each measured order at full resolution (the truth's "
            "exposure) and its error per normal, |E_SH − E_true| / mean(E_true) in percent "
            "(log scale)"
            + ("; last row: the same error with the lights." if report.light_values else "."),
        ),
        ("img", "strip", "source, irradiance per order, error heat maps"),
        ("h2", "The error measure"),
        (
            "p",
            "The report steers by the **relative RMS irradiance error** on luminance: "
            "`sqrt(Σ w (E_SH − E_true)² / Σ w) / mean(E_true)` over a "
            f"{nw}×{nh} lat-long grid of normals, `w` their solid angles (uniform over the "
            "sphere). `E_true` is brute force, `Σ L max(0, n·ω) ΔΩ` over every texel of the "
            f"full-resolution map in float64, computed once ({report.truth.get('description')}, "
            f"{report.truth['time_s']:.2f} s). Also shown: the mean `Σ w |ΔE| / Σ w` and the max "
            "`max |ΔE|`, both divided by `mean(E_true)`, and the **per-normal max relative "
            "error** `max |ΔE| / E_true` (⚠: it explodes in dark directions facing away from a "
            "sun; shown, never used to choose). Every error is in percent of the mean "
            "irradiance.",
        ),
        ("p", f"Luminance weights ({weights}): {lum['method']}."),
        (
            "p",
            "Time = decode (median of re-reading the file) + downsampling to that level + "
            "projection at that order (SH + lights: + the order-16 projection and the light "
            f"extraction instead), each a median of {report.repeats} round(s); cached tables "
            "are cleared before each run (a one-shot bake).",
        ),
        ("h2", "Machine and libraries"),
        ("table", "machine", _machine_table(report)),
        ("h2", "Notes"),
        ("ul", list(report.notes)),
        ("data", "json"),
    ]
    return blocks


def _model_lights_text(report: Report) -> str:
    with_l = [m for m in report.models if m["kind"] == "model" and m["lights"]]
    if not with_l:
        if report.light_cells:
            return " No light was worth its numbers for the few-number models."
        return ""
    n = with_l[0].get("lights_from_order")
    return f" The few-number models' lights are those `--lights auto` picks at order {n}" + (
        " (it picks none at order 2)." if n != 2 else "."
    )


def _glance(report: Report) -> list[str]:
    out = []
    front = report.front_cells()
    if front:
        f0, f1 = front[0], front[-1]
        out.append(
            f"Fastest: {f0.label} @ {f0.resolution}, {_ms(f0.time_s)} ms, "
            f"{_pct(f0.relative_rms_error)}; most accurate: {f1.label} @ {f1.resolution}, "
            f"{_ms(f1.time_s)} ms, {_pct(f1.relative_rms_error)}."
        )
    for b in (0.01,):
        c = cheapest_within(report, b)
        if c:
            out.append(
                f"Cheapest within {_budget(b)}: {c.label} @ {c.resolution}, {_ms(c.time_s)} ms, "
                f"{c.stored_numbers} numbers."
            )
    within = [m for m in report.models if m["relative_rms_error"] <= 0.01]
    if within:
        m = min(within, key=lambda m: (m["stored_numbers"], m["relative_rms_error"]))
        out.append(f"Fewest stored numbers within 1%: {m['label']}, {m['stored_numbers']}.")
    for n in sorted({c.order for c in report.light_cells}):
        c, lc = report.cell(n, 0), report.light_cell(n)
        if lc.lights:
            out.append(
                f"Order {n}: {_pct(c.relative_rms_error)} plain, {_pct(lc.relative_rms_error)} "
                f"with {_count(lc.lights, 'light')} ({c.stored_numbers} → "
                f"{lc.stored_numbers} numbers)."
            )
    return out


def _index_md(report: Report, files: dict) -> str:
    out = []
    for b in _blocks(report):
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out += ["#" * int(kind[1]) + " " + b[1], ""]
        elif kind == "p":
            out += [b[1], ""]
        elif kind == "ul":
            out += [f"- {x}" for x in b[1]] + [""]
        elif kind == "img":
            out += [f"![{b[2]}]({files[b[1]]})", ""]
        elif kind == "table":
            out += [b[2].markdown(), ""]
        elif kind == "data":
            out += [
                f"Data: [{files['json']}]({files['json']}); the same page with the pictures "
                f"embedded: [{files['html']}]({files['html']}).",
                "",
            ]
    return "\n".join(out)


def _inline(text: str) -> str:
    """Escape, then `code` and **bold** of the Markdown blocks."""
    import re

    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"\*([^*]+)\*", r"<em>\1</em>", t)


_CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#1b1b1b;
max-width:1180px;margin:1.5em auto;padding:0 1em;background:#fff}
h1{font-size:1.6em;margin:.2em 0 .5em}h2{font-size:1.25em;margin:1.6em 0 .4em;
border-bottom:1px solid #ddd;padding-bottom:.15em}h3{font-size:1.05em;margin:1.1em 0 .3em}
code{font:.9em ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;background:#f3f3f3;
padding:0 .2em;border-radius:3px}
figure{margin:.6em 0}figure img{max-width:100%;height:auto;border:1px solid #e4e4e4}
figcaption{font-size:.85em;color:#555}
.scroll{overflow-x:auto}table{border-collapse:collapse;font-size:.86em;margin:.4em 0 1em}
th,td{padding:.22em .55em;border-bottom:1px solid #e6e6e6;vertical-align:top}
th{background:#f5f5f5;text-align:left;font-weight:600}td.num{text-align:right;
font-variant-numeric:tabular-nums;white-space:nowrap}td.mid{text-align:center}
tr.front td{background:#fff4f4}tbody tr:hover td{background:#f0f6ff}
#machine thead{display:none}td:first-child{white-space:nowrap}
#machine td:first-child{font-weight:600}
"""


def _index_html(report: Report, files: dict, images: dict[str, bytes]) -> str:
    s = report.source
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        '<link rel="icon" href="data:,">',
        f"<title>{html.escape('shbake report: ' + s['file'])}</title>",
        f"<style>{_CSS}</style></head><body>",
    ]
    for b in _blocks(report):
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append(f"<{kind}>{_inline(b[1])}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "ul":
            out.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in b[1]) + "</ul>")
        elif kind == "img":
            data = base64.b64encode(images[b[1]]).decode("ascii")
            out.append(
                f'<figure id="fig-{b[1]}"><img alt="{html.escape(b[2])}" '
                f'src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(b[2])} ({html.escape(files[b[1]])})</figcaption>"
                "</figure>"
            )
        elif kind == "table":
            out.append(f'<div class="scroll">{b[2].html(b[1])}</div>')
        elif kind == "data":
            out.append(
                f'<p>Data: <a href="{html.escape(files["json"])}">{html.escape(files["json"])}</a>'
                f' (errors as fractions: 0.01 = 1%); as Markdown: <a href="'
                f'{html.escape(files["index"])}">{html.escape(files["index"])}</a>.</p>'
            )
    out.append("</body></html>")
    return "\n".join(out) + "\n"


# -- plots


def _pyplot():
    """``matplotlib.pyplot`` on the Agg backend (the plots are drawn without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_png(fig) -> bytes:
    """The figure as PNG bytes; the figure is closed."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    _pyplot().close(fig)
    return buf.getvalue()


def _write_bytes(path: str, data: bytes) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


#: Mantissas of the log-axis ticks, coarsest first.
_MANTISSAS = (
    (1,),
    (1, 3),
    (1, 2, 5),
    (1, 1.5, 2, 3, 5, 7),
    (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8, 9),
)


def _log_limits(lo: float, hi: float, pad: float = 0.07, min_ratio: float = 2.0):
    """Log-axis limits around ``[lo, hi]``, padded, spanning at least ``min_ratio``."""
    lo, hi = max(lo, 1e-300), max(hi, lo)
    a, b = math.log10(lo), math.log10(hi)
    if b - a < math.log10(min_ratio):
        c = 0.5 * (a + b)
        a, b = c - 0.5 * math.log10(min_ratio), c + 0.5 * math.log10(min_ratio)
    span = b - a
    return 10 ** (a - pad * span), 10 ** (b + pad * span)


def _log_ticks(lo: float, hi: float, most: int = 8) -> list[float]:
    """Readable ticks on a log axis from ``lo`` to ``hi``: 3 to ``most`` of them.

    The coarsest of the 1, 1-3, 1-2-5, … series that gives at least four
    ticks inside (three if none does); over many decades every k-th power of
    ten.
    """
    e0, e1 = math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1
    found = []
    for subs in _MANTISSAS:
        ticks = [
            float(f"{m * 10.0**e:.12g}")
            for e in range(e0, e1 + 1)
            for m in subs
            if lo * (1 - 1e-9) <= m * 10.0**e <= hi * (1 + 1e-9)
        ]
        if len(ticks) > most:
            ticks = ticks[:: math.ceil(len(ticks) / most)]
        found.append(ticks)
        if len(ticks) >= 4:
            return ticks
    return next((t for t in found if len(t) >= 3), found[-1])


def _tick_text(v: float, unit: str = "") -> str:
    t = f"{v:g}" if v >= 1e-3 else f"{v:.0e}"
    return t + unit


def _set_log_axis(ax, which: str, lo: float, hi: float, unit: str = "") -> None:
    """Log scale from ``lo`` to ``hi`` with readable fixed ticks and unlabelled minor ones."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    getattr(ax, f"set_{which}scale")("log")
    getattr(ax, f"set_{which}lim")(lo, hi)
    axis = ax.xaxis if which == "x" else ax.yaxis
    ticks = _log_ticks(lo, hi)
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FuncFormatter(lambda v, _: _tick_text(v, unit)))
    axis.set_minor_locator(LogLocator(base=10, subs=tuple(range(2, 10))))
    axis.set_minor_formatter(NullFormatter())


def _error_axes(ax, points, xlabel: str, title: str) -> None:
    """The axes of a plot of error against a cost: log scales around ``points`` ``(xs, ys)``
    (``None``: none to fit), the cost's ``xlabel``, the error's label, ``title`` and grids."""
    if points is not None:
        xs, ys = points
        xlo, xhi = _log_limits(min(xs), max(xs))
        ylo, yhi = _log_limits(min(ys), max(ys), pad=0.09)
        _set_log_axis(ax, "x", xlo, xhi)
        _set_log_axis(ax, "y", ylo, yhi, "%")
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel("relative RMS irradiance error, % of the mean (luminance)", fontsize=9)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="major", alpha=0.35)
    ax.grid(True, which="minor", alpha=0.12)


def _place_labels(fig, ax, labels, obstacles, radius_px: float = 6.0) -> None:
    """Annotate ``labels`` ``[(x, y, text, colour)]`` without covering ``obstacles`` (x, y).

    Greedy: for each label, the first of a ring of offsets (near first,
    farther with a leader line) whose text box stays inside the axes and
    overlaps no marker and no label already placed; else the one with the
    least overlap.
    """
    from matplotlib.transforms import Bbox

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    to_px = ax.transData.transform
    marks = [
        Bbox.from_bounds(px - radius_px, py - radius_px, 2 * radius_px, 2 * radius_px)
        for px, py in (to_px(p) for p in obstacles)
    ]
    frame = ax.get_window_extent(r)
    placed: list = []
    near = [(7, 4), (7, -4), (-7, 4), (-7, -4), (0, 8), (0, -8), (9, 0), (-9, 0)]
    far = [
        (d * sx, d * sy)
        for d in (14, 22, 32)
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1), (1.6, 0), (-1.6, 0), (0, 1), (0, -1))
    ]

    def area(a, b) -> float:
        w = min(a.x1, b.x1) - max(a.x0, b.x0)
        h = min(a.y1, b.y1) - max(a.y0, b.y0)
        return w * h if w > 0 and h > 0 else 0.0

    for x, y, text, colour in labels:
        best = None
        for dx, dy in near + far:
            ha = "left" if dx > 0 else "right" if dx < 0 else "center"
            va = "bottom" if dy > 0 else "top" if dy < 0 else "center"
            lead = (dx, dy) not in near
            t = ax.annotate(
                text,
                (x, y),
                xytext=(dx, dy),
                textcoords="offset points",
                ha=ha,
                va=va,
                fontsize=7,
                color=colour,
                zorder=5,
                arrowprops={"arrowstyle": "-", "lw": 0.5, "color": colour, "shrinkB": 4}
                if lead
                else None,
            )
            bb = t.get_window_extent(r).expanded(1.04, 1.12)
            cost = sum(area(bb, m) for m in marks) + sum(area(bb, p) for p in placed)
            inside = (
                bb.x0 >= frame.x0 and bb.x1 <= frame.x1 and bb.y0 >= frame.y0 and bb.y1 <= frame.y1
            )
            if not inside:
                cost += 1e6
            if best is None or cost < best[0]:
                if best is not None:
                    best[1].remove()
                best = (cost, t, bb)
            else:
                t.remove()
            if cost == 0:
                break
        placed.append(best[2])


def _pareto_png(report: Report) -> bytes:
    plt = _pyplot()
    from matplotlib.lines import Line2D

    canon = [c for c in report.cells if c.alias_of is None]
    lcs = list(report.light_cells)
    every = canon + lcs
    levels = sorted({c.level for c in canon})
    orders = sorted({c.order for c in every})
    markers = "os^Dvph8"
    cmap = plt.get_cmap("viridis")

    def colour(n):
        return cmap(0.9 * orders.index(n) / max(1, len(orders) - 1))

    fig, ax = plt.subplots(figsize=(9.0, 5.2), dpi=100)
    xs = [c.time_s * 1e3 for c in every]
    ys = [max(c.relative_rms_error, 1e-14) * 100 for c in every]
    for c, x, y in zip(every, xs, ys, strict=True):
        star = c.kind == SH_LIGHTS
        ax.scatter(
            x,
            y,
            marker="*" if star else markers[c.level % len(markers)],
            color=colour(c.order),
            s=130 if star else 44,
            edgecolors="k" if c.pareto_all else "none",
            linewidths=1.1,
            zorder=3,
        )
    front = report.front_cells()
    if front:
        fx = [c.time_s * 1e3 for c in front]
        fy = [max(c.relative_rms_error, 1e-14) * 100 for c in front]
        ax.step(fx, fy, where="post", color="crimson", lw=1.2, zorder=2)
    extra = " (SH + lights: + order-16 projection + extraction)" if lcs else ""
    _error_axes(
        ax,
        (xs, ys),
        f"time of a one-shot bake (ms, median of {report.repeats} round(s))\n"
        f"decode + downsample + project{extra}",
        f"{report.source['file']}: speed against error",
    )
    handles = [
        Line2D([], [], ls="", marker="o", color=colour(n), label=f"order {n}") for n in orders
    ] + [
        Line2D(
            [],
            [],
            ls="",
            marker=markers[k % len(markers)],
            color="grey",
            label=next(c.resolution for c in canon if c.level == k),
        )
        for k in levels
    ]
    if lcs:
        handles.append(
            Line2D([], [], ls="", marker="*", ms=10, color="grey", label="SH + lights (full res)")
        )
    handles.append(Line2D([], [], color="crimson", label="Pareto front (ringed)"))
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    labels = [
        (
            c.time_s * 1e3,
            max(c.relative_rms_error, 1e-14) * 100,
            (f"{c.order} + {_count(c.lights, 'light')}" if c.kind == SH_LIGHTS else f"{c.order}")
            + (f" @ {c.resolution}" if c.level else ""),
            "crimson",
        )
        for c in front
    ]
    _place_labels(fig, ax, labels, list(zip(xs, ys, strict=True)))
    return _figure_png(fig)


def _models_png(report: Report) -> bytes:
    plt = _pyplot()
    from matplotlib.lines import Line2D

    rows = report.models
    fig, ax = plt.subplots(figsize=(9.0, 5.2), dpi=100)
    shape = {"l1": "s", "hazel": "D", "zh3-hallucinated": "^", "zh3": "v"}
    col_plain, col_lights = "tab:blue", "tab:orange"
    # models that store the same count sit side by side (a few % apart), not on each other
    xpos = {}
    groups: dict = {}
    for i, m in enumerate(rows):
        if m["kind"] == "model":
            groups.setdefault(m["stored_numbers"], []).append(i)
    for i, m in enumerate(rows):
        xpos[i] = float(m["stored_numbers"])
    for members in groups.values():
        for j, i in enumerate(members):
            xpos[i] *= 1.0 + 0.045 * (j - 0.5 * (len(members) - 1))
    xs = [xpos[i] for i in range(len(rows))]
    ys = [max(m["relative_rms_error"], 1e-14) * 100 for m in rows]
    labels = []
    for kind, colour, star in ((SH, col_plain, False), (SH_LIGHTS, col_lights, True)):
        pts = sorted(
            (m for m in rows if m["kind"] == kind and not m.get("alias_of")),
            key=lambda m: m["stored_numbers"],
        )
        if pts:
            ax.plot(
                [m["stored_numbers"] for m in pts],
                [max(m["relative_rms_error"], 1e-14) * 100 for m in pts],
                "-",
                marker="*" if star else "o",
                ms=10 if star else 6,
                color=colour,
                lw=1.2,
                zorder=3,
            )
        for m in rows:
            if m["kind"] != kind:
                continue
            if m.get("alias_of"):
                ax.scatter(
                    m["stored_numbers"],
                    max(m["relative_rms_error"], 1e-14) * 100,
                    marker="o",
                    facecolors="none",
                    edgecolors=colour,
                    s=34,
                    zorder=3,
                )
            text = f"{m['order']}" + (f"+{m['lights']}" if m["lights"] else "")
            labels.append(
                (m["stored_numbers"], max(m["relative_rms_error"], 1e-14) * 100, text, colour)
            )
    for i, m in enumerate(rows):
        if m["kind"] != "model":
            continue
        colour = col_lights if m["lights"] else col_plain
        ax.scatter(
            xpos[i],
            max(m["relative_rms_error"], 1e-14) * 100,
            marker=shape.get(m["name"], "P"),
            color=colour,
            s=42,
            edgecolors="k",
            linewidths=0.5,
            zorder=4,
        )
        text = _MODEL_LABELS[m["name"]] + (f"+{m['lights']}" if m["lights"] else "")
        labels.append((xpos[i], max(m["relative_rms_error"], 1e-14) * 100, text, colour))
    nch = len(report.source["channels"])
    _error_axes(
        ax,
        (xs, ys) if rows else None,
        f"stored numbers per probe (floats, {nch} channel(s): n²·{nch} for SH, "
        f"+ {4 + nch} per light)",
        f"{report.source['file']}: stored numbers against error",
    )
    handles = [
        Line2D([], [], marker="o", color=col_plain, label="SH order n (label n)"),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            mfc="none",
            color=col_plain,
            label="order 4, 6, 8 (= 3, 5, 7)",
        ),
        Line2D([], [], marker="*", ms=10, color=col_lights, label="SH + lights (label n+k)"),
    ] + [
        Line2D(
            [], [], ls="", marker=shape[k], color="grey", mec="k", mew=0.5, label=_MODEL_LABELS[k]
        )
        for k in MODEL_NAMES
        if any(m["name"] == k for m in rows)
    ]
    handles.append(Line2D([], [], ls="", marker="s", color=col_plain, label="without lights"))
    handles.append(Line2D([], [], ls="", marker="s", color=col_lights, label="with lights"))
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    _place_labels(fig, ax, labels, list(zip(xs, ys, strict=True)))
    return _figure_png(fig)


def _strip_png(report: Report) -> bytes:
    plt = _pyplot()
    from matplotlib.colors import LogNorm
    from matplotlib.ticker import FuncFormatter

    from shbake.preview import exposure_scale, latlong_weights, tone_map

    nw, nh = report.normals
    lw = np.asarray(report.luminance["weights"])
    chroma = report.source["chromaticities"]
    truth = report.truth_values.reshape(nh, nw, -1)
    k_truth = exposure_scale(
        np.repeat(truth, 3, axis=-1) if truth.shape[-1] == 1 else truth, latlong_weights(nw, nh)
    )
    shown = sorted({n for (n, k) in report.irradiance_coeffs if k == 0})
    lit = [n for n in shown if n in report.light_values]
    cols = max(2, len(shown))
    rows = 4 if lit else 3
    ratios = [1.9, 1, 1, 1][:rows]
    fig = plt.figure(figsize=(1.9 * cols + 0.7, 1.2 + 1.15 * sum(ratios)), dpi=100)
    gs = fig.add_gridspec(rows, cols + 1, height_ratios=ratios, width_ratios=[1] * cols + [0.08])
    half = cols // 2
    ax = fig.add_subplot(gs[0, :half])
    ax.imshow(tone_map(report.source_panel, chromaticities=chroma), interpolation="nearest")
    ax.set_title("source (tone-mapped)", fontsize=8)
    ax.axis("off")
    ax = fig.add_subplot(gs[0, half:cols])
    ax.imshow(tone_map(truth, scale=k_truth, chromaticities=chroma), interpolation="nearest")
    ax.set_title(f"brute-force irradiance ({nw}×{nh} normals)", fontsize=8)
    ax.axis("off")
    mean = float(np.sum(normal_grid(nw, nh)[1] * (report.truth_values @ lw)) / (4 * math.pi))
    nrm = normal_grid(nw, nh)[0]
    norm = LogNorm(vmin=1e-2, vmax=100.0)
    im = None

    def heat(ax, e):
        err = 100.0 * np.abs((e - report.truth_values) @ lw) / mean
        return ax.imshow(
            np.maximum(err.reshape(nh, nw), 1e-4), norm=norm, cmap="magma", interpolation="nearest"
        )

    for i, n in enumerate(shown):
        e_lm = report.irradiance_coeffs[(n, 0)]
        pic = reconstruct_latlong(e_lm, 128, 64)
        ax = fig.add_subplot(gs[1, i])
        ax.imshow(tone_map(pic, scale=k_truth, chromaticities=chroma), interpolation="nearest")
        ax.set_title(f"order {n}", fontsize=8)
        ax.axis("off")
        ax = fig.add_subplot(gs[2, i])
        im = heat(ax, reconstruct_directions(e_lm, nrm))
        c = report.cell(n, 0)
        ax.set_title(f"error, RMS {_pct(c.relative_rms_error)}", fontsize=7)
        ax.axis("off")
        if n in lit:
            ax = fig.add_subplot(gs[3, i])
            heat(ax, report.light_values[n])
            lc = report.light_cell(n)
            what = f"+ {_count(lc.lights, 'light')}" if lc.lights else "lights: none chosen"
            ax.set_title(f"{what}, RMS {_pct(lc.relative_rms_error)}", fontsize=7)
            ax.axis("off")
    if im is not None:
        cax = fig.add_subplot(gs[2:rows, cols])
        cb = fig.colorbar(im, cax=cax)
        cb.formatter = FuncFormatter(lambda v, _: _tick_text(v, "%"))
        cb.update_ticks()
        cax.tick_params(labelsize=7)
        cax.set_title("|ΔE| / mean", fontsize=7)
    fig.subplots_adjust(left=0.01, right=0.93, top=0.95, bottom=0.02, wspace=0.06, hspace=0.35)
    return _figure_png(fig)


def _finite(obj):
    """JSON has no inf or NaN: they become ``null``."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj


#: The files of a report, by key.
FILES = {
    "html": "index.html",
    "index": "index.md",
    "json": "report.json",
    "pareto": "pareto.png",
    "models": "models.png",
    "strip": "strip.png",
}


def write_report(report: Report, folder: str) -> dict[str, str]:
    """Write ``index.html``, ``index.md``, ``report.json`` and the PNGs into ``folder``.

    ``pareto.png`` (speed against error), ``models.png`` (stored numbers
    against error) and ``strip.png`` (pictures); ``index.html`` embeds them,
    so it is one self-contained file.  The folder is created if missing; a
    path that exists and is not a folder (or cannot be created or written) is
    an :class:`~shbake.errors.OutputError`.  Every file is written
    atomically.  Returns :data:`FILES`' keys → path.
    """
    check_output_folder(folder)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{folder}: cannot create the folder ({e.strerror or e})") from None
    paths = {k: os.path.join(folder, v) for k, v in FILES.items()}
    images = {
        "pareto": _pareto_png(report),
        "models": _models_png(report),
        "strip": _strip_png(report),
    }
    for key, data in images.items():
        _write_bytes(paths[key], data)
    text = json.dumps(_finite(report.to_json()), indent=1, allow_nan=False, ensure_ascii=False)
    write_text_atomic(paths["json"], text + "\n")
    write_text_atomic(paths["index"], _index_md(report, FILES))
    write_text_atomic(paths["html"], _index_html(report, FILES, images))
    return paths
