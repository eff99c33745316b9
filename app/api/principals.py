"""Who is calling: a signed-in user (browser cookie or API token), a gateway key, or the
bootstrap admin token — and the role checks built on that.

* Browser: the ``crossmon_session`` cookie (HttpOnly, SameSite=Lax, Secure unless
  ``CROSSMON_COOKIE_SECURE=false``). Every state-changing request that authenticates by cookie
  must carry the session's CSRF token (header ``X-CSRF-Token`` or form field ``csrf_token``);
  requests with a bearer token are not exposed to CSRF (a browser never adds that header).
* API clients: ``Authorization: Bearer cms_...`` (a user's API token, same roles).
* Gateways: ``Authorization: Bearer cmk_...`` may upload to their scoped crossings and read
  nothing: every other endpoint answers 403.
* ``CROSSMON_ADMIN_TOKEN`` (if set) acts as an admin, for bootstrapping and automation.

Roles: viewer (reads dashboards and exports) < engineer (also uploads, labels references,
acknowledges and resolves alerts, reprocesses) < admin (also crossings, users, keys, audit).
"""

from __future__ import annotations

import functools
import hmac
import ipaddress
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyCookie, HTTPBearer
from starlette.concurrency import run_in_threadpool

from app.api.problems import ProblemError
from app.db import gateway_keys as keys_repo
from app.db import users as users_repo

SESSION_COOKIE = "crossmon_session"
CSRF_HEADER = "x-csrf-token"
CSRF_FIELD = "csrf_token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
MAX_CSRF_FORM_BYTES = 64 * 1024  # larger (or unsized) form bodies must send the header
_WWW_AUTH = {"WWW-Authenticate": "Bearer"}
# Paths every route policy leaves public: the login page needs its CSS and JS.
PUBLIC_PREFIXES = ("/static/",)
# Declared only so that the OpenAPI document names the two ways to authenticate; the checks
# themselves are in current_principal (auto_error=False: they never raise).
_bearer_scheme = HTTPBearer(
    auto_error=False,
    description="A user's API token (cms_...), a gateway key (cmk_...) or the admin token",
)
_cookie_scheme = APIKeyCookie(
    name=SESSION_COOKIE, auto_error=False, description="Browser session (from POST /login)"
)


IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network


@functools.lru_cache(maxsize=8)
def _networks(cidrs: tuple[str, ...]) -> tuple[IPNetwork, ...]:
    return tuple(ipaddress.ip_network(c, strict=False) for c in cidrs)


def _trusted(address: str, networks: tuple[IPNetwork, ...]) -> bool:
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        return False
    return any(ip in net for net in networks)


def client_ip(request: Request) -> str:
    """The caller's IP, for per-IP rate limits and the audit log.

    The TCP peer, unless the peer is one of ``CROSSMON_TRUSTED_PROXIES``: then
    ``X-Forwarded-For`` is read from the right (each proxy appends the address it saw) and
    the first hop that is not a trusted proxy is the client. Entries left of it were written
    by the client itself and are never believed; an unparsable entry stops the walk at the
    last hop a trusted proxy vouched for. No trusted proxies (the default): the header is
    ignored, so a client cannot pick its own rate-limit bucket.
    """
    peer = request.client.host if request.client else "unknown"
    networks = _networks(tuple(request.app.state.settings.trusted_proxies))
    if not networks or not _trusted(peer, networks):
        return peer
    hops = [h.strip() for v in request.headers.getlist("x-forwarded-for") for h in v.split(",")]
    address = peer
    for hop in reversed(hops):
        try:
            address = str(ipaddress.ip_address(hop))
        except ValueError:
            break
        if not _trusted(address, networks):
            break
    return address


@dataclass(frozen=True)
class Principal:
    """An authenticated caller. ``role`` is None for a gateway key."""

    kind: str  # "user", "gateway", "admin_token"
    name: str
    role: str | None
    via_cookie: bool = False
    csrf_token: str | None = None
    gateway_key_id: int | None = None
    user_id: int | None = None  # users only: recorded as the uploader of their passages

    @property
    def actor(self) -> str:
        """How the audit log names this caller."""
        return {"user": "user:", "gateway": "gateway:", "admin_token": ""}[self.kind] + self.name


def _bearer(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else None


def _resolve(request: Request, bearer: str | None, cookie: str | None) -> Principal | None:
    settings = request.app.state.settings
    if bearer is not None:
        if settings.admin_token and hmac.compare_digest(
            bearer.encode(), settings.admin_token.encode()
        ):
            return Principal(kind="admin_token", name="admin-token", role="admin")
        with request.app.state.read_session_factory() as session:
            if keys_repo.split_key(bearer) is not None:
                key = keys_repo.authenticate(session, bearer)
                if key is None:
                    return None
                return Principal(kind="gateway", name=key.name, role=None, gateway_key_id=key.id)
            found = users_repo.resolve_session(session, bearer)
        if found is None:
            return None
        _row, user = found
        return Principal(kind="user", name=user.username, role=user.role, user_id=user.id)
    if cookie:
        with request.app.state.read_session_factory() as session:
            found = users_repo.resolve_session(session, cookie)
        if found is None:
            return None
        row, user = found
        return Principal(
            kind="user",
            name=user.username,
            role=user.role,
            via_cookie=True,
            csrf_token=row.csrf_token,
            user_id=user.id,
        )
    return None


async def current_principal(request: Request) -> Principal | None:
    """The caller, or None when anonymous. 401 for a bearer token that is not valid."""
    cached = getattr(request.state, "principal", False)
    if cached is not False:
        return cached
    bearer = _bearer(request)
    cookie = request.cookies.get(SESSION_COOKIE)
    principal = await run_in_threadpool(_resolve, request, bearer, cookie)
    if principal is None and bearer is not None:
        raise ProblemError(
            401, "invalid_credentials", "unknown, expired or revoked token", headers=_WWW_AUTH
        )
    request.state.principal = principal
    return principal


def _small_body(request: Request) -> bool:
    length = request.headers.get("content-length", "")
    return length.isdigit() and 0 < int(length) <= MAX_CSRF_FORM_BYTES


async def _check_csrf(request: Request, principal: Principal) -> None:
    if not principal.via_cookie or request.method in SAFE_METHODS:
        return
    sent = request.headers.get(CSRF_HEADER)
    # Only small urlencoded forms are parsed for the field: parsing a multipart body here
    # would read a whole upload before its size limit is checked (uploads send the header).
    if (
        sent is None
        and request.headers.get("content-type", "").startswith("application/x-www-form-urlencoded")
        and _small_body(request)
    ):
        sent = (await request.form()).get(CSRF_FIELD)
    expected = principal.csrf_token or ""
    if not isinstance(sent, str) or not expected or not hmac.compare_digest(sent, expected):
        raise ProblemError(
            403,
            "csrf_failed",
            "missing or wrong CSRF token: reload the page and try again",
        )


def require_role(minimum: str):  # type: ignore[no-untyped-def]
    """Dependency: a user (or the admin token) with at least ``minimum``; CSRF-checked."""

    async def dependency(
        request: Request,
        _bearer_doc: Annotated[object, Security(_bearer_scheme)] = None,
        _cookie_doc: Annotated[object, Security(_cookie_scheme)] = None,
    ) -> Principal:
        principal = await current_principal(request)
        if principal is None:
            raise ProblemError(
                401,
                "not_authenticated",
                "sign in or send 'Authorization: Bearer <token>'",
                headers=_WWW_AUTH,
            )
        if principal.kind == "gateway":
            raise ProblemError(
                403, "gateway_key_forbidden", "a gateway key may only upload passages"
            )
        if not users_repo.role_at_least(principal.role or "", minimum):
            raise ProblemError(
                403,
                "insufficient_role",
                f"this needs the {minimum} role; you are {principal.role}",
            )
        await _check_csrf(request, principal)
        return principal

    dependency.__name__ = f"require_{minimum}"
    return dependency


ViewerDep = Annotated[Principal, Depends(require_role("viewer"))]
EngineerDep = Annotated[Principal, Depends(require_role("engineer"))]
AdminRoleDep = Annotated[Principal, Depends(require_role("admin"))]
OptionalPrincipal = Annotated[Principal | None, Depends(current_principal)]


_viewer = require_role("viewer")


async def require_viewer_for_reads(
    request: Request,
    _bearer_doc: Annotated[object, Security(_bearer_scheme)] = None,
    _cookie_doc: Annotated[object, Security(_cookie_scheme)] = None,
) -> None:
    """Router-wide policy (``create_app``): every read (GET/HEAD) needs at least a viewer.

    Deny by default for reads, so a new page or endpoint cannot be left open by mistake.
    State-changing routes declare their own, stricter dependency (engineer, admin, or
    gateway-or-engineer for uploads); the authorisation table test checks every route.
    """
    if request.method not in SAFE_METHODS or request.url.path.startswith(PUBLIC_PREFIXES):
        return
    await _viewer(request)


ReadPolicy = Depends(require_viewer_for_reads)
