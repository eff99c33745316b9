"""Dashboard router: server-rendered pages, JSON figure endpoints, CSV exports, static files.

Mounted by ``app.main.create_app`` (``app.include_router(app.web.routes.router)``). Pages are
Jinja2 templates in ``app/web/templates`` with no inline script: the browser code lives in
the top-level ``static/js`` and fetches the figures from ``/data/...``. plotly.js is served
from the installed plotly package (``/static/vendor/plotly.min.js``), so the dashboard works
offline.

URL map (see docs/dashboard.md):
  pages   /  /crossings/{code}  /passages/{id}  /upload  /alerts
  forms   /alerts/{id}/acknowledge|resolve  /passages/{id}/reference[/remove]
          /crossings/{code}/reprocess   (app/web/reference_forms.py)
  data    /data/crossings/{code}/trend|band|summary   /data/passages/{id}/figure
  export  /export/passages.csv  /export/maintenance.csv  /export/alerts.csv
          /export/passages/{id}/displacement.csv
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlencode

import numpy as np
import plotly
from fastapi import APIRouter, Form, HTTPException, Query, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.principals import EngineerDep, Principal
from app.db import monitoring as q
from app.db import users as users_repo
from app.db.models import Crossing, Passage, PassageResult
from app.monitoring.alerts import LifecycleError
from app.web import exports, figures, reference_forms, service
from app.web.deps import ReadSession, WriteSession, parse_time

WEB_DIR = Path(__file__).resolve().parent
# Top-level static/ of the checkout (the layout of DESIGN.md); crossmon runs from an editable
# install (README, Dockerfile), like migrations/ next to it.
STATIC_DIR = WEB_DIR.parents[1] / "static"
PLOTLY_JS = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"

templates = Jinja2Templates(directory=str(WEB_DIR / "templates"))
router = APIRouter(include_in_schema=False)
data_router = APIRouter(prefix="/data", tags=["dashboard data"])


TypesQ = Annotated[list[str] | None, Query(description="Train types to include (repeat)")]
# A form leaves empty number fields as "": accept them as "no bound".
SpeedQ = Annotated[str | None, Query(max_length=20, description="Speed bound, m/s")]


def _speed(value: str | None) -> float | None:
    if value is None or not value.strip():
        return None
    try:
        v = float(value)
    except ValueError:
        raise HTTPException(422, f"not a speed in m/s: {value!r}") from None
    if not math.isfinite(v) or v < 0:
        raise HTTPException(422, f"speed must be a finite value >= 0, got {value!r}")
    return v


DateQ = Annotated[str | None, Query(description="ISO 8601 date or date-time, UTC")]


def _fmt_num(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def _fmt_time(v: Any) -> str:
    if v is None:
        return "–"
    try:
        return f"{v:%Y-%m-%d %H:%M} UTC"
    except (TypeError, ValueError):
        return str(v)


def _fmt_age(hours: float | None) -> str:
    if hours is None:
        return "–"
    if hours < 1:
        return f"{hours * 60:.0f} min ago"
    if hours < 48:
        return f"{hours:.1f} h ago"
    return f"{hours / 24:.0f} d ago"


templates.env.filters["num"] = _fmt_num
templates.env.filters["utc"] = _fmt_time
templates.env.filters["age"] = _fmt_age


def _crossing(session: Session, code: str) -> Crossing:
    c = q.get_crossing(session, code)
    if c is None:
        raise HTTPException(404, f"no crossing {code!r}")
    return c


def _json(fig: Any) -> Response:
    return Response(
        figures.to_json(fig), media_type="application/json", headers={"Cache-Control": "no-store"}
    )


def _page(request: Request, name: str, **ctx: Any) -> HTMLResponse:
    return templates.TemplateResponse(request, name, {"nav": name.split(".")[0], **ctx})


# ---------------------------------------------------------------------------------- static


@router.get("/static/vendor/plotly.min.js")
def plotly_js() -> FileResponse:
    """plotly.js from the installed plotly package (never a CDN)."""
    return FileResponse(
        PLOTLY_JS, media_type="text/javascript", headers={"Cache-Control": "public, max-age=86400"}
    )


@router.get("/static/{path:path}")
def static_file(path: str) -> FileResponse:
    target = (STATIC_DIR / path).resolve()
    if not target.is_file() or STATIC_DIR not in target.parents:
        raise HTTPException(404, "not found")
    media = {".js": "text/javascript", ".css": "text/css", ".svg": "image/svg+xml"}.get(
        target.suffix
    )
    return FileResponse(target, media_type=media, headers={"Cache-Control": "public, max-age=300"})


# ----------------------------------------------------------------------------------- pages


@router.get("/", response_class=HTMLResponse)
def overview_page(request: Request, session: ReadSession) -> HTMLResponse:
    now = service.utcnow()
    rows = service.crossing_rows(session, now)
    for r in rows:
        r["spark_svg"] = figures.sparkline_svg(r["spark"], limit=r["limit_mm"])
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    queue = service.queue_counts(session)
    backlog = queue.get("queued", 0) + queue.get("running", 0)
    return _page(
        request, "overview.html", rows=rows, counts=counts, queue=queue, backlog=backlog, now=now
    )


@router.get("/crossings/{code}", response_class=HTMLResponse)
def crossing_page(
    request: Request,
    code: str,
    session: ReadSession,
    types: TypesQ = None,
    start: DateQ = None,
    end: DateQ = None,
    vmin: SpeedQ = None,
    vmax: SpeedQ = None,
    window: Annotated[int, Query(ge=1, le=1000)] = 25,
) -> HTMLResponse:
    c = _crossing(session, code)
    vmin, vmax = _speed(vmin), _speed(vmax)
    period = service.default_period(session, c.id, parse_time(start), parse_time(end, end=True))
    row = service.crossing_rows(session, only=c)[0]
    summary = service.summary_table(session, [c.id]).to_dict("records")
    alerts = q.list_alerts(session, crossing_id=c.id, limit=50)
    passages = q.recent_passages(session, c.id, 50).to_dict("records")
    known_types = sorted(
        t for t in session.scalars(select(PassageResult.train_type).distinct()) if t
    )
    filt: dict[str, Any] = {
        "start": period.start.date().isoformat(),
        "end": (period.end - dt.timedelta(seconds=1)).date().isoformat(),
    }
    if types:
        filt["types"] = types
    qs_trend = urlencode({**filt, "window": window}, doseq=True)
    speed = {k: v for k, v in (("vmin", vmin), ("vmax", vmax)) if v is not None}
    qs_band = urlencode({**filt, **speed}, doseq=True)
    back = f"/crossings/{c.code}" + (f"?{request.url.query}" if request.url.query else "")
    page = _page(
        request,
        "crossing.html",
        c=c,
        row=row,
        period=period,
        summary=summary[0] if summary else None,
        alerts=alerts,
        passages=passages,
        types=types or [],
        known_types=known_types,
        start=(period.start.date().isoformat()),
        end=((period.end - dt.timedelta(seconds=1)).date().isoformat()),
        vmin=vmin,
        vmax=vmax,
        window=window,
        qs_trend=qs_trend,
        qs_band=qs_band,
        back_url=back,
        **reference_forms.crossing_context(request, session, c),
    )
    return reference_forms.clear_flash(request, page)


@router.get("/passages/{passage_id}", response_class=HTMLResponse)
def passage_page(request: Request, passage_id: int, session: ReadSession) -> HTMLResponse:
    p = session.get(Passage, passage_id)
    if p is None:
        raise HTTPException(404, f"no passage {passage_id}")
    c = session.get(Crossing, p.crossing_id)
    r = session.scalar(
        select(PassageResult).where(
            PassageResult.passage_id == p.id, PassageResult.is_current.is_(True)
        )
    )
    page = _page(
        request,
        "passage.html",
        p=p,
        c=c,
        r=r,
        **reference_forms.passage_context(request, session, p, r),
    )
    return reference_forms.clear_flash(request, page)


@router.get("/upload", response_class=HTMLResponse)
def upload_page(request: Request, session: ReadSession) -> HTMLResponse:
    return _page(request, "upload.html", crossings=q.list_crossings(session))


@router.get("/alerts", response_class=HTMLResponse)
def alerts_page(
    request: Request,
    session: ReadSession,
    state: Annotated[str, Query(pattern="^(active|all|resolved)$")] = "active",
) -> HTMLResponse:
    states = {"active": ["open", "acknowledged"], "resolved": ["resolved"], "all": None}[state]
    alerts = q.list_alerts(session, states=states, limit=500)
    events: dict[int, list[Any]] = {}
    for e in q.alert_events(session, [a.id for a, _ in alerts]):
        events.setdefault(e.alert_id, []).append(e)
    return _page(request, "alerts.html", alerts=alerts, events=events, state=state)


def _alert_action(
    action: str, alert_id: int, session: Session, who: Principal, comment: str, back: str
) -> RedirectResponse:
    # Who acted is the signed-in user (engineer or admin), never a free-text field.
    try:
        q.change_alert(session, alert_id, action, who.name[:128], comment.strip() or None)
        users_repo.audit(
            session,
            who.actor,
            f"alert.{action}",
            target=f"alert:{alert_id}",
            comment=comment.strip() or None,
        )
        session.commit()
    except LookupError:
        raise HTTPException(404, f"no alert {alert_id}") from None
    except LifecycleError as exc:
        session.rollback()
        raise HTTPException(409, str(exc)) from None
    target = back if back.startswith("/") and not back.startswith("//") else "/alerts"
    return RedirectResponse(target, status_code=303)


@router.post("/alerts/{alert_id}/acknowledge")
def acknowledge_alert(
    alert_id: int,
    session: WriteSession,
    who: EngineerDep,
    comment: Annotated[str, Form(max_length=2000)] = "",
    back: Annotated[str, Form(max_length=500)] = "/alerts",
) -> RedirectResponse:
    return _alert_action("acknowledge", alert_id, session, who, comment, back)


@router.post("/alerts/{alert_id}/resolve")
def resolve_alert(
    alert_id: int,
    session: WriteSession,
    who: EngineerDep,
    comment: Annotated[str, Form(max_length=2000)] = "",
    back: Annotated[str, Form(max_length=500)] = "/alerts",
) -> RedirectResponse:
    return _alert_action("resolve", alert_id, session, who, comment, back)


# ------------------------------------------------------------------------------ data (JSON)


@data_router.get("/crossings/{code}/trend")
def trend_data(
    code: str,
    session: ReadSession,
    indicator: Annotated[str, Query(pattern="^(max_disp_mm|band_rms_mm|peak_acc_g)$")] = (
        "max_disp_mm"
    ),
    types: TypesQ = None,
    start: DateQ = None,
    end: DateQ = None,
    window: Annotated[int, Query(ge=1, le=1000)] = 25,
) -> Response:
    """Plotly figure JSON of one indicator's trend (points, moving average, lines)."""
    c = _crossing(session, code)
    period = service.default_period(session, c.id, parse_time(start), parse_time(end, end=True))
    return _json(
        service.trend_figure(session, c, indicator, period, train_types=types, window=window)
    )


@data_router.get("/crossings/{code}/band")
def band_data(
    code: str,
    session: ReadSession,
    types: TypesQ = None,
    start: DateQ = None,
    end: DateQ = None,
    vmin: SpeedQ = None,
    vmax: SpeedQ = None,
) -> Response:
    """Plotly figures ``band``, ``spectrum``, ``bandpassed`` as one JSON object."""
    c = _crossing(session, code)
    period = service.default_period(session, c.id, parse_time(start), parse_time(end, end=True))
    lo, hi = _speed(vmin), _speed(vmax)
    speed = (lo, hi) if lo is not None or hi is not None else None
    figs = service.band_figures(session, c, period, train_types=types, speed_range_mps=speed)
    body = "{" + ",".join(f'"{k}":{figures.to_json(f)}' for k, f in figs.items()) + "}"
    return Response(body, media_type="application/json", headers={"Cache-Control": "no-store"})


@data_router.get("/crossings/{code}/summary")
def summary_data(code: str, session: ReadSession) -> dict[str, Any]:
    """Table-1 summary of one crossing (recorded, passing screening, identified by type)."""
    c = _crossing(session, code)
    rec = service.summary_table(session, [c.id]).to_dict("records")[0]
    return {
        k: (
            None
            if isinstance(v, float) and not math.isfinite(v)
            else (v.item() if isinstance(v, np.generic) else v)
        )
        for k, v in rec.items()
    }


@data_router.get("/passages/{passage_id}/figure")
def passage_figure_data(request: Request, passage_id: int, session: ReadSession) -> Response:
    """The passage figure (recomputed from the raw file, stored speed reused)."""
    from app.web.passage_figure import build_passage_figure, passage_title
    from app.web.passage_view import passage_analysis

    p = session.get(Passage, passage_id)
    stored = p and session.scalar(
        select(PassageResult).where(
            PassageResult.passage_id == p.id, PassageResult.is_current.is_(True)
        )
    )
    result, acc_g = passage_analysis(request, session, passage_id)
    title = None
    if stored is not None and stored.status == "ok":
        # The recomputation reuses the stored speed ("given" to the pipeline): say where the
        # speed really came from, as stored.
        title = passage_title(
            stored, len(result.axles), len(result.bogies), lead=f"Passage {passage_id}"
        )
    return _json(build_passage_figure(result, acc_g, title=title))


router.include_router(data_router)
router.include_router(exports.router)
router.include_router(reference_forms.router)  # label / remove references, reprocess
