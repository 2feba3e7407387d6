"""Running many jobs: :func:`run_jobs` runs planned jobs in this process, in a
local process pool or on a Dask cluster, logs each one and handles SIGINT and
SIGTERM in the driver (:class:`_Stop`) and in pool workers
(:func:`_worker_init`); :func:`bake_many` plans and runs a batch in one call;
:class:`BatchResult` is what a batch did.  The functions sent to workers
(:func:`_worker_init`, :func:`_pool_job`, :func:`_dask_job`) stay at module
level so that they pickle by name.

Without ``--jobs`` a batch runs in this process, joined by ``default_jobs() -
1`` pool workers once the rest, at the rate measured so far, would take
longer than :data:`POOL_WARMUP_SECONDS` (or from the start for 1 GiB of
inputs): :func:`_run_auto`; the figures behind it: ``docs/batch.md``,
``benchmarks/bench_batch.py``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

from shbake.batch.job import (
    NOT_STARTED,
    STATUSES,
    STOPPED,
    BakeResult,
    JobInterrupted,
    _bake_job,
)
from shbake.batch.log import LOG_NAME, _Log, _now
from shbake.batch.plan import Job, _canonical, plan_jobs
from shbake.batch.progress import _Progress
from shbake.batch.storage import _is_remote, _join, _local
from shbake.errors import OutputError, ShbakeError, UsageError
from shbake.settings import BakeSettings, OutputOptions


@dataclass
class BatchResult:
    """What a batch did: one :class:`BakeResult` per job, in job order."""

    results: list
    seconds: float = 0.0
    signum: int | None = None
    log_path: str | None = None
    mode: str = ""

    @property
    def counts(self) -> dict:
        c = dict.fromkeys(STATUSES, 0)
        for r in self.results:
            c[r.status] += 1
        return c

    @property
    def failed(self) -> list:
        return [r for r in self.results if r.status == "failed"]

    @property
    def not_started(self) -> int:
        """Interrupted jobs that never began (the next run does them)."""
        return sum(1 for r in self.results if r.status == "interrupted" and r.reason == NOT_STARTED)

    @property
    def ringing(self) -> list:
        """The ok and skipped jobs whose irradiance is negative somewhere."""
        return [r for r in self.results if r.ok and r.rings]

    @property
    def ringing_known(self) -> int:
        """The ok and skipped jobs with a ringing report: what :attr:`ringing` is out of."""
        return sum(1 for r in self.results if r.ok and r.ringing is not None)

    def _ringing_text(self) -> str:
        known = self.ringing_known
        if not known:
            return ""
        k = len(self.ringing)
        what = " (negative irradiance: min and direction in the log)" if k else ""
        unknown = sum(1 for r in self.results if r.ok) - known
        if unknown:
            what += f" ({unknown} ok or skipped without a ringing report: see the log)"
        return f"{k} of {known} ring{what}"

    @property
    def exit_code(self) -> int:
        """0 all ok or skipped; 128+signal if interrupted (130 SIGINT, 143 SIGTERM);
        else the common exit code of the failed jobs (3 bad input, 4 numerical,
        5 output) or 1 if they differ or one is an internal error."""
        if self.signum is not None or self.counts["interrupted"]:
            return 128 + int(self.signum or signal.SIGTERM)
        codes = {r.exit_code or 1 for r in self.failed}
        if not codes:
            return 0
        return codes.pop() if len(codes) == 1 else 1

    def summary(self) -> str:
        c = self.counts
        n = len(self.results)
        log = f"; log {self.log_path}" if self.log_path else ""
        ringing = self._ringing_text()
        if n and c["skipped"] == n:
            return (
                f"shbake batch: nothing to do: all {n} job(s) are up to date "
                f"(--force redoes them){'; ' + ringing if ringing else ''}{log}"
            )
        parts = [f"{c['ok']} ok", f"{c['skipped']} skipped", f"{c['failed']} failed"]
        if c["interrupted"]:
            parts.append(f"{c['interrupted']} interrupted ({self.not_started} of them not started)")
        if ringing:
            parts.append(ringing)
        rate = ""
        if c["ok"] and self.seconds > 0:
            rate = f" ({c['ok'] / self.seconds:.2f} maps/s baked)"
        warned = sum(1 for r in self.results if r.warnings)
        if warned:
            parts.append(f"{warned} with warnings (in the log)")
        return f"shbake batch: {n} job(s) in {self.seconds:.1f} s{rate}: {', '.join(parts)}{log}"


# --------------------------------------------------------------------------- workers


_worker = {"in_job": False, "signalled": False}


def _leave_soon() -> None:
    """The batch is stopping: give the results a moment to reach the driver (which then
    ends the pool), but leave even if the driver is gone (an orphan would wait forever)."""
    t = threading.Timer(3.0, os._exit, (128 + signal.SIGTERM,))
    t.daemon = True
    t.start()


def _worker_signal(signum, frame):
    if _worker["signalled"]:
        return  # already stopping (the driver forwards a signal the group also got)
    _worker["signalled"] = True
    if _worker["in_job"]:
        raise JobInterrupted(signum)
    # idle: stay a moment so that queued jobs come back "not started" rather than
    # breaking the pool (which would lose the results of the other workers)
    _leave_soon()


def _worker_init(decode_threads: int = 1) -> None:
    """Process-pool worker start: one BLAS thread each, ``decode_threads`` OpenEXR
    decode threads (the cores available / the workers), signals end the current job,
    and the worker leaves if its parent goes (:func:`_leave_with_parent`)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from shbake.io import images

    images.DECODE_THREADS = max(1, int(decode_threads))
    signal.signal(signal.SIGINT, _worker_signal)
    signal.signal(signal.SIGTERM, _worker_signal)
    t = threading.Thread(
        target=_leave_with_parent, args=(os.getppid(),), name="shbake-parent", daemon=True
    )
    t.start()


def _leave_with_parent(ppid: int) -> None:
    """End this worker once its parent (the forkserver, which ends with the driver) is
    gone: an idle worker of a driver that died (killed, or exited while a pool it no
    longer needed was still starting) would otherwise wait on its queue forever.
    A running job ends first (its files complete, or removed if it was signalled);
    queued ones come back "not started"; the last result gets 3 s to be sent."""
    while os.getppid() == ppid:
        time.sleep(1.0)
    _worker["signalled"] = True
    while _worker["in_job"]:
        time.sleep(0.2)
    time.sleep(3.0)
    os._exit(128 + signal.SIGTERM)


def _pool_job(job: Job, force: bool) -> BakeResult:
    """The function a process-pool worker runs."""
    if _worker["signalled"]:
        return _interrupted(job, signal.SIGTERM, NOT_STARTED)
    _worker["in_job"] = True
    try:
        return _bake_job(job, force, measure=True)
    finally:
        _worker["in_job"] = False
        if _worker["signalled"]:
            _leave_soon()


def _dask_job(job: Job, force: bool) -> BakeResult:
    """The function a Dask worker runs (in a worker thread: no signal handling)."""
    return _bake_job(job, force, measure=True)


def _interrupted(job: Job, signum: int, why: str) -> BakeResult:
    return BakeResult(
        input=job.input,
        status="interrupted",
        outputs=job.outputs,
        error=f"{job.input}: interrupted by {signal.Signals(signum).name} ({why})",
        exit_code=128 + signum,
        reason=why,
    )


def _cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_jobs() -> int:
    """At most this many processes bake when ``--jobs`` is not given: the CPUs
    available to this process (this one plus up to ``default_jobs() - 1`` pool
    workers; how many join, and when, is decided while the batch runs:
    :func:`_run_auto`).

    Measured on 2 cores (``benchmarks/bench_batch.py``, ``docs/batch.md``):
    two bakers beat one for 1K and 4K maps alike, although a pool worker
    decodes with one thread where ``--jobs 1`` decodes with both (hashing,
    projection and writing are single-threaded), on an idle machine and with
    CPU-bound processes beside them (the scheduler shares the CPUs by
    runnable threads); what a pool costs is its start-up (0.4 s), more than
    it gains on a batch of a few tenths of a second.  Hence: one baker per
    CPU, this process first, the workers once the batch is long enough.
    """
    return _cpus()


#: Without ``--jobs``: pool workers are started in the background once the rest
#: of the batch would take longer than this in this process: a pool takes
#: about this long to start (0.4 s measured cold, forkserver included), so one
#: started for a shorter rest would be up too late to take a job.
POOL_WARMUP_SECONDS = 0.5

#: Without ``--jobs``: pool workers are started with the batch, before any job
#: is measured, when its local inputs hold at least this many bytes: at 1 GB/s
#: (faster than one core hashes and decodes EXR; 0.33 GB/s measured here) that
#: is a second of work at the least, well over :data:`POOL_WARMUP_SECONDS`.
EAGER_POOL_BYTES = 1 << 30


def _decode_threads(workers: int) -> int:
    """OpenEXR decode threads per pool worker: the cores shared out (at least 1)."""
    return max(1, _cpus() // max(1, workers))


def _pool_context():
    """``forkserver`` where it exists (POSIX), else ``spawn``.

    Workers are never forked from the driver, which may hold threads (a
    progress bar, a Dask client, OpenEXR/OpenBLAS thread pools, an Airflow
    worker's threads) whose locks a fork would copy in a held state; the
    forkserver is a small process started once, which imports numpy, OpenEXR
    and shbake (once), so each worker starts faster than with ``spawn`` and
    inherits nothing of the driver's memory.
    """
    import multiprocessing as mp

    try:
        ctx = mp.get_context("forkserver")
    except ValueError:  # pragma: no cover - Windows
        return mp.get_context("spawn")
    # the server imports these once; each worker then starts without importing
    # numpy, OpenEXR and shbake (no effect if the server already runs)
    ctx.set_forkserver_preload(["__main__", "shbake.batch", "shbake.pipeline", "OpenEXR"])
    return ctx


# --------------------------------------------------------------------------- the driver


class _Stop:
    """SIGINT/SIGTERM handling of the driver (main thread only)."""

    def __init__(self):
        self.signum = None
        self.in_job = False  # in-process mode: a job is running in this thread
        self.on_signal = None  # called once, on the first signal
        self.saved = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.saved[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        for s, h in self.saved.items():
            signal.signal(s, h)
        return False

    def _handler(self, signum, frame):
        first = self.signum is None
        if first:
            self.signum = signum
            if self.on_signal:
                self.on_signal(signum)
            if self.in_job:
                raise JobInterrupted(signum)

    @property
    def stopped(self) -> bool:
        return self.signum is not None


def run_jobs(
    jobs: list[Job],
    *,
    n_jobs: int | None = None,
    scheduler: str | None = None,
    client=None,
    force: bool = False,
    log_path: str | None = None,
    progress: bool = False,
    echo_failures: bool = False,
    echo_warnings: bool = False,
    on_result=None,
) -> BatchResult:
    """Run planned jobs in this process, a process pool or on Dask; log each one.

    ``n_jobs`` is the pool size (1 runs in this process; default: in this
    process, joined by ``default_jobs() - 1`` pool workers once the rest is
    long enough: :func:`_run_auto`);
    ``scheduler`` (an address such as ``tcp://host:8786``) or ``client`` (a
    ``distributed.Client``) runs the jobs on Dask instead.
    ``progress`` shows a bar (terminal) or periodic lines on stderr,
    ``echo_failures`` one line per failed job, ``echo_warnings`` one line per
    warning that a baked job's result is wrong (:meth:`BakeResult.warning_lines`:
    ringing, an 8-bit input, a missed tolerance...); ``on_result(result)`` is
    called in the driver as each job ends.  SIGINT and SIGTERM (when called
    from the main thread) stop the batch: nothing more is submitted, running
    jobs are ended (their temporary files removed), the jobs not done are
    logged as ``interrupted`` (``reason`` ``not started`` for those that
    never began) and the result's ``signum`` is set.
    """
    t0 = time.perf_counter()
    _not_while_bootstrapping()
    on_dask = bool(scheduler) or client is not None
    auto = n_jobs is None and not on_dask
    n_jobs = default_jobs() if n_jobs is None else int(n_jobs)
    if n_jobs < 1:
        raise UsageError("--jobs must be at least 1")
    results: dict[int, BakeResult] = {}
    started: set[int] = set()  # submitted or begun: not "not started" when stopped
    log = _Log(log_path)
    prog = _Progress(len(jobs), progress, echo_failures, warnings=echo_warnings)
    if on_dask:
        mode = f"dask {scheduler or getattr(client, 'scheduler', '') or ''}".strip()
    elif n_jobs == 1 or len(jobs) <= 1 or (auto and len(jobs) < 4):
        mode = "in-process"  # (auto: the pool would be up for at most one job)
    elif auto:
        mode = f"in-process, joined by up to {n_jobs - 1} pool worker(s) when worth it"
    else:
        mode = f"process pool of {min(n_jobs, len(jobs))}"
    state = {"mode": mode}
    log.write(
        {
            "event": "start",
            "time": _now(),
            "jobs": len(jobs),
            "mode": mode,
            "force": force,
            "pid": os.getpid(),
            "host": socket.gethostname(),
        }
    )

    def done(i: int, res: BakeResult) -> None:
        results[i] = res
        log.write(res.log_record())
        prog.update(res)
        if on_result:
            on_result(res)

    def to_pool(first: int, workers: int, estimate: float | None) -> None:
        state["mode"] = f"in-process, joined by {workers} pool worker(s) from job {first + 1}"
        log.write(
            {
                "event": "pool",
                "time": _now(),
                "workers": workers,
                "from_job": first + 1,
                "rest_in_process_s": None if estimate is None else round(estimate, 3),
            }
        )

    todo = list(range(len(jobs)))
    stop = _Stop()
    try:
        with stop:
            if on_dask:
                _run_dask(jobs, todo, force, scheduler, client, stop, done, started)
            elif mode == "in-process":
                _run_here(jobs, todo, force, stop, done, started)
            elif auto:
                _run_auto(jobs, force, n_jobs, stop, done, started, to_pool, state)
            else:
                _run_pool(jobs, todo, force, min(n_jobs, len(jobs)), stop, done, started)
        signum = stop.signum or signal.SIGTERM
        for i, job in enumerate(jobs):  # not started, or not finished when stopped
            if i not in results:
                why = "not finished" if i in started else NOT_STARTED
                done(i, _interrupted(job, signum, why))
    finally:
        prog.close()
        batch = BatchResult(
            [results[i] for i in sorted(results)],
            time.perf_counter() - t0,
            stop.signum,
            log_path,
            state["mode"],
        )
        c = batch.counts
        log.write(
            {
                "event": "end",
                "time": _now(),
                "seconds": round(batch.seconds, 3),
                **c,
                "not_started": batch.not_started,
                "ringing": len(batch.ringing),
                "ringing_of": batch.ringing_known,
                "mode": batch.mode,
                "exit_code": batch.exit_code,
                "signal": signal.Signals(stop.signum).name if stop.signum else None,
            }
        )
        log.close()
    return batch


def _run_one_here(job: Job, force: bool, stop: _Stop) -> BakeResult:
    stop.in_job = True
    try:
        return _bake_job(job, force, measure=True)
    except JobInterrupted as e:  # between the job's own handlers
        return _interrupted(job, e.signum, STOPPED)
    finally:
        stop.in_job = False


def _run_here(jobs, todo, force, stop: _Stop, done, started) -> None:
    for i in todo:
        if stop.stopped:
            return
        started.add(i)
        done(i, _run_one_here(jobs[i], force, stop))


def _pid() -> int:
    time.sleep(0.01)  # long enough for every started worker to take one
    return os.getpid()


def _make_pool(workers: int, decode_threads: int | None = None):
    from concurrent.futures import ProcessPoolExecutor

    threads = _decode_threads(workers) if decode_threads is None else decode_threads
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=_pool_context(),
        initializer=_worker_init,
        initargs=(threads,),
    )


def _end_pool(pool, stopped: bool) -> None:
    """Shut a pool down; when the batch was stopped, no worker outlives it."""
    procs = list(getattr(pool, "_processes", {}).values())
    if stopped:
        _signal_workers(pool)
    pool.shutdown(wait=not stopped, cancel_futures=True)
    if stopped:
        end = time.monotonic() + 5.0
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.join(max(0.0, end - time.monotonic()))
                if proc.is_alive():
                    proc.kill()


def _stopping(stop: _Stop, exc: BaseException, grace: float = 2.0) -> bool:
    """Whether the batch is stopping, allowing ``grace`` seconds for a signal to arrive
    when ``exc`` is a broken pool: a signal sent to the whole process group ends the
    forkserver too, which breaks the pool (its status pipes close) before the driver's
    own handler may have run (the driver may be inside a decode, holding the GIL)."""
    from concurrent.futures.process import BrokenProcessPool

    if stop.stopped or not isinstance(exc, BrokenProcessPool):
        return stop.stopped
    end = time.monotonic() + grace
    while not stop.stopped and time.monotonic() < end:
        time.sleep(0.05)
    return stop.stopped


def _signal_workers(pool) -> None:
    """SIGTERM to a pool's workers: each ends its current job (or leaves, when idle)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(Exception):
            os.kill(proc.pid, signal.SIGTERM)


#: How long :meth:`_Warmup.close` waits, at most, for a pool whose workers are being
#: started (milliseconds once the forkserver runs: see :class:`_Warmup`).
POOL_START_TIMEOUT = 30.0


def _noop() -> None:
    """What the forkserver's first process runs (module level: pickled by name)."""


def _start_forkserver(ctx) -> None:
    """Start the forkserver and wait until it serves, through a process that holds nothing
    of this one (no queue, no semaphore): the server imports numpy, OpenEXR and shbake
    before it forks anything, so this is nearly all of a pool's start-up.  A batch may
    end, and this process exit, at any point of it without a worker failing (the
    process, if forked, runs :func:`_noop` alone).  Nothing to do for ``spawn``."""
    if ctx.get_start_method() != "forkserver":
        return
    p = ctx.Process(target=_noop, name="shbake-forkserver-start", daemon=True)
    p.start()
    p.join()
    with contextlib.suppress(ValueError):
        p.close()


class _Warmup:
    """A process pool started in a helper thread while this process bakes on.

    Starting a pool takes a few tenths of a second, nearly all of it in
    other processes, on CPUs this process does not use: the driver's helper
    thread only waits on a socket.  It goes in two stages:

    1. ``server``: the forkserver is started and waited for
       (:func:`_start_forkserver`); this is the slow part, and it involves no
       pool, so the batch never waits for it: a batch that ends meanwhile marks
       the warm-up abandoned and the thread stops after it;
    2. ``pool``: the pool is made and each worker runs a no-op (a few
       milliseconds each, the server being up).  A worker starts by unpickling
       the pool's queues, whose semaphores this process unlinks when the pool is
       shut down or the process exits: a worker still starting then dies with
       a ``FileNotFoundError`` traceback on stderr.  So :meth:`close` waits for
       this stage to end (at most :data:`POOL_START_TIMEOUT`) before the pool
       is ended, and the batch never returns with a worker half started.

    ``ready`` is set once every worker has run the no-op (or the start failed:
    ``error``, or it was abandoned before the pool was made).
    """

    def __init__(self, workers: int, decode_threads: int, on_ready=None):
        self.workers = workers
        self.pool = None
        self.error = None
        self.ready = threading.Event()
        self.lock = threading.Lock()
        self.abandoned = False
        self.stage = "server"  # then "pool", then "done"
        self.on_ready = on_ready  # called in the start thread once up (takes the pool or not)
        self.thread = threading.Thread(
            target=self._start, args=(decode_threads,), name="shbake-pool-start", daemon=True
        )
        self.thread.start()

    def _start(self, decode_threads: int) -> None:
        pool = None
        try:
            _start_forkserver(_pool_context())
            with self.lock:
                if not self.abandoned:
                    self.stage = "pool"
            if self.stage == "pool":
                pool = _make_pool(self.workers, decode_threads)
                pids = set()
                for _ in range(100):  # until every worker has run one (is past its start)
                    futures = [pool.submit(_pid) for _ in range(self.workers)]
                    pids |= {f.result() for f in futures}
                    if len(pids) >= self.workers:
                        break
        except BaseException as e:  # noqa: BLE001 - reported by the driver
            self.error = e
        with self.lock:
            self.pool = pool
            self.stage = "done"
            self.ready.set()
            abandoned = self.abandoned
        if abandoned:
            pool = self.take()
            if pool is not None:  # nobody wants it any more
                _end_pool(pool, False)
        elif self.on_ready is not None:
            self.on_ready(self)

    def take(self):
        """The pool, now owned by the caller."""
        with self.lock:
            pool, self.pool = self.pool, None
        return pool

    def close(self, stopped: bool = False) -> None:
        """Stop the pool if nobody took it.  While the forkserver starts nothing waits
        (the thread stops after it); while the workers start, this waits for them and
        the thread ends the pool, so no worker is left half started."""
        with self.lock:
            self.abandoned = True
            starting = self.stage == "pool"
        if starting and threading.current_thread() is not self.thread:
            self.thread.join(POOL_START_TIMEOUT)
        pool = self.take()
        if pool is not None:
            _end_pool(pool, stopped)


class _Helpers:
    """Pool workers that take jobs from the batch's queue beside this process.

    A feeder thread keeps each worker busy with one job, taken from
    ``pending`` (shared with the driver, under ``lock``) as the worker's
    last one ends, and puts ``(index, result)`` on ``results`` for the
    driver, which alone logs them.  When the batch is stopped it submits
    nothing more and waits (at most 10 s) for the jobs running; if the pool
    breaks (a worker died) it fails the jobs it had and stops helping.
    """

    def __init__(self, pool, workers, jobs, force, pending, lock, started, stop, results):
        self.pool, self.workers, self.jobs, self.force = pool, workers, jobs, force
        self.pending, self.lock, self.started, self.stop = pending, lock, started, stop
        self.results = results
        self.thread = threading.Thread(target=self._feed, name="shbake-helpers", daemon=True)
        self.thread.start()

    def _feed(self) -> None:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        inflight, deadline = {}, None
        try:
            while True:
                if not self.stop.stopped:
                    with self.lock:
                        while self.pending and len(inflight) < self.workers:
                            i = self.pending.popleft()
                            try:
                                f = self.pool.submit(_pool_job, self.jobs[i], self.force)
                            except BaseException:
                                self.pending.appendleft(i)  # the driver will do it
                                raise
                            self.started.add(i)
                            inflight[f] = i
                elif deadline is None:
                    deadline = time.monotonic() + 10.0
                if not inflight or (deadline is not None and time.monotonic() > deadline):
                    return
                finished, _ = wait(list(inflight), timeout=0.1, return_when=FIRST_COMPLETED)
                for f in finished:
                    i = inflight.pop(f)
                    exc = f.exception()
                    if exc is None:
                        self.results.put((i, f.result()))
                    elif _stopping(self.stop, exc):
                        why = "its worker was stopped"
                        self.results.put((i, _interrupted(self.jobs[i], self.stop.signum, why)))
                    else:
                        self.results.put((i, _failed(self.jobs[i], exc)))
                        if isinstance(exc, BrokenProcessPool):
                            raise exc
        except BaseException as e:  # noqa: BLE001 - the pool broke: the driver carries on
            for i in inflight.values():
                self.results.put((i, _failed(self.jobs[i], e)))
            inflight.clear()

    @property
    def busy(self) -> bool:
        return self.thread.is_alive()

    def close(self) -> None:
        self.thread.join(15.0)
        _end_pool(self.pool, self.stop.stopped)


def _run_auto(jobs, force, workers: int, stop: _Stop, done, started, to_pool, state) -> None:
    """The jobs in this process, joined by ``workers - 1`` pool workers when worth it.

    After each job the rest is estimated at the mean wall time of the last
    three jobs (after the first alone: half its time, :func:`_per_job`)
    times the jobs left.  When it exceeds :data:`POOL_WARMUP_SECONDS` a pool
    is started in the background (:class:`_Warmup`) while this process bakes
    on; a batch whose local inputs hold :data:`EAGER_POOL_BYTES` or more
    starts it with its first job.  Once the pool is up, if two jobs still
    wait, its workers take jobs from the same queue (:class:`_Helpers`) until
    it is empty; else the pool is stopped.  This process never waits for the
    forkserver to start (a warm-up still at it when the batch ends stops after
    it), only, at the end of the batch, for workers being started (milliseconds:
    :class:`_Warmup`), and never stops baking: a short batch is ``--jobs 1``.
    Every baker decodes with (CPUs / bakers) threads: the workers from their
    start, this process (unless ``shbake.io.images.DECODE_THREADS`` is set) from
    when they join, every core before.
    """
    import queue

    from shbake.io import images

    lock = threading.Lock()  # the queue of jobs, shared with the helpers' feeder
    pending = deque(range(len(jobs)))
    results = queue.SimpleQueue()  # (index, result) or ("pool", to_pool's arguments)
    recent = deque(maxlen=3)
    own_threads = images.DECODE_THREADS
    box = {"helpers": None, "closed": False, "why": _TOO_SHORT}
    box_lock = threading.Lock()

    def adopt(warm: _Warmup) -> bool:
        """Give the started pool's workers the queue (once, from either thread), or not."""
        with box_lock, lock:
            left = len(pending)
            if box["closed"] or box["helpers"] is not None:
                return False
            if warm.error is not None:
                box["why"] = f"the pool did not start: {type(warm.error).__name__}: {warm.error}"
                return False
            if left < 2:
                box["why"] = "the pool was up with fewer than 2 jobs left"
                return False
            n = warm.workers
            pool = warm.take()
            stop.on_signal = lambda signum: _signal_workers(pool)
            per_job = _per_job(recent, first_job) if first_job is not None else None
            rest = None if per_job is None else left * per_job
            results.put(("pool", (len(jobs) - left, n, rest)))
            box["helpers"] = _Helpers(pool, n, jobs, force, pending, lock, started, stop, results)
            if own_threads is None:  # from now on, decode with this process's share
                images.DECODE_THREADS = max(1, _cpus() // (n + 1))
            return True

    def adopt_or_close(warm: _Warmup) -> None:  # (eager: in the start thread, when up)
        if not adopt(warm):
            warm.close()

    def drain(block: bool = False) -> None:
        while True:
            try:
                i, res = results.get(timeout=0.1) if block else results.get_nowait()
            except queue.Empty:
                return
            if i == "pool":
                to_pool(*res)
            else:
                done(i, res)
            block = False

    warm = lazy = first_job = None  # warm: the pool started (lazy: by this loop)
    t_start = t_end = time.monotonic()
    if workers >= 2 and len(jobs) >= 2 * workers and _input_bytes(jobs) >= EAGER_POOL_BYTES:
        warm = _Warmup(workers - 1, max(1, _cpus() // workers), adopt_or_close)
    try:
        while not stop.stopped:
            drain()
            if lazy is not None and lazy.ready.is_set():
                if not adopt(lazy):
                    lazy.close()
                lazy = None
            with lock:
                i = pending.popleft() if pending else None
                if i is not None:
                    started.add(i)
            if i is None:
                break
            done(i, _run_one_here(jobs[i], force, stop))
            now = time.monotonic()
            if first_job is None:
                first_job = now - t_start
            else:
                recent.append(now - t_end)
            t_end = now
            if warm is not None or workers < 2:
                continue
            with lock:
                left = len(pending)
            if left >= 2 and left * _per_job(recent, first_job) > POOL_WARMUP_SECONDS:
                bakers = min(workers, left // 2 + 1)  # two jobs a worker at least
                warm = lazy = _Warmup(bakers - 1, max(1, _cpus() // bakers))
        with box_lock:
            box["closed"] = True  # no pool joins from now on
        helpers = box["helpers"]
        while helpers is not None and (helpers.busy or not results.empty()):
            drain(block=True)  # the workers' last jobs
        drain()
        if helpers is None:
            if warm is not None and box["why"] == _TOO_SHORT:
                box["why"] = "the batch ended before the pool was up"
            state["mode"] = f"in-process (no pool: {box['why']})"
    finally:
        with box_lock:
            box["closed"] = True
        stop.on_signal = None
        images.DECODE_THREADS = own_threads
        if box["helpers"] is not None:
            box["helpers"].close()
        drain()
        if warm is not None:
            warm.close(stop.stopped)


_TOO_SHORT = "the rest was too short"


def _input_bytes(jobs) -> int:
    """The bytes of the batch's local inputs (remote ones and patterns count 0)."""
    total = 0
    for job in jobs:
        with contextlib.suppress(OSError, ValueError):
            if not _is_remote(job.input) and "{face}" not in job.input:
                total += os.path.getsize(job.input)
    return total


def _per_job(recent, first: float) -> float:
    """The expected wall time of a job in this process: the mean of the last ones, or,
    after the first alone, half of it (it pays the imports and OpenEXR's first decode:
    2 to 3 times a later job, measured for 1K and 4K maps)."""
    return sum(recent) / len(recent) if recent else first / 2


def _run_pool(jobs, todo, force, workers: int, stop: _Stop, done, started, pool=None) -> None:
    """Run ``todo`` (indices into ``jobs``) on a process pool (``pool``, or a new one)."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    def make():
        return _make_pool(workers)

    pool = pool or make()

    def forward(signum):  # the driver was signalled: end the workers' current jobs
        _signal_workers(pool)

    stop.on_signal = forward
    pending = deque(todo)
    inflight = {}
    window = 2 * workers
    deadline = None
    fresh = True  # no job submitted to this pool yet
    try:
        while pending or inflight:
            while pending and len(inflight) < window and not stop.stopped:
                i = pending.popleft()
                try:
                    inflight[pool.submit(_pool_job, jobs[i], force)] = i
                except (BrokenProcessPool, RuntimeError) as e:
                    pending.appendleft(i)
                    if fresh:  # a new pool that cannot start: it never will
                        raise _cannot_start(e) from None
                    break
                started.add(i)
                fresh = False
            if stop.stopped:
                for f in list(inflight):
                    if f.cancel():  # still queued in the driver: never began
                        j = inflight.pop(f)
                        done(j, _interrupted(jobs[j], stop.signum, NOT_STARTED))
                deadline = deadline or time.monotonic() + 10.0
                if not inflight or time.monotonic() > deadline:
                    break
            if not inflight:
                if pending and not stop.stopped:  # the pool broke: start another
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool, fresh = make(), True
                continue
            finished, _ = wait(list(inflight), timeout=0.25, return_when=FIRST_COMPLETED)
            broke = False
            for f in finished:
                i = inflight.pop(f)
                if f.cancelled():
                    continue
                exc = f.exception()
                if exc is None:
                    done(i, f.result())
                elif _stopping(stop, exc):
                    done(i, _interrupted(jobs[i], stop.signum, "its worker was stopped"))
                else:
                    broke = broke or isinstance(exc, BrokenProcessPool)
                    done(i, _failed(jobs[i], exc))
            if broke and not stop.stopped:
                # a worker died (killed by the OS, out of memory?): fail the jobs it
                # took down, carry on with a new pool
                for f in list(inflight):
                    j = inflight.pop(f)
                    done(j, _failed(jobs[j], BrokenProcessPool()))
                pool.shutdown(wait=False, cancel_futures=True)
                pool = make()
    finally:
        stop.on_signal = None
        if stop.stopped:
            for f in list(inflight):
                f.cancel()
        _end_pool(pool, stop.stopped)


_MAIN_GUARD = (
    "a script that calls bake_many() must do so under `if __name__ == '__main__':` "
    "(worker processes import the script: without the guard each would run the batch again)"
)


def _not_while_bootstrapping() -> None:
    """Refuse to run while a worker process imports the main script (a script
    without the ``if __name__ == '__main__':`` guard), as multiprocessing does."""
    import multiprocessing

    if getattr(multiprocessing.current_process(), "_inheriting", False):
        raise UsageError(f"a batch started while a worker process was starting: {_MAIN_GUARD}")


def _cannot_start(exc: BaseException) -> ShbakeError:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    hint = f"; {_MAIN_GUARD}" if "bootstrapping" in msg or "__main__" in msg else ""
    return UsageError(f"cannot start the worker processes ({msg}){hint}")


def _failed(job: Job, exc: BaseException) -> BakeResult:
    from concurrent.futures.process import BrokenProcessPool

    if isinstance(exc, BrokenProcessPool):
        msg = (
            f"{job.input}: the worker process died (killed by the OS, out of memory? "
            "or it could not start: its error is on stderr)"
        )
    elif isinstance(exc, ShbakeError):
        msg = str(exc)
    else:
        msg = f"{job.input}: {type(exc).__name__}: {exc}"
    return BakeResult(
        input=job.input,
        status="failed",
        outputs=job.outputs,
        error=msg,
        exit_code=getattr(exc, "exit_code", 1),
    )


def _run_dask(jobs, todo, force, scheduler, client, stop: _Stop, done, started) -> None:
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed: pip install 'shbake[dask]'") from None
    own = client is None
    if own:
        try:
            client = Client(scheduler, set_as_default=False, timeout="20s")
        except OSError as e:
            raise UsageError(f"cannot reach the Dask scheduler at {scheduler} ({e})") from None
    try:
        threads = sum(client.nthreads().values()) or 1
        window = 2 * threads
        pending = deque(todo)
        inflight = {}
        while pending or inflight:
            while pending and len(inflight) < window and not stop.stopped:
                i = pending.popleft()
                f = client.submit(_dask_job, jobs[i], force, pure=False, retries=0)
                inflight[f] = i
                started.add(i)
            if stop.stopped:
                client.cancel(list(inflight))
                for f in list(inflight):
                    j = inflight.pop(f)
                    # queued or running on the cluster: a running task may still finish
                    done(j, _interrupted(jobs[j], stop.signum, "cancelled"))
                return
            finished = [f for f in inflight if f.done()]
            if not finished:
                time.sleep(0.02)
            for f in finished:
                i = inflight.pop(f)
                if f.status == "finished":
                    done(i, f.result())
                else:
                    exc = f.exception() if f.status == "error" else RuntimeError(f.status)
                    done(i, _failed(jobs[i], exc))
    finally:
        if own:
            client.close()


def bake_many(
    inputs,
    output_dir: str,
    *,
    base: str | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    client=None,
    force: bool = False,
    log: bool | str = True,
    progress: bool = False,
    echo_failures: bool = False,
    echo_warnings: bool = False,
    settings: BakeSettings | None = None,
    outputs: OutputOptions | None = None,
    **options,
) -> BatchResult:
    """Bake many maps into ``output_dir``, mirroring their folder tree.

    Parameters
    ----------
    inputs : iterable
        Paths or URLs, or dicts ``{"input": path, "output": stem, **options}``
        (per-job options, as in a manifest line).
    output_dir : str
        The output folder (created when missing); local, ``file://`` or fsspec URL.
    base : str, optional
        The folder the output names are relative to (default: the common
        folder of the inputs).
    jobs : int, optional
        Local worker processes (1 runs in this process; default: in this
        process, joined by one pool worker per CPU but one once the rest is
        long enough to gain from them; ``docs/batch.md``).
    scheduler, client : optional
        A Dask scheduler address, or a ``distributed.Client``: run on Dask.
    force : bool
        Redo jobs whose outputs are up to date.
    log : bool or str
        Append to ``<output_dir>/shbake-batch.jsonl`` (True), another path, or no log.
    progress, echo_failures, echo_warnings : bool
        Show progress on stderr; print one line per failed job; print one line per
        warning that a baked job's result is wrong (ringing, an 8-bit input, a missed
        ``--tolerance``...: :meth:`BakeResult.warning_lines`; ``shbake batch`` does,
        also with ``--quiet``).  Either way they are in the log and the results.
    settings, outputs : optional
        Defaults for every job (:class:`shbake.settings.BakeSettings`,
        :class:`shbake.settings.OutputOptions`); ``**options`` (the options of
        :func:`bake`, by name) are applied on top, and per-job options on top
        of those.

    Returns
    -------
    BatchResult
        ``.results`` in input order, ``.counts``, ``.exit_code``, ``.summary()``.
        Failed jobs do not raise.
    """
    entries = []
    for e in inputs:
        e = dict(e) if isinstance(e, dict) else {"input": os.fspath(e)}
        if base is not None:
            e.setdefault("base", os.fspath(base))
        entries.append(e)
    defaults = (settings or BakeSettings()).as_mapping()
    defaults.update((outputs or OutputOptions()).as_mapping())
    planned = plan_jobs(entries, output_dir, {**defaults, **_canonical(options, "bake_many")})
    out = _local(os.fspath(output_dir))
    log_path = (_join(out, LOG_NAME) if log is True else os.fspath(log)) if log else None
    if not _is_remote(out):
        try:
            os.makedirs(out, exist_ok=True)
        except OSError as e:
            raise OutputError(f"{out}: cannot make the output folder ({e.strerror or e})") from None
    return run_jobs(
        planned,
        n_jobs=jobs,
        scheduler=scheduler,
        client=client,
        force=force,
        log_path=log_path,
        progress=progress,
        echo_failures=echo_failures,
        echo_warnings=echo_warnings,
    )
