"""``shbake export``: write a coeffs.json in the format an engine reads."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import frame_option, model_option, quiet_option

_FORMATS = ("three", "gltf", "filament", "babylon", "unity", "unreal", "godot", "glsl", "hlsl",
            "json")  # fmt: skip
#: The formats written in a chosen frame: shbake.export.SHADER_FORMATS (tested equal; this
#: module imports no numpy, so `shbake --help` stays fast).
FRAME_FORMATS = ("glsl", "hlsl", "json")
_FRAME_FORMATS_TEXT = ", ".join(FRAME_FORMATS)

#: What each format writes, for the warning of an output whose suffix names another format.
_WRITES = {"three": "three.js JSON", "gltf": "glTF JSON (.gltf)", "filament": "a Filament sh.txt",
           "babylon": "Babylon.js JSON", "unity": "Unity JSON", "unreal": "Unreal JSON",
           "glsl": "GLSL", "hlsl": "HLSL", "json": "shbake model JSON"}  # fmt: skip
_NOT_JSON = ("filament", "glsl", "hlsl")


class SuffixWarning(UserWarning):
    """``export -o probe.gltf --format three``: the output's suffix names another format."""


def _suffix_says(output: str, fmt: str) -> str | None:
    """What the suffix of ``output`` says when it names another format than ``fmt``."""
    import os

    from shbake.export import SUFFIX_FORMATS

    if output == "-":
        return None
    suffix = os.path.splitext(output)[1].lower()
    named = SUFFIX_FORMATS.get(suffix)
    if named is not None and named != fmt:
        return named
    if suffix == ".glb":
        return "binary glTF (.glb, not written)"
    if suffix == ".json" and fmt in _NOT_JSON:
        return "JSON"
    return None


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
@click.option(
    "-o",
    "--output",
    default="-",
    show_default=True,
    help="The file to write (its suffix names the format when --format is not given); - is stdout.",
)
@frame_option(
    "--to-frame",
    f"Frame preset the output is in: the normals a shader takes, the directions of json's "
    f"numbers ({_FRAME_FORMATS_TEXT} only; default: shbake's own).",
    alias="--frame",
)
@model_option
@quiet_option
def export(coeffs_path, fmt, output, to_frame, model, quiet):
    import warnings

    from shbake.errors import UsageError
    from shbake.export import export as run
    from shbake.io.atomic import write_text_atomic
    from shbake.io.coeffs import read_coeffs

    if fmt is None:
        from shbake.export import format_for_path

        fmt = format_for_path(output)
    fmt = fmt.lower()
    if to_frame is not None and fmt not in FRAME_FORMATS:
        raise UsageError(
            f"--to-frame applies to {_FRAME_FORMATS_TEXT} only; {fmt} is written in its "
            "engine's own frame"
        )
    cs = read_coeffs(coeffs_path)
    text = run(cs, fmt, frame=to_frame, model=model)
    says = _suffix_says(output, fmt)
    if says is not None:  # what --format asks is written all the same
        warnings.warn(
            f"{output}: the suffix says {says}, --format {fmt} writes {_WRITES[fmt]}",
            SuffixWarning,
            stacklevel=2,
        )
    write_text_atomic(output, text)
    say(
        f"exported order {cs.order} ({len(cs.channels)} channels) as {fmt}"
        + (f", model {model}" if model != "sh" else "")
        + "; "
        f"written to {'stdout' if output == '-' else output}",
        quiet,
    )


command = export
