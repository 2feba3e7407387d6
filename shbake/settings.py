"""The bake settings: the only schema of the options that produce a coefficient set.

Every option of a bake is defined once, in :data:`OPTIONS`: its name, group,
default, parser (which validates and gives the canonical value), choices and
help text.  Everything else is derived from that table:

* the frozen dataclasses :class:`ReadOptions` (how the file is read),
  :class:`PixelPolicy` (what happens to NaN/Inf and negative texels),
  :class:`BakeSettings` (order, tolerance, window, ... plus ``read`` and
  ``pixels``) and :class:`OutputOptions` (a batch job's extra outputs);
* :meth:`BakeSettings.from_mapping`, the one validation of flat option
  mappings, used by the command line (:mod:`shbake.cli.options`), batch
  manifests and the Python API (``shbake.bake(path, out, order=4)``);
* :meth:`BakeSettings.record` / :meth:`BakeSettings.from_record`, the
  coeffs.json ``settings`` section, so that batch's staleness test is
  ``from_record(file.settings) != job.settings``.

Values are canonical after parsing, so equal settings compare equal: the
tolerance is filled in (:data:`~shbake.conventions.DEFAULT_TOLERANCE`) where an
automatic mode uses it and dropped where nothing does; ``level`` 0 is
``None``; a window width is kept only by the windows that take one; a numeric
``part`` is an ``int``.  Adding an option is one row in :data:`OPTIONS` and one
field in its dataclass (:mod:`shbake.cli.options` turns the row into a click
option).

This module imports no numpy, so ``shbake --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from shbake.conventions import (
    DEFAULT_MAX_PIXELS,
    DEFAULT_MEMORY_LIMIT,
    DEFAULT_TOLERANCE,
    LAYOUTS,
    MAX_ORDER,
    MIN_ORDER,
    NEGATIVE_POLICIES,
    NONFINITE_POLICIES,
    WINDOW_CHOICES,
)
from shbake.errors import InputError, UsageError

__all__ = [
    "Option",
    "OPTIONS",
    "ReadOptions",
    "PixelPolicy",
    "BakeSettings",
    "OutputOptions",
    "MapSize",
    "parse_map_size",
    "parse_fraction",
    "parse_byte_size",
    "parse_order",
    "parse_orders",
    "parse_angle",
    "parse_lights",
    "parse_grid",
]

# --------------------------------------------------------------------------- parsers
# Each takes a value from the command line (a string) or from JSON / Python (a
# number, bool, str or None) and returns the canonical value, or raises
# ValueError with the reason (the caller adds where the value came from).


def _int_or_auto(lo: int, hi: int, what: str) -> Callable:
    """A parser of an integer ``lo..hi`` or ``"auto"``."""

    def parse(value) -> int | str:
        if isinstance(value, str) and value.strip().lower() == "auto":
            return "auto"
        bad = f"{value!r} is not {what} ({lo} to {hi}, or auto)"
        if isinstance(value, bool):
            raise ValueError(bad)
        try:
            n = int(value.strip()) if isinstance(value, str) else value
        except ValueError:
            raise ValueError(bad) from None
        if not isinstance(n, int) or not lo <= n <= hi:
            raise ValueError(f"{value!r} is not in the range {lo}<=x<={hi}")
        return n

    parse.__doc__ = f'{what.capitalize()}: an integer {lo}..{hi}, or ``"auto"``.'
    return parse


#: Most lights ``--lights`` extracts.
MAX_LIGHTS = 8

parse_order = _int_or_auto(MIN_ORDER, MAX_ORDER, "an order")
parse_lights = _int_or_auto(0, MAX_LIGHTS, "a number of lights")


_ANGLE_UNITS = {"": 1.0, "deg": 1.0, "°": 1.0, "rad": 57.29577951308232, "turn": 360.0}


def parse_angle(value) -> float:
    """An angle in degrees: ``90``, ``"90deg"``, ``"90°"``, ``"1.5708rad"``, ``"0.25turn"``."""
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not an angle")
    if isinstance(value, (int, float)):
        v = float(value)
    else:
        m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*(deg|°|rad|turn|)\s*", str(value))
        if not m:
            raise ValueError(f"{value!r} is not an angle (e.g. 90, 90deg, 90°, 1.5708rad)")
        try:
            v = float(m.group(1)) * _ANGLE_UNITS[m.group(2)]
        except ValueError:
            raise ValueError(
                f"{value!r} is not an angle (e.g. 90, 90deg, 90°, 1.5708rad)"
            ) from None
    if v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"{value!r} must be a finite angle")
    return v


def parse_orders(value) -> list[int]:
    """``"1-9"``, ``"1,2,3,5"`` or ``"3"`` -> sorted orders, each ``MIN_ORDER..MAX_ORDER``."""
    out = set()
    try:
        for part in str(value).split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(v) for v in part.split("-", 1))
                out.update(range(a, b + 1))
            elif part:
                out.add(int(part))
    except ValueError:
        raise ValueError(f"{value!r} is not a list of orders (e.g. 1-9 or 1,2,3,5)") from None
    if not out or min(out) < MIN_ORDER or max(out) > MAX_ORDER:
        raise ValueError(f"orders must be from {MIN_ORDER} to {MAX_ORDER}, got {value!r}")
    return sorted(out)


def parse_grid(value) -> tuple[int, int]:
    """A lat-long grid ``"64x32"`` (also ``64×32``, ``64,32``, ``(64, 32)``) -> ``(64, 32)``."""
    size = parse_map_size(value)
    if size is None or size.cube is not None:
        raise ValueError(f"{value!r} is not WIDTHxHEIGHT (e.g. 64x32)")
    return size.width, size.height


def parse_fraction(value) -> float:
    """A fraction of the mean, above 0 and below 1: ``0.01`` or ``"1%"``.

    A bare number of 1 or more is refused (``1`` would mean 100%: "did you mean
    1%?"); a percentage of 100 or more (``"150%"``) is refused as what it is.
    """
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not a number (0.01) or a percentage (1%)")
    percent = isinstance(value, str) and value.strip().endswith("%")
    if isinstance(value, (int, float)):
        v = float(value)
    else:
        t = str(value).strip()
        try:
            v = float(t[:-1]) / 100.0 if percent else float(t)
        except ValueError:
            raise ValueError(f"{value!r} is not a number (0.01) or a percentage (1%)") from None
    if not v > 0 or v != v or v == float("inf"):
        raise ValueError(f"{value!r} must be more than zero")
    if v >= 1 and percent:
        raise ValueError(
            f"a tolerance of {str(value).strip()} is 1 or more of the mean and must be below 100%"
        )
    if v >= 1:
        raise ValueError(
            f"{value!r} is a fraction of 1 or more ({100 * v:g}%): did you mean {value}%? "
            f"(write 0.01 or 1%)"
        )
    return v


_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def parse_byte_size(value) -> int:
    """A size in bytes: ``1073741824``, ``"512M"``, ``"2G"``, ``"1.5GiB"`` (binary units)."""
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not a size (e.g. 512M, 2G)")
    if isinstance(value, int):
        size = value
    else:
        text = str(value).strip().upper().removesuffix("B").removesuffix("I")
        unit = text[-1:] if text[-1:] in "KMGT" and text[-1:] else ""
        try:
            number = float(text[: len(text) - len(unit)])
        except ValueError:
            raise ValueError(f"{value!r} is not a size (e.g. 512M, 2G)") from None
        size = int(number * _UNITS[unit])
    if not size > 0:
        raise ValueError(f"{value!r} must be more than zero")
    return size


def _choice(choices: tuple[str, ...]) -> Callable:
    def parse(value):
        v = "none" if value is None and "none" in choices else value
        if v not in choices:
            raise ValueError(f"{value!r} is not one of {', '.join(choices)}")
        return v

    return parse


def _optional_choice(choices: tuple[str, ...]) -> Callable:
    def parse(value):
        if value in (None, ""):
            return None
        if value not in choices:
            raise ValueError(f"{value!r} is not one of {', '.join(choices)}")
        return value

    return parse


def _flag(value) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{value!r} must be true or false")
    return value


def _text(value) -> str | None:
    if value in (None, ""):
        return None
    if not isinstance(value, str):
        raise ValueError(f"{value!r} must be a string")
    return value


def _part(value) -> int | str | None:
    if value in (None, ""):
        return None
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ValueError(f"{value!r} must be a part index or name")
    if isinstance(value, str) and value.isdigit():
        return int(value)
    if isinstance(value, int) and value < 0:
        raise ValueError(f"{value!r} must be an index >= 0 or a name")
    return value


def _count(minimum: int) -> Callable:
    def parse(value):
        if value is None:
            return None
        if isinstance(value, bool):
            raise ValueError(f"{value!r} must be an integer >= {minimum}")
        try:
            n = int(value.strip()) if isinstance(value, str) else value
        except ValueError:
            raise ValueError(f"{value!r} must be an integer >= {minimum}") from None
        if not isinstance(n, int) or n < minimum:
            raise ValueError(f"{value!r} must be an integer >= {minimum}")
        return n

    return parse


def _positive_number(value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool):
        raise ValueError(f"{value!r} must be a positive number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{value!r} must be a positive number") from None
    if not (v > 0 and v != float("inf")):
        raise ValueError(f"{value!r} must be a positive number")
    return v


@dataclass(frozen=True)
class MapSize:
    """The size of a rendered environment map: lat-long ``width × height`` or a cube strip."""

    width: int | None = None
    height: int | None = None
    cube: int | None = None

    def record(self) -> dict:
        if self.cube is not None:
            return {"cube": self.cube}
        return {"height": self.height, "width": self.width}

    def __str__(self) -> str:
        return f"cube:{self.cube}" if self.cube is not None else f"{self.width}x{self.height}"


_MAX_MAP_SIDE = 1 << 15


def parse_map_size(value) -> MapSize | None:
    """``"64x32"`` (also ``64×32``, ``64,32``), ``"cube:32"``, ``{"width":, "height":}``,
    ``{"cube": N}``, ``(w, h)`` or a :class:`MapSize` -> :class:`MapSize`; ``None``/``"none"``
    -> ``None``."""
    if value in (None, False, "", "none"):
        return None
    if isinstance(value, MapSize):
        out = value
    elif isinstance(value, Mapping):
        keys = set(value)
        if keys == {"width", "height"}:
            out = MapSize(width=value["width"], height=value["height"])
        elif keys == {"cube"}:
            out = MapSize(cube=value["cube"])
        else:
            raise ValueError("a map size needs width and height, or cube")
    elif isinstance(value, (list, tuple)) and len(value) == 2:
        out = MapSize(width=value[0], height=value[1])
    elif isinstance(value, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX×,*]\s*(\d+)\s*", value)
        c = re.fullmatch(r"\s*cube[:=]?\s*(\d+)\s*", value)
        if m:
            out = MapSize(width=int(m.group(1)), height=int(m.group(2)))
        elif c:
            out = MapSize(cube=int(c.group(1)))
        else:
            raise ValueError(f"map size {value!r} is not WxH (e.g. 64x32) or cube:N")
    else:
        raise ValueError(f"map size {value!r} is not WxH or cube:N")
    for k in ("width", "height", "cube"):
        v = getattr(out, k)
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= _MAX_MAP_SIDE:
            raise ValueError(f"map {k} must be an integer 1..{_MAX_MAP_SIDE}, got {v!r}")
    return out


# --------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Option:
    """One bake option: where it lives, its default, how it is parsed, its help.

    ``group`` is the dataclass holding it (``bake`` = :class:`BakeSettings`,
    ``read``, ``pixels``, ``output``); ``kind`` tells :mod:`shbake.cli.options`
    which click type to use (``choice``, ``flag``, ``order``, ``fraction``,
    ``bytes``, ``count``, ``number``, ``text``, ``size``).
    """

    name: str
    group: str
    default: object
    parse: Callable | None
    help: str
    kind: str = "text"
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    spelling: str | None = None  # the command-line spelling, when not the name's
    aliases: tuple[str, ...] = ()  # earlier spellings, accepted but not shown in --help

    def __post_init__(self):
        if self.parse is None:  # a choice is parsed by its choices
            if self.choices is None:
                raise ValueError(f"option {self.name}: a parser or choices are needed")
            parse = (
                _optional_choice(self.choices) if self.default is None else _choice(self.choices)
            )
            object.__setattr__(self, "parse", parse)

    @property
    def flag(self) -> str:
        """The command-line spelling, ``--window-width`` (one per concept, docs/cli.md)."""
        return self.spelling or "--" + self.name.replace("_", "-")


#: What the windows are (``project --window``; ``render-irradiance --window`` adds its default).
WINDOW_HELP = (
    "Per-band window h_l against ringing, E_lm = h_l A_l L_lm (radiance stays raw): hann, "
    "lanczos, gauss need --window-width; auto (= auto-hann) is the weakest window that makes "
    "the irradiance non-negative everywhere; optimal is the closest non-negative irradiance "
    "(not a band window)."
)

OPTIONS: tuple[Option, ...] = (
    Option(
        "order", "bake", 3, parse_order,
        "Bands 0..order-1 (order² coefficients); 3..6 is the usual range. 'auto': the "
        "smallest order whose irradiance error is within --tolerance: predicted by an upper "
        "bound for orders 1..9 and, where the bound cannot promise it, measured against brute "
        "force (where that is fast) for every order up to 16; prediction.chosen_by in "
        "coeffs.json says which.",
        kind="order",
    ),
    Option(
        "tolerance", "bake", None, lambda v: None if v is None else parse_fraction(v),
        "Error budget of --order auto and --resolution auto: relative RMS irradiance error "
        "on luminance, e.g. 0.01 or 1% (the default). With both automatic, each gets half.",
        kind="fraction",
    ),
    Option(
        "strict", "bake", False, _flag,
        "With --order auto: exit with code 6 when no order meets --tolerance (a warning "
        "otherwise).",
        kind="flag",
    ),
    Option(
        "resolution", "bake", "full", None,
        "auto: project the coarsest energy-exact 2x2 downsample of a lat-long map whose "
        "irradiance stays within --tolerance of the full-resolution result.",
        kind="choice", choices=("full", "auto"),
    ),
    Option(
        "irradiance_only", "bake", False, _flag,
        "Skip a top band irradiance cannot see (A_l = 0 for odd l >= 3): order 4 is "
        "projected as 3 and 6 as 5; radiance then holds only the bands projected.",
        kind="flag",
    ),
    Option(
        "layout", "read", None, None,
        "Map layout; detected from the envmap attribute or the aspect ratio.",
        kind="choice", choices=LAYOUTS,
    ),
    Option("layer", "read", None, _text, "EXR layer prefix, e.g. 'diffuse' for diffuse.R/G/B."),
    Option("part", "read", None, _part, "Part of a multi-part EXR, by index or name."),
    Option(
        "level", "read", None, lambda v: _count(0)(v) or None,
        "Resolution level of a tiled, mip-mapped EXR (default 0, full size).",
        kind="count",
    ),
    Option(
        "memory_limit", "read", DEFAULT_MEMORY_LIMIT,
        lambda v: DEFAULT_MEMORY_LIMIT if v is None else parse_byte_size(v),
        "Memory budget (e.g. 512M, 2G; default 1G): larger maps are read in blocks of rows.",
        kind="bytes",
    ),
    Option(
        "max_pixels", "read", DEFAULT_MAX_PIXELS,
        lambda v: DEFAULT_MAX_PIXELS if v is None else _count(1)(v),
        "Refuse larger images before decoding (default 2^28).",
        kind="count",
    ),
    Option(
        "nonfinite", "pixels", "error", None,
        "What to do with NaN/Inf texels.", kind="choice", choices=NONFINITE_POLICIES,
    ),
    Option(
        "negative", "pixels", "keep", None,
        "Keep negative texels (counted) or clamp them to 0.",
        kind="choice", choices=NEGATIVE_POLICIES,
    ),
    Option(
        "ldr", "pixels", "decode", None,
        "8-bit (LDR) images such as PNG or JPEG: decode them to linear with the file's transfer "
        "function (sRGB by default) and warn that they are not HDR, or refuse them.",
        kind="choice", choices=("decode", "error"),
    ),
    Option(
        "working_space", "bake", None, _text,
        "Convert RGB to this colour-science colourspace (e.g. ACEScg).",
    ),
    Option(
        "window", "bake", "none", None, WINDOW_HELP + " Recorded in the window section.",
        kind="choice", choices=WINDOW_CHOICES,
    ),
    Option(
        "window_width", "bake", None, _positive_number, "Window parameter, in bands.",
        kind="number",
    ),
    Option(
        "lights", "bake", 0, parse_lights,
        "Model compact bright sources (the sun, lamps) as analytic disk lights and the rest "
        "as SH: a number 0..8, or auto (threshold and count chosen by predicted error per "
        "stored number). The SH then hold the residual map; the lights are in 'lights'.",
        kind="lights",
    ),
    Option(
        "light_threshold", "bake", None, _positive_number,
        "Luminance threshold of --lights, as a multiple of the map's mean luminance radiance "
        "(default: scanned from 4 to 1024).",
        kind="number",
    ),
    Option(
        "irradiance_map", "output", None, parse_map_size,
        "Also write NAME.irradiance.exr of this size: lat-long WxH (e.g. 64x32) or a cube strip "
        "of N² faces (cube:N).",
        kind="size", metavar="WxH|cube:N", spelling="--map-size",
    ),
    Option(
        "half", "output", False, _flag, "Write the EXR map in half floats (default: float).",
        kind="flag",
    ),
    Option(
        "preview", "output", False, _flag,
        "Also write NAME.preview.png for every map: the source beside the irradiance, "
        "labelled, as `shbake project --preview FILE` draws it.",
        kind="flag", spelling="--previews",
    ),
)  # fmt: skip

_BY_NAME = {o.name: o for o in OPTIONS}


def _defaults(group: str) -> dict:
    return {o.name: o.default for o in OPTIONS if o.group == group}


@dataclass(frozen=True)
class ReadOptions:
    """How a map file is read (:func:`shbake.source.open_envmap`)."""

    layout: str | None = None
    layer: str | None = None
    part: int | str | None = None
    level: int | None = None
    memory_limit: int = DEFAULT_MEMORY_LIMIT
    max_pixels: int = DEFAULT_MAX_PIXELS


@dataclass(frozen=True)
class PixelPolicy:
    """What happens to NaN/Inf texels (``nonfinite``), negative ones (``negative``) and
    8-bit images (``ldr``)."""

    nonfinite: str = "error"
    negative: str = "keep"
    ldr: str = "decode"


@dataclass(frozen=True)
class OutputOptions:
    """A batch job's outputs besides coeffs.json."""

    irradiance_map: MapSize | None = None
    half: bool = False
    preview: bool = False

    def as_mapping(self) -> dict:
        """The flat options (inverse of :func:`output_options`)."""
        return {"irradiance_map": self.irradiance_map, "half": self.half, "preview": self.preview}


_GROUPS = {"read": ReadOptions, "pixels": PixelPolicy, "output": OutputOptions}

#: The fields that change the coefficients and so are recorded in coeffs.json.
_UNRECORDED = ("memory_limit", "max_pixels")


@dataclass(frozen=True)
class BakeSettings:
    """Every option of one bake, validated and canonical (see the module docstring)."""

    order: int | str = 3
    tolerance: float | None = None
    strict: bool = False
    resolution: str = "full"
    irradiance_only: bool = False
    working_space: str | None = None
    window: str = "none"
    window_width: float | None = None
    lights: int | str = 0
    light_threshold: float | None = None
    read: ReadOptions = field(default_factory=ReadOptions)
    pixels: PixelPolicy = field(default_factory=PixelPolicy)

    # ------------------------------------------------------------------ building

    @classmethod
    def from_mapping(cls, options: Mapping | None = None, where: str = "options") -> BakeSettings:
        """Validated settings from flat options (``{"order": 4, "nonfinite": "zero"}``).

        Keys are option names (``-`` may stand for ``_``); missing ones take
        their defaults; ``None`` means the default.  Raises
        :class:`~shbake.errors.UsageError` naming ``where`` and the option.
        """
        values = _parse(options or {}, where, groups=("bake", "read", "pixels"))
        return cls._build(values, where)

    @classmethod
    def _build(cls, v: dict, where: str) -> BakeSettings:
        auto = v["order"] == "auto" or v["resolution"] == "auto"
        if v["tolerance"] is not None and not auto:
            raise UsageError(
                f"{where}: --tolerance applies to --order auto and --resolution auto only "
                "(it would do nothing here)"
            )
        v["tolerance"] = (v["tolerance"] or DEFAULT_TOLERANCE) if auto else None
        window, width = v["window"], v["window_width"]
        if window in ("hann", "lanczos", "gauss"):
            if width is None:
                raise UsageError(f"{where}: --window {window} needs --window-width (in bands)")
        elif width is not None:
            if window == "none":
                raise UsageError(f"{where}: --window-width needs --window hann, lanczos or gauss")
            v["window_width"] = None  # the automatic windows find their own width
        if v["strict"] and v["order"] != "auto":
            raise UsageError(f"{where}: --strict applies to --order auto only")
        if v["lights"] == 0 and v["light_threshold"] is not None:
            raise UsageError(f"{where}: --light-threshold needs --lights N or auto")
        read = ReadOptions(**{k: v.pop(k) for k in _defaults("read")})
        pixels = PixelPolicy(**{k: v.pop(k) for k in _defaults("pixels")})
        return cls(read=read, pixels=pixels, **v)

    def as_mapping(self) -> dict:
        """The flat options (inverse of :meth:`from_mapping`)."""
        out = {k: getattr(self, k) for k in _defaults("bake")}
        out.update(dataclasses.asdict(self.read))
        out.update(dataclasses.asdict(self.pixels))
        return out

    def replace(self, **options) -> BakeSettings:
        """A copy with some flat options changed, validated again."""
        return BakeSettings.from_mapping({**self.as_mapping(), **options}, "settings")

    @property
    def auto_order(self) -> bool:
        return self.order == "auto"

    # ------------------------------------------------------------------ coeffs.json

    def record(self, layout: str | None = None) -> dict:
        """The coeffs.json ``settings`` section: what changes the coefficients.

        ``layout`` is the layout the map was read in (the detected one when
        none was requested); without it the requested layout is recorded, if
        any.  Memory limit and pixel cap are not recorded: they do not change
        the result (a streamed projection equals a whole one to rounding).
        """
        rec: dict = {
            "order": self.order,
            "nonfinite": self.pixels.nonfinite,
            "negative": self.pixels.negative,
        }
        layout = layout or self.read.layout
        if layout is not None:
            rec["layout"] = layout
        if self.tolerance is not None:
            rec["tolerance"] = self.tolerance
        if self.resolution != "full":
            rec["resolution"] = self.resolution
        if self.irradiance_only:
            rec["irradiance_only"] = True
        for k in ("layer", "part", "level"):
            if getattr(self.read, k) is not None:
                rec[k] = getattr(self.read, k)
        if self.working_space:
            rec["working_space"] = self.working_space
        if self.window != "none":
            rec["window"] = self.window
            if self.window_width is not None:
                rec["window_width"] = self.window_width
        if self.lights != 0:
            rec["lights"] = self.lights
            if self.light_threshold is not None:
                rec["light_threshold"] = self.light_threshold
        return rec

    @classmethod
    def from_record(
        cls, rec: Mapping, where: str = "coeffs.json", *, strict: bool = True
    ) -> BakeSettings:
        """The settings a coeffs.json ``settings`` section records (inverse of :meth:`record`).

        Options that are not recorded take their defaults.  A section that is
        not valid raises :class:`~shbake.errors.InputError` naming ``where``;
        with ``strict=False`` keys this version does not know (a newer
        version's) are ignored instead of refused.
        """
        if not isinstance(rec, Mapping):
            raise InputError(f"{where}: the 'settings' section must be an object")
        if not strict:
            known = {o.name for o in OPTIONS if o.group != "output"}
            rec = {k: v for k, v in rec.items() if _key(k) in known}
        try:
            return cls.from_mapping(rec, f"{where}: settings")
        except UsageError as e:
            raise InputError(str(e)) from None

    def recorded(self, layout: str | None = None) -> BakeSettings:
        """These settings as coeffs.json keeps them: unrecorded options at their
        defaults, ``layout`` as given (``None``: not compared)."""
        read = dataclasses.replace(
            self.read,
            layout=layout,
            **{k: _BY_NAME[k].default for k in _UNRECORDED},
        )
        return dataclasses.replace(self, read=read)

    def differences(self, other: BakeSettings) -> list[str]:
        """``["order 3 -> 4", ...]``: how ``other`` differs from these settings."""
        a, b = self.as_mapping(), other.as_mapping()
        return [f"{k} {a[k]!r} -> {b[k]!r}" for k in sorted(a) if a[k] != b[k]]


def output_options(options: Mapping | None = None, where: str = "options") -> OutputOptions:
    """Validated :class:`OutputOptions` from flat options."""
    return OutputOptions(**_parse(options or {}, where, groups=("output",)))


def split_options(options: Mapping, where: str = "options") -> tuple[BakeSettings, OutputOptions]:
    """Flat options of a batch job -> ``(BakeSettings, OutputOptions)``."""
    out_keys = set(_defaults("output"))
    norm = {_key(k): v for k, v in options.items()}
    _check_known(norm, where)
    bake = {k: v for k, v in norm.items() if k not in out_keys}
    outs = {k: v for k, v in norm.items() if k in out_keys}
    return BakeSettings.from_mapping(bake, where), output_options(outs, where)


def _key(k: str) -> str:
    return str(k).replace("-", "_")


def _check_known(options: Mapping, where: str, groups=None) -> None:
    known = {o.name for o in OPTIONS if groups is None or o.group in groups}
    unknown = sorted(set(options) - known)
    if unknown:
        raise UsageError(
            f"{where}: unknown option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
        )


def _parse(options: Mapping, where: str, groups: tuple[str, ...]) -> dict:
    norm = {_key(k): v for k, v in options.items()}
    _check_known(norm, where, groups)
    out = {}
    for o in OPTIONS:
        if o.group not in groups:
            continue
        raw = norm.get(o.name)
        try:
            out[o.name] = o.default if raw is None and o.default is not None else o.parse(raw)
        except ValueError as e:
            raise UsageError(f"{where}: {o.flag}: {e}") from None
    return out
