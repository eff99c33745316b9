"""Train speed from the recording alone: axle-pair timing of bogies against plausible wheelbases.

The two wheels of one bogie hit the crossing transition one wheelbase apart. The wheelbase of
passenger and most freight bogies is 2.5-3.0 m, and within-bogie intervals are the shortest
recurring intervals between impacts, so ``speed = w0 / dt_pair`` with w0 = 2.75 m. The wheelbase
itself is the dominant uncertainty: +-0.25 m, i.e. +-9 % of the speed (half-range), whatever the
timing precision. Trains whose bogies fall outside 2.5-3.0 m (Y25 freight bogies, 1.8 m) are
estimated wrongly by construction; train identification against references (paper section 5)
should take over when it succeeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.processing.impacts import find_wheel_impacts

WHEELBASE_RANGE_M = (2.5, 3.0)
FALLBACK_SPEED_MPS = 40.0


@dataclass(frozen=True)
class SpeedEstimate:
    """Estimated train speed.

    Attributes
    ----------
    speed_mps : float
        Speed, m/s.
    uncertainty_mps : float
        Half-width of the plausible range, m/s (wheelbase range plus timing spread).
    method : str
        "axle_pair_wheelbase" or "fallback_default" (no usable axle pairs).
    n_pairs : int
        Number of within-bogie intervals used.
    """

    speed_mps: float
    uncertainty_mps: float
    method: str
    n_pairs: int = 0


def speed_from_impacts(
    impact_times_s: np.ndarray,
    *,
    wheelbase_range_m: tuple[float, float] = WHEELBASE_RANGE_M,
    cluster_tolerance: float = 0.08,
    max_speed_mps: float | None = None,
) -> SpeedEstimate:
    """Speed from impact times.

    Parameters
    ----------
    impact_times_s : ndarray
        Wheel impact times, s, increasing.
    wheelbase_range_m : (float, float)
        Plausible bogie wheelbase range, m.
    cluster_tolerance : float
        Intervals within this relative distance of the shortest robust interval form the
        within-bogie cluster.
    max_speed_mps : float or None
        Fastest plausible train, m/s. Intervals shorter than the shortest wheelbase at that
        speed cannot be within-bogie intervals (they are secondary bursts of one wheel: wing
        rail and nose, a voided sleeper closing its gap): only the first burst of such a
        group is kept. None keeps all.

    Returns
    -------
    SpeedEstimate
    """
    t = np.sort(np.asarray(impact_times_s, dtype=np.float64))
    lo_w, hi_w = wheelbase_range_m
    if max_speed_mps is not None:
        t = _first_burst_per_wheel(t, lo_w / max_speed_mps)
    dt = np.diff(t)
    dt = dt[dt > 0]
    if dt.size == 0:
        return SpeedEstimate(FALLBACK_SPEED_MPS, FALLBACK_SPEED_MPS / 2, "fallback_default", 0)
    w0 = 0.5 * (lo_w + hi_w)
    # The shortest recurring interval: the lowest 10 % (at least one), then every interval
    # within the tolerance of it. A single spurious short interval cannot dominate a median.
    k = max(1, int(np.ceil(0.1 * dt.size))) if dt.size >= 4 else 1
    ref = float(np.sort(dt)[k - 1])
    pairs = dt[(dt >= ref * (1 - cluster_tolerance)) & (dt <= ref * (1 + cluster_tolerance))]
    if pairs.size == 0:
        pairs = np.array([ref])
    dt_pair = float(np.median(pairs))
    speed = w0 / dt_pair
    spread = float(np.std(pairs) / dt_pair) if pairs.size > 1 else 0.0
    unc = speed * float(np.hypot((hi_w - lo_w) / 2.0 / w0, spread))
    return SpeedEstimate(speed, unc, "axle_pair_wheelbase", int(pairs.size))


def _first_burst_per_wheel(t_s: np.ndarray, min_interval_s: float) -> np.ndarray:
    """The first of every group of impacts closer together than ``min_interval_s`` (s)."""
    kept: list[float] = []
    for tk in t_s:
        if not kept or tk - kept[-1] >= min_interval_s:
            kept.append(float(tk))
    return np.asarray(kept)


def estimate_speed(
    acc_g: np.ndarray, fs_hz: float, *, impact_times_s: np.ndarray | None = None
) -> SpeedEstimate:
    """Estimate the train speed from the sleeper acceleration alone.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Sleeper acceleration, g (after the wake-up transient cut).
    fs_hz : float
        Sampling rate, Hz.
    impact_times_s : ndarray or None
        ``find_wheel_impacts(acc_g, fs_hz)`` if the caller already has it (s); found here
        otherwise. The pipeline passes its own so the impacts are searched once per passage.

    Returns
    -------
    SpeedEstimate
        Speed from the within-bogie impact interval and a 2.75 +- 0.25 m wheelbase; the
        uncertainty is the half-range implied by that wheelbase range (about 9 %).
    """
    if impact_times_s is None:
        impact_times_s = find_wheel_impacts(acc_g, fs_hz)
    return speed_from_impacts(impact_times_s)
