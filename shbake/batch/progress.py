"""The progress of a running batch, on stderr: a bar on a terminal, otherwise
a line every ~10 % of the jobs (:class:`_Progress`), and, when asked, a line
per failed job and per warning that a job's result is wrong.
"""

from __future__ import annotations

import sys
import time

from shbake.batch.job import NOT_STARTED, STATUSES, BakeResult


class _Progress:
    """A bar on a terminal; otherwise a line per ~10 % (at most one a second), at least
    one every 10 s, and one at the end; silent when off.

    ``done`` counts the jobs that finished (ok, skipped or failed); interrupted
    ones are said apart, with how many of them never started, and do not move
    the bar.  ``failures`` prints ``shbake: failed: ...`` per failed job and
    ``warnings`` each of :meth:`BakeResult.warning_lines`, also when the progress
    itself is off (``--quiet``); held back while a bar is drawn.
    """

    def __init__(
        self,
        total: int,
        enabled: bool,
        failures: bool = False,
        stream=None,
        warnings: bool = False,
    ):
        self.total, self.done, self.seen = total, 0, 0
        self.failures = failures
        self.warnings = warnings
        self.held = []  # lines held back while a bar is drawn
        self.counts = dict.fromkeys(STATUSES, 0)
        self.not_started = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled and total > 0
        self.bar = None
        self.t0 = self.last = time.monotonic()
        self.step = max(1, total // 10)
        self.said = None  # the counts of the last line printed
        if self.enabled and _isatty(self.stream):
            import click

            self.bar = click.progressbar(
                length=total, label="baking", file=self.stream, show_pos=True, show_eta=True
            )
            self.bar.__enter__()

    def _print(self, lines) -> None:
        if self.bar is not None:
            self.held.extend(lines)
        else:
            for line in lines:
                print(line, file=self.stream, flush=True)

    def update(self, res: BakeResult) -> None:
        self.seen += 1
        self.counts[res.status] += 1
        if res.status == "interrupted":
            self.not_started += res.reason == NOT_STARTED
        else:
            self.done += 1
        lines = []
        if self.failures and res.status == "failed":
            lines.append(f"shbake: failed: {res.error}")
        if self.warnings:
            lines += res.warning_lines()
        self._print(lines)
        if not self.enabled:
            return
        if self.bar is not None:
            if res.status != "interrupted":
                self.bar.update(1)
            return
        now = time.monotonic()
        tenth = self.done % self.step == 0 and now - self.last >= 1.0
        if self.seen == self.total or tenth or now - self.last >= 10:
            self.last = now
            self._line()

    def line(self) -> str:
        """``shbake batch: 7/30 done (7 ok, 0 skipped, 0 failed), 23 interrupted (21 not
        started) after 1.1 s``."""
        c = self.counts
        text = (
            f"shbake batch: {self.done}/{self.total} done ({c['ok']} ok, {c['skipped']} "
            f"skipped, {c['failed']} failed)"
        )
        if c["interrupted"]:
            text += f", {c['interrupted']} interrupted ({self.not_started} not started)"
        return f"{text} after {time.monotonic() - self.t0:.1f} s"

    def _line(self) -> None:
        state = (self.seen, tuple(self.counts.values()))
        if state != self.said:
            self.said = state
            print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None
        elif self.enabled and self.seen:  # the last state, if not said yet
            self._line()
        for line in self.held:
            print(line, file=self.stream, flush=True)
        self.held = []


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
