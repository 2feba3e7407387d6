"""The ``shbake`` command line: a thin click shell over the library.

Each command lives in its own module and is imported only when it runs, so
``shbake --help`` and every command start fast.  Commands parse options,
call the library and report; errors become one line on stderr and the exit
code of :mod:`shbake.errors`.

Commands whose BLAS work runs on one thread by design
(:data:`ONE_BLAS_THREAD_COMMANDS`: the projection's block products, see
:mod:`shbake.core.projection`) start BLAS with one thread: the usual
environment variables (:data:`BLAS_THREAD_VARIABLES`) are set to 1, unless
already set, before numpy is first imported.  OpenBLAS then starts no thread
pool (tens of ms of ``import numpy`` on a busy 2-core machine), and the
projection, seeing every variable at 1, has no limit to set per call
(threadpoolctl's import and library scan, ~10 ms, are skipped).
"""

from __future__ import annotations

import importlib
import os
import sys

import click

from shbake.cli.common import run_command

__all__ = ["main"]

#: Commands that start BLAS with one thread (see the module docstring).
ONE_BLAS_THREAD_COMMANDS = frozenset({"project"})

#: The variables OpenBLAS, MKL, BLIS and OpenMP read their thread count from (the
#: projection reads the same ones: ``shbake.core.projection.BLAS_THREAD_VARIABLES``).
BLAS_THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "OMP_NUM_THREADS",
)

#: command name -> "module:attribute"
COMMANDS = {
    "project": "shbake.cli.project:project",
    "render-irradiance": "shbake.cli.render:render_irradiance",
    "verify": "shbake.cli.verify:verify",
    "rotate": "shbake.cli.rotate:rotate",
    "report": "shbake.cli.report:report",
    "batch": "shbake.cli.batch:batch",
    "export": "shbake.cli.export:export",
    "import": "shbake.cli.import_cmd:import_",
}


class LazyGroup(click.Group):
    """A click group whose commands are imported on first use."""

    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name == module:  # a command not built yet
                return None
            raise
        return getattr(mod, attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="shbake")
def _group():
    """Bake irradiance environment maps: exact SH projection of HDR maps.

    Conventions (basis, frame, pixel centres) are documented in
    shbake.conventions and recorded in every coeffs.json.  Exit codes:
    0 ok, 1 internal error, 2 usage, 3 bad input file, 4 numerical problem,
    5 output could not be written, 6 --order auto --strict missed its
    --tolerance, 130 interrupted (batch: 130 SIGINT, 143 SIGTERM).
    """


def _start_blas_single_threaded(args: list[str]) -> None:
    """For :data:`ONE_BLAS_THREAD_COMMANDS`, start BLAS with one thread: set the
    variables the user has not set, if numpy is not imported yet (a running BLAS keeps
    its threads)."""
    if not args or args[0] not in ONE_BLAS_THREAD_COMMANDS or "numpy" in sys.modules:
        return
    for var in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(var, "1")


def main(argv=None):
    """Entry point of the ``shbake`` console script."""
    _start_blas_single_threaded(sys.argv[1:] if argv is None else list(argv))
    return run_command(_group, argv)
