"""The SQL job queue on SQLite and PostgreSQL: claim, lease fencing, retries, dead-letter."""

from __future__ import annotations

import datetime as dt
import threading

import pytest
from sqlalchemy import Engine, func, select, update
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.models import Job, Passage


def _expire_lease(engine: Engine, job_id: int) -> None:
    # Move the lease into the past instead of sleeping through it.
    past = dt.datetime.now(dt.UTC) - dt.timedelta(hours=1)
    with engine.begin() as conn:
        conn.execute(update(Job).where(Job.id == job_id).values(lease_expires_at=past))


def _make_runnable(engine: Engine) -> None:
    past = dt.datetime.now(dt.UTC) - dt.timedelta(hours=1)
    with engine.begin() as conn:
        conn.execute(update(Job).where(Job.status == "queued").values(run_after=past))


def _job(factory: sessionmaker[Session], job_id: int) -> Job:
    with factory() as s:
        job = s.get(Job, job_id)
        assert job is not None
        return job


def test_enqueue_flushes_only(session_factory, passage_factory):
    pid = passage_factory(1, enqueue_jobs=False)[0]
    with session_factory() as s:
        s.begin()
        job = queue.enqueue(s, pid)
        assert job.id is not None  # flushed: the id is known inside the transaction
        s.rollback()
    with session_factory() as s:
        assert s.scalar(select(func.count()).select_from(Job)) == 0


def test_claim_complete_roundtrip(engine, session_factory, passage_factory):
    pid = passage_factory(1)[0]
    job = queue.claim(engine, "w1", lease_s=30)
    assert job is not None and job.passage_id == pid and job.attempt == 1
    assert queue.claim(engine, "w2", lease_s=30) is None  # the only job is leased
    row = _job(session_factory, job.id)
    assert row.status == "running" and row.lease_owner == "w1" and row.attempts == 1
    assert row.lease_expires_at > dt.datetime.now(dt.UTC)
    assert row.started_at is not None and row.started_at <= row.lease_expires_at
    with session_factory() as s:
        assert s.get(Passage, pid).status == "processing"
    assert queue.heartbeat(engine, job, lease_s=30)
    with session_factory() as s, s.begin():
        queue.complete(s, job)
    row = _job(session_factory, job.id)
    assert (row.status, row.lease_owner, row.finished_at is not None) == ("done", None, True)
    assert row.started_at <= row.finished_at
    assert queue.claim(engine, "w1") is None


def test_expired_lease_is_fenced_and_reclaimed(engine, session_factory, passage_factory):
    passage_factory(1)
    stale = queue.claim(engine, "w1", lease_s=30)
    _expire_lease(engine, stale.id)
    # Expired but not yet reclaimed: still refused (the lease itself is checked, not the owner).
    assert not queue.heartbeat(engine, stale)
    fresh = queue.claim(engine, "w2", lease_s=30)
    assert fresh is not None and fresh.id == stale.id and fresh.reclaimed
    assert fresh.attempt == 2
    assert "lease of w1 expired on attempt 1" in _job(session_factory, fresh.id).last_error
    with session_factory() as s, s.begin(), pytest.raises(queue.LeaseLostError):
        queue.complete(s, stale)
    with pytest.raises(queue.LeaseLostError):
        queue.fail(engine, stale, "late failure")
    assert not queue.release(engine, stale)
    with session_factory() as s, s.begin():
        queue.complete(s, fresh)
    assert _job(session_factory, fresh.id).status == "done"


def test_same_worker_stale_attempt_is_fenced(engine, session_factory, passage_factory):
    # A worker that re-claims its own expired job must not be able to finish the old attempt.
    passage_factory(1)
    first = queue.claim(engine, "w1", lease_s=30)
    _expire_lease(engine, first.id)
    second = queue.claim(engine, "w1", lease_s=30)
    assert second.attempt == first.attempt + 1
    with session_factory() as s, s.begin(), pytest.raises(queue.LeaseLostError):
        queue.complete(s, first)
    assert queue.heartbeat(engine, second)


def test_fail_backs_off_then_dead_after_max_attempts(engine, session_factory, passage_factory):
    pid = passage_factory(1, max_attempts=3)[0]
    for attempt in (1, 2, 3):
        job = queue.claim(engine, "w1", lease_s=30)
        assert job is not None and job.attempt == attempt
        before = dt.datetime.now(dt.UTC)
        status = queue.fail(engine, job, f"boom {attempt}", retry_base_s=10, retry_cap_s=100)
        row = _job(session_factory, job.id)
        if attempt < 3:
            assert status == "queued" and row.status == "queued"
            # Equal jitter: delay in [ceiling/2, ceiling] with ceiling = 10 * 2**(attempt-1).
            delay = (row.run_after - before).total_seconds()
            ceiling = 10 * 2 ** (attempt - 1)
            assert ceiling / 2 - 1 <= delay <= ceiling + 1
            assert queue.claim(engine, "w1") is None  # not runnable before run_after
            _make_runnable(engine)
        else:
            assert status == "dead" and row.status == "dead"
    row = _job(session_factory, job.id)
    assert row.attempts == 3 and row.last_error == "boom 3" and row.finished_at is not None
    with session_factory() as s:
        assert s.get(Passage, pid).status == "failed"
    _make_runnable(engine)
    assert queue.claim(engine, "w1") is None


def test_lease_expired_on_last_attempt_is_buried(engine, session_factory, passage_factory):
    passage_factory(1, max_attempts=2)
    for _ in range(2):
        job = queue.claim(engine, "w1", lease_s=30)
        assert job is not None
        _expire_lease(engine, job.id)  # the worker "died"
    assert queue.claim(engine, "w2") is None
    row = _job(session_factory, job.id)
    assert row.status == "dead" and row.attempts == 2
    assert "expired on the last attempt" in row.last_error


def test_permanent_failure_is_dead_at_once(engine, session_factory, passage_factory):
    passage_factory(1, max_attempts=5)
    job = queue.claim(engine, "w1")
    assert queue.fail(engine, job, "file missing", permanent=True) == "dead"
    assert _job(session_factory, job.id).attempts == 1


def test_release_gives_the_attempt_back(engine, session_factory, passage_factory):
    pid = passage_factory(1)[0]
    job = queue.claim(engine, "w1")
    assert queue.release(engine, job)
    row = _job(session_factory, job.id)
    assert (row.status, row.attempts, row.lease_owner) == ("queued", 0, None)
    with session_factory() as s:
        assert s.get(Passage, pid).status == "queued"
    again = queue.claim(engine, "w2")
    assert again.id == job.id and again.attempt == 1


def test_fifo_by_run_after(engine, passage_factory):
    passage_factory(3)
    ids = [queue.claim(engine, "w").passage_id for _ in range(3)]
    assert ids == sorted(ids)


def test_concurrent_claims_never_share_a_job(engine, passage_factory):
    n_jobs, n_threads = 60, 6
    passage_factory(n_jobs)
    got: list[int] = []
    lock = threading.Lock()
    errors: list[BaseException] = []

    def run(name: str) -> None:
        try:
            while (job := queue.claim(engine, name, lease_s=60)) is not None:
                with lock:
                    got.append(job.id)
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(f"t{i}",)) for i in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(got) == n_jobs and len(set(got)) == n_jobs


def test_queue_depth(engine, session_factory, passage_factory):
    passage_factory(3)
    job = queue.claim(engine, "w")
    with session_factory() as s:
        assert queue.queue_depth(s) == {"queued": 2, "running": 1, "done": 0, "dead": 0}
    assert job is not None


def test_backoff_is_capped_with_jitter():
    import random

    rng = random.Random(1)
    delays = [queue.backoff_s(a, base_s=1, cap_s=8, rng=rng) for a in range(1, 10)]
    assert all(0.5 <= d <= 8 for d in delays)
    assert all(4 <= d <= 8 for d in delays[3:])  # capped at 8, equal jitter >= half
    assert len({round(d, 6) for d in delays}) == len(delays)  # jittered, not constant


def test_expired_last_attempt_is_never_reclaimed(engine, session_factory, passage_factory):
    # Even if the bury step did not see it (its lease expired just after), the takeover
    # statement itself refuses a job that has no attempt left.
    passage_factory(1, max_attempts=1)
    job = queue.claim(engine, "w1", lease_s=30)
    _expire_lease(engine, job.id)
    with engine.begin() as conn:
        assert queue._claim_one(conn, "w2", 30, expired=True) is None
    assert queue.claim(engine, "w2") is None  # the sweep buries it instead
    assert _job(session_factory, job.id).status == "dead"
