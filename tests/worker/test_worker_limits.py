"""Per-job time and memory limits (issue 6, point 3): a runaway job is killed, counted as an
attempt, retried and dead after K attempts with a clear error; other jobs complete and the
worker process lives on. SQLite and PostgreSQL; real ``python -m worker`` processes."""

from __future__ import annotations

import os

from sqlalchemy import func, select
from workerkit import wait_for

from app.db.models import Job, Passage, PassageResult


def _jobs(factory) -> dict[int, Job]:
    with factory() as s:
        return {j.passage_id: j for j in s.scalars(select(Job))}


def _all_finished(factory) -> bool:
    return all(j.status in ("done", "dead") for j in _jobs(factory).values())


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


def test_runaway_jobs_killed_counted_and_dead_while_others_complete(
    database_url, session_factory, passage_factory, spawn_worker, executions
):
    k, timeout_s, memory_mb = 3, 2.0, 300
    passage_ids = passage_factory(6, max_attempts=k)
    spinner, hog = passage_ids[1], passage_ids[3]
    others = [p for p in passage_ids if p not in (spinner, hog)]
    worker = spawn_worker(
        database_url,
        "runaway",
        lease_s=1.0,  # the heartbeat keeps it alive: only the time limit may end the spinner
        heartbeat_s=0.3,
        env={"XM_TEST_SPIN_IDS": str(spinner), "XM_TEST_HOG_IDS": str(hog)},
        extra=["--job-timeout-s", str(timeout_s), "--job-memory-mb", str(memory_mb)],
    )
    wait_for(lambda: _all_finished(session_factory), 60, "every job done or dead", 0.2)
    jobs = _jobs(session_factory)

    assert jobs[spinner].status == "dead" and jobs[spinner].attempts == k
    assert jobs[spinner].last_error.startswith("job exceeded 2 s time limit")
    assert jobs[hog].status == "dead" and jobs[hog].attempts == k
    assert jobs[hog].last_error == "job exceeded 300 MB memory limit"
    assert all(jobs[p].status == "done" and jobs[p].attempts == 1 for p in others)
    with session_factory() as s:
        stored = dict(
            s.execute(
                select(PassageResult.passage_id, func.count()).group_by(PassageResult.passage_id)
            ).all()
        )
        assert stored == dict.fromkeys(others, 1)
        assert s.get(Passage, spinner).status == "failed"
        assert s.get(Passage, hog).status == "failed"

    assert sorted(r.passage_id for r in executions()) == sorted(others)  # completed once each

    # Each runaway attempt is one logged, failed attempt of the same, surviving worker.
    assert worker.proc.poll() is None
    for pid, limit in ((spinner, "time"), (hog, "memory")):
        events = worker.job_events(passage_id=pid)
        assert [e["status"] for e in events] == ["retry"] * (k - 1) + ["dead"]
        assert {e["limit"] for e in events} == {limit}
        assert len({e["worker"] for e in events}) == 1
    for e in worker.job_events(passage_id=spinner):
        assert timeout_s <= e["seconds"] < timeout_s + 3.0  # killed at the limit, not later
    # A killed or exhausted executor is replaced; none is left behind.
    executors = [e["pid"] for e in worker.events() if e.get("event") == "executor_started"]
    assert len(executors) >= 2 * k  # the first one + one after each of the 2k runaway attempts
    assert not any(_alive(p) for p in executors[:-1])

    # The worker still takes new work after all that.
    (late,) = passage_factory(1, max_attempts=k)
    wait_for(lambda: _jobs(session_factory)[late].status == "done", 30, "a late job done")
    assert worker.proc.poll() is None
    os.kill(worker.pid, 15)
    assert worker.proc.wait(20) == 0
    assert not any(_alive(p) for p in executors)
