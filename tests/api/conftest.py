"""API fixtures: an app on each backend (``database_url`` of tests/conftest.py), a client,
a registered crossing and a scoped gateway key."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.api.helpers import ADMIN, ADMIN_TOKEN, CODE, Api, reads_as_admin


@pytest.fixture
def settings(database_url: str, tmp_path) -> Settings:
    return Settings(
        data_dir=tmp_path / "data",
        database_url=database_url,
        admin_token=ADMIN_TOKEN,
        max_upload_bytes=2 * 1024 * 1024,
    )


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as c:
        yield reads_as_admin(c)


@pytest.fixture
def api(client: TestClient, settings: Settings) -> Api:
    r = client.post("/api/v1/crossings", json={"code": CODE, "name": "Hornsby"}, headers=ADMIN)
    assert r.status_code == 201, r.text
    r = client.post("/api/v1/keys", json={"name": "gw-1", "crossings": [CODE]}, headers=ADMIN)
    assert r.status_code == 201, r.text
    return Api(client, settings, r.json()["key"])
