"""Cost of the per-job limits (forked executor, worker/executor.py) on the worker's loop.

Prints, for one in-process :class:`worker.loop.Worker` on a fresh SQLite database:

1. wall ms per job for ``--jobs`` trivial jobs (the test ``fast`` handler: the queue's own
   cost), with limits off (job in the worker process) and on (job in the executor);
2. the same for a job body burning ``--cpu-ms`` of CPU (a pipeline stand-in);
3. the round trip job -> executor -> outcome alone (the per-job cost of the limits);
4. the fork of a new executor from a process with the pipeline imported (what a killed or
   crashed job costs on top: fork + the executor's new database connections).

Usage::

    python bench/worker_limits.py [--jobs 300] [--cpu-ms 300] [--cpu-jobs 20]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "worker")]

from sqlalchemy import text  # noqa: E402

from app.db.session import make_engine, make_session_factory, upgrade_to_head  # noqa: E402
from worker.loop import Worker, WorkerConfig  # noqa: E402


def _burn(ctx):  # a CPU-bound job body of --cpu-ms, then the ``fast`` store
    import job_handlers

    end = time.process_time() + _burn.cpu_s  # type: ignore[attr-defined]
    while time.process_time() < end:
        pass
    return job_handlers.fast(ctx)


def _claimed_job():
    import datetime as dt

    from app.db.queue import ClaimedJob

    now = dt.datetime.now(dt.UTC)
    return ClaimedJob(1, 1, "analyse", 1, 5, "host:1:abcdef", now, False)


def run(n: int, *, limits: bool, handler) -> float:
    from dbkit import add_passages
    from job_handlers import EXECUTIONS_DDL

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade_to_head(url)
        engine = make_engine(url)
        with engine.begin() as conn:
            conn.execute(text(EXECUTIONS_DDL))
        add_passages(make_session_factory(engine), n)
        engine.dispose()
        cfg = WorkerConfig(database_url=url, exit_when_idle=True, lease_s=60)
        if not limits:
            cfg.job_timeout_s, cfg.job_memory_mb = 0, 0
        w = Worker(cfg, handler=handler)
        t0 = time.perf_counter()
        w.run()
        elapsed = time.perf_counter() - t0
        assert w.jobs_run == n, w.jobs_run
        return elapsed / n * 1000


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=300)
    ap.add_argument("--cpu-ms", type=float, default=300)
    ap.add_argument("--cpu-jobs", type=int, default=20)
    args = ap.parse_args()
    logging.getLogger("crossmon.worker").disabled = True
    import job_handlers

    _burn.cpu_s = args.cpu_ms / 1000  # type: ignore[attr-defined]
    for label, handler, n in (
        ("trivial job", job_handlers.fast, args.jobs),
        (f"{args.cpu_ms:g} ms CPU job", _burn, args.cpu_jobs),
    ):
        off = [run(n, limits=False, handler=handler) for _ in range(2)]
        on = [run(n, limits=True, handler=handler) for _ in range(2)]
        print(
            f"{label:>18}, {n} jobs: limits off {min(off):.1f} ms/job, "
            f"on {min(on):.1f} ms/job (best of 2; overhead {min(on) - min(off):+.1f} ms)"
        )

    from worker.executor import Executor
    from worker.jobs import warm_up

    warm_up()  # the pipeline imported, as in a real worker
    forks = []
    for _ in range(20):
        ex = Executor(lambda req: (req, True))
        ex.start()
        t0 = time.perf_counter()
        ex.call("ping", 10)
        forks.append((ex.fork_s, time.perf_counter() - t0))
        ex.close()
    ex = Executor(lambda req: ({"outcome": "ok", "status": "done", "compute_s": 0.1}, True))
    ex.start()
    job = _claimed_job()
    trips = []
    for _ in range(2000):
        t0 = time.perf_counter()
        ex.call(job, 10)
        trips.append((time.perf_counter() - t0) * 1e3)
    ex.close()
    print(
        f"per-job cost, job -> executor -> outcome round trip (2000 calls): median "
        f"{statistics.median(trips):.3f} ms, p95 {sorted(trips)[1900]:.3f} ms"
    )
    fork_ms = [f * 1e3 for f, _ in forks]
    trip_ms = [r * 1e3 for _, r in forks]
    print(
        f"executor fork (pipeline loaded): median {statistics.median(fork_ms):.1f} ms, "
        f"max {max(fork_ms):.1f} ms; first round trip median {statistics.median(trip_ms):.2f} ms"
    )


if __name__ == "__main__":
    main()
