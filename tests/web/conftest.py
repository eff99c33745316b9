"""Web fixtures: an app with two crossings of stored results (no pipeline needed)."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.db.alerts_hook import on_result_stored
from app.db.session import make_engine, make_session_factory, upgrade_to_head
from app.main import create_app
from tests.web.helpers import add_results

START = dt.datetime(2024, 1, 1, tzinfo=dt.UTC)


def populate(url: str) -> None:
    engine = make_engine(url)
    f = make_session_factory(engine)
    # Rising towards the limit (warning with a projected date) with some clipped passages.
    add_results(
        f,
        "HOR-22A",
        400,
        disp_fn=lambda i: 2.0 + 0.0012 * i + 0.05 * ((i * 7) % 5 - 2),
        every=dt.timedelta(hours=4),
        start=START,
        statuses=["ok"] * 9 + ["clipped: |a| reached 50 g"],
    )
    add_results(
        f,
        "STE-21B",
        300,
        disp_fn=lambda i: 1.0,
        band_fn=lambda i: 0.03,
        every=dt.timedelta(hours=5),
        start=START,
        crossing_kw={"design": "UIC60", "rail_pad": "stiff", "radius_m": 760.0},
    )
    # One evaluation on the final state, as the worker's hook would leave it (the
    # passage-by-passage evaluation is tested in test_db_monitoring.py).
    with f() as s, s.begin():
        on_result_stored(s, 400)  # last passage of HOR-22A
        on_result_stored(s, 700)  # last passage of STE-21B
    engine.dispose()


@pytest.fixture(scope="session")
def web_db(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('web') / 'crossmon.db'}"
    upgrade_to_head(url)
    populate(url)
    add_user(url, WEB_USER, WEB_PASSWORD, "engineer")
    return url


WEB_USER, WEB_PASSWORD = "anna", "anna-password-1"


def add_user(url: str, username: str, password: str, role: str) -> None:
    from app.db import users

    engine = make_engine(url)
    with make_session_factory(engine)() as s, s.begin():
        users.create_user(s, username, password, role)
    engine.dispose()


@pytest.fixture
def client(web_db: str, tmp_path) -> Iterator[TestClient]:
    """Signed in through the login form as the engineer ``anna`` (a session cookie, sent over
    the test client's plain http, hence cookie_secure=False); ``client.csrf`` is the
    session's CSRF token for POSTs."""
    settings = Settings(data_dir=tmp_path / "data", database_url=web_db, cookie_secure=False)
    with TestClient(create_app(settings)) as c:
        c.get("/login")  # sets the login-CSRF cookie; the form carries the same token
        r = c.post(
            "/login",
            data={
                "username": WEB_USER,
                "password": WEB_PASSWORD,
                "csrf_token": c.cookies["crossmon_login_csrf"],
            },
            follow_redirects=False,
        )
        assert r.status_code == 303, r.text
        c.csrf = c.get("/session/csrf").json()["csrf_token"]  # type: ignore[attr-defined]
        yield c
