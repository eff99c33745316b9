"""SQL of the long-term view: trend rows, signatures, Table-1 counts, network status, alerts.

Repositories flush, never commit (the edge owns the transaction). Every query that reads
passages filters by crossing and time so it rides ``ix_passages_crossing_id_recorded_at``, and
joins the *current* result only. Results are returned as pandas frames for
:mod:`app.monitoring` (pure analytics) to work on.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import String, and_, case, func, select, type_coerce
from sqlalchemy.orm import Session

from app.db.models import Crossing, Passage, PassageResult, utcnow
from app.db.monitoring_models import Alert, AlertEvent, AlertRuleState
from app.monitoring import alerts as rules

# Per-passage indicator columns exported and plotted (stable names; docs/dashboard.md).
INDICATOR_COLUMNS = [
    "peak_acc_g",
    "max_disp_mm",
    "mean_axle_max_disp_mm",
    "last_bogie_max_disp_mm",
    "quasi_static_max_disp_mm",
    "band_rms_mm",
    "long_wave_energy_share",
    "cutoff_hz",
    "speed_mps",
    "speed_source",
    "train_type",
    "train_subtype",
    "similarity",
    "axle_count",
    "bogie_count",
]


def _current_join() -> Any:
    return and_(PassageResult.passage_id == Passage.id, PassageResult.is_current.is_(True))


def list_crossings(session: Session) -> list[Crossing]:
    """All crossings ordered by code."""
    return list(session.scalars(select(Crossing).order_by(Crossing.code)))


def get_crossing(session: Session, code: str) -> Crossing | None:
    return session.scalar(select(Crossing).where(Crossing.code == code))


def _time(session: Session) -> Any:
    """``passages.recorded_at`` for bulk reads.

    On SQLite the column is fixed-width UTC text; reading it raw and converting the whole
    column at once with pandas is ~20x faster than the per-row type decorator (which dominated
    the trend endpoint at 100 000 passages). PostgreSQL's driver returns datetimes natively.
    """
    if session.get_bind().dialect.name == "sqlite":
        return type_coerce(Passage.recorded_at, String()).label("recorded_at")
    return Passage.recorded_at


def _frame(rows: Sequence[Any], columns: list[str]) -> pd.DataFrame:
    df = pd.DataFrame.from_records(list(rows), columns=columns)
    if "recorded_at" in df:
        col = df["recorded_at"]
        if len(col) and isinstance(col.iloc[0], str):
            df["recorded_at"] = pd.to_datetime(col, utc=True, format="ISO8601", cache=False)
        else:
            df["recorded_at"] = pd.to_datetime(col, utc=True, cache=False)
    return df


def trend_rows(
    session: Session,
    crossing_id: int,
    start: dt.datetime,
    end: dt.datetime,
    *,
    indicators: Sequence[str] = ("max_disp_mm", "band_rms_mm", "peak_acc_g"),
    train_types: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Valid (status ok) passages of one crossing in [start, end), oldest first.

    Columns: ``passage_id``, ``recorded_at`` (UTC), ``train_type``, then ``indicators``.
    """
    cols = [getattr(PassageResult, name) for name in indicators]
    stmt = (
        select(Passage.id, _time(session), PassageResult.train_type, *cols)
        .join(PassageResult, _current_join())
        .where(
            Passage.crossing_id == crossing_id,
            Passage.recorded_at >= start,
            Passage.recorded_at < end,
            PassageResult.status == "ok",
        )
        .order_by(Passage.recorded_at, Passage.id)
    )
    if train_types:
        stmt = stmt.where(PassageResult.train_type.in_(list(train_types)))
    return _frame(
        session.execute(stmt).all(), ["passage_id", "recorded_at", "train_type", *indicators]
    )


def indicator_rows(
    session: Session,
    crossing_ids: Sequence[int],
    start: dt.datetime,
    end: dt.datetime,
) -> pd.DataFrame:
    """Every passage (any status) of the crossings in [start, end) with its indicators.

    For the per-passage CSV export and the passages table. Columns: ``passage_id``,
    ``crossing``, ``recorded_at``, ``status``, ``reject_reason``, ``algorithm_version``,
    ``flags`` then :data:`INDICATOR_COLUMNS` (NaN/None for passages without a result).
    """
    cols = [getattr(PassageResult, name) for name in INDICATOR_COLUMNS]
    stmt = (
        select(
            Passage.id,
            Crossing.code,
            _time(session),
            Passage.status,
            Passage.reject_reason,
            Passage.algorithm_version,
            PassageResult.flags,
            *cols,
        )
        .join(Crossing, Crossing.id == Passage.crossing_id)
        .outerjoin(PassageResult, _current_join())
        .where(
            Passage.crossing_id.in_(list(crossing_ids)),
            Passage.recorded_at >= start,
            Passage.recorded_at < end,
        )
        .order_by(Crossing.code, Passage.recorded_at, Passage.id)
    )
    columns = [
        "passage_id",
        "crossing",
        "recorded_at",
        "status",
        "reject_reason",
        "algorithm_version",
        "flags",
        *INDICATOR_COLUMNS,
    ]
    return _frame(session.execute(stmt).all(), columns)


def recent_passages(session: Session, crossing_id: int, limit: int = 50) -> pd.DataFrame:
    """The newest passages of a crossing (any status), newest first, for the passages table."""
    stmt = (
        select(
            Passage.id,
            _time(session),
            Passage.status,
            Passage.reject_reason,
            PassageResult.train_type,
            PassageResult.speed_mps,
            PassageResult.max_disp_mm,
            PassageResult.band_rms_mm,
            PassageResult.peak_acc_g,
            PassageResult.flags,
        )
        .outerjoin(PassageResult, _current_join())
        .where(Passage.crossing_id == crossing_id)
        .order_by(Passage.recorded_at.desc(), Passage.id.desc())
        .limit(limit)
    )
    return _frame(
        session.execute(stmt).all(),
        [
            "passage_id",
            "recorded_at",
            "status",
            "reject_reason",
            "train_type",
            "speed_mps",
            "max_disp_mm",
            "band_rms_mm",
            "peak_acc_g",
            "flags",
        ],
    )


def signature_rows(
    session: Session,
    crossing_id: int,
    start: dt.datetime,
    end: dt.datetime,
    *,
    train_types: Sequence[str] | None = None,
    speed_range_mps: tuple[float | None, float | None] | None = None,
    max_rows: int = 4000,
) -> tuple[pd.DataFrame, np.ndarray]:
    """Last-bogie signatures of valid passages: (meta frame, matrix (n, g) in mm).

    Filters are applied in SQL so only the needed blobs travel. When more than ``max_rows``
    passages match, every k-th one (by id, k = ceil(n / max_rows)) is read: the 5th and 95th
    percentiles of 4 000 samples are within about +-0.35 percentile points of those of all
    of them, and 12 500 blobs per request were the band endpoint's main cost.
    The frame's ``attrs["matched"]`` holds the number of matching passages.
    """
    conds = [
        Passage.crossing_id == crossing_id,
        Passage.recorded_at >= start,
        Passage.recorded_at < end,
        PassageResult.status == "ok",
        PassageResult.last_bogie_signature.is_not(None),
    ]
    if train_types:
        conds.append(PassageResult.train_type.in_(list(train_types)))
    if speed_range_mps is not None:
        lo, hi = speed_range_mps
        if lo is not None:
            conds.append(PassageResult.speed_mps >= lo)
        if hi is not None:
            conds.append(PassageResult.speed_mps <= hi)
    stmt = (
        select(
            Passage.id,
            _time(session),
            PassageResult.train_type,
            PassageResult.speed_mps,
            PassageResult.last_bogie_signature,
        )
        .join(PassageResult, _current_join())
        .where(*conds)
        .order_by(Passage.recorded_at.desc())
    )
    count_stmt = (
        select(func.count()).select_from(Passage).join(PassageResult, _current_join()).where(*conds)
    )
    matched = int(session.scalar(count_stmt) or 0)
    if matched > max_rows:
        stride = -(-matched // max_rows)
        stmt = stmt.where(Passage.id % stride == 0)
    rows = session.execute(stmt).all()
    meta = _frame([r[:4] for r in rows], ["passage_id", "recorded_at", "train_type", "speed_mps"])
    meta.attrs["matched"] = matched
    blobs = [r[4] for r in rows]
    if not blobs:
        return meta, np.zeros((0, 0))
    width = len(blobs[0]) // 4
    same = [b for b in blobs if len(b) == width * 4]
    if len(same) != len(blobs):  # a different grid (older algorithm): keep the common one
        keep = [i for i, b in enumerate(blobs) if len(b) == width * 4]
        meta = meta.iloc[keep].reset_index(drop=True)
        meta.attrs["matched"] = matched
    mat = np.frombuffer(b"".join(same), dtype="<f4").reshape(len(same), width).astype(float)
    return meta, mat


def summary_counts(session: Session, crossing_ids: Sequence[int] | None = None) -> pd.DataFrame:
    """Long table of counts for :func:`app.monitoring.summary.table1_summary`.

    Columns ``crossing``, ``status`` ("ok" / "rejected" / the passage status otherwise),
    ``reject_reason`` (reduced to its kind prefix in SQL so the grouping stays small),
    ``train_type``, ``n``.
    """
    kind = case(
        (Passage.reject_reason.like("clipped%"), "clipped"),
        (Passage.reject_reason.like("too weak%"), "too weak"),
        (Passage.reject_reason.is_(None), None),
        else_="other",
    )
    status = case(
        (Passage.status == "done", "ok"),
        (Passage.status == "rejected", "rejected"),
        else_=Passage.status,
    )
    stmt = (
        select(Crossing.code, status, kind, PassageResult.train_type, func.count())
        .select_from(Passage)
        .join(Crossing, Crossing.id == Passage.crossing_id)
        .outerjoin(PassageResult, _current_join())
        .group_by(Crossing.code, status, kind, PassageResult.train_type)
    )
    if crossing_ids is not None:
        stmt = stmt.where(Passage.crossing_id.in_(list(crossing_ids)))
    return pd.DataFrame.from_records(
        session.execute(stmt).all(),
        columns=["crossing", "status", "reject_reason", "train_type", "n"],
    )


def activity(session: Session, now: dt.datetime) -> pd.DataFrame:
    """Per crossing: ``last_seen`` (newest recorded_at), ``passages_24h``, ``total``."""
    since = now - dt.timedelta(hours=24)
    stmt = select(
        Passage.crossing_id,
        func.max(Passage.recorded_at),
        func.count(),
    ).group_by(Passage.crossing_id)
    recent = select(Passage.crossing_id, func.count()).where(Passage.recorded_at >= since)
    recent = recent.group_by(Passage.crossing_id)
    a = pd.DataFrame.from_records(
        session.execute(stmt).all(), columns=["crossing_id", "last_seen", "total"]
    )
    r = dict(session.execute(recent).all())
    if a.empty:
        return pd.DataFrame(columns=["crossing_id", "last_seen", "total", "passages_24h"])
    # max() over the SQLite text column comes back as a string: normalise.
    a["last_seen"] = pd.to_datetime(a["last_seen"], utc=True)
    a["passages_24h"] = a["crossing_id"].map(r).fillna(0).astype(int)
    return a


def network_max_recorded_at(session: Session) -> dt.datetime | None:
    """Newest recorded_at over all crossings (the "network clock" of the silent rule)."""
    v = session.scalar(select(func.max(Passage.recorded_at)))
    if v is None:
        return None
    return pd.Timestamp(v, tz="UTC").to_pydatetime() if isinstance(v, str) else v


# ----------------------------------------------------------------------- rule evaluation data


def last_valid_values(session: Session, crossing_id: int, column: str, n: int) -> np.ndarray:
    """The last ``n`` finite values of a result column of valid passages, oldest first."""
    col = getattr(PassageResult, column)
    stmt = (
        select(col)
        .select_from(Passage)
        .join(PassageResult, _current_join())
        .where(Passage.crossing_id == crossing_id, PassageResult.status == "ok", col.is_not(None))
        .order_by(Passage.recorded_at.desc(), Passage.id.desc())
        .limit(n)
    )
    return np.array(list(session.scalars(stmt))[::-1], dtype=float)


def first_valid_values(
    session: Session, crossing_id: int, column: str, n: int, days: float | None = None
) -> tuple[np.ndarray, dt.datetime | None]:
    """The crossing's baseline period: the first ``n`` finite values (oldest first), only from
    the first ``days`` after its first valid passage when given. Returns (values, first time).
    """
    col = getattr(PassageResult, column)
    valid = (Passage.crossing_id == crossing_id, PassageResult.status == "ok", col.is_not(None))
    first = session.scalar(
        select(func.min(Passage.recorded_at))
        .select_from(Passage)
        .join(PassageResult, _current_join())
        .where(*valid)
    )
    if first is None:
        return np.array([], dtype=float), None
    if isinstance(first, str):  # aggregate over SQLite's text column
        first = pd.Timestamp(first, tz="UTC").to_pydatetime()
    stmt = (
        select(col)
        .select_from(Passage)
        .join(PassageResult, _current_join())
        .where(*valid)
        .order_by(Passage.recorded_at, Passage.id)
        .limit(n)
    )
    if days is not None:
        stmt = stmt.where(Passage.recorded_at < first + dt.timedelta(days=days))
    return np.array(list(session.scalars(stmt)), dtype=float), first


# ----------------------------------------------------------------------------------- alerts


def rule_states(session: Session, crossing_id: int | None = None) -> list[AlertRuleState]:
    stmt = select(AlertRuleState)
    if crossing_id is not None:
        stmt = stmt.where(AlertRuleState.crossing_id == crossing_id)
    return list(session.scalars(stmt))


def active_alerts(session: Session, crossing_id: int) -> list[Alert]:
    stmt = select(Alert).where(
        Alert.crossing_id == crossing_id, Alert.state.in_(rules.ACTIVE_STATES)
    )
    return list(session.scalars(stmt))


def _rule_event(
    alert: Alert, event: str, now: dt.datetime, result: rules.RuleResult, comment: str
) -> AlertEvent:
    """A history row written by the rules (not by a person) for ``alert``."""
    return AlertEvent(
        alert_id=alert.id,
        event=event,
        at=now,
        level=result.level,
        value=result.value,
        comment=comment,
    )


def apply_evaluation(
    session: Session,
    crossing_id: int,
    results: Sequence[rules.RuleResult],
    *,
    data_time: dt.datetime | None = None,
    baseline: dict[str, float | None] | None = None,
    now: dt.datetime | None = None,
) -> list[rules.Action]:
    """Persist one evaluation: reconcile with stored alerts, then store the new rule levels."""
    now = now or utcnow()
    states = {s.kind: s for s in rule_states(session, crossing_id)}
    previous = {k: s.level for k, s in states.items()}
    active = active_alerts(session, crossing_id)
    actions = rules.reconcile(
        results,
        previous,  # type: ignore[arg-type]
        [rules.ActiveAlert(a.id, a.kind, a.level) for a in active],  # type: ignore[arg-type]
    )
    by_id = {a.id: a for a in active}
    for act in actions:
        r = act.result
        if act.op == "open":
            alert = Alert(
                crossing_id=crossing_id,
                kind=r.kind,
                level=r.level,
                state="open",
                value=r.value,
                threshold=r.threshold,
                message=r.message,
                details=r.details,
                opened_at=now,
                updated_at=now,
                opened_data_at=data_time,
            )
            session.add(alert)
            session.flush()
            session.add(_rule_event(alert, "opened", now, r, r.message))
            continue
        alert = by_id[act.alert_id]  # type: ignore[index]
        alert.value, alert.threshold, alert.message = r.value, r.threshold, r.message
        alert.details, alert.updated_at = r.details, now
        if act.op == "relevel":
            session.add(_rule_event(alert, "relevel", now, r, f"{alert.level} -> {r.level}"))
            alert.level = r.level
        elif act.op == "auto_resolve":
            alert.state = rules.transition(alert.state, "resolve")  # type: ignore[arg-type]
            alert.resolved_by, alert.resolved_at = "system", now
            alert.resolved_comment = f"condition cleared: {r.message}"
            session.add(_rule_event(alert, "auto_resolved", now, r, r.message))
    for r in results:
        s = states.get(r.kind)
        if s is None:
            s = AlertRuleState(crossing_id=crossing_id, kind=r.kind)
            session.add(s)
        s.level, s.value, s.message, s.details, s.evaluated_at = (
            r.level,
            r.value,
            r.message,
            r.details,
            now,
        )
        if baseline and r.kind in baseline and baseline[r.kind] is not None:
            s.baseline = baseline[r.kind]
    session.flush()
    return actions


def change_alert(
    session: Session,
    alert_id: int,
    action: str,
    who: str,
    comment: str | None,
    now: dt.datetime | None = None,
) -> Alert:
    """Acknowledge or resolve an alert (raises ``LifecycleError`` / ``LookupError``)."""
    now = now or utcnow()
    alert = session.get(Alert, alert_id)
    if alert is None:
        raise LookupError(f"no alert {alert_id}")
    alert.state = rules.transition(alert.state, action)  # type: ignore[arg-type]
    if action == "acknowledge":
        alert.acknowledged_by, alert.acknowledged_at, alert.acknowledged_comment = (
            who,
            now,
            comment,
        )
        event = "acknowledged"
    else:
        alert.resolved_by, alert.resolved_at, alert.resolved_comment = who, now, comment
        event = "resolved"
    alert.updated_at = now
    session.add(
        AlertEvent(
            alert_id=alert.id,
            event=event,
            at=now,
            actor=who,
            level=alert.level,
            value=alert.value,
            comment=comment,
        )
    )
    session.flush()
    return alert


def list_alerts(
    session: Session,
    *,
    crossing_id: int | None = None,
    states: Sequence[str] | None = None,
    limit: int = 500,
) -> list[tuple[Alert, str]]:
    """Alerts with their crossing code: active first (alarm before warning), newest first."""
    active_first = case((Alert.state.in_(rules.ACTIVE_STATES), 0), else_=1)
    level_rank = case((Alert.level == "alarm", 0), (Alert.level == "warning", 1), else_=2)
    stmt = (
        select(Alert, Crossing.code)
        .join(Crossing, Crossing.id == Alert.crossing_id)
        .order_by(active_first, level_rank, Alert.opened_at.desc(), Alert.id.desc())
        .limit(limit)
    )
    if crossing_id is not None:
        stmt = stmt.where(Alert.crossing_id == crossing_id)
    if states:
        stmt = stmt.where(Alert.state.in_(list(states)))
    return [(a, code) for a, code in session.execute(stmt).all()]


def alert_events(session: Session, alert_ids: Sequence[int]) -> list[AlertEvent]:
    if not alert_ids:
        return []
    stmt = select(AlertEvent).where(AlertEvent.alert_id.in_(list(alert_ids)))
    return list(session.scalars(stmt.order_by(AlertEvent.alert_id, AlertEvent.id)))
