"""``shbake rotate``: turn the environment of a coeffs.json (radiance and irradiance)."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import SettingType, frame_option, quiet_option
from shbake.settings import parse_angle

ROTATE_HELP = """Rotate the environment of COEFFS.json (- is stdin).

The rotation R is ACTIVE: the rotated environment's radiance in direction d
is the old radiance in direction R^T d (a light at d moves to R d).
Radiance and irradiance coefficients rotate together. World frame: +y up.

Give exactly one of:

\b
  --yaw DEG                 about +y; positive turns counter-clockwise seen
                            from above (right-hand rule)
  --euler ORDER A1 A2 A3    degrees; intrinsic by default (R = R1 R2 R3 about
                            the moving axes), --extrinsic for fixed axes
                            (R = R3 R2 R1)
  --quaternion w,x,y,z      normalised; (cos t/2, sin t/2 * axis)
  --axis-angle x,y,z DEG    right-hand rule about the axis
  --matrix r00,...,r22      row-major 3x3; projected to the nearest rotation
                            (with a warning beyond 1e-6)
  --to-frame NAME           express the environment in a client's frame
                            (shbake.core.frames); mirror presets are applied
                            exactly without --allow-mirror

A reflection (det -1) is refused unless --allow-mirror. The total rotation,
composed with any rotation already recorded in the file (new = R @ old), is
written to the "rotation" section.
"""


_ANGLE = SettingType(parse_angle, "angle")


def _run(coeffs_path, output, r, yaw_rad, desc, mirror_ok, quiet, frame=None):
    from shbake.io.coeffs import read_coeffs, write_coeffs
    from shbake.rotate import rotate_set, rotation_summary, to_frame

    cs = read_coeffs(coeffs_path)
    where = "stdin" if coeffs_path == "-" else coeffs_path
    if frame is not None:  # relative to the frame the file is already in
        out, r = to_frame(cs, frame, where)
    else:
        out = rotate_set(cs, r, yaw=yaw_rad, allow_mirror=mirror_ok, where=where)
    write_coeffs(out, output)
    say(f"{rotation_summary(cs, out, r, desc)}; written to {'stdout' if output == '-' else output}",
        quiet)  # fmt: skip


@click.command("rotate", help=ROTATE_HELP)
@click.argument("coeffs_path", metavar="COEFFS.json")
@click.option(
    "-o", "--output", default="-", show_default=True, help="The coeffs.json to write; - is stdout."
)
@click.option(
    "--yaw",
    type=_ANGLE,
    default=None,
    metavar="ANGLE",
    help="Angle about +y (CCW from above): degrees, or 90deg, 90°, 1.5708rad.",
)
@click.option(
    "--euler",
    type=(str, _ANGLE, _ANGLE, _ANGLE),
    default=None,
    metavar="ORDER A1 A2 A3",
    help="Axis order (e.g. ZYZ, XYZ) and three angles (degrees, or with deg, °, rad).",
)
@click.option("--extrinsic", is_flag=True, help="--euler about fixed axes (default: intrinsic).")
@click.option("--quaternion", default=None, metavar="W,X,Y,Z", help="Unit quaternion w,x,y,z.")
@click.option(
    "--axis-angle",
    type=(str, _ANGLE),
    default=None,
    metavar="X,Y,Z ANGLE",
    help="Axis and angle (degrees, or with deg, °, rad; right-hand rule).",
)
@click.option("--matrix", default=None, metavar="R00,...,R22", help="Row-major 3x3 matrix.")
@frame_option(
    "--to-frame",
    "Frame preset the output is in: express the environment in it (from the frame the file "
    "records) and record it.",
)
@click.option("--allow-mirror", is_flag=True, help="Accept reflections (det -1), applied exactly.")
@quiet_option
def rotate(
    coeffs_path,
    output,
    yaw,
    euler,
    extrinsic,
    quaternion,
    axis_angle,
    matrix,
    to_frame,
    allow_mirror,
    quiet,
):
    from shbake.rotate import rotation_from_options

    r, yaw_rad, desc, mirror_ok = rotation_from_options(
        yaw, euler, extrinsic, quaternion, axis_angle, matrix, to_frame, allow_mirror
    )
    _run(coeffs_path, output, r, yaw_rad, desc, mirror_ok, quiet, frame=to_frame)


#: The click command object (registered by shbake.cli as ``rotate``).
command = rotate
