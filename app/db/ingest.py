"""Passage ingestion and read queries of the API (all SQL here; flushes, never commits).

The caller (an API request, the import command) owns the transaction: it calls
:func:`add_passage` and commits once, so the passage row and its job become visible together.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import ColumnElement, Insert, and_, case, exists, func, insert, or_, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from app.db import queue
from app.db.models import Job, Passage, PassageResult, utcnow

ACTIVE_JOB_STATUSES = ("queued", "running")


def find_duplicate(session: Session, crossing_id: int, sha256: str) -> Passage | None:
    """The passage of ``crossing_id`` with this content hash, if already stored."""
    return session.scalars(
        select(Passage).where(Passage.crossing_id == crossing_id, Passage.sha256 == sha256)
    ).one_or_none()


@dataclass(frozen=True)
class StoredPassage:
    """Id, status and hash of a stored passage (what an upload answers with)."""

    id: int
    status: str
    sha256: str


def find_stored(session: Session, crossing_id: int, sha256: str) -> StoredPassage | None:
    """Like :func:`find_duplicate` without loading the ORM object (upload hot path)."""
    row = session.execute(
        select(Passage.id, Passage.status, Passage.sha256).where(
            Passage.crossing_id == crossing_id, Passage.sha256 == sha256
        )
    ).first()
    return StoredPassage(row.id, row.status, row.sha256) if row is not None else None


def known_hashes(session: Session, crossing_id: int) -> set[str]:
    """Content hashes already stored for a crossing (the resumable import skips them)."""
    return set(session.scalars(select(Passage.sha256).where(Passage.crossing_id == crossing_id)))


def _insert_passage(dialect: str) -> Insert:
    """``INSERT INTO passages ... ON CONFLICT (crossing_id, sha256) DO NOTHING RETURNING id``."""
    table = Passage.__table__
    ins = {"sqlite": sqlite.insert, "postgresql": postgresql.insert}.get(dialect)
    if ins is None:  # no ON CONFLICT: the UNIQUE constraint raises, the caller handles it
        return insert(table).returning(table.c.id)
    stmt = ins(table).on_conflict_do_nothing(index_elements=["crossing_id", "sha256"])
    return stmt.returning(table.c.id)


# Built once: executing a prepared statement with a parameter dict skips SQLAlchemy's
# per-call construction and coercion of ``.values(...)`` (a third of the insert's CPU).
_PASSAGE_INSERTS = {d: _insert_passage(d) for d in ("sqlite", "postgresql", "default")}
_JOB_INSERT = insert(Job.__table__)


def add_passage(
    session: Session,
    *,
    crossing_id: int,
    sha256: str,
    size_bytes: int,
    format: str,
    storage_key: str,
    recorded_at: dt.datetime,
    fs_hz: float | None,
    duration_s: float | None,
    metadata: dict[str, Any] | None,
    max_attempts: int = queue.DEFAULT_MAX_ATTEMPTS,
    uploaded_by_key_id: int | None = None,
    uploaded_by_user_id: int | None = None,
) -> StoredPassage | None:
    """Insert a queued passage and its analysis job (no commit); ``None`` for a duplicate.

    A duplicate (same crossing and sha256 already stored, or committed meanwhile by a
    concurrent upload) inserts nothing: ``ON CONFLICT DO NOTHING`` on SQLite and PostgreSQL,
    where PostgreSQL waits for the concurrent transaction and only skips if it committed. The
    UNIQUE constraint stays the arbiter; on another dialect it raises ``IntegrityError``.
    Two Core statements, no ORM unit of work: this is the upload's hot path.
    """
    now = utcnow()
    conn = session.connection()
    stmt = _PASSAGE_INSERTS.get(conn.dialect.name, _PASSAGE_INSERTS["default"])
    passage_id = conn.execute(
        stmt,
        {
            "crossing_id": crossing_id,
            "recorded_at": recorded_at,
            "received_at": now,
            "sha256": sha256,
            "size_bytes": size_bytes,
            "format": format,
            "storage_key": storage_key,
            "status": "queued",
            "fs_hz": fs_hz,
            "duration_s": duration_s,
            "metadata": metadata or None,
            "updated_at": now,
            "uploaded_by_key_id": uploaded_by_key_id,
            "uploaded_by_user_id": uploaded_by_user_id,
        },
    ).scalar()
    if passage_id is None:
        return None
    # The same row as queue.enqueue(session, passage_id, max_attempts=...) would add.
    conn.execute(
        _JOB_INSERT,
        {
            "passage_id": passage_id,
            "kind": "analyse",
            "status": "queued",
            "attempts": 0,
            "max_attempts": max_attempts,
            "run_after": now,
            "created_at": now,
            "updated_at": now,
        },
    )
    return StoredPassage(passage_id, "queued", sha256)


def get_passage(session: Session, passage_id: int) -> Passage | None:
    return session.get(Passage, passage_id)


def current_result(session: Session, passage_id: int) -> PassageResult | None:
    """The current (latest stored) result of a passage, if any."""
    return session.scalars(
        select(PassageResult).where(
            PassageResult.passage_id == passage_id, PassageResult.is_current.is_(True)
        )
    ).one_or_none()


def pending_jobs(session: Session, passage_id: int) -> int:
    """Number of queued or running jobs of a passage (reprocessing in progress)."""
    return (
        session.scalar(
            select(func.count(Job.id)).where(
                Job.passage_id == passage_id, Job.status.in_(ACTIVE_JOB_STATUSES)
            )
        )
        or 0
    )


def last_job(session: Session, passage_id: int) -> Job | None:
    return session.scalars(
        select(Job).where(Job.passage_id == passage_id).order_by(Job.id.desc()).limit(1)
    ).first()


@dataclass(frozen=True)
class PassageCursor:
    """Keyset position: the last row of the previous page (order: recorded_at desc, id desc)."""

    recorded_at: dt.datetime
    passage_id: int


def list_passages(
    session: Session,
    crossing_id: int,
    *,
    recorded_from: dt.datetime | None = None,
    recorded_to: dt.datetime | None = None,
    status: str | None = None,
    train_type: str | None = None,
    after: PassageCursor | None = None,
    limit: int = 100,
) -> list[tuple[Passage, PassageResult | None]]:
    """Passages of a crossing, newest first, with their current result.

    ``recorded_from`` is inclusive, ``recorded_to`` exclusive. Keyset pagination on
    (recorded_at, id) uses ``ix_passages_crossing_id_recorded_at``: a page costs the same
    whatever its depth.
    """
    stmt = (
        select(Passage, PassageResult)
        .outerjoin(
            PassageResult,
            and_(PassageResult.passage_id == Passage.id, PassageResult.is_current.is_(True)),
        )
        .where(Passage.crossing_id == crossing_id)
    )
    if recorded_from is not None:
        stmt = stmt.where(Passage.recorded_at >= recorded_from)
    if recorded_to is not None:
        stmt = stmt.where(Passage.recorded_at < recorded_to)
    if status is not None:
        stmt = stmt.where(Passage.status == status)
    if train_type is not None:
        stmt = stmt.where(PassageResult.train_type == train_type)
    if after is not None:
        # Expanded row-value comparison: portable and index-friendly on both backends.
        stmt = stmt.where(
            or_(
                Passage.recorded_at < after.recorded_at,
                and_(Passage.recorded_at == after.recorded_at, Passage.id < after.passage_id),
            )
        )
    stmt = stmt.order_by(Passage.recorded_at.desc(), Passage.id.desc()).limit(limit)
    return [(p, r) for p, r in session.execute(stmt).all()]


def reprocess_crossing(
    session: Session, crossing_id: int, *, max_attempts: int = queue.DEFAULT_MAX_ATTEMPTS
) -> tuple[int, int]:
    """Enqueue a new analysis job for every passage of a crossing (flush only).

    Passages that already have a queued or running job are skipped (that job will run the
    current algorithm anyway). Results are not touched: the worker replaces the current
    result only once the new one is stored. Returns ``(enqueued, skipped)``.
    """
    active = exists().where(Job.passage_id == Passage.id, Job.status.in_(ACTIVE_JOB_STATUSES))
    ids: Sequence[int] = session.scalars(
        select(Passage.id).where(Passage.crossing_id == crossing_id, ~active).order_by(Passage.id)
    ).all()
    total = (
        session.scalar(select(func.count(Passage.id)).where(Passage.crossing_id == crossing_id))
        or 0
    )
    for pid in ids:
        queue.enqueue(session, pid, max_attempts=max_attempts)
    return len(ids), total - len(ids)


@dataclass(frozen=True)
class QueueStats:
    """What /metrics exports (all from the shared database, so every process agrees)."""

    jobs_by_status: dict[str, int]
    passages_by_status: dict[str, int]
    jobs_with_error: int
    attempts_total: int
    results_by_status: dict[str, int]
    processing_seconds_sum: float | None
    processing_seconds_count: int


def _seconds_between(
    session: Session, start: ColumnElement[Any], end: ColumnElement[Any]
) -> ColumnElement[float]:
    """``end - start`` in seconds, computed by the database."""
    if session.get_bind().dialect.name == "sqlite":
        # UTCDateTime stores 'YYYY-MM-DD HH:MM:SS.ffffff' text; julianday keeps about 10 us.
        return (func.julianday(end) - func.julianday(start)) * 86400.0
    return func.extract("epoch", end - start)


def queue_stats(session: Session) -> QueueStats:
    """Everything /metrics shows, in one aggregate per table (cheap at 100k jobs).

    The jobs table is scanned once: counts, attempts, errors and the processing time of done
    jobs (``finished_at - started_at``) are summed by the database, grouped by status.
    """
    done_s = _seconds_between(session, Job.started_at, Job.finished_at)
    timed = and_(Job.started_at.is_not(None), Job.finished_at.is_not(None))
    job_rows = session.execute(
        select(
            Job.status,
            func.count(),
            func.coalesce(func.sum(Job.attempts), 0),
            func.count(Job.last_error),
            func.coalesce(func.sum(case((timed, done_s), else_=0.0)), 0.0),
            func.count(case((timed, 1))),
        ).group_by(Job.status)
    ).all()
    passages = session.execute(select(Passage.status, func.count()).group_by(Passage.status)).all()
    results = session.execute(
        select(PassageResult.status, func.count()).group_by(PassageResult.status)
    ).all()
    done = [r for r in job_rows if r[0] == "done"]
    return QueueStats(
        jobs_by_status={r[0]: int(r[1]) for r in job_rows},
        passages_by_status={k: int(v) for k, v in passages},
        jobs_with_error=sum(int(r[3]) for r in job_rows),
        attempts_total=sum(int(r[2]) for r in job_rows),
        results_by_status={k: int(v) for k, v in results},
        processing_seconds_sum=float(done[0][4]) if done else 0.0,
        processing_seconds_count=int(done[0][5]) if done else 0,
    )
