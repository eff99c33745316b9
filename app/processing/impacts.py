"""Wheel impacts at the crossing transition: one burst per wheel, found in the acceleration.

Every wheel crossing the transition excites the sleeper well above the quasi-static band (P1-type
response, hundreds of Hz; P2-type, tens of Hz). The quasi-static basin of an axle has its energy
below ~20 Hz at 60 m/s, so a high-pass at ``highpass_hz`` leaves the impacts and the broadband
noise. Impacts are the peaks of a short-window RMS envelope that stand out of the noise floor.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import signal
from scipy.ndimage import uniform_filter1d


def impact_envelope(
    acc_g: np.ndarray, fs_hz: float, *, highpass_hz: float = 100.0, window_s: float = 0.004
) -> np.ndarray:
    """RMS envelope of the high-passed acceleration.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Acceleration, g.
    fs_hz : float
        Sampling rate, Hz.
    highpass_hz : float
        Cut-off of the zero-phase Butterworth high-pass (2nd order, forwards-backwards), Hz.
    window_s : float
        Length of the moving RMS window, s.

    Returns
    -------
    ndarray, shape (T,)
        Envelope, g.
    """
    a = np.asarray(acc_g, dtype=np.float64)
    wn = min(highpass_hz / (fs_hz / 2.0), 0.9)
    # 2nd order, run forwards and backwards: 4th-order magnitude, zero phase, half the cost.
    hp = signal.sosfiltfilt(_highpass_sos(float(wn)), a - np.mean(a))
    m = max(1, round(window_s * fs_hz))
    np.multiply(hp, hp, out=hp)
    env = uniform_filter1d(hp, size=m, mode="nearest")
    np.maximum(env, 0.0, out=env)
    return np.sqrt(env, out=env)


@lru_cache(maxsize=8)
def _highpass_sos(wn: float) -> np.ndarray:
    """2nd-order Butterworth high-pass sections, cached (scipy's sosfilt wants a writable array;
    it does not modify it). Designing them costs as much as a filter pass over a short record."""
    return signal.butter(2, wn, btype="highpass", output="sos")


def find_wheel_impacts(
    acc_g: np.ndarray,
    fs_hz: float,
    *,
    min_separation_s: float = 0.015,
    snr: float = 4.0,
    rel_height: float = 0.08,
    highpass_hz: float = 100.0,
) -> np.ndarray:
    """Times of the wheel impacts at the crossing transition.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Sleeper acceleration, g, positive down (after any wake-up transient cut).
    fs_hz : float
        Sampling rate, Hz.
    min_separation_s : float
        Two impacts are at least this far apart, s (1.8 m wheelbase at 120 m/s).
    snr : float
        An impact's envelope peak exceeds ``snr`` times the noise floor (median envelope).
    rel_height : float
        ... and ``rel_height`` times the 90th percentile of the candidate peaks (rejects the
        ringing tails of a strong impact).
    highpass_hz : float
        High-pass cut-off separating impacts from the quasi-static response, Hz.

    Returns
    -------
    ndarray
        Impact times, s from the first sample, increasing.
    """
    a = np.asarray(acc_g, dtype=np.float64)
    if a.size < 16:
        return np.zeros(0)
    env = impact_envelope(a, fs_hz, highpass_hz=highpass_hz)
    floor = float(np.median(env))
    dist = max(1, round(min_separation_s * fs_hz))
    peaks, props = signal.find_peaks(env, height=snr * floor, distance=dist)
    if peaks.size == 0:
        return np.zeros(0)
    h = props["peak_heights"]
    ref = float(np.percentile(h, 90))
    # Prominence relative to the neighbourhood rejects secondary ringing peaks of one impact.
    prom = signal.peak_prominences(env, peaks, wlen=4 * dist)[0]
    keep = (h >= rel_height * ref) & (prom >= 0.5 * (h - floor))
    return peaks[keep] / fs_hz
