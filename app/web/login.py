"""Browser sign-in and sign-out: the login form and the server-side session cookie.

Login CSRF: the form carries a random token that must equal the ``crossmon_login_csrf``
cookie set with the form (double submit; HttpOnly, SameSite=Strict, path /login). Another
site cannot read the token nor set the cookie, so it cannot sign a victim's browser in to an
account of the attacker's choosing (whose session would then see what the victim uploads or
acknowledges). The check runs before the password and the rate limits are looked at.
"""

from __future__ import annotations

import datetime as dt
import hmac
import re
import secrets
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, FastAPI, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from app.api.auth import sign_in
from app.api.principals import SESSION_COOKIE, ViewerDep, client_ip
from app.api.problems import ProblemError
from app.db import users as repo

router = APIRouter(include_in_schema=False)

LOGIN_CSRF_COOKIE = "crossmon_login_csrf"
LOGIN_CSRF_MAX_AGE_S = 2 * 3600  # an older sign-in form is refused (the page offers a new one)
_TOKEN_RE = re.compile(r"^[A-Za-z0-9_-]{32,64}$")
CSRF_FAILED = "This sign-in form has expired or was not sent by this site; please sign in again."


def _safe_next(target: str) -> str:
    """Only local paths: an open redirect after login would help phishing."""
    return target if target.startswith("/") and not target.startswith("//") else "/"


def _login_page(
    request: Request,
    next: str,
    error: str | None,
    *,
    status_code: int = 200,
    headers: dict[str, str] | None = None,
    fresh_token: bool = False,
) -> Response:
    """The sign-in form with a login-CSRF token, and the cookie holding the same token.

    The browser's current token is reused (several tabs keep working) unless ``fresh_token``.
    """
    from app.web.routes import templates

    current = request.cookies.get(LOGIN_CSRF_COOKIE, "")
    token = current if _TOKEN_RE.match(current) and not fresh_token else secrets.token_urlsafe(32)
    response = templates.TemplateResponse(
        request,
        "login.html",
        {"next": _safe_next(next), "error": error, "nav": "login", "csrf_token": token},
        status_code=status_code,
        headers=headers,
    )
    response.set_cookie(
        LOGIN_CSRF_COOKIE,
        token,
        max_age=LOGIN_CSRF_MAX_AGE_S,
        httponly=True,
        secure=request.app.state.settings.cookie_secure,
        samesite="strict",
        path="/login",
    )
    return response


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, next: str = "/") -> Response:
    return _login_page(request, next, None)


@router.post("/login", response_model=None)
def login(
    request: Request,
    username: Annotated[str, Form(max_length=64)],
    password: Annotated[str, Form(max_length=1024)],
    next: Annotated[str, Form(max_length=500)] = "/",
    csrf_token: Annotated[str, Form(max_length=128)] = "",
) -> Response:
    expected = request.cookies.get(LOGIN_CSRF_COOKIE, "")
    if not (
        _TOKEN_RE.match(expected) and hmac.compare_digest(csrf_token.encode(), expected.encode())
    ):
        return _login_page(request, next, CSRF_FAILED, status_code=403, fresh_token=True)
    settings = request.app.state.settings
    lifetime = dt.timedelta(hours=settings.session_hours)
    try:
        _user, token, _expires = sign_in(
            request, username, password, kind="browser", lifetime=lifetime
        )
    except ProblemError as exc:
        if exc.status not in (401, 429):
            raise
        return _login_page(request, next, exc.detail, status_code=exc.status, headers=exc.headers)
    response = RedirectResponse(_safe_next(next), status_code=303)
    response.set_cookie(
        SESSION_COOKIE,
        token,
        max_age=int(lifetime.total_seconds()),
        httponly=True,
        secure=settings.cookie_secure,
        samesite="lax",
        path="/",
    )
    # One token per signed-out period: the next sign-in form gets a new one.
    response.delete_cookie(
        LOGIN_CSRF_COOKIE,
        path="/login",
        secure=settings.cookie_secure,
        httponly=True,
        samesite="strict",
    )
    return response


@router.post("/logout")
def logout(request: Request, principal: ViewerDep) -> RedirectResponse:
    token = request.cookies.get(SESSION_COOKIE)
    with request.app.state.session_factory() as session:
        if token:
            repo.close_session(session, token)
        repo.audit(session, principal.actor, "logout", ip=client_ip(request))
        session.commit()
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE, path="/")
    return response


@router.get("/session/csrf")
def csrf_token(principal: ViewerDep) -> dict[str, str | None]:
    """The CSRF token of the signed-in browser session, for the dashboard's fetch calls."""
    return {"csrf_token": principal.csrf_token, "username": principal.name, "role": principal.role}


def install_login_redirect(app: FastAPI) -> None:
    """An anonymous browser asking for a page (GET, ``Accept: text/html``, outside /api) is
    sent to ``/login?next=<page>``; every other 401 stays a problem-details response."""
    original = app.exception_handlers[ProblemError]

    async def handler(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, ProblemError)
        if (
            exc.status == 401
            and request.method in ("GET", "HEAD")
            and "text/html" in request.headers.get("accept", "")
            and not request.url.path.startswith("/api/")
        ):
            target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
            return RedirectResponse("/login?" + urlencode({"next": target}), status_code=303)
        return await original(request, exc)

    app.add_exception_handler(ProblemError, handler)
