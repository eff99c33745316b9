"""Crossings: list, read, register, edit, reprocess."""

from __future__ import annotations

from fastapi import APIRouter, Response
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.api.deps import AdminDep, CodePath, ReadSessionDep, SessionDep, SettingsDep
from app.api.principals import EngineerDep
from app.api.problems import ProblemError, problem_responses
from app.api.schemas import CrossingCreate, CrossingOut, CrossingPatch, ReprocessOut
from app.db import crossings as crossings_repo
from app.db import ingest
from app.db import users as users_repo
from app.db.models import Crossing

router = APIRouter(prefix="/crossings", tags=["crossings"])


def _get(session: Session, code: str) -> Crossing:
    crossing = crossings_repo.get_by_code(session, code)
    if crossing is None:
        raise ProblemError(404, "unknown_crossing", f"no crossing with code {code!r}")
    return crossing


@router.get("", response_model=list[CrossingOut], summary="Every crossing")
def list_crossings(session: ReadSessionDep) -> list[CrossingOut]:
    return [CrossingOut.model_validate(c) for c in crossings_repo.list_crossings(session)]


@router.post(
    "",
    status_code=201,
    response_model=CrossingOut,
    summary="Register a crossing (admin)",
    responses=problem_responses(400, 401, 403, 409, 422),
)
def create_crossing(
    body: CrossingCreate, session: SessionDep, response: Response, _admin: AdminDep
) -> CrossingOut:
    fields = body.model_dump(exclude={"code"}, exclude_none=True)
    try:
        crossing = crossings_repo.create_crossing(session, body.code, **fields)
        session.commit()
    except (crossings_repo.CrossingExistsError, IntegrityError):
        session.rollback()
        raise ProblemError(
            409, "crossing_exists", f"crossing {body.code!r} already exists"
        ) from None
    response.headers["Location"] = f"/api/v1/crossings/{crossing.code}"
    return CrossingOut.model_validate(crossing)


@router.get(
    "/{code:code}",
    response_model=CrossingOut,
    summary="One crossing",
    responses=problem_responses(404, 422),
)
def get_crossing(code: CodePath, session: ReadSessionDep) -> CrossingOut:
    return CrossingOut.model_validate(_get(session, code))


@router.patch(
    "/{code:code}",
    response_model=CrossingOut,
    summary="Change a crossing's description (admin)",
    responses=problem_responses(400, 401, 403, 404, 422),
)
def patch_crossing(
    code: CodePath, body: CrossingPatch, session: SessionDep, _admin: AdminDep
) -> CrossingOut:
    crossing = _get(session, code)
    changes = body.model_dump(exclude_unset=True)
    if "disp_limit_mm" in changes and changes["disp_limit_mm"] is None:
        raise ProblemError(422, "validation_error", "disp_limit_mm cannot be cleared")
    crossings_repo.update_crossing(session, crossing, changes)
    session.commit()
    return CrossingOut.model_validate(crossing)


@router.post(
    "/{code:code}:reprocess",
    status_code=202,
    response_model=ReprocessOut,
    summary="Queue every passage of the crossing for analysis again (engineer)",
    responses=problem_responses(401, 403, 404, 422),
)
def reprocess(
    code: CodePath, session: SessionDep, settings: SettingsDep, who: EngineerDep
) -> ReprocessOut:
    """After a parameter or algorithm change. The current results stay readable until the
    worker has stored the new ones."""
    crossing = _get(session, code)
    enqueued, skipped = ingest.reprocess_crossing(
        session, crossing.id, max_attempts=settings.job_max_attempts
    )
    users_repo.audit(
        session,
        who.actor,
        "reprocess",
        target=crossing.code,
        details={"enqueued": enqueued, "skipped": skipped},
    )
    session.commit()
    return ReprocessOut(crossing_code=crossing.code, enqueued=enqueued, skipped=skipped)
