"""Engines, sessions and schema migration for SQLite (embedded) and PostgreSQL (scale-out).

SQLite
    WAL journal (readers never block the writer), ``busy_timeout`` (writers wait instead of
    failing), foreign keys on, and every transaction opened with ``BEGIN IMMEDIATE`` so a
    transaction that reads then writes takes the write lock up front and cannot hit the
    "database is locked" upgrade deadlock. This is the SQLAlchemy recipe for pysqlite
    ("Serializable isolation / Savepoints / Transactional DDL"): pysqlite's own BEGIN handling
    is switched off and SQLAlchemy's ``begin`` event emits ours. A read-only caller that wants a
    deferred transaction may use ``engine.execution_options(sqlite_begin="DEFERRED")``.
PostgreSQL
    psycopg 3 (``postgresql+psycopg://``; a bare ``postgresql://`` URL is upgraded to it),
    ``pool_pre_ping`` so a restarted server costs one failed checkout, not a failed request.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, event
from sqlalchemy.engine import URL, Connection, Engine, make_url
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
MIGRATIONS_DIR = Path(__file__).resolve().parents[2] / "migrations"
ALEMBIC_INI = Path(__file__).resolve().parents[2] / "alembic.ini"


def normalise_url(url: str | URL) -> URL:
    """Parse ``url``; route PostgreSQL through psycopg 3 whatever driver the URL names."""
    u = make_url(url)
    if u.get_backend_name() == "postgresql" and u.get_driver_name() != "psycopg":
        u = u.set(drivername="postgresql+psycopg")
    return u


def _sqlite_on_connect(dbapi_connection: Any, _record: Any) -> None:
    # Let SQLAlchemy's "begin" event own BEGIN (pysqlite would emit a deferred one itself).
    dbapi_connection.isolation_level = None
    cur = dbapi_connection.cursor()
    try:
        cur.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
        cur.execute("PRAGMA journal_mode = WAL")
        cur.execute("PRAGMA foreign_keys = ON")
        # FULL: a commit is on disk before it returns, so an acknowledged upload survives a power
        # loss, not only a process crash (NORMAL in WAL mode may lose the last commits). It costs
        # one WAL fsync per commit (0.2 ms on this machine's disk).
        cur.execute("PRAGMA synchronous = FULL")
    finally:
        cur.close()


def _sqlite_on_begin(conn: Connection) -> None:
    mode = conn.get_execution_options().get("sqlite_begin", "IMMEDIATE")
    if mode not in ("IMMEDIATE", "DEFERRED", "EXCLUSIVE"):
        raise ValueError(f"sqlite_begin must be IMMEDIATE, DEFERRED or EXCLUSIVE, not {mode!r}")
    conn.exec_driver_sql(f"BEGIN {mode}")


def make_engine(url: str | URL, **kwargs: Any) -> Engine:
    """Create an engine configured for crossmon's concurrency model.

    Parameters
    ----------
    url
        SQLAlchemy URL: ``sqlite:///path/to/crossmon.db`` or ``postgresql+psycopg://...``.
    **kwargs
        Passed to :func:`sqlalchemy.create_engine` (e.g. ``pool_size``).
    """
    u = normalise_url(url)
    if u.get_backend_name() == "sqlite":
        connect_args = dict(kwargs.pop("connect_args", {}))
        # The pool hands a connection to one thread at a time; threads share the pool.
        connect_args.setdefault("check_same_thread", False)
        connect_args.setdefault("timeout", SQLITE_BUSY_TIMEOUT_MS / 1000)
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(u, connect_args=connect_args, **kwargs)
        event.listen(engine, "connect", _sqlite_on_connect)
        event.listen(engine, "begin", _sqlite_on_begin)
        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(u, **kwargs)


def reader(engine: Engine) -> Engine:
    """The same engine for read-only work: on SQLite, transactions start ``BEGIN DEFERRED``
    (a reader in WAL mode then never waits for, nor blocks, the writer). Same pool."""
    return engine.execution_options(sqlite_begin="DEFERRED")


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Session factory; ``expire_on_commit=False`` so objects stay readable after the commit."""
    return sessionmaker(bind=engine, expire_on_commit=False, autoflush=False)


# Name used in docs/CONTRACTS.md.
session_factory = make_session_factory


def alembic_config(url: str | URL | None = None) -> Any:
    """An Alembic ``Config`` pointing at ``migrations/``, for ``url`` if given."""
    from alembic.config import Config

    cfg = Config(str(ALEMBIC_INI)) if ALEMBIC_INI.exists() else Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    if url is not None:
        # ConfigParser interpolation: escape % (URL-encoded passwords).
        rendered = normalise_url(url).render_as_string(hide_password=False)
        cfg.set_main_option("sqlalchemy.url", rendered.replace("%", "%%"))
    return cfg


def upgrade_to_head(url: str | URL) -> None:
    """Apply every pending migration to the database at ``url`` (idempotent)."""
    from alembic import command

    engine = make_engine(url)
    try:
        with engine.begin() as conn:
            cfg = alembic_config(url)
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")
    finally:
        engine.dispose()


def head_revisions() -> set[str]:
    """The revision ids at the head of ``migrations/``."""
    from alembic.script import ScriptDirectory

    return set(ScriptDirectory.from_config(alembic_config()).get_heads())


def current_revisions(engine: Engine) -> set[str]:
    """The revision ids the database at ``engine`` is stamped with (empty if none)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return set(MigrationContext.configure(conn).get_current_heads())


def schema_is_current(engine: Engine) -> bool:
    """True when the database is reachable and migrated to head (for ``/readyz``)."""
    from sqlalchemy.exc import DBAPIError

    try:
        return current_revisions(engine) == head_revisions()
    except DBAPIError:
        return False
