"""SQLite connection settings that the durability guarantees rest on."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import text

from app.db.session import make_engine


def test_sqlite_commits_are_synchronous_full_in_wal(tmp_path: Path) -> None:
    # An acknowledged upload must survive a power loss: in WAL mode, synchronous=NORMAL may
    # lose the last commits, FULL (2) syncs the WAL on every commit.
    engine = make_engine(f"sqlite:///{tmp_path / 'crossmon.db'}")
    try:
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA synchronous")).scalar() == 2
            assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
    finally:
        engine.dispose()
