"""/metrics: figures aggregated by the database (processing seconds, attempts, errors)."""

from __future__ import annotations

import datetime as dt
import re

from sqlalchemy import update

from app.db.models import Job
from tests.api.helpers import passage_csv


def _value(text: str, name: str) -> float:
    m = re.search(rf"^{re.escape(name)} (\S+)$", text, re.M)
    assert m, f"{name} missing from /metrics"
    return float(m.group(1))


def test_metrics_processing_seconds_are_summed_by_the_database(api):
    ids = [api.upload(passage_csv(seed=40 + i)).json()["passage_id"] for i in range(4)]
    t0 = dt.datetime(2026, 3, 1, 12, 0, 0, tzinfo=dt.UTC)
    # Two done jobs (1.5 s and 2.25 s, sub-second parts on purpose), one dead with an error
    # and started but never finished, one still queued.
    durations = {ids[0]: 1.5, ids[1]: 2.25}
    with api.client.app.state.session_factory() as s:
        for pid, secs in durations.items():
            s.execute(
                update(Job)
                .where(Job.passage_id == pid)
                .values(
                    status="done",
                    attempts=2,
                    started_at=t0,
                    finished_at=t0 + dt.timedelta(seconds=secs),
                )
            )
        s.execute(
            update(Job)
            .where(Job.passage_id == ids[2])
            .values(status="dead", attempts=5, last_error="boom", started_at=t0)
        )
        s.commit()
    text = api.client.get("/metrics").text
    assert abs(_value(text, "crossmon_processing_seconds_sum") - 3.75) < 1e-3
    assert _value(text, "crossmon_processing_seconds_count") == 2
    assert _value(text, "crossmon_job_attempts_total") == 2 + 2 + 5
    assert _value(text, "crossmon_job_failures") == 1
    assert _value(text, "crossmon_jobs_dead_total") == 1
    assert _value(text, 'crossmon_jobs{status="queued"}') == 1
    assert _value(text, 'crossmon_passages{status="queued"}') == 4


def test_metrics_without_done_jobs(api):
    api.upload(passage_csv(seed=50))
    text = api.client.get("/metrics").text
    assert _value(text, "crossmon_processing_seconds_sum") == 0
    assert _value(text, "crossmon_processing_seconds_count") == 0
    assert _value(text, "crossmon_jobs_processed_total") == 0
