"""``shbake batch``: many maps, in parallel, resumable; locally or on a Dask cluster."""

from __future__ import annotations

import click

from shbake.cli.common import say
from shbake.cli.options import settings_options

BATCH_HELP = """Bake many environment maps into OUT, mirroring their folder tree.

PATTERN is a file or a glob ('hdris/**/*.exr'; quote it so the shell does
not expand it); output names are relative to the glob's fixed prefix:
hdris/a/b.exr -> OUT/a/b.coeffs.json, OUT/a/b.irradiance.exr,
OUT/a/b.preview.png.  --manifest FILE reads one JSON object per line,
{"input": "a/b.exr", "order": 4, ...}: inputs and names are relative to the
manifest's folder, per-line options override the command line's.

A job whose coeffs.json records the input's current SHA-256 and the same
settings (and whose other requested outputs exist) is skipped; --force
redoes it.  Every file is written under a temporary name and renamed.  One
line per job is appended to OUT/shbake-batch.jsonl.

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
@click.option("-q", "--quiet", is_flag=True, help="No progress and no summary (errors still show).")
def batch(
    patterns, output_dir, manifest, settings, outputs, jobs, scheduler, force, log_path, quiet
):
    from shbake import batch as b
    from shbake.errors import UsageError

    if not patterns and not manifest:
        raise UsageError("give input files or globs, or --manifest FILE")
    if scheduler and jobs:
        raise UsageError("--jobs is for local runs; a Dask cluster has its own workers")
    entries, inside = b.gather_inputs(patterns, manifest, output_dir)
    if inside:
        say(f"shbake batch: ignoring {inside} file(s) inside the output folder {output_dir}", quiet)
    result = b.bake_many(
        entries,
        output_dir,
        jobs=jobs,
        scheduler=scheduler,
        force=force,
        log=log_path or True,
        progress=not quiet,
        echo_failures=True,
        settings=settings,
        outputs=outputs,
    )
    if result.signum:
        import signal

        say(f"shbake batch: interrupted by {signal.Signals(result.signum).name}", quiet)
    say(result.summary(), quiet)
    return result.exit_code
