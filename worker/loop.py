"""The job loop: claim, run the handler, store fenced, retry, dead-letter, graceful stop.

One :class:`Worker` is one process running jobs one at a time (the pipeline is CPU-bound, so
parallelism is processes: :func:`run_pool` starts N of them and restarts any that crash).

Per job:

1. :func:`app.db.queue.claim` takes a lease (attempt counted).
2. A heartbeat thread renews the lease every ``heartbeat_s`` while the handler runs.
3. The handler (default :func:`worker.jobs.run_job`, dispatching on the job kind) computes
   outside any transaction and returns a ``store(session)`` callable.
4. One transaction: fenced :func:`app.db.queue.complete`, then ``store(session)`` (results and
   the after-result hooks). A worker whose lease was lost writes nothing.
5. A handler exception is recorded with :func:`app.db.queue.fail` (backoff, or dead after
   ``max_attempts``); :class:`worker.jobs.PermanentJobError` goes straight to dead.

Every job ends with one JSON log line (``event="job"``: job id, passage id, status, attempt,
seconds, worker). Database outages are survived: every database call is retried with capped
exponential backoff; a completion that cannot reach the database before the lease runs out
is abandoned (the job will be reclaimed and re-run, never lost).

Limits (``job_timeout_s``, ``job_memory_mb``; see :mod:`worker.executor`): unless both are
0, the handler and the completion run in a forked executor process with ``RLIMIT_DATA``; the
worker keeps the heartbeat, SIGKILLs the executor at the time limit, and records a killed,
crashed or out-of-memory job as a failed attempt ("job exceeded 120 s time limit", "job
exceeded 2048 MB memory limit"), retried or dead like any failure. The worker goes on.

Signals: the first SIGTERM/SIGINT finishes the current job and exits; a second one releases
the current job (attempt not counted) and exits at once.
"""

from __future__ import annotations

import importlib
import json
import logging
import multiprocessing as mp
import os
import random
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.session import make_engine, make_session_factory, reader
from worker.executor import Executor, ExecutorDiedError, JobTimeoutError, SharedFloat
from worker.threads import single_threaded_math

log = logging.getLogger("crossmon.worker")

StoreFn = Callable[[Session], None]
Handler = Callable[["JobContext"], StoreFn | None]


@dataclass
class WorkerConfig:
    """How a worker runs. Times in seconds."""

    database_url: str
    store_dir: str | None = None  # raw file store (None: from settings)
    handler: str = "worker.jobs:run_job"  # "module:function" returning a store callable
    lease_s: float = 60.0
    heartbeat_s: float | None = None  # default lease_s / 3
    poll_s: float = 0.5  # idle wait between claims (jittered)
    retry_base_s: float = 2.0  # job retry backoff (see app.db.queue.backoff_s)
    retry_cap_s: float = 600.0
    db_retry_max_s: float = 5.0  # cap of the wait between attempts to reach the database
    exit_when_idle: bool = False  # exit once no job is runnable (batch runs, tests, bench)
    max_jobs: int | None = None  # exit after this many jobs
    worker_id: str | None = None
    parent_pid: int | None = None  # pool children stop when their parent is gone
    job_timeout_s: float = 120.0  # wall time of one job (compute + store), then SIGKILL; 0: none
    job_memory_mb: int = 2048  # RLIMIT_DATA of the job process, MB; 0: none
    extra: dict[str, Any] = field(default_factory=dict)  # free-form, passed to handlers

    @property
    def heartbeat_interval_s(self) -> float:
        return self.heartbeat_s if self.heartbeat_s is not None else self.lease_s / 3.0

    @property
    def sweep_interval_s(self) -> float:
        """How often a busy worker looks for expired leases (an idle one does at every poll).

        A lost worker's job is thus re-run at most ``lease_s + sweep_interval_s`` after its
        last heartbeat."""
        return min(5.0, self.lease_s / 4.0)

    @property
    def isolated(self) -> bool:
        """Jobs run in a forked executor process (a limit is set)."""
        return self.job_timeout_s > 0 or self.job_memory_mb > 0


@dataclass
class JobContext:
    """What a handler gets: the claimed job and the worker's resources."""

    job: queue.ClaimedJob
    engine: Engine
    session_factory: sessionmaker[Session]
    config: WorkerConfig
    worker_id: str
    resources: dict[str, Any]  # per-worker cache (file store, reference sets, ...)
    read_session_factory: sessionmaker[Session] | None = None  # read-only (BEGIN DEFERRED)

    def reading(self) -> Session:
        """A session for reads only (never takes SQLite's write lock)."""
        return (self.read_session_factory or self.session_factory)()


class _StopNow(BaseException):
    """Raised in the main thread by a second stop signal."""


def _log(event: str, **fields: Any) -> None:
    log.info(json.dumps({"event": event, **fields}, default=str, separators=(",", ":")))


def configure_logging(level: int = logging.INFO) -> None:
    """One JSON object per line on stderr (idempotent)."""
    if any(getattr(h, "_crossmon", False) for h in log.handlers):
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._crossmon = True  # type: ignore[attr-defined]
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False


def load_handler(spec: str) -> Handler:
    """Import ``"module:function"``; call the module's ``warm_up()`` if it has one."""
    module_name, _, name = spec.partition(":")
    if not name:
        raise ValueError(f"handler must be 'module:function', got {spec!r}")
    module = importlib.import_module(module_name)
    warm_up = getattr(module, "warm_up", None)
    if callable(warm_up):
        warm_up()
    return getattr(module, name)


class _Heartbeat(threading.Thread):
    """Renews the lease until stopped; sets ``lost`` when the database refuses."""

    def __init__(
        self, worker: Worker, job: queue.ClaimedJob, shared: SharedFloat | None = None
    ) -> None:
        super().__init__(name=f"heartbeat-{job.id}", daemon=True)
        self.worker, self.job, self.shared = worker, job, shared
        self.halt = threading.Event()
        self.lost = threading.Event()
        # Our own conservative view of when the lease ends (local monotonic clock).
        self.valid_until = time.monotonic() + worker.config.lease_s

    @property
    def valid_until(self) -> float:
        return self._valid_until

    @valid_until.setter
    def valid_until(self, value: float) -> None:
        # Mirrored in shared memory for the executor, whose completion must stop retrying
        # when the lease ends (CLOCK_MONOTONIC is the same in both processes).
        self._valid_until = value
        if self.shared is not None:
            self.shared.set(value)

    def run(self) -> None:
        cfg = self.worker.config
        while not self.halt.wait(cfg.heartbeat_interval_s):
            started = time.monotonic()
            try:
                ok = queue.heartbeat(self.worker.engine, self.job, cfg.lease_s)
            except DBAPIError as exc:
                _log("heartbeat_error", job_id=self.job.id, error=_short(exc))
                continue
            if not ok:
                self.lost.set()
                _log("lease_lost", job_id=self.job.id, worker=self.worker.worker_id)
                return
            self.valid_until = started + cfg.lease_s

    def stop(self) -> None:
        self.halt.set()
        if self.is_alive() and self is not threading.current_thread():
            self.join(timeout=5)


def is_transient(exc: DBAPIError) -> bool:
    """An outage (connection lost or refused, server restarting, SQLite busy), not a bug."""
    return bool(exc.connection_invalidated) or isinstance(exc, OperationalError | InterfaceError)


def _short(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:500]


def _engine_options(config: WorkerConfig) -> dict[str, Any]:
    """Engine options of a worker.

    PostgreSQL: a worker session left idle inside a transaction (process paused or stuck
    mid-transaction) is ended by the server after one lease, so the job's row lock cannot
    outlive the lease and block the takeover. The worker's own transactions last ms."""
    from sqlalchemy.engine import make_url

    if make_url(config.database_url).get_backend_name() != "postgresql":
        return {}
    timeout_ms = int(max(1.0, config.lease_s) * 1000)
    return {
        "connect_args": {"options": f"-c idle_in_transaction_session_timeout={timeout_ms}"},
        # No pre-ping round trip per transaction (two per job): every database call of the
        # worker is retried anyway, and a dead connection invalidates the pool on first use.
        "pool_pre_ping": False,
    }


class Worker:
    """One worker process's loop (see the module docstring)."""

    def __init__(self, config: WorkerConfig, *, handler: Handler | None = None) -> None:
        single_threaded_math()  # one process per core; BLAS threads would oversubscribe
        self.config = config
        self.worker_id = config.worker_id or (
            f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        )
        self.engine = make_engine(config.database_url, **_engine_options(config))
        self.session_factory = make_session_factory(self.engine)
        self.read_session_factory = make_session_factory(reader(self.engine))
        self.handler = handler or load_handler(config.handler)
        self.resources: dict[str, Any] = {}
        self.stopping = threading.Event()
        self._signals = 0
        self._in_job = False
        self._db_down_since: float | None = None
        self.jobs_run = 0
        self._lease_end = SharedFloat()
        self._executor: Executor | None = None
        if config.isolated:
            self._executor = Executor(
                self._serve, on_start=self._executor_start, memory_mb=config.job_memory_mb
            )

    # ------------------------------------------------------------------ signals and waits
    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signals += 1
        self.stopping.set()
        if self._signals == 1:
            _log("stopping", worker=self.worker_id, signal=signum, in_job=self._in_job)
        elif self._in_job:
            raise _StopNow()

    def install_signal_handlers(self, *, sigint: bool = True) -> None:
        """SIGTERM (and SIGINT unless ``sigint=False``: pool children, whose parent forwards
        Ctrl-C as one SIGTERM) stop the loop gracefully; a second signal releases the job."""
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal if sigint else signal.SIG_IGN)

    def stop(self) -> None:
        """Ask the loop to exit after the current job (thread-safe)."""
        self.stopping.set()

    def _sleep(self, seconds: float) -> None:
        self.stopping.wait(seconds)

    # ------------------------------------------------------------- database with retries
    def _db(
        self, what: str, fn: Callable[[], Any], *, deadline: Callable[[], float] | None = None
    ) -> Any:
        """Run ``fn`` until it does not raise a connection-level error; return its value.

        Gives up (re-raises) once ``time.monotonic()`` passes ``deadline()`` (the end of our
        lease: after it the fence refuses us anyway) or, without a deadline, when stopping.
        Only outages are retried (:func:`is_transient`); other database errors (a constraint,
        a value too long) are raised at once and fail the attempt.
        """
        delay = 0.1
        while True:
            try:
                value = fn()
            except DBAPIError as exc:
                if not is_transient(exc):
                    raise
                now = time.monotonic()
                if self._db_down_since is None:
                    self._db_down_since = now
                    _log("db_unavailable", worker=self.worker_id, during=what, error=_short(exc))
                if deadline is not None and now + delay > deadline():
                    raise
                if deadline is None and self.stopping.is_set():
                    raise
                pause = delay * random.uniform(0.5, 1.0)
                if deadline is None:
                    self._sleep(pause)  # idle: a stop request cuts the wait short
                else:
                    time.sleep(pause)  # finishing a job: keep the backoff even when stopping
                delay = min(self.config.db_retry_max_s, delay * 2)
                continue
            if self._db_down_since is not None:
                _log(
                    "db_recovered",
                    worker=self.worker_id,
                    down_s=round(time.monotonic() - self._db_down_since, 2),
                )
                self._db_down_since = None
            return value

    # --------------------------------------------------------------------------- the loop
    def run(self) -> int:
        """Claim and run jobs until stopped (or idle / max_jobs, if configured)."""
        cfg = self.config
        _log("worker_started", worker=self.worker_id, handler=cfg.handler, lease_s=cfg.lease_s)
        last_sweep = -1e9
        idle = True
        try:
            while not self.stopping.is_set():
                if cfg.parent_pid is not None and os.getppid() != cfg.parent_pid:
                    _log("parent_gone", worker=self.worker_id)
                    break
                sweep = idle or time.monotonic() - last_sweep >= cfg.sweep_interval_s
                if sweep:
                    last_sweep = time.monotonic()
                try:
                    job = self._db(
                        "claim",
                        lambda sweep=sweep: queue.claim(
                            self.engine, self.worker_id, cfg.lease_s, reclaim=sweep
                        ),
                    )
                except DBAPIError as exc:
                    if is_transient(exc):
                        break  # stopping while the database is away
                    # Not an outage (schema missing or behind, permissions): exit non-zero
                    # so the supervisor shows it, rather than spinning on it.
                    _log("fatal", worker=self.worker_id, during="claim", error=_short(exc))
                    raise
                idle = job is None
                if job is None:
                    if cfg.exit_when_idle and sweep:
                        break
                    if not sweep:
                        continue  # nothing queued: sweep for expired leases right away
                    self._sleep(cfg.poll_s * random.uniform(0.5, 1.5))
                    continue
                if not self._process(job):
                    break
                self.jobs_run += 1
                if cfg.max_jobs is not None and self.jobs_run >= cfg.max_jobs:
                    break
        finally:
            if self._executor is not None:
                self._executor.close()
            _log("worker_stopped", worker=self.worker_id, jobs=self.jobs_run)
            self.engine.dispose()
        return 0

    # ------------------------------------------------------------ the job, in any process
    def _executor_start(self) -> None:
        """In the forked executor: new connections (the inherited ones are the worker's)."""
        self._inherited_pool = self.engine.pool  # never closed nor collected here
        self.engine.dispose(close=False)
        self.stopping = threading.Event()  # the worker decides when to stop

    def _serve(self, job: queue.ClaimedJob) -> tuple[dict[str, Any], bool]:
        """Executor side of :class:`worker.executor.Executor`: one job, then its outcome."""
        outcome = self._execute(job, self._lease_end.get)
        return outcome, outcome.get("outcome") != "memory"  # fresh heap after a MemoryError

    def _execute(self, job: queue.ClaimedJob, lease_end: Callable[[], float]) -> dict[str, Any]:
        """Handler, then the fenced completion; returns the outcome, records no failure.

        ``outcome`` is ``ok`` (``status`` done, lease_lost or abandoned), ``error`` (with
        the traceback, to be recorded by the worker) or ``memory``.
        """
        from worker.jobs import PermanentJobError

        t0, c0 = time.monotonic(), time.process_time()
        try:
            ctx = JobContext(
                job=job,
                engine=self.engine,
                session_factory=self.session_factory,
                config=self.config,
                worker_id=self.worker_id,
                resources=self.resources,
                read_session_factory=self.read_session_factory,
            )
            store = self.handler(ctx)
            t1, c1 = time.monotonic(), time.process_time()

            def txn() -> None:
                with self.session_factory() as session, session.begin():
                    queue.complete(session, job)  # fenced; takes the row lock first
                    if store is not None:
                        store(session)

            try:
                self._db("complete", txn, deadline=lease_end)
                status = {"status": "done"}
            except queue.LeaseLostError:
                status = {"status": "lease_lost"}
            except DBAPIError as exc:
                if not is_transient(exc):
                    raise
                # the database stayed away past our lease
                status = {"status": "abandoned", "error": _short(exc)}
            return {
                "outcome": "ok",
                "compute_s": round(t1 - t0, 3),
                "store_s": round(time.monotonic() - t1, 3),
                # CPU of this process (one math thread): comparable on a loaded machine.
                "compute_cpu_s": round(c1 - c0, 4),
                "store_cpu_s": round(time.process_time() - c1, 4),
                **status,
            }
        except MemoryError:
            return {"outcome": "memory", "compute_s": round(time.monotonic() - t0, 3)}
        except Exception as exc:  # the handler or store() raised: a failed attempt
            return {
                "outcome": "error",
                "compute_s": round(time.monotonic() - t0, 3),
                "error": "".join(traceback.format_exception(exc)).strip(),
                "short": _short(exc),
                "permanent": isinstance(exc, PermanentJobError),
            }

    def _run_isolated(self, job: queue.ClaimedJob) -> dict[str, Any]:
        """Run the job in the executor under the limits; a kill or crash becomes an error."""
        assert self._executor is not None
        cfg = self.config
        try:
            return self._executor.call(job, cfg.job_timeout_s or None)
        except JobTimeoutError:
            error = f"job exceeded {cfg.job_timeout_s:g} s time limit (killed)"
            return {"outcome": "error", "error": error, "short": error, "limit": "time"}
        except ExecutorDiedError as died:
            if died.out_of_memory:
                return {"outcome": "memory"}
            error = f"job process {died.reason} (max RSS {died.max_rss_mb:.0f} MB)"
            return {"outcome": "error", "error": error, "short": error, "limit": "crash"}

    def _process(self, job: queue.ClaimedJob) -> bool:
        """Run one job; False when the worker must exit now (second stop signal)."""
        t0 = time.monotonic()
        executor = self._executor
        if executor is not None and not executor.alive:
            executor.start()  # fork before the heartbeat thread exists
            _log("executor_started", worker=self.worker_id, pid=executor.pid,
                 fork_ms=round(executor.fork_s * 1000, 1), forks=executor.started)  # fmt: skip
        beat = _Heartbeat(self, job, self._lease_end)
        self._in_job = True
        fields: dict[str, Any] = {
            "job_id": job.id,
            "passage_id": job.passage_id,
            "kind": job.kind,
            "attempt": job.attempt,
            "worker": self.worker_id,
        }
        try:
            beat.start()
            if executor is not None:
                out = self._run_isolated(job)
            else:
                out = self._execute(job, lambda: beat.valid_until)
            kind = out.pop("outcome")
            if kind == "memory":
                error = (
                    f"job exceeded {self.config.job_memory_mb} MB memory limit"
                    if self.config.job_memory_mb > 0
                    else "MemoryError (no job memory limit set)"
                )
                out.update(error=error, short=error, limit="memory")
                kind = "error"
            if kind == "error":
                limit = out.pop("limit", None)
                if limit:
                    fields["limit"] = limit
                fields["compute_s"] = out.get("compute_s", round(time.monotonic() - t0, 3))
                fields.update(
                    self._record_failure(
                        job, out["error"], out["short"], beat, permanent=out.get("permanent", False)
                    )
                )
            else:
                fields.update(out)
        except _StopNow:
            beat.stop()
            if executor is not None:
                executor.kill()  # it must not complete the job we give back
            try:
                released = queue.release(self.engine, job)
            except DBAPIError:
                released = False  # the lease will expire and the job be reclaimed
            fields.update(status="released" if released else "abandoned")
            _log("job", seconds=round(time.monotonic() - t0, 3), **fields)
            return False
        finally:
            self._in_job = False
            beat.stop()
        _log("job", seconds=round(time.monotonic() - t0, 3), **fields)
        return True

    def _record_failure(
        self,
        job: queue.ClaimedJob,
        error: str,
        short: str,
        beat: _Heartbeat,
        *,
        permanent: bool = False,
    ) -> dict:
        beat.stop()  # no renewals while we give the job back
        try:
            status = self._db(
                "fail",
                lambda: queue.fail(
                    self.engine,
                    job,
                    error,
                    permanent=permanent,
                    retry_base_s=self.config.retry_base_s,
                    retry_cap_s=self.config.retry_cap_s,
                ),
                deadline=lambda: beat.valid_until,
            )
        except queue.LeaseLostError:
            return {"status": "lease_lost", "error": short}
        except DBAPIError:
            return {"status": "abandoned", "error": short}
        return {"status": "retry" if status == "queued" else "dead", "error": short}


def run_worker(config: WorkerConfig, *, sigint: bool = True) -> int:
    """Entry point of one worker process."""
    configure_logging()
    worker = Worker(config)
    worker.install_signal_handlers(sigint=sigint)
    return worker.run()


def _child_main(config_dict: dict[str, Any]) -> None:
    sys.exit(run_worker(WorkerConfig(**config_dict), sigint=False))


def run_pool(config: WorkerConfig, concurrency: int, *, restart_delay_s: float = 1.0) -> int:
    """Run ``concurrency`` worker processes; restart any that crash; forward stop signals.

    A child that exits with status 0 (idle exit, max_jobs, graceful stop) is not replaced.
    Returns 0 when every child ended cleanly, 1 otherwise.
    """
    configure_logging()
    single_threaded_math()  # inherited by the spawned children before they load numpy
    if concurrency <= 1:
        return run_worker(config)
    ctx = mp.get_context("spawn")  # fresh interpreters: no inherited connections or locks
    stopping = threading.Event()
    signals = [0]

    def on_signal(signum: int, _frame: Any) -> None:
        signals[0] += 1
        stopping.set()
        for p in procs:
            if p.is_alive() and p.pid:
                os.kill(p.pid, signal.SIGTERM)

    cfg = asdict(config)
    cfg["parent_pid"] = os.getpid()
    procs: list[Any] = []

    def spawn() -> Any:
        p = ctx.Process(target=_child_main, args=(cfg,), daemon=False)
        p.start()
        return p

    procs = [spawn() for _ in range(concurrency)]
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    _log("pool_started", concurrency=concurrency, pids=[p.pid for p in procs])
    failed = False
    while procs:
        time.sleep(0.2)
        for p in list(procs):
            if p.is_alive():
                continue
            procs.remove(p)
            if p.exitcode not in (0, None):
                failed = True
                _log("worker_crashed", pid=p.pid, exitcode=p.exitcode)
                # Re-check after the delay: a stop may have arrived meanwhile.
                if not stopping.wait(restart_delay_s):
                    procs.append(spawn())
    _log("pool_stopped")
    return 1 if failed and not stopping.is_set() else 0
