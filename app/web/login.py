"""Browser sign-in and sign-out: the login form and the server-side session cookie."""

from __future__ import annotations

import datetime as dt
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, FastAPI, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from app.api.auth import sign_in
from app.api.principals import SESSION_COOKIE, ViewerDep, client_ip
from app.api.problems import ProblemError
from app.db import users as repo

router = APIRouter(include_in_schema=False)


def _safe_next(target: str) -> str:
    """Only local paths: an open redirect after login would help phishing."""
    return target if target.startswith("/") and not target.startswith("//") else "/"


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, next: str = "/") -> HTMLResponse:
    from app.web.routes import templates

    return templates.TemplateResponse(
        request, "login.html", {"next": _safe_next(next), "error": None, "nav": "login"}
    )


@router.post("/login", response_model=None)
def login(
    request: Request,
    username: Annotated[str, Form(max_length=64)],
    password: Annotated[str, Form(max_length=1024)],
    next: Annotated[str, Form(max_length=500)] = "/",
) -> Response:
    from app.web.routes import templates

    settings = request.app.state.settings
    lifetime = dt.timedelta(hours=settings.session_hours)
    try:
        _user, token, _expires = sign_in(
            request, username, password, kind="browser", lifetime=lifetime
        )
    except ProblemError as exc:
        if exc.status not in (401, 429):
            raise
        response = templates.TemplateResponse(
            request, "login.html",
            {"next": _safe_next(next), "error": exc.detail, "nav": "login"},
            status_code=exc.status, headers=exc.headers,
        )
        return response
    response = RedirectResponse(_safe_next(next), status_code=303)
    response.set_cookie(
        SESSION_COOKIE, token, max_age=int(lifetime.total_seconds()), httponly=True,
        secure=settings.cookie_secure, samesite="lax", path="/",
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
    return {"csrf_token": principal.csrf_token, "username": principal.name,
            "role": principal.role}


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
