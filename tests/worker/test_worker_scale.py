"""Many worker processes: no job completed twice, none lost (acceptance 2 on PostgreSQL;
the same on SQLite with fewer processes)."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import func, select

from app.db.models import Job, PassageResult

N_WORKERS = 8
N_JOBS = 1000


@pytest.mark.postgres
@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_8_workers_1000_jobs_exactly_once(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    passage_ids = passage_factory(N_JOBS, max_attempts=3)
    t0 = time.monotonic()
    pool = spawn_worker(
        database_url, "fast", lease_s=30, concurrency=N_WORKERS, extra=["--exit-when-idle"]
    )
    assert pool.proc.wait(120) == 0
    elapsed = time.monotonic() - t0

    rows = executions()
    completed = [r.job_id for r in rows]
    assert len(completed) == N_JOBS  # none lost ...
    assert len(set(completed)) == N_JOBS  # ... none completed twice
    with session_factory() as s:
        statuses = dict(s.execute(select(Job.status, func.count()).group_by(Job.status)).all())
        assert statuses == {"done": N_JOBS}
        assert s.scalar(select(func.max(Job.attempts))) == 1  # no job even ran twice
        n_results = s.scalar(select(func.count(func.distinct(PassageResult.passage_id))))
        assert n_results == s.scalar(select(func.count()).select_from(PassageResult)) == N_JOBS
    assert {r.passage_id for r in rows} == set(passage_ids)
    workers = {r.worker for r in rows}
    # The work was really shared (every process started and claimed jobs concurrently).
    assert len(workers) >= N_WORKERS // 2, workers
    print(
        f"\n{N_JOBS} jobs, {len(workers)} workers: {elapsed:.1f} s, {N_JOBS / elapsed:.0f} jobs/s"
    )


@pytest.mark.slow  # ~10-20 s; the default run keeps the PostgreSQL acceptance test
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_sqlite_4_workers_exactly_once(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    """The embedded default (``crossmon serve --workers N`` on SQLite): several processes
    claiming under BEGIN IMMEDIATE never share a job and lose none."""
    n_jobs = 200
    passage_factory(n_jobs, max_attempts=3)
    pool = spawn_worker(database_url, "fast", lease_s=30, concurrency=4, extra=["--exit-when-idle"])
    assert pool.proc.wait(120) == 0
    rows = executions()
    completed = [r.job_id for r in rows]
    assert len(completed) == len(set(completed)) == n_jobs
    with session_factory() as s:
        assert s.scalar(select(func.count()).where(Job.status == "done")) == n_jobs
        assert s.scalar(select(func.max(Job.attempts))) == 1
    assert len({r.worker for r in rows}) >= 2
