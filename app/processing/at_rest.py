"""At-rest masks: where the sleeper is unloaded, so that the displacement is pinned to zero.

Two masks:

- :func:`paper_at_rest_mask`, the literal paper rule (Eq. 1-3): quadratically detrended
  acceleration, squared, moving average over 2 m of travel, "at rest" below 2 % of the maximum.
- :func:`axle_at_rest_mask`, the default: every wheel impact at the transition marks an axle;
  the track is loaded within a basin half-length (metres of travel, converted with the speed)
  around each axle, and at rest elsewhere. This does not mistake the quiet interval between the
  two impacts of one bogie, or the shoulders of the deflection basin, for rest (METHOD.md
  "Pitfalls").
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.ndimage import uniform_filter1d


def quadratic_detrend(x: np.ndarray) -> np.ndarray:
    """Remove the least-squares quadratic trend of a series.

    Parameters
    ----------
    x : ndarray, shape (T,)
        Series (any unit).

    Returns
    -------
    ndarray, shape (T,)
        ``x`` minus its best-fitting quadratic polynomial of the sample index, float64.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    if n < 3:
        return x - x.mean()
    # Normal equations of the 3-term fit, O(n): centred abscissa keeps them well conditioned.
    # Dot products instead of temporaries; the trend is evaluated by Horner's rule. The abscissa
    # and its moments depend on n only: cached for the usual record lengths.
    u, u2, m = _detrend_basis(n) if n <= _DETREND_CACHE_MAX_N else _detrend_basis_compute(n)
    rhs = np.array([x.sum(), x @ u, x @ u2])
    c = np.linalg.solve(m, rhs)
    trend = c[2] * u
    trend += c[1]
    trend *= u
    trend += c[0]
    return np.subtract(x, trend, out=trend)


_DETREND_CACHE_MAX_N = 1 << 18  # 2 x 2 MB per cached length


@lru_cache(maxsize=4)
def _detrend_basis(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    basis = _detrend_basis_compute(n)
    for arr in basis:
        arr.flags.writeable = False
    return basis


def _detrend_basis_compute(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Abscissa u on [-1, 1], u^2 and the normal matrix of the quadratic fit for n samples."""
    u = np.linspace(-1.0, 1.0, n)
    u2 = u * u
    s1, s2 = float(u.sum()), float(u2.sum())
    s3, s4 = float(u2 @ u), float(u2 @ u2)
    m = np.array([[n, s1, s2], [s1, s2, s3], [s2, s3, s4]])
    return u, u2, m


def paper_at_rest_mask(
    acc_g: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    *,
    window_m: float = 2.0,
    threshold: float = 0.02,
) -> np.ndarray:
    """Literal at-rest rule of the paper (Eq. 1-3).

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Sleeper acceleration, g, positive down.
    fs_hz : float
        Sampling rate, Hz.
    speed_mps : float
        Train speed, m/s (sets the moving-average length M = window_m / speed).
    window_m : float
        Moving-average length in metres of travel (paper: 2 m).
    threshold : float
        Fraction of the envelope maximum below which a sample is at rest (paper: 0.02).

    Returns
    -------
    ndarray of bool, shape (T,)
        True where the envelope is below ``threshold`` times its maximum.
    """
    a = quadratic_detrend(acc_g)
    m = max(1, round(window_m / speed_mps * fs_hz))
    env = uniform_filter1d(a * a, size=m, mode="constant")
    peak = float(env.max()) if env.size else 0.0
    if peak <= 0.0:
        return np.ones(a.size, dtype=bool)
    return env < threshold * peak


def axle_at_rest_mask(
    n_samples: int,
    fs_hz: float,
    speed_mps: float,
    axle_times_s: np.ndarray,
    *,
    basin_half_length_m: float = 4.0,
) -> np.ndarray:
    """At-rest mask from axle times: loaded within a basin half-length of any axle.

    Parameters
    ----------
    n_samples : int
        Length of the recording, samples.
    fs_hz : float
        Sampling rate, Hz.
    speed_mps : float
        Train speed, m/s.
    axle_times_s : ndarray
        Times of the axles (wheel impacts at the transition), s from the first sample.
    basin_half_length_m : float
        Distance from an axle beyond which its deflection basin is negligible, m. A beam on an
        elastic foundation has its first zero at 3*pi/4 characteristic lengths (about 2-3 m on
        ballasted track) and an uplift lobe that has decayed to ~1 % of the peak at ~5 lengths;
        4 m is the compromise between pinning shoulders and leaving long unpinned gaps.

    Returns
    -------
    ndarray of bool, shape (n_samples,)
        True where no axle is within ``basin_half_length_m``.
    """
    rest = np.ones(n_samples, dtype=bool)
    half = basin_half_length_m / speed_mps * fs_hz
    for t in np.asarray(axle_times_s, dtype=np.float64):
        c = t * fs_hz
        lo = max(0, int(np.floor(c - half)))
        hi = min(n_samples, int(np.ceil(c + half)) + 1)
        if hi > lo:
            rest[lo:hi] = False
    return rest


def segments(mask: np.ndarray) -> np.ndarray:
    """Runs of True in a boolean mask.

    Parameters
    ----------
    mask : ndarray of bool, shape (T,)

    Returns
    -------
    ndarray of int, shape (K, 2)
        Start (inclusive) and stop (exclusive) index of each run of True.
    """
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    return np.stack([starts, stops], axis=1) if starts.size else np.zeros((0, 2), dtype=int)
