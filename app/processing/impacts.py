"""Wheel impacts at the crossing transition: one burst per wheel, found in the acceleration.

Every wheel crossing the transition excites the sleeper well above the quasi-static band (P1-type
response, hundreds of Hz; P2-type, tens of Hz). The quasi-static basin of an axle has its energy
below ~20 Hz at 60 m/s, so a high-pass at ``highpass_hz`` leaves the impacts and the broadband
noise. Impacts are the peaks of a short-window RMS envelope that stand out of the noise floor.

Over a voided sleeper with a gap the sleeper also closes and reopens its gap as each axle
approaches and leaves (about 1.5-2 m from the wheel), and every closing is an acceleration burst
as strong as a soft-pad wheel impact. Those bursts are a ballast "thump": the sleeper's mass
landing on the ballast spreads the contact over about a millisecond, so their energy lies below
~250 Hz, whereas the wheel/rail contact (P1) response through the pad lies at 400-700 Hz. Each
burst is therefore classified by the ratio of its envelope above ``split_hz`` to its envelope in
``highpass_hz``-``low_band_top_hz`` (:func:`burst_band_strengths`): a wheel impact has most of its
energy above the split, a void-contact burst most of it below (:func:`find_bursts`).
"""

from __future__ import annotations

from dataclasses import dataclass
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


def _candidate_bursts(
    acc_g: np.ndarray,
    fs_hz: float,
    *,
    min_separation_s: float,
    snr: float,
    rel_height: float,
    highpass_hz: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of the impact envelope that stand out of the noise (wheels and void bursts).

    Returns their times, s, and the envelope at each, g.
    """
    a = np.asarray(acc_g, dtype=np.float64)
    if a.size < 16:
        return np.zeros(0), np.zeros(0)
    env = impact_envelope(a, fs_hz, highpass_hz=highpass_hz)
    floor = float(np.median(env))
    dist = max(1, round(min_separation_s * fs_hz))
    peaks, props = signal.find_peaks(env, height=snr * floor, distance=dist)
    if peaks.size == 0:
        return np.zeros(0), np.zeros(0)
    h = props["peak_heights"]
    ref = float(np.percentile(h, 90))
    # Prominence relative to the neighbourhood rejects secondary ringing peaks of one impact.
    prom = signal.peak_prominences(env, peaks, wlen=4 * dist)[0]
    keep = (h >= rel_height * ref) & (prom >= 0.5 * (h - floor))
    return peaks[keep] / fs_hz, h[keep]


def burst_band_strengths(
    acc_g: np.ndarray,
    fs_hz: float,
    times_s: np.ndarray,
    *,
    highpass_hz: float = 100.0,
    low_band_top_hz: float = 250.0,
    split_hz: float = 300.0,
    window_s: float = 0.004,
    search_s: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """Envelope maxima of each burst above ``split_hz`` and in ``highpass_hz``-``low_band_top_hz``.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Sleeper acceleration, g.
    fs_hz : float
        Sampling rate, Hz.
    times_s : ndarray, shape (n,)
        Burst times, s from the first sample.
    highpass_hz, low_band_top_hz : float
        Edges of the low band (zero-phase 2nd-order Butterworth band-pass, run both ways), Hz.
    split_hz : float
        Cut-off of the high band (same filter type, high-pass), Hz; below the P1 response of the
        softest pad (~390 Hz) and above the void-closing thump (< ~200 Hz).
    window_s : float
        Moving RMS window of both envelopes, s.
    search_s : float
        Each envelope's maximum is taken within this half-window around the burst, s.

    Returns
    -------
    high_g, low_g : ndarray, shape (n,)
        RMS envelope maximum of each burst in the high and in the low band, g.
    """
    a = np.asarray(acc_g, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    high, low = np.zeros(t.size), np.zeros(t.size)
    if t.size == 0 or a.size < 16:
        return high, low
    a = a - np.mean(a)
    nyq = fs_hz / 2.0
    m = max(1, round(window_s * fs_hz))
    # Only the neighbourhoods of the bursts are needed: filter short excerpts, not the record
    # (the padding, ~10 periods of the lowest band edge, covers the filters' transients).
    pad = max(round(10.0 / highpass_hz * fs_hz), 4 * m)
    half = max(1, round(search_s * fs_hz))
    sos_lo = _band_sos(highpass_hz / nyq, min(low_band_top_hz / nyq, 0.9))
    sos_hi = _highpass_sos(min(split_hz / nyq, 0.9))
    centres = [round(ti * fs_hz) for ti in t]
    # Bursts whose excerpt lies inside the record all have the same excerpt length and search
    # window: filter them as the rows of one array (row by row the same arithmetic as one call
    # per excerpt, without ~30 small filter calls per passage). Edge bursts go one by one.
    inner = [
        i for i, c in enumerate(centres) if c - half - pad >= 0 and c + half + pad + 1 <= a.size
    ]
    if len(inner) > 1:
        seg_len = 2 * (half + pad) + 1
        rows = np.stack(
            [a[centres[i] - half - pad : centres[i] - half - pad + seg_len] for i in inner]
        )
        w = slice(pad, pad + 2 * half + 1)
        for sos, out in ((sos_lo, low), (sos_hi, high)):
            f = signal.sosfiltfilt(sos, rows, axis=-1)
            np.multiply(f, f, out=f)
            e = uniform_filter1d(f, size=m, axis=-1, mode="nearest")[:, w]
            out[inner] = np.sqrt(e.max(axis=1))
        done = set(inner)
    else:
        done = set()
    for i, c in enumerate(centres):
        if i in done:
            continue
        lo_i, hi_i = max(0, c - half - pad), min(a.size, c + half + pad + 1)
        seg = a[lo_i:hi_i]
        if seg.size < 16:
            continue
        w = slice(max(0, c - half - lo_i), min(seg.size, c + half + 1 - lo_i))
        e_lo = uniform_filter1d(signal.sosfiltfilt(sos_lo, seg) ** 2, size=m, mode="nearest")[w]
        e_hi = uniform_filter1d(signal.sosfiltfilt(sos_hi, seg) ** 2, size=m, mode="nearest")[w]
        low[i], high[i] = float(np.sqrt(e_lo.max())), float(np.sqrt(e_hi.max()))
    return high, low


@lru_cache(maxsize=8)
def _band_sos(lo: float, hi: float) -> np.ndarray:
    """2nd-order Butterworth band-pass sections, cached (see :func:`_highpass_sos`)."""
    return signal.butter(2, [lo, hi], btype="bandpass", output="sos")


@dataclass(frozen=True)
class Bursts:
    """Acceleration bursts of one passage, split into wheel impacts and void-contact bursts.

    Attributes
    ----------
    wheel_times_s : ndarray
        Wheel impacts at the transition, s, increasing.
    void_times_s : ndarray
        Bursts with their energy below the split (a voided sleeper closing or opening its gap),
        s, increasing.
    wheel_strength_g : ndarray
        Impact envelope (:func:`impact_envelope`) at each wheel impact, g.
    high_g, low_g : ndarray
        :func:`burst_band_strengths` of every candidate burst (wheel and void, in time order).
    """

    wheel_times_s: np.ndarray
    void_times_s: np.ndarray
    wheel_strength_g: np.ndarray
    high_g: np.ndarray
    low_g: np.ndarray


def find_bursts(
    acc_g: np.ndarray,
    fs_hz: float,
    *,
    min_separation_s: float = 0.015,
    snr: float = 4.0,
    rel_height: float = 0.08,
    highpass_hz: float = 100.0,
    split_hz: float = 300.0,
    min_band_ratio: float = 1.0,
    wheel_high_fraction: float = 0.25,
) -> Bursts:
    """Wheel impacts and void-contact bursts (see :func:`find_wheel_impacts` for the detection).

    Parameters
    ----------
    acc_g, fs_hz, min_separation_s, snr, rel_height, highpass_hz
        As :func:`find_wheel_impacts`.
    split_hz : float
        Frequency separating the void-closing thump from the wheel/rail response, Hz.
    min_band_ratio : float
        A burst is a wheel impact if its high-band strength reaches ``min_band_ratio`` times its
        low-band strength (:func:`burst_band_strengths`; on the synthetic sets wheels give
        2.7-34, void-contact bursts 0.1-0.9), ...
    wheel_high_fraction : float
        ... or if its high-band strength reaches this fraction of the median of those wheels
        (a gap closing just as the wheel hits adds its thump to the wheel's low band; void
        bursts alone reach ~5 % of the wheels' high band). Otherwise it is a void-contact burst.

    Returns
    -------
    Bursts
    """
    t, strength = _candidate_bursts(
        acc_g,
        fs_hz,
        min_separation_s=min_separation_s,
        snr=snr,
        rel_height=rel_height,
        highpass_hz=highpass_hz,
    )
    high, low = burst_band_strengths(acc_g, fs_hz, t, highpass_hz=highpass_hz, split_hz=split_hz)
    wheel = high >= min_band_ratio * low
    if np.any(wheel):
        wheel |= high >= wheel_high_fraction * float(np.median(high[wheel]))
    if min_band_ratio <= 0 or split_hz >= 0.8 * fs_hz / 2.0 or not np.any(wheel):
        # No classification without a high band to look at (low sample rate), or when nothing
        # looks like a wheel (e.g. a sensor low-passed below the split): every burst a wheel.
        wheel = np.ones(t.size, dtype=bool)
    return Bursts(
        wheel_times_s=t[wheel],
        void_times_s=t[~wheel],
        wheel_strength_g=strength[wheel],
        high_g=high,
        low_g=low,
    )


def find_wheel_impacts(
    acc_g: np.ndarray,
    fs_hz: float,
    *,
    min_separation_s: float = 0.015,
    snr: float = 4.0,
    rel_height: float = 0.08,
    highpass_hz: float = 100.0,
    split_hz: float = 300.0,
    min_band_ratio: float = 1.0,
) -> np.ndarray:
    """Times of the wheel impacts at the transition (void-contact bursts excluded).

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
    split_hz, min_band_ratio : float
        Bursts whose energy above ``split_hz`` is below ``min_band_ratio`` times their energy
        between ``highpass_hz`` and 250 Hz are void-contact bursts, not wheels
        (:func:`find_bursts`); ``min_band_ratio=0`` keeps every burst (the former behaviour).

    Returns
    -------
    ndarray
        Impact times, s from the first sample, increasing.
    """
    return find_bursts(
        acc_g,
        fs_hz,
        min_separation_s=min_separation_s,
        snr=snr,
        rel_height=rel_height,
        highpass_hz=highpass_hz,
        split_hz=split_hz,
        min_band_ratio=min_band_ratio,
    ).wheel_times_s
