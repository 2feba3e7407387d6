"""Measured error of SH irradiance against the brute-force truth (``shbake verify``).

:func:`verify` compares the irradiance of a coefficient set with the exact
irradiance of the map it came from, ``E(n) = Σ_t L_t max(0, n·ω_t) dΩ_t``
over every texel (float64), at a lat-long grid of normals
(:func:`shbake.core.reference.normal_grid`, 64×32 by default):

* **coefficients**: the irradiance coefficients given (as written, with any
  window);
* **truncation floor**: ``E_lm = A_l L_lm`` from an exact re-projection of
  the same map at the same order without window — what ``project`` writes
  by default, and the best an order-n SH irradiance can do
  (:mod:`shbake.core.lobe`, the truncation floor).

Error figures, on luminance (Rec. 709 weights for R, G, B), normals weighted
by their solid angles (:func:`shbake.core.reference.irradiance_error`):
``relative_rms_error`` = RMS of ``|E_SH − E_true|`` / mean ``E_true``;
``relative_max_error`` = max ``|E_SH − E_true|`` / mean ``E_true``;
``per_normal_max_relative_error`` = max ``|E_SH − E_true| / E_true``.

The truth of a lat-long map whose width is a multiple of the normal grid's
width is computed by ring FFTs
(:func:`shbake.core.reference.brute_force_irradiance_latlong_rings`), other
cases by the direct blocked sum.

A map whose whole decode would take more than half of the memory limit
(``memory_limit``, 1 GiB by default; a streamed map,
:func:`shbake.source.open_envmap`), or whose whole-map truth would not fit
it (:data:`WHOLE_PATH_FACTOR` times the decode), is not decoded: it is read
a block of rows at a time (:func:`shbake.source.traverse`, the pipeline's
streamed traversal, pixel policy applied per block), and each
block goes both to the projector of the truncation floor
(:class:`~shbake.core.projection.LatLongProjector` /
:class:`~shbake.core.projection.CubeProjector`, as ``project`` streams) and
to the block-accumulating truth (:class:`~shbake.core.reference.LatLongRings`,
:class:`~shbake.core.reference.LatLongBruteForce`,
:class:`~shbake.core.reference.CubeBruteForce`), in one pass over the file.
The figures equal the whole-map path's to rounding; the memory is a few
blocks.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings
from collections.abc import Callable

import numpy as np

from shbake.conventions import REC709_LUMINANCE
from shbake.core import layouts
from shbake.core.lights import lights_irradiance, rotate_lights
from shbake.core.lobe import radiance_to_irradiance
from shbake.core.models import MODELS, model_irradiance, reconstruct_latlong
from shbake.core.reference import (
    CubeBruteForce,
    LatLongBruteForce,
    LatLongRings,
    _luminance,
    irradiance_error,
    map_irradiance,
    normal_grid,
    rings_apply,
)
from shbake.errors import InputError, UsageError
from shbake.io.coeffs import CoeffSet, read_rotation
from shbake.lights import read_lights
from shbake.settings import BakeSettings, PixelPolicy, ReadOptions
from shbake.source import EnvMap, open_envmap, traverse

__all__ = [
    "DEFAULT_NORMALS",
    "SourceMismatchWarning",
    "open_for",
    "attach",
    "verify",
    "format_table",
    "json_safe",
]

#: Normal grid (width, height) of :func:`verify`.
DEFAULT_NORMALS = (64, 32)

_METRICS = ("relative_rms_error", "relative_max_error", "per_normal_max_relative_error")

#: Peak memory of the whole-map truth in units of the map's decode: the decoded planes,
#: their stacked copy, the float64 map, its weighted copy and that copy's spectra (ring
#: FFT; the direct sum is alike) — measured 7.9× on an 8192×4096 float map.  A map whose
#: whole-map truth would not fit the memory limit is read in blocks, as a streamed map is.
WHOLE_PATH_FACTOR = 8


class SourceMismatchWarning(UserWarning):
    """The map verified is not the file the coefficients were projected from."""


def open_for(
    image,
    cs: CoeffSet,
    read: ReadOptions | None = None,
    pixels: PixelPolicy | None = None,
    *,
    decode: bool = True,
    **overrides,
) -> EnvMap:
    """The map to verify ``cs`` against, opened as ``project`` opened it.

    ``read`` and ``pixels`` default to what ``cs.settings`` records (layer,
    part, level, non-finite and negative policies), with ``overrides`` (read
    options by name, e.g. ``layer="diffuse"``, ``memory_limit="256M"``;
    ``None`` values are ignored) applied; the recorded layout (``--layout``,
    else the one projected) is used when the image has the recorded size or
    its shape fits it, else the layout is detected.  ``image`` may be an opened
    :class:`~shbake.source.EnvMap` already.  The map is decoded unless
    ``decode=False`` or it is streamed (``EnvMap.streamed``: its whole decode
    would take more than half of the memory limit), which :func:`verify` reads
    a block of rows at a time.
    """
    if isinstance(image, EnvMap):
        return image.load() if decode else image
    rec = BakeSettings.from_record(cs.settings, strict=False)
    given = {k: v for k, v in overrides.items() if v is not None}
    src = cs.source if isinstance(cs.source, dict) else {}
    recorded_layout = rec.read.layout or src.get("layout")  # given, else as projected
    size = (src.get("width"), src.get("height"))
    rec = rec.replace(**{"layout": None, **given})
    return open_envmap(
        str(image),
        read or rec.read,
        pixels or rec.pixels,
        layout_if_fits=recorded_layout,
        recorded_size=size if src.get("layout") == recorded_layout else None,
        decode=decode,
    )


def _check_source(cs: CoeffSet, env: EnvMap, where: str) -> bool | None:
    src = cs.source if isinstance(cs.source, dict) else {}
    want = src.get("sha256")
    sha = env.sha256() if want else None
    if want and sha:
        if want != sha:
            warnings.warn(
                f"{where}: the coefficients were projected from {src.get('file', 'another file')} "
                f"(sha256 {want[:12]}…), not from {os.path.basename(env.path)} "
                f"(sha256 {sha[:12]}…); the errors compare different maps",
                SourceMismatchWarning,
                stacklevel=3,
            )
            return False
        return True
    return None


def _unrotate(coeffs: np.ndarray, cs: CoeffSet) -> tuple[np.ndarray, bool]:
    r = read_rotation(cs)
    if r is None:
        return coeffs, False
    from shbake.core.rotation import rotate_coeffs

    # the file holds the environment rotated by R; R^T brings it back onto the map
    return rotate_coeffs(coeffs, r.T, allow_mirror=True), True


def _colour_matrix(cs: CoeffSet, img: EnvMap) -> np.ndarray | None:
    ws = cs.settings.get("working_space") if isinstance(cs.settings, dict) else None
    if not ws:
        return None
    from shbake.pipeline import _colour_matrix

    return _colour_matrix(img.chromaticities, ws)


def verify(
    image,
    cs: CoeffSet,
    normals: tuple[int, int] = DEFAULT_NORMALS,
    *,
    read: ReadOptions | None = None,
    pixels: PixelPolicy | None = None,
    where: str = "coeffs.json",
    model: str = "sh",
    progress: Callable[[str], None] | None = None,
    **overrides,
) -> dict:
    """Errors of ``cs``'s irradiance and of the order's truncation floor against the truth.

    Parameters
    ----------
    image : str or EnvMap
        The environment map (a path, a ``{face}`` pattern, or an opened map).
    cs : CoeffSet
        The coefficients (their ``irradiance``); a recorded rotation is undone
        and a recorded working space applied to the truth, so both sides
        describe the same environment.
    normals : (width, height)
        The lat-long normal grid.
    read, pixels, **overrides : optional
        How to read the map (:func:`open_for`): by default as ``project`` read
        it, from ``cs.settings``; ``layout=``, ``layer=``, ``part=`` override
        the recorded read options, ``memory_limit=`` (bytes or ``"512M"``)
        the budget that decides whether the map is read in blocks (see the
        module docstring; the figures are the same to rounding).
    where : str
        Name of the coefficients in warnings.
    model : str
        ``sh`` (the file's irradiance coefficients) or a few-number model of
        :data:`shbake.core.models.MODELS` fitted to its radiance: the
        ``coefficients`` row then measures that model (``model`` and
        ``stored_numbers`` are added to the result).
    progress : callable, optional
        Called with a short line as the work goes: each stage of a map read
        whole, and each block of rows of a map read in blocks
        (``rows 2048/8192 (25%)``).

    Returns
    -------
    dict
        ``coefficients`` and ``truncation_floor`` (each the three error
        figures plus ``min_irradiance``), ``mean_irradiance`` (luminance,
        normals weighted by solid angle), ``min_irradiance_true``, ``order``,
        ``normals``, ``method`` (``ring-fft`` or ``direct``), ``layout``,
        ``width``, ``height``, ``map``, ``sha256_match`` (``None`` when
        unknown), ``rotation_undone``, ``window`` and ``seconds`` (timings).
    """
    wn, hn = (int(v) for v in normals)
    if wn < 1 or hn < 1:
        raise UsageError(f"the normal grid must be positive, got {wn}×{hn}")
    t0 = time.perf_counter()
    img = open_for(image, cs, read, pixels, decode=False, **overrides)
    opened = img is not image  # a reader of ours, closed below
    try:
        if len(img.channels) != len(cs.channels):
            raise InputError(
                f"{img.path}: has channels {','.join(img.channels)}, the coefficients "
                f"{','.join(cs.channels)}"
            )
        n = int(cs.order)
        nrm, wts = normal_grid(wn, hn)
        if _in_blocks(img):  # read a block of rows at a time: projection and truth interleaved
            img = dataclasses.replace(img, streamed=True)
            t_open = time.perf_counter()
            radiance, truth, method, secs = _streamed(img, n, (wn, hn), nrm, progress)
            match = _check_source(cs, img, where)  # the file was hashed meanwhile
            width, height = img.width, img.height
            # seconds reading (the pixel policy included), projecting, summing the truth
            t_read = t_open + secs[0]
            t_proj = t_read + secs[1]
            t_truth = t_proj + secs[2]
        else:
            radiance, truth, method, match, (t_read, t_proj, t_truth), (width, height) = _whole(
                img, cs, n, (wn, hn), nrm, where, progress or _silent
            )
    finally:
        if opened:
            img.close()
    m = _colour_matrix(cs, img)
    if m is not None:
        radiance = radiance @ m.T
        truth = truth @ m.T
    # the truncation floor: an exact re-projection, E_lm = A_l L_lm, no window
    floor = radiance_to_irradiance(radiance)
    given, undone = _unrotate(np.asarray(cs.irradiance, dtype=np.float64), cs)
    lights = read_lights(cs, where)
    r = read_rotation(cs, where)
    if lights and r is not None:  # the lights were turned with the coefficients
        lights = rotate_lights(lights, r.T)
    lum = REC709_LUMINANCE if truth.shape[1] == 3 else None
    if truth.shape[1] not in (1, 3):
        lum = tuple([1.0 / truth.shape[1]] * truth.shape[1])

    def figures(coeffs, lights=(), fit=None):
        if fit is None:
            e = reconstruct_latlong(coeffs, wn, hn).reshape(-1, truth.shape[1])
        else:  # a few-number model, from the (unrotated) radiance
            e = model_irradiance(fit, coeffs, nrm, luminance=lum or (1.0,)).reshape(len(nrm), -1)
        if lights:
            e = e + lights_irradiance(lights, nrm, channels=truth.shape[1])
        out = irradiance_error(e, truth, wts, lum)
        out["min_irradiance"] = float(np.min(_luminance(e, lum)))
        return out

    t_lum = _luminance(truth, lum)
    extra = {"lights": len(lights)} if lights else {}
    if model != "sh":
        extra["model"] = model
        extra["stored_numbers"] = MODELS[model].stored(len(cs.channels), int(cs.order)) + (
            4 + len(cs.channels)
        ) * len(lights)
        given, _ = _unrotate(np.asarray(cs.radiance, dtype=np.float64), cs)
    from shbake.render import describe_window

    return {
        **extra,
        "map": os.path.basename(img.path) if img.path else None,
        "sha256_match": match,
        "layout": img.layout,
        "width": width,
        "height": height,
        "order": n,
        "normals": [wn, hn],
        "method": method,
        "luminance_weights": list(lum) if lum is not None else None,
        "mean_irradiance": float(np.sum(t_lum * wts) / np.sum(wts)),
        "min_irradiance_true": float(np.min(t_lum)),
        "rotation_undone": undone,
        "window": describe_window(cs.extra.get("window")),
        "coefficients": figures(given, lights, None if model == "sh" else model),
        "truncation_floor": figures(floor),
        "seconds": {
            "read": t_read - t0,
            "project": t_proj - t_read,
            "truth": t_truth - t_proj,
            "total": time.perf_counter() - t0,
        },
    }


def _in_blocks(env: EnvMap) -> bool:
    """Whether :func:`verify` reads ``env`` a block of rows at a time.

    A streamed map is; a map not decoded yet is when its whole-map truth
    (:data:`WHOLE_PATH_FACTOR` times its decode) would exceed the memory
    limit; a decoded map (or six face files) is not: it is in memory already.
    """
    if env.streamed:
        return True
    if env.planes is not None or env.layout == "faces":
        return False
    return env.header.whole_bytes * WHOLE_PATH_FACTOR > env.read.memory_limit


def _silent(_line: str) -> None:
    pass


def _whole(img: EnvMap, cs: CoeffSet, n: int, grid, nrm, where: str, progress=_silent):
    """The radiance and the truth of a map decoded whole.

    Returns ``(radiance, truth, method, sha256 match, (read, project, truth end
    times), (width, height))``; radiance and truth in the file's colours.
    """
    from shbake.pipeline import project_image

    wn, hn = grid
    progress("reading the map")
    img.load()
    planes, layout = img.planes, img.layout
    match = _check_source(cs, img, where)
    t_read = time.perf_counter()
    pix = np.stack(planes, axis=-1)
    try:
        if layout == "faces":
            from shbake.core.projection import project_cube

            radiance = project_cube(pix, n, "faces")
        else:
            radiance = project_image(planes, n, layout)
    except ValueError as e:
        raise InputError(f"{img.path}: {e}") from None
    t_proj = time.perf_counter()
    progress(f"brute-force truth at {wn}×{hn} normals")
    truth, method = map_irradiance(pix, layout, wn, hn)
    t_truth = time.perf_counter()
    size = (int(pix.shape[-2]), int(pix.shape[1])) if layout == "faces" else (img.width, img.height)
    return radiance, truth, method, match, (t_read, t_proj, t_truth), size


def _streamed(env: EnvMap, n: int, grid, nrm, progress=None):
    """The radiance and the truth of a streamed map, in one traversal of its rows.

    Each block (pixel policy applied) goes to the order-``n`` projector, as
    ``project`` streams (:func:`shbake.pipeline._stream_project`), and to the
    block-accumulating truth of :mod:`shbake.core.reference`.  Returns
    ``(radiance, truth, method, (read, project, truth seconds))``; ``progress``
    (optional) is told the rows done after each block.
    """
    from shbake.core.projection import CubeProjector, LatLongProjector
    from shbake.pipeline import _cube_rows

    wn, hn = grid
    w, h, c, layout = env.width, env.height, len(env.channels), env.layout
    if layout == layouts.LATLONG:
        proj = LatLongProjector(w, h, n)
        if rings_apply(w, wn):
            method, truth = "ring-fft", LatLongRings(w, h, wn, hn)
        else:
            method, truth = "direct", LatLongBruteForce(w, h, nrm)
    else:
        s = {"cube-strip": w, "cross-h": w // 4, "cross-v": w // 3}[layout]
        proj = CubeProjector(s, n, layout)
        method, truth = "direct", CubeBruteForce(s, layout, nrm)
    spent = {"project": 0.0, "truth": 0.0}
    total_rows = w if layout == "cube-strip" else h  # a strip's kernel gets a face's rows

    def done(start, blocks):
        if progress is not None:
            end = start + int(blocks[0][1][0].shape[0])
            progress(f"rows {end}/{total_rows} ({100 * end // total_rows}%)")

    def timed(key, fn, *args):
        t = time.perf_counter()
        fn(*args)
        spent[key] += time.perf_counter() - t

    def kernel(start, blocks):
        if layout == "cube-strip":  # the same rows of the six faces
            rows = [np.stack([p[ci] for _, p in blocks]) for ci in range(c)]
            timed("project", proj.add_rows, start, rows)
            timed("truth", truth.add_rows, start, rows)
        elif layout == layouts.LATLONG:
            timed("project", proj.add_rows, start, blocks[0][1])
            timed("truth", truth.add_rows, start, blocks[0][1])
        else:  # a cross: the block's rows routed to their faces
            timed("project", _cube_rows, proj, layout, s, start, blocks[0][1])
            timed("truth", _cube_rows, truth, layout, s, start, blocks[0][1])
        done(start, blocks)

    def restart():
        proj.reset(c)
        truth.reset(c)

    restart()
    t0 = time.perf_counter()
    try:
        traverse(env, kernel, restart=restart)
        radiance, e = proj.result(), truth.result()
    except ValueError as err:
        raise InputError(f"{env.path}: {err}") from None
    total = time.perf_counter() - t0
    secs = (total - spent["project"] - spent["truth"], spent["project"], spent["truth"])
    return radiance, e, method, secs


def attach(cs: CoeffSet, result: dict) -> None:
    """Record a :func:`verify` result in ``cs``'s ``verify`` section (no timings, so the
    file stays byte-identical for the same input)."""
    cs.extra["verify"] = json_safe(result, timings=False)


def json_safe(result: dict, *, timings: bool = True) -> dict:
    """A copy of a :func:`verify` result with ``inf`` as ``None`` (JSON has no inf).

    ``timings=False`` drops ``seconds`` (for the deterministic coeffs.json).
    """

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if timings or k != "seconds"}
        if isinstance(v, list):
            return [clean(x) for x in v]
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    return clean(result)


def _pct(v: float) -> str:
    if not math.isfinite(v):
        return "inf"
    p = 100.0 * v
    return f"{p:.0f}%" if abs(p) >= 100 else f"{p:.3g}%"


def format_table(result: dict, coeffs_name: str = "coefficients") -> str:
    """A small human table of a :func:`verify` result (several lines, no trailing newline)."""
    r = result
    lights = f" + {r['lights']} light{'s' if r['lights'] > 1 else ''}" if r.get("lights") else ""
    head = (
        f"verify {r['map']} ({r['width']}×{r['height']} {r['layout']}), order {r['order']}, "
        f"{r['normals'][0]}×{r['normals'][1]} normals, brute force {r['method']} "
        f"{r['seconds']['truth']:.2f} s; mean irradiance {r['mean_irradiance']:.5g}"
    )
    what = f"{r['model']} model" if r.get("model") else f"{coeffs_name}"
    win = "" if r.get("model") else f" (window {r['window']})"
    rows = [
        (f"{what}{lights}{win}", r["coefficients"]),
        (f"order-{r['order']} truncation floor", r["truncation_floor"]),
    ]
    w = max(len(name) for name, _ in rows)
    lines = [
        head,
        f"  {'':<{w}}  {'rel. RMS':>9}  {'max/mean':>9}  {'max/local':>9}  {'min E':>10}",
    ]
    for name, f in rows:
        lines.append(
            f"  {name:<{w}}  {_pct(f['relative_rms_error']):>9}  "
            f"{_pct(f['relative_max_error']):>9}  "
            f"{_pct(f['per_normal_max_relative_error']):>9}  {f['min_irradiance']:>10.4g}"
        )
    if r.get("rotation_undone"):
        lines.append("  (the recorded rotation was undone to compare with the map)")
    return "\n".join(lines)
