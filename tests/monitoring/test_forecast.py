"""Theil-Sen projection of the date the limit is reached."""

import numpy as np
import pandas as pd
import pytest

from app.monitoring.forecast import project_limit

T0 = pd.Timestamp("2024-01-01T00:00Z")


def _passages(days, per_day, level_fn, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t, v = [], []
    for d in range(days):
        for k in range(per_day):
            t.append(T0 + pd.Timedelta(days=d, hours=6 + 12 * k / max(per_day, 1)))
            v.append(level_fn(d) + rng.normal(0, noise))
    return pd.DatetimeIndex(t), np.array(v)


def test_exact_line_reaches_limit_on_hand_computed_day():
    # daily median 1.0 + 0.01 mm/day (one passage at noon): 3 mm after 200 days
    t = pd.DatetimeIndex([T0 + pd.Timedelta(days=d, hours=12) for d in range(60)])
    v = 1.0 + 0.01 * np.arange(60)
    p = project_limit(t, v, 3.0, now=t[-1])
    assert p.slope_mm_per_day == pytest.approx(0.01)
    assert p.date == T0 + pd.Timedelta(days=200, hours=12)
    assert p.days_to_limit == pytest.approx(200 - 59)
    assert p.level_now_mm == pytest.approx(1.59)
    assert p.slope_mm_per_month == pytest.approx(0.01 * 30.436875)


def test_outlier_days_do_not_move_the_projection():
    t, v = _passages(60, 10, lambda d: 1.0 + 0.01 * d, noise=0.05)
    v2 = v.copy()
    v2[:30] = 9.0  # three whole days of garbage at the start
    p1 = project_limit(t, v, 3.0)
    p2 = project_limit(t, v2, 3.0)
    assert abs(p2.slope_mm_per_day - p1.slope_mm_per_day) < 0.002
    assert abs((p2.date - p1.date).days) < 20


def test_uncertainty_brackets_the_date():
    t, v = _passages(60, 20, lambda d: 1.5 + 0.015 * d, noise=0.3, seed=3)
    p = project_limit(t, v, 3.0)
    assert p.date_earliest <= p.date <= p.date_latest
    assert p.slope_low_mm_per_day < 0.015 < p.slope_high_mm_per_day


def test_flat_or_falling_trend_has_no_date_and_short_history_none():
    t, v = _passages(30, 5, lambda d: 1.0 - 0.001 * d)
    p = project_limit(t, v, 3.0)
    assert p.date is None and p.slope_mm_per_day < 0
    t, v = _passages(5, 5, lambda d: 1.0 + d)
    assert project_limit(t, v, 3.0, min_days=7) is None


def test_window_limits_fit_to_recent_days():
    # flat for 100 days then rising 0.02 mm/day for 40 days
    t, v = _passages(140, 4, lambda d: 1.0 if d < 100 else 1.0 + 0.02 * (d - 100))
    p = project_limit(t, v, 3.0, window_days=35)
    assert p.slope_mm_per_day == pytest.approx(0.02, rel=0.05)
