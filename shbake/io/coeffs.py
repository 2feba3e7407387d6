"""The ``coeffs.json`` file: schema, validation, exact round trip, atomic write.

Schema ``shbake.coeffs/1`` (a JSON object)::

    schema        "shbake.coeffs/1"
    order         n, bands 0..n-1
    channels      channel names, e.g. ["R", "G", "B"] or ["Y"]
    conventions   named conventions (shbake.conventions.CONVENTIONS)
    radiance      n² rows of C numbers: L_lm at flat index l² + l + m
    irradiance    n² rows of C numbers: E_lm = w_l · A_l · L_lm
    source        what was projected: file, sha256, size_bytes, width, height,
                  layout, pixel_type, chromaticities, layer, part
    settings      the options that produced the file (shbake.settings.BakeSettings.record)
    ...           optional sections, each with one owner (:data:`SECTIONS`)

Numbers are written with Python's shortest round-trip ``repr``, so reading a
file gives back the same float64 values bit for bit.  The file holds no
timestamps or timings: the same input and settings give byte-identical files.

This module knows the JSON layout of coefficient sets; it does no SH maths.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from shbake.conventions import CONVENTIONS, MAX_ORDER, MIN_ORDER, SCHEMA
from shbake.errors import InputError, read_error
from shbake.io.atomic import write_text_atomic

__all__ = [
    "CoeffSet",
    "Section",
    "SECTIONS",
    "read_coeffs",
    "read_rotation",
    "unknown_sections",
    "write_coeffs",
    "coeffs_to_json",
    "coeffs_from_dict",
    "ForeignFileError",
]

_CORE_KEYS = ("schema", "order", "channels", "conventions", "radiance", "irradiance")


class ForeignFileError(InputError):
    """A file that is not a coeffs.json; ``data`` is what it holds (the parsed JSON, or the
    text when it is not JSON), so that a caller (the command line) can say what it looks like
    (:func:`shbake.importers.describe_foreign`)."""

    def __init__(self, message: str, where: str, data):
        super().__init__(message)
        self.where = where
        self.data = data


@dataclass(frozen=True)
class Section:
    """An optional section of coeffs.json: its name, the module that writes it, what it holds.

    ``check(value, where)`` validates a section read from a file (raising
    :class:`InputError` naming the file) and returns it.  Every section a
    command writes is listed here, so that every other command reads it back
    and writes it again unchanged (``rotate``, ``render-irradiance``,
    ``export``, ``verify``, ``batch``); sections this version does not know
    (a newer version's) are kept as they are too.
    """

    name: str
    owner: str
    holds: str
    check: Callable = field(default=lambda value, where: value, compare=False)


def _object(name: str) -> Callable:
    def check(value, where):
        if not isinstance(value, dict):
            raise InputError(f"{where}: the '{name}' section must be an object")
        return value

    return check


def _check_rotation(value, where):
    _object("rotation")(value, where)
    try:
        m = np.array(value["matrix"], dtype=np.float64)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise ValueError
    except (TypeError, KeyError, ValueError):
        raise InputError(f"{where}: the 'rotation' section has no valid 3x3 'matrix'") from None
    return value


_LIGHT_KEYS = ("type", "direction", "angular_radius", "radiance", "irradiance", "solid_angle")


def _check_lights(value, where):
    """The ``lights`` section's shape (a list of light objects with the fixed keys); their
    geometry is checked where they are read (:func:`shbake.lights.read_lights`)."""
    if not isinstance(value, list):
        raise InputError(f"{where}: the 'lights' section must be a list of lights")
    for i, rec in enumerate(value):
        if not isinstance(rec, dict) or rec.get("type") != "disk":
            raise InputError(f'{where}: light {i} must be an object with "type": "disk"')
        missing = [k for k in _LIGHT_KEYS if k not in rec]
        if missing:
            raise InputError(f"{where}: light {i} lacks {', '.join(missing)}")
    return value


#: Every optional section: name -> :class:`Section` (``source`` and ``settings`` are core).
SECTIONS = {
    s.name: s
    for s in (
        Section("source", "shbake.pipeline", "what was projected: file, sha256, size, layout"),
        Section("settings", "shbake.settings", "the options that produced the file"),
        Section(
            "window",
            "shbake.core.windows",
            "the window: kind, parameter, factors h_l",
            _object("window"),
        ),
        Section("cosine_lobe", "shbake.pipeline", "the factors A_l"),
        Section(
            "stats",
            "shbake.source",
            "texels, max/min value, negative and non-finite counts",
            _object("stats"),
        ),
        Section(
            "prediction",
            "shbake.pipeline",
            "--order auto: the predicted error per order",
            _object("prediction"),
        ),
        Section(
            "resolution",
            "shbake.pipeline",
            "--resolution auto: the level projected",
            _object("resolution"),
        ),
        Section("rotation", "shbake.rotate", "the total rotation applied", _check_rotation),
        Section("verify", "shbake.verify", "measured error against brute force", _object("verify")),
        Section("lights", "shbake.pipeline", "compact sources as disk lights", _check_lights),
        Section(
            "ringing",
            "shbake.render",
            "the minimum of the irradiance the file gives, and whether it is negative",
            _object("ringing"),
        ),
        Section(
            "light_extraction",
            "shbake.pipeline",
            "--lights: threshold, predicted errors, facts per light",
            _object("light_extraction"),
        ),
    )
}


def read_rotation(cs: CoeffSet, where: str = "coeffs.json") -> np.ndarray | None:
    """The total rotation matrix a coefficient set records, or ``None``."""
    rec = cs.extra.get("rotation")
    if rec is None:
        return None
    return np.array(_check_rotation(rec, where)["matrix"], dtype=np.float64)


def unknown_sections(cs: CoeffSet) -> list[str]:
    """Sections this version does not know (kept as read, e.g. a newer version's)."""
    return sorted(k for k in cs.extra if k not in SECTIONS)


@dataclass
class CoeffSet:
    """A set of SH coefficients and what produced them.

    ``radiance`` and ``irradiance`` have shape ``(n², C)`` (float64).
    ``extra`` holds the optional sections (window, rotation, stats, ...),
    written after the core ones in a fixed order.
    """

    order: int
    radiance: np.ndarray
    irradiance: np.ndarray
    channels: list[str]
    source: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    conventions: dict = field(default_factory=lambda: dict(CONVENTIONS))


def _rows(a: np.ndarray) -> str:
    return ",\n".join("    [" + ", ".join(repr(float(v)) for v in row) + "]" for row in a)


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def coeffs_to_json(cs: CoeffSet) -> str:
    """Serialise a :class:`CoeffSet`, one coefficient row per line, keys in a fixed order."""

    def dump(v) -> str:
        return json.dumps(_plain(v), sort_keys=True, allow_nan=False, ensure_ascii=False)

    parts = [
        f'  "schema": {json.dumps(SCHEMA)}',
        f'  "order": {int(cs.order)}',
        f'  "channels": {dump(list(cs.channels))}',
        f'  "conventions": {dump(cs.conventions)}',
        f'  "radiance": [\n{_rows(cs.radiance)}\n  ]',
        f'  "irradiance": [\n{_rows(cs.irradiance)}\n  ]',
        f'  "source": {dump(cs.source)}',
        f'  "settings": {dump(cs.settings)}',
    ]
    for k in sorted(cs.extra):
        parts.append(f"  {json.dumps(k)}: {dump(cs.extra[k])}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def write_coeffs(cs: CoeffSet, path: str) -> None:
    """Write ``cs`` to ``path`` atomically; ``"-"`` writes to stdout."""
    write_text_atomic(path, coeffs_to_json(cs))


#: A coeffs.json larger than this is refused unread (order 16 × 3 channels is ~30 KB).
MAX_FILE_BYTES = 16 << 20


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _matrix(name: str, value, n2: int, c: int, where: str, order: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n2:
        got = f"{len(value)} rows" if isinstance(value, list) else f"a {type(value).__name__}"
        raise InputError(
            f"{where}: '{name}' must have {n2} rows for order {order} (order² rows), got {got}"
        )
    out = np.empty((n2, c))
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != c:
            raise InputError(f"{where}: '{name}' row {i} must hold {c} numbers (one per channel)")
        for j, v in enumerate(row):
            out[i, j] = finite_number(v, where, f"'{name}' row {i}")
    return out


def finite_number(v, where: str, what: str) -> float:
    """``v`` (a parsed JSON value) as a finite float, else :class:`InputError`
    ``"{where}: {what} holds a non-number …"`` or ``"… holds a non-finite value"`` (a
    JSON integer too large for a float is non-finite)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where}: {what} holds a non-number {_short(v)}")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise InputError(f"{where}: {what} holds a non-finite value")
    return x


def coeffs_from_dict(d, where: str = "coeffs.json") -> CoeffSet:
    """Validate a parsed coeffs.json object and return a :class:`CoeffSet`."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: the top level must be a JSON object")
    schema = d.get("schema")
    if schema != SCHEMA:
        if isinstance(schema, str) and schema.startswith("shbake.coeffs/"):
            raise InputError(f"{where}: schema version {schema!r} is not supported (need {SCHEMA})")
        raise ForeignFileError(
            f"{where}: not a shbake coefficients file (schema {_short(schema)})", where, d
        )
    for k in _CORE_KEYS:
        if k not in d:
            raise InputError(f"{where}: the key '{k}' is missing")
    order = d["order"]
    if isinstance(order, bool) or not isinstance(order, int):
        raise InputError(f"{where}: 'order' must be an integer, got {_short(order)}")
    if not MIN_ORDER <= order <= MAX_ORDER:
        raise InputError(
            f"{where}: order {_short(order)} is outside the supported {MIN_ORDER}..{MAX_ORDER}"
        )
    channels = d["channels"]
    if (
        not isinstance(channels, list)
        or not channels
        or not all(isinstance(c, str) for c in channels)
    ):
        raise InputError(f"{where}: 'channels' must be a non-empty list of names")
    n2, c = order * order, len(channels)
    radiance = _matrix("radiance", d["radiance"], n2, c, where, order)
    irradiance = _matrix("irradiance", d["irradiance"], n2, c, where, order)
    conventions = d["conventions"]
    if not isinstance(conventions, dict):
        raise InputError(f"{where}: 'conventions' must be an object")
    if conventions.get("basis") != CONVENTIONS["basis"]:
        raise InputError(
            f"{where}: basis {_short(conventions.get('basis'))} is not {CONVENTIONS['basis']!r}"
        )
    extra = {k: d[k] for k in d if k not in _CORE_KEYS}
    for k, v in extra.items():
        if k in SECTIONS and k not in ("source", "settings", "rotation") and v is not None:
            SECTIONS[k].check(v, where)
    source = extra.pop("source", {}) or {}
    settings = extra.pop("settings", {}) or {}
    return CoeffSet(
        order=order,
        radiance=radiance,
        irradiance=irradiance,
        channels=list(channels),
        source=source if isinstance(source, dict) else {},
        settings=settings if isinstance(settings, dict) else {},
        extra=extra,
        conventions=dict(conventions),
    )


def read_coeffs(path: str) -> CoeffSet:
    """Read and validate a coeffs.json file; ``"-"`` reads stdin.

    Raises
    ------
    InputError
        With a one-line message naming the file and the problem.
    """
    where = "stdin" if path == "-" else path
    try:
        if path == "-":
            text = sys.stdin.read()
        else:
            with open(path, "rb") as f:
                raw = f.read(MAX_FILE_BYTES + 1)
            if len(raw) > MAX_FILE_BYTES:
                raise InputError(
                    f"{where}: over {MAX_FILE_BYTES >> 20} MB, too large to be a coeffs.json"
                )
            text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{where}: not a text file (expected coeffs.json)") from None
    except OSError as e:
        raise read_error(where, e, "coefficients file") from None
    if not text.strip():
        raise InputError(f"{where}: the file is empty")

    def no_constants(name):
        raise InputError(f"{where}: holds {name}, which is not a finite number")

    try:
        d = json.loads(text, parse_constant=no_constants)
    except json.JSONDecodeError as e:
        raise ForeignFileError(  # the text: the command line may recognise another tool's file
            f"{where}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})", where, text
        ) from None
    except RecursionError:
        raise InputError(f"{where}: not a coeffs.json (JSON nested too deeply)") from None
    return coeffs_from_dict(d, where)
