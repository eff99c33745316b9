"""Storing a :class:`app.processing.result.PassageResult`, versioned and idempotent.

One row per (passage, algorithm version), guaranteed by a unique constraint: re-running the
same version replaces that row in place, a new version adds a row. The new row becomes the
passage's current result in the same transaction, so readers see either the old result or
the new one, never none.

Call :func:`store_result` in the transaction that also ran the fenced
:func:`app.db.queue.complete`, so a worker that lost its lease stores nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session

from app.db.models import Passage, utcnow
from app.db.models import PassageResult as ResultRow
from app.processing.result import PassageResult

# Scalar fields copied 1:1 from the core's PassageResult.
_SCALARS = (
    "status",
    "reject_reason",
    "fs_hz",
    "duration_s",
    "peak_acc_g",
    "speed_mps",
    "speed_source",
    "speed_uncertainty_mps",
    "train_type",
    "train_subtype",
    "similarity",
    "reference_set_version",
    "cutoff_hz",
    "max_disp_mm",
    "mean_axle_max_disp_mm",
    "last_bogie_max_disp_mm",
    "band_rms_mm",
    "long_wave_energy_share",
    "quasi_static_max_disp_mm",
    "transient_end_s",
)

AfterResultHook = Callable[[Session, Passage, ResultRow], None]
# Called by the worker after a result is stored, in the same transaction (see worker.loop).
after_result_hooks: list[AfterResultHook] = []


def register_after_result(hook: AfterResultHook) -> AfterResultHook:
    """Register ``hook(session, passage, result_row)``; usable as a decorator."""
    if hook not in after_result_hooks:
        after_result_hooks.append(hook)
    return hook


def _finite(value: Any) -> Any:
    # JSON has no NaN/inf and PostgreSQL's json type refuses them: store None instead.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        obj = obj.item()
    return _finite(obj)


def result_values(result: PassageResult) -> dict[str, Any]:
    """Column values of a result row (without passage id, version bookkeeping)."""
    values: dict[str, Any] = {name: _finite(_json_safe(getattr(result, name))) for name in _SCALARS}
    values["flags"] = _json_safe(list(result.flags))
    values["params"] = _json_safe(dict(result.params))
    values["similarities"] = _json_safe(dict(result.similarities))
    values["axles"] = [{"t_s": a.t_s, "disp_mm": a.disp_mm} for a in result.axles]
    values["bogies"] = [{"t_s": b.t_s, "max_disp_mm": b.max_disp_mm} for b in result.bogies]
    values["axles"] = _json_safe(values["axles"])
    values["bogies"] = _json_safe(values["bogies"])
    values["axle_count"] = len(result.axles)
    values["bogie_count"] = len(result.bogies)
    values["last_bogie_signature"] = ResultRow.pack_signature(result.last_bogie_signature_mm)
    return values


def store_result(
    session: Session, passage_id: int, result: PassageResult, *, job_id: int | None = None
) -> ResultRow:
    """Store ``result`` as the current result of ``passage_id`` (flush only, caller commits).

    Also sets the passage's ``status`` (``done`` or ``rejected``), ``reject_reason``,
    ``algorithm_version``, ``fs_hz`` and ``duration_s``.
    """
    values = result_values(result)
    values.update(
        passage_id=passage_id,
        algorithm_version=result.algorithm_version,
        job_id=job_id,
        created_at=utcnow(),
    )
    # Clear the other versions' current flag first (the partial unique index allows one),
    # then upsert ours as current: a new version inserts, the same version replaces in place.
    session.execute(
        update(ResultRow)
        .where(
            ResultRow.passage_id == passage_id,
            ResultRow.algorithm_version != result.algorithm_version,
            ResultRow.is_current,
        )
        .values(is_current=False)
        .execution_options(synchronize_session=False)
    )
    # Same version again: replace that row in place; else insert. Both statements are
    # cacheable (ON CONFLICT DO UPDATE is not, in SQLAlchemy 2.0, and recompiling it per job
    # cost more than the extra round trip). Two writers racing on the same (passage, version)
    # can only come from two jobs of one passage; the loser gets an IntegrityError from the
    # unique constraint, its attempt fails and its retry takes the UPDATE path.
    values["is_current"] = True
    replace = {k: v for k, v in values.items() if k not in ("passage_id", "algorithm_version")}
    row = session.scalars(
        update(ResultRow)
        .where(
            ResultRow.passage_id == passage_id,
            ResultRow.algorithm_version == result.algorithm_version,
        )
        .values(**replace)
        .returning(ResultRow)
        .execution_options(populate_existing=True, synchronize_session=False)
    ).one_or_none()
    if row is None:
        row = session.scalars(insert(ResultRow).values(**values).returning(ResultRow)).one()
    session.execute(
        update(Passage)
        .where(Passage.id == passage_id)
        .values(
            status="done" if result.status == "ok" else "rejected",
            reject_reason=result.reject_reason,
            algorithm_version=result.algorithm_version,
            fs_hz=values["fs_hz"],
            duration_s=values["duration_s"],
            updated_at=utcnow(),
        )
        .execution_options(synchronize_session=False)
    )
    return row


def current_result(session: Session, passage_id: int) -> ResultRow | None:
    """The current result row of a passage, or None."""
    return session.scalar(
        select(ResultRow).where(ResultRow.passage_id == passage_id, ResultRow.is_current)
    )


def run_after_result_hooks(session: Session, passage_id: int, row: ResultRow) -> None:
    """Call every registered hook with the passage and its new result (same transaction)."""
    if not after_result_hooks:
        return
    passage = session.get(Passage, passage_id, populate_existing=True)
    assert passage is not None
    for hook in list(after_result_hooks):
        hook(session, passage, row)
