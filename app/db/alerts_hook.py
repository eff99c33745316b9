"""Alert evaluation, called by the worker after a passage's result is stored.

``on_result_stored(session, passage_id)`` runs inside the job's transaction (it flushes, the
worker commits once), so the alert state and the result it was computed from land together:
the dashboard shows exactly the state the rules saw.

Per call it evaluates the passage's crossing (displacement, band RMS and silent rules, see
:mod:`app.monitoring.alerts`) and re-checks the *silent* rule of the other crossings, writing
only when their level changes. Silence is measured on the network clock: the newest
``recorded_at`` of any uploaded passage, not the wall clock, so a back-fill of old data (or the
demo filling 110 days) does not mark every sensor silent; a sensor is silent when it has been
quiet for ``silent_after_h`` (24 h, longer on lines with little traffic: see
:func:`app.monitoring.alerts.silent_threshold_h`) while the rest of the network kept
reporting. The wall-clock age of the last passage is shown on the overview independently.

A failure here is logged and rolled back to a savepoint; it never fails the passage's job
(a bug in alerting must not stop ingestion).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging

import numpy as np
import pandas as pd
from sqlalchemy import String, and_, func, select, type_coerce
from sqlalchemy.orm import Session

from app.db import monitoring as q
from app.db.models import Crossing, Passage, PassageResult
from app.monitoring import alerts as rules
from app.monitoring.forecast import project_limit
from app.monitoring.trends import daily_stats

log = logging.getLogger(__name__)

BASELINE_MIN_PASSAGES = 20
DEFAULT_CONFIG = rules.AlertConfig()


def config_for(crossing: Crossing, base: rules.AlertConfig = DEFAULT_CONFIG) -> rules.AlertConfig:
    """The base thresholds with the crossing's own displacement limit."""
    limit = crossing.disp_limit_mm or base.limit_mm
    return dataclasses.replace(base, limit_mm=float(limit))


RECENT_PASSAGES = 50  # the silent threshold adapts to the mean gap between these


def _silent_inputs(
    session: Session, crossing_id: int, cfg: rules.AlertConfig
) -> tuple[dt.datetime | None, rules.AlertConfig]:
    """The crossing's last passage time and ``cfg`` with the silent threshold adapted to its
    recent traffic, from one query (the newest of the recent passages is the last seen)."""
    stmt = (
        select(Passage.recorded_at)
        .where(Passage.crossing_id == crossing_id)
        .order_by(Passage.recorded_at.desc())
        .limit(RECENT_PASSAGES)
    )
    times = list(session.scalars(stmt))
    silent_cfg = dataclasses.replace(
        cfg, silent_after_h=rules.silent_threshold_h(times, cfg.silent_after_h)
    )
    return _utc(times[0]) if times else None, silent_cfg


def _utc(v: dt.datetime | str | None) -> dt.datetime | None:
    if isinstance(v, str):  # an aggregate over SQLite's text column
        return pd.Timestamp(v, tz="UTC").to_pydatetime()
    if v is not None and v.tzinfo is None:
        return v.replace(tzinfo=dt.UTC)
    return v


def network_clock(session: Session) -> dt.datetime | None:
    """Newest ``recorded_at`` of any uploaded passage (the network clock of the silent rule).

    The same value as :func:`app.db.monitoring.network_max_recorded_at`, computed as the
    maximum over crossings of each crossing's newest passage: one index seek per crossing on
    ``ix_passages_crossing_id_recorded_at`` instead of a scan of every passage (no index
    leads with ``recorded_at``). At 200 000 passages of 20 crossings: SQLite 0.3 ms CPU
    instead of 14 ms; PostgreSQL 3 ms instead of 48 ms wall (load average ~9).
    """
    newest = (
        select(func.max(Passage.recorded_at))
        .where(Passage.crossing_id == Crossing.id)
        .correlate(Crossing)
        .scalar_subquery()
    )
    return _utc(session.scalar(select(func.max(newest)).select_from(Crossing)))


def _silent_config(session: Session, crossing_id: int, cfg: rules.AlertConfig) -> rules.AlertConfig:
    """``cfg`` with the silent threshold adapted to the crossing's recent traffic."""
    return _silent_inputs(session, crossing_id, cfg)[1]


def _last_seen(session: Session, crossing_id: int) -> dt.datetime | None:
    return _utc(
        session.scalar(
            select(func.max(Passage.recorded_at)).where(Passage.crossing_id == crossing_id)
        )
    )


def displacement_projection(
    session: Session, crossing_id: int, cfg: rules.AlertConfig, now: dt.datetime
) -> object | None:
    """Theil-Sen projection over the rule's trend window ending at ``now`` (data time).

    The fit is on day medians (:func:`app.monitoring.trends.daily_stats`). They are computed
    incrementally: one aggregate query gives, per UTC day of the window, a fingerprint of the
    day's valid values (count, sum, newest result id and write time); only days whose
    fingerprint changed since this process last saw them (today, the window's partial first
    day, a reprocessed day) are read and summarised again, the others come from a per-process
    cache. The result is the same as summarising every passage of the window each time
    (tested), but a crossing in warning at 110 passages a day no longer reads its 60 days of
    passages (~6600 rows) on every job: the projection costs 13 ms CPU instead of ~70 ms
    (SQLite, load average 3-4), and the whole hook no longer grows with the history (32 ms at
    3000 and at 6600 passages; it was 33 and 47 ms).
    """
    start = now - dt.timedelta(days=cfg.trend_window_days)
    daily = _daily_medians(session, crossing_id, start, now + dt.timedelta(seconds=1))
    if daily.empty:
        return None
    return project_limit(
        daily.index,
        daily["median"].to_numpy(float),
        cfg.limit_mm,
        now=pd.Timestamp(now),
        window_days=cfg.trend_window_days,
        daily=daily,
    )


# (database, crossing id, UTC day) -> (fingerprint, (median, mean, count)); bounded.
_DAY_CACHE: dict[tuple[str, int, str], tuple[tuple[object, ...], tuple[float, float, int]]] = {}
_DAY_CACHE_MAX = 20_000


def _day_of(session: Session) -> object:
    """SQL expression: the UTC calendar day of ``passages.recorded_at`` as ``YYYY-MM-DD``."""
    if session.get_bind().dialect.name == "sqlite":  # fixed-width UTC text (models.UTCDateTime)
        return func.substr(type_coerce(Passage.recorded_at, String()), 1, 10)
    return func.to_char(func.timezone("UTC", Passage.recorded_at), "YYYY-MM-DD")


def _daily_medians(
    session: Session, crossing_id: int, start: dt.datetime, end: dt.datetime
) -> pd.DataFrame:
    """``daily_stats`` of the crossing's valid ``max_disp_mm`` in [start, end), with cache."""
    col = PassageResult.max_disp_mm
    valid = (
        Passage.crossing_id == crossing_id,
        Passage.recorded_at >= start,
        Passage.recorded_at < end,
        PassageResult.status == "ok",
        col.is_not(None),  # NaN/inf are stored as NULL: daily_stats would drop them too
    )
    current = and_(PassageResult.passage_id == Passage.id, PassageResult.is_current.is_(True))
    day = _day_of(session)
    fingerprints = {
        str(d): tuple(rest)
        for d, *rest in session.execute(
            select(
                day,
                func.count(col),
                func.sum(col),
                func.max(PassageResult.id),
                func.max(PassageResult.created_at),
            )
            .select_from(Passage)
            .join(PassageResult, current)
            .where(*valid)
            .group_by(day)
        )
    }
    db = str(session.get_bind().url)
    if len(_DAY_CACHE) > _DAY_CACHE_MAX:
        _DAY_CACHE.clear()  # rare; this call re-reads its window once
    days = sorted(fingerprints)
    stale = [d for d in days if _DAY_CACHE.get((db, crossing_id, d), (None,))[0] != fingerprints[d]]
    for lo, hi in _runs(stale, days):
        t0 = max(start, pd.Timestamp(lo, tz="UTC").to_pydatetime())
        t1 = min(end, (pd.Timestamp(hi, tz="UTC") + pd.Timedelta(days=1)).to_pydatetime())
        rows = q.trend_rows(session, crossing_id, t0, t1, indicators=("max_disp_mm",))
        stats = daily_stats(rows["recorded_at"], rows["max_disp_mm"].to_numpy(float))
        for ts, r in stats.iterrows():
            key = pd.Timestamp(ts).strftime("%Y-%m-%d")
            if key in fingerprints:
                value = (float(r["median"]), float(r["mean"]), int(r["count"]))
                _DAY_CACHE[(db, crossing_id, key)] = (fingerprints[key], value)
    cached = {d: _DAY_CACHE.get((db, crossing_id, d)) for d in days}
    out = [(d, v) for d, v in cached.items() if v is not None]
    index = pd.DatetimeIndex([pd.Timestamp(d, tz="UTC") for d, _ in out], name="day")
    return pd.DataFrame(
        {
            "median": [v[1][0] for _, v in out],
            "mean": [v[1][1] for _, v in out],
            "count": np.array([v[1][2] for _, v in out], dtype=np.int64),
        },
        index=index,
    )


def _runs(stale: list[str], days: list[str]) -> list[tuple[str, str]]:
    """Contiguous runs (first, last) of ``stale`` days within the ordered ``days``."""
    pos = {d: i for i, d in enumerate(days)}
    runs: list[tuple[str, str]] = []
    for d in stale:
        if runs and pos[d] == pos[runs[-1][1]] + 1:
            runs[-1] = (runs[-1][0], d)
        else:
            runs.append((d, d))
    return runs


def evaluate_crossing(
    session: Session,
    crossing: Crossing,
    *,
    network_now: dt.datetime,
    base: rules.AlertConfig = DEFAULT_CONFIG,
    wall_now: dt.datetime | None = None,
) -> list[rules.Action]:
    """Evaluate every rule of one crossing and persist the outcome."""
    cfg = config_for(crossing, base)
    states = {s.kind: s for s in q.rule_states(session, crossing.id)}
    prev = {k: s.level for k, s in states.items()}
    last_seen, silent_cfg = _silent_inputs(session, crossing.id, cfg)
    data_now = last_seen or network_now

    disp = q.last_valid_values(session, crossing.id, "max_disp_mm", cfg.window_passages)
    r_disp = rules.displacement_rule(disp, prev.get("displacement", "ok"), cfg)  # type: ignore[arg-type]
    if r_disp.level != "ok":
        proj = displacement_projection(session, crossing.id, cfg, data_now)
        r_disp = rules.displacement_rule(
            disp,
            prev.get("displacement", "ok"),
            cfg,
            projection=proj,  # type: ignore[arg-type]
        )

    base_state = states.get("band_rms")
    baseline = base_state.baseline if base_state is not None else None
    fixed = base_state is not None and (base_state.details or {}).get("baseline_fixed")
    if not fixed:
        # Baseline: the first 200 valid passages, but only from the crossing's first 30 days
        # (at thin traffic 200 passages would reach into the period being judged).
        first, t_first = q.first_valid_values(
            session,
            crossing.id,
            "band_rms_mm",
            cfg.band_baseline_passages,
            days=cfg.band_baseline_days,
        )
        b = rules.band_baseline(first, cfg.band_baseline_passages, BASELINE_MIN_PASSAGES)
        baseline = None if not np.isfinite(b) else b
        period_over = t_first is not None and pd.Timestamp(data_now) >= pd.Timestamp(
            t_first
        ) + pd.Timedelta(days=cfg.band_baseline_days)
        fixed = baseline is not None and (first.size >= cfg.band_baseline_passages or period_over)
    band = q.last_valid_values(session, crossing.id, "band_rms_mm", cfg.window_passages)
    r_band = rules.band_rms_rule(band, baseline, prev.get("band_rms", "ok"), cfg)  # type: ignore[arg-type]
    r_band = dataclasses.replace(r_band, details={**r_band.details, "baseline_fixed": bool(fixed)})

    r_silent = rules.silent_rule(
        pd.Timestamp(last_seen) if last_seen else None,
        pd.Timestamp(network_now),
        prev.get("silent", "ok"),  # type: ignore[arg-type]
        silent_cfg,
    )
    return q.apply_evaluation(
        session,
        crossing.id,
        [r_disp, r_band, r_silent],
        data_time=data_now,
        baseline={"band_rms": baseline},
        now=wall_now,
    )


def check_silence(
    session: Session,
    *,
    network_now: dt.datetime,
    skip: int | None = None,
    base: rules.AlertConfig = DEFAULT_CONFIG,
) -> None:
    """Re-check the silent rule of every crossing but ``skip``; write only on a level change.

    Bounded by the network size, not its history: a crossing whose stored silent state is
    ``ok`` with a ``last_seen`` less than ``base.silent_after_h`` before ``network_now`` is
    skipped without a query. That is exact: its last passage can only be newer than the
    stored one (passages are added, never removed), and the adapted threshold is never below
    ``base.silent_after_h``, so the rule would again say ``ok`` and nothing would be written.
    """
    states = {s.crossing_id: s for s in q.rule_states(session) if s.kind == "silent"}
    now_ts = pd.Timestamp(network_now)
    if now_ts.tzinfo is None:
        now_ts = now_ts.tz_localize("UTC")
    for crossing in q.list_crossings(session):
        if crossing.id == skip:
            continue
        state = states.get(crossing.id)
        prev = state.level if state is not None else "ok"
        if prev == "ok" and _quiet_for_h(state, now_ts) < base.silent_after_h:
            continue
        cfg = config_for(crossing, base)
        last, silent_cfg = _silent_inputs(session, crossing.id, cfg)
        r = rules.silent_rule(
            pd.Timestamp(last) if last else None,
            pd.Timestamp(network_now),
            prev,  # type: ignore[arg-type]
            silent_cfg,
        )
        if r.level != prev:
            q.apply_evaluation(session, crossing.id, [r], data_time=network_now)


def _quiet_for_h(state: object | None, now: pd.Timestamp) -> float:
    """Hours from the ``last_seen`` stored with a silent state to ``now``; inf if unknown."""
    last = ((getattr(state, "details", None) or {}) if state is not None else {}).get("last_seen")
    if not last:
        return float("inf")
    try:
        t = pd.Timestamp(last)
    except (ValueError, TypeError):
        return float("inf")
    if t.tzinfo is None:
        t = t.tz_localize("UTC")
    return (now - t).total_seconds() / 3600.0


def on_result_stored(session: Session, passage_id: int) -> None:
    """Worker seam: evaluate alerts after the result of ``passage_id`` was stored (flushes)."""
    try:
        with session.begin_nested():
            passage = session.get(Passage, passage_id)
            if passage is None:
                return
            crossing = session.get(Crossing, passage.crossing_id)
            if crossing is None:
                return
            network_now = network_clock(session) or passage.recorded_at
            evaluate_crossing(session, crossing, network_now=network_now)
            check_silence(session, network_now=network_now, skip=crossing.id)
    except Exception:  # alerting must never fail the passage's job
        log.exception("alert evaluation failed for passage %s", passage_id)


def after_result(session: Session, passage: Passage, row: object) -> None:
    """The worker's seam (``worker.jobs.after_result``): same as :func:`on_result_stored`."""
    if passage is not None:
        on_result_stored(session, passage.id)
