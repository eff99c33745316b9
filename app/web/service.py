"""What the pages and data endpoints show, assembled from the SQL layer and pure analytics.

No HTTP here: functions take a session and plain arguments and return frames, dicts or plotly
figures, so pages, JSON endpoints, CSV exports and the benchmark share one implementation.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import monitoring as q
from app.db.alerts_hook import DEFAULT_CONFIG, config_for
from app.db.models import Crossing, Job, Passage
from app.monitoring import alerts as rules
from app.monitoring.bands import signature_band
from app.monitoring.forecast import LimitProjection, project_limit
from app.monitoring.summary import table1_summary
from app.monitoring.trends import daily_stats, trend_frame
from app.processing.result import SIGNATURE_GRID_M
from app.web import figures

DEFAULT_PERIOD_DAYS = 110
SPARK_DAYS = 30

INDICATORS: dict[str, dict[str, str]] = {
    "max_disp_mm": {
        "title": "Maximum sleeper displacement",
        "y": "max displacement (mm, + down)",
        "name": "max displacement",
    },
    "band_rms_mm": {
        "title": "Band-passed RMS (0.1–1.0 m wavelengths)",
        "y": "band RMS (mm)",
        "name": "band RMS",
    },
    "peak_acc_g": {
        "title": "Peak acceleration",
        "y": "peak |acceleration| (g)",
        "name": "peak acceleration",
    },
}


@dataclasses.dataclass(frozen=True)
class Period:
    start: dt.datetime
    end: dt.datetime


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def last_seen(session: Session, crossing_id: int) -> dt.datetime | None:
    v = session.scalar(
        select(func.max(Passage.recorded_at)).where(Passage.crossing_id == crossing_id)
    )
    if isinstance(v, str):  # aggregate over SQLite's text column
        return pd.Timestamp(v, tz="UTC").to_pydatetime()
    return v


def default_period(
    session: Session,
    crossing_id: int,
    start: dt.datetime | None = None,
    end: dt.datetime | None = None,
    days: int = DEFAULT_PERIOD_DAYS,
) -> Period:
    """[start, end): default the ``days`` before the crossing's newest passage (data time), so
    an archive or a demo shows its data rather than an empty "last 110 days of wall clock"."""
    if end is None:
        seen = last_seen(session, crossing_id)
        end = (seen + dt.timedelta(seconds=1)) if seen else utcnow()
    if start is None:
        start = end - dt.timedelta(days=days)
    return Period(start, end)


# ------------------------------------------------------------------------------ overview


def crossing_rows(
    session: Session, now: dt.datetime | None = None, only: Crossing | None = None
) -> list[dict[str, Any]]:
    """One dict per crossing (or ``only`` that one) for the overview and maintenance CSV."""
    now = now or utcnow()
    activity = q.activity(session, now)
    act = activity.set_index("crossing_id").to_dict("index") if not activity.empty else {}
    states: dict[int, dict[str, Any]] = {}
    for s in q.rule_states(session):
        states.setdefault(s.crossing_id, {})[s.kind] = s
    open_alerts = dict(
        session.execute(
            select(q.Alert.crossing_id, func.count())
            .where(q.Alert.state.in_(rules.ACTIVE_STATES))
            .group_by(q.Alert.crossing_id)
        ).all()
    )
    rows = []
    for c in [only] if only is not None else q.list_crossings(session):
        cfg = config_for(c, DEFAULT_CONFIG)
        a = act.get(c.id, {})
        seen = a.get("last_seen")
        seen = None if seen is None or pd.isna(seen) else pd.Timestamp(seen)
        st = states.get(c.id, {})
        levels = {k: v.level for k, v in st.items()}
        row: dict[str, Any] = {
            "crossing": c,
            "code": c.code,
            "limit_mm": cfg.limit_mm,
            "warning_mm": cfg.warning_mm,
            "levels": levels,
            "status": rules.crossing_status(levels) if seen is not None else "no data",
            "last_seen": seen,
            "passages_24h": int(a.get("passages_24h", 0) or 0),
            "passages_total": int(a.get("total", 0) or 0),
            "open_alerts": int(open_alerts.get(c.id, 0)),
            "age_h": None if seen is None else (pd.Timestamp(now) - seen).total_seconds() / 3600,
        }
        row.update(_robust_and_projection(session, c, cfg, seen))
        band_state = st.get("band_rms")
        row["band_baseline_mm"] = band_state.baseline if band_state else None
        base = row["band_baseline_mm"]
        row["band_ratio"] = (row["band_rms_mm"] / base) if base and row["band_rms_mm"] else None
        rows.append(row)
    return rows


def _robust_and_projection(
    session: Session, c: Crossing, cfg: rules.AlertConfig, seen: pd.Timestamp | None
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "robust_max_disp_mm": None,
        "robust_n": 0,
        "band_rms_mm": None,
        "projection": None,
        "spark": np.array([]),
    }
    if seen is None:
        return out
    end = seen.to_pydatetime() + dt.timedelta(seconds=1)
    days = max(cfg.trend_window_days, SPARK_DAYS)
    rows = q.trend_rows(
        session, c.id, end - dt.timedelta(days=days), end, indicators=("max_disp_mm", "band_rms_mm")
    )
    if rows.empty:
        return out
    stat, n = rules.robust_statistic(rows["max_disp_mm"].to_numpy(float), cfg.window_passages)
    bstat, bn = rules.robust_statistic(rows["band_rms_mm"].to_numpy(float), cfg.window_passages)
    out["robust_max_disp_mm"] = stat if n else None
    out["robust_n"] = n
    out["band_rms_mm"] = bstat if bn else None
    out["projection"] = project_limit(
        rows["recorded_at"],
        rows["max_disp_mm"].to_numpy(float),
        cfg.limit_mm,
        now=seen,
        window_days=cfg.trend_window_days,
    )
    recent = rows[rows["recorded_at"] >= seen - pd.Timedelta(days=SPARK_DAYS)]
    out["spark"] = daily_stats(recent["recorded_at"], recent["max_disp_mm"].to_numpy(float))[
        "median"
    ].to_numpy()
    return out


def queue_counts(session: Session) -> dict[str, int]:
    """Jobs by status (the overview shows the backlog while the worker catches up)."""
    return {
        k: int(v)
        for k, v in session.execute(select(Job.status, func.count()).group_by(Job.status)).all()
    }


# ------------------------------------------------------------------------------- crossing


def trend_figure(
    session: Session,
    crossing: Crossing,
    indicator: str,
    period: Period,
    *,
    train_types: Sequence[str] | None = None,
    window: int = 25,
) -> go.Figure:
    """Trend of one indicator of one crossing with moving average and its reference lines."""
    meta = INDICATORS[indicator]
    rows = q.trend_rows(
        session,
        crossing.id,
        period.start,
        period.end,
        indicators=(indicator,),
        train_types=train_types,
    )
    rows = rows[np.isfinite(rows[indicator].to_numpy(float))]
    tf = trend_frame(rows["recorded_at"], rows[indicator].to_numpy(float), window)
    # SQL already sorted by time and trend_frame sorts stably: the rows line up.
    tf["train_type"] = rows["train_type"].to_numpy()
    daily = daily_stats(tf["recorded_at"], tf["value"].to_numpy()) if not tf.empty else None
    cfg = config_for(crossing, DEFAULT_CONFIG)
    kw: dict[str, Any] = {}
    if indicator == "max_disp_mm":
        proj: LimitProjection | None = None
        if not tf.empty:
            proj = project_limit(
                tf["recorded_at"],
                tf["value"].to_numpy(),
                cfg.limit_mm,
                now=tf["recorded_at"].iloc[-1],
                window_days=cfg.trend_window_days,
                daily=daily,
            )
        kw = {
            "limit": cfg.limit_mm,
            "warning": cfg.warning_mm,
            "projection": proj,
            "limit_name": "limit",
        }
    elif indicator == "band_rms_mm":
        st = {s.kind: s for s in q.rule_states(session, crossing.id)}.get("band_rms")
        if st is not None and st.baseline:
            kw = {
                "reference": st.baseline * cfg.band_rms_factor,
                "reference_name": f"{cfg.band_rms_factor:g}× baseline",
                "limit": st.baseline * cfg.band_rms_alarm_factor,
                "limit_name": f"{cfg.band_rms_alarm_factor:g}× baseline",
            }
    elif indicator == "peak_acc_g":
        kw = {"limit": 50.0, "limit_name": "sensor range"}
    flt = f" · {', '.join(train_types)}" if train_types else ""
    return figures.trend_figure(
        tf,
        title=f"{meta['title']} — {crossing.code}{flt}",
        y_title=meta["y"],
        value_name=meta["name"],
        window=window,
        daily=daily,
        **kw,
    )


def band_figures(
    session: Session,
    crossing: Crossing,
    period: Period,
    *,
    train_types: Sequence[str] | None = None,
    speed_range_mps: tuple[float | None, float | None] | None = None,
) -> dict[str, go.Figure]:
    """90 % band with three examples, their spectra and one band-passed example."""
    meta, sig = q.signature_rows(
        session,
        crossing.id,
        period.start,
        period.end,
        train_types=train_types,
        speed_range_mps=speed_range_mps,
    )
    grid = SIGNATURE_GRID_M
    flt = f" · {', '.join(train_types)}" if train_types else ""
    if sig.shape[0] == 0 or sig.shape[1] != grid.size:
        band = signature_band(np.zeros((0, grid.size)), grid)
        examples: list[tuple[str, np.ndarray]] = []
    else:
        band = signature_band(sig, grid)
        examples = []
        for name, i in zip(("low", "typical", "high"), band.example_indices, strict=False):
            m = meta.iloc[i]
            label = (
                f"{name}: #{int(m['passage_id'])} {m['train_type'] or 'unidentified'} "
                f"{m['recorded_at']:%Y-%m-%d}"
            )
            examples.append((label, sig[i]))
    dx = float(grid[1] - grid[0])
    out = {
        "band": figures.band_figure(
            band,
            examples,
            title=f"Last-bogie displacement signatures — {crossing.code}{flt}",
            matched=meta.attrs.get("matched"),
        ),
        "spectrum": figures.spectrum_figure(
            examples, dx, title="Spatial spectrum of the example signatures"
        ),
    }
    if examples:
        label, s = examples[len(examples) // 2]
        out["bandpassed"] = figures.band_passed_figure(
            label, s, grid, title="Typical signature: long-wave and 0.1–1.0 m band"
        )
    else:
        out["bandpassed"] = figures.empty_figure(
            "Typical signature: long-wave and 0.1–1.0 m band",
            "no signatures",
            x_title="position from bogie centre (m)",
            y_title="sleeper displacement (mm, + down)",
        )
    return out


def summary_table(session: Session, crossing_ids: Sequence[int] | None = None) -> pd.DataFrame:
    """Table-1 summary (recorded / passing screening / identified) per crossing."""
    crossings = q.list_crossings(session)
    if crossing_ids is not None:
        crossings = [c for c in crossings if c.id in set(crossing_ids)]
    return table1_summary(q.summary_counts(session, crossing_ids), [c.code for c in crossings])
