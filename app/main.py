"""The application factory: ``create_app(settings=None) -> FastAPI``."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI

from app import __version__
from app.api import crossings, health, keys, passages
from app.api.problems import Problem, install_problem_handlers
from app.config import Settings, get_settings
from app.db.session import make_engine, make_session_factory
from app.storage import get_store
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
        docs_url="/docs",
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.read_session_factory = make_session_factory(read_engine)
    app.state.store = get_store(settings)
    install_problem_handlers(app)

    api = APIRouter(prefix=API_PREFIX)
    api.include_router(crossings.router)
    api.include_router(passages.router)
    api.include_router(keys.router)
    app.include_router(health.router)
    app.include_router(api)
    # Routers of other parts (dashboard pages, ...) are included below this line.
    app.include_router(web_router)  # dashboard pages, figure data, CSV exports, static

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
