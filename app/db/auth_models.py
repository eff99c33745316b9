"""Tables of access control: users with roles, server-side browser sessions, the audit log.

They share :class:`app.db.models.Base`; the migration is ``migrations/versions/0003_auth.py``.

* ``users``: one row per person. ``password_hash`` is a self-describing scrypt string
  (:mod:`app.db.users`); ``role`` is viewer < engineer < admin.
* ``user_sessions``: browser sessions and API bearer tokens. Only the SHA-256 of the random
  token is stored, so a database dump does not hand out live sessions. ``kind`` tells a
  cookie session (with its CSRF token) from an API token.
* ``audit_events``: append-only record of security-relevant actions (logins, failed logins,
  key creation/revocation, alert acknowledgements, exports, reprocessing).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import CheckConstraint, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.db.models import Base, _in, utcnow

ROLES = ("viewer", "engineer", "admin")
SESSION_KINDS = ("browser", "api")


class User(Base):
    """A person who signs in to the dashboard or calls the API with a token."""

    __tablename__ = "users"
    __table_args__ = (CheckConstraint(_in("role", ROLES), name="role"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    disabled_at: Mapped[dt.datetime | None] = mapped_column()
    last_login_at: Mapped[dt.datetime | None] = mapped_column()
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class UserSession(Base):
    """A signed-in browser session or an API token of one user."""

    __tablename__ = "user_sessions"
    __table_args__ = (
        CheckConstraint(_in("kind", SESSION_KINDS), name="kind"),
        Index("ix_user_sessions_user_id", "user_id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str | None] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(16))
    name: Mapped[str | None] = mapped_column(String(128))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column()
    revoked_at: Mapped[dt.datetime | None] = mapped_column()


class AuditEvent(Base):
    """One security-relevant action: who did what to which object, from where, when."""

    __tablename__ = "audit_events"
    __table_args__ = (Index("ix_audit_events_at", "at"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    actor: Mapped[str] = mapped_column(String(128))
    action: Mapped[str] = mapped_column(String(64))
    target: Mapped[str | None] = mapped_column(String(255))
    ip: Mapped[str | None] = mapped_column(String(64))
    outcome: Mapped[str] = mapped_column(String(16), default="ok")
    details: Mapped[dict[str, Any] | None] = mapped_column()
    comment: Mapped[str | None] = mapped_column(Text)
