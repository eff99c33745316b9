"""CSV exports for maintenance planning (pandas, streamed, ISO 8601 UTC, stable columns).

The column lists below are the contract documented in docs/dashboard.md; add columns at the
end, never rename or reorder. Timestamps are ``YYYY-MM-DDTHH:MM:SS.mmmZ`` (UTC); missing values
are empty fields; one header row; ``,`` separator; ``.`` decimal point.
"""

from __future__ import annotations

import datetime as dt
import io
import math
from collections.abc import Iterator
from typing import Annotated, Any

import numpy as np
import pandas as pd
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import StreamingResponse

from app.api.auth import audit_export
from app.db import monitoring as q
from app.db.models import Crossing
from app.web.deps import ReadSession, parse_time

PASSAGE_COLUMNS = [
    "passage_id",
    "crossing",
    "recorded_at",
    "status",
    "reject_reason",
    "algorithm_version",
    "train_type",
    "train_subtype",
    "speed_mps",
    "speed_source",
    "similarity",
    "peak_acc_g",
    "max_disp_mm",
    "mean_axle_max_disp_mm",
    "last_bogie_max_disp_mm",
    "quasi_static_max_disp_mm",
    "band_rms_mm",
    "long_wave_energy_share",
    "cutoff_hz",
    "axle_count",
    "bogie_count",
    "flags",
]
MAINTENANCE_COLUMNS = [
    "crossing",
    "site",
    "name",
    "design",
    "rail_pad",
    "direction",
    "radius_m",
    "status",
    "limit_mm",
    "robust_max_disp_mm",
    "robust_window_n",
    "trend_slope_mm_per_month",
    "projected_limit_date",
    "projected_limit_earliest",
    "projected_limit_latest",
    "band_rms_mm",
    "band_rms_baseline_mm",
    "band_rms_ratio",
    "open_alerts",
    "last_passage_at",
    "passages_24h",
    "passages_total",
]
ALERT_COLUMNS = [
    "alert_id",
    "crossing",
    "kind",
    "level",
    "state",
    "opened_at",
    "updated_at",
    "value",
    "threshold",
    "message",
    "acknowledged_by",
    "acknowledged_at",
    "acknowledged_comment",
    "resolved_by",
    "resolved_at",
    "resolved_comment",
]
ALERT_EVENT_COLUMNS = [
    "event_id",
    "alert_id",
    "crossing",
    "kind",
    "event",
    "at",
    "actor",
    "level",
    "value",
    "comment",
]
CHUNK_ROWS = 2000


def iso_utc(values: Any) -> pd.Series:
    """ISO 8601 UTC with milliseconds and ``Z``; empty string for missing values."""
    t = pd.to_datetime(pd.Series(values), utc=True)
    out = (
        t.dt.strftime("%Y-%m-%dT%H:%M:%S.")
        + (t.dt.microsecond // 1000).astype("Int64").astype(str).str.zfill(3)
        + "Z"
    )
    return out.where(t.notna(), "")


def _csv(df: pd.DataFrame, header: bool) -> str:
    buf = io.StringIO()
    df.to_csv(buf, index=False, header=header, lineterminator="\n", float_format="%.6g")
    return buf.getvalue()


def _stream(chunks: Iterator[pd.DataFrame], columns: list[str], filename: str) -> StreamingResponse:
    def body() -> Iterator[str]:
        yield _csv(pd.DataFrame(columns=columns), header=True)
        for df in chunks:
            for i in range(0, len(df), CHUNK_ROWS):
                yield _csv(df.iloc[i : i + CHUNK_ROWS][columns], header=False)

    return StreamingResponse(
        body(),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


def passages_frame(df: pd.DataFrame) -> pd.DataFrame:
    """Shape :func:`app.db.monitoring.indicator_rows` output into :data:`PASSAGE_COLUMNS`."""
    out = df.copy()
    out["recorded_at"] = iso_utc(out["recorded_at"])
    out["flags"] = out["flags"].map(lambda f: ";".join(f) if isinstance(f, list) else "")
    for col in ("axle_count", "bogie_count"):
        out[col] = pd.array(out[col], dtype="Int64")
    return out[PASSAGE_COLUMNS]


def maintenance_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per crossing from :func:`app.web.service.crossing_rows`."""
    recs = []
    for r in rows:
        c: Crossing = r["crossing"]
        p = r["projection"]
        recs.append(
            {
                "crossing": c.code,
                "site": c.site,
                "name": c.name,
                "design": c.design,
                "rail_pad": c.rail_pad,
                "direction": c.direction,
                "radius_m": c.radius_m,
                "status": r["status"],
                "limit_mm": r["limit_mm"],
                "robust_max_disp_mm": r["robust_max_disp_mm"],
                "robust_window_n": r["robust_n"],
                "trend_slope_mm_per_month": p.slope_mm_per_month if p else None,
                "projected_limit_date": p.date if p else None,
                "projected_limit_earliest": p.date_earliest if p else None,
                "projected_limit_latest": p.date_latest if p else None,
                "band_rms_mm": r["band_rms_mm"],
                "band_rms_baseline_mm": r["band_baseline_mm"],
                "band_rms_ratio": r["band_ratio"],
                "open_alerts": r["open_alerts"],
                "last_passage_at": r["last_seen"],
                "passages_24h": r["passages_24h"],
                "passages_total": r["passages_total"],
            }
        )
    df = pd.DataFrame.from_records(recs, columns=MAINTENANCE_COLUMNS)
    for col in (
        "projected_limit_date",
        "projected_limit_earliest",
        "projected_limit_latest",
        "last_passage_at",
    ):
        df[col] = iso_utc(df[col])
    return df


def alerts_frame(alerts: list[tuple[Any, str]]) -> pd.DataFrame:
    recs = [
        {
            "alert_id": a.id,
            "crossing": code,
            "kind": a.kind,
            "level": a.level,
            "state": a.state,
            "opened_at": a.opened_at,
            "updated_at": a.updated_at,
            "value": a.value if a.value is None or math.isfinite(a.value) else None,
            "threshold": a.threshold,
            "message": a.message,
            "acknowledged_by": a.acknowledged_by,
            "acknowledged_at": a.acknowledged_at,
            "acknowledged_comment": a.acknowledged_comment,
            "resolved_by": a.resolved_by,
            "resolved_at": a.resolved_at,
            "resolved_comment": a.resolved_comment,
        }
        for a, code in alerts
    ]
    df = pd.DataFrame.from_records(recs, columns=ALERT_COLUMNS)
    for col in ("opened_at", "updated_at", "acknowledged_at", "resolved_at"):
        df[col] = iso_utc(df[col])
    return df


# Every export is audited (who exported what): app.api.auth.audit_export.
router = APIRouter(prefix="/export", tags=["exports"], dependencies=[Depends(audit_export)])


@router.get("/passages.csv", summary="Per-passage indicators (CSV)")
def export_passages(
    session: ReadSession,
    crossing: Annotated[list[str] | None, Query(description="Crossing codes (repeat)")] = None,
    start: Annotated[str | None, Query(description="ISO 8601 date/date-time, UTC")] = None,
    end: Annotated[str | None, Query(description="ISO 8601 date/date-time, UTC")] = None,
) -> StreamingResponse:
    all_c = q.list_crossings(session)
    chosen = [c for c in all_c if not crossing or c.code in set(crossing)]
    if crossing and len(chosen) != len(set(crossing)):
        missing = sorted(set(crossing) - {c.code for c in chosen})
        raise HTTPException(404, f"unknown crossing(s): {', '.join(missing)}")
    t0 = parse_time(start) or dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    t1 = parse_time(end, end=True) or dt.datetime(9999, 1, 1, tzinfo=dt.UTC)
    ids = [c.id for c in chosen]
    session.rollback()

    def chunks() -> Iterator[pd.DataFrame]:
        # One crossing at a time keeps memory bounded; the stream starts at once.
        for cid in ids:
            df = q.indicator_rows(session, [cid], t0, t1)
            session.rollback()
            if not df.empty:
                yield passages_frame(df)

    return _stream(chunks(), PASSAGE_COLUMNS, "crossmon-passages.csv")


@router.get("/maintenance.csv", summary="Maintenance summary, one row per crossing (CSV)")
def export_maintenance(request: Request, session: ReadSession) -> StreamingResponse:
    from app.web import service

    df = maintenance_frame(service.crossing_rows(session))
    return _stream(iter([df]), MAINTENANCE_COLUMNS, "crossmon-maintenance.csv")


@router.get("/alerts.csv", summary="Alert history, one row per alert (CSV)")
def export_alerts(
    session: ReadSession,
    crossing: Annotated[str | None, Query()] = None,
) -> StreamingResponse:
    cid = None
    if crossing:
        c = q.get_crossing(session, crossing)
        if c is None:
            raise HTTPException(404, f"no crossing {crossing!r}")
        cid = c.id
    df = alerts_frame(q.list_alerts(session, crossing_id=cid, limit=1_000_000))
    return _stream(iter([df]), ALERT_COLUMNS, "crossmon-alerts.csv")


@router.get("/alert_events.csv", summary="Alert event history, one row per event (CSV)")
def export_alert_events(session: ReadSession) -> StreamingResponse:
    alerts = q.list_alerts(session, limit=1_000_000)
    info = {a.id: (code, a.kind) for a, code in alerts}
    recs = [
        {
            "event_id": e.id,
            "alert_id": e.alert_id,
            "crossing": info[e.alert_id][0],
            "kind": info[e.alert_id][1],
            "event": e.event,
            "at": e.at,
            "actor": e.actor,
            "level": e.level,
            "value": e.value,
            "comment": e.comment,
        }
        for e in q.alert_events(session, list(info))
    ]
    df = pd.DataFrame.from_records(recs, columns=ALERT_EVENT_COLUMNS)
    df["at"] = iso_utc(df["at"])
    return _stream(iter([df]), ALERT_EVENT_COLUMNS, "crossmon-alert-events.csv")


@router.get(
    "/passages/{passage_id}/displacement.csv",
    summary="Reconstructed displacement of one passage (CSV: t_s, disp_mm)",
)
def export_displacement(
    request: Request,
    passage_id: int,
    session: ReadSession,
) -> StreamingResponse:
    from app.web.passage_view import passage_analysis

    result, _acc = passage_analysis(request, session, passage_id)
    if result.status != "ok" or result.displacement_mm is None:
        raise HTTPException(409, f"no displacement: {result.reject_reason}")
    disp = np.asarray(result.displacement_mm, dtype=float)
    t0 = result.duration_s - disp.size / result.fs_hz
    df = pd.DataFrame(
        {"t_s": np.round(t0 + np.arange(disp.size) / result.fs_hz, 6), "disp_mm": disp}
    )
    return _stream(iter([df]), ["t_s", "disp_mm"], f"passage-{passage_id}-displacement.csv")
