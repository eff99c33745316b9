"""Passage upload (single and batch), status, displacement, raw file and listing."""

from __future__ import annotations

import base64
import binascii
import csv
import datetime as dt
import io
import json
import logging
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from app.api.archives import Member, iter_members
from app.api.deps import (
    CodePath,
    GatewayContext,
    GatewayUpload,
    ReadSessionDep,
    SettingsDep,
    StoreDep,
)
from app.api.ingestion import (
    MULTIPART,
    RAW_CONTENT_TYPES,
    IngestOutcome,
    ingest_bytes,
    media_type,
    parse_timestamp,
    read_limited,
)
from app.api.principals import client_ip
from app.api.problems import PROBLEM_MEDIA_TYPE, ProblemError, problem_body, problem_responses
from app.api.schemas import (
    BatchMemberResult,
    BatchResult,
    DisplacementOut,
    IsoDatetime,
    PassageOut,
    PassagePage,
    PassageStatus,
    PassageSummary,
    ResultOut,
    UploadAccepted,
    Uploader,
)
from app.db import crossings as crossings_repo
from app.db import ingest
from app.db import users as users_repo
from app.db.auth_models import User
from app.db.models import Crossing, GatewayKey, Passage, PassageResult

router = APIRouter(tags=["passages"])
log = logging.getLogger(__name__)

# Room for the multipart boundaries and form fields around the file itself.
MULTIPART_OVERHEAD_BYTES = 64 * 1024
ARCHIVE_CONTENT_TYPES = frozenset(
    {
        "application/zip",
        "application/x-zip-compressed",
        "application/x-tar",
        "application/gzip",
        "application/x-gzip",
        "application/x-gtar",
        "application/x-compressed-tar",
        "application/octet-stream",
    }
)

_binary = {"schema": {"type": "string", "format": "binary"}}
_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "One passage file (csv, tsv, npy, npz, optionally gzip-compressed): "
        "the raw body, or the form field 'file'. Limit: CROSSMON_MAX_UPLOAD_BYTES.",
        "content": {
            **{ct: _binary for ct in sorted(RAW_CONTENT_TYPES)},
            MULTIPART: {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "properties": {
                        "file": {"type": "string", "format": "binary"},
                        "recorded_at": {"type": "string", "format": "date-time"},
                        "fs_hz": {"type": "number", "exclusiveMinimum": 0},
                    },
                }
            },
        },
    }
}
_BATCH_BODY = {
    "requestBody": {
        "required": True,
        "description": "A zip, tar, tar.gz (tgz) or tar.xz archive of passage files, raw or "
        "as the form field 'file'.",
        "content": {
            **{ct: _binary for ct in sorted(ARCHIVE_CONTENT_TYPES)},
            MULTIPART: {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "properties": {"file": {"type": "string", "format": "binary"}},
                }
            },
        },
    }
}

RecordedAtQuery = Annotated[
    IsoDatetime | None,
    Query(description="When the train passed (ISO 8601); else the file's metadata"),
]
FsQuery = Annotated[
    float | None,
    Query(gt=0, le=1e7, description="Sample rate, Hz, if the file does not state it"),
]


def passage_url(passage_id: int) -> str:
    return f"/api/v1/passages/{passage_id}"


def _unsupported(ct: str, allowed: frozenset[str]) -> ProblemError:
    return ProblemError(
        415,
        "unsupported_media_type",
        f"Content-Type {ct or '(none)'!r} is not accepted; send one of "
        f"{', '.join(sorted(allowed | {MULTIPART}))}",
    )


async def _form_file(request: Request, body: bytes) -> tuple[bytes, dict[str, str]]:
    """The 'file' part and the text fields of an already size-checked multipart body."""
    sent = False

    async def replay() -> dict[str, Any]:
        nonlocal sent
        if sent:
            return {"type": "http.disconnect"}
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    form = await Request(request.scope, replay).form(max_files=1, max_fields=20)
    try:
        upload = form.get("file")
        if not isinstance(upload, UploadFile):
            raise ProblemError(
                422, "missing_file", "the multipart form has no file field named 'file'"
            )
        data = await upload.read()
        fields = {k: v for k, v in form.items() if isinstance(v, str)}
    finally:
        await form.close()
    return data, fields


async def _read_upload(
    request: Request, limit: int, allowed: frozenset[str]
) -> tuple[bytes, dict[str, str]]:
    ct = media_type(request.headers.get("content-type"))
    cl = request.headers.get("content-length")
    if ct == MULTIPART:
        body = await read_limited(request.stream(), cl, limit + MULTIPART_OVERHEAD_BYTES)
        return await _form_file(request, body)
    if ct in allowed:
        return await read_limited(request.stream(), cl, limit), {}
    raise _unsupported(ct, allowed)


def _form_float(fields: dict[str, str], name: str) -> float | None:
    raw = fields.get(name)
    if raw is None or raw == "":
        return None
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value) or value <= 0:
        raise ProblemError(422, "validation_error", f"form field {name}: must be a number > 0")
    return value


def _ingest_kwargs(request: Request, gw: GatewayContext) -> dict[str, Any]:
    state = request.app.state
    return {
        "crossing_id": gw.crossing_id,
        "crossing_code": gw.crossing_code,
        "key_id": gw.key_id,
        "user_id": gw.user_id,
        "key_last_used_at": gw.key_last_used_at,
        "session_factory": state.session_factory,
        "read_session_factory": state.read_session_factory,
        "store": state.store,
        "settings": state.settings,
    }


def _audit_user_upload(
    request: Request, gw: GatewayContext, action: str, target: str, details: dict[str, Any]
) -> None:
    """Audit an upload by a user (session, API token or the admin token).

    Gateway uploads are not audited (one row per passage would swamp the log); their passage
    row carries the key (``uploaded_by_key_id``). Written after the upload's own commit: a
    crash in between loses the audit row, never the passage.
    """
    if gw.key_id is not None:
        return
    with request.app.state.session_factory() as session:
        users_repo.audit(
            session,
            gw.key_name,
            action,
            target=target,
            ip=client_ip(request),
            details={"crossing": gw.crossing_code, **details},
        )
        session.commit()


# OpenAPI links: the passage_id of an upload is the {passage_id} of the reads (clients and
# stateful API testers such as schemathesis follow them).
_PASSAGE_LINKS = {
    "links": {
        name: {
            "operationId": operation_id,
            "parameters": {"passage_id": "$response.body#/passage_id"},
            "description": description,
        }
        for name, operation_id, description in (
            ("GetPassage", "get_passage_api_v1_passages__passage_id__get", "status and result"),
            ("GetRaw", "get_raw_api_v1_passages__passage_id__raw_get", "the stored file"),
            (
                "GetDisplacement",
                "get_displacement_api_v1_passages__passage_id__displacement_get",
                "reconstructed displacement",
            ),
        )
    }
}


def _accepted(outcome: IngestOutcome) -> UploadAccepted:
    return UploadAccepted(
        passage_id=outcome.passage_id,
        status=outcome.status,  # type: ignore[arg-type]
        status_url=passage_url(outcome.passage_id),
        duplicate=outcome.duplicate,
        sha256=outcome.sha256,
    )


@router.post(
    "/crossings/{code:code}/passages",
    status_code=202,
    response_model=UploadAccepted,
    summary="Upload one passage file (gateway key)",
    responses={
        202: _PASSAGE_LINKS,
        200: {
            "model": UploadAccepted,
            "description": "Already stored: the existing passage",
            **_PASSAGE_LINKS,
        },
        **problem_responses(400, 401, 403, 404, 413, 415, 422, 429),
    },
    openapi_extra=_UPLOAD_BODY,
)
async def upload_passage(
    request: Request,
    response: Response,
    gw: GatewayUpload,
    settings: SettingsDep,
    recorded_at: RecordedAtQuery = None,
    fs_hz: FsQuery = None,
) -> UploadAccepted:
    """Validate the file, store it durably, queue its analysis; 202 once all is committed.

    The same content for the same crossing again answers 200 with the existing passage and
    ``"duplicate": true``. A refused file gets a problem-details body whose ``code`` is the
    parser's error code (``nan``, ``too_short``, ``missing_fs``, ...); nothing is stored.
    """
    data, fields = await _read_upload(request, settings.max_upload_bytes, RAW_CONTENT_TYPES)
    if recorded_at is None and fields.get("recorded_at"):
        recorded_at = parse_timestamp(fields["recorded_at"], "form field recorded_at")
    if fs_hz is None:
        fs_hz = _form_float(fields, "fs_hz")
    outcome = await run_in_threadpool(
        ingest_bytes,
        data,
        recorded_at=recorded_at,
        fs_hz=fs_hz,
        **_ingest_kwargs(request, gw),
    )
    if gw.key_id is None:  # gateway uploads are not audited: spare them the threadpool hop
        await run_in_threadpool(
            _audit_user_upload,
            request,
            gw,
            "passage.upload",
            f"passage:{outcome.passage_id}",
            {"duplicate": outcome.duplicate, "sha256": outcome.sha256},
        )
    response.status_code = 200 if outcome.duplicate else 202
    return _accepted(outcome)


def _ingest_archive(
    body: bytes, request: Request, gw: GatewayContext, fs_hz: float | None
) -> BatchResult:
    settings = request.app.state.settings
    kwargs = _ingest_kwargs(request, gw)
    results: list[BatchMemberResult] = []
    for item in iter_members(
        body,
        max_members=settings.max_batch_members,
        max_expanded_bytes=settings.max_batch_expanded_bytes,
        max_member_bytes=settings.max_upload_bytes,
    ):
        if isinstance(item, Member):
            name = item.name
            try:
                outcome = ingest_bytes(
                    item.data, fs_hz=fs_hz, recorded_at_fallback=item.mtime, **kwargs
                )
            except ProblemError as exc:
                problem = exc
            else:
                acc = _accepted(outcome)
                results.append(
                    BatchMemberResult(
                        name=name,
                        status_code=200 if outcome.duplicate else 202,
                        passage_id=acc.passage_id,
                        status=acc.status,
                        status_url=acc.status_url,
                        duplicate=acc.duplicate,
                    )
                )
                continue
        else:
            name, problem = item
        results.append(
            BatchMemberResult(
                name=name,
                status_code=problem.status,
                problem=problem_body(
                    problem.status, problem.code, problem.detail, title=problem.title
                ),
            )
        )
    batch = BatchResult(
        accepted=sum(r.status_code == 202 for r in results),
        duplicates=sum(r.duplicate for r in results),
        rejected=sum(r.status_code >= 400 for r in results),
        results=results,
    )
    stored = [r.passage_id for r in results if r.passage_id is not None]
    if stored:
        _audit_user_upload(
            request,
            gw,
            "passage.upload_batch",
            f"crossing:{gw.crossing_code}",
            {
                "accepted": batch.accepted,
                "duplicates": batch.duplicates,
                "rejected": batch.rejected,
                "passage_ids": stored[:1000],
            },
        )
    return batch


@router.post(
    "/crossings/{code:code}/passages:batch",
    response_model=BatchResult,
    summary="Upload an archive of passage files (gateway key)",
    responses={
        **problem_responses(400, 401, 403, 404, 413, 415, 429),
        422: {
            "description": "The archive is unreadable or hostile, or no member was accepted "
            "(the body then also lists the per-member results)",
            "content": {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        },
    },
    openapi_extra=_BATCH_BODY,
)
async def upload_batch(
    request: Request, gw: GatewayUpload, settings: SettingsDep, fs_hz: FsQuery = None
) -> BatchResult:
    """Each file is handled like a single upload: a bad member is reported and skipped.

    A hostile archive (path traversal or absolute names, links, too many members, an
    expansion bomb) is refused as a whole before anything is stored. Answers 200 with one
    result per file when at least one file was accepted or already stored, else 422.
    """
    body, _fields = await _read_upload(request, settings.max_batch_bytes, ARCHIVE_CONTENT_TYPES)
    result = await run_in_threadpool(_ingest_archive, body, request, gw, fs_hz)
    if not result.results:
        raise ProblemError(422, "empty_archive", "the archive contains no files")
    if result.accepted + result.duplicates == 0:
        raise ProblemError(
            422,
            "no_valid_members",
            f"none of the {len(result.results)} files in the archive was accepted",
            results=[r.model_dump(mode="json") for r in result.results],
        )
    return result


# --- reading ---------------------------------------------------------------------------------


def _load(session: Any, passage_id: int) -> tuple[Passage, Crossing]:
    passage = ingest.get_passage(session, passage_id)
    if passage is None:
        raise ProblemError(404, "unknown_passage", f"no passage with id {passage_id}")
    crossing = session.get(Crossing, passage.crossing_id)
    return passage, crossing


def _result_out(result: PassageResult) -> ResultOut:
    out = ResultOut.model_validate(result)
    sig = result.last_bogie_signature_mm
    if sig is not None:
        out.last_bogie_signature_mm = [round(float(v), 5) for v in sig]
    return out


def _uploader(session: Any, passage: Passage) -> Uploader | None:
    if passage.uploaded_by_key_id is not None:
        key = session.get(GatewayKey, passage.uploaded_by_key_id)
        if key is not None:
            return Uploader(kind="gateway_key", id=key.id, name=key.name)
    if passage.uploaded_by_user_id is not None:
        user = session.get(User, passage.uploaded_by_user_id)
        if user is not None:
            return Uploader(kind="user", id=user.id, name=user.username)
    return None


PassageId = Annotated[int, Path(ge=1, le=2**63 - 1)]


@router.get(
    "/passages/{passage_id}",
    response_model=PassageOut,
    summary="Status, indicators, axles and bogies of a passage",
    responses=problem_responses(404, 422),
)
def get_passage(passage_id: PassageId, session: ReadSessionDep) -> PassageOut:
    passage, crossing = _load(session, passage_id)
    result = ingest.current_result(session, passage.id)
    job = ingest.last_job(session, passage.id)
    url = passage_url(passage.id)
    return PassageOut(
        id=passage.id,
        crossing_code=crossing.code,
        status=passage.status,  # type: ignore[arg-type]
        reject_reason=passage.reject_reason,
        recorded_at=passage.recorded_at,
        received_at=passage.received_at,
        sha256=passage.sha256,
        size_bytes=passage.size_bytes,
        format=passage.format,
        fs_hz=passage.fs_hz,
        duration_s=passage.duration_s,
        metadata=passage.file_metadata,
        algorithm_version=passage.algorithm_version,
        pending_jobs=ingest.pending_jobs(session, passage.id),
        last_error=job.last_error if job is not None and job.status != "done" else None,
        links={"self": url, "raw": f"{url}/raw", "displacement": f"{url}/displacement"},
        uploaded_by=_uploader(session, passage),
        result=_result_out(result) if result is not None else None,
    )


@router.get(
    "/passages/{passage_id}/raw",
    summary="The stored file, byte for byte",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": _binary}},
        **problem_responses(404, 422),
    },
)
def get_raw(passage_id: PassageId, session: ReadSessionDep, store: StoreDep) -> Response:
    passage, _crossing = _load(session, passage_id)
    try:
        data = store.get(passage.storage_key)
    except KeyError:
        raise ProblemError(
            404, "raw_file_missing", "the raw file of this passage is not in the store"
        ) from None
    return Response(
        data,
        media_type="application/octet-stream",
        headers={
            "Content-Disposition": f'attachment; filename="passage-{passage.id}.{passage.format}"',
            "ETag": f'"{passage.sha256}"',
        },
    )


def _recompute(passage: Passage, data: bytes, stored: Any) -> Any:
    """``analyse_passage`` on the raw file with the stored result's speed and beta prior."""
    try:
        from app.processing.passage_file import read_passage
        from app.processing.pipeline import analyse_passage, stored_beta_prior
    except ImportError as exc:  # pragma: no cover - only while the pipeline is being built
        raise ProblemError(503, "pipeline_unavailable", f"processing core missing: {exc}") from None
    recording = read_passage(data, fs_hz=passage.fs_hz)
    if stored is None:
        return analyse_passage(recording)
    return analyse_passage(
        recording, speed_mps=stored.speed_mps, beta_prior=stored_beta_prior(stored.params)
    )


@router.get(
    "/passages/{passage_id}/displacement",
    response_model=DisplacementOut,
    summary="Reconstructed sleeper displacement (JSON, or CSV with Accept: text/csv)",
    responses={
        200: {"content": {"text/csv": {"schema": {"type": "string"}}}},
        **problem_responses(404, 409, 422),
    },
)
def get_displacement(
    passage_id: PassageId,
    request: Request,
    session: ReadSessionDep,
    store: StoreDep,
    step: Annotated[int, Query(ge=1, le=10_000, description="Keep every step-th sample")] = 1,
) -> Any:
    """Recomputed from the stored raw file with the current algorithm (time series are not
    stored); the speed of the stored result is reused so it matches the indicators."""
    passage, _crossing = _load(session, passage_id)
    stored = ingest.current_result(session, passage.id)
    session.rollback()  # the recomputation can take a while; hold no transaction
    try:
        data = store.get(passage.storage_key)
    except KeyError:
        raise ProblemError(
            404, "raw_file_missing", "the raw file of this passage is not in the store"
        ) from None
    result = _recompute(passage, data, stored)
    if result.status != "ok" or result.displacement_mm is None:
        raise ProblemError(
            409,
            "no_displacement",
            f"no displacement for this passage: {result.reject_reason or 'not reconstructed'}",
        )
    disp = np.asarray(result.displacement_mm, dtype=float)[::step]
    fs = float(result.fs_hz) / step
    t0 = float(result.transient_end_s or 0.0)
    if "text/csv" in request.headers.get("accept", ""):
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["t_s", "disp_mm"])
        for i, v in enumerate(disp):
            w.writerow([f"{t0 + i / fs:.6f}", f"{v:.6f}"])
        return Response(
            buf.getvalue(),
            media_type="text/csv",
            headers={
                "Content-Disposition": f'attachment; filename="passage-{passage.id}-disp.csv"'
            },
        )
    return DisplacementOut(
        passage_id=passage.id,
        algorithm_version=result.algorithm_version,
        fs_hz=fs,
        t0_s=t0,
        step=step,
        speed_mps=result.speed_mps,
        disp_mm=[round(float(v), 6) for v in disp],
    )


def encode_cursor(passage: Passage) -> str:
    raw = json.dumps({"r": passage.recorded_at.isoformat(), "i": passage.id}).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str) -> ingest.PassageCursor:
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        obj = json.loads(raw)
        when = dt.datetime.fromisoformat(obj["r"])
        pid = int(obj["i"])
        if when.tzinfo is None:
            raise ValueError("naive")
    except (ValueError, KeyError, TypeError, binascii.Error, json.JSONDecodeError):
        raise ProblemError(422, "bad_cursor", "the cursor is not one this API issued") from None
    return ingest.PassageCursor(when.astimezone(dt.UTC), pid)


def _aware(value: dt.datetime | None) -> dt.datetime | None:
    if value is None:
        return None
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


@router.get(
    "/crossings/{code:code}/passages",
    response_model=PassagePage,
    summary="Passages of a crossing, newest first (keyset pagination)",
    responses=problem_responses(404, 422),
)
def list_passages(
    code: CodePath,
    session: ReadSessionDep,
    recorded_from: Annotated[
        IsoDatetime | None, Query(alias="from", description="recorded_at >= from (ISO 8601)")
    ] = None,
    recorded_to: Annotated[
        IsoDatetime | None, Query(alias="to", description="recorded_at < to (ISO 8601)")
    ] = None,
    status: PassageStatus | None = None,
    train_type: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> PassagePage:
    crossing = crossings_repo.get_by_code(session, code)
    if crossing is None:
        raise ProblemError(404, "unknown_crossing", f"no crossing with code {code!r}")
    rows = ingest.list_passages(
        session,
        crossing.id,
        recorded_from=_aware(recorded_from),
        recorded_to=_aware(recorded_to),
        status=status,
        train_type=train_type,
        after=decode_cursor(cursor) if cursor else None,
        limit=limit + 1,
    )
    more = len(rows) > limit
    rows = rows[:limit]
    items = [
        PassageSummary(
            id=p.id,
            recorded_at=p.recorded_at,
            received_at=p.received_at,
            status=p.status,  # type: ignore[arg-type]
            reject_reason=p.reject_reason,
            algorithm_version=p.algorithm_version,
            train_type=r.train_type if r else None,
            speed_mps=r.speed_mps if r else None,
            max_disp_mm=r.max_disp_mm if r else None,
            mean_axle_max_disp_mm=r.mean_axle_max_disp_mm if r else None,
            last_bogie_max_disp_mm=r.last_bogie_max_disp_mm if r else None,
            status_url=passage_url(p.id),
        )
        for p, r in rows
    ]
    return PassagePage(items=items, next_cursor=encode_cursor(rows[-1][0]) if more else None)
