"""What every command shares: error reporting, warnings, output paths."""

from __future__ import annotations

import os
import sys
import warnings

import click

from shbake.errors import ShbakeError

__all__ = ["run_command", "say", "fail", "Progress"]


def say(message: str, quiet: bool = False) -> None:
    """Print a line of the human summary on stderr (nothing with ``--quiet``)."""
    if not quiet:
        click.echo(message, err=True)


class Progress:
    """Progress of long work on stderr, as ``NAME: message`` lines.

    On a terminal a line that ``redraw(message)`` selects (a timing round, a
    block of rows) overwrites the previous such line; off a terminal those
    lines are printed one per line, or dropped with ``terminal_only`` (so a log
    or a script reading stderr sees only the stage lines).  ``done()`` clears
    a line left open.
    """

    def __init__(self, name: str, redraw=lambda message: False, terminal_only: bool = False):
        self.name = name
        self.redraw = redraw
        self.terminal_only = terminal_only
        self.tty = sys.stderr.isatty()
        self.open = False

    def __call__(self, message: str) -> None:
        line = f"{self.name}: {message}"
        if self.redraw(message):
            if self.tty:
                click.echo("\r\033[K" + line, err=True, nl=False)
                self.open = True
                return
            if self.terminal_only:
                return
        self.done()
        say(line)

    def done(self) -> None:
        if self.open:
            click.echo("\r\033[K", err=True, nl=False)
            self.open = False


def fail(message: str, code: int = 2):
    """Stop with ``shbake: error: message`` and exit code ``code``."""
    click.echo(f"shbake: error: {message}", err=True)
    sys.exit(code)


def _showwarning(message, category, filename, lineno, file=None, line=None):
    click.echo(f"shbake: warning: {' '.join(str(message).split())}", err=True)


def _sigterm(signum, frame):
    raise KeyboardInterrupt  # unwinds: atomic writers remove their temporary files


def _unwind_on_sigterm() -> None:
    """Turn SIGTERM into an interruption that unwinds like Ctrl-C (exit code 130)."""
    import signal

    try:
        if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
            signal.signal(signal.SIGTERM, _sigterm)
    except ValueError:  # not the main thread
        pass


def _default_sigterm() -> None:
    import signal

    try:
        if signal.getsignal(signal.SIGTERM) is _sigterm:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except ValueError:  # not the main thread
        pass


def _interrupted(process: bool) -> None:
    """Ctrl-C or SIGTERM reached the command: ``shbake: error: interrupted``, exit 130.

    The work has unwound by now (atomic writers removed their temporary files).  As
    the process's own entry point (``process``) it then ends at once (``os._exit``
    after flushing): under load, a signal handled while the interpreter finalised
    (threads joining, generators closing) could otherwise escape as a second,
    unhandled KeyboardInterrupt, and Python then ends itself by SIGINT (exit -2,
    seen in CI) instead of 130.  Called from Python (``main(argv)``) it raises
    ``SystemExit(130)`` as every other error does.
    """
    click.echo("shbake: error: interrupted", err=True)
    if not process:
        sys.exit(130)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say there
            pass
    os._exit(130)


def _described(e: ShbakeError) -> str:
    """The error's line; a foreign JSON given for a coeffs.json says what it looks like."""
    from shbake.io.coeffs import ForeignFileError

    if isinstance(e, ForeignFileError):
        from shbake.importers import describe_foreign, describe_unknown

        desc = describe_foreign(e.data)
        if desc:
            return f"{e.where}: not a shbake coefficients file: {desc}"
        if isinstance(e.data, (dict, list)):
            return f"{e.where}: not a shbake coefficients file: {describe_unknown(e.data)}"
    return str(e)


def run_command(group: click.Group, argv=None):
    """Run the click group; turn errors into one line and a stable exit code.

    ``SHBAKE_DEBUG=1`` in the environment shows the traceback of an
    unexpected error instead.
    """
    warnings.showwarning = _showwarning
    _unwind_on_sigterm()
    args = sys.argv[1:] if argv is None else list(argv)
    if not args:  # `shbake` alone: the help, as `shbake --help` prints it
        args = ["--help"]
    try:
        rv = group.main(args=args, prog_name="shbake", standalone_mode=False)
        if isinstance(rv, int) and rv:
            sys.exit(rv)
    except click.exceptions.Abort:
        _interrupted(argv is None)
    except click.ClickException as e:
        fail(e.format_message(), e.exit_code)
    except ShbakeError as e:
        fail(_described(e), e.exit_code)
    except KeyboardInterrupt:
        _interrupted(argv is None)
    except BrokenPipeError:
        sys.stderr.close()
        sys.exit(1)
    except MemoryError:
        fail("out of memory (try a smaller map or --max-pixels)", 4)
    except Exception as e:  # noqa: BLE001 - the last line of defence
        if os.environ.get("SHBAKE_DEBUG"):
            raise
        fail(f"internal error: {type(e).__name__}: {e} (set SHBAKE_DEBUG=1 for details)", 1)
    finally:
        _default_sigterm()  # a late SIGTERM (exit, thread joins) ends the process plainly
    sys.exit(0)
