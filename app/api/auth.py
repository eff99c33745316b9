"""Sign-in for API clients, the current user, user administration and the audit log.

Browser sign-in (the login form and cookie) is :mod:`app.web.login`; both share
:func:`sign_in`, which rate-limits, checks the password and writes the audit log.
"""

from __future__ import annotations

import datetime as dt
import io
from typing import Annotated

from fastapi import APIRouter, Path, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from app.api.principals import AdminRoleDep, client_ip, current_principal
from app.api.problems import ProblemError, problem_responses
from app.api.ratelimit import SlidingWindowLimiter, retry_after_header
from app.api.schemas import IsoDatetime
from app.db import users as repo
from app.db.auth_models import ROLES, User

router = APIRouter(tags=["access"])

UsernameField = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")]


class TokenRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    username: UsernameField
    password: Annotated[str, Field(min_length=1, max_length=1024)]
    name: Annotated[str, Field(max_length=128)] = "api"
    days: Annotated[float, Field(gt=0, le=366)] = 30.0


class TokenOut(BaseModel):
    token: str = Field(description="Bearer token; shown once")
    username: str
    role: str
    expires_at: dt.datetime


class Me(BaseModel):
    kind: str
    name: str
    role: str | None


class UserOut(BaseModel):
    username: str
    role: str
    created_at: dt.datetime
    last_login_at: dt.datetime | None
    disabled: bool

    @classmethod
    def of(cls, user: User) -> UserOut:
        return cls(
            username=user.username,
            role=user.role,
            created_at=user.created_at,
            last_login_at=user.last_login_at,
            disabled=user.disabled_at is not None,
        )


class UserCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    username: UsernameField
    password: Annotated[str, Field(min_length=repo.MIN_PASSWORD_LENGTH, max_length=1024)]
    role: Annotated[str, Field(pattern="^(" + "|".join(ROLES) + ")$")]


class UserPatch(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    role: Annotated[str | None, Field(pattern="^(" + "|".join(ROLES) + ")$")] = None
    disabled: bool | None = None
    password: Annotated[str | None, Field(min_length=repo.MIN_PASSWORD_LENGTH, max_length=1024)] = (
        None
    )


class AuditOut(BaseModel):
    at: dt.datetime
    actor: str
    action: str
    target: str | None
    ip: str | None
    outcome: str
    details: dict | None
    comment: str | None


def login_limiters(request: Request) -> tuple[SlidingWindowLimiter, SlidingWindowLimiter]:
    """Per-IP and per-username limiters of sign-in attempts, one pair per app."""
    state = request.app.state
    if not hasattr(state, "login_limiters"):
        limit = state.settings.login_rate_per_minute
        state.login_limiters = (SlidingWindowLimiter(limit), SlidingWindowLimiter(limit))
    return state.login_limiters


def sign_in(
    request: Request,
    username: str,
    password: str,
    *,
    kind: str,
    lifetime: dt.timedelta,
    name: str | None = None,
) -> tuple[User, str, dt.datetime]:
    """Check a password and open a session; 429 when rate-limited, 401 when wrong."""
    ip = client_ip(request)
    by_ip, by_user = login_limiters(request)
    wait = by_ip.hit(ip) or by_user.hit(username.lower())
    if wait is not None:
        raise ProblemError(
            429,
            "rate_limited",
            "too many sign-in attempts; wait and try again",
            headers=retry_after_header(wait),
        )
    with request.app.state.session_factory() as session:
        user = repo.authenticate(session, username, password)
        if user is None:
            repo.audit(session, f"user:{username}", "login", ip=ip, outcome="failed")
            session.commit()
            raise ProblemError(401, "invalid_login", "wrong username or password")
        row, token = repo.open_session(session, user, kind=kind, lifetime=lifetime, name=name)
        repo.audit(session, f"user:{user.username}", "login", ip=ip, details={"kind": kind})
        session.commit()
        session.refresh(user)
        session.expunge(user)
        return user, token, row.expires_at


@router.post(
    "/auth/token",
    response_model=TokenOut,
    status_code=201,
    summary="Exchange a username and password for an API bearer token",
    responses=problem_responses(400, 401, 422, 429),
)
def create_token(body: TokenRequest, request: Request) -> TokenOut:
    user, token, expires_at = sign_in(
        request,
        body.username,
        body.password,
        kind="api",
        lifetime=dt.timedelta(days=body.days),
        name=body.name,
    )
    return TokenOut(token=token, username=user.username, role=user.role, expires_at=expires_at)


@router.get("/auth/me", response_model=Me, summary="Who am I")
async def me(request: Request) -> Me:
    principal = await current_principal(request)
    if principal is None:
        raise ProblemError(401, "not_authenticated", "not signed in")
    return Me(kind=principal.kind, name=principal.name, role=principal.role)


@router.get("/users", response_model=list[UserOut], summary="Every user (admin)")
def list_users(request: Request, _admin: AdminRoleDep) -> list[UserOut]:
    with request.app.state.read_session_factory() as session:
        return [UserOut.of(u) for u in repo.list_users(session)]


@router.post(
    "/users",
    response_model=UserOut,
    status_code=201,
    summary="Create a user (admin)",
    responses=problem_responses(400, 409, 422),
)
def create_user(body: UserCreate, request: Request, admin: AdminRoleDep) -> UserOut:
    with request.app.state.session_factory() as session:
        if repo.get_user(session, body.username) is not None:
            raise ProblemError(409, "user_exists", f"user {body.username!r} exists")
        user = repo.create_user(session, body.username, body.password, body.role)
        repo.audit(
            session,
            admin.actor,
            "user.create",
            target=user.username,
            ip=client_ip(request),
            details={"role": user.role},
        )
        session.commit()
        return UserOut.of(user)


@router.patch(
    "/users/{username}",
    response_model=UserOut,
    summary="Change a user (admin)",
    responses=problem_responses(400, 404, 422),
)
def patch_user(
    username: Annotated[str, Path(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")],
    body: UserPatch,
    request: Request,
    admin: AdminRoleDep,
) -> UserOut:
    from app.db.models import utcnow

    with request.app.state.session_factory() as session:
        user = repo.get_user(session, username)
        if user is None:
            raise ProblemError(404, "unknown_user", f"no user {username!r}")
        changes: dict[str, object] = {}
        if body.role is not None:
            user.role = changes["role"] = body.role
        if body.disabled is not None:
            user.disabled_at = utcnow() if body.disabled else None
            changes["disabled"] = body.disabled
        if body.password is not None:
            user.password_hash = repo.hash_password(body.password)
            changes["password"] = "changed"
        repo.audit(
            session,
            admin.actor,
            "user.update",
            target=username,
            ip=client_ip(request),
            details=changes,
        )
        session.commit()
        return UserOut.of(user)


def _audit_rows(request: Request, since: dt.datetime | None, limit: int) -> list[AuditOut]:
    with request.app.state.read_session_factory() as session:
        return [
            AuditOut(
                at=e.at,
                actor=e.actor,
                action=e.action,
                target=e.target,
                ip=e.ip,
                outcome=e.outcome,
                details=e.details,
                comment=e.comment,
            )
            for e in repo.list_audit(session, since=since, limit=limit)
        ]


SinceQ = Annotated[IsoDatetime | None, Query(description="Only events at or after (ISO 8601)")]
LimitQ = Annotated[int, Query(ge=1, le=100_000)]


@router.get(
    "/audit",
    response_model=list[AuditOut],
    summary="The audit log, newest first (admin)",
    responses=problem_responses(422),
)
def audit_log(
    request: Request, admin: AdminRoleDep, since: SinceQ = None, limit: LimitQ = 1000
) -> list[AuditOut]:
    return _audit_rows(request, since, limit)


@router.get(
    "/audit.csv",
    summary="The audit log as CSV (admin)",
    responses={200: {"content": {"text/csv": {}}}, **problem_responses(422)},
)
def audit_csv(
    request: Request, admin: AdminRoleDep, since: SinceQ = None, limit: LimitQ = 100_000
) -> Response:
    import pandas as pd

    rows = [r.model_dump() for r in _audit_rows(request, since, limit)]
    columns = list(AuditOut.model_fields)
    frame = pd.DataFrame(rows, columns=columns)
    frame["at"] = pd.to_datetime(frame["at"], utc=True).dt.strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False)
    return Response(
        buffer.getvalue(),
        media_type="text/csv",
        headers={"Content-Disposition": 'attachment; filename="audit.csv"'},
    )


async def audit_export(request: Request) -> None:
    """Dependency of the CSV export routes: who exported what (path and query), before the
    stream starts. Viewer at least (the read policy); the principal is cached per request."""
    from starlette.concurrency import run_in_threadpool

    from app.api.principals import require_role

    principal = await require_role("viewer")(request)

    def write() -> None:
        with request.app.state.session_factory() as session:
            repo.audit(
                session,
                principal.actor,
                "export",
                target=request.url.path,
                ip=client_ip(request),
                details=dict(request.query_params.multi_items()) or None,
            )
            session.commit()

    await run_in_threadpool(write)
