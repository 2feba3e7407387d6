"""Export coefficient sets to the formats engines read.

``export(cs, fmt)`` returns the text of the file; ``FORMATS`` lists the
formats with a one-line description.  Each format's exact conversion from
shbake's convention, and the engine source it was checked against, is in
``docs/exports.md`` and in the module's docstring.  Exports warn
(:class:`ExportWarning`) whenever they drop or pad bands, replicate
channels, fold disk lights into SH, or write a convention that could not be
verified.

A set with disk lights (``lights``) exports its residual SH plus one light
per disk where the format has lights (three, gltf, babylon: directional
lights; filament: one SUN; glsl/hlsl: the exact disk integral), and folds
them into the SH elsewhere (unity, unreal), always with a warning
(:mod:`shbake.export._lights`).
"""

from __future__ import annotations

from shbake.errors import ShbakeError, UsageError
from shbake.export._common import ExportWarning, UnverifiedConventionWarning

__all__ = [
    "FORMATS",
    "SHADER_FORMATS",
    "SUFFIX_FORMATS",
    "export",
    "format_for_path",
    "ExportWarning",
    "UnverifiedConventionWarning",
]

#: name -> one-line description
FORMATS: dict[str, str] = {
    "three": "three.js LightProbe JSON (ObjectLoader): radiance, no CS phase, image centre +x; "
    "disk lights as DirectionalLights",
    "gltf": "glTF 2.0 with EXT_lights_image_based: irradiance E_lm, CS basis, placeholder cube; "
    "disk lights as KHR_lights_punctual directional lights",
    "filament": "Filament sh.txt (cmgen --sh-shader): E/pi with basis constants, CS basis; "
    "the brightest disk light as a SUN comment line",
    "babylon": "Babylon.js SphericalHarmonics (E/pi) and SphericalPolynomial JSON; "
    "disk lights as serialised DirectionalLights",
    "unity": "Unity SphericalHarmonicsL2 sh[channel][9] JSON (quantity unverified); lights folded",
    "unreal": "Unreal FSHVectorRGB3 JSON, z up (unverified); lights folded",
    "godot": "not supported (Godot has no SH import); refused with an error",
    "glsl": "GLSL vec3 shIrradiance(vec3 n), constants folded in (bands 0-2, or 0-2 and 4); "
    "exact disk lights",
    "hlsl": "HLSL float3 shIrradiance(float3 n), constants folded in; exact disk lights",
    "json": "shbake model JSON: the numbers of --model (sh: E_lm) and the disk lights",
}

#: Formats that accept a ``frame`` (the others are in their engine's own frame).
SHADER_FORMATS = ("glsl", "hlsl", "json")


#: File suffix -> the one format written under it (``export -o probe.gltf``).  A ``.json``
#: may be three, babylon, unity, unreal or json, so it names no format.
SUFFIX_FORMATS: dict[str, str] = {
    ".gltf": "gltf",
    ".txt": "filament",  # cmgen's sh.txt
    ".glsl": "glsl",
    ".frag": "glsl",
    ".vert": "glsl",
    ".hlsl": "hlsl",
    ".hlsli": "hlsl",
    ".fx": "hlsl",
}


def format_for_path(path: str) -> str:
    """The export format an output path names by its suffix (:data:`SUFFIX_FORMATS`).

    Raises :class:`~shbake.errors.UsageError` when the suffix names none (stdout, ``.json``,
    anything else), saying which formats the file could be.
    """
    import os

    suffix = os.path.splitext(str(path))[1].lower()
    if path == "-":
        raise UsageError("give --format (stdout has no suffix to infer it from)")
    if suffix in SUFFIX_FORMATS:
        return SUFFIX_FORMATS[suffix]
    if suffix == ".glb":
        raise UsageError(f"{path}: binary glTF is not written; name it .gltf (--format gltf)")
    json_formats = [f for f in FORMATS if f not in SUFFIX_FORMATS.values() and f != "godot"]
    if suffix == ".json":
        raise UsageError(f"{path}: a .json file may be {', '.join(json_formats)}: give --format")
    known = ", ".join(sorted(SUFFIX_FORMATS))
    raise UsageError(
        f"{path}: the suffix {suffix or '(none)'} names no format (known: {known}; "
        f".json is {', '.join(json_formats)}): give --format"
    )


def export(cs, fmt: str, *, frame: str | None = None, model: str = "sh") -> str:
    """The text of ``cs`` exported as ``fmt`` (one of :data:`FORMATS`).

    ``frame`` (a :mod:`shbake.core.frames` preset) applies to the shader
    formats only; default shbake's own frame.  ``model`` (a name of
    :data:`shbake.core.models.MODELS`) other than ``sh`` writes that model's
    function (glsl, hlsl) or numbers (json): :mod:`shbake.export.models`.
    """
    from shbake.conventions import frame_name
    from shbake.export._common import SOURCE_FRAME

    token = SOURCE_FRAME.set(frame_name(cs.conventions))  # the file's frame, for this call
    try:
        return _export(cs, fmt, frame, model)
    finally:
        SOURCE_FRAME.reset(token)


def _export(cs, fmt: str, frame: str | None, model: str) -> str:
    from shbake.conventions import MODEL_NAMES

    key = str(fmt).strip().lower()
    if key not in FORMATS:
        raise UsageError(f"unknown export format {fmt!r}; known: {', '.join(FORMATS)}")
    if model not in MODEL_NAMES:
        raise UsageError(f"unknown model {model!r} (one of {', '.join(MODEL_NAMES)})")
    if key == "json" or model != "sh":
        from shbake.export.models import MODEL_FORMATS, export_model

        if key not in MODEL_FORMATS:
            raise UsageError(
                f"--model {model} is written as {', '.join(MODEL_FORMATS)}; {key} holds SH only"
            )
        try:
            return _within_float32(export_model(cs, model, key, frame or "shbake"), key)
        except ShbakeError:
            raise  # e.g. a NumericalError (a value beyond float32) keeps its exit code
        except ValueError as e:
            raise UsageError(str(e)) from None
    if frame is not None and key not in SHADER_FORMATS:
        raise UsageError(
            f"--to-frame applies to {', '.join(SHADER_FORMATS)} only; {key} is written in its "
            "engine's own frame"
        )
    if key == "three":
        from shbake.export.three import export as run
    elif key == "gltf":
        from shbake.export.gltf import export as run
    elif key == "filament":
        from shbake.export.filament import export as run
    elif key == "babylon":
        from shbake.export.babylon import export as run
    elif key == "unity":
        from shbake.export.engines import export_unity as run
    elif key == "unreal":
        from shbake.export.engines import export_unreal as run
    elif key == "godot":
        from shbake.export.engines import export_godot as run
    else:
        from shbake.export import shaders

        f = shaders.export_glsl if key == "glsl" else shaders.export_hlsl
        try:
            return f(cs, frame or "shbake")
        except ShbakeError:
            raise  # e.g. a NumericalError (a value beyond float32) keeps its exit code
        except ValueError as e:
            raise UsageError(str(e)) from None
    return _within_float32(run(cs), key)


def _numbers(text: str):
    """The numbers a written file holds: its JSON values (strings such as uuids skipped),
    or, for a text format (Filament's sh.txt), every numeric token."""
    import json
    import re

    try:
        doc = json.loads(text, parse_constant=float)
    except ValueError:
        return [float(t) for t in re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", text)]
    out, stack = [], [doc]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append(float(v))
    return out


def _within_float32(text: str, key: str) -> str:
    """``text`` unchanged, or :class:`~shbake.errors.NumericalError` when a number in it is
    beyond float32's range: every engine uploads its coefficients as float32 (GPU uniforms,
    ``Float32Array``), where such a value is Inf.  The shader formats check each literal as
    they write it (:func:`shbake.export._common.fmt_float32`)."""
    from shbake.errors import NumericalError
    from shbake.export._common import FLOAT32_MAX

    for x in _numbers(text):
        if not abs(x) <= FLOAT32_MAX:
            raise NumericalError(
                f"{key}: a value {x:.6g} is beyond float32's range ({FLOAT32_MAX:.6g}), which "
                "the engine loads it as (it would be Inf); scale the input down"
            )
    return text
