"""Crossing repository: all SQL about crossings (flushes, never commits)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Crossing

# Columns a client may set on create/update (``code`` only on create).
EDITABLE_FIELDS = (
    "site",
    "name",
    "design",
    "rail_pad",
    "direction",
    "radius_m",
    "sensor_id",
    "disp_limit_mm",
    "installed_on",
)


class CrossingExistsError(ValueError):
    """A crossing with that code is already registered."""


def get_by_code(session: Session, code: str) -> Crossing | None:
    """The crossing with ``code`` (exact, case-sensitive), or None."""
    return session.scalars(select(Crossing).where(Crossing.code == code)).one_or_none()


def list_crossings(session: Session) -> Sequence[Crossing]:
    """Every crossing, ordered by code."""
    return session.scalars(select(Crossing).order_by(Crossing.code)).all()


def create_crossing(session: Session, code: str, **fields: Any) -> Crossing:
    """Register a crossing; ``CrossingExistsError`` if the code is taken (checked, then the
    UNIQUE constraint is the last word at commit)."""
    if get_by_code(session, code) is not None:
        raise CrossingExistsError(f"crossing {code!r} already exists")
    unknown = set(fields) - set(EDITABLE_FIELDS)
    if unknown:
        raise TypeError(f"unknown crossing fields: {sorted(unknown)}")
    values = {k: v for k, v in fields.items() if v is not None}
    crossing = Crossing(code=code, **values)
    session.add(crossing)
    session.flush()
    return crossing


def update_crossing(session: Session, crossing: Crossing, changes: Mapping[str, Any]) -> Crossing:
    """Apply ``changes`` (only :data:`EDITABLE_FIELDS`; ``None`` clears a nullable field)."""
    unknown = set(changes) - set(EDITABLE_FIELDS)
    if unknown:
        raise TypeError(f"unknown crossing fields: {sorted(unknown)}")
    for key, value in changes.items():
        setattr(crossing, key, value)
    session.flush()
    return crossing
