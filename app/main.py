"""The application factory: ``create_app(settings=None) -> FastAPI``."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI
from fastapi.middleware.cors import CORSMiddleware

from app import __version__
from app.api import auth, crossings, health, keys, passages, references
from app.api.principals import CSRF_HEADER, ReadPolicy
from app.api.problems import Problem, install_problem_handlers, problem_responses
from app.api.security_headers import SecurityHeadersMiddleware
from app.config import Settings, get_settings
from app.db.session import make_engine, make_session_factory
from app.storage import get_store
from app.web.login import install_login_redirect
from app.web.login import router as login_router
from app.web.routes import router as web_router

API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the API for ``settings`` (default: from the environment).

    The engine, session factories and the file store live on ``app.state`` so that several
    apps (tests, one per database) can coexist in one process.
    """
    settings = settings or get_settings()
    engine = make_engine(settings.effective_database_url)
    read_engine = (
        engine.execution_options(sqlite_begin="DEFERRED")
        if engine.dialect.name == "sqlite"
        else engine
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        engine.dispose()

    app = FastAPI(
        title="crossmon",
        version=__version__,
        summary="Condition monitoring of railway crossing panels",
        description="Passage ingestion, processing status and indicators. Errors are RFC 9457 "
        "problem details (application/problem+json) with a stable `code`.",
        lifespan=lifespan,
        docs_url="/docs" if settings.docs_enabled else None,
        openapi_url="/openapi.json" if settings.docs_enabled else None,
        redoc_url=None,
        debug=False,  # never tracebacks in responses (production or not): they leak internals
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.read_session_factory = make_session_factory(read_engine)
    app.state.store = get_store(settings)
    install_problem_handlers(app)
    install_login_redirect(app)  # anonymous browsers on a page go to /login?next=...
    app.add_middleware(SecurityHeadersMiddleware)
    if settings.cors_origins:  # closed by default: no Access-Control-* headers at all
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_credentials=True,
            allow_methods=["GET", "POST", "PATCH", "DELETE"],
            allow_headers=["Authorization", "Content-Type", CSRF_HEADER],
        )

    # Access control (README "Security"): every read needs a viewer (ReadPolicy); writes
    # declare engineer/admin/upload dependencies. /healthz, /readyz, /metrics, /login and
    # /static stay public.
    api = APIRouter(
        prefix=API_PREFIX, dependencies=[ReadPolicy], responses=problem_responses(401, 403)
    )
    api.include_router(crossings.router)
    api.include_router(passages.router)
    api.include_router(keys.router)
    api.include_router(auth.router)
    api.include_router(references.router)
    app.include_router(health.router)
    app.include_router(login_router)
    app.include_router(api)
    # Routers of other parts (dashboard pages, ...) are included below this line.
    app.include_router(web_router, dependencies=[ReadPolicy])  # pages, data, exports, static

    _register_problem_schema(app)
    return app


def _register_problem_schema(app: FastAPI) -> None:
    """Make ``#/components/schemas/Problem`` exist even where no route names it as a model."""
    original = app.openapi

    def openapi() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        schema = original()
        schemas = schema.setdefault("components", {}).setdefault("schemas", {})
        schemas.setdefault(
            "Problem", Problem.model_json_schema(ref_template="#/components/schemas/{model}")
        )
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
