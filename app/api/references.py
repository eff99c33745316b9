"""Labelled reference passages of a crossing: list (viewer), label and deactivate (engineer).

A reference is a stored passage of the crossing labelled with its train type, an optional
subtype and the train's known speed (from the request, else the file's ``speed_mps``
metadata). The worker identifies new passages against the crossing's active references
(``app/db/references.py``, ``docs/identification.md``); ``POST /crossings/{code}:reprocess``
re-identifies the passages stored before a label changed. Labelling and deactivating are
written to the audit log.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.api.deps import CodePath, ReadSessionDep, SessionDep, SettingsDep, StoreDep
from app.api.principals import EngineerDep
from app.api.problems import ProblemError, problem_responses
from app.api.schemas import IsoDatetime
from app.db import crossings as crossings_repo
from app.db import references as repo
from app.db import users as users_repo
from app.db.models import Crossing, Passage
from app.storage import FileStore

router = APIRouter(prefix="/crossings", tags=["references"])

# A type is a short printable name: "X2", "X31", "X2/X31", "freight", "regional 2-car".
TYPE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9 _./+\-]{0,63}$"
# A reference's known speed, m/s: walking pace to 360 km/h (outside it a label is a typo; a
# near-zero speed would stretch the reference without bound).
REFERENCE_SPEED_MPS = (5.0, 100.0)
ReferenceId = Annotated[int, Path(ge=1, le=2**63 - 1, description="Reference (label) id")]


class ReferenceCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    passage_id: int = Field(ge=1, le=2**63 - 1, description="A stored passage of this crossing")
    train_type: str = Field(pattern=TYPE_PATTERN, max_length=64, examples=["X2"])
    train_subtype: str | None = Field(
        default=None,
        pattern=TYPE_PATTERN,
        max_length=64,
        description="Optional; with a subtype, train_type is the class (e.g. X2/X31 + X2)",
    )
    speed_mps: float | None = Field(
        default=None,
        ge=REFERENCE_SPEED_MPS[0],
        le=REFERENCE_SPEED_MPS[1],
        allow_inf_nan=False,
        description="The train's known speed, m/s; default: the file's speed_mps metadata",
    )


class ReferenceOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    crossing_code: str
    passage_id: int
    train_type: str
    train_subtype: str | None
    train_class: str = Field(
        description="What identification reports as train_type for passages matching this "
        "reference (X2 and X31 are one class, X2/X31, unless a subtype says otherwise)"
    )
    speed_mps: float
    speed_source: Literal["label", "file"]
    labelled_by: str
    labelled_at: IsoDatetime
    active: bool
    deactivated_by: str | None
    deactivated_at: IsoDatetime | None
    passage_url: str


def _out(row: repo.ReferencePassage, code: str) -> ReferenceOut:
    return ReferenceOut(
        id=row.id,
        crossing_code=code,
        passage_id=row.passage_id,
        train_type=row.train_type,
        train_subtype=row.train_subtype,
        train_class=repo.effective_label(row.train_type, row.train_subtype)[1],
        speed_mps=row.speed_mps,
        speed_source=row.speed_source,  # type: ignore[arg-type]
        labelled_by=row.labelled_by,
        labelled_at=row.labelled_at,
        active=row.active,
        deactivated_by=row.deactivated_by,
        deactivated_at=row.deactivated_at,
        passage_url=f"/api/v1/passages/{row.passage_id}",
    )


def _crossing(session: Session, code: str) -> Crossing:
    crossing = crossings_repo.get_by_code(session, code)
    if crossing is None:
        raise ProblemError(404, "unknown_crossing", f"no crossing with code {code!r}")
    return crossing


def _passage_of(session: Session, crossing: Crossing, passage_id: int) -> Passage:
    passage = session.get(Passage, passage_id)
    if passage is None:
        raise ProblemError(404, "unknown_passage", f"no passage with id {passage_id}")
    if passage.crossing_id != crossing.id:
        raise ProblemError(
            409,
            "wrong_crossing",
            f"passage {passage_id} was recorded at another crossing, not {crossing.code}",
        )
    return passage


def _known_speed(body: ReferenceCreate, passage: Passage) -> tuple[float, str]:
    if body.speed_mps is not None:
        return float(body.speed_mps), "label"
    raw = (passage.file_metadata or {}).get("speed_mps")
    try:
        speed = float(raw) if raw is not None else math.nan
    except (TypeError, ValueError):
        speed = math.nan
    if not (math.isfinite(speed) and REFERENCE_SPEED_MPS[0] <= speed <= REFERENCE_SPEED_MPS[1]):
        # An estimated speed is no reference: its error (median 3.5 %) would pass into
        # every identified speed.
        raise ProblemError(
            422,
            "speed_required",
            "the train's known speed is needed: send speed_mps (the file has no usable "
            "speed_mps metadata)",
        )
    return speed, "file"


def _check_usable(
    store: FileStore, passage: Passage, body: ReferenceCreate, speed_mps: float, max_s: float
) -> None:
    """Refuse now what the worker would skip later: a missing file, one that no longer
    parses, or a passage without the bogies a reference needs."""
    from app.processing.identification import ReferenceError
    from app.processing.passage_file import PassageFileError

    try:
        data = store.get(passage.storage_key)
    except KeyError:
        raise ProblemError(
            409, "raw_file_missing", "the raw file of this passage is not in the store"
        ) from None
    label = repo.LabelRow(
        0,
        passage.id,
        body.train_type,
        body.train_subtype,
        speed_mps,
        passage.storage_key,
        passage.fs_hz,
    )
    try:
        from app.processing.identification import build_reference_set

        labelled = repo.labelled_passage(label, data, max_duration_s=max_s)
        build_reference_set([labelled], strict=True)
    except (PassageFileError, ReferenceError, ValueError) as err:
        raise ProblemError(
            422, "unusable_reference", f"passage {passage.id} cannot serve as a reference: {err}"
        ) from None


@router.get(
    "/{code:code}/references",
    response_model=list[ReferenceOut],
    summary="Labelled reference passages of a crossing",
    responses=problem_responses(404, 422),
)
def list_references(
    code: CodePath,
    session: ReadSessionDep,
    include_inactive: Annotated[bool, Query(description="Also list deactivated labels")] = False,
) -> list[ReferenceOut]:
    crossing = _crossing(session, code)
    rows = repo.list_references(session, crossing.id, include_inactive=include_inactive)
    return [_out(r, crossing.code) for r in rows]


@router.post(
    "/{code:code}/references",
    status_code=201,
    response_model=ReferenceOut,
    summary="Label a stored passage of the crossing as a reference (engineer)",
    responses=problem_responses(400, 401, 403, 404, 409, 422),
)
def label_reference(
    code: CodePath,
    body: ReferenceCreate,
    read: ReadSessionDep,
    session: SessionDep,
    store: StoreDep,
    settings: SettingsDep,
    who: EngineerDep,
) -> ReferenceOut:
    """404 for an unknown crossing or passage; 409 when the passage belongs to another
    crossing (``wrong_crossing``), its raw file is missing, it already is an active reference
    (``already_labelled``) or its label contradicts another (``label_conflict``); 422 when no
    known speed is given or the passage is not usable as a reference. New passages are
    identified against it at once; ``:reprocess`` re-identifies the older ones."""
    # Checks (and reading the file) in a read transaction: no write lock held meanwhile.
    passage = _passage_of(read, _crossing(read, code), body.passage_id)
    speed, source = _known_speed(body, passage)
    _check_usable(store, passage, body, speed, settings.max_duration_s)
    read.rollback()
    crossing = _crossing(session, code)
    passage = _passage_of(session, crossing, body.passage_id)
    try:
        row = repo.label_passage(
            session,
            passage,
            train_type=body.train_type,
            train_subtype=body.train_subtype,
            speed_mps=speed,
            speed_source=source,
            labelled_by=who.actor,
        )
        users_repo.audit(
            session,
            who.actor,
            "reference.label",
            target=f"reference:{row.id}",
            details={
                "crossing": crossing.code,
                "passage_id": passage.id,
                "train_type": row.train_type,
                "train_subtype": row.train_subtype,
                "speed_mps": row.speed_mps,
                "speed_source": source,
            },
        )
        session.commit()
    except repo.ReferenceConflictError as exc:
        session.rollback()
        raise ProblemError(409, exc.code, str(exc)) from None
    except IntegrityError:  # a concurrent label of the same passage won the unique index
        session.rollback()
        raise ProblemError(
            409, "already_labelled", f"passage {body.passage_id} is already a reference"
        ) from None
    return _out(row, crossing.code)


@router.delete(
    "/{code:code}/references/{reference_id}",
    response_model=ReferenceOut,
    summary="Deactivate a reference (engineer); the label stays on record",
    responses=problem_responses(401, 403, 404, 422),
)
def deactivate_reference(
    code: CodePath,
    reference_id: ReferenceId,
    session: SessionDep,
    who: EngineerDep,
) -> ReferenceOut:
    """Answers the deactivated label; deactivating an inactive one again changes nothing."""
    crossing = _crossing(session, code)
    row = repo.get_reference(session, crossing.id, reference_id)
    if row is None:
        raise ProblemError(
            404, "unknown_reference", f"no reference {reference_id} at crossing {crossing.code}"
        )
    if repo.deactivate(session, row, who.actor):
        users_repo.audit(
            session,
            who.actor,
            "reference.deactivate",
            target=f"reference:{row.id}",
            details={
                "crossing": crossing.code,
                "passage_id": row.passage_id,
                "train_type": row.train_type,
                "train_subtype": row.train_subtype,
            },
        )
        session.commit()
    return _out(row, crossing.code)
