"""Login CSRF (the sign-in form carries a token that must match its cookie) and the "API"
link of the navigation, which is shown only when /docs exists. SQLite (backend-independent)."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlalchemy import select

from app.db import users as users_repo
from app.db.auth_models import AuditEvent
from app.main import create_app
from app.web.login import LOGIN_CSRF_COOKIE
from tests.api.helpers import ADMIN
from tests.security.conftest import PASSWORD, login_form_token, security_settings


def _app(sqlite_url: str, tmp_path, *, user: bool = True, **overrides):
    app = create_app(security_settings(sqlite_url, tmp_path, **overrides))
    if user:
        with app.state.session_factory() as s:
            users_repo.create_user(s, "eve", PASSWORD, "viewer")
            s.commit()
    return app


def _logins(app) -> list[str]:
    with app.state.session_factory() as s:
        return list(s.scalars(select(AuditEvent.outcome).where(AuditEvent.action == "login")))


def test_login_form_token_matches_its_cookie(sqlite_url, tmp_path) -> None:
    with TestClient(_app(sqlite_url, tmp_path)) as c:
        page = c.get("/login")
        token = login_form_token(c)
        cookie = next(
            v for v in page.headers.get_list("set-cookie") if v.startswith(f"{LOGIN_CSRF_COOKIE}=")
        )
        assert cookie.startswith(f"{LOGIN_CSRF_COOKIE}={token};")
        flags = cookie.lower()
        assert "httponly" in flags and "samesite=strict" in flags and "path=/login" in flags
        assert login_form_token(c) == token  # a second tab gets the same token


def test_login_without_the_right_token_is_refused(sqlite_url, tmp_path) -> None:
    app = _app(sqlite_url, tmp_path)
    form = {"username": "eve", "password": PASSWORD}
    with TestClient(app) as attacker, TestClient(app) as victim:
        attacker_token = login_form_token(attacker)  # a valid pair, but the attacker's
        # A cross-site form post: the victim's browser has no login cookie (or its own).
        r = victim.post(
            "/login", data={**form, "csrf_token": attacker_token}, follow_redirects=False
        )
        assert r.status_code == 403 and "crossmon_session" not in victim.cookies
        assert "expired or was not sent by this site" in r.text
        victim_token = login_form_token(victim)
        assert victim_token != attacker_token
        for sent in ("", attacker_token, victim_token[:-1] + "A" * (victim_token[-1] != "A")):
            r = victim.post("/login", data={**form, "csrf_token": sent}, follow_redirects=False)
            assert r.status_code == 403, sent
        r = victim.post("/login", data=form, follow_redirects=False)  # no field at all
        assert r.status_code == 403 and "crossmon_session" not in victim.cookies
        # Refused before the password is checked: no sign-in, no failed attempt recorded.
        assert _logins(app) == []
        # The refusal page carries a fresh token that works.
        token = login_form_token(victim)
        r = victim.post("/login", data={**form, "csrf_token": token}, follow_redirects=False)
        assert r.status_code == 303 and "crossmon_session" in r.headers["set-cookie"]
        assert _logins(app) == ["ok"]
        cleared = [
            v for v in r.headers.get_list("set-cookie") if v.startswith(f"{LOGIN_CSRF_COOKIE}=")
        ]
        assert cleared and "max-age=0" in cleared[0].lower()


def test_api_link_only_when_docs_are_served(sqlite_url, tmp_path) -> None:
    for enabled in (True, False):
        app = _app(sqlite_url, tmp_path / str(enabled), user=False, docs_enabled=enabled)
        with TestClient(app) as c:
            docs = c.get("/docs", headers=ADMIN).status_code
            assert docs == (200 if enabled else 404)
            for page in (c.get("/login"), c.get("/", headers=ADMIN)):
                assert page.status_code == 200
                assert ('href="/docs"' in page.text) is enabled, (enabled, page.url)
