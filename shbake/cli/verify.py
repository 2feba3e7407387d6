"""``shbake verify``: measured error of coeffs.json against brute-force irradiance."""

from __future__ import annotations

import click

from shbake.cli.common import Progress, say
from shbake.cli.options import SettingType, model_option, setting_option
from shbake.settings import parse_fraction, parse_grid

VERIFY_HELP = """Measure the irradiance error of COEFFS.json against the map ENV it came from.

The truth is the brute-force irradiance E(n) = sum L max(0, n.w) dOmega over
every texel of ENV (float64), at a lat-long grid of normals (--normals,
default 64x32); for a lat-long map whose width is a multiple of the grid
width it is computed exactly by ring FFTs along the longitude.

Two rows are reported, on luminance (Rec.709 weights), normals weighted by
solid angle: the coefficients given (their irradiance, with any window),
and the order's truncation floor, E_lm = A_l L_lm from an exact
re-projection of ENV at the same order without window (what `project`
writes by default: the best an order-n SH irradiance can do).

\b
  rel. RMS    RMS of |E_SH - E_true| / mean E_true
  max/mean    max |E_SH - E_true| / mean E_true
  max/local   max |E_SH - E_true| / E_true at the same normal
  min E       minimum of E_SH over the normals (negative: ringing)

ENV is read as `project` read it (layer, part, layout, policies recorded in
the file); a sha256 that differs from the file's source is warned about.
--json OUT.json writes the figures (- is stdout).  With --max-error, the exit
code is 4 when the coefficients' relative RMS error exceeds it (0.01 or 1%).
"""


@click.command("verify", help=VERIFY_HELP)
@click.argument("env_path", metavar="ENV")
@click.argument("coeffs_path", metavar="COEFFS")
@click.option(
    "--normals",
    type=SettingType(parse_grid, "grid"),
    default="64x32",
    show_default=True,
    help="WxH lat-long grid of normals the brute-force truth is computed on.",
)
@click.option("--json", "json_path", default=None, help="Write the figures as JSON (- is stdout).")
@click.option(
    "--max-error",
    type=SettingType(parse_fraction, "fraction"),
    default=None,
    help="Fail (exit 4) above this relative RMS error (0.01 or 1%).",
)
@setting_option("layout", "Map layout (default: as recorded, else detected).")
@setting_option("layer", "EXR layer prefix (default: as recorded).")
@setting_option("part", "Part of a multi-part EXR, by index or name (default: as recorded).")
@setting_option("memory_limit")
@model_option
@click.option("-q", "--quiet", is_flag=True, help="No table.")
def verify(
    env_path, coeffs_path, normals, json_path, max_error, layout, layer, part, memory_limit,
    model, quiet,
):  # fmt: skip
    import json

    from shbake.errors import NumericalError
    from shbake.io.atomic import write_text_atomic
    from shbake.io.coeffs import read_coeffs
    from shbake.verify import format_table, json_safe
    from shbake.verify import verify as run_verify

    grid = normals
    limit = max_error
    cs = read_coeffs(coeffs_path)
    where = "stdin" if coeffs_path == "-" else coeffs_path
    # on a terminal one line, redrawn per stage and per block of rows; nothing off one
    show = None if quiet else Progress(env_path, redraw=lambda m: True, terminal_only=True)
    try:
        result = run_verify(
            env_path,
            cs,
            grid,
            where=where,
            model=model,
            layout=layout,
            layer=layer,
            part=part,
            memory_limit=memory_limit,
            progress=show,
        )
    finally:  # an error prints on a line of its own
        if show is not None:
            show.done()
    if json_path is not None:
        text = json.dumps(json_safe(result), indent=2, sort_keys=True, allow_nan=False) + "\n"
        write_text_atomic(json_path, text)
    table = format_table(result, "coefficients")
    if not quiet:
        if json_path == "-":
            say(table)
        else:
            click.echo(table)
    rms = result["coefficients"]["relative_rms_error"]
    if limit is not None and not rms <= limit:
        raise NumericalError(
            f"{where}: relative RMS irradiance error {100 * rms:.3g}% exceeds --max-error "
            f"{100 * limit:.3g}% (the order-{cs.order} floor is "
            f"{100 * result['truncation_floor']['relative_rms_error']:.3g}%)"
        )
