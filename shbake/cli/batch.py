"""``shbake batch``: many maps, in parallel, resumable; locally or on a Dask cluster."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import quiet_option, settings_options

#: batch names each output itself (NAME.preview.png), so it has no --preview FILE.
PREVIEW_REFUSAL = (
    "--preview: batch writes one preview per map (NAME.preview.png beside its "
    "coeffs.json); use --previews (--preview FILE is project's and render-irradiance's)"
)


def _refuse_preview(ctx, param, value):
    if value:
        raise click.UsageError(PREVIEW_REFUSAL, ctx)
    return value


def _batch_spellings(f):
    """Batch's refusals of other commands' spellings: ``--preview`` (project's FILE; batch's
    switch is ``--previews``, one preview per map) is refused with a message naming it, and
    ``--irradiance-map WxH``, the earlier spelling of ``--map-size``, is taken by
    :func:`_earlier_map_size`."""
    f = click.option(
        "--preview",
        "refused_preview",
        is_flag=True,
        hidden=True,
        is_eager=True,
        expose_value=False,
        callback=_refuse_preview,
    )(f)
    return click.option("--irradiance-map", "earlier_map_size", default=None, hidden=True)(f)


def _earlier_map_size(value: str, outputs):
    """``batch --irradiance-map WxH``, the earlier spelling of ``--map-size``: accepted
    with a deprecation warning (project's ``--irradiance-map`` is a FILE, so this one
    goes); a value that is not a size is a usage error naming ``--map-size``."""
    import dataclasses
    import warnings

    from shbake.errors import UsageError
    from shbake.settings import parse_map_size

    try:
        size = parse_map_size(value)
    except ValueError as e:
        raise UsageError(
            f"--irradiance-map {value}: {e}; batch names each map NAME.irradiance.exr itself, "
            "give its size with --map-size WxH|cube:N"
        ) from None
    if outputs.irradiance_map is not None and outputs.irradiance_map != size:
        raise UsageError("give --map-size once (--irradiance-map is its earlier spelling)")
    warnings.warn(
        f"--irradiance-map is deprecated on batch: write --map-size {value} "
        "(on project, --irradiance-map names an EXR file)",
        FutureWarning,
        stacklevel=2,
    )
    return dataclasses.replace(outputs, irradiance_map=size)


BATCH_HELP = """Bake many environment maps into OUT, mirroring their folder tree.

PATTERN is a file or a glob ('hdris/**/*.exr'; quote it so the shell does
not expand it); output names are relative to the glob's fixed prefix:
hdris/a/b.exr -> OUT/a/b.coeffs.json, OUT/a/b.irradiance.exr (--map-size),
OUT/a/b.preview.png (--previews).  --manifest FILE reads one JSON object per line,
{"input": "a/b.exr", "order": 4, ...}: inputs and names are relative to the
manifest's folder, per-line options override the command line's.

A job whose coeffs.json records the input's current SHA-256 and the same
settings (and whose other requested outputs exist) is skipped; --force
redoes it.  Every file is written under a temporary name and renamed.  One
line per job is appended to OUT/shbake-batch.jsonl.

Each map baked whose result is wrong or may be (its irradiance rings, it is
an 8-bit image, --order auto missed --tolerance...) gets one
"shbake: warning: INPUT: ..." line per warning on stderr, also with --quiet;
notes (negative texels below the warning threshold...) are in the log only.

\b
Exit codes: 0 every job ok or skipped; 3, 4 or 5 when every failed job
failed for that reason (bad input, numerical, output); 1 for mixed or
internal failures; 130/143 when interrupted by SIGINT/SIGTERM; 2 usage.
"""


@click.command("batch", help=BATCH_HELP)
@click.argument("patterns", nargs=-1, metavar="[PATTERN]...")
@click.option("-o", "--output", "output_dir", required=True, help="Output folder (or URL).")
@click.option(
    "--manifest",
    default=None,
    help="JSON-lines file of jobs: input plus per-job options (- is stdin).",
)
@_batch_spellings
@settings_options(outputs=True)
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(1),
    default=None,
    help="Local worker processes; 1 runs in this process (default: in this process, joined "
    "by one pool worker per CPU but one once the rest is long enough; docs/batch.md).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Run on a Dask distributed scheduler (tcp://host:8786) instead of locally.",
)
@click.option("--force", is_flag=True, help="Redo jobs whose outputs are up to date.")
@click.option(
    "--log",
    "log_path",
    default=None,
    help="JSON-lines log to append to (default OUT/shbake-batch.jsonl).",
)
@quiet_option
def batch(
    patterns,
    output_dir,
    manifest,
    settings,
    outputs,
    jobs,
    scheduler,
    force,
    log_path,
    quiet,
    earlier_map_size,
):
    from shbake import batch as b
    from shbake.errors import UsageError

    if earlier_map_size is not None:
        outputs = _earlier_map_size(earlier_map_size, outputs)
    if not patterns and not manifest:
        raise UsageError("give input files or globs, or --manifest FILE")
    if scheduler and jobs:
        raise UsageError("--jobs is for local runs; a Dask cluster has its own workers")
    entries, inside = b.gather_inputs(patterns, manifest, output_dir)
    if inside:
        say(f"shbake batch: ignoring {inside} file(s) inside the output folder {output_dir}", quiet)
    old_key = sum(1 for e in entries if e.get("notes"))
    if old_key:
        say(
            f"shbake batch: note: {old_key} manifest line(s) use the key 'preview', which is "
            "deprecated: write 'previews' (one note a line in the log)",
            quiet,
        )
    result = b.bake_many(
        entries,
        output_dir,
        jobs=jobs,
        scheduler=scheduler,
        force=force,
        log=log_path or True,
        progress=not quiet,
        echo_failures=True,
        echo_warnings=True,
        settings=settings,
        outputs=outputs,
    )
    if result.signum:
        import signal

        say(f"shbake batch: interrupted by {signal.Signals(result.signum).name}", quiet)
    say(result.summary(), quiet)
    return result.exit_code
