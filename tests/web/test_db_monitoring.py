"""Monitoring queries and alert persistence on SQLite and PostgreSQL."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from sqlalchemy import select

from app.db import monitoring as q
from app.db.alerts_hook import on_result_stored
from app.db.models import Crossing
from app.db.monitoring_models import Alert, AlertEvent
from app.monitoring.alerts import LifecycleError
from app.monitoring.summary import table1_summary
from tests.web.helpers import T0, add_results


def test_trend_signatures_and_summary(session_factory):
    add_results(
        session_factory,
        "HOR-21A",
        40,
        disp_fn=lambda i: 1.0 + 0.01 * i,
        statuses=["ok"] * 9 + ["clipped: 50 g"],
    )
    add_results(session_factory, "STE-32B", 5)
    with session_factory() as s:
        c = q.get_crossing(s, "HOR-21A")
        rows = q.trend_rows(s, c.id, T0, T0 + dt.timedelta(days=10))
        assert len(rows) == 36  # 4 of 40 rejected
        assert rows["recorded_at"].is_monotonic_increasing
        assert str(rows["recorded_at"].dt.tz) == "UTC"
        x2 = q.trend_rows(s, c.id, T0, T0 + dt.timedelta(days=10), train_types=["X2"])
        assert set(x2["train_type"]) == {"X2"} and 0 < len(x2) < 36
        meta, sig = q.signature_rows(
            s, c.id, T0, T0 + dt.timedelta(days=10), speed_range_mps=(35, 45)
        )
        assert sig.shape[0] == len(meta) > 0 and sig.shape[1] == 161
        assert (meta["speed_mps"].between(35, 45)).all()
        np.testing.assert_allclose(
            sig.max(axis=1), 1.0 + 0.01 * (meta["passage_id"] - 1), rtol=1e-5
        )
        summary = table1_summary(q.summary_counts(s)).set_index("crossing")
        assert summary.loc["HOR-21A", "recorded"] == 40
        assert summary.loc["HOR-21A", "rejected_clipped"] == 4
        assert summary.loc["STE-32B", "accepted"] == 5
        act = q.activity(s, T0 + dt.timedelta(hours=40)).set_index("crossing_id")
        assert act.loc[c.id, "total"] == 40 and act.loc[c.id, "passages_24h"] == 24  # hours 16..39
        ind = q.indicator_rows(s, [c.id], T0, T0 + dt.timedelta(days=10))
        assert len(ind) == 40 and ind["max_disp_mm"].isna().sum() == 4


def test_hook_opens_escalates_and_auto_resolves(session_factory):
    # rises from 2.0 to 3.76 mm over 45 passages (median of the last 25 reaches 3.28 mm),
    # then drops to 1 mm for 30 passages
    def disp(i):
        return 2.0 + 0.04 * i if i < 45 else 1.0

    add_results(session_factory, "HOR-22A", 75, disp_fn=disp, hook=on_result_stored)
    with session_factory() as s:
        alerts = list(s.scalars(select(Alert).order_by(Alert.id)))
        disp_alerts = [a for a in alerts if a.kind == "displacement"]
        assert len(disp_alerts) == 1  # one episode: no flapping
        a = disp_alerts[0]
        assert a.state == "resolved" and a.resolved_by == "system"
        events = [e.event for e in q.alert_events(s, [a.id])]
        assert events == ["opened", "relevel", "auto_resolved"]
        states = {r.kind: r.level for r in q.rule_states(s)}
        assert states["displacement"] == "ok"


def test_projection_in_message_and_lifecycle(session_factory):
    add_results(
        session_factory,
        "STE-21A",
        24 * 30,
        disp_fn=lambda i: 2.3 + 0.0008 * i,
        every=dt.timedelta(hours=1),
    )
    with session_factory() as s, s.begin():
        on_result_stored(s, 24 * 30)
    with session_factory() as s, s.begin():
        ((a, code),) = q.list_alerts(s, states=["open"])
        assert code == "STE-21A" and a.level == "warning"
        assert a.details["projected_date"] is not None
        assert "limit projected" in a.message
        q.change_alert(s, a.id, "acknowledge", "anna", "inspect next week")
    with session_factory() as s, s.begin():
        a = s.get(Alert, a.id)
        assert a.state == "acknowledged" and a.acknowledged_by == "anna"
        with pytest.raises(LifecycleError):
            q.change_alert(s, a.id, "acknowledge", "bob", None)
        q.change_alert(s, a.id, "resolve", "bob", "tamped")
    with session_factory() as s:
        ev = list(s.scalars(select(AlertEvent).where(AlertEvent.alert_id == a.id)))
        assert [(e.event, e.actor) for e in ev] == [
            ("opened", "system"),
            ("acknowledged", "anna"),
            ("resolved", "bob"),
        ]


def test_silent_sensor_on_network_clock(session_factory):
    add_results(session_factory, "HOR-21B", 3)
    add_results(session_factory, "HOR-22B", 60, hook=on_result_stored)  # 59 h later
    with session_factory() as s:
        cid = s.scalar(select(Crossing.id).where(Crossing.code == "HOR-21B"))
        ((a, _),) = q.list_alerts(s, crossing_id=cid)
        assert a.kind == "silent" and a.state == "open"


def test_band_baseline_is_the_first_30_days(session_factory):
    # two passages a day: 0.03 mm for 30 days, then the geometry degrades to 0.06 mm.
    # The baseline must come from the first 30 days only (ratio 2 -> alarm); the first 200
    # passages would span the whole period and dilute the rise (ratio 1.33 -> ok).
    add_results(
        session_factory,
        "STE-21A",
        120,
        band_fn=lambda i: 0.03 if i < 60 else 0.06,
        every=dt.timedelta(hours=12),
    )
    with session_factory() as s, s.begin():
        on_result_stored(s, 120)
    with session_factory() as s:
        st = {r.kind: r for r in q.rule_states(s)}["band_rms"]
        assert st.baseline == pytest.approx(0.03)
        assert st.level == "alarm" and st.value == pytest.approx(2.0)
        assert st.details["baseline_fixed"] is True
