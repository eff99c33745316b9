"""Trend smoothing against hand-computed cases."""

import numpy as np
import pandas as pd
import pytest

from app.monitoring.trends import daily_moving_average, daily_stats, moving_average, trend_frame


def test_moving_average_window_3_by_hand():
    # [1, 2, 3, 4, 5] trailing window 3: 1, (1+2)/2, (1+2+3)/3, (2+3+4)/3, (3+4+5)/3
    out = moving_average(np.array([1.0, 2, 3, 4, 5]), 3)
    np.testing.assert_allclose(out, [1.0, 1.5, 2.0, 3.0, 4.0])


def test_moving_average_skips_nan_without_counting_it():
    out = moving_average(np.array([2.0, np.nan, 4.0, 6.0]), 2)
    # valid values 2, 4, 6 -> 2, 3, 5; the NaN position stays NaN
    assert np.isnan(out[1])
    np.testing.assert_allclose(out[[0, 2, 3]], [2.0, 3.0, 5.0])


def test_moving_average_25_equals_mean_of_last_25():
    rng = np.random.default_rng(1)
    x = rng.normal(1.5, 0.2, 100)
    out = moving_average(x, 25)
    assert out[-1] == pytest.approx(x[-25:].mean())
    assert out[24] == pytest.approx(x[:25].mean())
    assert out[10] == pytest.approx(x[:11].mean())


def test_trend_frame_sorts_by_time_and_drops_invalid():
    t = pd.to_datetime(["2024-01-03", "2024-01-01", "2024-01-02", "2024-01-04"], utc=True)
    df = trend_frame(t, np.array([3.0, 1.0, np.nan, 5.0]), window=2)
    assert list(df["value"]) == [1.0, 3.0, 5.0]
    np.testing.assert_allclose(df["moving_avg"], [1.0, 2.0, 4.0])


def test_daily_stats_and_daily_moving_average_by_hand():
    t = pd.to_datetime(
        ["2024-01-01T01:00Z", "2024-01-01T23:00Z", "2024-01-02T12:00Z", "2024-01-04T00:30Z"]
    )
    v = np.array([1.0, 3.0, 5.0, 7.0])
    d = daily_stats(t, v)
    assert list(d["count"]) == [2, 1, 1]
    assert list(d["median"]) == [2.0, 5.0, 7.0]
    m = daily_moving_average(t, v, days=2)
    # Jan 1: (1+3)/2 = 2; Jan 2: (1+3+5)/3 = 3; Jan 4 (window Jan 3-4): 7
    np.testing.assert_allclose(m["moving_avg"], [2.0, 3.0, 7.0])
    assert list(m["count"]) == [2, 3, 1]
    assert str(m.index.tz) == "UTC"


def test_empty_inputs():
    assert moving_average(np.array([np.nan]), 3).shape == (1,)
    assert daily_stats(pd.to_datetime([], utc=True), np.array([])).empty
    assert daily_moving_average(pd.to_datetime([], utc=True), np.array([])).empty
