"""``shbake export``: write a coeffs.json in the format an engine reads."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import model_option
from shbake.conventions import FRAME_NAMES

_FORMATS = ("three", "gltf", "filament", "babylon", "unity", "unreal", "godot", "glsl", "hlsl",
            "json")  # fmt: skip

EXPORT_HELP = """Export COEFFS.json (- is stdin) for an engine.

\b
  three     three.js LightProbe JSON (ObjectLoader / LightProbe.toJSON)
  gltf      glTF 2.0 asset with an EXT_lights_image_based light
  filament  sh.txt as cmgen --sh-shader prints (IndirectLight irradiance(3, sh))
  babylon   Babylon.js SphericalHarmonics / SphericalPolynomial JSON
  unity     Unity SphericalHarmonicsL2 JSON (quantity unverified: warns)
  unreal    Unreal FSHVectorRGB3 JSON (unverified: warns)
  godot     not supported (Godot has no SH import)
  glsl      vec3 shIrradiance(vec3 n) with the constants folded in
  hlsl      float3 shIrradiance(float3 n)
  json      the numbers of --model (sh: the irradiance coefficients)

--model l1|hazel|zh3|zh3-hallucinated (glsl, hlsl, json) writes that
few-number model fitted to the file's radiance instead of the SH: linear L1,
Hazel's non-linear L1 (Geomerics 2017), ZH3 and its hallucinated variant
(Roughton et al., i3D 2024).  Disk lights are added exactly in every case.

Each conversion (quantity, constants, sign convention, frame) and its
source in the engine's code is in docs/exports.md.  Formats holding l <= 2
warn when bands are dropped or padded.  The irradiance coefficients of the
file (with any window) are what every format reproduces.
"""


@click.command("export", help=EXPORT_HELP)
@click.argument("coeffs_path", metavar="COEFFS.json")
@click.option(
    "-f",
    "--format",
    "fmt",
    type=click.Choice(_FORMATS, case_sensitive=False),
    default=None,
    help="Target format (default: from the output's suffix: .gltf, .txt filament, "
    ".glsl/.frag/.vert, .hlsl/.fx; a .json needs --format).",
)
@click.option("-o", "--output", default="-", show_default=True, help="Output file; - is stdout.")
@click.option(
    "--frame",
    default=None,
    metavar="NAME",
    help="glsl/hlsl only: frame preset of the normals (default: shbake's own).",
)
@model_option
@click.option("-q", "--quiet", is_flag=True, help="No summary on stderr.")
def export(coeffs_path, fmt, output, frame, model, quiet):
    from shbake.errors import UsageError
    from shbake.export import export as run
    from shbake.io.atomic import write_text_atomic
    from shbake.io.coeffs import read_coeffs

    if frame is not None and frame not in FRAME_NAMES:
        raise UsageError(f"--frame: unknown frame {frame!r} (one of {', '.join(FRAME_NAMES)})")
    if fmt is None:
        from shbake.export import format_for_path

        fmt = format_for_path(output)
    cs = read_coeffs(coeffs_path)
    text = run(cs, fmt.lower(), frame=frame, model=model)
    write_text_atomic(output, text)
    say(
        f"exported order {cs.order} ({len(cs.channels)} channels) as {fmt.lower()}"
        + (f", model {model}" if model != "sh" else "")
        + "; "
        f"written to {'stdout' if output == '-' else output}",
        quiet,
    )


command = export
