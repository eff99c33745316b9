"""Users, their passwords and sessions, and the audit log (all SQL of access control).

Passwords are hashed with scrypt (memory-hard, standard library): ``n=2**14, r=8, p=1`` costs
16 MiB and ~50 ms per check, which is what makes guessing expensive. The stored string names
its parameters (``scrypt$n$r$p$<salt hex>$<hash hex>``) so they can be raised later without a
migration. Session and API tokens are 256 random bits; only their SHA-256 is stored (a fast
hash is enough for secrets that cannot be guessed).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.auth_models import ROLES, AuditEvent, User, UserSession
from app.db.models import utcnow

_N, _R, _P = 2**14, 8, 1
MIN_PASSWORD_LENGTH = 10
ROLE_RANK = {role: rank for rank, role in enumerate(ROLES)}


def hash_password(password: str, *, salt: bytes | None = None) -> str:
    """The self-describing scrypt hash of ``password``."""
    salt = salt if salt is not None else secrets.token_bytes(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=_N, r=_R, p=_P, dklen=32)
    return f"scrypt${_N}${_R}${_P}${salt.hex()}${digest.hex()}"


def verify_password(password: str, stored: str) -> bool:
    """True when ``password`` matches ``stored``; False for any malformed hash."""
    try:
        scheme, n, r, p, salt_hex, digest_hex = stored.split("$")
        if scheme != "scrypt":
            return False
        digest = hashlib.scrypt(
            password.encode(),
            salt=bytes.fromhex(salt_hex),
            n=int(n),
            r=int(r),
            p=int(p),
            dklen=len(digest_hex) // 2,
        )
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(digest.hex(), digest_hex)


# A hash to verify against when the user does not exist, so that a login for an unknown name
# takes as long as one for a known name (no user enumeration by timing).
_DUMMY_HASH = hash_password("no such user", salt=b"\0" * 16)


def role_at_least(role: str, minimum: str) -> bool:
    """Whether ``role`` has every right of ``minimum`` (viewer < engineer < admin)."""
    return ROLE_RANK.get(role, -1) >= ROLE_RANK[minimum]


def create_user(session: Session, username: str, password: str, role: str) -> User:
    """Add a user (flush only). Raises ValueError for a bad role or a short password."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}")
    if len(password) < MIN_PASSWORD_LENGTH:
        raise ValueError(f"password must have at least {MIN_PASSWORD_LENGTH} characters")
    user = User(username=username, role=role, password_hash=hash_password(password))
    session.add(user)
    session.flush()
    return user


def get_user(session: Session, username: str) -> User | None:
    return session.scalar(select(User).where(User.username == username))


def authenticate(session: Session, username: str, password: str) -> User | None:
    """The active user with this name and password, else None (constant-ish time)."""
    user = get_user(session, username)
    if user is None:
        verify_password(password, _DUMMY_HASH)
        return None
    if not verify_password(password, user.password_hash) or user.disabled_at is not None:
        return None
    user.last_login_at = utcnow()
    return user


def _sha256(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def open_session(
    session: Session, user: User, *, kind: str, lifetime: dt.timedelta, name: str | None = None
) -> tuple[UserSession, str]:
    """Start a browser session or API token for ``user``; returns the row and the token.

    The plaintext token exists only in the return value.
    """
    token = f"cms_{secrets.token_urlsafe(32)}"
    row = UserSession(
        user_id=user.id,
        token_sha256=_sha256(token),
        csrf_token=secrets.token_urlsafe(32) if kind == "browser" else None,
        kind=kind,
        name=name,
        expires_at=utcnow() + lifetime,
    )
    session.add(row)
    session.flush()
    return row, token


def resolve_session(session: Session, token: str) -> tuple[UserSession, User] | None:
    """The live session of ``token`` and its user; None if unknown, expired, revoked, disabled."""
    if not token.startswith("cms_"):
        return None
    row = session.scalar(select(UserSession).where(UserSession.token_sha256 == _sha256(token)))
    if row is None or row.revoked_at is not None or row.expires_at <= utcnow():
        return None
    user = session.get(User, row.user_id)
    if user is None or user.disabled_at is not None:
        return None
    return row, user


def close_session(session: Session, token: str) -> None:
    """Revoke the session of ``token`` (logout); unknown tokens are ignored."""
    row = session.scalar(select(UserSession).where(UserSession.token_sha256 == _sha256(token)))
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()


def audit(
    session: Session,
    actor: str,
    action: str,
    *,
    target: str | None = None,
    ip: str | None = None,
    outcome: str = "ok",
    details: dict[str, Any] | None = None,
    comment: str | None = None,
) -> AuditEvent:
    """Append one audit event (flush only: it commits with the action it records).

    Never pass secrets (passwords, tokens, keys) in ``details``.
    """
    event = AuditEvent(
        actor=actor,
        action=action,
        target=target,
        ip=ip,
        outcome=outcome,
        details=details,
        comment=comment,
    )
    session.add(event)
    session.flush()
    return event


def list_audit(
    session: Session, *, since: dt.datetime | None = None, limit: int = 1000
) -> list[AuditEvent]:
    """Audit events, newest first."""
    query = select(AuditEvent).order_by(AuditEvent.at.desc(), AuditEvent.id.desc()).limit(limit)
    if since is not None:
        query = query.where(AuditEvent.at >= since)
    return list(session.scalars(query))


def list_users(session: Session) -> list[User]:
    return list(session.scalars(select(User).order_by(User.username)))
