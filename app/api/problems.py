"""RFC 9457 problem-details responses (``application/problem+json``).

Every 4xx/5xx of the API has the body ``{"type", "title", "status", "detail", "code", ...}``:
``code`` is a stable slug a gateway can switch on (for a refused passage file it is the
``PassageFileError.code`` of the parser: ``"non_finite"``, ``"too_short"``, ...), ``detail``
a sentence a person understands. ``type`` is a relative URI under ``/problems/`` naming the code.
"""

from __future__ import annotations

import re
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

PROBLEM_MEDIA_TYPE = "application/problem+json"


class Problem(BaseModel):
    """A problem-details body (RFC 9457) with the machine-readable ``code`` extension."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(
        description="URI reference naming the problem type", examples=["/problems/nan"]
    )
    title: str = Field(description="Short summary of the problem type")
    status: int = Field(description="The HTTP status code")
    detail: str = Field(description="What is wrong with this request, for a person")
    code: str = Field(description="Stable machine-readable slug", examples=["non_finite"])
    instance: str | None = Field(default=None, description="The request path")


class ProblemError(Exception):
    """Raise anywhere in a request to answer with a problem-details response."""

    def __init__(
        self,
        status: int,
        code: str,
        detail: str,
        *,
        title: str | None = None,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail
        self.title = title or HTTPStatus(status).phrase
        self.headers = headers
        self.extra = extra


def problem_body(
    status: int,
    code: str,
    detail: str,
    *,
    title: str | None = None,
    instance: str | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The JSON body of a problem (also used for per-member results of a batch upload)."""
    body: dict[str, Any] = {
        "type": f"/problems/{code}",
        "title": title or HTTPStatus(status).phrase,
        "status": status,
        "detail": detail,
        "code": code,
    }
    if instance is not None:
        body["instance"] = instance
    body.update(extra)
    return body


def problem_response(
    status: int,
    code: str,
    detail: str,
    *,
    instance: str | None = None,
    title: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    return JSONResponse(
        problem_body(status, code, detail, title=title, instance=instance, **extra),
        status_code=status,
        media_type=PROBLEM_MEDIA_TYPE,
        headers=headers,
    )


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries documenting problem bodies for ``statuses``."""
    return {
        s: {
            "model": Problem,
            "description": HTTPStatus(s).phrase,
            "content": {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for s in statuses
    }


_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    500: "internal_error",
}


def _route_table(app: Any) -> list[tuple[re.Pattern[str], set[str]]]:
    """(path regex, methods) of every route, prefixes included (cached on ``app.state``)."""
    table = getattr(app.state, "_allow_table", None)
    if table is None:
        try:  # FastAPI >= 0.16x keeps included routers nested
            from fastapi.routing import iter_route_contexts

            items = [(c.path, c.methods) for c in iter_route_contexts(app.routes)]
        except ImportError:  # older FastAPI flattens them into app.routes
            items = [(getattr(r, "path", None), getattr(r, "methods", None)) for r in app.routes]
        table = [
            (compile_path(path)[0], set(methods)) for path, methods in items if path and methods
        ]
        app.state._allow_table = table
    return table


def _allowed_methods(request: Request) -> list[str]:
    """Every method of every route matching the path (Starlette lists only the first route's,
    and FastAPI makes one route per method)."""
    path = request.url.path
    methods: set[str] = set()
    for regex, route_methods in _route_table(request.app):
        if regex.match(path):
            methods |= route_methods
    return sorted(methods)


def install_problem_handlers(app: FastAPI) -> None:
    """Make every error of ``app`` a problem-details response."""

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(
            exc.status,
            exc.code,
            exc.detail,
            title=exc.title,
            instance=request.url.path,
            headers=exc.headers,
            **exc.extra,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            headers["Allow"] = ", ".join(_allowed_methods(request))
        return problem_response(
            exc.status_code,
            _HTTP_CODES.get(exc.status_code, "http_error"),
            detail,
            instance=request.url.path,
            headers=headers or None,
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": e.get("type")}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(str(p) for p in first["loc"])
        return problem_response(
            422,
            "validation_error",
            f"{where}: {first['msg']}" if where else first["msg"],
            instance=request.url.path,
            errors=errors,
        )
