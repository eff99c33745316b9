"""Workers survive the database going away (issue 3 acceptance 5).

Two ways: a throwaway PostgreSQL cluster (initdb + pg_ctl, never the machine's server) is
crash-stopped and restarted under the workers; and on the machine's server, every connection
to the test's own database is killed repeatedly with ``pg_terminate_backend``.
"""

from __future__ import annotations

import time

import pytest
from dbkit import PG_ADMIN_URL, add_passages
from job_handlers import EXECUTIONS_DDL
from sqlalchemy import func, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError
from workerkit import wait_for

from app.db.models import Job, PassageResult
from app.db.session import make_engine, make_session_factory, upgrade_to_head

N_JOBS = 200


def _done(factory) -> int:
    try:
        with factory() as s:
            return s.scalar(select(func.count()).where(Job.status == "done")) or 0
    except DBAPIError:
        return 0  # the server is down or our connection was killed: not done yet


def _check_exactly_once(engine, factory, n: int) -> None:
    with engine.connect() as conn:
        completed = [r[0] for r in conn.execute(text("SELECT job_id FROM test_executions"))]
    assert len(completed) == n and len(set(completed)) == n  # none lost, none twice
    with factory() as s:
        assert dict(s.execute(select(Job.status, func.count()).group_by(Job.status)).all()) == {
            "done": n
        }
        assert s.scalar(select(func.count()).select_from(PassageResult)) == n


@pytest.mark.postgres
def test_postgres_restart_during_processing(pg_cluster, spawn_worker):
    url = pg_cluster.create_database("crossmon")
    upgrade_to_head(url)
    engine = make_engine(url)
    factory = make_session_factory(engine)
    with engine.begin() as conn:
        conn.execute(text(EXECUTIONS_DDL))
    add_passages(factory, N_JOBS, max_attempts=5)

    pool = spawn_worker(
        url, "sleepy", lease_s=3, heartbeat_s=0.5, concurrency=2,
        env={"XM_TEST_SLEEP_S": "0.02"},
    )  # fmt: skip
    wait_for(lambda: _done(factory) >= 30, 60, "some jobs done before the outage")
    engine.dispose()
    pg_cluster.stop("immediate")  # like a crash: connections cut, no clean shutdown
    time.sleep(3.0)
    pg_cluster.start()
    done_after_restart = _done(factory)
    assert done_after_restart < N_JOBS, "the outage must hit the run, not its end"
    wait_for(lambda: _done(factory) == N_JOBS, 120, "every job done after the restart", 0.2)

    assert pool.proc.poll() is None  # the workers recovered by themselves, nobody restarted them
    assert not [e for e in pool.events() if e.get("event") == "worker_crashed"]
    _check_exactly_once(engine, factory, N_JOBS)
    events = {e.get("event") for e in pool.events()}
    assert {"db_unavailable", "db_recovered"} <= events
    engine.dispose()


@pytest.mark.postgres
@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_connections_killed_repeatedly(
    database_url, engine, session_factory, passage_factory, spawn_worker, executions
):
    db = make_url(database_url).database
    passage_factory(N_JOBS, max_attempts=5)
    pool = spawn_worker(
        database_url, "sleepy", lease_s=3, heartbeat_s=0.5, concurrency=2,
        env={"XM_TEST_SLEEP_S": "0.02"},
    )  # fmt: skip
    admin = make_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
    killed = 0
    try:
        for target in (20, 60, 100):
            wait_for(lambda t=target: _done(session_factory) >= t, 60, f"{target} jobs done")
            with admin.connect() as conn:
                # Only the connections to this test's own throwaway database.
                killed += conn.execute(
                    text(
                        "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                        "WHERE datname = :db AND pid <> pg_backend_pid()"
                    ),
                    {"db": db},
                ).scalar_one()
    finally:
        admin.dispose()
    assert killed >= 2
    wait_for(lambda: _done(session_factory) == N_JOBS, 120, "every job done", 0.2)
    assert pool.proc.poll() is None
    _check_exactly_once(engine, session_factory, N_JOBS)
