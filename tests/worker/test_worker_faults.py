"""Worker processes under faults, on SQLite and PostgreSQL (issue 3 acceptance 1, 3, 6).

Real ``python -m worker`` subprocesses run test job bodies (tests/worker/job_handlers.py) and
are killed, paused and poisoned; the database is the judge of what happened.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session
from workerkit import wait_for

from app.db.models import Job, Passage, PassageResult


def _jobs(factory) -> list[Job]:
    with factory() as s:
        return list(s.scalars(select(Job).order_by(Job.id)))


def _running_job_of(factory, pid: int) -> Job | None:
    with factory() as s:
        return s.scalar(
            select(Job).where(Job.status == "running", Job.lease_owner.like(f"%:{pid}:%"))
        )


def _process_state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


def _alive(pid: int) -> bool:
    try:
        return _process_state(pid) not in ("Z", "X")
    except FileNotFoundError:
        return False


def _all_finished(factory) -> bool:
    return all(j.status in ("done", "dead") for j in _jobs(factory))


def _results_per_passage(factory) -> dict[int, int]:
    with factory() as s:
        rows = s.execute(
            select(PassageResult.passage_id, func.count()).group_by(PassageResult.passage_id)
        ).all()
    return {pid: n for pid, n in rows}


def test_kill9_mid_job_reruns_after_lease(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    """Acceptance 1: kill -9 a worker mid-job."""
    passage_ids = passage_factory(4, max_attempts=3)
    env = {"XM_TEST_SLEEP_S": "1.0"}
    lease_s = 2.0
    a = spawn_worker(database_url, "sleepy", lease_s=lease_s, heartbeat_s=0.4, env=env)
    victim = wait_for(lambda: _running_job_of(session_factory, a.pid), 30, "A to claim a job")
    time.sleep(0.3)  # inside the 1 s job body
    a.proc.kill()
    a.proc.wait()
    (held,) = [j for j in _jobs(session_factory) if j.id == victim.id]
    assert held.status == "running" and held.attempts == 1  # the kill left it leased
    lease_end = held.lease_expires_at.timestamp()

    b = spawn_worker(database_url, "sleepy", lease_s=lease_s, heartbeat_s=0.4, env=env)
    wait_for(lambda: _all_finished(session_factory), 60, "every job done or dead")

    jobs = _jobs(session_factory)
    assert [j.status for j in jobs] == ["done"] * 4
    assert _results_per_passage(session_factory) == dict.fromkeys(passage_ids, 1)
    with session_factory() as s:
        assert {p.status for p in s.scalars(select(Passage))} == {"done"}
    (rerun,) = [j for j in jobs if j.id == victim.id]
    assert rerun.attempts == 2
    assert "expired on attempt 1" in rerun.last_error
    done = [r for r in executions() if r.job_id == victim.id]
    assert len(done) == 1 and done[0].attempt == 2 and f":{b.pid}:" in done[0].worker
    assert done[0].started_at >= lease_end - 0.05  # re-run only after the lease expired
    assert len(executions()) == 4  # every job completed exactly once


def test_sigstop_past_lease_write_refused(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    """Acceptance 3: a worker paused past its lease cannot write when it resumes."""
    (passage_id,) = passage_factory(1, max_attempts=3)
    # A stops itself inside the job body (never inside a transaction: a process paused holding
    # SQLite's write lock would stall every writer, see docs/queue.md). Its heartbeat is due
    # only after 10 s, so nothing renews the 1.5 s lease while it is paused.
    a = spawn_worker(
        database_url,
        "sleepy",
        lease_s=1.5,
        heartbeat_s=10,
        env={"XM_TEST_SLEEP_S": "1.0", "XM_TEST_SELF_STOP": "1"},
    )
    job = wait_for(lambda: _running_job_of(session_factory, a.pid), 30, "A to claim the job")
    wait_for(lambda: _process_state(a.pid) == "T", 30, "A to be stopped")
    try:
        time.sleep(2.5)  # well past A's 1.5 s lease
        b = spawn_worker(database_url, "sleepy", lease_s=10, env={"XM_TEST_SLEEP_S": "0.1"})
        wait_for(lambda: _all_finished(session_factory), 30, "B to complete the job")
    finally:
        os.killpg(a.pid, signal.SIGCONT)  # the worker and its job process
    refused = wait_for(
        lambda: a.job_events(job_id=job.id, status="lease_lost"), 20, "A's refused write"
    )
    assert refused[0]["attempt"] == 1
    assert b.job_events(job_id=job.id, status="done", attempt=2)
    assert _results_per_passage(session_factory) == {passage_id: 1}
    (row,) = executions()
    assert row.attempt == 2 and f":{b.pid}:" in row.worker
    (final,) = _jobs(session_factory)
    assert final.status == "done" and final.attempts == 2


def test_poison_jobs_dead_after_k_attempts(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    """Acceptance 6: a job whose pipeline raises, and one that kills its job process, end
    dead after exactly K attempts with the error kept; the other jobs are unaffected, and the
    worker processes survive (the job runs in a forked executor, worker/executor.py)."""
    k = 3
    passage_ids = passage_factory(8, max_attempts=k)
    raiser, crasher = passage_ids[2], passage_ids[5]
    env = {"XM_TEST_RAISE_IDS": str(raiser), "XM_TEST_CRASH_IDS": str(crasher)}
    pool = spawn_worker(
        database_url, "poison", lease_s=1.0, heartbeat_s=0.3, concurrency=2, env=env
    )
    wait_for(lambda: _all_finished(session_factory), 90, "every job done or dead", 0.2)
    jobs = {j.passage_id: j for j in _jobs(session_factory)}

    assert jobs[raiser].status == "dead" and jobs[raiser].attempts == k
    assert "poison passage" in jobs[raiser].last_error
    assert "Traceback" in jobs[raiser].last_error  # the whole error is kept
    assert jobs[crasher].status == "dead" and jobs[crasher].attempts == k
    assert "job process exited with status 3" in jobs[crasher].last_error
    others = [p for p in passage_ids if p not in (raiser, crasher)]
    assert all(jobs[p].status == "done" and jobs[p].attempts == 1 for p in others)
    assert _results_per_passage(session_factory) == dict.fromkeys(others, 1)
    with Session(bind=session_factory.kw["bind"]) as s:
        assert s.get(Passage, raiser).status == "failed"
        assert s.get(Passage, crasher).status == "failed"
    assert len(pool.job_events(passage_id=raiser)) == k  # k attempts logged, the last "dead"
    assert pool.job_events(passage_id=raiser)[-1]["status"] == "dead"
    assert [e["status"] for e in pool.job_events(passage_id=crasher)] == ["retry"] * (k - 1) + [
        "dead"
    ]
    assert not [e for e in pool.events() if e.get("event") == "worker_crashed"]


def test_sigterm_finishes_current_job(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    """Graceful stop: the first SIGTERM lets the current job finish, then the worker exits 0."""
    passage_factory(3)
    a = spawn_worker(database_url, "sleepy", lease_s=10, env={"XM_TEST_SLEEP_S": "1.0"})
    job = wait_for(lambda: _running_job_of(session_factory, a.pid), 30, "a claimed job")
    a.proc.terminate()
    assert a.proc.wait(20) == 0
    statuses = {j.id: j.status for j in _jobs(session_factory)}
    assert statuses[job.id] == "done"
    assert sorted(statuses.values()) == ["done", "queued", "queued"]


def test_second_sigterm_releases_current_job(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    passage_factory(1)
    a = spawn_worker(database_url, "sleepy", lease_s=30, env={"XM_TEST_SLEEP_S": "20"})
    wait_for(lambda: _running_job_of(session_factory, a.pid), 30, "a claimed job")
    a.proc.terminate()
    time.sleep(0.2)
    a.proc.terminate()
    assert a.proc.wait(20) == 0
    (job,) = _jobs(session_factory)
    assert (job.status, job.attempts, job.lease_owner) == ("queued", 0, None)
    assert a.job_events(job_id=job.id, status="released")
    assert executions() == []


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # DB-independent
def test_pool_children_exit_when_the_pool_is_killed(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    """kill -9 of the ``--concurrency`` parent leaves no orphan workers running."""
    passage_factory(6)
    pool = spawn_worker(
        database_url, "sleepy", lease_s=10, concurrency=2, env={"XM_TEST_SLEEP_S": "0.5"}
    )
    started = wait_for(
        lambda: [e for e in pool.events() if e.get("event") == "pool_started"], 30, "the pool"
    )
    children = started[0]["pids"]
    wait_for(lambda: _running_job_of(session_factory, children[0]), 30, "a child at work")
    pool.proc.kill()
    pool.proc.wait()
    wait_for(lambda: not any(_alive(pid) for pid in children), 20, "the children to exit")
    # They finished the job in hand before leaving: nothing is left running.
    assert {j.status for j in _jobs(session_factory)} <= {"done", "queued"}
