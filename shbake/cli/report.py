"""``shbake report``: speed against irradiance error for one environment map."""

from __future__ import annotations

import click

from shbake.cli.common import Progress, say
from shbake.cli.options import SettingType, quiet_option, setting_option
from shbake.conventions import LAYOUTS
from shbake.settings import parse_grid, parse_orders

_ORDERS = SettingType(parse_orders, "orders")
_GRID = SettingType(parse_grid, "grid")


@click.command("report")
@click.argument("input_path", metavar="INPUT")
@click.option(
    "-o",
    "--output",
    "folder",
    default="report",
    show_default=True,
    help="Folder for index.html, index.md, report.json, pareto.png, models.png and strip.png "
    "(created if missing; checked before the study starts).",
)
@click.option(
    "--orders",
    type=_ORDERS,
    default="1-9",
    show_default=True,
    help="Orders to study, e.g. 1-9 or 1,2,3,5 (4, 6, 8 are reported as 3, 5, 7).",
)
@click.option(
    "--normals",
    type=_GRID,
    default="64x32",
    show_default=True,
    help="WxH lat-long grid of normals the brute-force truth is computed on.",
)
@click.option(
    "--repeats",
    type=click.IntRange(1),
    default=5,
    show_default=True,
    help="Timed runs per figure; the median is reported.",
)
@click.option(
    "--min-height",
    type=click.IntRange(2),
    default=32,
    show_default=True,
    help="Downsample 2x2 while the lat-long map stays this high (cube faces: half of it).",
)
@click.option(
    "--layout",
    type=click.Choice([x for x in LAYOUTS if x != "faces"]),
    default=None,
    help="Map layout; detected from the envmap attribute or the aspect ratio.",
)
@click.option(
    "--blas-threads",
    type=click.IntRange(1),
    default=None,
    help="Limit numpy's BLAS threads while timing (needs threadpoolctl); default: as is.",
)
@click.option(
    "--no-lights",
    "lights",
    flag_value=False,
    default=True,
    help="Do not study --lights auto (by default each order also gets an 'order n + k "
    "lights' row at full resolution, and the few-number models are studied with lights).",
)
@setting_option("memory_limit")
@quiet_option
def report(
    input_path, folder, orders, normals, repeats, min_height, layout, blas_threads, lights,
    memory_limit, quiet,
):  # fmt: skip
    """Measure speed against irradiance error for INPUT, for every order and resolution.

    For orders 1..9 and the full map plus its energy-exact 2x2 downsamples,
    times decode + downsample + projection (medians of --repeats runs) and
    measures the relative RMS irradiance error (in percent) on luminance
    against a brute-force truth at full resolution, next to the predicted
    bound; with --lights (the default) also order n + the disk lights that
    --lights auto picks, and the few-number models (L1, Hazel, ZH3-h, ZH3)
    by stored numbers against error.  Writes FOLDER/index.html (one
    self-contained page: tables and pictures embedded), index.md,
    report.json, pareto.png (speed against error with the Pareto front),
    models.png (stored numbers against error) and strip.png (source,
    irradiance per order, error heat maps).  Lat-long maps and cube maps
    (strip or cross) are supported; six face files are not.
    """
    from shbake.report import check_output_folder, pareto_table, study, write_report

    check_output_folder(folder)  # before minutes of work, not after
    show = None if quiet else Progress(input_path, redraw=lambda m: m.startswith("timing round"))
    rep = study(
        input_path,
        orders=orders,
        normals=normals,
        repeats=repeats,
        min_height=min_height,
        layout=layout,
        blas_threads=blas_threads,
        lights=lights,
        progress=show,
        memory_limit=memory_limit,
    )
    if show is not None:
        show("writing the report")
    paths = write_report(rep, folder)
    if not quiet:
        say(f"{input_path}: Pareto front (relative RMS irradiance error, % of the mean):")
        for line in pareto_table(rep).splitlines():
            say(line)
        say(f"wrote {paths['html']} and {paths['index']}")
