"""One job, from its input to its outputs: whether they are up to date
(:func:`_stale_reason`), the projection, the irradiance map, preview and
ringing report exactly as ``shbake project`` computes them
(:func:`shbake.outputs.project_outputs`), writing them and coeffs.json
(:func:`_write_outputs`), the warnings that say the result is wrong, kept apart
from the notes (:func:`_sort_warnings`), and :func:`_bake_job`, which runs these,
measures the time and the peak memory (:func:`_peak_rss_mib`) and turns an error
into a ``failed`` :class:`BakeResult`.  :func:`bake` is the one-map entry point;
:class:`JobInterrupted` is how a signal ends a running job.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field

from shbake.batch.log import _now
from shbake.batch.plan import SUFFIXES, Job, _canonical, _name_for, _stem
from shbake.batch.storage import _fs, _local, _Out, _sha256_of, _staged_input, _upload
from shbake.errors import InputError, OutputError, ShbakeError
from shbake.settings import BakeSettings, MapSize, split_options

#: Job statuses, in the order of the summary line.
STATUSES = ("ok", "skipped", "failed", "interrupted")

#: ``reason`` of an interrupted job that never began (nothing of it was done).
NOT_STARTED = "not started"
#: ``reason`` of an interrupted job that was running (its temporary files removed).
STOPPED = "stopped while running"

_logger = logging.getLogger("shbake.batch")


class JobInterrupted(BaseException):  # noqa: N818 - like KeyboardInterrupt
    """Raised inside a running job when the batch receives SIGINT or SIGTERM."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signum)
        self.signum = signum


@dataclass
class BakeResult:
    """What one job did.

    ``status`` is ``ok`` (baked), ``skipped`` (up to date), ``failed`` or
    ``interrupted`` (``reason`` :data:`NOT_STARTED`, :data:`STOPPED`, ...);
    ``output_dir`` is the folder the outputs are in, ``outputs`` maps each
    requested output kind to its path and ``written`` lists the files this
    call wrote.  ``ringing`` (ok and skipped jobs only: a job that failed or
    was interrupted has no coefficients on disk) is
    :func:`shbake.render.ringing_report` of the irradiance (luminance
    ``min``, ``mean``, ``direction``...) plus ``rings`` (``min < 0``), and
    ``remedies`` what removes it with its measured cost (a baked job that
    rings, as ``shbake project`` warns).  ``warnings`` are the warnings that
    say the result is wrong (an 8-bit input, a missed ``--tolerance``...), one
    line each, ``INPUT: text``; ``notes`` what the log alone keeps (negative
    texels below the warning threshold, a deprecated manifest key...).
    ``peak_rss_mib`` is the peak resident memory of the process that ran the
    job (``ru_maxrss``, reset at the job's start on Linux, see
    ``peak_rss_kind``).
    """

    input: str
    status: str
    outputs: dict
    written: list = field(default_factory=list)
    coeffs: object = None  # a CoeffSet for ok jobs (and skipped ones: the file's)
    timings: dict = field(default_factory=dict)
    error: str | None = None
    exit_code: int = 0
    reason: str = ""
    sha256: str | None = None
    peak_rss_mib: float | None = None
    peak_rss_kind: str = ""
    worker: str = ""
    warnings: list = field(default_factory=list)
    output_dir: str = ""
    ringing: dict | None = None
    remedies: str | None = None
    notes: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status in ("ok", "skipped")

    @property
    def rings(self) -> bool | None:
        """Whether the irradiance is negative somewhere; None when not known."""
        return None if self.ringing is None else bool(self.ringing["rings"])

    def warning_lines(self) -> list[str]:
        """What ``shbake batch`` prints for this job on stderr, also with ``--quiet``: one
        ``shbake: warning: INPUT: ...`` line per warning that the result is wrong, each
        once, the ringing last (with the minimum as a percentage of the mean; its
        measured remedies are in the log).  Only for a job baked now: a skipped one was
        warned of when it was baked (its ringing is counted in the summary), a failed or
        interrupted one wrote no result."""
        if self.status != "ok":
            return []
        lines = [f"shbake: warning: {w}" for w in self.warnings]
        if self.rings:
            from shbake.render import ringing_warning

            text = ringing_warning(self.ringing, self.input)
            more = "; its measured remedies are in the log" if self.remedies else ""
            lines.append(f"shbake: warning: {text}{more}")
        return lines

    def summary(self) -> str:
        """One line: the status and where the outputs are, e.g.
        ``sky.exr: ok: wrote sky.coeffs.json, sky.irradiance.exr in /abs/out``."""
        files = self.written if self.status == "ok" else list(self.outputs.values())
        names = ", ".join(_rel(f, self.output_dir) for f in files)
        head = f"{self.input}: {self.status}"
        if self.status == "failed" or self.status == "interrupted":
            return f"{head}: {self.error or self.reason}"
        verb = "wrote" if self.status == "ok" else f"{self.reason}:"
        ring = f"; rings (min irradiance {self.ringing['min']:.4g})" if self.rings else ""
        return f"{head}: {verb} {names} in {self.output_dir}{ring}"

    def log_record(self) -> dict:
        """The JSON-lines log record of this job (no coefficients)."""
        d = asdict(self)
        d.pop("coeffs")
        ringing = self.ringing
        return {
            "event": "job",
            "time": _now(),
            **{k: d[k] for k in ("input", "status", "reason", "error", "exit_code")},
            "rings": self.rings,
            "min_irradiance": None if ringing is None else ringing["min"],
            "ringing": ringing,
            "remedies": self.remedies,
            "seconds": round(self.timings.get("total", 0.0), 6),
            "timings": {k: round(v, 6) for k, v in self.timings.items()},
            "peak_rss_mib": None if self.peak_rss_mib is None else round(self.peak_rss_mib, 1),
            "peak_rss_kind": self.peak_rss_kind,
            "worker": self.worker,
            "sha256": self.sha256,
            "warnings": self.warnings,
            "notes": self.notes,
            "outputs": self.outputs,
            "written": self.written,
        }


def _rel(path: str, folder: str) -> str:
    """``path`` relative to ``folder`` when inside it (for messages)."""
    if folder and path.startswith(folder.rstrip("/" + os.sep)):
        rest = path[len(folder.rstrip("/" + os.sep)) :]
        if rest[:1] in ("/", os.sep):
            return rest[1:]
    return path


# --------------------------------------------------------------------------- memory


def _reset_peak() -> bool:
    """Reset this process's peak RSS (Linux ``/proc/self/clear_refs``, value 5)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_rss_mib() -> float | None:
    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        return None
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / (1 << 20) if sys.platform == "darwin" else kb / 1024


# --------------------------------------------------------------------------- up to date?


def _expected_map_size(spec: MapSize) -> tuple[int, int]:
    if spec.cube is not None:
        return spec.cube, 6 * spec.cube
    return spec.width, spec.height


def _map_matches(path: str, spec: MapSize, half: bool) -> bool:
    """Whether an existing irradiance EXR has the requested size and pixel type."""
    try:
        from shbake.io.images import open_image

        with open_image(path) as r:
            size, ptype = (r.width, r.height), r.pixel_type
    except Exception:  # noqa: BLE001 - unreadable: redo it
        return False
    return size == _expected_map_size(spec) and (ptype == "half") == bool(half)


def _settings_change(job: Job, recorded: dict) -> str | None:
    """How the settings a coeffs.json records differ from the job's, or None.

    ``layout`` is compared only when one is requested: a detected layout is
    a fact of the (unchanged, by its hash) file.  A settings section this
    version cannot read counts as changed.
    """
    layout = "faces" if "{face}" in job.input else job.settings.read.layout
    try:
        have = BakeSettings.from_record(recorded).recorded(layout and recorded.get("layout"))
    except InputError as e:
        return str(e)
    want = job.settings.recorded(layout)
    return ", ".join(have.differences(want)) if have != want else None


def _stale_reason(job: Job, sha: str, out: _Out) -> tuple[str | None, object]:
    """Why ``job`` must run (None when its outputs are up to date), and the
    coefficient set of its existing coeffs.json (None when there is none)."""
    from shbake.io.coeffs import coeffs_from_dict

    o = job.output_options
    paths = job.outputs
    if not out.exists(paths["coeffs"]):
        return "no coeffs.json yet", None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cs = coeffs_from_dict(json.loads(out.read_text(paths["coeffs"])), paths["coeffs"])
    except (InputError, ValueError, OSError, UnicodeDecodeError):
        return "the existing coeffs.json is not valid", None
    if cs.source.get("sha256") != sha:
        return "the input changed (SHA-256)", cs
    change = _settings_change(job, cs.settings)
    if change:
        return f"settings changed ({change})", cs
    if o.irradiance_map is not None:
        p = paths["irradiance_map"]
        if not out.exists(p):
            return "no irradiance map yet", cs
        if not out.remote and not _map_matches(p, o.irradiance_map, o.half):
            return "the irradiance map has another size or pixel type", cs
    if o.preview and not out.exists(paths["preview"]):
        return "no preview yet", cs
    return None, cs


def _ringing(cs) -> dict:
    """:func:`shbake.render.ringing_report` of ``cs``'s irradiance (its lights included),
    plus ``rings``: whether the luminance irradiance is negative somewhere.  A file that
    records it (its ``ringing`` section) is not searched again."""
    from shbake.lights import read_lights
    from shbake.render import ringing_from_record, ringing_report

    rep = ringing_from_record(cs)
    if rep is None:
        rep = ringing_report(cs.irradiance, cs.channels, read_lights(cs))
    return _with_rings(rep)


def _with_rings(report: dict) -> dict:
    return {"rings": bool(report["min"] < 0), **report}


def _timed_ringing(res, cs, timings: dict) -> dict | None:
    """:func:`_ringing` of the coeffs.json of a skipped job, timed into ``timings``; a
    failure is a note of ``res`` (a report of a file already written)."""
    t = time.perf_counter()
    try:
        return _ringing(cs)
    except Exception as e:  # noqa: BLE001 - a report; the outputs stand
        res.notes.append(f"{res.input}: no ringing report: {type(e).__name__}: {e}")
        return None
    finally:
        timings["ringing"] = time.perf_counter() - t


# --------------------------------------------------------------------------- warnings

#: Warning categories that speak to developers, not about the result (Python's default
#: filters hide them too): the log keeps them as notes.
_NOTE_CATEGORIES = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


def _sort_warnings(caught, local: str, job: Job, stats: dict | None) -> tuple[list, list]:
    """The warnings a job raised, as ``(warnings, notes)`` of one line each, ``INPUT: text``.

    Warnings are what ``shbake project --quiet`` prints for the same map: every
    warning the pipeline raises says the result is wrong or may be (an 8-bit
    input with its highlights clipped, no order within ``--tolerance``, negative
    texels beyond :data:`shbake.conventions.NEGATIVE_WARN_FRACTION` of the mean, a
    lat-long map that is not 2:1...); the ringing is added by
    :meth:`BakeResult.warning_lines`.  The same text twice (the preview reads the
    map again) is one line.  Notes, for the log only: developer warnings of
    :data:`_NOTE_CATEGORIES` and the negative texels kept below the threshold.
    """
    warned, notes = [], []
    for w in caught:
        text = " ".join(str(w.message).split())
        if text.startswith(local + ": "):  # the pipeline names the file it read
            text = text[len(local) + 2 :]
        line = f"{job.input}: {text}"
        into = notes if issubclass(w.category, _NOTE_CATEGORIES) else warned
        if line not in into:
            into.append(line)
    neg = (stats or {}).get("negative_values") or 0
    if neg and job.settings.pixels.negative == "keep" and not any("negative" in w for w in warned):
        from shbake.conventions import NEGATIVE_WARN_FRACTION

        notes.append(
            f"{job.input}: kept {neg} negative values down to {stats['min_value']:.4g} "
            f"(within {100 * NEGATIVE_WARN_FRACTION:g}% of the mean radiance, so not a "
            "warning: lossy compression or filtering; --negative clamp sets them to 0)"
        )
    return warned, notes


# --------------------------------------------------------------------------- outputs


def _write_outputs(job: Job, pr, out: _Out, local_input: str, timings: dict):
    """The job's outputs: computed as ``shbake project`` computes them
    (:func:`shbake.outputs.project_outputs`: the irradiance map, the labelled preview
    of the source beside the irradiance, the ringing report, its measured remedies),
    before anything is written; then written, coeffs.json last.  Returns the paths
    written and the :class:`~shbake.outputs.ProjectOutputs`."""
    from shbake.io.coeffs import write_coeffs
    from shbake.outputs import project_outputs
    from shbake.preview import DEFAULT_PREVIEW_WIDTH

    o = job.output_options
    final = job.outputs
    written = []
    if out.remote:
        stage = tempfile.mkdtemp(prefix="shbake-out-")
        local = {k: os.path.join(stage, f"{k}{SUFFIXES[k]}") for k in final}
    else:
        stage = None
        local = final
        try:
            os.makedirs(os.path.dirname(final["coeffs"]) or ".", exist_ok=True)
        except OSError as e:
            raise OutputError(
                f"{final['coeffs']}: cannot make its folder ({e.strerror or e})"
            ) from None
    try:
        t = time.perf_counter()
        extras = project_outputs(
            pr,
            local_input,
            irradiance_map=local.get("irradiance_map"),
            map_size=o.irradiance_map,
            quantity="irradiance",
            half=o.half,
            preview=local.get("preview"),
            preview_width=DEFAULT_PREVIEW_WIDTH,
        )
        timings["outputs"] = time.perf_counter() - t
        t = time.perf_counter()
        extras.write()  # the map and the preview; coeffs.json last: it marks a finished job
        write_coeffs(pr.coeffs, local["coeffs"])
        for kind in [k for k in ("irradiance_map", "preview", "coeffs") if k in final]:
            if out.remote:
                _upload(out.fs, local[kind], _fs(final[kind])[1])
            written.append(final[kind])
        timings["write"] = time.perf_counter() - t
    finally:
        if stage:
            shutil.rmtree(stage, ignore_errors=True)
    return written, extras


# --------------------------------------------------------------------------- running it


def _bake_job(job: Job, force: bool, *, catch: bool = True, measure: bool = False) -> BakeResult:
    """Run one job.  With ``catch`` errors become a ``failed`` result."""
    t0 = time.perf_counter()
    reset = measure and _reset_peak()
    res = BakeResult(
        input=job.input,
        status="failed",
        outputs=job.outputs,
        output_dir=job.output_dir,
        worker=f"{os.getpid()}@{socket.gethostname()}",
        peak_rss_kind="ru_maxrss since job start" if reset else "ru_maxrss of the process",
        notes=list(job.notes),
    )
    timings = {}
    try:
        out = _Out(job.output_dir)
        with _staged_input(job.input) as local:
            t = time.perf_counter()
            res.sha256 = _sha256_of(local)
            timings["hash"] = time.perf_counter() - t
            why, cs = ("forced (--force)", None) if force else _stale_reason(job, res.sha256, out)
            if why is None:
                res.status, res.reason, res.coeffs = "skipped", "up to date", cs
            else:
                res.reason = why
                stats = None
                with warnings.catch_warnings(record=True) as caught:  # sorted below
                    warnings.simplefilter("always")
                    try:
                        from shbake.pipeline import project_file

                        pr = project_file(local, job.settings)
                        timings.update(pr.timings)
                        stats = pr.stats
                        res.written, extras = _write_outputs(job, pr, out, local, timings)
                    finally:
                        warned, notes = _sort_warnings(caught, local, job, stats)
                        res.warnings, res.notes = warned, res.notes + notes
                res.coeffs = pr.coeffs
                res.ringing = _with_rings(extras.report)
                res.remedies = extras.remedies
                res.status = "ok"
            if res.status == "skipped":
                res.ringing = _timed_ringing(res, res.coeffs, timings)
    except JobInterrupted as e:
        if not catch:
            raise
        res.status, res.exit_code, res.reason = "interrupted", 128 + e.signum, STOPPED
        res.error = f"{job.input}: interrupted by {signal.Signals(e.signum).name} ({STOPPED})"
    except ShbakeError as e:
        if not catch:
            raise
        res.error, res.exit_code = str(e), e.exit_code
    except MemoryError:
        if not catch:
            raise
        res.error, res.exit_code = f"{job.input}: out of memory", 4
    except Exception as e:  # noqa: BLE001 - one bad map must not stop the batch
        if not catch:
            raise
        res.error, res.exit_code = f"{job.input}: internal error: {type(e).__name__}: {e}", 1
    finally:
        timings["total"] = time.perf_counter() - t0
        res.timings = timings
        res.peak_rss_mib = _peak_rss_mib()
    return res


def bake(
    path: str,
    output_dir: str | None = None,
    *,
    name: str | None = None,
    force: bool = False,
    check: bool = True,
    **options,
) -> BakeResult:
    """Bake one environment map: coeffs.json and the requested extra outputs.

    Parameters
    ----------
    path : str
        The map (local path, ``file://`` or fsspec URL, or a ``{face}`` pattern).
    output_dir : str, optional
        Where the outputs go (default: the **working directory**, as an
        absolute path; never the input's folder, which may be read-only or
        remote).  ``result.output_dir`` and ``result.outputs`` say where they
        went, and a ``logging`` INFO line (logger ``shbake.batch``) too.
    name : str, optional
        Output stem relative to ``output_dir`` (default: the input's file
        name without extension); outputs are ``<name>.coeffs.json``,
        ``<name>.irradiance.exr``, ``<name>.preview.png``.
    force : bool
        Redo even if the outputs are up to date.
    check : bool
        Raise the error of a failed job (:class:`shbake.errors.ShbakeError`
        with its exit code); with ``False`` return a ``failed`` result.
    **options
        ``order`` (3), ``layout``, ``layer``, ``part``, ``level``,
        ``max_pixels``, ``memory_limit`` (bytes: larger maps are read in
        blocks of rows), ``nonfinite`` ("error"), ``negative`` ("keep"),
        ``working_space``, ``window`` (none, hann, lanczos, gauss, auto...)
        and ``window_width`` (as :func:`shbake.pipeline.project_file`); ``irradiance_map``
        (``"64x32"``, ``(64, 32)`` or ``"cube:32"``), ``half`` (a half-float
        map; ``map_size`` is the same), ``preview`` (write the preview PNG: the
        source beside the irradiance, labelled, as ``shbake project --preview``).

    Returns
    -------
    BakeResult
        ``.status``, ``.output_dir``, ``.outputs`` (every requested output's
        path), ``.written``, ``.coeffs``, ``.ringing``, ``.warnings``; ``.summary()``
        is a one-line account (``sky.exr: ok: wrote sky.coeffs.json in /abs/dir``),
        logged at INFO on the ``shbake.batch`` logger, and each of
        ``.warning_lines()`` (the result is wrong: ringing, an 8-bit input...) at
        WARNING, which Python shows on stderr even without a logging set-up.
    """
    path = os.fspath(path)
    settings, outs = split_options(_canonical(options, "bake"), "bake")
    src = _local(path)
    folder = os.getcwd() if output_dir is None else _local(os.fspath(output_dir))
    stem = _stem(name) if name else _name_for(src, None)
    job = Job(src, stem, folder, settings, outs)
    res = _bake_job(job, force, catch=not check)
    _logger.info("shbake.bake: %s", res.summary())
    for line in res.warning_lines():  # never hidden: the result is wrong (logging's WARNING)
        _logger.warning("%s", line)
    return res
