"""When will the crossing reach its displacement limit? Theil-Sen on daily medians.

Daily medians first (one noisy passage or a burst of heavy freight on one day cannot pull the
line), then the Theil-Sen estimator (median of pairwise slopes, ``scipy.stats.theilslopes``),
which tolerates up to ~29 % outlying days. Its confidence interval on the slope gives the
uncertainty of the projected date: the steepest plausible slope gives the earliest date, the
flattest the latest (no latest date when the flattest plausible slope is not rising).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from app.monitoring.trends import daily_stats

DAY_S = 86400.0


@dataclass(frozen=True)
class LimitProjection:
    """Robust linear trend of the daily medians and the date it reaches the limit.

    Slopes in mm/day; ``level_now_mm`` is the fitted line at ``now``. Dates are UTC
    timestamps or None: ``date`` None means the trend is not rising (or the date lies beyond
    the horizon); ``date_latest`` None means "not bounded" (flattest plausible slope <= 0).
    """

    slope_mm_per_day: float
    slope_low_mm_per_day: float
    slope_high_mm_per_day: float
    level_now_mm: float
    limit_mm: float
    date: pd.Timestamp | None
    date_earliest: pd.Timestamp | None
    date_latest: pd.Timestamp | None
    n_days: int
    confidence: float
    now: pd.Timestamp

    @property
    def slope_mm_per_month(self) -> float:
        """Slope per average month (30.44 days), mm."""
        return self.slope_mm_per_day * 30.436875

    @property
    def days_to_limit(self) -> float | None:
        """Days from ``now`` to ``date`` (negative when already crossed), or None."""
        if self.date is None:
            return None
        return float(self.date.timestamp() - self.now.timestamp()) / DAY_S


def _crossing(
    slope: float, x0: float, y0: float, limit: float, now_x: float, horizon_days: float
) -> float | None:
    """x where the line through (x0, y0) with ``slope`` reaches ``limit``; None if never."""
    if not np.isfinite(slope) or slope <= 0:
        return None
    x = x0 + (limit - y0) / slope
    if x - now_x > horizon_days:
        return None
    return x


def project_limit(
    recorded_at: pd.Series | np.ndarray,
    values_mm: np.ndarray,
    limit_mm: float,
    *,
    now: pd.Timestamp | None = None,
    window_days: float = 60.0,
    min_days: int = 7,
    confidence: float = 0.90,
    horizon_days: float = 3650.0,
    daily: pd.DataFrame | None = None,
) -> LimitProjection | None:
    """Project the date at which the robust trend of ``values_mm`` reaches ``limit_mm``.

    Parameters
    ----------
    recorded_at : timestamps (UTC) of the passages
    values_mm : ndarray
        Per-passage indicator (``max_disp_mm``), mm; non-finite values are ignored.
    limit_mm : float
    now : Timestamp, optional
        Reference time; default the last passage time.
    window_days : float
        Only days within this many days before ``now`` are fitted (recent behaviour matters).
    min_days : int
        Fewer days with data than this gives None (no projection on too little evidence).
    confidence : float
        Two-sided confidence of the slope interval.
    horizon_days : float
        Dates further than this beyond ``now`` are reported as None (not a useful forecast).
    daily : DataFrame, optional
        :func:`app.monitoring.trends.daily_stats` of the same values, if already computed.

    Returns
    -------
    LimitProjection or None
        If the fitted level at ``now`` is already above the limit, ``date`` is the (past)
        date the line crossed it.
    """
    d = daily if daily is not None else daily_stats(recorded_at, values_mm)
    if d.empty:
        return None
    now_ts = pd.Timestamp(now) if now is not None else pd.Timestamp(d.index.max())
    if now_ts.tzinfo is None:
        now_ts = now_ts.tz_localize("UTC")
    # Day medians are placed at noon: the median of a day's passages is a mid-day value.
    x_s = (d.index + pd.Timedelta(hours=12)).map(pd.Timestamp.timestamp).to_numpy(float)
    now_x = now_ts.timestamp() / DAY_S
    x = x_s / DAY_S
    keep = x >= now_x - window_days
    x, y = x[keep], d["median"].to_numpy(float)[keep]
    if x.size < max(min_days, 2):
        return None
    slope, intercept, lo, hi = stats.theilslopes(y, x, alpha=confidence)
    x0, y0 = float(np.median(x)), float(np.median(y))
    level_now = intercept + slope * now_x

    def to_ts(v: float | None) -> pd.Timestamp | None:
        return None if v is None else pd.Timestamp(v * DAY_S, unit="s", tz="UTC").round("s")

    at = _crossing(slope, 0.0, intercept, limit_mm, now_x, horizon_days)
    earliest = _crossing(hi, x0, y0, limit_mm, now_x, horizon_days)
    latest = _crossing(lo, x0, y0, limit_mm, now_x, horizon_days)
    proj = LimitProjection(
        slope_mm_per_day=float(slope),
        slope_low_mm_per_day=float(lo),
        slope_high_mm_per_day=float(hi),
        level_now_mm=float(level_now),
        limit_mm=float(limit_mm),
        date=to_ts(at),
        date_earliest=to_ts(earliest),
        date_latest=to_ts(latest),
        n_days=int(x.size),
        confidence=confidence,
        now=now_ts,
    )
    return proj
