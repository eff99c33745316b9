"""FastAPI dependencies: settings, database sessions, the file store and authentication.

Routers never build sessions or parse ``Authorization`` themselves: they declare what they
need (``SessionDep``, ``AdminDep``, ``GatewayUpload``). Roles (issue 6) then plug in here by
adding dependencies such as ``require_role("engineer")``, without touching the routers.

Sessions: the SQLite engine opens every transaction with ``BEGIN IMMEDIATE`` (it takes the
write lock) so a read would serialise with the writers. Read-only endpoints therefore use
:data:`ReadSessionDep` (deferred transactions); endpoints that write use :data:`SessionDep`
and commit once.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Path, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session
from starlette.convertors import Convertor, register_url_convertor

from app.api.principals import SESSION_COOKIE, Principal, client_ip, require_role
from app.api.problems import ProblemError
from app.api.ratelimit import check_upload_rate
from app.config import Settings
from app.db import crossings as crossings_repo
from app.db import gateway_keys as keys_repo
from app.storage import FileStore


class CrossingCodeConvertor(Convertor[str]):
    """``{code:code}`` in a route path: a crossing code, never containing ``:``.

    So ``/crossings/X:reprocess`` can only match the ``:reprocess`` route; with the default
    ``[^/]+`` a wrong method would hit ``/crossings/{code}`` and answer 422 instead of 405.
    """

    regex = r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,31}"

    def convert(self, value: str) -> str:
        return value

    def to_string(self, value: str) -> str:
        return value


register_url_convertor("code", CrossingCodeConvertor())
CodePath = Annotated[
    str,
    Path(
        description="Crossing code, e.g. HOR-22A",
        max_length=32,
        pattern=rf"^{CrossingCodeConvertor.regex}$",
    ),
]

_bearer = HTTPBearer(auto_error=False, description="Gateway key or admin token")
_WWW_AUTH = {"WWW-Authenticate": "Bearer"}


# Trivial dependencies are ``async`` so that FastAPI calls them inline, not in the threadpool.
async def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """A read-write session; the endpoint commits (the edge owns the transaction)."""
    with request.app.state.session_factory() as session:
        yield session


def get_read_session(request: Request) -> Iterator[Session]:
    """A session whose transactions do not take SQLite's write lock."""
    with request.app.state.read_session_factory() as session:
        yield session


async def get_store(request: Request) -> FileStore:
    return request.app.state.store


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
ReadSessionDep = Annotated[Session, Depends(get_read_session)]
StoreDep = Annotated[FileStore, Depends(get_store)]
BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def _token(credentials: HTTPAuthorizationCredentials | None) -> str:
    if credentials is None or not credentials.credentials:
        raise ProblemError(
            401, "missing_credentials", "send 'Authorization: Bearer <token>'", headers=_WWW_AUTH
        )
    return credentials.credentials


_admin_role = require_role("admin")
_engineer_role = require_role("engineer")


async def require_admin(request: Request) -> Principal:
    """A user with the admin role, or ``CROSSMON_ADMIN_TOKEN`` as Bearer (an admin principal).

    401 when anonymous or the token is unknown, 403 for a gateway key or a lesser role (see
    :mod:`app.api.principals`).
    """
    return await _admin_role(request)


AdminDep = Annotated[Principal, Depends(require_admin)]


@dataclass(frozen=True)
class GatewayContext:
    """An authenticated gateway key allowed to upload to ``crossing``.

    Plain values, not ORM objects: the upload continues in another thread and session.
    """

    key_id: int | None  # None: an engineer user uploaded (browser or API token)
    key_name: str  # the key's name, or the user's audit actor ("user:alice", "admin-token")
    key_last_used_at: dt.datetime | None
    crossing_id: int
    crossing_code: str
    user_id: int | None = None  # the uploading user (None for a key and the admin token)


def _authorise_upload(request: Request, code: str, token: str) -> GatewayContext:
    with request.app.state.read_session_factory() as session:
        grant = keys_repo.check_upload_key(session, token, code)
    if grant is None:
        raise ProblemError(
            401, "invalid_credentials", "unknown or revoked gateway key", headers=_WWW_AUTH
        )
    if grant.crossing_id is None or grant.crossing_code is None:
        raise ProblemError(404, "unknown_crossing", f"no crossing with code {code!r}")
    if not grant.scoped:
        raise ProblemError(
            403, "key_not_scoped", f"this gateway key may not upload to crossing {code!r}"
        )
    return GatewayContext(
        grant.key_id, grant.key_name, grant.last_used_at, grant.crossing_id, grant.crossing_code
    )


def _authorise_user_upload(request: Request, code: str, who: Principal) -> GatewayContext:
    with request.app.state.read_session_factory() as session:
        crossing = crossings_repo.get_by_code(session, code)
    if crossing is None:
        raise ProblemError(404, "unknown_crossing", f"no crossing with code {code!r}")
    return GatewayContext(None, who.actor, None, crossing.id, crossing.code, who.user_id)


async def require_gateway_for_crossing(
    request: Request,
    code: CodePath,
    credentials: BearerDep,
) -> GatewayContext:
    """A gateway key scoped to ``code``, or an engineer (user token, browser session with its
    CSRF token, or the admin token).

    401 without valid credentials, 404 for an unknown crossing, 403 when the key is not scoped
    or the user is only a viewer, 429 over the upload rate (per IP, then per key or user).
    Runs before the request body is read. One hop to the threadpool for the database work
    (a sync dependency chain would cost three on every upload).
    """
    # Before any database work: also slows key guessing.
    check_upload_rate(request, ip=client_ip(request))
    token = credentials.credentials if credentials is not None else None
    if token and keys_repo.split_key(token) is not None:
        grant = await run_in_threadpool(_authorise_upload, request, code, token)
        check_upload_rate(request, client=f"key:{grant.key_id}")
        return grant
    if not token and SESSION_COOKIE not in request.cookies:
        _token(credentials)  # 401 missing_credentials
    principal = await _engineer_role(request)
    check_upload_rate(request, client=principal.actor)
    return await run_in_threadpool(_authorise_user_upload, request, code, principal)


GatewayUpload = Annotated[GatewayContext, Depends(require_gateway_for_crossing)]
