"""The migrations are the schema: reversible, at head, and in step with the models."""

from __future__ import annotations

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from app.db.models import import_all_models
from app.db.session import (
    alembic_config,
    current_revisions,
    head_revisions,
    make_engine,
    schema_is_current,
    upgrade_to_head,
)


def _tables(engine) -> set[str]:
    return set(inspect(engine).get_table_names()) - {"alembic_version"}


def test_upgrade_head_matches_models(engine):
    assert schema_is_current(engine)
    assert current_revisions(engine) == head_revisions()
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        diff = compare_metadata(ctx, import_all_models())
    assert diff == [], diff


def test_downgrade_to_base_and_back(database_url):
    engine = make_engine(database_url)
    try:
        full = _tables(engine)
        assert {"crossings", "passages", "passage_results", "jobs", "gateway_keys"} <= full
        command.downgrade(alembic_config(database_url), "base")
        assert _tables(engine) == set()
        assert not schema_is_current(engine)
        upgrade_to_head(database_url)
        assert _tables(engine) == full
        upgrade_to_head(database_url)  # idempotent
        assert schema_is_current(engine)
    finally:
        engine.dispose()


def test_unreachable_database_is_not_current(tmp_path):
    engine = make_engine("postgresql+psycopg://postgres@127.0.0.1:1/none?connect_timeout=1")
    assert not schema_is_current(engine)
    engine.dispose()


def test_sqlite_pragmas(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000
    engine.dispose()
