"""Worker engine settings that the fault tolerance relies on."""

from __future__ import annotations

import pytest
from sqlalchemy import text

from worker.loop import Worker, WorkerConfig


@pytest.mark.postgres
@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_postgres_worker_sessions_cannot_idle_in_transaction_past_the_lease(database_url):
    w = Worker(WorkerConfig(database_url=database_url, lease_s=7, handler="job_handlers:fast"))
    try:
        with w.engine.connect() as conn:
            assert conn.execute(text("SHOW idle_in_transaction_session_timeout")).scalar() == "7s"
    finally:
        w.engine.dispose()


def test_cli_defaults_to_dispatching_handler():
    import argparse

    from app.commands.worker import add_worker_arguments

    parser = argparse.ArgumentParser()
    add_worker_arguments(parser)
    args = parser.parse_args([])
    assert args.handler == "worker.jobs:run_job" and args.concurrency == 1
