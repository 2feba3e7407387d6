"""The baking step: environment-map file in, coefficient set out.

``project_file`` is what ``shbake project`` and ``shbake batch`` run and what
pipelines call from Python: it opens the map (:func:`shbake.source.open_envmap`),
projects it (:mod:`shbake.core.projection`; block by block for maps larger
than the memory budget), chooses the order and resolution when asked
(:mod:`shbake.core.selection`), applies the cosine lobe and the window
(:mod:`shbake.core.lobe`, :mod:`shbake.core.windows`) and returns a
:class:`shbake.io.coeffs.CoeffSet` plus the facts for a summary.  It writes
nothing.  Its options are one :class:`shbake.settings.BakeSettings`.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from shbake.conventions import NEGATIVE_WARN_FRACTION, check_order
from shbake.core import layouts
from shbake.core.colorimetry import luminance_weights as _luminance_weights
from shbake.core.lobe import cosine_lobe_factors
from shbake.core.projection import (
    CubeProjector,
    LatLongProjector,
    project_cube,
    project_latlong,
)
from shbake.core.selection import (
    MEASURE_WIDTH,
    choose_latlong_level,
    choose_order,
    irradiance_difference,
    luminance_moments_latlong,
    measured_order_errors,
)
from shbake.core.truncation import irradiance_order
from shbake.core.windows import apply_window, resolve_window
from shbake.errors import NumericalError, ToleranceError, UsageError
from shbake.io.coeffs import CoeffSet
from shbake.io.images import count_levels, open_image
from shbake.settings import BakeSettings
from shbake.source import EnvMap, open_envmap, traverse

__all__ = ["ProjectResult", "project_file", "project_image", "as_settings"]


@dataclass
class ProjectResult:
    """A projection and what a summary reports about it."""

    coeffs: CoeffSet
    width: int
    height: int
    layout: str
    stats: dict
    timings: dict = field(default_factory=dict)
    settings: BakeSettings | None = None
    #: measured alternatives for the summary (not in coeffs.json): ``report``, the ringing
    #: report of a plain bake (no lights, no window), and ``lights``: ``{"with", "without",
    #: "count"}`` predicted errors when the SH ring and no lights were asked
    advice: dict = field(default_factory=dict)

    def summary(self, path: str) -> str:
        """One human line: size, layout, time, dynamic range, negative texels."""
        res = self
        st = res.stats
        src = res.coeffs.source
        mean = float(res.coeffs.radiance[0].mean()) * 0.28209479177387814  # L00 · Y00
        for li in res.coeffs.extra.get("lights") or ():  # + the lights' power / 4π
            mean += float(np.mean(li["radiance"])) * li["solid_angle"] / (4 * math.pi)
        neg = st["negative_values"]
        total = st["texels"] * len(res.coeffs.channels)
        ratio = st["max_value"] / mean if mean > 0 else float("inf")
        chosen = ""
        pred = res.coeffs.extra.get("prediction")
        if pred is not None:
            ok = "within" if pred["met"] else "NOT within"
            tol = 100 * pred["tolerance"]
            if "measured" in pred:  # orders up to 16, where the bound (to 9) was not enough
                got = pred["measured"][str(res.coeffs.order)]
                chosen = f" (auto: measured error {100 * got:.3g}%, {ok} {tol:.3g}%)"
            else:
                bound = pred["predicted"][str(res.coeffs.order)]
                chosen = f" (auto: predicted error ≤ {100 * bound:.3g}%, {ok} {tol:.3g}%)"
        rs = res.coeffs.extra.get("resolution")
        if rs is not None:
            chosen += f", projected at {rs['width']}×{rs['height']} (level {rs['level']})"
        requested = res.coeffs.settings.get("order")
        if isinstance(requested, int) and requested != res.coeffs.order:
            chosen += f" (order {requested} for irradiance only: A_{requested - 1} = 0)"
        chosen += _lights_summary(res.coeffs) + _window_summary(res.coeffs)
        return (
            f"{path}: {res.width}×{res.height} {res.layout} {src['pixel_type']}, "
            f"order {res.coeffs.order}{chosen}; read {res.timings['read'] * 1e3:.0f} ms, "
            f"project {res.timings['project'] * 1e3:.0f} ms; peak {st['max_value']:.4g} "
            f"({ratio:.3g}× the mean {mean:.4g}); {neg} negative values "
            f"({100.0 * neg / max(total, 1):.3g}%)"
        )


def _window_summary(cs: CoeffSet) -> str:
    """``", window optimal: +5.8% RMS of the mean (in quadrature)"`` — what the window cost."""
    rec = cs.extra.get("window")
    if not isinstance(rec, dict) or rec.get("kind", "none") == "none":
        return ""
    from shbake.core.ringing import window_delta

    delta = window_delta(cs.radiance, cs.channels, cs.irradiance)
    kind = ("auto " if rec.get("auto") else "") + str(rec["kind"])
    return f", window {kind}: +{100 * delta:.3g}% RMS of the mean (in quadrature)"


def _lights_summary(cs: CoeffSet) -> str:
    """``" + 1 light (lat 35.2°, lon 90.0°, radius 3.18°, 97% of its irradiance)"``, or ``""``."""
    lights = cs.extra.get("lights")
    rec = cs.extra.get("light_extraction")
    if rec is None:
        return ""
    if not lights:
        return " + no light (none lowers the predicted error)"
    parts = []
    for li, fact in zip(lights, rec.get("facts", []), strict=False):
        x, y, z = li["direction"]
        lat = math.degrees(math.asin(max(-1.0, min(1.0, y))))
        lon = math.degrees(math.atan2(x, z))
        share = fact.get("irradiance_share", math.nan)
        parts.append(
            f"lat {lat:.1f}°, lon {lon:.1f}°, radius {math.degrees(li['angular_radius']):.3g}°, "
            f"{100 * share:.3g}% of the irradiance facing it"
        )
    n = len(lights)
    return f" + {n} light{'s' if n > 1 else ''} ({'; '.join(parts)})"


_Y00 = 0.5 / math.sqrt(math.pi)

#: Largest order ``order="auto"`` chooses.
AUTO_MAX_ORDER = 9
#: The order projected to predict it: bands 9..15 are measured, only l >= 16 is bounded.
AUTO_PROJECT_ORDER = 16


def as_settings(settings=None, options=None, where: str = "project_file") -> BakeSettings:
    """``settings`` (a :class:`BakeSettings`, an order, or ``None``) with ``options`` applied.

    ``project_file(path, 4, window="auto")`` and
    ``project_file(path, BakeSettings.from_mapping({"order": 4, "window": "auto"}))``
    are the same bake.
    """
    options = dict(options or {})
    if isinstance(settings, BakeSettings):
        return settings.replace(**options) if options else settings
    if settings is not None:
        options["order"] = settings
    return BakeSettings.from_mapping(options, where)


def _cube_rows(proj, layout: str, s: int, y0: int, planes) -> None:
    """Route rows ``y0 ..`` of a strip or cross image to the faces of a CubeProjector."""
    nrows = planes[0].shape[0]
    if layout == "cube-strip":
        cells = [(f, 0) for f in range(6)]
    else:
        cells = list(layouts._CROSS_H if layout == "cross-h" else layouts._CROSS_V)
    for face, (row, col) in enumerate(cells):
        if layout == "cube-strip":
            row = face
        a, b = max(y0, row * s), min(y0 + nrows, (row + 1) * s)
        if a >= b:
            continue
        part = [p[a - y0 : b - y0, col * s : (col + 1) * s] for p in planes]
        start = a - row * s
        if layout == "cross-v" and face == 5:  # stored turned by 180°
            part = [p[::-1, ::-1] for p in part]
            start = s - (b - row * s)
        proj.add_face_rows(face, start, part)


def _stream_project(env: EnvMap, n: int, keep_width: int | None = None):
    """Project a streamed map a block of rows at a time.

    Returns ``(radiance, read seconds, kept planes or None)``.  With ``keep_width``
    a lat-long map is also downsampled as it streams (:class:`_KeptLevel`) to the
    first level of its energy-exact pyramid at most that wide, which ``--order auto``
    measures against (the same planes, bit for bit, as downsampling it whole).
    """
    w, h, c, layout = env.width, env.height, len(env.channels), env.layout
    keep = None
    if layout == layouts.LATLONG:
        proj = LatLongProjector(w, h, n)
        if keep_width is not None:
            keep = _KeptLevel(w, h, c, keep_width)
    else:
        s = {"cube-strip": w, "cross-h": w // 4, "cross-v": w // 3}[layout]
        proj = CubeProjector(s, n, layout)

    def kernel(start, blocks):
        if layout == "cube-strip":
            proj.add_rows(start, [np.stack([p[ci] for _, p in blocks]) for ci in range(c)])
        elif layout == layouts.LATLONG:
            proj.add_rows(start, blocks[0][1])
            if keep is not None:
                keep.add_rows(start, blocks[0][1])
        else:
            _cube_rows(proj, layout, s, start, blocks[0][1])

    proj.reset(c)
    align = keep.align if keep is not None else 1
    t_read = traverse(env, kernel, restart=lambda: proj.reset(c), align=align)
    return proj.result(), t_read, (keep.planes if keep is not None else None)


class _KeptLevel:
    """A lat-long level ``k`` of the energy-exact 2×2 pyramid, built from blocks of rows
    (:func:`shbake.core.resample.downsample_latlong_rows`, ``k`` times; blocks a
    multiple of ``2^k`` rows): the first level at most ``max_width`` wide, or the
    coarsest exact one when a size turns odd first."""

    def __init__(self, w: int, h: int, c: int, max_width: int):
        from shbake.core.layouts import latlong_row_solid_angles

        self.sizes = [(w, h)]
        while w > max_width and w % 2 == 0 and h % 2 == 0:
            w, h = w // 2, h // 2
            self.sizes.append((w, h))
        self.align = 1 << (len(self.sizes) - 1)
        self.omegas = [latlong_row_solid_angles(sw, sh) for sw, sh in self.sizes[:-1]]
        self.planes = [np.zeros((h, w)) for _ in range(c)]

    def add_rows(self, start: int, rows) -> None:
        from shbake.core.resample import downsample_latlong_rows

        k = len(self.sizes) - 1
        for plane, block in zip(self.planes, rows, strict=True):
            cur, y = np.asarray(block, dtype=np.float64), start
            for om in self.omegas:
                cur = downsample_latlong_rows(cur, om[y : y + cur.shape[0]])
                y //= 2
            plane[start >> k : (start >> k) + cur.shape[0]] = cur


def project_image(
    image,
    order: int,
    layout: str,
) -> np.ndarray:
    """Radiance coefficients ``(n², C)`` of an image (planes or ``(H, W, C)``) in ``layout``."""
    n = check_order(order)
    if layout == layouts.LATLONG:
        return project_latlong(image, n)
    if layout == "faces" and isinstance(image, (list, tuple)):  # planes (6, s, s) per channel
        image = np.stack(image, axis=-1)
    return project_cube(image, n, layout)


def _auto_order(radiance, planes, env, tol, measure: bool = True, kept=None):
    """Pick the order from a projection of ``AUTO_PROJECT_ORDER`` bands (see project_file).

    ``planes``: the map as projected (``None`` when read in blocks); ``kept``: a level of
    its pyramid kept while it streamed, measured against (never used for the bound: a
    downsample has less ``∫L²`` than the map).
    """
    layout, img = env.layout, env
    lum = _luminance_weights(img.chromaticities) if radiance.shape[1] == 3 else (1.0,)
    energy = power = None
    if planes is not None and layout == layouts.LATLONG:
        h = planes[0].shape[0]
        om = layouts.latlong_row_solid_angles(planes[0].shape[1], h)
        energy, power = luminance_moments_latlong(planes, lum, om)
        ref_h = math.pi / img.height
    else:
        # cube maps and streamed maps: the power bound alone (∫|L| from L_00, exact for a
        # non-negative map), and the reference texel size of a cube face
        ref_h = math.pi / (2 * img.width) if layout != layouts.LATLONG else math.pi / img.height
    n, pred = choose_order(
        radiance,
        tol,
        luminance=lum,
        energy=energy,
        abs_power=power,
        reference_h=ref_h,
        max_order=AUTO_MAX_ORDER,
    )
    prediction = {
        "measure": "relative RMS irradiance error on luminance (upper bound)",
        "tolerance": tol,
        "luminance_weights": list(lum),
        "chosen_order": n,
        "predicted": {str(k): v for k, v in sorted(pred.items())},
        "met": bool(pred[n] <= tol),
        "chosen_by": "bound",
    }
    if measure and (not prediction["met"] or n > 1):
        # an order below the bound's choice may be within the tolerance (the bound is loose
        # where the map has a sun: 1.05 to 13 times the truth on the shared maps), or none
        # is promised: measure every order up to 16 against brute force and take the
        # smallest whose measured error is within the tolerance
        measured, truth = _measured_errors(radiance, planes if kept is None else kept, env, lum)
        if measured:
            within = [k for k, e in sorted(measured.items()) if e <= tol]
            n = within[0] if within else max(measured)
            prediction.update(
                chosen_order=n,
                chosen_by=(
                    f"measured (brute force of the map at {truth['width']}×{truth['height']}, "
                    "64×32 normals)"
                ),
                measured={str(k): v for k, v in sorted(measured.items())},
                truth=truth,
                met=bool(within),
            )
    return radiance[: n * n], n, prediction


def _measured_errors(radiance, planes, env, lum) -> tuple[dict[int, float], dict | None]:
    """Relative RMS irradiance error of every order 1..16 of ``radiance`` against a
    brute-force truth of the map (:mod:`shbake.core.reference`) and the truth's record.

    A lat-long map is measured on its energy-exact downsample to at most
    :data:`~shbake.core.selection.MEASURE_WIDTH` wide
    (:func:`~shbake.core.selection.measured_order_errors`); a cube map on its own texels
    when it has at most 2^18 a face set (else ``({}, None)``: the direct sums would be
    slow); ``planes`` ``None`` (nothing kept) gives ``({}, None)``.
    """
    if planes is None:
        return {}, None
    if env.layout != layouts.LATLONG and planes[0].size > 1 << 18:
        return {}, None  # the direct sums over a large cube map would be slow
    return measured_order_errors(radiance, planes, lum, layout=env.layout)


def _extract_lights(env: EnvMap, planes, radiance, n: int, s: BakeSettings, tol):
    """``--lights``: take compact sources out as disk lights (:mod:`shbake.core.lights`).

    Returns ``(residual radiance (n², C), order, (light records, extraction
    record), prediction or None)``.  With ``--order auto`` every order 1..9
    is tried and the model with the fewest stored numbers (``order² C + 7``
    per RGB light) whose predicted error is within the tolerance is kept.
    """
    from shbake.core.lights import (
        DEFAULT_THRESHOLD_FACTORS,
        choose_lights_orders,
        stored_numbers,
    )

    nch = len(env.channels)
    lum = _luminance_weights(env.chromaticities) if nch == 3 else None
    count = None if s.lights == "auto" else int(s.lights)
    factors = DEFAULT_THRESHOLD_FACTORS if s.light_threshold is None else (s.light_threshold,)
    bright = image = None
    if planes is None:  # read in blocks: a second pass collects the bright texels only
        if env.layout != layouts.LATLONG:
            raise UsageError(
                f"{env.path}: --lights on a cube map read in blocks is not supported yet; "
                "raise --memory-limit"
            )
        bright = _bright_texels_streamed(env, radiance, lum, min(factors))
    else:
        image = _lights_image(env, planes)

    def choose(orders):  # every order from one scan of the thresholds
        return choose_lights_orders(
            image, radiance, orders, layout=env.layout, luminance=lum, count=count,
            factors=factors, bright=bright,
        )  # fmt: skip

    nch = radiance.shape[1]
    prediction = None
    if s.auto_order:
        tried = choose(range(1, AUTO_MAX_ORDER + 1))
        numbers = {k: stored_numbers(k, nch, len(c.lights)) for k, c in tried.items()}
        within = [k for k, c in tried.items() if c.predicted_error <= tol]
        n = min(within, key=lambda k: (numbers[k], k)) if within else AUTO_MAX_ORDER
        prediction = {
            "measure": "relative RMS irradiance error on luminance (upper bound), lights included",
            "tolerance": tol,
            "luminance_weights": list(lum) if lum is not None else [1.0],
            "chosen_order": n,
            "predicted": {str(k): c.predicted_error for k, c in tried.items()},
            "predicted_without_lights": {
                str(k): c.predicted_error_without_lights for k, c in tried.items()
            },
            "lights": {str(k): len(c.lights) for k, c in tried.items()},
            "stored_numbers": {str(k): v for k, v in numbers.items()},
            "met": bool(tried[n].predicted_error <= tol),
        }
        choice = tried[n]
    else:
        choice = choose((n,))[n]
    record = {
        "mode": "auto" if count is None else "given",
        "threshold": choice.threshold,
        "threshold_factors": [float(f) for f in factors],
        "order": n,
        "predicted_error": choice.predicted_error,
        "predicted_error_without_lights": choice.predicted_error_without_lights,
        "stored_numbers": stored_numbers(n, nch, len(choice.lights)),
        "facts": [dict(f) for f in choice.facts],
        "definition": "E(n) = sum E_lm Y_lm(n) + sum_i radiance_i * integral over the cap "
        "(direction_i, angular_radius_i) of max(0, n.w) dw; radiance and irradiance hold the "
        "residual map (the map with the lights removed)",
    }
    residual = choice.residual_coeffs[: n * n]
    return residual, n, ([li.record() for li in choice.lights], record), prediction


def _bright_texels_streamed(env: EnvMap, radiance, lum, factor: float):
    """The bright texels (luminance above ``factor`` × the mean) of a map read in blocks,
    by a second pass over its rows (:func:`shbake.source.row_blocks`, one block in memory;
    :func:`shbake.core.lights.find_bright_texels_in_blocks`)."""
    from shbake.core.lights import find_bright_texels_in_blocks
    from shbake.source import row_blocks

    w = np.asarray(lum if lum is not None else (1.0,), dtype=np.float64)
    mean = float(radiance[0] @ w) * _Y00
    t = factor * mean if mean > 0 else 1.0
    with open_envmap(env.path, env.read, env.pixels, decode=False, hash_now=False) as again:
        again.stats = env.stats  # the finite range the first pass found (nonfinite="clamp")
        return find_bright_texels_in_blocks(
            row_blocks(again), (env.height, env.width), t, luminance=lum, moments=True
        )


def _colour_matrix(source_chroma, working_space: str) -> np.ndarray:
    import colour

    try:
        target = colour.RGB_COLOURSPACES[working_space]
    except KeyError:
        raise UsageError(
            f"unknown working space {working_space!r} (e.g. sRGB, ACEScg, ITU-R BT.2020)"
        ) from None
    if source_chroma is None:
        source = colour.RGB_COLOURSPACES["sRGB"]
    else:
        c = np.asarray(source_chroma, dtype=np.float64)
        source = colour.RGB_Colourspace("file", c[:6].reshape(3, 2), c[6:8])
    return np.asarray(
        colour.matrix_RGB_to_RGB(source, target, chromatic_adaptation_transform="Bradford")
    )


def _choose_mip_level(env: EnvMap, order: int, budget: float, min_height: int = 32):
    """The coarsest mip level of a tiled lat-long file within ``budget`` of the finer ones.

    Like :func:`shbake.core.selection.choose_latlong_level`, but on the
    levels the file already holds, so level 0 is never decoded when a
    coarser level passes: every level from the coarsest lat-long one (at
    least ``min_height`` high) down to level 1 is read and projected, the
    error of level ``k`` is estimated by its difference to level ``k + 1``,
    and the coarsest level whose estimate and every finer level's estimate
    are within budget is chosen.  The file's own downsampling filter is
    used as it is (it need not be energy exact).  Returns ``None`` when the
    file has one level or no coarser level passes.
    """
    path, read = env.path, env.read
    nlev = count_levels(path, env.header.part)
    if nlev < 2:
        return None
    levels = []
    for k in range(1, nlev):
        with open_image(path, level=k, layer=read.layer, part=read.part,
                        max_pixels=read.max_pixels) as r:  # fmt: skip
            ok = r.width == 2 * r.height and r.height >= min_height
        if not ok:
            break
        levels.append(k)
    if len(levels) < 2:
        return None
    found = {}
    for k in reversed(levels):
        lev = open_envmap(path, read, env.pixels, level=k, stream=False, hash_now=False)
        found[k] = (
            project_latlong(lev.planes, order),
            lev.planes,
            lev.stats,
            (lev.width, lev.height),
        )
    lum = _luminance_weights(env.chromaticities)
    estimates = {k: irradiance_difference(found[k][0], found[k + 1][0], lum) for k in levels[:-1]}
    best = 0
    for k in levels[:-1]:
        if estimates[k] > budget:
            break
        best = k
    if best == 0:
        return None
    radiance, planes, stats, (w, h) = found[best]
    info = {
        "mode": "auto",
        "source": "file mip level",
        "level": best,
        "width": w,
        "height": h,
        "budget": budget,
        "estimated_error": {str(k): v for k, v in sorted(estimates.items())},
    }
    return radiance, planes, stats, info


def _warm_tables(env: EnvMap, n: int, s: BakeSettings):
    """Build the lat-long projection's weight tables for ``n`` bands (and, with
    ``--lights``, the truncation bound's tail factor) on a helper thread while the map
    decodes: the decoder runs without the GIL, and an order-16 table is ~10–30 ms of
    numpy in a fresh process.  The tables are the cached ones the projection then
    reads (:func:`shbake.core.projection.latlong_row_weights`,
    :func:`~shbake.core.projection.latlong_column_weights`), so the result is the same;
    a failure here only means the projection builds them itself.  Returns the
    started thread (join it before projecting)."""
    import threading

    from shbake.core import projection

    w, h = env.width, env.height

    def build():
        try:
            projection.prepare_latlong(w, h, n)
            if s.lights != 0:
                from shbake.core.truncation import tail_power_factor

                tail_power_factor(n)
        except Exception:  # noqa: BLE001 - the projection will build (and report) it itself
            pass

    t = threading.Thread(target=build, name="shbake-tables", daemon=True)
    t.start()
    return t


def _project(env: EnvMap, s: BakeSettings, n: int, t0: float):
    """Project ``env`` at order ``n`` as ``s`` says.

    Returns ``(radiance, planes or None, resolution record or None, time the read ended,
    kept level or None)`` (:func:`_stream_project`);
    ``env.stats`` holds the scanned statistics afterwards.
    """
    lat = env.layout == layouts.LATLONG
    if s.resolution == "auto" and lat:
        budget = s.tolerance / 2 if s.auto_order else s.tolerance
        mip = _choose_mip_level(env, n, budget) if not s.read.level else None
        if mip is not None:  # a coarser level of the file itself meets the budget
            radiance, planes, env.stats, info = mip
            return radiance, planes, info, time.perf_counter(), None
    if env.streamed:  # --order auto keeps a small level of the map to measure against
        keep = MEASURE_WIDTH if s.auto_order and s.lights == 0 else None
        radiance, t_in, kept = _stream_project(env, n, keep)
        return radiance, None, None, t0 + t_in, kept
    warm = _warm_tables(env, n, s) if lat and s.resolution != "auto" else None
    planes = env.load().planes
    t_read = time.perf_counter()
    if warm is not None:
        warm.join()
    if s.resolution == "auto" and lat:
        choice = choose_latlong_level(
            planes, n, budget, luminance=_luminance_weights(env.chromaticities)
        )
        info = {
            "mode": "auto",
            "level": choice.level,
            "width": choice.sizes[choice.level][0],
            "height": choice.sizes[choice.level][1],
            "budget": budget,
            "estimated_error": {str(k): v for k, v in sorted(choice.estimates.items())},
        }
        return choice.radiance, choice.planes, info, t_read, None
    return project_image(planes, n, env.layout), planes, None, t_read, None


def project_file(path: str, settings=None, /, **options) -> ProjectResult:
    """Read an environment map and project it.

    Parameters
    ----------
    path : str
        An image file, or a pattern containing ``{face}`` for six face files
        (``px nx py ny pz nz``, OpenGL orientation, see :mod:`shbake.conventions`).
    settings : BakeSettings, int or "auto", optional
        The bake's settings (:class:`shbake.settings.BakeSettings`), or just
        its order; ``options`` (any option of :data:`shbake.settings.OPTIONS`,
        by name) are applied on top.  The options are:

    order : int or "auto"
        ``n``; bands ``0 .. n-1``.  ``"auto"``: the smallest order (1..9) whose
        predicted relative RMS irradiance error (an upper bound from the
        coefficients, :mod:`shbake.core.truncation`) is within ``tolerance``;
        the prediction is recorded in the ``prediction`` section.
    layout : str, optional
        One of :data:`shbake.core.layouts.LAYOUTS`; detected from the
        ``envmap`` attribute or the aspect ratio when omitted.
    layer, part, level, max_pixels
        How the file is read (:func:`shbake.source.open_envmap`).
    tolerance : float, optional
        Error budget of ``order="auto"`` and ``resolution="auto"`` (relative RMS
        irradiance error on luminance; default
        :data:`shbake.conventions.DEFAULT_TOLERANCE`).
        With both automatic, each gets half.
    resolution : {"full", "auto"}
        ``auto`` (lat-long maps read whole): project the coarsest level of an
        energy-exact 2×2 pyramid whose irradiance is within the budget of the
        full-resolution result (:func:`shbake.core.selection.choose_latlong_level`);
        recorded in the ``resolution`` section.  Other maps stay at full size.
    irradiance_only : bool
        Skip a top band that irradiance cannot see (``A_l = 0`` for odd
        ``l ≥ 3``): order 4 is projected as 3, 6 as 5.  ``radiance`` then holds
        only the bands projected.
    memory_limit : int, optional
        Bytes (default :data:`shbake.conventions.DEFAULT_MEMORY_LIMIT`, 1 GiB).  A map whose
        whole-image decode would take more than half of it is read and
        projected a block of rows at a time (blocks of about 1/16 of it), with
        the same result to rounding.
    nonfinite : {"error", "zero", "clamp"}
        What to do with NaN and ±Inf texels.
    negative : {"keep", "clamp"}
        Negative texels (real, lossy-compressed HDRIs hold some) are kept by
        default and counted; ``clamp`` sets them to zero.
    working_space : str, optional
        A colour-science RGB colourspace name; RGB coefficients are converted
        to it from the file's ``chromaticities`` (Rec.709/sRGB primaries when
        the file has none).  SH projection is linear, so converting the
        coefficients equals converting every pixel.
    window : str
        ``none`` (default), ``hann``, ``lanczos``, ``gauss`` (with
        ``window_width``) or ``auto`` / ``auto-KIND``
        (:func:`shbake.core.windows.resolve_window`): the per-band window ``h_l``
        multiplies the irradiance coefficients, ``E_lm = h_l A_l L_lm``, and is
        recorded in the ``window`` section; radiance stays the raw projection.
    window_width : float, optional
        The window parameter in bands.

    Returns
    -------
    ProjectResult
    """
    s = as_settings(settings, options)
    n = AUTO_MAX_ORDER if s.auto_order else s.order
    if s.irradiance_only and not s.auto_order:
        n = irradiance_order(n)  # never pay for a band with A_l = 0
    # an automatic order is chosen from a projection of bands beyond the candidates:
    # the more bands are known, the smaller the bounded tail (about N^-1.5 for a sun)
    # (lights: the bands beyond n sharpen the bound their choice is made by)
    n_proj = AUTO_PROJECT_ORDER if s.auto_order or s.lights != 0 else n
    t0 = time.perf_counter()
    with open_envmap(path, s.read, s.pixels, decode=False) as env:
        radiance, planes, res_info, t_read, kept = _project(env, s, n_proj, t0)
    stats = env.stats
    sha = env.sha256()
    prediction = lights = None
    tol = (s.tolerance / 2 if res_info else s.tolerance) if s.auto_order else None
    if s.lights != 0:
        radiance, n, lights, prediction = _extract_lights(env, planes, radiance, n, s, tol)
    elif s.auto_order:
        # the truth of the full map (or of the level kept while it streamed)
        measure = (planes is not None or kept is not None) and res_info is None
        radiance, n, prediction = _auto_order(radiance, planes, env, tol, measure, kept)
    if prediction is not None and not prediction["met"]:
        msg = (
            f"{path}: no order up to {n} meets --tolerance {100 * tol:.3g}% "
            f"({prediction['chosen_by']})"
        )
        if s.strict:
            raise ToleranceError(msg + "; nothing is written (--strict)")
        warnings.warn(msg + f"; order {n} is written", stacklevel=2)
    t_proj = time.perf_counter()
    mean = (
        float(np.mean(radiance[0])) * _Y00
        + sum(
            float(np.mean(li["radiance"])) * li["solid_angle"] / (4 * math.pi) for li in lights[0]
        )
        if lights
        else float(np.mean(radiance[0])) * _Y00
    )
    if (
        s.pixels.negative == "keep"
        and stats["negative_values"]
        and stats["min_value"] < -NEGATIVE_WARN_FRACTION * abs(mean)
    ):
        warnings.warn(
            f"{path}: kept {stats['negative_values']} negative values down to "
            f"{stats['min_value']:.4g} ({100 * stats['min_value'] / mean:.3g}% of the mean "
            "radiance; lossy compression or filtering; --negative clamp sets them to 0)",
            stacklevel=2,
        )
    if not np.all(np.isfinite(radiance)):
        raise NumericalError(f"{path}: the projection overflowed (values too large for float64)")
    chroma = env.chromaticities
    if s.working_space:
        if env.channels != ["R", "G", "B"]:
            raise UsageError(f"{path}: --working-space needs R,G,B channels")
        radiance = radiance @ _colour_matrix(chroma, s.working_space).T
    source = {
        "file": os.path.basename(path),
        "sha256": sha,
        "size_bytes": env.file_size,
        "width": env.width,
        "height": env.height,
        "layout": env.layout,
        "pixel_type": env.pixel_type,
        "chromaticities": list(chroma) if chroma else None,
    }
    win = {"kind": "none", "parameter": None, "factors": [1.0] * n}
    if s.window != "none":
        win = resolve_window(s.window, s.window_width, radiance)  # E_lm = h_l A_l L_lm
    cs = CoeffSet(
        order=n,
        radiance=radiance,
        irradiance=apply_window(win, radiance),  # E_lm = h_l A_l L_lm, or the closest ≥ 0 fit
        channels=env.channels,
        source=source,
        settings=s.record(env.layout),
        extra={
            "cosine_lobe": [float(v) for v in cosine_lobe_factors(n)],
            "window": win,
            "stats": stats,
        },
    )
    if prediction is not None:
        cs.extra["prediction"] = prediction
    if lights is not None:
        cs.extra["lights"], cs.extra["light_extraction"] = lights
    if res_info is not None:
        cs.extra["resolution"] = res_info
    timings = {"read": t_read - t0, "project": t_proj - t_read}
    h = env.height if env.layout != "faces" else 6 * env.height
    advice = {}
    if s.lights == 0 and s.window == "none" and planes is not None and len(env.channels) == 3:
        advice = _lights_advice(env, planes, radiance, cs)
    return ProjectResult(cs, env.width, h, env.layout, stats, timings, s, advice)


def _lights_image(env: EnvMap, planes):
    """The map as :mod:`shbake.core.lights` takes it: lat-long planes, or cube faces
    ``(6, s, s)`` per channel (a strip or cross is split into its faces)."""
    if env.layout in (layouts.LATLONG, "faces"):
        return planes
    return [layouts.split_cube(p, env.layout) for p in planes]


def _lights_advice(env: EnvMap, planes, radiance, cs: CoeffSet) -> dict:
    """The ringing report of ``cs`` (no lights, no window: ``report``, which
    :func:`shbake.outputs.project_outputs` reuses) and, when the SH irradiance rings,
    what ``--lights auto`` would predict (``lights``; a few ms)."""
    from shbake.core.lights import choose_lights
    from shbake.core.ringing import ringing_report

    report = ringing_report(cs.irradiance, cs.channels)
    if report["min"] >= 0:
        return {"report": report}
    choice = choose_lights(
        _lights_image(env, planes),
        radiance,
        cs.order,
        layout=env.layout,
        luminance=_luminance_weights(env.chromaticities),
    )
    return {
        "report": report,
        "lights": {
            "with": choice.predicted_error,
            "without": choice.predicted_error_without_lights,
            "count": len(choice.lights),
        },
    }
