"""Labelling reference passages in the browser (docs/dashboard.md "Reference passages").

The passage page's "Use as reference" form and "Remove reference" button, the crossing
page's "References" section and its "Re-identify stored passages" button. The POST routes
are plain HTML forms (session cookie + the session's CSRF token, like the alert forms, checked
by :data:`EngineerDep`) and call the API's own handlers (``app.api.references``,
``app.api.crossings.reprocess``): the checks, the refusals and the audit entries
(``reference.label``, ``reference.deactivate``, ``reprocess``) are exactly the API's; this
module only turns form fields into the API's request body and a refusal into a message.

After a POST the browser is redirected back to the page (303) with the outcome in a
short-lived cookie ("flash") scoped to that page's path: the message text (a problem's
``detail``) never travels in a URL, so a link cannot make the page show text of someone
else's choosing.
"""

from __future__ import annotations

import base64
import binascii
import json
from typing import Annotated, Any

from fastapi import APIRouter, Form, HTTPException, Path, Request
from fastapi.responses import RedirectResponse, Response
from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api import crossings as crossings_api
from app.api import references as references_api
from app.api.deps import ReadSessionDep, SessionDep, SettingsDep, StoreDep
from app.api.principals import EngineerDep, Principal
from app.api.problems import ProblemError
from app.db import crossings as crossings_repo
from app.db import references as refs_repo
from app.db.models import Crossing, Passage, PassageResult

router = APIRouter(include_in_schema=False)

# The form's choices; "other" takes a free text type (the API checks every name).
TRAIN_TYPES = ("X2", "X31", "freight", "regional")
LABELLING_ROLES = ("engineer", "admin")
FLASH_COOKIE = "crossmon_flash"
FLASH_MAX_AGE_S = 60  # read by the page the redirect leads to, a moment later
FLASH_MAX_CHARS = 600  # a cookie holds ~4 kB; a problem detail is one or two sentences
FORM_KEYS = ("train_type", "train_type_other", "train_subtype", "speed_mps")
# Names of the API body's fields as the form labels them, for validation messages.
_FIELD_NAMES = {"train_type": "Train type", "train_subtype": "Subtype", "speed_mps": "Speed"}
PassageIdPath = Annotated[int, Path(ge=1, le=2**63 - 1)]


# ------------------------------------------------------------------------------ flash


def _set_flash(
    response: Response,
    request: Request,
    path: str,
    kind: str,
    text: str,
    form: dict[str, str] | None = None,
) -> None:
    value = json.dumps(
        {
            "kind": kind,
            "text": text[:FLASH_MAX_CHARS],
            "form": {k: v[:64] for k, v in (form or {}).items() if k in FORM_KEYS},
        }
    )
    response.set_cookie(
        FLASH_COOKIE,
        base64.urlsafe_b64encode(value.encode()).decode(),
        max_age=FLASH_MAX_AGE_S,
        path=path,
        httponly=True,
        samesite="lax",
        secure=request.app.state.settings.cookie_secure,
    )


def read_flash(request: Request) -> dict[str, str] | None:
    """The outcome message left for this page, or None: ``{"kind": "ok"|"error", "text",
    "form"}``, ``form`` being what a refused form held (shown again to be corrected)."""
    raw = request.cookies.get(FLASH_COOKIE)
    if not raw:
        return None
    try:
        value = json.loads(base64.urlsafe_b64decode(raw.encode()))
    except (ValueError, binascii.Error):
        return None
    if not isinstance(value, dict) or value.get("kind") not in ("ok", "error"):
        return None
    form = value.get("form") if isinstance(value.get("form"), dict) else {}
    return {
        "kind": value["kind"],
        "text": str(value.get("text", ""))[:FLASH_MAX_CHARS],
        "form": {k: str(v)[:64] for k, v in form.items() if k in FORM_KEYS},
    }


def clear_flash(request: Request, response: Response) -> Response:
    """Shown once: a page that displayed the message deletes the cookie."""
    if FLASH_COOKIE in request.cookies:
        response.delete_cookie(
            FLASH_COOKIE,
            path=request.url.path,
            httponly=True,
            samesite="lax",
            secure=request.app.state.settings.cookie_secure,
        )
    return response


def _back(
    request: Request,
    path: str,
    kind: str,
    text: str,
    anchor: str = "",
    form: dict[str, str] | None = None,
) -> Response:
    response = RedirectResponse(path + anchor, status_code=303)
    _set_flash(response, request, path, kind, text, form)
    return response


# ----------------------------------------------------------------------- page contexts


def can_label(request: Request) -> bool:
    """Whether the signed-in caller may label (engineer or admin): the form is shown."""
    me: Principal | None = getattr(request.state, "principal", None)
    return me is not None and me.kind != "gateway" and me.role in LABELLING_ROLES


def _speed_default(result: PassageResult | None) -> float | None:
    # An estimated speed (median error 3.5 %) is no reference speed: the engineer types it.
    if result is None or result.speed_mps is None:
        return None
    return result.speed_mps if result.speed_source in ("given", "identified") else None


def passage_context(
    request: Request, session: Session, passage: Passage, result: PassageResult | None
) -> dict[str, Any]:
    """What the passage page's reference panel needs."""
    label = next(
        (
            r
            for r in refs_repo.list_references(session, passage.crossing_id)
            if r.passage_id == passage.id
        ),
        None,
    )
    return {
        "ref_label": label,
        "ref_class": refs_repo.effective_label(label.train_type, label.train_subtype)[1]
        if label
        else None,
        "ref_can_label": can_label(request),
        "ref_types": TRAIN_TYPES,
        "ref_speed": _speed_default(result),
        # Left empty, the API takes the file's speed_mps metadata (the label says "file").
        "ref_file_speed": (passage.file_metadata or {}).get("speed_mps"),
        "flash": read_flash(request),
    }


def crossing_context(request: Request, session: Session, crossing: Crossing) -> dict[str, Any]:
    """What the crossing page's References section needs."""
    rows = refs_repo.list_references(session, crossing.id)
    found = (
        session.execute(
            select(Passage.id, Passage.recorded_at).where(
                Passage.id.in_([r.passage_id for r in rows])
            )
        )
        if rows
        else []
    )
    recorded = {pid: at for pid, at in found}
    refs = [
        {
            "row": r,
            "train_class": refs_repo.effective_label(r.train_type, r.train_subtype)[1],
            "labelled_by": r.labelled_by.removeprefix("user:"),
            "recorded_at": recorded.get(r.passage_id),
        }
        for r in rows
    ]
    return {"references": refs, "ref_can_label": can_label(request), "flash": read_flash(request)}


# ------------------------------------------------------------------------------ routes


def _passage_crossing(session: Session, passage_id: int) -> tuple[Passage, Crossing]:
    passage = session.get(Passage, passage_id)
    if passage is None:
        raise HTTPException(404, f"no passage {passage_id}")
    crossing = session.get(Crossing, passage.crossing_id)
    assert crossing is not None  # foreign key
    return passage, crossing


def _validation_message(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        field = _FIELD_NAMES.get(str(e["loc"][0]) if e["loc"] else "", "Input")
        msg = e["msg"]
        if e["type"] == "string_pattern_mismatch":
            msg = (
                "use letters, digits, space and _ . / + - (starting with a letter or digit, "
                "up to 64 characters)"
            )
        parts.append(f"{field}: {msg}")
    return "; ".join(parts)


@router.post("/passages/{passage_id}/reference")
def label_from_page(
    request: Request,
    passage_id: PassageIdPath,
    read: ReadSessionDep,
    session: SessionDep,
    store: StoreDep,
    settings: SettingsDep,
    who: EngineerDep,
    train_type: Annotated[str, Form(max_length=64)] = "",
    train_type_other: Annotated[str, Form(max_length=64)] = "",
    train_subtype: Annotated[str, Form(max_length=64)] = "",
    speed_mps: Annotated[str, Form(max_length=32)] = "",
) -> Response:
    """Label the passage as a reference (``POST /api/v1/crossings/{code}/references``)."""
    entered = {
        "train_type": train_type,
        "train_type_other": train_type_other,
        "train_subtype": train_subtype,
        "speed_mps": speed_mps,
    }
    _passage, crossing = _passage_crossing(read, passage_id)
    # Plain values only: the API handler rolls the read session back (expiring the rows).
    page, code = f"/passages/{passage_id}", crossing.code
    # A chosen type wins; the text field counts with "other" (or nothing chosen).
    chosen = train_type.strip()
    kind = train_type_other.strip() if chosen in ("", "other") else chosen
    if not kind:
        return _back(
            request,
            page,
            "error",
            "Train type: choose one, or choose “other” and type it.",
            "#reference",
            entered,
        )
    speed: float | None = None
    if speed_mps.strip():
        try:
            speed = float(speed_mps.strip().replace(",", "."))
        except ValueError:
            return _back(
                request,
                page,
                "error",
                f"Speed: not a number of m/s: {speed_mps.strip()!r}",
                "#reference",
                entered,
            )
    try:
        body = references_api.ReferenceCreate(
            passage_id=passage_id,
            train_type=kind,
            train_subtype=train_subtype.strip() or None,
            speed_mps=speed,
        )
    except ValidationError as err:
        return _back(request, page, "error", _validation_message(err), "#reference", entered)
    try:
        ref = references_api.label_reference(
            code=code,
            body=body,
            read=read,
            session=session,
            store=store,
            settings=settings,
            who=who,
        )
    except ProblemError as exc:
        return _back(request, page, "error", exc.detail, "#reference", entered)
    what = ref.train_type + (f" / {ref.train_subtype}" if ref.train_subtype else "")
    return _back(
        request,
        page,
        "ok",
        f"Passage {passage_id} is now reference {ref.id} of {code}: {what} (class "
        f"{ref.train_class}) at {ref.speed_mps:.1f} m/s. New passages are identified against "
        "it; passages stored before keep their result until the crossing is re-identified.",
        "#reference",
    )


@router.post("/passages/{passage_id}/reference/remove")
def remove_from_page(
    request: Request,
    passage_id: PassageIdPath,
    session: SessionDep,
    who: EngineerDep,
    reference_id: Annotated[int, Form(ge=1, le=2**63 - 1)],
) -> Response:
    """Deactivate the passage's label (``DELETE /api/v1/crossings/{code}/references/{id}``)."""
    passage, crossing = _passage_crossing(session, passage_id)
    page = f"/passages/{passage.id}"
    row = refs_repo.get_reference(session, crossing.id, reference_id)
    # The form names the label it showed; one of another passage is not this page's to remove.
    if row is None or row.passage_id != passage.id:
        return _back(
            request,
            page,
            "error",
            f"Reference {reference_id} is not a label of passage {passage.id}.",
            "#reference",
        )
    was_active = row.active
    try:
        references_api.deactivate_reference(
            code=crossing.code, reference_id=reference_id, session=session, who=who
        )
    except ProblemError as exc:
        return _back(request, page, "error", exc.detail, "#reference")
    text = (
        f"Reference {reference_id} removed: new passages of {crossing.code} are no longer "
        "identified against this passage."
        if was_active
        else f"Reference {reference_id} was already removed."
    )
    return _back(request, page, "ok", text, "#reference")


@router.post("/crossings/{code}/reprocess")
def reprocess_from_page(
    request: Request,
    code: Annotated[str, Path(max_length=32)],
    session: SessionDep,
    settings: SettingsDep,
    who: EngineerDep,
    confirm: Annotated[str, Form(max_length=8)] = "",
) -> Response:
    """Re-analyse every stored passage (``POST /api/v1/crossings/{code}:reprocess``) after the
    engineer ticked the confirmation box (no script: the box is the confirmation)."""
    crossing = crossings_repo.get_by_code(session, code)
    if crossing is None:
        raise HTTPException(404, f"no crossing {code!r}")
    page = f"/crossings/{crossing.code}"
    if confirm != "yes":
        return _back(
            request,
            page,
            "error",
            "Nothing queued: tick the box to confirm re-analysing every passage.",
            "#references",
        )
    try:
        out = crossings_api.reprocess(
            code=crossing.code, session=session, settings=settings, who=who
        )
    except ProblemError as exc:
        return _back(request, page, "error", exc.detail, "#references")
    return _back(
        request,
        page,
        "ok",
        f"{out.enqueued} passages of {crossing.code} queued for analysis with the current "
        f"references ({out.skipped} already queued). Results update as the worker goes.",
        "#references",
    )
