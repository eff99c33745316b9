"""The client IP behind reverse proxies (CROSSMON_TRUSTED_PROXIES): X-Forwarded-For is
believed only when the TCP peer is a trusted proxy, and then only the hops the trusted proxies
appended. Per-IP rate limits and the audit log use it. SQLite (backend-independent)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlalchemy import select
from starlette.datastructures import Headers

from app.api.principals import client_ip
from app.config import Settings
from app.db.auth_models import AuditEvent
from app.main import create_app
from tests.security.conftest import SCOPED, security_settings

UPLOAD = f"/api/v1/crossings/{SCOPED}/passages"


def _request(peer: str | None, proxies: list[str], *xff: str) -> SimpleNamespace:
    settings = SimpleNamespace(trusted_proxies=proxies)
    return SimpleNamespace(
        client=SimpleNamespace(host=peer) if peer else None,
        headers=Headers(raw=[(b"x-forwarded-for", v.encode()) for v in xff]),
        app=SimpleNamespace(state=SimpleNamespace(settings=settings)),
    )


@pytest.mark.parametrize(
    ("peer", "proxies", "xff", "expected"),
    [
        # Nobody trusted (the default): the header is the client's own claim.
        ("10.0.0.5", [], ["198.51.100.7"], "10.0.0.5"),
        # The peer is a trusted proxy: the address it appended is the client.
        ("10.0.0.5", ["10.0.0.0/8"], ["198.51.100.7"], "198.51.100.7"),
        # Entries left of the first untrusted hop were written by the client: ignored.
        ("10.0.0.5", ["10.0.0.0/8"], ["1.2.3.4, 198.51.100.7, 10.0.0.9"], "198.51.100.7"),
        # Several header lines count as one list, in order.
        ("10.0.0.5", ["10.0.0.0/8"], ["1.2.3.4", "198.51.100.7"], "198.51.100.7"),
        # An untrusted peer's header is ignored even if it names a trusted proxy.
        ("192.0.2.1", ["10.0.0.0/8"], ["10.0.0.9"], "192.0.2.1"),
        # Garbage stops the walk at the last hop a trusted proxy vouched for.
        ("10.0.0.5", ["10.0.0.0/8"], ["198.51.100.7, not-an-ip"], "10.0.0.5"),
        # Trusted peer without the header, or only trusted hops: the innermost one.
        ("10.0.0.5", ["10.0.0.0/8"], [], "10.0.0.5"),
        ("10.0.0.5", ["10.0.0.0/8"], ["10.1.1.1"], "10.1.1.1"),
        # IPv6 and a single-address entry.
        ("2001:db8::1", ["2001:db8::1"], ["2001:db8:ffff::7"], "2001:db8:ffff::7"),
        (None, ["10.0.0.0/8"], ["198.51.100.7"], "unknown"),
    ],
)
def test_client_ip(peer: str | None, proxies: list[str], xff: list[str], expected: str) -> None:
    assert client_ip(_request(peer, proxies, *xff)) == expected


def test_trusted_proxies_setting_is_validated() -> None:
    assert Settings(trusted_proxies=["10.0.0.1", "fd00::/8"]).trusted_proxies == [
        "10.0.0.1/32",
        "fd00::/8",
    ]
    with pytest.raises(ValidationError):
        Settings(trusted_proxies=["10.0.0.0/33"])


def _statuses(client: TestClient, forwarded: list[str]) -> list[int]:
    # Anonymous uploads: the per-IP limit counts them before authentication (401 otherwise).
    return [
        client.post(UPLOAD, content=b"x", headers={"X-Forwarded-For": f}).status_code
        for f in forwarded
    ]


def test_upload_rate_limit_ignores_forwarded_for_from_untrusted_peers(sqlite_url, tmp_path):
    settings = security_settings(sqlite_url, tmp_path, upload_rate_per_minute=2)
    with TestClient(create_app(settings), client=("10.0.0.5", 50000)) as c:
        # A client rotating X-Forwarded-For still has one bucket: its own address.
        assert _statuses(c, ["1.1.1.1", "2.2.2.2", "3.3.3.3"]) == [401, 401, 429]


def test_upload_rate_limit_per_forwarded_client_behind_a_trusted_proxy(sqlite_url, tmp_path):
    settings = security_settings(
        sqlite_url, tmp_path, upload_rate_per_minute=2, trusted_proxies=["10.0.0.0/8"]
    )
    with TestClient(create_app(settings), client=("10.0.0.5", 50000)) as c:
        # Clients behind the proxy have a bucket each, not one shared by the proxy's IP ...
        assert _statuses(c, ["1.1.1.1", "2.2.2.2", "3.3.3.3", "4.4.4.4"]) == [401] * 4
        # ... and one client is still limited, whatever it puts left of the proxy's entry.
        assert _statuses(c, ["9.9.9.9", "8.8.8.8, 9.9.9.9", "7.7.7.7, 9.9.9.9"]) == [
            401,
            401,
            429,
        ]


def test_login_audit_records_the_forwarded_client(sqlite_url, tmp_path):
    settings = security_settings(sqlite_url, tmp_path, trusted_proxies=["10.0.0.5"])
    app = create_app(settings)
    with TestClient(app, client=("10.0.0.5", 50000)) as c:
        c.post(
            "/api/v1/auth/token",
            json={"username": "nobody", "password": "wrong"},
            headers={"X-Forwarded-For": "198.51.100.7"},
        )
    with TestClient(app, client=("192.0.2.1", 50000)) as c:
        c.post(
            "/api/v1/auth/token",
            json={"username": "nobody", "password": "wrong"},
            headers={"X-Forwarded-For": "198.51.100.8"},
        )
    with app.state.session_factory() as s:
        ips = list(
            s.scalars(
                select(AuditEvent.ip).where(AuditEvent.action == "login").order_by(AuditEvent.id)
            )
        )
    assert ips == ["198.51.100.7", "192.0.2.1"]
