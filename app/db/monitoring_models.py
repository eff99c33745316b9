"""Tables of the monitoring layer: alerts, their event history and the rules' last state.

They share :class:`app.db.models.Base` (one metadata, one Alembic history); the migration is
``migrations/versions/0002_alerts.py``. The pure rules live in :mod:`app.monitoring.alerts`.

* ``alerts``: one row per alert episode. ``state`` follows open -> acknowledged -> resolved;
  ``level`` follows the rule while the alert is active. Never deleted.
* ``alert_events``: append-only history (opened, relevel, acknowledged, resolved,
  auto_resolved) with who, when and a comment.
* ``alert_rule_states``: per (crossing, rule) the level at the last evaluation. Hysteresis and
  edge-triggered opening need the previous level even when no alert is active, and the
  overview reads its status from here, so the dashboard shows the state the rules saw.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import CheckConstraint, Float, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import Mapped, mapped_column, relationship

from app.db.models import Base, _in, utcnow

ALERT_KINDS = ("displacement", "band_rms", "silent")
ALERT_LEVELS = ("ok", "warning", "alarm")
ALERT_STATES = ("open", "acknowledged", "resolved")
ALERT_EVENTS = ("opened", "relevel", "acknowledged", "resolved", "auto_resolved")


class Alert(Base):
    """One alert episode of one rule on one crossing."""

    __tablename__ = "alerts"
    __table_args__ = (
        Index("ix_alerts_crossing_id_state", "crossing_id", "state"),
        Index("ix_alerts_state_opened_at", "state", "opened_at"),
        CheckConstraint(_in("kind", ALERT_KINDS), name="kind"),
        CheckConstraint(_in("level", ALERT_LEVELS), name="level"),
        CheckConstraint(_in("state", ALERT_STATES), name="state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    crossing_id: Mapped[int] = mapped_column(ForeignKey("crossings.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(16))
    level: Mapped[str] = mapped_column(String(16))
    state: Mapped[str] = mapped_column(String(16), default="open")
    value: Mapped[float | None] = mapped_column(Float)
    threshold: Mapped[float | None] = mapped_column(Float)
    message: Mapped[str] = mapped_column(Text, default="")
    details: Mapped[dict[str, Any] | None] = mapped_column()
    opened_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    # Data time (recorded_at of the passage that triggered it) vs. wall time above.
    opened_data_at: Mapped[dt.datetime | None] = mapped_column()
    acknowledged_by: Mapped[str | None] = mapped_column(String(128))
    acknowledged_at: Mapped[dt.datetime | None] = mapped_column()
    acknowledged_comment: Mapped[str | None] = mapped_column(Text)
    resolved_by: Mapped[str | None] = mapped_column(String(128))
    resolved_at: Mapped[dt.datetime | None] = mapped_column()
    resolved_comment: Mapped[str | None] = mapped_column(Text)

    events: Mapped[list[AlertEvent]] = relationship(
        back_populates="alert", lazy="raise", order_by="AlertEvent.id"
    )


class AlertEvent(Base):
    """One change in an alert's life (append-only)."""

    __tablename__ = "alert_events"
    __table_args__ = (
        Index("ix_alert_events_alert_id", "alert_id"),
        CheckConstraint(_in("event", ALERT_EVENTS), name="event"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    alert_id: Mapped[int] = mapped_column(ForeignKey("alerts.id", ondelete="CASCADE"))
    event: Mapped[str] = mapped_column(String(16))
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    actor: Mapped[str] = mapped_column(String(128), default="system")
    level: Mapped[str | None] = mapped_column(String(16))
    value: Mapped[float | None] = mapped_column(Float)
    comment: Mapped[str | None] = mapped_column(Text)

    alert: Mapped[Alert] = relationship(back_populates="events", lazy="raise")


class AlertRuleState(Base):
    """Level of one rule on one crossing at its last evaluation."""

    __tablename__ = "alert_rule_states"
    __table_args__ = (CheckConstraint(_in("level", ALERT_LEVELS), name="level"),)

    crossing_id: Mapped[int] = mapped_column(
        ForeignKey("crossings.id", ondelete="CASCADE"), primary_key=True
    )
    kind: Mapped[str] = mapped_column(String(16), primary_key=True)
    level: Mapped[str] = mapped_column(String(16), default="ok")
    value: Mapped[float | None] = mapped_column(Float)
    message: Mapped[str | None] = mapped_column(Text)
    details: Mapped[dict[str, Any] | None] = mapped_column()
    baseline: Mapped[float | None] = mapped_column(Float)  # band-RMS baseline, mm
    evaluated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
