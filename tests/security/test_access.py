"""Access control end to end (SQLite and PostgreSQL): who may acknowledge, CSRF on cookie
sessions, session expiry and logout, the login redirect, rate limits with nothing stored, the
audit log (and no secrets in it), security headers, CORS closed by default, /docs switchable."""

from __future__ import annotations

import datetime as dt

from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from app.db.auth_models import AuditEvent, UserSession
from app.db.models import Passage
from app.db.monitoring_models import Alert
from app.main import create_app
from tests.api.helpers import ADMIN, passage_csv
from tests.security.conftest import (
    PASSWORD,
    SCOPED,
    World,
    build_world,
    post_login,
    security_settings,
)

API = "/api/v1"


def _alert(w: World) -> Alert:
    with w.client.app.state.session_factory() as s:
        return s.get(Alert, w.alert_id)


def _audit(w: World) -> list[AuditEvent]:
    with w.client.app.state.session_factory() as s:
        return list(s.scalars(select(AuditEvent).order_by(AuditEvent.id)))


def _passages(w: World) -> int:
    with w.client.app.state.session_factory() as s:
        return s.scalar(select(func.count()).select_from(Passage))


def test_gateway_key_reads_nothing(world: World) -> None:
    gw = world.auth("gateway")
    for path in (
        f"{API}/crossings",
        f"{API}/crossings/{SCOPED}",
        f"{API}/crossings/{SCOPED}/passages",
        f"{API}/auth/me",
        "/",
        "/alerts",
        "/export/passages.csv",
        f"/data/crossings/{SCOPED}/summary",
    ):
        r = world.client.get(path, headers=gw)
        assert r.status_code == 403 and r.json()["code"] == "gateway_key_forbidden", path


def test_viewer_cannot_acknowledge_engineer_can(world: World) -> None:
    w = world
    url = f"/alerts/{w.alert_id}/acknowledge"
    r = w.client.post(
        url, data={"comment": "mine"}, headers=w.auth("viewer"), follow_redirects=False
    )
    assert r.status_code == 403 and r.json()["code"] == "insufficient_role"
    assert _alert(w).state == "open"
    r = w.client.post(f"/alerts/{w.alert_id}/resolve", data={}, headers=w.auth("viewer"))
    assert r.status_code == 403 and _alert(w).state == "open"
    r = w.client.post(
        url,
        data={"comment": "booked", "who": "someone else"},
        headers=w.auth("engineer"),
        follow_redirects=False,
    )
    assert r.status_code == 303
    alert = _alert(w)
    # Who acknowledged is the authenticated user; a free-text "who" field is ignored.
    assert alert.state == "acknowledged" and alert.acknowledged_by == "engineer"
    event = [e for e in _audit(w) if e.action == "alert.acknowledge"]
    assert [(e.actor, e.target, e.comment) for e in event] == [
        ("user:engineer", f"alert:{w.alert_id}", "booked")
    ]


def test_csrf_is_enforced_for_cookie_sessions(world: World) -> None:
    w = world
    csrf = w.login("admin")
    url = f"{API}/crossings/{SCOPED}:reprocess"
    r = w.client.post(url)
    assert r.status_code == 403 and r.json()["code"] == "csrf_failed"
    r = w.client.post(url, headers={"X-CSRF-Token": "wrong" + csrf})
    assert r.status_code == 403 and r.json()["code"] == "csrf_failed"
    assert w.client.post(url, headers={"X-CSRF-Token": csrf}).status_code == 202
    # Forms carry the token as a field; the page renders it.
    assert f'value="{csrf}"' in w.client.get("/alerts").text
    ack = f"/alerts/{w.alert_id}/acknowledge"
    assert w.client.post(ack, data={"comment": "x"}).status_code == 403
    assert _alert(w).state == "open"
    # A form too large to parse for the token (> 64 KiB) must send the header instead.
    r = w.client.post(ack, data={"csrf_token": csrf, "comment": "x" * 70_000})
    assert r.status_code == 403 and _alert(w).state == "open"
    r = w.client.post(ack, data={"csrf_token": csrf}, follow_redirects=False)
    assert r.status_code == 303 and _alert(w).acknowledged_by == "admin"
    # An upload from the browser: cookie + header (the upload page's XHR).
    r = w.client.post(
        f"{API}/crossings/{SCOPED}/passages",
        content=passage_csv(seed=9),
        headers={"Content-Type": "text/csv"},
    )
    assert r.status_code == 403 and r.json()["code"] == "csrf_failed"
    r = w.client.post(
        f"{API}/crossings/{SCOPED}/passages",
        content=passage_csv(seed=9),
        headers={"Content-Type": "text/csv", "X-CSRF-Token": csrf},
    )
    assert r.status_code == 202, r.text


def test_session_expiry_and_logout(world: World) -> None:
    w = world
    c = w.client
    csrf = w.login("viewer")
    assert c.get(f"{API}/auth/me").json() == {"kind": "user", "name": "viewer", "role": "viewer"}
    assert "Sign out" in c.get("/").text
    cookie = c.cookies.get("crossmon_session")
    with c.app.state.session_factory() as s:  # the session's lifetime has passed
        s.execute(update(UserSession).values(expires_at=dt.datetime(2000, 1, 1, tzinfo=dt.UTC)))
        s.commit()
    assert c.get(f"{API}/auth/me").status_code == 401
    r = c.get("/", headers={"Accept": "text/html"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=%2F"
    csrf = w.login("viewer")
    cookie = c.cookies.get("crossmon_session")
    assert c.post("/logout", data={}).status_code == 403  # logout is CSRF-protected too
    r = c.post("/logout", data={"csrf_token": csrf}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login"
    assert "crossmon_session" not in c.cookies
    c.cookies.set("crossmon_session", cookie)  # the old cookie replayed: revoked
    assert c.get(f"{API}/auth/me").status_code == 401
    assert [e.action for e in _audit(w) if e.actor == "user:viewer"] == ["login", "login", "logout"]


def test_login_redirect_and_cookie_flags(world: World) -> None:
    c = world.client
    r = c.get(
        "/crossings/HOR-22A?types=X2", headers={"Accept": "text/html"}, follow_redirects=False
    )
    assert r.status_code == 303
    assert r.headers["location"] == "/login?next=%2Fcrossings%2FHOR-22A%3Ftypes%3DX2"
    # API clients get problem JSON, never a redirect.
    r = c.get(f"{API}/crossings", headers={"Accept": "text/html,application/json"})
    assert r.status_code == 401 and r.headers["content-type"] == "application/problem+json"
    assert c.get("/login?next=/alerts").status_code == 200
    r = post_login(c, username="viewer", password="wrong-password", next="/alerts")
    assert r.status_code == 401 and "crossmon_session" not in c.cookies
    r = post_login(c, username="viewer", password=PASSWORD, next="//evil.example/")
    assert r.status_code == 303 and r.headers["location"] == "/"  # no open redirect
    flags = next(
        v for v in r.headers.get_list("set-cookie") if v.startswith("crossmon_session=")
    ).lower()
    assert "httponly" in flags and "samesite=lax" in flags and "secure" not in flags
    failed = [e for e in _audit(world) if e.outcome == "failed"]
    assert [(e.actor, e.action) for e in failed] == [("user:viewer", "login")]


def test_secure_cookie_by_default(sqlite_url: str, tmp_path) -> None:
    settings = security_settings(sqlite_url, tmp_path).model_copy(update={"cookie_secure": True})
    # https: the client sends the Secure login-CSRF cookie back, as a browser would.
    with TestClient(create_app(settings), base_url="https://testserver") as c:
        w = build_world(c, settings)
        r = post_login(c, username="viewer", password=PASSWORD)
        assert r.status_code == 303
        assert all("secure" in v.lower() for v in r.headers.get_list("set-cookie"))
        assert w.key


def test_upload_rate_limit_429_and_nothing_stored(database_url: str, tmp_path) -> None:
    settings = security_settings(database_url, tmp_path, upload_rate_per_minute=3)
    with TestClient(create_app(settings)) as c:
        w = build_world(c, settings)  # two uploads (admin token) already counted for this IP
        before = _passages(w)
        headers = {**w.auth("gateway"), "Content-Type": "text/csv"}
        url = f"{API}/crossings/{SCOPED}/passages"
        assert c.post(url, content=passage_csv(seed=20), headers=headers).status_code == 202
        r = c.post(url, content=passage_csv(seed=21), headers=headers)
        assert r.status_code == 429 and r.json()["code"] == "rate_limited"
        assert 1 <= int(r.headers["retry-after"]) <= 60
        # Another client from the same IP is limited too (per IP), and so are batches.
        r = c.post(
            url,
            content=passage_csv(seed=22),
            headers={**w.auth("engineer"), "Content-Type": "text/csv"},
        )
        assert r.status_code == 429
        r = c.post(
            f"{url}:batch", content=b"PK", headers={**headers, "Content-Type": "application/zip"}
        )
        assert r.status_code == 429
        assert _passages(w) == before + 1
        assert sorted(p.name for p in (settings.effective_store_dir).rglob("*") if p.is_file())
        assert len([p for p in settings.effective_store_dir.rglob("*") if p.is_file()]) == (
            before + 1
        )


def test_login_rate_limit(sqlite_url: str, tmp_path) -> None:
    settings = security_settings(sqlite_url, tmp_path, login_rate_per_minute=2)
    with TestClient(create_app(settings)) as c:
        body = {"username": "nobody", "password": "wrong-password"}
        assert c.post(f"{API}/auth/token", json=body).status_code == 401
        assert c.post(f"{API}/auth/token", json=body).status_code == 401
        r = c.post(f"{API}/auth/token", json=body)
        assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
        r = post_login(c, **body)
        assert r.status_code == 429 and "retry-after" in r.headers


def test_audit_log_records_actions_without_secrets(world: World) -> None:
    w = world
    c = w.client
    admin = w.auth("admin")
    r = c.post(f"{API}/keys", json={"name": "gw-audit", "crossings": [SCOPED]}, headers=admin)
    key, key_id = r.json()["key"], r.json()["id"]
    assert c.post(f"{API}/keys/{key_id}:revoke", headers=admin).status_code == 200
    assert (
        c.post(
            f"{API}/users",
            json={"username": "neo", "password": "neo-password-1", "role": "viewer"},
            headers=admin,
        ).status_code
        == 201
    )
    assert (
        c.patch(f"{API}/users/neo", json={"password": "neo-password-2"}, headers=admin).status_code
        == 200
    )
    token = c.post(f"{API}/auth/token", json={"username": "neo", "password": "neo-password-2"})
    assert token.status_code == 201
    r = c.get("/export/passages.csv?crossing=HOR-22A", headers=w.auth("viewer"))
    assert r.status_code == 200
    assert (
        c.post(f"{API}/crossings/{SCOPED}:reprocess", headers=w.auth("engineer")).status_code == 202
    )
    events = {(e.actor, e.action, e.target) for e in _audit(w)}
    assert ("user:admin", "key.create", f"key:{key_id}") in events
    assert ("user:admin", "key.revoke", f"key:{key_id}") in events
    assert ("user:admin", "user.create", "neo") in events
    assert ("user:admin", "user.update", "neo") in events
    assert ("user:neo", "login", None) in events
    assert ("user:viewer", "export", "/export/passages.csv") in events
    assert ("user:engineer", "reprocess", SCOPED) in events
    # Viewable and exportable by admins only.
    assert c.get(f"{API}/audit", headers=w.auth("engineer")).status_code == 403
    listed = c.get(f"{API}/audit", headers=admin).json()
    assert {e["action"] for e in listed} >= {"key.create", "export", "reprocess"}
    csv = c.get(f"{API}/audit.csv", headers=admin).text
    assert csv.splitlines()[0] == "at,actor,action,target,ip,outcome,details,comment"
    everything = csv + str(listed)
    for secret in (
        key,
        key.split("_", 2)[2],
        "neo-password-1",
        "neo-password-2",
        PASSWORD,
        token.json()["token"],
        *w.tokens.values(),
    ):
        assert secret not in everything


def test_headers_cors_docs(sqlite_url: str, tmp_path) -> None:
    settings = security_settings(sqlite_url, tmp_path)
    with TestClient(create_app(settings)) as c:
        for path in ("/login", "/healthz", f"{API}/crossings"):
            r = c.get(path, headers={"Origin": "https://evil.example"})
            csp = r.headers["content-security-policy"]
            assert "script-src 'self';" in csp and "frame-ancestors 'none'" in csp
            assert r.headers["x-content-type-options"] == "nosniff"
            assert "access-control-allow-origin" not in r.headers  # CORS closed by default
        assert c.get("/docs").status_code == 200
    closed = settings.model_copy(
        update={"docs_enabled": False, "cors_origins": ["https://ops.example"]}
    )
    with TestClient(create_app(closed)) as c:
        assert c.get("/docs").status_code == 404 and c.get("/openapi.json").status_code == 404
        r = c.get("/healthz", headers={"Origin": "https://ops.example"})
        assert r.headers["access-control-allow-origin"] == "https://ops.example"
        r = c.get("/healthz", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in r.headers
    assert ADMIN  # the admin token is an admin principal (used by build_world)


def test_secrets_from_files(tmp_path) -> None:
    """CROSSMON_SECRETS_DIR: one file per setting, named like the variable (docker secrets)."""
    from app.config import Settings

    (tmp_path / "crossmon_admin_token").write_text("t0ken-from-a-file\n")
    assert Settings(_secrets_dir=tmp_path).admin_token == "t0ken-from-a-file"
