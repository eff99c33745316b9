"""Access-control fixtures: an app on each backend with two crossings (one passage each), a
gateway key scoped to one of them, a spare key, an open alert, and one API token per role."""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.config import Settings
from app.db import users as users_repo
from app.db.models import Crossing
from app.db.monitoring_models import Alert
from app.main import create_app
from tests.api.helpers import ADMIN, ADMIN_TOKEN, passage_csv

SCOPED, UNSCOPED = "HOR-22A", "STE-21B"
PASSWORD = "a-long-password-1"


def login_form_token(client: TestClient) -> str:
    """GET /login: the login-CSRF token of its form (the response also sets the cookie)."""
    page = client.get("/login")
    assert page.status_code == 200, page.text
    match = re.search(r'name="csrf_token" value="([^"]+)"', page.text)
    assert match, "the login form has no csrf_token field"
    return match.group(1)


def post_login(client: TestClient, **form: str):
    """Submit the login form as a browser does: with the form's CSRF token."""
    return client.post(
        "/login", data={**form, "csrf_token": login_form_token(client)}, follow_redirects=False
    )


@dataclass
class World:
    client: TestClient
    settings: Settings
    key: str  # gateway key scoped to SCOPED
    spare_key_id: int  # a key the table may revoke
    passage_scoped: int
    passage_unscoped: int
    alert_id: int
    tokens: dict[str, str] = field(default_factory=dict)  # role -> cms_ API token

    def auth(self, who: str) -> dict[str, str]:
        """Headers of ``who``: anonymous, gateway, viewer, engineer, admin."""
        if who == "anonymous":
            return {}
        if who == "gateway":
            return {"Authorization": f"Bearer {self.key}"}
        return {"Authorization": f"Bearer {self.tokens[who]}"}

    def login(self, username: str, password: str = PASSWORD) -> str:
        """Sign in through the login form (cookie session); the session's CSRF token."""
        r = post_login(self.client, username=username, password=password)
        assert r.status_code == 303, r.text
        return self.client.get("/session/csrf").json()["csrf_token"]


def security_settings(database_url: str, tmp_path, **overrides) -> Settings:
    return Settings(
        data_dir=tmp_path / "data",
        database_url=database_url,
        admin_token=ADMIN_TOKEN,
        cookie_secure=False,  # the test client talks plain http
        **overrides,
    )


def build_world(client: TestClient, settings: Settings) -> World:
    c = client
    for code in (SCOPED, UNSCOPED):
        assert c.post("/api/v1/crossings", json={"code": code}, headers=ADMIN).status_code == 201
    key = c.post("/api/v1/keys", json={"name": "gw", "crossings": [SCOPED]}, headers=ADMIN)
    spare = c.post("/api/v1/keys", json={"name": "spare", "crossings": [SCOPED]}, headers=ADMIN)
    ids = []
    for i, code in enumerate((SCOPED, UNSCOPED)):
        r = c.post(
            f"/api/v1/crossings/{code}/passages",
            content=passage_csv(seed=i),
            headers={**ADMIN, "Content-Type": "text/csv"},
        )
        assert r.status_code == 202, r.text
        ids.append(r.json()["passage_id"])
    factory = c.app.state.session_factory
    tokens = {}
    with factory() as s:
        crossing_id = s.scalar(select(Crossing.id).where(Crossing.code == SCOPED))
        alert = Alert(
            crossing_id=crossing_id,
            kind="displacement",
            level="warning",
            state="open",
            value=2.9,
            threshold=3.0,
            message="test alert",
        )
        s.add(alert)
        for role in ("viewer", "engineer", "admin"):
            user = users_repo.create_user(s, role, PASSWORD, role)
            _row, tokens[role] = users_repo.open_session(
                s, user, kind="api", lifetime=dt.timedelta(hours=1)
            )
        s.commit()
        alert_id = alert.id
    return World(
        c, settings, key.json()["key"], spare.json()["id"], ids[0], ids[1], alert_id, tokens
    )


@pytest.fixture
def world(database_url: str, tmp_path) -> Iterator[World]:
    settings = security_settings(database_url, tmp_path)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield build_world(c, settings)


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    """SQLite only, for behaviour that does not depend on the database backend."""
    from app.db.session import upgrade_to_head

    url = f"sqlite:///{tmp_path / 'crossmon.db'}"
    upgrade_to_head(url)
    return url
