"""``shbake render-irradiance``: coeffs.json in, irradiance (or radiance) EXR out."""

from __future__ import annotations

import warnings

import click

from shbake.cli.common import say
from shbake.cli.options import (
    WINDOW_CHOICES,
    given,
    half_option,
    map_size_option,
    model_option,
    preview_option,
    preview_width_option,
    quantity_option,
    quiet_option,
    setting_option,
)
from shbake.settings import WINDOW_HELP

RENDER_HELP = """Render the irradiance of COEFFS.json (- is stdin) as an environment map.

Writes a float EXR (--half: half) in the frame and pixel convention of
`project` (+y up; lat-long cell-centred, image centre = +z; or with
--map-size cube:N an OpenEXR cube strip N x 6N, faces +X -X +Y -Y +Z -Z from
the top), with the envmap and chromaticities attributes and shbake:quantity.
Default size 256x128 lat-long (--map-size WxH).

\b
Quantities (--quantity):
  irradiance   E(n) = sum h_l A_l L_lm Y_lm(n), W/m^2 for radiance in W/m^2/sr
  lambertian   E/pi: the radiance a white (albedo 1) Lambertian surface shows
  radiance     sum h_l L_lm Y_lm(d): the SH-filtered radiance

The window recorded in the file is applied (it is already in its irradiance
coefficients); --window overrides it, re-deriving from the radiance.  The
minimum irradiance over the sphere (luminance, Rec.709 weights) is reported
and a warning names its direction when it is negative (ringing).

--preview P.png writes an 8-bit sRGB picture: lat-long panels of
--preview-width x width/2 (default 512 x 256), the rendered quantity and, with
--preview-source ENV, the source map beside it, each labelled; one exposure
for all panels, from the first one's solid-angle-weighted median luminance
(mid-grey 0.18; irradiance shown as E/pi beside a source), said in the
caption; negative values in magenta, with a legend; sRGB-encoded
(shbake.preview).
"""


class RingingWarning(UserWarning):
    """The SH irradiance is negative somewhere on the sphere."""


def warn_ringing(report: dict, where: str, remedies: str | None = None) -> None:
    from shbake.render import ringing_warning

    text = ringing_warning(report, where, remedies)
    if text:
        warnings.warn(text, RingingWarning, stacklevel=2)


def _map_size(text: str):
    from shbake.settings import parse_map_size

    try:
        size = parse_map_size(text)
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="'--map-size'") from None
    return size.width, size.height, size.cube


@click.command("render-irradiance", help=RENDER_HELP)
@click.argument("coeffs_path", metavar="COEFFS")
@click.option("-o", "--output", default=None, help="The OpenEXR map to write (.exr).")
@map_size_option("Lat-long WxH (default 256x128) or an OpenEXR cube strip of N² faces (cube:N).")
@click.option("--width", type=click.IntRange(1, 1 << 15), default=None, hidden=True)
@click.option("--height", type=click.IntRange(1, 1 << 15), default=None, hidden=True)
@click.option("--cube", type=click.IntRange(1, 1 << 13), default=None, hidden=True)
@quantity_option
@half_option
@preview_option
@click.option(
    "--preview-source",
    default=None,
    help="Environment map shown beside the rendering in the preview.",
)
@preview_width_option
@click.option(
    "--window",
    type=click.Choice(WINDOW_CHOICES),
    default=None,
    help=WINDOW_HELP + " Default: the window recorded in the file; another one is re-derived "
    "from the radiance.",
)
@setting_option("window_width")
@model_option
@quiet_option
def render_irradiance(
    coeffs_path,
    output,
    map_size,
    width,
    height,
    cube,
    quantity,
    half,
    preview,
    preview_source,
    preview_width,
    window,
    window_width,
    model,
    quiet,
):
    import dataclasses

    from shbake import preview as pv
    from shbake.errors import UsageError
    from shbake.io.coeffs import read_coeffs
    from shbake.outputs import preview_panels
    from shbake.render import (
        describe_window,
        output_chromaticities,
        preview_path_ok,
        quantity_report,
        remedies_for,
        render_map,
        resolve_window,
        ringing_recorded,
        ringing_repeat,
        ringing_summary,
        write_map,
    )

    if output is None and preview is None:
        raise UsageError("give -o OUT.exr and/or --preview OUT.png")
    if output is not None and not output.lower().endswith(".exr"):
        raise UsageError(f"{output}: rendered maps are written as OpenEXR; name the file .exr")
    if preview is not None:
        preview_path_ok(preview)
    if preview_source is not None and preview is None:
        raise UsageError("--preview-source needs --preview")
    # an option that would do nothing is an error, as --preview-source without --preview is
    if given("preview_width") and preview is None:
        raise UsageError("--preview-width needs --preview")
    if half and output is None:
        raise UsageError("--half needs -o OUT.exr")
    if output is None and (map_size, width, height, cube) != (None,) * 4:
        what = "--map-size" if map_size is not None else "--width/--height/--cube"
        raise UsageError(f"{what} needs -o OUT.exr (the preview's size is --preview-width)")
    if map_size is not None:
        if width is not None or height is not None or cube is not None:
            raise UsageError("give --map-size alone (not with --width/--height/--cube)")
        width, height, cube = _map_size(map_size)
    if cube is not None and (width is not None or height is not None):
        raise UsageError("give either --cube or --width/--height, not both")
    if window_width is not None and window is None:
        raise UsageError("--window-width needs --window")
    cs = read_coeffs(coeffs_path)
    where = "stdin" if coeffs_path == "-" else coeffs_path
    win = None
    if window is not None:
        win = resolve_window(window, window_width, cs.radiance)
    source = src_chroma = None
    if preview is not None and preview_source is not None:
        from shbake.outputs import source_panel
        from shbake.settings import BakeSettings

        rec = BakeSettings.from_record(cs.settings, f"{where}", strict=False)
        read = dataclasses.replace(rec.read, layout=None)
        w, h = preview_width, max(1, preview_width // 2)
        source, src_chroma = source_panel(
            preview_source, read, rec.pixels, w, h, layout_if_fits=rec.read.layout
        )
    report = quantity_report(cs, quantity, win, model)
    pixels = envmap = None
    if output is not None:
        pixels, envmap = render_map(
            cs, quantity=quantity, width=width, height=height, cube=cube, window=win, model=model
        )
    panels = preview_panels(cs, quantity, preview_width, win, source, model) if preview else None
    if output is not None:
        write_map(
            output,
            cs,
            quantity=quantity,
            width=width,
            height=height,
            cube=cube,
            half=half,
            window=win,
            pixels=pixels,
            model=model,
        )
    if preview is not None:
        chroma = [output_chromaticities(cs)]
        labels = [pv.panel_label(cs, quantity, model, window=win)]
        quantities = [quantity]
        if source is not None:
            chroma.insert(0, src_chroma)
            labels.insert(0, "source")
            quantities.insert(0, "radiance")
        pv.write_preview(
            preview, panels, chromaticities=chroma, labels=labels, quantities=quantities
        )
    # after the writes, so a failed run prints one line; --quiet silences the summary, never
    # a warning that the result is wrong (negative irradiance)
    plain = win is None and model == "sh"
    if ringing_recorded(cs, report):  # a pipe from project: it warned of this minimum
        say(f"{where}: {ringing_repeat(report)}", quiet)
    else:
        warn_ringing(report, where, remedies_for(cs, report) if plain else None)
    rec = win if win is not None else cs.extra.get("window")
    if output is not None:
        h, w = pixels.shape[:2]
        what = f"{output}: {w}×{h} {envmap} {quantity} ({'half' if half else 'float'})"
    else:
        what = f"{preview}: preview of {quantity}"
    say(
        f"{what}, order {cs.order}, "
        + (f"model {model}" if model != "sh" else f"window {describe_window(rec)}")
        + f"; {ringing_summary(report)}",
        quiet,
    )
