"""``shbake import``: an engine's SH lighting file to a coeffs.json (the inverse of export)."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import frame_option, quiet_option

_FORMATS = ("three", "gltf", "filament", "babylon")

IMPORT_HELP = """Import FILE (- is stdin), an engine's SH lighting, as a coeffs.json.

\b
  three     three.js LightProbe JSON (LightProbe.toJSON, scene.toJSON);
            every visible LightProbe is summed, times its intensity
  gltf      glTF 2.0 (.gltf or .glb) with an EXT_lights_image_based light
            (the one the scene names); intensity and rotation applied
  filament  cmgen sh.txt: radiance (--sh), irradiance (-i) or pre-scaled
            (--sh-shader), as each line's comment says
  babylon   Babylon.js harmonics (E/pi) or polynomial JSON, or a .env file

The format is found from the content; --format forces one.  Each
conversion is the exact inverse of `shbake export` (docs/import.md).  The
file's coefficients are taken to be in the engine's frame: three, babylon
and gltf put the lat-long image centre at +x ("three"/"gltf"), Filament's
cmgen (default mirroring) matches shbake ("filament"); --from-frame NAME
reads a file made in another frame preset.  Lights besides the SH (directional
lights, a Filament SUN comment) are not imported; a warning lists them.
The coeffs.json records the file, its sha256, the format and the frame in
its "source" section.
"""


@click.command("import", help=IMPORT_HELP)
@click.argument("file", metavar="FILE")
@click.option(
    "-f",
    "--format",
    "fmt",
    type=click.Choice(_FORMATS, case_sensitive=False),
    default=None,
    help="Format of FILE (default: from its content).",
)
@frame_option(
    "--from-frame",
    "Frame preset the file's coefficients are in (default: the format's engine frame).",
    alias="--frame",
)
@click.option(
    "-o", "--output", default="-", show_default=True, help="The coeffs.json to write; - is stdout."
)
@quiet_option
def import_(file, fmt, from_frame, output, quiet):
    from shbake.importers import import_file
    from shbake.io.coeffs import write_coeffs

    cs = import_file(file, fmt=fmt.lower() if fmt else None, frame=from_frame)
    write_coeffs(cs, output)
    src = cs.source
    say(
        f"imported {src['file']} as {src['format']} (frame {src['frame']}): order {cs.order}, "
        f"{len(cs.channels)} channels; written to {'stdout' if output == '-' else output}",
        quiet,
    )


command = import_
