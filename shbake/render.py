"""Rendering coefficient sets to environment maps: irradiance, Lambertian radiance, radiance.

What ``shbake render-irradiance`` and ``shbake project --irradiance-map`` run,
and what pipelines call from Python:

* :func:`render_map` evaluates a :class:`~shbake.io.coeffs.CoeffSet` at every
  texel centre of a lat-long map or an OpenEXR cube strip (same frame and
  pixel convention as ``project``, :mod:`shbake.conventions`), separably
  (:mod:`shbake.core.models`);
* :func:`write_map` writes it as a float or half EXR with the ``envmap``,
  ``chromaticities`` and ``shbake:*`` header attributes;
* :func:`resolve_window` turns a window choice (``none``, ``hann``,
  ``lanczos``, ``gauss`` with a width, or ``auto``) into the per-band factors
  and the ``window`` record of coeffs.json;
* :func:`ringing_report` finds the minimum irradiance over the sphere.

Quantities (:data:`QUANTITIES`), never mixed silently:

``irradiance``
    ``E(n) = Σ h_l A_l L_lm Y_lm(n)``: irradiance on a surface of normal
    ``n`` (W/m² for radiance in W/m²/sr), ``h_l`` the window.
``lambertian``
    ``E(n)/π``: the radiance a white (albedo 1) Lambertian surface of normal
    ``n`` shows — the unit of the map itself.
``radiance``
    ``Σ h_l L_lm Y_lm(d)``: the SH-filtered (band-limited, windowed) radiance
    seen in direction ``d``.

The window multiplies the irradiance coefficients written to coeffs.json and
every rendered map (all three quantities); the ``radiance`` coefficients in
coeffs.json stay the raw projection.
"""

from __future__ import annotations

import math
import os

import numpy as np

from shbake.conventions import QUANTITIES, REC709_CHROMATICITIES, WINDOW_CHOICES
from shbake.core.layouts import assemble_cube, cube_face_directions, latlong_directions
from shbake.core.lights import lights_irradiance
from shbake.core.lobe import apply_band_factors
from shbake.core.models import (
    model_irradiance,
    reconstruct_cube,
    reconstruct_directions,
    reconstruct_latlong,
)
from shbake.core.ringing import (
    lattice_minimum,
    luminance_coeffs,
    remedies_text,
    ringing_report,
    window_costs,
)
from shbake.core.windows import (
    apply_window,
    factors_of_record,
    fibonacci_sphere,
    resolve_window,
)
from shbake.errors import NumericalError, OutputError, UsageError
from shbake.io.atomic import atomic_path
from shbake.io.coeffs import CoeffSet
from shbake.lights import read_lights
from shbake.settings import parse_grid

__all__ = [
    "QUANTITIES",
    "QUANTITY_HELP",
    "WINDOW_CHOICES",
    "DEFAULT_LATLONG_SIZE",
    "HALF_MAX",
    "REC709_CHROMATICITIES",
    "resolve_window",
    "window_of",
    "quantity_coeffs",
    "render_map",
    "write_map",
    "write_exr",
    "output_chromaticities",
    "luminance_coeffs",
    "ringing_report",
    "quantity_report",
    "model_irradiance_at",
    "remedies_for",
    "ringing_warning",
    "describe_window",
    "parse_size",
]


#: One line per quantity, for --help and the ``shbake:quantity_definition`` attribute.
QUANTITY_HELP = {
    "irradiance": "E = sum h_l A_l L_lm Y_lm: irradiance, W/m^2 for radiance in W/m^2/sr",
    "lambertian": "E/pi: the radiance a white Lambertian surface shows (the map's unit)",
    "radiance": "sum h_l L_lm Y_lm: the SH-filtered radiance (the map's unit)",
}

#: Lat-long size rendered when none is given (width, height).
DEFAULT_LATLONG_SIZE = (256, 128)

#: Largest finite half-float value.
HALF_MAX = 65504.0
#: Largest finite float32 value.
FLOAT_MAX = float(np.finfo(np.float32).max)


def window_of(cs: CoeffSet) -> np.ndarray:
    """The per-band window ``h_l`` recorded in ``cs`` (ones when none is recorded)."""
    return factors_of_record(cs.extra.get("window"), cs.order)


def describe_window(rec: dict | None) -> str:
    """Short text of a window record: ``none``, ``hann w=4.2``, ``auto hann w=4.2``."""
    if not rec or rec.get("kind", "none") == "none":
        return "none"
    if rec.get("kind") == "optimal":
        ch = rec.get("rms_change") or [0.0]
        return f"optimal (closest non-negative; moved {100 * max(ch):.3g}% RMS of the mean)"
    p = rec.get("parameter")
    text = f"{rec['kind']} w={p:.4g}" if p is not None else f"{rec['kind']} (no window needed)"
    return ("auto " + text) if rec.get("auto") else text


def _window_record(window, cs: CoeffSet) -> dict:
    """Normalise ``render_map``'s ``window`` argument into a window record."""
    if isinstance(window, dict):
        if "factors" in window:
            return window
        return resolve_window(window.get("kind"), window.get("parameter"), cs.radiance)
    if isinstance(window, str):
        return resolve_window(window, None, cs.radiance)
    if isinstance(window, tuple) and len(window) == 2 and isinstance(window[0], str):
        return resolve_window(window[0], window[1], cs.radiance)
    f = np.asarray(window, dtype=np.float64).reshape(-1)
    if f.shape != (cs.order,):
        raise UsageError(f"a window of {f.size} bands for order {cs.order}")
    return {"kind": "custom", "parameter": None, "factors": [float(v) for v in f], "auto": False}


# --------------------------------------------------------------------------- rendering


def quantity_coeffs(cs: CoeffSet, quantity: str = "irradiance", window=None) -> np.ndarray:
    """Coefficients ``(n², C)`` whose SH function is ``quantity``.

    ``window=None`` uses the file as it is: ``cs.irradiance`` (already
    windowed when written) and the recorded window on ``cs.radiance``.
    Any other ``window`` (a record, a :data:`WINDOW_CHOICES` name, a
    ``(kind, width)`` pair, or ``n`` per-band factors) re-derives everything
    from ``cs.radiance``: ``E_lm = h_l A_l L_lm``.
    """
    if quantity not in QUANTITIES:
        raise UsageError(f"unknown quantity {quantity!r} (one of {', '.join(QUANTITIES)})")
    if window is None:
        h = window_of(cs)
        irr = np.asarray(cs.irradiance, dtype=np.float64)
    else:
        rec = _window_record(window, cs)
        h = factors_of_record(rec, cs.order)
        irr = apply_window(rec, cs.radiance)
    if quantity == "irradiance":
        return irr
    if quantity == "lambertian":
        return irr / math.pi
    return apply_band_factors(cs.radiance, h)


def parse_size(text: str, what: str = "size") -> tuple[int, int]:
    """``"128x64"`` (or ``128×64``, ``128,64``) → ``(128, 64)``; UsageError otherwise."""
    try:
        return parse_grid(text)
    except ValueError:
        raise UsageError(f"{what} must be WIDTHxHEIGHT, e.g. 128x64, got {text!r}") from None


def _size(width, height, cube) -> tuple[str, int, int]:
    if cube is not None:
        if width is not None or height is not None:
            raise UsageError("give either a cube face size or a lat-long width/height, not both")
        if int(cube) < 1:
            raise UsageError(f"cube face size must be positive, got {cube}")
        return "cube", int(cube), int(cube)
    if width is None and height is None:
        width, height = DEFAULT_LATLONG_SIZE
    elif height is None:
        height = max(1, int(width) // 2)
    elif width is None:
        width = 2 * int(height)
    if int(width) < 1 or int(height) < 1:
        raise UsageError(f"map size must be positive, got {width}×{height}")
    return "latlong", int(width), int(height)


def render_map(
    cs: CoeffSet,
    *,
    quantity: str = "irradiance",
    width: int | None = None,
    height: int | None = None,
    cube: int | None = None,
    window=None,
    model: str = "sh",
) -> tuple[np.ndarray, str]:
    """Evaluate ``quantity`` of ``cs`` at every texel centre of an environment map.

    Parameters
    ----------
    cs : CoeffSet
    quantity : {"irradiance", "lambertian", "radiance"}
        See the module docstring.
    width, height : int, optional
        Lat-long size (default 256×128; one of them alone gives a 2:1 map).
    cube : int, optional
        Face size of an OpenEXR cube strip (``cube × 6·cube``, faces +X −X +Y
        −Y +Z −Z from the top) instead of a lat-long map.
    window : optional
        ``None`` renders the file as it is (its recorded window); anything
        else re-derives from the radiance (:func:`quantity_coeffs`).
    model : str
        ``sh`` (the file's SH) or a few-number model of
        :data:`shbake.core.models.MODELS` fitted to its radiance
        (irradiance and lambertian only); disk lights are added to every model.

    Returns
    -------
    pixels : ndarray, shape ``(H, W, C)``, float64
    envmap : {"latlong", "cube"}
        The OpenEXR ``envmap`` value of the layout.
    """
    kind, w, h = _size(width, height, cube)
    if model != "sh":
        if quantity == "radiance":
            raise UsageError(f"--model {model} is an irradiance model; render it as irradiance "
                             "or lambertian, not radiance")  # fmt: skip
        if kind == "cube":
            dirs = assemble_cube(cube_face_directions(w, "cube-strip"), "cube-strip")
        else:
            dirs = latlong_directions(w, h)
        pixels = model_irradiance_at(cs, model, dirs.reshape(-1, 3), lights=False)
        pixels = pixels.reshape(*dirs.shape[:2], -1) / (math.pi if quantity == "lambertian" else 1)
        envmap = "cube" if kind == "cube" else "latlong"
    else:
        c = quantity_coeffs(cs, quantity, window)
        if kind == "cube":
            pixels = assemble_cube(reconstruct_cube(c, w, "cube-strip"), "cube-strip")
            envmap = "cube"
        else:
            pixels, envmap = reconstruct_latlong(c, w, h), "latlong"
    lights = read_lights(cs)
    if lights:
        pixels = pixels + _lights_map(lights, quantity, kind, w, h, len(cs.channels))
    return pixels, envmap


def model_irradiance_at(cs: CoeffSet, model: str, normals, lights: bool = True) -> np.ndarray:
    """Irradiance ``(N, C)`` of ``cs`` under ``model`` at unit ``normals`` (+ its lights).

    ``sh`` is the file's own irradiance coefficients (with its window); the
    other models are fitted to its radiance (:func:`shbake.core.models.model_irradiance`,
    luminance weights of :func:`shbake.core.ringing.luminance_coeffs`).
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if model == "sh":
        e = reconstruct_directions(cs.irradiance, n)
    else:
        lum = luminance_coeffs(np.eye(len(cs.channels)), cs.channels)
        try:
            e = model_irradiance(model, cs.radiance, n, luminance=lum)
        except ValueError as err:
            raise UsageError(f"--model {model}: {err}") from None
    e = e.reshape(len(n), -1)
    if lights:
        ls = read_lights(cs)
        if ls:
            e = e + lights_irradiance(ls, n, channels=e.shape[1])
    return e


#: Sub-samples per texel side when disks are rasterised for ``radiance`` maps.
_COVERAGE_SAMPLES = 8


def _lights_map(lights, quantity: str, kind: str, w: int, h: int, nch: int) -> np.ndarray:
    """The lights' part of a rendered map ``(H, W, C)`` (:mod:`shbake.core.lights`).

    ``irradiance``: the exact cap integral at every texel centre (the normal);
    ``lambertian``: that over π; ``radiance``: each disk's radiance times the
    fraction of the texel it covers, from 8×8 sub-samples of the texel (lat-long;
    cube maps sample the texel centre).
    """
    if kind == "cube":
        dirs = assemble_cube(cube_face_directions(w, "cube-strip"), "cube-strip")
    else:
        dirs = latlong_directions(w, h)
    shape = dirs.shape[:2]
    if quantity != "radiance":
        e = lights_irradiance(lights, dirs.reshape(-1, 3), channels=nch).reshape(*shape, nch)
        return e / math.pi if quantity == "lambertian" else e
    out = np.zeros((*shape, nch))
    for li in lights:
        d = np.asarray(li.direction)
        cos_a = math.cos(li.angular_radius)
        if kind == "cube":
            cover = (dirs @ d >= cos_a).astype(np.float64)
        else:
            cover = _latlong_coverage(d, li.angular_radius, w, h)
        out += cover[..., None] * np.asarray(li.radiance)[None, None, :]
    return out


def _latlong_coverage(d: np.ndarray, alpha: float, w: int, h: int) -> np.ndarray:
    """Fraction of each lat-long texel inside the cap ``(d, alpha)``, by sub-samples."""
    k = _COVERAGE_SAMPLES
    out = np.zeros((h, w))
    lat_c = math.asin(max(-1.0, min(1.0, float(d[1]))))
    # rows that can touch the cap (a texel's half height of slack)
    rows = np.arange(h)
    lat_row = -math.pi * ((rows + 0.5) / h - 0.5)
    near = np.abs(lat_row - lat_c) <= alpha + math.pi / h
    cos_a = math.cos(alpha)
    t = (np.arange(k) + 0.5) / k
    for y in rows[near]:
        lat = -math.pi * ((y + t) / h - 0.5)  # (k,)
        lon = -2.0 * math.pi * ((np.arange(w)[:, None] + t[None, :]) / w - 0.5)  # (W, k)
        cl = np.cos(lat)
        dot = (
            d[0] * np.sin(lon)[:, None, :] * cl[None, :, None]
            + d[1] * np.sin(lat)[None, :, None]
            + d[2] * np.cos(lon)[:, None, :] * cl[None, :, None]
        )  # (W, k lat, k lon)
        out[y] = np.mean(dot >= cos_a, axis=(1, 2))
    return out


def output_chromaticities(cs: CoeffSet) -> tuple[float, ...]:
    """Chromaticities of the coefficients' RGB: the working space, the source's, or Rec. 709."""
    ws = cs.settings.get("working_space") if isinstance(cs.settings, dict) else None
    if ws:
        import colour

        space = colour.RGB_COLOURSPACES.get(ws)
        if space is not None:
            p = np.asarray(space.primaries, dtype=np.float64).reshape(-1)
            wp = np.asarray(space.whitepoint, dtype=np.float64).reshape(-1)
            return tuple(float(v) for v in (*p, *wp))
    ch = cs.source.get("chromaticities") if isinstance(cs.source, dict) else None
    if isinstance(ch, (list, tuple)) and len(ch) == 8:
        try:
            return tuple(float(v) for v in ch)
        except (TypeError, ValueError):
            pass
    return REC709_CHROMATICITIES


def write_exr(
    path: str,
    pixels: np.ndarray,
    *,
    channels: list[str],
    envmap: str,
    chromaticities: tuple[float, ...] | None = None,
    half: bool = False,
    attributes: dict[str, str] | None = None,
) -> None:
    """Write an ``(H, W, C)`` image as an EXR atomically, with string ``attributes``.

    Like :func:`shbake.io.images.write_image` (ZIP compression, ``envmap``,
    ``chromaticities``) plus custom string attributes (``shbake:quantity`` …).
    Raises :class:`NumericalError` before writing anything if the image would
    overflow its pixel type (half: 65504, float: 3.4e38) — never an EXR of Inf —
    and :class:`OutputError` if the file cannot be written.
    """
    import OpenEXR

    from shbake.io.images import _captured_fds

    a = np.asarray(pixels)
    if a.ndim == 2:
        a = a[:, :, None]
    if len(channels) != a.shape[2]:
        raise ValueError(f"{len(channels)} channel names for {a.shape[2]} channels")
    check_pixel_range(path, a, half)
    dtype = np.float16 if half else np.float32
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "envmap": OpenEXR.ENVMAP_CUBE if envmap == "cube" else OpenEXR.ENVMAP_LATLONG,
    }
    if chromaticities is not None:
        header["chromaticities"] = tuple(float(v) for v in chromaticities)
    for k, v in (attributes or {}).items():
        header[str(k)] = str(v)
    chans = {n: np.ascontiguousarray(a[:, :, i].astype(dtype)) for i, n in enumerate(channels)}
    try:
        with atomic_path(path) as tmp:
            with _captured_fds() as captured:
                try:
                    OpenEXR.File(header, chans).write(tmp)
                except Exception as e:  # noqa: BLE001 - the bindings raise plain RuntimeError
                    msg = " ".join((str(e) + " " + captured()).split())[:200]
                    raise OutputError(f"{path}: cannot write ({msg})") from None
    except OutputError:
        raise
    except OSError as e:
        raise OutputError(f"{path}: cannot write ({e.strerror or e})") from None


def check_pixel_range(path: str, pixels, half: bool = False) -> None:
    """Raise :class:`NumericalError` unless ``pixels`` are finite and fit the EXR pixel type
    (half: 65504, float: 3.4e38): what :func:`write_exr` checks, callable before any output
    of a command is written.  The advice names a pixel type that holds the values, if any."""
    a = np.asarray(pixels)
    if not np.all(np.isfinite(a)):
        raise NumericalError(f"{path}: the rendered map holds non-finite values")
    peak = float(np.max(np.abs(a))) if a.size else 0.0
    if peak > FLOAT_MAX:  # beyond half's range too: "drop --half" would not help
        raise NumericalError(
            f"{path}: values up to {peak:.6g} exceed the float range ({FLOAT_MAX:.6g}); "
            "the map cannot be written as EXR (scale the input down)"
        )
    if half and peak > HALF_MAX:
        raise NumericalError(
            f"{path}: values up to {peak:.6g} exceed the half-float range ({HALF_MAX:g}); "
            "write float (drop --half): it holds them"
        )


def map_attributes(
    cs: CoeffSet, quantity: str, window_rec: dict | None, model: str = "sh"
) -> dict[str, str]:
    """The ``shbake:*`` string attributes written in every rendered EXR."""
    from shbake.conventions import frame_name

    frame = frame_name(cs.conventions)
    attrs = {
        "shbake:quantity": quantity,
        "shbake:quantity_definition": QUANTITY_HELP[quantity],
        "shbake:order": str(int(cs.order)),
        "shbake:window": describe_window(window_rec),
        "shbake:frame": "shbake-y-up (shbake.conventions), cell-centred texels"
        if frame == "shbake"
        else f"{frame} (shbake.core.frames), cell-centred texels",
    }
    lights = read_lights(cs)
    if model != "sh" or lights:
        from shbake.core.models import MODELS

        stored = MODELS[model].stored(len(cs.channels), int(cs.order))
        attrs["shbake:model"] = model
        attrs["shbake:lights"] = str(len(lights))
        attrs["shbake:stored_numbers"] = str(stored + (4 + len(cs.channels)) * len(lights))
    sha = cs.source.get("sha256") if isinstance(cs.source, dict) else None
    if sha:
        attrs["shbake:source_sha256"] = str(sha)
    src = cs.source.get("file") if isinstance(cs.source, dict) else None
    if src:
        attrs["shbake:source"] = str(src)
    return attrs


def write_map(
    path: str,
    cs: CoeffSet,
    *,
    quantity: str = "irradiance",
    width: int | None = None,
    height: int | None = None,
    cube: int | None = None,
    half: bool = False,
    window=None,
    pixels: np.ndarray | None = None,
    model: str = "sh",
) -> tuple[np.ndarray, str]:
    """Render (:func:`render_map`) and write an EXR environment map atomically.

    The file has ``envmap`` (``latlong`` or ``cube``), ``chromaticities``
    (:func:`output_chromaticities`) and the string attributes
    ``shbake:quantity`` (one of :data:`QUANTITIES`),
    ``shbake:quantity_definition``, ``shbake:order``, ``shbake:window``,
    ``shbake:frame`` and, when known, ``shbake:source`` and
    ``shbake:source_sha256``; with a few-number ``model`` or disk lights also
    ``shbake:model``, ``shbake:lights`` and ``shbake:stored_numbers``.  Pixels
    are float32 (``half=True``: float16) casts of the float64 rendering.
    ``pixels`` may pass an already rendered map (as :func:`render_map`
    returned it for the same arguments).

    Returns what :func:`render_map` returns.
    """
    if not str(path).lower().endswith(".exr"):
        raise UsageError(f"{path}: rendered maps are written as OpenEXR; name the file .exr")
    if pixels is None:
        pixels, envmap = render_map(
            cs, quantity=quantity, width=width, height=height, cube=cube, window=window,
            model=model,
        )  # fmt: skip
    else:
        envmap = "cube" if cube is not None else "latlong"
    rec = cs.extra.get("window") if window is None else _window_record(window, cs)
    write_exr(
        path,
        pixels,
        channels=list(cs.channels),
        envmap=envmap,
        chromaticities=output_chromaticities(cs),
        half=half,
        attributes=map_attributes(cs, quantity, rec if isinstance(rec, dict) else None, model),
    )
    return pixels, envmap


# --------------------------------------------------------------------------- ringing


def ringing_warning(report: dict, what: str = "", remedies: str | None = None) -> str | None:
    """The one-line warning text for a negative minimum, else ``None``.

    ``remedies`` (:func:`shbake.core.ringing.remedies_text`): what removes the
    ringing and what it costs, measured on these coefficients; without it the
    warning names no remedy (advice is measured, never canned).
    """
    if report["min"] >= 0:
        return None
    x, y, z = (round(v, 3) + 0.0 for v in report["direction"])  # no "-0.000"
    mean = report["mean"]
    rel = f" ({100.0 * report['min'] / mean:.3g}% of the mean)" if mean > 0 else ""
    where = f"{what}: " if what else ""
    model = report.get("model", "sh")
    what_rings = "SH" if model == "sh" else f"{model} model's"
    if model != "sh" and remedies is None:
        remedies = "--model hazel is non-negative by construction"
    return (
        f"{where}the {what_rings} {report.get('quantity', 'irradiance')} is negative (ringing): "
        f"luminance minimum "
        f"{report['min']:.4g}{rel} at direction (x, y, z) = ({x:.3f}, {y:.3f}, {z:.3f}), "
        f"latitude {report['latitude_deg']:.1f}°, longitude {report['longitude_deg']:.1f}°"
        + (f"; {remedies}" if remedies else "")  # a remedy only with its measured cost
    )


def quantity_report(cs: CoeffSet, quantity: str = "irradiance", window=None, model="sh") -> dict:
    """:func:`ringing_report` of the quantity a rendered map of ``cs`` holds (lights included
    for irradiance and lambertian; the SH part for radiance, where disks only add).

    A few-number ``model``'s minimum is searched from a lattice (:func:`lattice_minimum`).
    """
    if model != "sh":
        scale = math.pi if quantity == "lambertian" else 1.0
        w = luminance_coeffs(np.eye(len(cs.channels)), cs.channels)

        def f(p):
            return model_irradiance_at(cs, model, p) @ w / scale

        value, d = lattice_minimum(f, np.array([0.0, -1.0, 0.0]))
        grid = fibonacci_sphere(4096)
        return {
            "quantity": quantity,
            "model": model,
            "min": value,
            "mean": float(np.mean(f(grid))),
            "direction": [float(v) for v in d],
            "latitude_deg": math.degrees(math.asin(max(-1.0, min(1.0, float(d[1]))))),
            "longitude_deg": math.degrees(math.atan2(float(d[0]), float(d[2]))),
        }
    lights = read_lights(cs) if quantity != "radiance" else ()
    if quantity == "lambertian":
        lights = tuple(
            type(li)(li.direction, li.angular_radius, tuple(v / math.pi for v in li.radiance))
            for li in lights
        )
    return ringing_report(quantity_coeffs(cs, quantity, window), cs.channels, lights, quantity)


def remedies_for(cs: CoeffSet, report: dict, lights_advice: dict | None = None) -> str | None:
    """The measured remedies of a ringing report on ``cs`` (``None`` when it does not ring).

    Computed for a plain projection (no window recorded, no lights): the exact
    RMS cost of ``--window optimal`` and ``--window auto``
    (:func:`shbake.core.ringing.window_costs`) and, when the map was at hand,
    ``--lights auto``'s predicted error (``lights_advice``).
    """
    if report["min"] >= 0 or report.get("quantity", "irradiance") == "radiance":
        return None
    rec = cs.extra.get("window")
    if (isinstance(rec, dict) and rec.get("kind", "none") != "none") or read_lights(cs):
        return None
    costs = window_costs(cs.radiance, cs.channels, cs.irradiance)
    return remedies_text(costs, lights_advice) or None


def ringing_record(report: dict) -> dict:
    """The ``ringing`` section of coeffs.json, from a :func:`ringing_report` of the file's
    irradiance (lights included): ``quantity``, ``rings`` (the luminance minimum is
    negative), ``minimum``, ``mean`` and the world-frame ``direction`` of the minimum.

    Written by ``project`` and ``batch`` beside the coefficients, turned with them by
    :func:`shbake.rotate.rotate_set` (the minimum of ``E(R^T d)`` is at ``R d``), and read by
    ``render-irradiance`` (:func:`ringing_recorded`) so that a pipe warns once.
    """
    return {
        "quantity": report.get("quantity", "irradiance"),
        "rings": bool(report["min"] < 0),
        "minimum": float(report["min"]),
        "mean": float(report["mean"]),
        "direction": [float(v) for v in report["direction"]],
    }


def ringing_from_record(cs: CoeffSet) -> dict | None:
    """The :func:`ringing_report` the file's ``ringing`` section records (latitude and
    longitude derived from its direction, as the report does), or ``None`` when the file
    has no complete section (an older file: search again)."""
    rec = cs.extra.get("ringing")
    try:
        d = [float(v) for v in rec["direction"]]
        value, mean = float(rec["minimum"]), float(rec["mean"])
        quantity = str(rec.get("quantity", "irradiance"))
    except (KeyError, TypeError, ValueError):
        return None
    if len(d) != 3:
        return None
    return {
        "quantity": quantity,
        "min": value,
        "mean": mean,
        "direction": d,
        "latitude_deg": math.degrees(math.asin(max(-1.0, min(1.0, d[1])))),
        "longitude_deg": math.degrees(math.atan2(d[0], d[2])),
    }


#: Two minima of the same function found by the certified search agree far below this
#: (relative to the larger of the mean and the minimum); a rotation or a different
#: window moves the minimum by far more, unless it leaves the function as it was.
RINGING_SAME = 1e-9


def ringing_recorded(cs: CoeffSet, report: dict) -> bool:
    """Whether ``report`` is the ringing the file's ``ringing`` section already records
    (the same quantity and the same negative minimum to :data:`RINGING_SAME`): the
    command that baked the file has warned of it, so a pipe need not warn twice."""
    rec = cs.extra.get("ringing")
    if not isinstance(rec, dict) or not rec.get("rings") or report["min"] >= 0:
        return False
    if rec.get("quantity", "irradiance") != report.get("quantity", "irradiance"):
        return False
    try:
        recorded = float(rec["minimum"])
    except (KeyError, TypeError, ValueError):
        return False
    scale = max(abs(float(report["mean"])), abs(float(report["min"])))
    return abs(recorded - float(report["min"])) <= RINGING_SAME * scale


def ringing_repeat(report: dict) -> str:
    """The note for a ringing :func:`ringing_recorded` already records (the warning, with
    its remedies, was printed by the command that baked the file)."""
    x, y, z = (round(v, 3) + 0.0 for v in report["direction"])
    return (
        f"the {report.get('quantity', 'irradiance')} rings as recorded in the file's ringing "
        f"section (minimum {report['min']:.4g} at ({x:.3f}, {y:.3f}, {z:.3f})); its warning "
        "and remedies were given when it was baked"
    )


def ringing_summary(report: dict) -> str:
    """Short text for a summary line: ``min E 0.123 (4.5% of mean)``."""
    mean = report["mean"]
    rel = f" ({100.0 * report['min'] / mean:.3g}% of the mean)" if mean > 0 else ""
    return f"min {report.get('quantity', 'irradiance')} {report['min']:.4g}{rel}"


def preview_path_ok(path: str) -> None:
    """Raise UsageError unless ``path`` names an 8-bit preview image (.png, .jpg)."""
    if os.path.splitext(str(path))[1].lower() not in (".png", ".jpg", ".jpeg"):
        raise UsageError(f"{path}: a preview is an 8-bit sRGB image; name it .png (or .jpg)")
