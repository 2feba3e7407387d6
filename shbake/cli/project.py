"""``shbake project``: an environment map in, coeffs.json out."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import (
    given,
    half_option,
    map_size_option,
    preview_option,
    preview_width_option,
    quantity_option,
    quiet_option,
    settings_options,
)


@click.command("project")
@click.argument("input_path", metavar="INPUT")
@click.option(
    "-o", "--output", default="-", show_default=True, help="The coeffs.json to write; - is stdout."
)
@settings_options()
@click.option(
    "--irradiance-map",
    default=None,
    metavar="FILE",
    help="Also write this OpenEXR environment map of --quantity (see render-irradiance).",
)
@map_size_option(
    "Size of --irradiance-map: lat-long WxH or a cube strip of N² faces (cube:N); "
    "default 128x64 for a lat-long input, cube:32 for a cube input."
)
@click.option("--irradiance-size", default=None, hidden=True)  # earlier spelling of --map-size
@click.option("--irradiance-cube", type=click.IntRange(1, 1 << 13), default=None, hidden=True)
@quantity_option
@half_option
@preview_option
@preview_width_option
@click.option(
    "--verify",
    "verify_",
    is_flag=True,
    help="Measure the error against brute-force irradiance (64x32 normals); print a table "
    "and record it in the verify section.",
)
@quiet_option
def project(
    input_path,
    output,
    settings,
    irradiance_map,
    map_size,
    irradiance_size,
    irradiance_cube,
    quantity,
    half,
    preview,
    preview_width,
    verify_,
    quiet,
):
    """Project an HDR environment map onto real spherical harmonics.

    INPUT is a lat-long or cube-map image (EXR, HDR, ...), or a pattern with
    {face} for six face files (px nx py ny pz nz).  Writes coeffs.json with
    radiance L_lm and irradiance E_lm = A_l L_lm (Ramamoorthi & Hanrahan 2001)
    in the real, orthonormal, Condon-Shortley basis (D3DX), +y-up frame.
    """
    from shbake.cli.render import warn_ringing
    from shbake.errors import UsageError
    from shbake.io.coeffs import write_coeffs
    from shbake.outputs import check_project_outputs, project_outputs
    from shbake.pipeline import project_file

    map_size = (
        map_size or irradiance_size or (f"cube:{irradiance_cube}" if irradiance_cube else None)
    )
    # an option that would do nothing is an error, as --map-size without --irradiance-map is
    if given("quantity") and irradiance_map is None and preview is None:
        raise UsageError("--quantity needs --irradiance-map or --preview")
    if half and irradiance_map is None:
        raise UsageError("--half needs --irradiance-map")
    if given("preview_width") and preview is None:
        raise UsageError("--preview-width needs --preview")
    check_project_outputs(irradiance_map, map_size, preview)
    res = project_file(input_path, settings)
    extras = project_outputs(
        res,
        input_path,
        irradiance_map=irradiance_map,
        map_size=map_size,
        quantity=quantity,
        half=half,
        preview=preview,
        preview_width=preview_width,
        verify=verify_,
    )
    write_coeffs(res.coeffs, output)
    extras.write()
    # after the writes, so a failed run prints one line; --quiet silences the summary, never
    # a warning that the result is wrong (negative irradiance)
    warn_ringing(extras.report, input_path, extras.remedies)
    say(res.summary(input_path) + extras.summary(), quiet)
    if extras.verify is not None:
        from shbake.verify import format_table

        say(format_table(extras.verify), quiet)
