"""SH lighting from the files engines read: the exact inverse of each export.

``import_file(path)`` reads a three.js LightProbe JSON, a glTF asset with an
``EXT_lights_image_based`` light, Filament cmgen's ``sh.txt`` or Babylon.js
harmonics / polynomial JSON (or a ``.env`` file's manifest) and returns a
:class:`shbake.io.coeffs.CoeffSet` in shbake's conventions
(:mod:`shbake.conventions`).  Each conversion runs its export module's
conversion (:mod:`shbake.export`) backwards, with the export module's own
constants, sign function and frame (imported, not restated)::

    three     L'_lm = (-1)^m · Σ_probes intensity · sh[k]      E' = A_l · L'
              (shbake.export.three: sh = (-1)^m E'/A_l; sign_no_cs is its own inverse)
    gltf      E' = D(R(q)) · intensity · irradianceCoefficients  L' = E'/A_l
              (shbake.export.gltf: irradianceCoefficients = E', intensity 1, rotation identity)
    filament  "Llm, irradiance, pre-scaled base":  E' = π · sh / a_k   (POLY_CONSTANTS)
              "Llm, irradiance":                   E' = π · sh         (cmgen -i: A_l L/π)
              "Llm":                               L' = sh,  E' = A_l L'  (cmgen --sh)
              (shbake.export.filament: sh = a_k E'/π)
    babylon   E' = π · H      H = harmonics (E/π), or the exact inverse of the polynomial map
              (shbake.export.babylon: harmonics = E'/π, polynomial_from_harmonics(H))

and then, with ``M = frame_matrix(frame)`` (:mod:`shbake.core.frames`: our
direction ``d`` is the engine's ``M d``)::

    E = D(Mᵀ) · E'        L = D(Mᵀ) · L'

the exact inverse of the exports' ``in_frame`` (``E' = D(M) · E``).  glTF's
``rotation`` ``q`` (``[x, y, z, w]``) is active, the environment turned by
``q`` (``E_w(d) = E_file(R(q)ᵀ d)``): the extension says only "rotation of
the IBL environment"; Babylon's loader in its default left-handed scene
renders that sense (``tests/js/read_gltf_ibl.mjs``).  The
frame defaults to the export module's ``FRAME`` (three.js and Babylon:
``three``; glTF: ``gltf``; Filament: ``filament``); ``frame=`` overrides it
for a file made in another frame.  Radiance is ``L = E/A_l`` where the file
holds irradiance: ``A_l ≠ 0`` in every band these formats hold except cmgen's
odd bands ``l ≥ 3`` (``A_l = 0``), where the irradiance must be 0 and the
radiance is unknown (written as 0).  Trailing bands that are exactly zero in
the file (an export of an order-1 or order-2 set pads them) are dropped, so
the order comes from the data.

The set's ``source`` records ``file``, ``sha256``, ``size_bytes``,
``format``, ``frame`` (and its ``frame_matrix``), an ``import`` note with the
conversion, and what else the format told (intensity, rotation, cmgen
variant, probe count).  Lights the file holds besides its SH (three.js
``DirectionalLight``, glTF ``KHR_lights_punctual``, Babylon ``lights``, a
Filament SUN comment) are not imported: an :class:`ImportNoteWarning` says
so and ``source["not_imported"]`` lists them.

:func:`describe_foreign` tells what a JSON object that is not a coeffs.json
looks like, for other commands' error messages.

Errors are one line ``FILE: what is wrong``: :class:`~shbake.errors.InputError`
(exit 3) for a file that is not one of the formats,
:class:`~shbake.errors.UsageError` (exit 2) for a bad format or frame name.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import struct
import sys
import warnings
from dataclasses import dataclass, field

from shbake.errors import InputError, UsageError, read_error
from shbake.io.coeffs import finite_number

__all__ = [
    "FORMATS",
    "ImportNoteWarning",
    "default_frame",
    "describe_foreign",
    "describe_unknown",
    "detect_format",
    "import_bytes",
    "import_file",
]

#: name -> one-line description of what ``shbake import`` reads.
FORMATS: dict[str, str] = {
    "three": "three.js LightProbe JSON (LightProbe.toJSON / scene.toJSON; probes are summed)",
    "gltf": "glTF 2.0 (.gltf or .glb) with an EXT_lights_image_based light",
    "filament": "Filament cmgen sh.txt (radiance, -i irradiance, or --sh-shader pre-scaled)",
    "babylon": "Babylon.js SphericalHarmonics / SphericalPolynomial JSON, or a .env file",
}

#: Files larger than this are refused unread (a .glb is read up to its JSON chunk only).
MAX_TEXT_BYTES = 64 << 20

GLB_MAGIC = b"glTF"
GLB_JSON_CHUNK = 0x4E4F534A
#: Babylon's .env magic bytes (``Misc/environmentTextureTools.ts`` ``MagicBytes``).
ENV_MAGIC = bytes([0x86, 0x16, 0x87, 0x96, 0xF6, 0xD6, 0x96, 0x36])

#: File name endings and the format they suggest (content decides; these name the reader
#: whose message explains a file that matches no format).
_SUFFIXES = {".gltf": "gltf", ".glb": "gltf", ".txt": "filament", ".env": "babylon"}

_IMPORT_HINT = "convert it with `shbake import FILE -o coeffs.json`"
_THREE_LIGHTS = (
    "DirectionalLight",
    "AmbientLight",
    "HemisphereLight",
    "PointLight",
    "SpotLight",
    "RectAreaLight",
)
#: shbake's JSON exports that have no inverse, and why.
_UNIMPORTABLE_EXPORTS = {
    "unity": "its conventions are unverified",
    "unreal": "its conventions are unverified",
    "json": "it is an export-only model file",
}


class ImportNoteWarning(UserWarning):
    """The import left part of the file out (lights, other probes) or found it inconsistent."""


def default_frame(fmt: str) -> str:
    """The frame a format's coefficients are in: its export module's ``FRAME``."""
    if fmt == "three":
        from shbake.export.three import FRAME
    elif fmt == "gltf":
        from shbake.export.gltf import FRAME
    elif fmt == "filament":
        from shbake.export.filament import FRAME
    elif fmt == "babylon":
        from shbake.export.babylon import FRAME
    else:
        raise UsageError(f"unknown import format {fmt!r}; known: {', '.join(FORMATS)}")
    return FRAME


# ----------------------------------------------------------------------------- recognising


def _short(v, limit: int = 40) -> str:
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _three_nodes(root, limit: int = 100_000):
    """Every object of a three.js Object JSON tree that the renderer visits (visible ones)."""
    stack = [root]
    seen = 0
    while stack and seen < limit:
        o = stack.pop()
        seen += 1
        if not isinstance(o, dict) or o.get("visible") is False:
            continue
        yield o
        kids = o.get("children")
        if isinstance(kids, list):
            stack.extend(reversed(kids))


def _three_root(d):
    if isinstance(d.get("object"), dict) and (
        isinstance(d.get("metadata"), dict) or isinstance(d["object"].get("type"), str)
    ):
        return d["object"]
    if d.get("type") == "LightProbe" and "sh" in d:
        return d
    return None


def _is_vec3(v) -> bool:
    if isinstance(v, (list, tuple)):
        return len(v) == 3
    return isinstance(v, dict) and (
        all(k in v for k in "xyz") or all(k in v for k in ("_x", "_y", "_z"))
    )


def _babylon_names() -> tuple[tuple, tuple]:
    """Babylon's harmonic and polynomial key names, as :mod:`shbake.export.babylon` has them."""
    from shbake.export.babylon import HARMONIC_NAMES, POLYNOMIAL_NAMES

    return HARMONIC_NAMES, POLYNOMIAL_NAMES


def _babylon_kind(d) -> str | None:
    """Which Babylon object ``d`` is: harmonics, polynomial, export, env manifest."""
    harm, poly = _babylon_names()
    if "harmonics" in d or "polynomial" in d:
        h, p = d.get("harmonics"), d.get("polynomial")
        if isinstance(h, (list, dict)) or isinstance(p, (list, dict)):
            return "export"
    if all(k in d for k in harm) and all(_is_vec3(d[k]) for k in harm):
        return "harmonics"
    if all(k in d for k in poly) and all(_is_vec3(d[k]) for k in poly):
        return "polynomial"
    irr = d.get("irradiance")
    if isinstance(irr, dict) and all(k in irr for k in poly):
        return "env"
    return None


def _classify(d) -> tuple[str | None, str | None, str | None]:
    """``(format, what it looks like, why it cannot be imported)`` of a parsed JSON value.

    ``format`` is set when ``shbake import`` reads it; ``what`` is ``None``
    when the value is not recognised (or is a coeffs.json itself).
    """
    if isinstance(d, list):
        if len(d) == 27 and all(isinstance(v, (int, float)) for v in d):
            return (
                None,
                "a bare list of 27 numbers (three.js SphericalHarmonics3.toArray?)",
                "give --format three if it is one",
            )
        if len(d) == 9 and all(isinstance(r, list) and len(r) == 3 for r in d):
            return (
                None,
                "a bare list of 9 [r, g, b] rows (Babylon.js SphericalHarmonics.FromArray?)",
                "give --format babylon if it is one",
            )
        return None, None, None
    if not isinstance(d, dict):
        return None, None, None
    schema = d.get("schema")
    if isinstance(schema, str) and schema.startswith("shbake.coeffs/"):
        return None, None, None
    gen = d.get("generator")
    if isinstance(gen, str) and gen.startswith("shbake export --format "):
        fmt = gen.rsplit(" ", 1)[-1]
        if fmt in _UNIMPORTABLE_EXPORTS:
            return (
                None,
                f"shbake's `export --format {fmt}` output",
                f"that export cannot be imported ({_UNIMPORTABLE_EXPORTS[fmt]}): use the "
                "coeffs.json it was exported from",
            )
    asset = d.get("asset")
    if isinstance(asset, dict) and "version" in asset:
        ext = d.get("extensions")
        ibl = ext.get("EXT_lights_image_based") if isinstance(ext, dict) else None
        lights = ibl.get("lights") if isinstance(ibl, dict) else None
        if isinstance(lights, list) and lights:
            n = len(lights)
            return (
                "gltf",
                f"a glTF asset with {n} EXT_lights_image_based light{'s' * (n > 1)}",
                None,
            )
        return (
            None,
            "a glTF asset without an EXT_lights_image_based light",
            "it holds no SH lighting to import",
        )
    root = _three_root(d)
    if root is not None:
        types = [o.get("type") for o in _three_nodes(root)]
        probes = types.count("LightProbe")
        kind = root.get("type") if isinstance(root.get("type"), str) else "object"
        if probes:
            what = (
                "a three.js LightProbe"
                if kind == "LightProbe"
                else f"a three.js {kind} (Object JSON) with {probes} LightProbe{'s' * (probes > 1)}"
            )
            return "three", what, None
        return (
            None,
            f"a three.js {kind} (Object JSON) without a LightProbe",
            "shbake import reads the SH of LightProbes only",
        )
    kind = _babylon_kind(d)
    if kind is not None:
        what = {
            "export": "Babylon.js harmonics/polynomial JSON",
            "harmonics": "a Babylon.js SphericalHarmonics (JSON)",
            "polynomial": "a Babylon.js SphericalPolynomial (JSON)",
            "env": "a Babylon.js .env manifest (irradiance polynomial)",
        }[kind]
        return "babylon", what, None
    return None, None, None


def describe_foreign(d) -> str | None:
    """What a JSON value that is not a coeffs.json looks like, for an error message.

    Contract: ``d`` is any value ``json.loads`` returned (normally a dict).
    Returns one clause, no file name, no final full stop, starting with
    ``"looks like "``: what the file is and, when ``shbake import`` reads it,
    ``"; convert it with `shbake import FILE -o coeffs.json`"`` (otherwise why
    it cannot be imported), e.g. ``"looks like a three.js LightProbe; convert
    it with `shbake import FILE -o coeffs.json`"``.  Returns ``None`` when
    ``d`` is not recognised, and for a coeffs.json of any schema version (not
    foreign).  Never raises and does no I/O; it reads Babylon's key names
    from :mod:`shbake.export.babylon` (imported on first use), so call it in
    an error path rather than at import time.  Use as
    ``f"{where}: not a shbake coefficients file: {desc}"``.
    """
    if isinstance(d, str):  # text that is not JSON: a cmgen sh.txt?
        try:
            _read_filament(d, "")
        except Exception:  # noqa: BLE001 - not one: nothing to say
            return None
        return f"looks like a Filament cmgen sh.txt; {_IMPORT_HINT}"
    try:
        fmt, what, why = _classify(d)
    except Exception:  # noqa: BLE001 - a description must never fail the error it describes
        return None
    if what is None:
        return None
    return f"looks like {what}; {_IMPORT_HINT if fmt else why}"


def describe_unknown(d) -> str:
    """What an unrecognised JSON value holds, for ``not a shbake coefficients file: ...``
    (:func:`describe_foreign` returned ``None``): its keys, and where to look next."""
    return (
        f'{_looks(d)}, no "schema": "shbake.coeffs/1" (`shbake import --help` lists the '
        "engines' files it converts)"
    )


def _looks(d) -> str:
    """A short description of an unrecognised JSON value."""
    if isinstance(d, dict):
        keys = list(d)
        shown = ", ".join(_short(k, 24) for k in keys[:6]) + (", ..." if len(keys) > 6 else "")
        return f"a JSON object with keys {shown}" if keys else "an empty JSON object"
    if isinstance(d, list):
        return f"a JSON list of {len(d)} items"
    return f"a JSON {type(d).__name__}"


# ----------------------------------------------------------------------------- reading


@dataclass
class _Raw:
    where: str  # for messages: the path as given, or "stdin"
    name: str  # for the record: the file's base name
    sha256: str
    size: int
    kind: str  # "glb", "env" or "text"
    payload: bytes  # glb: its JSON chunk; env: its manifest; text: the whole file
    suffix: str = ""


def _glb_json(head: bytes, where: str) -> int:
    """Length of the JSON chunk of a binary glTF from its 20-byte header (checked)."""
    if len(head) < 20:
        raise InputError(f"{where}: a binary glTF (.glb) cut short in its header")
    version, _total, length, kind = struct.unpack_from("<IIII", head, 4)
    if version != 2:
        raise InputError(f"{where}: a binary glTF of version {version}; glTF 2.0 is needed")
    if kind != GLB_JSON_CHUNK:
        raise InputError(f"{where}: a binary glTF whose first chunk is not JSON")
    if length > MAX_TEXT_BYTES:
        raise InputError(f"{where}: the glTF JSON chunk is over {MAX_TEXT_BYTES >> 20} MB")
    return length


def _env_manifest(data: bytes, where: str) -> bytes:
    end = data.find(b"\x00", len(ENV_MAGIC))
    if end < 0:
        raise InputError(f"{where}: a Babylon .env file whose JSON manifest has no end")
    return data[len(ENV_MAGIC) : end]


def _load(path: str) -> _Raw:
    where = "stdin" if path == "-" else path
    try:
        if path == "-":
            stream = getattr(sys.stdin, "buffer", None)
            data = stream.read(MAX_TEXT_BYTES + 1) if stream else sys.stdin.read().encode()
            if len(data) > MAX_TEXT_BYTES:
                raise InputError(f"stdin: over {MAX_TEXT_BYTES >> 20} MB, too large to import")
            return _from_bytes(data, where, "stdin", hashlib.sha256(data).hexdigest(), len(data))
        h = hashlib.sha256()
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(20)
            if head[:4] == GLB_MAGIC:
                length = _glb_json(head, where)
                payload = f.read(length)
                if len(payload) < length:
                    raise InputError(f"{where}: a binary glTF (.glb) cut short in its JSON chunk")
                h.update(head)
                h.update(payload)
                while block := f.read(1 << 22):
                    h.update(block)
                name = os.path.basename(path)
                return _Raw(where, name, h.hexdigest(), size, "glb", payload, _suffix(path))
            if size > MAX_TEXT_BYTES:
                raise InputError(
                    f"{where}: {size / (1 << 20):.0f} MB, too large for a light probe file "
                    f"(limit {MAX_TEXT_BYTES >> 20} MB)"
                )
            data = head + f.read()
    except OSError as e:
        raise read_error(where, e, "file to import") from None
    raw = _from_bytes(data, where, os.path.basename(path), hashlib.sha256(data).hexdigest(), size)
    raw.suffix = _suffix(path)
    return raw


def _suffix(path: str) -> str:
    return os.path.splitext(path)[1].lower()


def _from_bytes(data: bytes, where: str, name: str, sha: str, size: int) -> _Raw:
    if data[:4] == GLB_MAGIC:
        length = _glb_json(data[:20], where)
        payload = data[20 : 20 + length]
        if len(payload) < length:
            raise InputError(f"{where}: a binary glTF (.glb) cut short in its JSON chunk")
        return _Raw(where, name, sha, size, "glb", payload)
    if data[: len(ENV_MAGIC)] == ENV_MAGIC:
        return _Raw(where, name, sha, size, "env", _env_manifest(data, where))
    return _Raw(where, name, sha, size, "text", data)


def _json(text: str, where: str):
    def no_constants(name):
        raise InputError(f"{where}: holds {name}, which is not a finite number")

    try:
        return json.loads(text, parse_constant=no_constants)
    except json.JSONDecodeError as e:
        raise InputError(
            f"{where}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})"
        ) from None
    except RecursionError:
        raise InputError(f"{where}: JSON nested too deeply") from None


def _text(payload: bytes, where: str, what: str) -> str:
    try:
        return payload.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{where}: not a text file ({what})") from None


# ----------------------------------------------------------------------------- numbers


_num = finite_number  # the one check of a JSON number (shbake.io.coeffs)


def _vec3(v, where: str, what: str) -> list[float]:
    if isinstance(v, dict):
        keys = ("x", "y", "z") if all(k in v for k in "xyz") else ("_x", "_y", "_z")
        if not all(k in v for k in keys):
            raise InputError(f"{where}: {what} must be 3 numbers (r, g, b) or {{x, y, z}}")
        v = [v[k] for k in keys]
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise InputError(f"{where}: {what} must be 3 numbers (r, g, b), got {_short(v)}")
    return [_num(x, where, what) for x in v]


def _rows(value, where: str, what: str, max_rows: int = 9):
    """``n²`` rows of RGB (``n² ≤ max_rows``) as an ``(n², 3)`` array."""
    import numpy as np

    if not isinstance(value, list) or not value:
        raise InputError(f"{where}: {what} must be a list of [r, g, b] rows")
    k = len(value)
    n = math.isqrt(k)
    if n * n != k or k > max_rows:
        allowed = ", ".join(str(i * i) for i in range(1, math.isqrt(max_rows) + 1))
        raise InputError(f"{where}: {what} has {k} rows; it must have {allowed} (bands l <= 2)")
    return np.array([_vec3(r, where, f"{what} row {i}") for i, r in enumerate(value)])


# ----------------------------------------------------------------------------- formats


@dataclass
class _Found:
    """What a reader found, in the file's own frame: ``E'`` and ``L'`` as ``(n², 3)``."""

    fmt: str
    irradiance: object
    radiance: object
    note: str
    facts: dict = field(default_factory=dict)
    declared_frame: str | None = None  # the frame the file says it is in (shbake's exports)
    skipped: list = field(default_factory=list)  # what the file holds that is not imported


def _radiance_from(e, where: str):
    """``L = E/A_l`` where ``A_l ≠ 0``; where ``A_l = 0`` E must be 0 (and L, unknown, is 0)."""
    import numpy as np

    from shbake.core.lobe import cosine_lobe_factors

    n = math.isqrt(e.shape[0])
    a = cosine_lobe_factors(n)
    out = np.zeros_like(e)
    for l in range(n):  # noqa: E741
        s = slice(l * l, (l + 1) * (l + 1))
        if a[l] != 0.0:
            out[s] = e[s] / a[l]
        elif np.any(e[s] != 0.0):
            raise InputError(
                f"{where}: irradiance band {l} is not zero, but the clamped cosine has no "
                f"band {l} (A_{l} = 0): not an irradiance"
            )
    return out


def _irradiance_from(lm):
    from shbake.core.lobe import radiance_to_irradiance

    return radiance_to_irradiance(lm)


def _read_three(d, where: str) -> _Found:
    import numpy as np

    from shbake.export._common import sign_no_cs
    from shbake.export.three import FRAME

    if isinstance(d, list):  # SphericalHarmonics3.toArray() (only with --format three)
        nodes = [{"type": "LightProbe", "sh": d, "intensity": 1}]
        root_type = "SphericalHarmonics3 array"
    else:
        root = _three_root(d) if isinstance(d, dict) else None
        if root is None:
            raise InputError(f"{where}: not a three.js Object JSON or LightProbe ({_looks(d)})")
        nodes = list(_three_nodes(root))
        root_type = str(root.get("type"))
    total = np.zeros((9, 3))
    intensities, skipped = [], []
    for o in nodes:
        kind = o.get("type")
        if kind in _THREE_LIGHTS:
            skipped.append(f"three.js {kind} {o.get('name') or ''}".strip())
            continue
        if kind != "LightProbe":
            continue
        sh = o.get("sh")
        i = len(intensities)
        if not isinstance(sh, list) or len(sh) != 27:
            got = f"{len(sh)} numbers" if isinstance(sh, list) else _short(sh)
            raise InputError(f"{where}: LightProbe {i} 'sh' must be 27 numbers, got {got}")
        vals = np.array([_num(v, where, f"LightProbe {i} 'sh'") for v in sh]).reshape(9, 3)
        intensity = 1.0 if o.get("intensity") is None else o.get("intensity")
        intensity = _num(intensity, where, f"LightProbe {i} 'intensity'")
        intensities.append(intensity)
        total += intensity * vals  # WebGLLights.setup: probe[j] += sh[j] * intensity
    if not intensities:
        raise InputError(f"{where}: a three.js {root_type} without a (visible) LightProbe")
    meta = d.get("metadata") if isinstance(d, dict) else None
    gen = meta.get("generator") if isinstance(meta, dict) else None
    ours = isinstance(gen, str) and gen.startswith("shbake export")
    radiance = sign_no_cs(total)
    facts = {"probes": len(intensities), "intensity": intensities}
    if isinstance(gen, str):
        facts["generator"] = gen
    return _Found(
        "three",
        _irradiance_from(radiance),
        radiance,
        "three.js LightProbe: sh holds radiance L_lm without the Condon-Shortley phase; "
        "L = (-1)^m * sum over probes of intensity*sh (three's WebGLLights), E = A_l L; "
        "inverse of shbake.export.three",
        facts,
        FRAME if ours else None,
        skipped,
    )


def _read_gltf(d, where: str) -> _Found:
    import numpy as np

    from shbake.core.rotation import quaternion_to_matrix, rotate_coeffs
    from shbake.export.gltf import FRAME

    if not isinstance(d, dict) or not isinstance(d.get("asset"), dict):
        raise InputError(f"{where}: not a glTF asset ({_looks(d)})")
    ext = d.get("extensions")
    ibl = ext.get("EXT_lights_image_based") if isinstance(ext, dict) else None
    lights = ibl.get("lights") if isinstance(ibl, dict) else None
    if not isinstance(lights, list) or not lights:
        raise InputError(f"{where}: a glTF asset without an EXT_lights_image_based light")
    scenes = d.get("scenes") if isinstance(d.get("scenes"), list) else []
    scene = d.get("scene", 0 if scenes else None)
    index = None
    if isinstance(scene, int) and not isinstance(scene, bool) and 0 <= scene < len(scenes):
        se = scenes[scene].get("extensions") if isinstance(scenes[scene], dict) else None
        ref = se.get("EXT_lights_image_based") if isinstance(se, dict) else None
        if isinstance(ref, dict) and "light" in ref:
            index = ref["light"]
            if isinstance(index, bool) or not isinstance(index, int):
                raise InputError(f"{where}: scene {scene} names light {_short(index)}")
            if not 0 <= index < len(lights):
                raise InputError(
                    f"{where}: scene {scene} names EXT_lights_image_based light {index}, "
                    f"but there are {len(lights)}"
                )
    if index is None:
        if len(lights) > 1:
            raise InputError(
                f"{where}: {len(lights)} EXT_lights_image_based lights and no scene names one"
            )
        index = 0
    light = lights[index]
    if not isinstance(light, dict):
        raise InputError(f"{where}: EXT_lights_image_based light {index} is not an object")
    what = f"light {index} 'irradianceCoefficients'"
    if "irradianceCoefficients" not in light:
        raise InputError(
            f"{where}: EXT_lights_image_based light {index} has no irradianceCoefficients"
        )
    coeffs = _rows(light["irradianceCoefficients"], where, what)
    intensity = _num(light.get("intensity", 1.0), where, f"light {index} 'intensity'")
    rot = light.get("rotation", [0.0, 0.0, 0.0, 1.0])
    if not isinstance(rot, list) or len(rot) != 4:
        raise InputError(f"{where}: light {index} 'rotation' must be a quaternion [x, y, z, w]")
    q = [_num(v, where, f"light {index} 'rotation'") for v in rot]
    e = intensity * coeffs
    norm = math.sqrt(sum(v * v for v in q))
    if not norm > 1e-12:
        raise InputError(f"{where}: light {index} 'rotation' is a zero quaternion")
    if abs(norm - 1.0) > 1e-6:
        warnings.warn(
            f"{where}: light {index} 'rotation' is not a unit quaternion (|q| = {norm:.9g}); "
            "normalised",
            ImportNoteWarning,
            stacklevel=4,
        )
    if q[:3] != [0.0, 0.0, 0.0]:
        w = np.array([q[3], q[0], q[1], q[2]]) / norm
        r = quaternion_to_matrix(w)  # glTF [x, y, z, w] -> (w, x, y, z)
        e = rotate_coeffs(e, r)  # the environment turned by R(q): E_w(d) = E(R(q)^T d)
    skipped = []
    khr = ext.get("KHR_lights_punctual") if isinstance(ext, dict) else None
    if isinstance(khr, dict) and isinstance(khr.get("lights"), list):
        skipped += [f"glTF KHR_lights_punctual light {i}" for i in range(len(khr["lights"]))]
    if len(lights) > 1:
        skipped += [
            f"glTF EXT_lights_image_based light {i}" for i in range(len(lights)) if i != index
        ]
    gen = d["asset"].get("generator")
    ours = isinstance(gen, str) and gen.startswith("shbake export")
    facts = {"light": index, "intensity": intensity, "rotation": q}
    if isinstance(light.get("name"), str):
        facts["name"] = light["name"]
    if isinstance(gen, str):
        facts["generator"] = gen
    return _Found(
        "gltf",
        e,
        _radiance_from(e, where),
        "glTF EXT_lights_image_based: irradianceCoefficients hold irradiance E_lm (CS basis); "
        "E = rotation(q) applied to intensity*irradianceCoefficients, L = E/A_l; the "
        "specular cube is not read; inverse of shbake.export.gltf",
        facts,
        FRAME if ours else None,
        skipped,
    )


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf(?:inity)?)"
_SH_LINE = re.compile(
    rf"^\(\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\)\s*;?\s*(?://\s*(.*))?$", re.IGNORECASE
)
_SH_NAME = re.compile(r"^(L\d+-?\d+)\s*((?:,\s*[\w -]+?)*)\s*$")


def _read_filament(text: str, where: str) -> _Found:
    import numpy as np

    from shbake.conventions import MAX_ORDER
    from shbake.export.filament import POLY_CONSTANTS

    rows, flags, skipped, no_mirror = [], None, [], False
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("//"):
            if s.startswith("// shbake light:"):
                skipped.append("Filament SUN (shbake light comment)")
            continue
        if not rows and (s.endswith("...") or s == "Skipped mirroring."):
            if s == "Skipped mirroring.":  # cmgen's progress output, captured with its stdout
                no_mirror = True
            continue
        m = _SH_LINE.match(s)
        if not m:
            raise InputError(
                f"{where}: line {no} is not a cmgen SH line '(r, g, b); // Llm': {_short(s)}"
            )
        k = len(rows)
        l = math.isqrt(k)  # noqa: E741
        want = f"L{l}{k - l * l - l}"
        name = m.group(4) or ""
        nm = _SH_NAME.match(name.strip())
        if not nm:
            raise InputError(
                f"{where}: line {no} has no '// {want}' comment, which says what the line "
                "holds (radiance, irradiance or pre-scaled)"
            )
        if nm.group(1) != want:
            raise InputError(f"{where}: line {no} is {nm.group(1)}, expected {want} (order l, m)")
        f = tuple(p.strip() for p in nm.group(2).split(",") if p.strip())
        if flags is None:
            flags = f
        elif f != flags:
            raise InputError(
                f"{where}: line {no} says {', '.join(f) or 'radiance'}, line 1 "
                f"{', '.join(flags) or 'radiance'}: one file holds one quantity"
            )
        rows.append([_num(float(v), where, f"line {no}") for v in m.group(1, 2, 3)])
    if not rows:
        raise InputError(f"{where}: no SH lines '(r, g, b); // Llm' (not a cmgen sh.txt)")
    k = len(rows)
    n = math.isqrt(k)
    if n * n != k:
        raise InputError(f"{where}: {k} SH lines; a cmgen sh.txt has n² lines (bands 0..n-1)")
    if n > MAX_ORDER:
        raise InputError(f"{where}: {n} bands; shbake holds at most {MAX_ORDER}")
    known = {(): "radiance", ("irradiance",): "irradiance"}
    known[("irradiance", "pre-scaled base")] = "pre-scaled"
    variant = known.get(flags)
    if variant is None:
        raise InputError(f"{where}: unknown cmgen SH line comment ', {', '.join(flags)}'")
    if no_mirror:
        warnings.warn(
            f"{where}: cmgen ran with --no-mirror ('Skipped mirroring.'): the coefficients are "
            "in Filament's frame only if the map had the mirror baked in, else they are its "
            "mirror image (x -> -x), which no --from-frame preset is",
            ImportNoteWarning,
            stacklevel=4,
        )
    sh = np.array(rows)
    if variant == "radiance":  # cmgen --sh: CubemapSH::computeSH(irradiance=false): L_lm
        radiance = sh
        irradiance = _irradiance_from(sh)
        how = "L = sh (cmgen radiance), E = A_l L"
    else:
        if variant == "pre-scaled":  # --sh-shader: computeIrradianceSH3Bands = a_k E/π
            if k != 9:
                raise InputError(f"{where}: {k} pre-scaled lines; cmgen --sh-shader writes 9")
            irradiance = math.pi * sh / POLY_CONSTANTS[:, None]
            how = "E = pi*sh/a_k (pre-scaled base, POLY_CONSTANTS), L = E/A_l"
        else:  # cmgen -i: computeSH(irradiance=true) multiplies by A_l/π
            irradiance = math.pi * sh
            how = "E = pi*sh (cmgen -i: A_l L/pi), L = E/A_l"
        radiance = _radiance_from(irradiance, where)
    return _Found(
        "filament",
        irradiance,
        radiance,
        f"Filament cmgen sh.txt ({variant}): {how}; CS basis; inverse of shbake.export.filament",
        {"variant": variant},
        None,
        skipped,
    )


def _babylon_harmonics(v, where: str, what: str):
    """``(n², 3)`` harmonics: FromArray rows, or a SphericalHarmonics object (maybe pre-scaled)."""
    import numpy as np

    from shbake.export.babylon import HARMONIC_NAMES
    from shbake.export.filament import POLY_CONSTANTS

    if isinstance(v, list):
        return _rows(v, where, what), False
    if not isinstance(v, dict) or not all(k in v for k in HARMONIC_NAMES):
        raise InputError(f"{where}: {what} must be 9 [r, g, b] rows or l00 ... l22")
    h = np.array([_vec3(v[k], where, f"{what} {k}") for k in HARMONIC_NAMES])
    pre = v.get("preScaled") is True
    if pre:  # preScaleForRendering multiplied by SH3ylmBasisConstants, the CS constants a_k
        h = h / POLY_CONSTANTS[:, None]
    return h, pre


def _babylon_polynomial(v, where: str, what: str):
    """Harmonics of a polynomial: the exact inverse of ``polynomial_from_harmonics``."""
    import numpy as np

    from shbake.export.babylon import POLYNOMIAL_NAMES, polynomial_from_harmonics

    if isinstance(v, list):
        if len(v) != 9:
            raise InputError(f"{where}: {what} must be 9 rows (x, y, z, xx, yy, zz, yz, zx, xy)")
        p = np.array([_vec3(r, where, f"{what} row {i}") for i, r in enumerate(v)])
    elif isinstance(v, dict) and all(k in v for k in POLYNOMIAL_NAMES):
        p = np.array([_vec3(v[k], where, f"{what} {k}") for k in POLYNOMIAL_NAMES])
    else:
        raise InputError(f"{where}: {what} must have x, y, z, xx, yy, zz, yz, zx, xy")
    cols = polynomial_from_harmonics(np.eye(9))
    forward = np.array([cols[k] for k in POLYNOMIAL_NAMES])  # polynomial = forward @ harmonics
    return np.linalg.solve(forward, p)


def _read_babylon(d, where: str, env: bool = False) -> _Found:
    import numpy as np

    from shbake.export.babylon import FRAME

    if isinstance(d, list):  # SphericalHarmonics.FromArray rows (only with --format babylon)
        d = {"harmonics": d}
    if not isinstance(d, dict):
        raise InputError(f"{where}: not a Babylon.js harmonics JSON ({_looks(d)})")
    kind = "env" if env else _babylon_kind(d)
    facts, skipped = {}, []
    if kind == "export":
        if d.get("harmonics") is not None:
            h, pre = _babylon_harmonics(d["harmonics"], where, "'harmonics'")
            source = "harmonics"
            if d.get("polynomial") is not None and h.shape[0] == 9:
                hp = _babylon_polynomial(d["polynomial"], where, "'polynomial'")
                scale = float(np.max(np.abs(h))) or 1.0
                if float(np.max(np.abs(hp - h))) > 1e-6 * scale:
                    warnings.warn(
                        f"{where}: 'polynomial' does not match 'harmonics' (largest difference "
                        f"{float(np.max(np.abs(hp - h))) / scale:.3g} of the largest harmonic); "
                        "the harmonics are imported",
                        ImportNoteWarning,
                        stacklevel=4,
                    )
        else:
            h, pre, source = (
                _babylon_polynomial(d["polynomial"], where, "'polynomial'"),
                False,
                "polynomial",
            )
        if isinstance(d.get("lights"), list):
            skipped += [f"Babylon DirectionalLight {i}" for i in range(len(d["lights"]))]
    elif kind == "harmonics":
        h, pre = _babylon_harmonics(d, where, "SphericalHarmonics")
        source = "SphericalHarmonics"
    elif kind == "polynomial":
        h, pre, source = (
            _babylon_polynomial(d, where, "SphericalPolynomial"),
            False,
            "SphericalPolynomial",
        )
    elif kind == "env":
        irr = d.get("irradiance")
        if not isinstance(irr, dict) or not all(k in irr for k in _babylon_names()[1]):
            raise InputError(f"{where}: a Babylon .env manifest without an irradiance polynomial")
        h, pre, source = _babylon_polynomial(irr, where, "'irradiance'"), False, ".env irradiance"
        if isinstance(irr.get("irradianceTexture"), dict):
            if not np.any(h):
                raise InputError(
                    f"{where}: the .env's diffuse light is an irradiance texture and its "
                    "spherical polynomial is zero: no SH to import"
                )
            skipped.append("Babylon .env irradiance texture (Babylon renders it instead of the SH)")
        facts["env_version"] = d.get("version")
    else:
        raise InputError(
            f"{where}: not a Babylon.js harmonics JSON (no 'harmonics', 'polynomial', "
            f"l00 ... l22 or x ... xy; {_looks(d)})"
        )
    facts["from"] = source
    if pre:
        facts["pre_scaled"] = True
    gen = d.get("generator")
    ours = isinstance(gen, str) and gen.startswith("shbake export")
    if isinstance(gen, str):
        facts["generator"] = gen
    e = math.pi * h
    return _Found(
        "babylon",
        e,
        _radiance_from(e, where),
        f"Babylon.js {source}: harmonics hold E/pi (Lambertian radiance, CS basis); "
        "E = pi*H (a polynomial through the exact inverse of updateFromHarmonics), L = E/A_l; "
        "inverse of shbake.export.babylon",
        facts,
        FRAME if ours else None,
        skipped,
    )


_READERS = {"three": _read_three, "gltf": _read_gltf, "babylon": _read_babylon}


def _parse(raw: _Raw, fmt: str | None) -> _Found:
    where = raw.where
    if raw.kind == "glb":
        if fmt not in (None, "gltf"):
            raise InputError(f"{where}: a binary glTF (.glb), not a {fmt} file")
        return _read_gltf(_json(_text(raw.payload, where, "glTF JSON chunk"), where), where)
    if raw.kind == "env":
        if fmt not in (None, "babylon"):
            raise InputError(f"{where}: a Babylon .env file, not a {fmt} file")
        d = _json(_text(raw.payload, where, "Babylon .env manifest"), where)
        return _read_babylon(d, where, env=True)
    expect = "a three.js, glTF or Babylon JSON, a .glb, a .env or a cmgen sh.txt"
    text = _text(raw.payload, where, f"expected {expect}")
    if not text.strip():
        raise InputError(f"{where}: the file is empty")
    is_json = text.lstrip()[:1] in ("{", "[")
    if fmt == "filament" or (fmt is None and not is_json):
        if is_json:
            raise InputError(f"{where}: a JSON file, not a cmgen sh.txt")
        return _read_filament(text, where)
    if not is_json:
        raise InputError(f"{where}: not JSON, so not a {fmt} file")
    d = _json(text, where)
    if fmt is not None:
        return _READERS[fmt](d, where)
    found, what, why = _classify(d)
    if found is not None:
        return _READERS[found](d, where)
    if isinstance(d, dict) and isinstance(d.get("schema"), str):
        if d["schema"].startswith("shbake.coeffs/"):
            raise InputError(f"{where}: already a shbake coeffs.json; nothing to import")
    if what is not None:
        raise InputError(f"{where}: {what}: {why}")
    by_suffix = _SUFFIXES.get(raw.suffix)
    if by_suffix in _READERS:  # the reader the name points to says what is missing
        return _READERS[by_suffix](d, where)
    raise InputError(f"{where}: not a file shbake imports ({expect}): {_looks(d)}")


def detect_format(path: str) -> str:
    """The import format of a file, from its content (raises :class:`InputError` if none)."""
    return _parse(_load(path), None).fmt


# ----------------------------------------------------------------------------- result


def _frame_key(name: str) -> str:
    key = str(name).strip().lower().replace("_", "-")
    return "pbrt-v3" if key == "pbrt" else key


def _check_frame(frame: str | None):
    if frame is None:
        return None
    from shbake.core.frames import frame_matrix

    try:
        return frame_matrix(frame)
    except ValueError as e:
        raise UsageError(f"--from-frame: {e}") from None


def _finish(found: _Found, raw: _Raw, frame: str | None):
    import numpy as np

    from shbake.core.frames import frame_matrix
    from shbake.core.rotation import rotate_coeffs
    from shbake.io.coeffs import CoeffSet

    where = raw.where
    name = _frame_key(frame) if frame is not None else default_frame(found.fmt)
    if frame is not None and found.declared_frame and _frame_key(frame) != found.declared_frame:
        warnings.warn(
            f"{where}: shbake wrote this file in the {found.declared_frame!r} frame; read as "
            f"{name!r} (--from-frame) instead",
            ImportNoteWarning,
            stacklevel=3,
        )
    m = frame_matrix(name)
    e = np.asarray(found.irradiance, dtype=np.float64)
    lm = np.asarray(found.radiance, dtype=np.float64)
    n_file = math.isqrt(e.shape[0])
    n = n_file
    while n > 1 and not np.any(e[(n - 1) ** 2 :]) and not np.any(lm[(n - 1) ** 2 :]):
        n -= 1  # trailing bands exactly zero (an export pads missing bands with zeros)
    e, lm = e[: n * n], lm[: n * n]
    if not np.array_equal(m, np.eye(3)):
        e = rotate_coeffs(e, m.T, allow_mirror=True)  # inverse of in_frame: E = D(M^T) E'
        lm = rotate_coeffs(lm, m.T, allow_mirror=True)
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(lm))):
        raise InputError(f"{where}: the coefficients overflow float64 once converted")
    source = {
        "file": raw.name,
        "sha256": raw.sha256,
        "size_bytes": raw.size,
        "format": found.fmt,
        "frame": name,
        "frame_from": "--from-frame" if frame is not None else "format default",
        "frame_matrix": m.tolist(),
        "import": found.note,
        **found.facts,
    }
    if n != n_file:
        source["bands_in_file"] = n_file
    if found.skipped:
        source["not_imported"] = list(found.skipped)
        shown = "; ".join(found.skipped[:4]) + ("; ..." if len(found.skipped) > 4 else "")
        warnings.warn(
            f"{where}: imported the SH only; left out (not in the coefficients): {shown}",
            ImportNoteWarning,
            stacklevel=3,
        )
    return CoeffSet(
        order=n,
        radiance=lm + 0.0,
        irradiance=e + 0.0,
        channels=["R", "G", "B"],
        source=source,
        settings={},
    )


def import_bytes(data: bytes, name: str = "stdin", *, fmt: str | None = None, frame=None):
    """:func:`import_file` of bytes already in memory (``name`` for messages and the record)."""
    fmt = _check_format(fmt)
    _check_frame(frame)
    raw = _from_bytes(
        data, name, os.path.basename(name), hashlib.sha256(data).hexdigest(), len(data)
    )
    raw.suffix = _suffix(name)
    return _finish(_parse(raw, fmt), raw, frame)


def _check_format(fmt: str | None) -> str | None:
    if fmt is None:
        return None
    key = str(fmt).strip().lower()
    if key not in FORMATS:
        raise UsageError(f"unknown import format {fmt!r}; known: {', '.join(FORMATS)}")
    return key


def import_file(path: str, *, fmt: str | None = None, frame: str | None = None):
    """Read an engine's SH file and return a :class:`~shbake.io.coeffs.CoeffSet`.

    Parameters
    ----------
    path : str
        The file; ``"-"`` reads stdin.
    fmt : str, optional
        One of :data:`FORMATS`; default: detected from the content.
    frame : str, optional
        A :mod:`shbake.core.frames` preset the file's coefficients are in;
        default: the format's (:func:`default_frame`).

    Raises
    ------
    InputError
        The file is missing, unreadable or not one of the formats (one line).
    UsageError
        ``fmt`` or ``frame`` is not a known name.
    """
    fmt = _check_format(fmt)
    _check_frame(frame)
    raw = _load(path)
    return _finish(_parse(raw, fmt), raw, frame)
