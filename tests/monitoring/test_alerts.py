"""Alert rules, hysteresis and lifecycle against hand-computed cases."""

import numpy as np
import pandas as pd
import pytest

from app.monitoring.alerts import (
    ActiveAlert,
    AlertConfig,
    LifecycleError,
    RuleResult,
    band_baseline,
    band_rms_rule,
    crossing_status,
    displacement_rule,
    level_with_hysteresis,
    reconcile,
    robust_statistic,
    silent_rule,
    silent_threshold_h,
    transition,
)
from app.monitoring.forecast import project_limit

CFG = AlertConfig()  # 3 mm, warning 2.4 mm, hysteresis 5 %: leave warning < 2.28, alarm < 2.85


def test_one_noisy_passage_does_not_raise():
    vals = [1.0] * 24 + [10.0]
    stat, n = robust_statistic(vals, 25)
    assert (stat, n) == (1.0, 25)
    assert displacement_rule(vals, "ok", CFG).level == "ok"


def test_robust_statistic_uses_last_25_valid_only():
    vals = [5.0] * 10 + [1.0, np.nan] * 25
    assert robust_statistic(vals, 25) == (1.0, 25)


def test_hysteresis_sequence_by_hand():
    seq = [2.3, 2.4, 2.3, 2.27, 3.0, 2.9, 2.84, 2.0]
    expected = ["ok", "warning", "warning", "ok", "alarm", "alarm", "warning", "ok"]
    level, got = "ok", []
    for v in seq:
        level = level_with_hysteresis(v, level, 2.4, 3.0, 0.05)
        got.append(level)
    assert got == expected


def test_hovering_at_threshold_does_not_flap():
    rng = np.random.default_rng(0)
    values = 2.4 + rng.uniform(-0.05, 0.05, 200)  # jitters around the warning threshold
    level, changes = "ok", 0
    for v in values:
        new = level_with_hysteresis(v, level, 2.4, 3.0, 0.05)
        changes += new != level
        level = new
    assert changes == 1  # entered warning once, never left (2.35 > 2.28)


def test_displacement_rule_levels_and_min_passages():
    assert displacement_rule([2.5] * 25, "ok", CFG).level == "warning"
    assert displacement_rule([3.1] * 25, "warning", CFG).level == "alarm"
    few = displacement_rule([3.1] * 5, "ok", CFG)
    assert few.level == "ok" and few.value is None
    custom = AlertConfig(limit_mm=2.0)
    assert displacement_rule([2.1] * 25, "ok", custom).level == "alarm"


def test_displacement_rule_message_carries_projection():
    t = pd.DatetimeIndex(
        [pd.Timestamp("2024-01-01T12:00Z") + pd.Timedelta(days=d) for d in range(60)]
    )
    v = 2.0 + 0.01 * np.arange(60)
    proj = project_limit(t, v, 3.0)
    r = displacement_rule(v, "ok", CFG, projection=proj)
    assert r.level == "warning"
    assert r.details["projected_date"].startswith("2024-04-10")  # day 100 after Jan 1
    assert "limit projected 2024-04-10" in r.message


def test_band_rms_rule_against_own_baseline():
    base = band_baseline([0.03] * 200 + [0.1] * 50, 200)
    assert base == pytest.approx(0.03)
    assert band_rms_rule([0.03] * 25, base, "ok", CFG).level == "ok"
    r = band_rms_rule([0.05] * 25, base, "ok", CFG)  # 1.67x
    assert r.level == "warning" and r.value == pytest.approx(5 / 3)
    assert band_rms_rule([0.07] * 25, base, "warning", CFG).level == "alarm"
    assert band_rms_rule([0.05] * 25, None, "ok", CFG).level == "ok"
    assert np.isnan(band_baseline([0.03] * 3, 200))


def test_silent_sensor():
    now = pd.Timestamp("2024-01-02T12:00Z")
    assert silent_rule(now - pd.Timedelta(hours=25), now, "ok", CFG).level == "warning"
    r = silent_rule(now - pd.Timedelta(hours=23), now, "warning", CFG)
    assert r.level == "ok" and r.value == pytest.approx(23.0)
    assert silent_rule(None, now, "ok", CFG).level == "ok"


def test_lifecycle_transitions():
    assert transition("open", "acknowledge") == "acknowledged"
    assert transition("acknowledged", "resolve") == "resolved"
    assert transition("open", "resolve") == "resolved"
    for state, action in [
        ("acknowledged", "acknowledge"),
        ("resolved", "resolve"),
        ("resolved", "acknowledge"),
    ]:
        with pytest.raises(LifecycleError):
            transition(state, action)


def _r(kind, level):
    return RuleResult(kind, level, 1.0, 1.0, "m")


def test_reconcile_edge_triggered():
    # rising edge without an alert: open
    assert [a.op for a in reconcile([_r("displacement", "warning")], {}, [])] == ["open"]
    active = [ActiveAlert(7, "displacement", "warning")]
    acts = reconcile([_r("displacement", "alarm")], {"displacement": "warning"}, active)
    assert [(a.op, a.alert_id) for a in acts] == [("relevel", 7)]
    acts = reconcile([_r("displacement", "ok")], {"displacement": "warning"}, active)
    assert [a.op for a in acts] == ["auto_resolve"]
    acts = reconcile([_r("displacement", "warning")], {"displacement": "warning"}, active)
    assert [a.op for a in acts] == ["update"]
    # a human resolved it while the level stays warning: no new alert ...
    assert reconcile([_r("displacement", "warning")], {"displacement": "warning"}, []) == []
    # ... until the level rises
    acts = reconcile([_r("displacement", "alarm")], {"displacement": "warning"}, [])
    assert [a.op for a in acts] == ["open"]


def test_crossing_status_priority():
    assert crossing_status({}) == "ok"
    assert crossing_status({"band_rms": "warning"}) == "warning"
    assert crossing_status({"silent": "warning", "band_rms": "warning"}) == "silent"
    assert crossing_status({"silent": "warning", "displacement": "alarm"}) == "alarm"


def test_silent_threshold_adapts_to_traffic():
    t0 = pd.Timestamp("2024-01-01T00:00Z")
    busy = [t0 + pd.Timedelta(minutes=13 * i) for i in range(50)]
    assert silent_threshold_h(busy, 24.0) == 24.0
    sparse = [t0 + pd.Timedelta(hours=12 * i) for i in range(50)]  # two a day
    assert silent_threshold_h(sparse, 24.0) == pytest.approx(9.2 * 12.0)
    assert silent_threshold_h(sparse[:2], 24.0) == 24.0


def test_displacement_rule_message_when_the_trend_line_already_passed_the_limit():
    # Daily medians rising past 3 mm while the last 25 passages (a robust median) stay below:
    # the crossing date lies before "now" and must not read as a projection into the future.
    t = pd.DatetimeIndex(
        [pd.Timestamp("2024-01-01T12:00Z") + pd.Timedelta(days=d) for d in range(60)]
    )
    v = 2.0 + 0.02 * np.arange(60)  # the line reaches 3.0 mm on day 50
    proj = project_limit(t, v, 3.0)
    assert proj is not None and proj.date is not None and proj.date < proj.now
    r = displacement_rule([2.9] * 25, "ok", CFG, projection=proj)
    assert r.level == "warning"
    assert "passed the limit on 2024-02-20" in r.message
    assert "limit projected" not in r.message
