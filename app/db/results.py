"""Storing a :class:`app.processing.result.PassageResult`, versioned and idempotent.

One row per (passage, algorithm version), guaranteed by a unique constraint: re-running the
same version replaces that row in place, a new version adds a row. The new row becomes the
passage's current result in the same transaction, so readers see either the old result or
the new one, never none.

Call :func:`store_result` in the transaction that also ran the fenced
:func:`app.db.queue.complete`, so a worker that lost its lease stores nothing.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

from sqlalchemy import bindparam, insert, select, update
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


@functools.cache
def _statements(columns: tuple[str, ...]) -> tuple[Any, Any, Any, Any]:
    """The four statements of :func:`store_result` for a set of result columns, built once.

    Every value is a bound parameter (``k_*``: keys of the WHERE clauses, ``v_*``: column
    values), so a statement is constructed and its cache key computed once per process rather
    than per job (building ``.values(**30 columns)`` with the JSON payloads and hashing it cost
    more CPU than executing the statements).
    """
    t, pt = ResultRow.__table__, Passage.__table__
    key = bindparam("k_passage_id"), bindparam("k_version")
    clear = (
        update(t)
        .where(t.c.passage_id == key[0], t.c.algorithm_version != key[1], t.c.is_current)
        .values(is_current=False)
    )
    set_cols = [c for c in columns if c not in ("passage_id", "algorithm_version")]
    replace = (
        update(ResultRow)
        .where(ResultRow.passage_id == key[0], ResultRow.algorithm_version == key[1])
        .values({c: bindparam(f"v_{c}") for c in set_cols})
        .returning(ResultRow)
        .execution_options(populate_existing=True, synchronize_session=False)
    )
    add = insert(ResultRow).values({c: bindparam(f"v_{c}") for c in columns}).returning(ResultRow)
    passage = (
        update(pt)
        .where(pt.c.id == key[0])
        .values({c: bindparam(f"p_{c}") for c in _PASSAGE_COLUMNS})
    )
    return clear, replace, add, passage


_PASSAGE_COLUMNS = (
    "status",
    "reject_reason",
    "algorithm_version",
    "fs_hz",
    "duration_s",
    "updated_at",
)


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
        is_current=True,
    )
    clear, replace, add, passage = _statements(tuple(values))
    key = {"k_passage_id": passage_id, "k_version": result.algorithm_version}
    params = {f"v_{k}": v for k, v in values.items()}
    # Clear the other versions' current flag first (the partial unique index allows one),
    # then store ours as current: the same version again replaces that row in place, a new
    # version inserts. (ON CONFLICT DO UPDATE would save a round trip but is not cacheable in
    # SQLAlchemy 2.0: recompiling it per job cost more.) Two writers racing on the same
    # (passage, version) can only come from two jobs of one passage; the loser gets an
    # IntegrityError from the unique constraint, its attempt fails and its retry takes the
    # UPDATE path.
    session.execute(clear, key)
    row = session.scalars(replace, {**key, **params}).one_or_none()
    if row is None:
        row = session.scalars(add, params).one()
    session.execute(
        passage,
        {
            "k_passage_id": passage_id,
            "p_status": "done" if result.status == "ok" else "rejected",
            "p_reject_reason": result.reject_reason,
            "p_algorithm_version": result.algorithm_version,
            "p_fs_hz": values["fs_hz"],
            "p_duration_s": values["duration_s"],
            "p_updated_at": utcnow(),
        },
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
