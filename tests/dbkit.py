"""Database helpers for the tests (importable as ``dbkit``; fixtures are in conftest.py)."""

from __future__ import annotations

import datetime as dt
import os
import uuid
from functools import lru_cache

from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

PG_ADMIN_URL = os.environ.get(
    "CROSSMON_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


def _psycopg_dsn(url: str) -> str:
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


@lru_cache(maxsize=1)
def postgres_unavailable_reason() -> str | None:
    """None when the test PostgreSQL server answers, else why not (tests then skip)."""
    try:
        import psycopg

        with psycopg.connect(_psycopg_dsn(PG_ADMIN_URL), connect_timeout=3):
            return None
    except Exception as exc:  # any failure means "no server for the tests"
        return f"PostgreSQL not reachable at {PG_ADMIN_URL}: {exc}"


def create_pg_database(prefix: str = "crossmon_test") -> str:
    """Create an empty throwaway database; return its SQLAlchemy URL."""
    import psycopg

    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(_psycopg_dsn(PG_ADMIN_URL), autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return make_url(PG_ADMIN_URL).set(database=name).render_as_string(hide_password=False)


def drop_pg_database(url: str) -> None:
    """Drop a database made by :func:`create_pg_database`, disconnecting its sessions."""
    import psycopg

    name = make_url(url).database
    with psycopg.connect(_psycopg_dsn(PG_ADMIN_URL), autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def add_passages(
    factory: sessionmaker[Session],
    n: int,
    *,
    crossing_code: str = "HOR-22A",
    max_attempts: int = 3,
    enqueue_jobs: bool = True,
) -> list[int]:
    """Insert ``n`` passages (fake file keys) of one crossing, each with a queued job."""
    from sqlalchemy import select

    from app.db.models import Crossing, Passage
    from app.db.queue import enqueue

    t0 = dt.datetime(2024, 1, 1, tzinfo=dt.UTC)
    with factory() as session, session.begin():
        crossing = session.scalar(select(Crossing).where(Crossing.code == crossing_code))
        if crossing is None:
            crossing = Crossing(code=crossing_code, name="test crossing", design="EV-60E")
            session.add(crossing)
            session.flush()
        start = session.scalar(select(Passage.id).order_by(Passage.id.desc()).limit(1)) or 0
        passages = [
            Passage(
                crossing_id=crossing.id,
                recorded_at=t0 + dt.timedelta(minutes=start + i),
                sha256=f"{start + i:064x}",
                size_bytes=1,
                format="csv",
                storage_key=f"{start + i:064x}",
            )
            for i in range(n)
        ]
        session.add_all(passages)
        session.flush()
        if enqueue_jobs:
            for p in passages:
                enqueue(session, p.id, max_attempts=max_attempts)
        return [p.id for p in passages]
