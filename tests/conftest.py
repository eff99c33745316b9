"""Shared test fixtures: a migrated database on SQLite and on the machine's PostgreSQL.

``database_url`` is parametrised over ``"sqlite"`` (a temporary file in WAL mode) and
``"postgresql"`` (a throwaway database created on 127.0.0.1:5432 as user ``postgres`` and
dropped afterwards; marked ``postgres``). The schema is always built by ``alembic upgrade head``
so the tests exercise the migrations, never ``metadata.create_all``.

Override the PostgreSQL server with ``CROSSMON_TEST_PG_URL`` (an admin URL to any database of
the server, default ``postgresql+psycopg://postgres@127.0.0.1:5432/postgres``).

The database modules are imported inside the fixtures, so that the tests of the pure core
(tests/processing, tests/monitoring) run without any database or web import
(tests/processing/test_core_imports.py checks it).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session, sessionmaker

sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """URL of an empty database migrated to head, on each backend; removed afterwards."""
    from dbkit import create_pg_database, drop_pg_database, postgres_unavailable_reason

    from app.db.session import upgrade_to_head

    if request.param == "sqlite":
        path = tmp_path_factory.mktemp("db") / "crossmon.db"
        url = f"sqlite:///{path}"
        upgrade_to_head(url)
        yield url
        return
    reason = postgres_unavailable_reason()
    if reason:
        pytest.skip(reason)
    url = create_pg_database()
    try:
        upgrade_to_head(url)
        yield url
    finally:
        drop_pg_database(url)


@pytest.fixture
def engine(database_url: str) -> Iterator[Engine]:
    from app.db.session import make_engine

    eng = make_engine(database_url)
    yield eng
    eng.dispose()


@pytest.fixture
def session_factory(engine: Engine) -> sessionmaker[Session]:
    from app.db.session import make_session_factory

    return make_session_factory(engine)


@pytest.fixture
def passage_factory(session_factory: sessionmaker[Session]) -> Callable[..., list[int]]:
    """``passage_factory(n, **kw)`` inserts n passages with queued jobs; returns their ids."""

    from dbkit import add_passages

    def make(n: int, **kw: object) -> list[int]:
        return add_passages(session_factory, n, **kw)  # type: ignore[arg-type]

    return make
