"""Gateway API keys: created once, stored as a salted hash, scoped, revocable.

A key reads ``cmk_<prefix>_<secret>``. ``prefix`` (12 hex) is public and indexed, so a request
costs one row lookup; ``secret`` (256 random bits) is never stored: only
``scrypt$n$r$p$<salt hex>$<hash hex>`` of it. The secret is random and long, so scrypt is run
with a small cost (n=2**10, about 1 ms): brute force of a 256-bit secret is hopeless whatever
the cost, and a low cost keeps the upload latency down. The stored string names its
parameters, so they can change without a migration.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Crossing, Gateway, GatewayKey, gateway_key_crossings, utcnow

KEY_SCHEME = "cmk"
_N, _R, _P = 2**10, 8, 1
# Writing last_used_at on every upload would turn each into an extra row update; this
# resolution is plenty for "is this gateway still alive".
LAST_USED_RESOLUTION = dt.timedelta(seconds=60)


def _hash_secret(secret: str, salt: bytes, n: int = _N, r: int = _R, p: int = _P) -> str:
    digest = hashlib.scrypt(secret.encode(), salt=salt, n=n, r=r, p=p, dklen=32)
    return f"scrypt${n}${r}${p}${salt.hex()}${digest.hex()}"


def _verify_secret(secret: str, stored: str) -> bool:
    try:
        scheme, n, r, p, salt_hex, digest_hex = stored.split("$")
        if scheme != "scrypt":
            return False
        expected = _hash_secret(secret, bytes.fromhex(salt_hex), int(n), int(r), int(p))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(expected.split("$")[-1], digest_hex)


def split_key(plaintext: str) -> tuple[str, str] | None:
    """``(prefix, secret)`` of a well-formed key, else None."""
    parts = plaintext.strip().split("_", 2)
    if len(parts) != 3 or parts[0] != KEY_SCHEME or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]


def create_key(
    session: Session, name: str, crossings: Sequence[Crossing]
) -> tuple[GatewayKey, str]:
    """Create a key for the gateway ``name`` scoped to ``crossings``.

    Returns the row and the plaintext key, which exists only in this return value.
    """
    gateway = session.scalars(select(Gateway).where(Gateway.name == name)).one_or_none()
    if gateway is None:
        gateway = Gateway(name=name)
        session.add(gateway)
        session.flush()
    prefix = secrets.token_hex(6)
    secret = secrets.token_urlsafe(32)
    key = GatewayKey(
        gateway_id=gateway.id,
        name=name,
        prefix=prefix,
        key_hash=_hash_secret(secret, secrets.token_bytes(16)),
        crossings=list(crossings),
    )
    session.add(key)
    session.flush()
    return key, f"{KEY_SCHEME}_{prefix}_{secret}"


# sha256(plaintext key) -> the stored hash it was verified against. Saves the scrypt cost
# (a few ms of CPU) on every upload of a busy gateway. Only keys that verified are kept, the
# row is still read on every request (revocation and scope act at once), and a changed
# ``key_hash`` invalidates the entry.
_VERIFIED: dict[str, str] = {}
_VERIFIED_MAX = 4096


def authenticate(session: Session, plaintext: str) -> GatewayKey | None:
    """The active key matching ``plaintext`` (constant-time hash check), else None."""
    parts = split_key(plaintext)
    if parts is None:
        return None
    prefix, secret = parts
    key = session.scalars(select(GatewayKey).where(GatewayKey.prefix == prefix)).one_or_none()
    if key is None or key.revoked_at is not None:
        return None
    return key if _verified(plaintext, secret, key.key_hash) else None


def _verified(plaintext: str, secret: str, key_hash: str) -> bool:
    fingerprint = hashlib.sha256(plaintext.encode()).hexdigest()
    cached = _VERIFIED.get(fingerprint)
    if cached is not None and hmac.compare_digest(cached, key_hash):
        return True
    if not _verify_secret(secret, key_hash):
        return False
    if len(_VERIFIED) >= _VERIFIED_MAX:
        _VERIFIED.clear()
    _VERIFIED[fingerprint] = key_hash
    return True


@dataclass(frozen=True)
class UploadGrant:
    """What an upload needs to know about its key and target crossing (plain values)."""

    key_id: int
    key_name: str
    last_used_at: dt.datetime | None
    crossing_id: int | None  # None: no crossing with that code
    crossing_code: str | None
    scoped: bool  # the key may upload to that crossing


def check_upload_key(session: Session, plaintext: str, code: str) -> UploadGrant | None:
    """The grant of an active key ``plaintext`` for crossing ``code``, else None (bad key).

    One Core round trip (key, crossing and scope together): this runs on every upload, where
    ORM loading of the key and its crossing list cost more than the rest of the request.
    """
    parts = split_key(plaintext)
    if parts is None:
        return None
    prefix, secret = parts
    scoped = (
        select(gateway_key_crossings.c.crossing_id)
        .where(
            gateway_key_crossings.c.gateway_key_id == GatewayKey.id,
            gateway_key_crossings.c.crossing_id == Crossing.id,
        )
        .exists()
    )
    row = session.execute(
        select(
            GatewayKey.id,
            GatewayKey.name,
            GatewayKey.key_hash,
            GatewayKey.revoked_at,
            GatewayKey.last_used_at,
            Crossing.id.label("crossing_id"),
            Crossing.code,
            scoped.label("scoped"),
        )
        .select_from(GatewayKey)
        .outerjoin(Crossing, Crossing.code == code)
        .where(GatewayKey.prefix == prefix)
    ).first()
    if row is None or row.revoked_at is not None:
        return None
    if not _verified(plaintext, secret, row.key_hash):
        return None
    return UploadGrant(
        key_id=row.id,
        key_name=row.name,
        last_used_at=row.last_used_at,
        crossing_id=row.crossing_id,
        crossing_code=row.code,
        scoped=bool(row.scoped) and row.crossing_id is not None,
    )


def is_scoped_to(key: GatewayKey, crossing: Crossing) -> bool:
    """Whether ``key`` may upload to ``crossing``."""
    return any(c.id == crossing.id for c in key.crossings)


def touch(session: Session, key_id: int, now: dt.datetime | None = None) -> None:
    """Record a use of the key (at :data:`LAST_USED_RESOLUTION`)."""
    now = now or utcnow()
    key = session.get(GatewayKey, key_id)
    if key is None:
        return
    if key.last_used_at is None or now - key.last_used_at >= LAST_USED_RESOLUTION:
        key.last_used_at = now
        session.flush()


def get_key(session: Session, key_id: int) -> GatewayKey | None:
    return session.get(GatewayKey, key_id)


def get_key_by_prefix(session: Session, prefix: str) -> GatewayKey | None:
    return session.scalars(select(GatewayKey).where(GatewayKey.prefix == prefix)).one_or_none()


def list_keys(session: Session) -> Sequence[GatewayKey]:
    """Every key (revoked too), newest first."""
    return session.scalars(select(GatewayKey).order_by(GatewayKey.id.desc())).all()


def revoke(session: Session, key: GatewayKey, now: dt.datetime | None = None) -> GatewayKey:
    """Revoke ``key`` (idempotent: the first revocation time is kept)."""
    if key.revoked_at is None:
        key.revoked_at = now or utcnow()
        session.flush()
    return key
