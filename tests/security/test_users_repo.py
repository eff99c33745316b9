"""Users, passwords, sessions and the audit log in the data layer (SQLite and PostgreSQL)."""

from __future__ import annotations

import datetime as dt

import pytest

from app.db import users as repo
from app.db.models import utcnow


def test_password_hash_is_salted_scrypt_and_verifies() -> None:
    a = repo.hash_password("correct horse battery")
    b = repo.hash_password("correct horse battery")
    assert a != b  # salted
    assert a.startswith("scrypt$16384$8$1$")
    assert "correct horse" not in a
    assert repo.verify_password("correct horse battery", a)
    assert not repo.verify_password("correct horse batterY", a)
    assert not repo.verify_password("x", "not-a-hash")
    assert not repo.verify_password("x", "scrypt$zz$8$1$00$00")


def test_roles_are_ordered() -> None:
    assert repo.role_at_least("admin", "engineer")
    assert repo.role_at_least("engineer", "viewer")
    assert not repo.role_at_least("viewer", "engineer")
    assert not repo.role_at_least("nobody", "viewer")


def test_create_user_refuses_short_password_and_unknown_role(session_factory) -> None:
    with session_factory() as s:
        with pytest.raises(ValueError, match="at least"):
            repo.create_user(s, "bob", "short", "viewer")
        with pytest.raises(ValueError, match="role"):
            repo.create_user(s, "bob", "long enough password", "superuser")


def test_authenticate_and_session_lifecycle(session_factory) -> None:
    with session_factory() as s:
        user = repo.create_user(s, "eve", "a long password", "engineer")
        s.commit()
        assert repo.authenticate(s, "eve", "wrong password") is None
        assert repo.authenticate(s, "nobody", "a long password") is None
        assert repo.authenticate(s, "eve", "a long password").id == user.id
        row, token = repo.open_session(s, user, kind="browser", lifetime=dt.timedelta(hours=1))
        s.commit()
        assert row.token_sha256 != token and token not in row.token_sha256
        assert row.csrf_token
        found = repo.resolve_session(s, token)
        assert found is not None and found[1].username == "eve"
        assert repo.resolve_session(s, token + "x") is None
        repo.close_session(s, token)
        s.commit()
        assert repo.resolve_session(s, token) is None


def test_expired_session_and_disabled_user_are_refused(session_factory) -> None:
    with session_factory() as s:
        user = repo.create_user(s, "old", "a long password", "viewer")
        _row, expired = repo.open_session(s, user, kind="api", lifetime=dt.timedelta(seconds=-1))
        _row, live = repo.open_session(s, user, kind="api", lifetime=dt.timedelta(hours=1))
        s.commit()
        assert repo.resolve_session(s, expired) is None
        assert repo.resolve_session(s, live) is not None
        user.disabled_at = utcnow()
        s.commit()
        assert repo.resolve_session(s, live) is None
        assert repo.authenticate(s, "old", "a long password") is None


def test_audit_log_is_newest_first(session_factory) -> None:
    with session_factory() as s:
        repo.audit(s, "user:a", "login", ip="127.0.0.1")
        repo.audit(s, "user:a", "export", target="passages.csv", details={"rows": 3})
        s.commit()
        events = repo.list_audit(s)
        assert [e.action for e in events] == ["export", "login"]
        assert events[0].details == {"rows": 3}
