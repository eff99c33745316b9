"""Trend series of per-passage indicators (paper Fig. 4): one point per passage plus smoothing.

All functions are pure: they take arrays or a DataFrame and return new ones. Timestamps are
timezone-aware UTC ``pandas.Timestamp`` values; values are in the unit of the indicator
(``max_disp_mm`` in mm, ``band_rms_mm`` in mm, ``peak_acc_g`` in g).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

DEFAULT_WINDOW_PASSAGES = 25  # the paper's Fig. 4 moving average
DEFAULT_WINDOW_DAYS = 7


def as_utc(recorded_at: pd.Series | np.ndarray) -> pd.Series:
    """Timestamps as a tz-aware UTC Series (cheap when they already are)."""
    if isinstance(recorded_at, pd.Series) and isinstance(recorded_at.dtype, pd.DatetimeTZDtype):
        t = recorded_at if str(recorded_at.dt.tz) == "UTC" else recorded_at.dt.tz_convert("UTC")
        return t.reset_index(drop=True)
    return pd.Series(pd.to_datetime(recorded_at, utc=True, cache=False)).reset_index(drop=True)


def moving_average(values: np.ndarray, window: int = DEFAULT_WINDOW_PASSAGES) -> np.ndarray:
    """Trailing moving average over the last ``window`` valid values.

    Trailing (causal) rather than centred so that the last point of the curve is what an
    engineer could have known at that time and the dashboard never "predicts" with future data.
    Non-finite values (rejected passages) are skipped: they neither count towards the window
    nor produce a point of their own (their output is NaN).

    Parameters
    ----------
    values : ndarray, shape (n,)
        Indicator values in passage order (oldest first).
    window : int
        Number of valid passages averaged. The first ``window - 1`` points average what exists.

    Returns
    -------
    ndarray, shape (n,)
        Moving average; NaN where the input is not finite.
    """
    if window < 1:
        raise ValueError("window must be >= 1")
    x = np.asarray(values, dtype=float)
    out = np.full(x.shape, np.nan)
    ok = np.isfinite(x)
    v = x[ok]
    if v.size == 0:
        return out
    c = np.concatenate(([0.0], np.cumsum(v)))
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(idx - window, 0)
    out[ok] = (c[idx] - c[lo]) / (idx - lo)
    return out


def trend_frame(
    recorded_at: pd.Series | np.ndarray,
    values: np.ndarray,
    window: int = DEFAULT_WINDOW_PASSAGES,
) -> pd.DataFrame:
    """One row per valid passage, sorted by time, with the passage moving average.

    Returns
    -------
    DataFrame with columns ``recorded_at`` (UTC), ``value``, ``moving_avg``.
    """
    t = as_utc(recorded_at)
    df = pd.DataFrame({"recorded_at": t, "value": np.asarray(values, dtype=float)})
    df = df[np.isfinite(df["value"])].sort_values("recorded_at", kind="stable")
    df = df.reset_index(drop=True)
    df["moving_avg"] = moving_average(df["value"].to_numpy(), window)
    return df


def daily_stats(recorded_at: pd.Series | np.ndarray, values: np.ndarray) -> pd.DataFrame:
    """Per UTC calendar day: median, mean and count of the valid values.

    Returns
    -------
    DataFrame indexed by ``day`` (UTC midnight timestamps) with ``median``, ``mean``, ``count``;
    days without valid values are absent (not zero-filled: no passage is not a zero).
    """
    t = as_utc(recorded_at)
    s = pd.Series(np.asarray(values, dtype=float), index=pd.DatetimeIndex(t))
    s = s[np.isfinite(s.to_numpy())]
    if s.empty:
        return pd.DataFrame(
            {"median": [], "mean": [], "count": []},
            index=pd.DatetimeIndex([], tz="UTC", name="day"),
        )
    g = s.groupby(s.index.floor("D"))
    out = pd.DataFrame({"median": g.median(), "mean": g.mean(), "count": g.count()})
    out.index.name = "day"
    return out


def daily_moving_average(
    recorded_at: pd.Series | np.ndarray,
    values: np.ndarray,
    days: int = DEFAULT_WINDOW_DAYS,
) -> pd.DataFrame:
    """Moving average over calendar days: mean of all valid passages in the trailing window.

    The window for day D covers days D-days+1 .. D (inclusive), weighting every passage
    equally (not every day), so a busy day weighs more than a quiet one, as in the passage
    moving average.

    Returns
    -------
    DataFrame indexed by ``day`` with ``moving_avg`` and ``count`` (passages in the window);
    only days that have at least one passage are returned.
    """
    if days < 1:
        raise ValueError("days must be >= 1")
    d = daily_stats(recorded_at, values)
    if d.empty:
        return pd.DataFrame(
            {"moving_avg": [], "count": []}, index=pd.DatetimeIndex([], tz="UTC", name="day")
        )
    sums = (d["mean"] * d["count"]).rename("sum")
    full = pd.date_range(d.index.min(), d.index.max(), freq="D", tz="UTC")
    sums = sums.reindex(full, fill_value=0.0)
    counts = d["count"].reindex(full, fill_value=0)
    rs = sums.rolling(days, min_periods=1).sum()
    rc = counts.rolling(days, min_periods=1).sum()
    out = pd.DataFrame({"moving_avg": rs / rc, "count": rc.astype(int)})
    out = out.loc[d.index]
    out.index.name = "day"
    return out
