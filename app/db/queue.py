"""The durable job queue, in the same SQL database as the data (guarantees: docs/queue.md).

Life of a job::

    queued --claim--> running --complete--> done
      ^                 |  \\--fail (attempts < max)--> queued (run_after = now + backoff)
      |                 |   \\-fail (attempts = max) / lease expired on the last attempt--> dead
      +----release------+   (graceful stop: the attempt is given back)
      +--lease expired (worker lost), attempts < max: reclaimed by the next claim

* **At-least-once execution, exactly-once results.** A job may be *executed* more than once (a
  worker dies, pauses past its lease, or loses the database), but only the holder of a live
  lease can *complete* it: :func:`complete`, :func:`fail`, :func:`heartbeat` and :func:`release`
  are fenced on ``lease_owner``, on the attempt number (a fencing token that grows at every
  claim) and on ``lease_expires_at > now``. Results are written in the same transaction as the
  fenced completion (:mod:`app.db.results`), so a refused completion stores nothing.
* **Attempts are counted at claim time**, so a job whose worker is killed mid-run still uses up
  an attempt: a file that kills the worker ends ``dead`` after ``max_attempts`` claims.
* **One clock.** On PostgreSQL every time comparison uses the server's ``clock_timestamp()``, so
  workers on several machines need no clock agreement. SQLite is single-machine: Python's
  clock, in UTC.
* **Claiming.** PostgreSQL: ``WITH next AS (SELECT id ... FOR UPDATE SKIP LOCKED LIMIT 1)
  UPDATE jobs ... FROM next RETURNING ...``: concurrent claimers never wait on each other nor
  take the same row. SQLite: ``UPDATE ... WHERE id = (SELECT ...) RETURNING`` inside the
  ``BEGIN IMMEDIATE`` transaction that :func:`app.db.session.make_engine` opens, i.e. under the
  database's single write lock.
"""

from __future__ import annotations

import datetime as dt
import random
from dataclasses import dataclass
from typing import Any

from sqlalchemy import (
    CTE,
    ColumnElement,
    Connection,
    DateTime,
    Engine,
    String,
    and_,
    cast,
    func,
    literal,
    select,
    update,
)
from sqlalchemy.orm import Session

from app.db.models import Job, Passage, UTCDateTime, utcnow

DEFAULT_MAX_ATTEMPTS = 5
DEFAULT_LEASE_S = 60.0
RETRY_BASE_S = 2.0
RETRY_CAP_S = 600.0
MAX_ERROR_CHARS = 4000


class LeaseLostError(RuntimeError):
    """The caller no longer holds the job's lease: its write was refused (nothing changed)."""


@dataclass(frozen=True)
class ClaimedJob:
    """A job this worker holds a lease on. ``attempt`` is also the lease's fencing token."""

    id: int
    passage_id: int
    kind: str
    attempt: int
    max_attempts: int
    lease_owner: str
    lease_expires_at: dt.datetime
    reclaimed: bool  # True when taken over from a worker whose lease expired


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


# --------------------------------------------------------------------------- time on one clock


def _is_pg(bind: Connection | Session) -> bool:
    dialect = bind.get_bind().dialect if isinstance(bind, Session) else bind.dialect
    return dialect.name == "postgresql"


def _now(bind: Connection | Session) -> ColumnElement[dt.datetime] | dt.datetime:
    """The current time: the PostgreSQL server's clock, or Python's UTC clock on SQLite."""
    if _is_pg(bind):
        # clock_timestamp(), not now(): now() is frozen at the start of the transaction.
        return func.clock_timestamp(type_=UTCDateTime())
    return utcnow()


def _later(bind: Connection | Session, seconds: float) -> ColumnElement[dt.datetime] | dt.datetime:
    """``now + seconds`` on the same clock as :func:`_now`."""
    if _is_pg(bind):
        delta = literal(dt.timedelta(seconds=seconds))
        return (func.clock_timestamp(type_=DateTime(timezone=True)) + delta).cast(UTCDateTime())
    return utcnow() + dt.timedelta(seconds=seconds)


def backoff_s(
    attempt: int, *, base_s: float = RETRY_BASE_S, cap_s: float = RETRY_CAP_S, rng: Any = random
) -> float:
    """Delay before the next attempt after ``attempt`` failed: exponential with equal jitter.

    ``base * 2**(attempt-1)`` capped at ``cap_s``, then drawn uniformly from its upper half, so
    retries of jobs that failed together (a database outage) spread out instead of stampeding.
    """
    ceiling = min(cap_s, base_s * 2.0 ** max(0, attempt - 1))
    return ceiling / 2.0 + rng.uniform(0.0, ceiling / 2.0)


def _truncate(error: str) -> str:
    return error if len(error) <= MAX_ERROR_CHARS else error[: MAX_ERROR_CHARS - 3] + "..."


def _fence(job: ClaimedJob, now: Any) -> ColumnElement[bool]:
    """WHERE clause: this worker still holds this attempt's live lease."""
    return and_(
        Job.id == job.id,
        Job.status == "running",
        Job.lease_owner == job.lease_owner,
        Job.attempts == job.attempt,
        Job.lease_expires_at > now,
    )


# --------------------------------------------------------------------------------- claiming

_RETURNING = (
    Job.id,
    Job.passage_id,
    Job.kind,
    Job.attempts,
    Job.max_attempts,
    Job.lease_owner,
    Job.lease_expires_at,
)


def _bury_expired(conn: Connection) -> list[int]:
    """Jobs whose worker vanished on their last attempt become ``dead`` (their passage failed)."""
    now = _now(conn)
    rows = conn.execute(
        update(Job)
        .where(
            Job.status == "running",
            Job.lease_expires_at <= now,
            Job.attempts >= Job.max_attempts,
        )
        .values(
            status="dead",
            last_error=func.coalesce(Job.last_error + "\n", "")
            + "lease expired on the last attempt (worker lost or stuck)",
            lease_owner=None,
            lease_expires_at=None,
            finished_at=now,
            updated_at=now,
        )
        .returning(Job.passage_id)
        .execution_options(synchronize_session=False)
    ).all()
    passage_ids = [r[0] for r in rows]
    if passage_ids:
        conn.execute(
            update(Passage)
            .where(Passage.id.in_(passage_ids))
            .values(status="failed", updated_at=utcnow())
        )
    return passage_ids


def _claim_one(
    conn: Connection, worker_id: str, lease_s: float, *, expired: bool
) -> ClaimedJob | None:
    now = _now(conn)
    if expired:  # reclaim a lease a lost worker left behind
        # attempts < max: a lease that expired on the last attempt is buried, never re-run
        # (also when it expired between the bury statement and this one).
        cond = and_(
            Job.status == "running",
            Job.lease_expires_at <= now,
            Job.attempts < Job.max_attempts,
        )
        order = (Job.lease_expires_at, Job.id)
    else:
        cond = and_(Job.status == "queued", Job.run_after <= now)
        order = (Job.run_after, Job.id)
    pick = select(Job.id).where(cond).order_by(*order).limit(1)
    values = {
        "status": "running",
        "attempts": Job.attempts + 1,
        "lease_owner": worker_id,
        "lease_expires_at": _later(conn, lease_s),
        "started_at": now,
        "updated_at": now,
    }
    if expired:
        values["last_error"] = (
            func.coalesce(Job.last_error + "\n", "")
            + "lease of "
            + func.coalesce(Job.lease_owner, "?")
            + " expired on attempt "
            + cast(Job.attempts, String)
        )
    stmt: Any
    if _is_pg(conn):
        nxt: CTE = pick.with_for_update(skip_locked=True).cte("next_job")
        stmt = update(Job).where(Job.id == nxt.c.id)
    else:
        stmt = update(Job).where(Job.id == pick.scalar_subquery())
    stmt = stmt.values(**values).returning(*_RETURNING).execution_options(synchronize_session=False)
    row = conn.execute(stmt).first()
    if row is None:
        return None
    conn.execute(update(Passage).where(Passage.id == row.passage_id).values(status="processing"))
    return ClaimedJob(
        id=row.id,
        passage_id=row.passage_id,
        kind=row.kind,
        attempt=row.attempts,
        max_attempts=row.max_attempts,
        lease_owner=row.lease_owner,
        lease_expires_at=row.lease_expires_at,
        reclaimed=expired,
    )


def claim(
    engine: Engine,
    worker_id: str,
    lease_s: float = DEFAULT_LEASE_S,
    *,
    reclaim: bool | None = None,
) -> ClaimedJob | None:
    """Take the next runnable job and a lease of ``lease_s`` seconds on it, or None.

    Runnable: queued with ``run_after <= now``, or running with an expired lease (its worker
    is gone). The attempt counter is incremented here. One short transaction.

    ``reclaim`` controls the expired-lease sweep (bury jobs that expired on their last
    attempt, then take over one expired lease before any queued job): True always, False
    never, None (default) on every call. Busy workers pass True only every few seconds, which
    saves two statements per job; an idle claim should always sweep.
    """
    with engine.begin() as conn:
        job = None
        if reclaim is None or reclaim:
            _bury_expired(conn)
            job = _claim_one(conn, worker_id, lease_s, expired=True)
        if job is None:
            job = _claim_one(conn, worker_id, lease_s, expired=False)
        return job


# ------------------------------------------------------------------------ fenced transitions


def heartbeat(engine: Engine, job: ClaimedJob, lease_s: float = DEFAULT_LEASE_S) -> bool:
    """Extend the lease to ``now + lease_s``; False when it was already lost (fenced)."""
    with engine.begin() as conn:
        now = _now(conn)
        res = conn.execute(
            update(Job)
            .where(_fence(job, now))
            .values(lease_expires_at=_later(conn, lease_s), updated_at=now)
            .execution_options(synchronize_session=False)
        )
        return res.rowcount == 1


def complete(session: Session, job: ClaimedJob) -> None:
    """Mark the job done inside the caller's transaction, fenced on the lease.

    Call it *before* writing results in the same transaction: on PostgreSQL the UPDATE takes
    the job's row lock, so no reclaimer can take the job until this transaction ends.

    Raises
    ------
    LeaseLostError
        The lease expired or was taken over; the caller must roll back (nothing was written).
    """
    now = _now(session)
    res = session.execute(
        update(Job)
        .where(_fence(job, now))
        .values(
            status="done",
            lease_owner=None,
            lease_expires_at=None,
            finished_at=now,
            updated_at=now,
        )
        .execution_options(synchronize_session=False)
    )
    if res.rowcount != 1:  # type: ignore[attr-defined]
        raise LeaseLostError(f"job {job.id} attempt {job.attempt}: lease lost, completion refused")


def fail(
    engine: Engine,
    job: ClaimedJob,
    error: str,
    *,
    permanent: bool = False,
    retry_base_s: float = RETRY_BASE_S,
    retry_cap_s: float = RETRY_CAP_S,
) -> str:
    """Record a failed attempt (fenced): back to ``queued`` after a backoff, or ``dead``.

    ``permanent`` sends it straight to ``dead`` (retrying cannot help, e.g. a missing file).
    Returns the new status. Raises :class:`LeaseLostError` if this worker no longer holds the lease.
    """
    error = _truncate(error)
    dead = permanent or job.attempt >= job.max_attempts
    with engine.begin() as conn:
        now = _now(conn)
        if dead:
            values: dict[str, Any] = {"status": "dead", "finished_at": now}
        else:
            delay = backoff_s(job.attempt, base_s=retry_base_s, cap_s=retry_cap_s)
            values = {"status": "queued", "run_after": _later(conn, delay)}
        res = conn.execute(
            update(Job)
            .where(_fence(job, now))
            .values(
                last_error=error,
                lease_owner=None,
                lease_expires_at=None,
                updated_at=now,
                **values,
            )
            .execution_options(synchronize_session=False)
        )
        if res.rowcount != 1:
            raise LeaseLostError(
                f"job {job.id} attempt {job.attempt}: lease lost, failure not recorded"
            )
        conn.execute(
            update(Passage)
            .where(Passage.id == job.passage_id)
            .values(status="failed" if dead else "queued", updated_at=utcnow())
        )
    return "dead" if dead else "queued"


def release(engine: Engine, job: ClaimedJob) -> bool:
    """Give the job back unfinished (graceful stop): queued, runnable now, attempt not counted.

    Returns False when the lease was already lost (then the job is someone else's anyway).
    """
    with engine.begin() as conn:
        now = _now(conn)
        res = conn.execute(
            update(Job)
            .where(_fence(job, now))
            .values(
                status="queued",
                attempts=Job.attempts - 1,
                run_after=now,
                lease_owner=None,
                lease_expires_at=None,
                updated_at=now,
            )
            .execution_options(synchronize_session=False)
        )
        if res.rowcount != 1:
            return False
        conn.execute(update(Passage).where(Passage.id == job.passage_id).values(status="queued"))
        return True


def queue_depth(bind: Connection | Session) -> dict[str, int]:
    """Number of jobs by status (every status present, zeros included), for ``/metrics``."""
    rows = bind.execute(select(Job.status, func.count()).group_by(Job.status)).all()
    depth = dict.fromkeys(("queued", "running", "done", "dead"), 0)
    depth.update({status: int(n) for status, n in rows})
    return depth


__all__ = [
    "DEFAULT_LEASE_S",
    "DEFAULT_MAX_ATTEMPTS",
    "ClaimedJob",
    "LeaseLostError",
    "backoff_s",
    "claim",
    "complete",
    "enqueue",
    "fail",
    "heartbeat",
    "queue_depth",
    "release",
]
