"""Schemathesis with the auth-probing check the API suite leaves out (tests/api/
test_openapi_fuzz.py): for every operation that declares security, a request that succeeds
with credentials is replayed without them and with invalid ones, and must then be refused
(``ignored_auth``); plus no 5xx and responses matching their schemas. SQLite; few examples
(one confirmation per operation is enough for ``ignored_auth``)."""

from __future__ import annotations

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck
from hypothesis import settings as hsettings
from schemathesis.checks import (
    ignored_auth,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from app.db.session import upgrade_to_head
from app.main import create_app
from tests.api.helpers import ADMIN_TOKEN
from tests.security.conftest import build_world, security_settings


@pytest.fixture(scope="module")
def auth_app(tmp_path_factory):
    d = tmp_path_factory.mktemp("authfuzz")
    url = f"sqlite:///{d}/crossmon.db"
    upgrade_to_head(url)
    settings = security_settings(url, d)
    app = create_app(settings)
    with TestClient(app) as c:
        app.state.world_key = build_world(c, settings).key
    return app


@pytest.fixture(scope="module")
def auth_schema(auth_app):
    return schemathesis.openapi.from_asgi("/openapi.json", auth_app)


schema = schemathesis.pytest.from_fixture("auth_schema")


@schema.parametrize()
@hsettings(max_examples=2, deadline=None, suppress_health_check=list(HealthCheck))
def test_declared_auth_is_enforced(case, auth_app):
    upload = case.method == "POST" and "/passages" in case.path and "/crossings/" in case.path
    token = auth_app.state.world_key if upload else ADMIN_TOKEN
    # Passed as call headers (not into case.headers) so that schemathesis knows they are the
    # explicit, valid credentials; it then probes the same request without and with bad ones.
    case.call_and_validate(
        headers={"Authorization": f"Bearer {token}"},
        checks=[
            ignored_auth,
            not_a_server_error,
            response_schema_conformance,
            status_code_conformance,
        ],
    )
