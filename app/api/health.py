"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, PlainTextResponse
from sqlalchemy import text

from app.api.deps import ReadSessionDep
from app.api.schemas import Health, Ready
from app.db import ingest
from app.db.models import JOB_STATUSES, PASSAGE_STATUSES
from app.db.session import schema_is_current

router = APIRouter(tags=["health"])
log = logging.getLogger(__name__)
PROM_TEXT = "text/plain; version=0.0.4; charset=utf-8"


@router.get("/healthz", response_model=Health, summary="The process is up")
def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Ready,
    responses={503: {"model": Ready, "description": "Database unreachable or not migrated"}},
    summary="Database reachable and migrated to head",
)
def readyz(request: Request) -> Ready | JSONResponse:
    engine = request.app.state.engine
    database = migrated = False
    detail = None
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        database = True
        migrated = schema_is_current(engine)
        if not migrated:
            detail = "database schema is not at the migrations' head: run crossmon db upgrade"
    except Exception as exc:  # any driver error means "not ready", never a 500
        detail = f"database unreachable: {type(exc).__name__}"
        log.warning("readyz: %s", exc)
    ready = Ready(
        status="ready" if database and migrated else "not_ready",
        database=database,
        migrations_at_head=migrated,
        detail=detail,
    )
    if ready.status != "ready":
        return JSONResponse(ready.model_dump(), status_code=503)
    return ready


def _line(name: str, value: float, labels: dict[str, str] | None = None) -> str:
    if labels:
        inner = ",".join(f'{k}="{v}"' for k, v in labels.items())
        return f"{name}{{{inner}}} {value:g}"
    return f"{name} {value:g}"


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={200: {"content": {PROM_TEXT: {"schema": {"type": "string"}}}}},
    summary="Prometheus text exposition",
)
def metrics(session: ReadSessionDep) -> PlainTextResponse:
    """Queue and processing figures from the shared database (every API replica agrees)."""
    s = ingest.queue_stats(session)
    out: list[str] = [
        "# HELP crossmon_jobs Jobs in the queue by status.",
        "# TYPE crossmon_jobs gauge",
    ]
    out += [
        _line("crossmon_jobs", s.jobs_by_status.get(st, 0), {"status": st}) for st in JOB_STATUSES
    ]
    out += ["# HELP crossmon_passages Passages by status.", "# TYPE crossmon_passages gauge"]
    out += [
        _line("crossmon_passages", s.passages_by_status.get(st, 0), {"status": st})
        for st in PASSAGE_STATUSES
    ]
    out += [
        "# HELP crossmon_jobs_processed_total Jobs completed successfully.",
        "# TYPE crossmon_jobs_processed_total counter",
        _line("crossmon_jobs_processed_total", s.jobs_by_status.get("done", 0)),
        "# HELP crossmon_jobs_dead_total Jobs that exhausted their attempts (dead letter).",
        "# TYPE crossmon_jobs_dead_total counter",
        _line("crossmon_jobs_dead_total", s.jobs_by_status.get("dead", 0)),
        "# HELP crossmon_job_failures Jobs whose last attempt recorded an error.",
        "# TYPE crossmon_job_failures gauge",
        _line("crossmon_job_failures", s.jobs_with_error),
        "# HELP crossmon_job_attempts_total Attempts made over all jobs.",
        "# TYPE crossmon_job_attempts_total counter",
        _line("crossmon_job_attempts_total", s.attempts_total),
        "# HELP crossmon_results Stored passage results by status.",
        "# TYPE crossmon_results gauge",
    ]
    out += [
        _line("crossmon_results", s.results_by_status.get(st, 0), {"status": st})
        for st in ("ok", "rejected")
    ]
    if s.processing_seconds_sum is not None:
        out += [
            "# HELP crossmon_processing_seconds Time from claim to completion of done jobs.",
            "# TYPE crossmon_processing_seconds summary",
            _line("crossmon_processing_seconds_sum", s.processing_seconds_sum),
            _line("crossmon_processing_seconds_count", s.processing_seconds_count),
        ]
    return PlainTextResponse("\n".join(out) + "\n", media_type=PROM_TEXT)
