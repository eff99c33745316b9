"""SQLAlchemy 2 typed models of crossmon's relational schema.

The schema itself is created only by the Alembic migrations in ``migrations/``; these models
must stay in step with them (``tests/db/test_migrations.py`` compares the two).

Design notes
------------
* Every timestamp is a timezone-aware UTC ``datetime`` in Python. :class:`UTCDateTime` stores
  ``timestamptz`` on PostgreSQL and a fixed-width naive-UTC ISO string on SQLite (which has no
  time type), so comparisons in SQL (``lease_expires_at > :now``) are correct on both.
* Results are versioned: one :class:`PassageResult` row per (passage, algorithm version).
  ``is_current`` marks the row the API and trends read; a partial unique index guarantees at
  most one current row per passage. Reprocessing inserts the new row and flips the flag in the
  same transaction, so the old result stays readable until the new one is stored.
* Axles and bogies are small JSON lists on the result row (one row read per passage, no join);
  the last-bogie signature is a float32 little-endian blob on :data:`SIGNATURE_GRID_M`.
* Indexes are sized for ~100 000 passages per installation: trend and list queries filter by
  crossing and time (``ix_passages_crossing_id_recorded_at``), the queue claims by
  (status, run_after) and reclaims by (status, lease_expires_at).
"""

from __future__ import annotations

import datetime as dt
from typing import Any, ClassVar

import numpy as np
from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Column,
    Date,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    TypeDecorator,
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

# Stable constraint names so migrations can drop/alter them on every backend.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

PASSAGE_STATUSES = ("queued", "processing", "done", "rejected", "failed")
JOB_STATUSES = ("queued", "running", "done", "dead")
RESULT_STATUSES = ("ok", "rejected")
RAIL_PADS = ("soft", "stiff")
DIRECTIONS = ("facing", "trailing")


def utcnow() -> dt.datetime:
    """Current time, timezone-aware UTC."""
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator[dt.datetime]):
    """Timezone-aware UTC datetimes on every backend.

    Binding a naive datetime is refused (ambiguous); aware values are converted to UTC.
    On SQLite the value is stored as ``YYYY-MM-DD HH:MM:SS.ffffff`` (always with microseconds,
    SQLAlchemy's SQLite format) so string order equals time order; results come back aware.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Dialect) -> Any:
        if value is None:
            return None
        if not isinstance(value, dt.datetime):
            raise TypeError(f"UTCDateTime needs a datetime, got {type(value).__name__}")
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError("naive datetime refused: pass a timezone-aware (UTC) datetime")
        value = value.astimezone(dt.UTC)
        if dialect.name == "sqlite":
            return value.replace(tzinfo=None)
        return value

    def process_result_value(self, value: Any, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        if isinstance(value, str):  # raw text from a hand-written SQLite query
            value = dt.datetime.fromisoformat(value)
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        dt.datetime: UTCDateTime(),
        dict[str, Any]: JSON,
        list[Any]: JSON,
    }


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Crossing(Base):
    """A monitored crossing panel with one sleeper sensor."""

    __tablename__ = "crossings"
    __table_args__ = (
        CheckConstraint(_in("rail_pad", RAIL_PADS), name="rail_pad"),
        CheckConstraint(_in("direction", DIRECTIONS), name="direction"),
        CheckConstraint("disp_limit_mm > 0", name="disp_limit_positive"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)  # e.g. "HOR-22A"
    site: Mapped[str | None] = mapped_column(String(128))
    name: Mapped[str | None] = mapped_column(String(200))
    design: Mapped[str | None] = mapped_column(String(32))  # e.g. "EV-60E", "UIC60"
    rail_pad: Mapped[str | None] = mapped_column(String(8))  # soft | stiff
    direction: Mapped[str | None] = mapped_column(String(8))  # facing | trailing
    radius_m: Mapped[float | None] = mapped_column(Float)
    sensor_id: Mapped[str | None] = mapped_column(String(64))
    disp_limit_mm: Mapped[float] = mapped_column(Float, default=3.0, server_default=text("3.0"))
    installed_on: Mapped[dt.date | None] = mapped_column(Date)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    passages: Mapped[list[Passage]] = relationship(back_populates="crossing", lazy="raise")


# Which crossings a gateway key may upload to.
gateway_key_crossings = Table(
    "gateway_key_crossings",
    Base.metadata,
    Column(
        "gateway_key_id",
        Integer,
        ForeignKey("gateway_keys.id", ondelete="CASCADE"),
        primary_key=True,
    ),
    Column(
        "crossing_id",
        Integer,
        ForeignKey("crossings.id", ondelete="CASCADE"),
        primary_key=True,
        index=True,
    ),
)


class Gateway(Base):
    """A field gateway (data logger) that uploads passages; owns one or more keys."""

    __tablename__ = "gateways"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(128), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    keys: Mapped[list[GatewayKey]] = relationship(back_populates="gateway", lazy="raise")


class GatewayKey(Base):
    """An API key: shown once, stored as a salted hash, looked up by its public prefix.

    ``key_hash`` holds a self-describing string (e.g. ``scrypt$n$r$p$<salt hex>$<hash hex>``)
    so the hashing parameters can change without a migration.
    """

    __tablename__ = "gateway_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    gateway_id: Mapped[int | None] = mapped_column(
        ForeignKey("gateways.id", ondelete="CASCADE"), index=True
    )
    name: Mapped[str] = mapped_column(String(128))
    prefix: Mapped[str] = mapped_column(String(32), unique=True)
    key_hash: Mapped[str] = mapped_column(String(255))
    revoked_at: Mapped[dt.datetime | None] = mapped_column()
    last_used_at: Mapped[dt.datetime | None] = mapped_column()
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    gateway: Mapped[Gateway | None] = relationship(back_populates="keys", lazy="raise")
    crossings: Mapped[list[Crossing]] = relationship(
        secondary=gateway_key_crossings, lazy="selectin"
    )


class Passage(Base):
    """One uploaded train passage file. The raw bytes live in the file store (``storage_key``)."""

    __tablename__ = "passages"
    __table_args__ = (
        # Dedupe: the same content for the same crossing is one passage.
        UniqueConstraint("crossing_id", "sha256"),
        # Keyset pagination and trend queries: WHERE crossing_id = ? ORDER BY recorded_at, id.
        Index("ix_passages_crossing_id_recorded_at", "crossing_id", "recorded_at", "id"),
        Index("ix_passages_status", "status"),
        CheckConstraint(_in("status", PASSAGE_STATUSES), name="status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    crossing_id: Mapped[int] = mapped_column(ForeignKey("crossings.id", ondelete="RESTRICT"))
    recorded_at: Mapped[dt.datetime] = mapped_column()
    received_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    sha256: Mapped[str] = mapped_column(String(64))
    size_bytes: Mapped[int] = mapped_column(Integer)
    format: Mapped[str] = mapped_column(String(16))  # csv, tsv, npy, npz (+ .gz)
    storage_key: Mapped[str] = mapped_column(String(128))
    status: Mapped[str] = mapped_column(String(16), default="queued")
    reject_reason: Mapped[str | None] = mapped_column(Text)
    algorithm_version: Mapped[str | None] = mapped_column(String(64))  # of the current result
    fs_hz: Mapped[float | None] = mapped_column(Float)
    duration_s: Mapped[float | None] = mapped_column(Float)
    file_metadata: Mapped[dict[str, Any] | None] = mapped_column("metadata", JSON)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    # Who uploaded it (migration 0005): the gateway key, or the user (session or API token).
    # Neither for the bootstrap admin token and for passages stored before 0005.
    uploaded_by_key_id: Mapped[int | None] = mapped_column(
        ForeignKey("gateway_keys.id", ondelete="SET NULL")
    )
    uploaded_by_user_id: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL")
    )

    crossing: Mapped[Crossing] = relationship(back_populates="passages", lazy="raise")
    results: Mapped[list[PassageResult]] = relationship(
        back_populates="passage", lazy="raise", cascade="all, delete-orphan"
    )
    current_result: Mapped[PassageResult | None] = relationship(
        primaryjoin="and_(Passage.id == PassageResult.passage_id, PassageResult.is_current)",
        viewonly=True,
        uselist=False,
        lazy="raise",
    )


class PassageResult(Base):
    """Indicators of one passage for one algorithm version (every scalar of the core's result).

    ``axles`` is ``[{"t_s": float, "disp_mm": float}, ...]``, ``bogies`` is
    ``[{"t_s": float, "max_disp_mm": float}, ...]`` (as ``PassageResult.to_json()``).
    ``last_bogie_signature`` is float32 little-endian on ``SIGNATURE_GRID_M`` (mm, down +).
    """

    __tablename__ = "passage_results"
    __table_args__ = (
        UniqueConstraint("passage_id", "algorithm_version"),
        # At most one current result per passage (partial unique index on both backends).
        Index(
            "uq_passage_results_current",
            "passage_id",
            unique=True,
            sqlite_where=text("is_current"),
            postgresql_where=text("is_current"),
        ),
        CheckConstraint(_in("status", RESULT_STATUSES), name="status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    passage_id: Mapped[int] = mapped_column(ForeignKey("passages.id", ondelete="CASCADE"))
    algorithm_version: Mapped[str] = mapped_column(String(64))
    is_current: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    job_id: Mapped[int | None] = mapped_column(Integer)  # the job that stored it (audit)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    status: Mapped[str] = mapped_column(String(16))  # ok | rejected
    reject_reason: Mapped[str | None] = mapped_column(Text)
    fs_hz: Mapped[float] = mapped_column(Float)
    duration_s: Mapped[float] = mapped_column(Float)
    peak_acc_g: Mapped[float] = mapped_column(Float)
    speed_mps: Mapped[float | None] = mapped_column(Float)
    speed_source: Mapped[str | None] = mapped_column(String(16))  # given|identified|estimated
    speed_uncertainty_mps: Mapped[float | None] = mapped_column(Float)
    train_type: Mapped[str | None] = mapped_column(String(64))
    train_subtype: Mapped[str | None] = mapped_column(String(64))
    similarity: Mapped[float | None] = mapped_column(Float)
    similarities: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    reference_set_version: Mapped[str | None] = mapped_column(String(64))
    cutoff_hz: Mapped[float | None] = mapped_column(Float)
    max_disp_mm: Mapped[float | None] = mapped_column(Float)
    mean_axle_max_disp_mm: Mapped[float | None] = mapped_column(Float)
    last_bogie_max_disp_mm: Mapped[float | None] = mapped_column(Float)
    band_rms_mm: Mapped[float | None] = mapped_column(Float)
    long_wave_energy_share: Mapped[float | None] = mapped_column(Float)
    quasi_static_max_disp_mm: Mapped[float | None] = mapped_column(Float)
    transient_end_s: Mapped[float | None] = mapped_column(Float)
    axle_count: Mapped[int] = mapped_column(Integer, default=0)
    bogie_count: Mapped[int] = mapped_column(Integer, default=0)
    flags: Mapped[list[Any]] = mapped_column(JSON, default=list)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    axles: Mapped[list[Any]] = mapped_column(JSON, default=list)
    bogies: Mapped[list[Any]] = mapped_column(JSON, default=list)
    last_bogie_signature: Mapped[bytes | None] = mapped_column(LargeBinary)

    passage: Mapped[Passage] = relationship(back_populates="results", lazy="raise")

    @property
    def last_bogie_signature_mm(self) -> np.ndarray | None:
        """The last-bogie signature as float64 mm on ``SIGNATURE_GRID_M`` (or None)."""
        if self.last_bogie_signature is None:
            return None
        return np.frombuffer(self.last_bogie_signature, dtype="<f4").astype(np.float64)

    @staticmethod
    def pack_signature(signature_mm: np.ndarray | None) -> bytes | None:
        """Pack a signature (mm) as float32 little-endian bytes."""
        if signature_mm is None:
            return None
        return np.ascontiguousarray(signature_mm, dtype="<f4").tobytes()


class Job(Base):
    """A unit of work in the SQL job queue (see ``app/db/queue.py`` and ``docs/queue.md``)."""

    __tablename__ = "jobs"
    __table_args__ = (
        Index("ix_jobs_status_run_after", "status", "run_after"),
        Index("ix_jobs_status_lease_expires_at", "status", "lease_expires_at"),
        Index("ix_jobs_passage_id", "passage_id"),
        CheckConstraint(_in("status", JOB_STATUSES), name="status"),
        CheckConstraint("attempts >= 0 AND max_attempts >= 1", name="attempts"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    passage_id: Mapped[int] = mapped_column(ForeignKey("passages.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32), default="analyse")
    status: Mapped[str] = mapped_column(String(16), default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=5)
    run_after: Mapped[dt.datetime] = mapped_column(default=utcnow)
    lease_owner: Mapped[str | None] = mapped_column(String(128))
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column()
    last_error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column()  # claim of the current attempt
    finished_at: Mapped[dt.datetime | None] = mapped_column()


# Modules that add tables to Base.metadata (owned by other parts of the service).
MODEL_MODULES = ("app.db.monitoring_models", "app.db.auth_models", "app.db.references")


def import_all_models() -> MetaData:
    """Import every model module so ``Base.metadata`` holds the whole schema; return it."""
    import contextlib
    import importlib

    for name in MODEL_MODULES:
        with contextlib.suppress(ModuleNotFoundError):
            importlib.import_module(name)
    return Base.metadata
