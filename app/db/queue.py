"""The durable job queue, in the same SQL database as the data (see docs/queue.md)."""

from __future__ import annotations

import datetime as dt

from sqlalchemy.orm import Session

from app.db.models import Job, utcnow

DEFAULT_MAX_ATTEMPTS = 5


def enqueue(
    session: Session,
    passage_id: int,
    kind: str = "analyse",
    *,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    run_after: dt.datetime | None = None,
) -> Job:
    """Add a job for ``passage_id`` to the caller's transaction (flush only, never commit).

    The caller commits the passage row and its job together, so an acknowledged upload always
    has a job and a rolled-back one never leaves an orphan job.
    """
    now = utcnow()
    job = Job(
        passage_id=passage_id,
        kind=kind,
        status="queued",
        attempts=0,
        max_attempts=max_attempts,
        run_after=run_after or now,
        created_at=now,
        updated_at=now,
    )
    session.add(job)
    session.flush()
    return job
