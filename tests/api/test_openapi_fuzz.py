"""Schemathesis against the OpenAPI document (SQLite): no 5xx, responses match their
schemas, status codes and content types are documented, Allow headers and undeclared
methods are right, schema-violating requests are refused. Auth is supplied by the test
(admin token, gateway key), so the auth-probing checks are left to the access-control suite:
``ignored_auth`` in tests/security/test_openapi_auth.py, ``object_level_authorization`` with
five identities in tests/security/test_object_authorization.py."""

from __future__ import annotations

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck
from hypothesis import settings as hsettings
from schemathesis.checks import ignored_auth, missing_required_header, positive_data_acceptance

from app.config import Settings
from app.db.session import upgrade_to_head
from app.main import create_app
from tests.api.helpers import ADMIN, ADMIN_TOKEN, CODE


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    url = f"sqlite:///{d}/crossmon.db"
    upgrade_to_head(url)
    app = create_app(Settings(data_dir=d, database_url=url, admin_token=ADMIN_TOKEN))
    with TestClient(app) as c:
        assert c.post("/api/v1/crossings", json={"code": CODE}, headers=ADMIN).status_code == 201
        key = c.post(
            "/api/v1/keys", json={"name": "gw", "crossings": [CODE]}, headers=ADMIN
        ).json()["key"]
    app.state.fuzz_key = key
    return app


@pytest.fixture(scope="module")
def api_schema(fuzz_app):
    return schemathesis.openapi.from_asgi("/openapi.json", fuzz_app)


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@hsettings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_openapi(case, fuzz_app):
    if (
        case.method == "POST"
        and "/passages" in case.path
        and case.path.startswith("/api/v1/crossings/")
    ):
        token = fuzz_app.state.fuzz_key
    else:
        token = ADMIN_TOKEN
    case.headers = {**(case.headers or {}), "Authorization": f"Bearer {token}"}
    # positive_data_acceptance is left out too: a schema-valid opaque cursor or binary body
    # need not be one this API issued or a readable passage file (422 is the right answer).
    case.call_and_validate(
        excluded_checks=[ignored_auth, missing_required_header, positive_data_acceptance]
    )
