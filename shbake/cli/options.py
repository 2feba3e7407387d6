"""Click options made from the settings table, gathered into one value while parsing.

:data:`shbake.settings.OPTIONS` defines every bake option once; this module
turns each row into a click option (its type from the row's ``kind``) whose
callback stores the parsed value, and :func:`settings_options` hands the
command one :class:`~shbake.settings.BakeSettings` (and, for batch, one
:class:`~shbake.settings.OutputOptions`) instead of a parameter per option —
the pattern of rasterio's ``rio/options.py``, where many tokens become one
value.  Usage errors keep click's form (``Invalid value for '--order'``).
"""

from __future__ import annotations

import functools

import click

from shbake.conventions import FRAME_NAMES, MODEL_NAMES, QUANTITIES, WINDOW_CHOICES
from shbake.settings import OPTIONS, Option

__all__ = [
    "settings_options",
    "SettingType",
    "FrameChoice",
    "QUANTITY_CHOICES",
    "WINDOW_CHOICES",
    "quantity_option",
    "half_option",
    "preview_option",
    "preview_width_option",
    "quiet_option",
    "model_option",
    "frame_option",
    "setting_option",
    "map_size_option",
    "given",
]

QUANTITY_CHOICES = list(QUANTITIES)

_META = "shbake.settings"


class SettingType(click.ParamType):
    """A click type that parses with a parser of :mod:`shbake.settings` (ValueError: usage)."""

    def __init__(self, parse, name: str):
        self.parse = parse
        self.name = name

    def convert(self, value, param, ctx):
        try:
            return self.parse(value)
        except ValueError as e:
            self.fail(str(e), param, ctx)


def _click_option(o: Option):
    kw = {"help": o.help, "expose_value": False, "callback": _store}
    if o.kind == "flag":
        kw["is_flag"] = True
        kw["default"] = False
    elif o.kind == "choice":
        kw["type"] = click.Choice(list(o.choices))
        kw["default"] = o.default
        kw["show_default"] = o.default is not None
    else:
        kw["type"] = SettingType(o.parse, o.kind)
        kw["default"] = None  # the settings fill in their defaults (help says them)
    if o.metavar:
        kw["metavar"] = o.metavar
    return click.option(o.flag, o.name, **kw)


def _store(ctx: click.Context, param: click.Parameter, value):
    store = ctx.meta.setdefault(_META, {})
    name = param.name.split("__", 1)[0]  # "irradiance_map__alias" stores "irradiance_map"
    if param.name == name or value is not None:  # an alias only when given
        if param.name == name and name in store and value == param.default:
            return value  # the alias was given: keep its value
        store[name] = value
    return value


def _alias_options(o: Option):
    """Hidden options for an option's earlier spellings (they store into the same value)."""
    return [
        click.option(
            a,
            f"{o.name}__alias{i}",
            type=SettingType(o.parse, o.kind),
            default=None,
            hidden=True,
            expose_value=False,
            callback=_store,
        )
        for i, a in enumerate(o.aliases)
    ]


def settings_options(*, outputs: bool = False):
    """Add the bake options to a command; it receives ``settings=`` (and ``outputs=``).

    ``outputs`` adds batch's per-job output options (``--irradiance-map WxH``,
    ``--half``, ``--preview``) and passes them as an :class:`OutputOptions`.
    """
    groups = ("bake", "read", "pixels") + (("output",) if outputs else ())
    rows = [o for o in OPTIONS if o.group in groups]

    def decorate(f):
        @functools.wraps(f)
        def command(*args, **kwargs):
            from shbake.settings import split_options

            values = click.get_current_context().meta.pop(_META, {})
            settings, outs = split_options(values, "command line")
            kwargs["settings"] = settings
            if outputs:
                kwargs["outputs"] = outs
            return f(*args, **kwargs)

        for o in reversed(rows):
            command = _click_option(o)(command)
            for alias in _alias_options(o):
                command = alias(command)
        return command

    return decorate


def _row(name: str) -> Option:
    return next(o for o in OPTIONS if o.name == name)


def given(name: str) -> bool:
    """Whether the current command's parameter ``name`` was given (not its default)."""
    from click.core import ParameterSource

    source = click.get_current_context().get_parameter_source(name)
    return source in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)


#: ``--quantity irradiance|lambertian|radiance``: what a rendered map or preview holds.
quantity_option = click.option(
    "--quantity",
    type=click.Choice(QUANTITY_CHOICES),
    default="irradiance",
    show_default=True,
    help="What the rendered map and the preview hold: irradiance E = sum h_l A_l L_lm Y_lm "
    "(W/m^2 for radiance in W/m^2/sr), lambertian E/pi (the radiance a white Lambertian "
    "surface shows) or radiance (the SH-filtered radiance); recorded as shbake:quantity in "
    "the EXR.",
)

#: ``--half``: the rendered EXR map in half floats (batch's from the settings row, the same).
half_option = click.option("--half", is_flag=True, help=_row("half").help)

#: ``--preview FILE``: the PNG preview of project and render-irradiance (batch names its own).
preview_option = click.option(
    "--preview",
    default=None,
    metavar="FILE",
    help="Also write this tone-mapped sRGB PNG: labelled panels of the rendered quantity and "
    "of the source map (project; render-irradiance with --preview-source).",
)

#: ``--preview-width``: the width of one preview panel.
preview_width_option = click.option(
    "--preview-width",
    type=click.IntRange(8, 8192),
    default=512,
    show_default=True,
    help="Width of one preview panel (height = width/2).",
)

#: ``-q/--quiet``: no progress and no summary (warnings and errors still show).
quiet_option = click.option(
    "-q",
    "--quiet",
    is_flag=True,
    help="No progress or summary on stderr (errors, and warnings that the result is wrong, "
    "such as negative irradiance, still show).",
)

#: ``--model``: the irradiance model derived from the file's coefficients.
model_option = click.option(
    "--model",
    type=click.Choice(MODEL_NAMES),
    default="sh",
    show_default=True,
    help="Irradiance model: sh (the file's truncated SH), l1 (linear), hazel (non-linear L1, "
    "Geomerics 2017), zh3 or zh3-hallucinated (Roughton et al. 2024), fitted to the file's "
    "radiance; disk lights are added to every model.",
)


def setting_option(name: str, help_text: str | None = None, **overrides):
    """The click option of one settings row (its spelling, type and help) for a command that
    takes it outside the bake settings (e.g. ``verify --layer``: default as recorded)."""
    from shbake.settings import OPTIONS

    o = next(x for x in OPTIONS if x.name == name)
    kw = {"help": help_text or o.help, "default": None}
    if o.kind == "choice":
        kw["type"] = click.Choice(list(o.choices))
    else:
        kw["type"] = SettingType(o.parse, o.kind)
    kw.update(overrides)
    return click.option(o.flag, name, **kw)


def map_size_option(help_text: str):
    """``--map-size WxH|cube:N``: the one spelling of a rendered map's size."""
    from shbake.settings import parse_map_size

    return click.option(
        "--map-size",
        type=SettingType(parse_map_size, "size"),
        default=None,
        metavar="WxH|cube:N",
        help=help_text,
    )


class FrameChoice(click.Choice):
    """A frame preset of :data:`shbake.conventions.FRAME_NAMES`, spelled as
    :func:`shbake.core.frames.frame_matrix` accepts it (any case, ``_`` for ``-``,
    ``pbrt`` for ``pbrt-v3``); the value is the preset's own name."""

    def __init__(self):
        super().__init__(FRAME_NAMES, case_sensitive=False)

    def convert(self, value, param, ctx):
        key = str(value).strip().lower().replace("_", "-")
        return super().convert("pbrt-v3" if key == "pbrt" else key, param, ctx)


def frame_option(spelling: str, help_text: str, *, alias: str | None = None):
    """A frame preset option (``rotate --to-frame``, ``export --to-frame``,
    ``import --from-frame``); ``alias`` is an earlier spelling, accepted but not shown.

    The command receives the value under the spelling's name (``to_frame``).
    """
    name = spelling.lstrip("-").replace("-", "_")
    hidden = f"{name}__alias"

    def decorate(f):
        @functools.wraps(f)
        def command(*args, **kwargs):
            if alias is not None:
                old = kwargs.pop(hidden)
                if old is not None:
                    if kwargs[name] is not None and kwargs[name] != old:
                        from shbake.errors import UsageError

                        raise UsageError(f"give {spelling} once ({alias} is its earlier spelling)")
                    kwargs[name] = old
            return f(*args, **kwargs)

        command = click.option(spelling, name, type=FrameChoice(), default=None, help=help_text)(
            command
        )
        if alias is not None:
            command = click.option(alias, hidden, type=FrameChoice(), default=None, hidden=True)(
                command
            )
        return command

    return decorate
