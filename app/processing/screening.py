"""Screening of one recording before analysis: clipping, too weak, sensor wake-up transient.

Paper section 2.1: the accelerometer wakes up on track vibration, so each recording is one
passage and may begin with a non-physical wake-up transient; recordings that reach the
+-50 g measurement limit are corrupted, and those below 1 g hold no real passage. Both are
discarded there; here they are rejected *with a reason* (never silently dropped).

Wake-up transient (what the detector assumes)
---------------------------------------------
A burst of energy (ringing, hiss and/or a decaying offset) that starts at the very first sample
and dies away over roughly 0.05-1 s. A real passage never looks like that at its start: a
recording that starts at rest starts at the noise floor, and one that starts with a train
already on the sensor starts inside an axle/bogie pattern, which is spiky (impacts a few ms
long every few tens of ms) and does not die away smoothly. The detector therefore works on a
5 ms RMS envelope and asks, at the onset:

1. Is the onset well above the at-rest noise floor (the 10th percentile of the envelope)?
2. Is its energy sustained (median over the first 20 ms, so a single impact does not count)?
3. Does its running minimum (the envelope with every later impact ignored) decay smoothly
   and slowly, more slowly than any comparable event later in the recording?
4. Is it non-physical? Integrated once, it must swing the sleeper velocity by more than a
   sleeper can move (0.25 m/s; mm-scale displacements give ~0.1-0.2 m/s) and by twice as
   much as any later stretch of the same length. This is what rules out a recording that
   starts with a bogie already on the sensor, and it is exactly the part of a transient that
   corrupts a double integration. A burst with little low-frequency content (high-frequency
   ringing without offset) is therefore left in place: it barely affects the displacement.

The transient ends where that running minimum reaches the floor band (3x floor). If, before
that, the envelope rises again well above the decaying trend, or a sample spikes far above
the trend like a wheel impact, the transient overlaps axles: it is still cut (paper 2.1: "the
corrupted part of the signal was discarded") and the passage is flagged
``transient_overlaps_axles``.

Clipping and the weak-signal test are judged on the part that is kept (after the cut), so a
burst that saturated the sensor during wake-up does not reject an otherwise good passage.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d
from scipy.signal import find_peaks

G_MPS2 = 9.80665

# --- wake-up detector constants (module docstring; figures from bench/screening_wakeup.py) ---
_BLOCK_S = 0.005  # envelope resolution: shorter than an axle event, longer than P1 ringing
_ONSET_S = 0.020  # onset window: sustained energy, a single impact (1-2 blocks) does not count
_SMOOTH_S = 0.025  # sliding RMS of the envelope: smooths the phase of a ring ...
_TREND_S = 0.050  # ... and over a whole period of a 20 Hz ring for the decay trend
_FLOOR_PERCENTILE = 10.0  # at-rest floor: every passage has rest before/after or between bogies
_ONSET_OVER_FLOOR = 5.0  # onset must be this far above the floor
_END_OVER_FLOOR = 3.0  # transient ends where its decaying trend enters this band
_MIN_SUSTAIN_S = 0.025  # trend must stay above half the onset level at least this long ...
_MIN_DURATION_S = 0.050  # ... and above the end band at least this long
_MAX_TRANSIENT_S = 1.0  # search horizon; the body (for references) starts after it
_RISE_FACTOR = 2.0  # a new event: envelope this far above the running minimum of the trend
_SPIKE_FACTOR = 4.0  # an impact inside the transient: sample peak / local trend RMS
_BODY_DECAY_FACTOR = 1.0  # onset must decay more slowly than this x any later event
_VELOCITY_FACTOR = 2.0
# Physical bound on the sleeper velocity swing: a few mm of displacement within a few tens of
# ms is ~0.1-0.2 m/s (bench: every later window of every synthetic passage stays below 0.18).
_PHYS_SWING_MPS = 0.25  # onset velocity swing / largest swing of any later window
_EXTEND_FACTOR = 1.5  # the residual tail: cut 1.5x as long, but never into the next event
_NEXT_EVENT_OVER_FLOOR = 5.0  # where the next event (an axle) starts
_MIN_KEPT_S = 1.0  # as read_passage's minimum duration
# --- clipping ---
_RANGE_TOL = 1e-3  # |a| >= (1 - tol) x range counts as reaching it (ADC top code, rounding)
_FLAT_REL_TOL = 1e-6  # samples this close to the extreme are "on the ceiling"
_FLAT_MIN_RUN = 5  # a flat top at least this many samples long ...
_FLAT_MIN_RUN_S = 0.00025  # ... (or this long) indicates saturation
_FLAT_MIN_RUNS = 3  # or this many separate runs of >= 2 samples at the same extreme


@dataclass(frozen=True)
class Screening:
    """Outcome of :func:`screen` (docs/CONTRACTS.md).

    Attributes
    ----------
    accepted : bool
        False for a clipped or too weak recording (``reason`` says why).
    reason : str or None
        ``"clipped: ..."``, ``"too weak: ..."`` or ``"too short: ..."``; None when accepted.
    start_index : int
        First sample after the wake-up transient (0 if there is none).
    transient_end_s : float or None
        ``start_index / fs_hz`` when a transient was cut, else None.
    flags : list of str
        ``"wakeup_transient"``, ``"transient_overlaps_axles"``.
    peak_acc_g : float
        max |a| of the kept part, g.
    """

    accepted: bool
    reason: str | None
    start_index: int
    transient_end_s: float | None
    flags: list[str] = field(default_factory=list)
    peak_acc_g: float = 0.0


@dataclass(frozen=True)
class WakeupTransient:
    """A detected wake-up transient: samples ``[0, end_index)``; ``overlaps_axles``."""

    end_index: int
    overlaps_axles: bool


def screen(
    acc_g: np.ndarray,
    fs_hz: float,
    *,
    sensor_range_g: float = 50.0,
    min_peak_g: float = 1.0,
) -> Screening:
    """Screen one recording: cut a wake-up transient, reject clipped and too weak passages.

    Parameters
    ----------
    acc_g : np.ndarray
        Vertical sleeper acceleration, g, positive down, shape (n,), finite.
    fs_hz : float
        Sample rate, Hz.
    sensor_range_g : float
        Measurement range of the sensor, g (+-50 g in the paper, section 2.1).
    min_peak_g : float
        A passage whose max |a| stays below this is no real passage (1 g in the paper).

    Returns
    -------
    Screening
    """
    acc = np.asarray(acc_g, dtype=np.float64)
    if acc.ndim != 1 or acc.size == 0:
        raise ValueError("acc_g must be a non-empty 1-D array")
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ValueError("fs_hz must be positive")
    if not np.isfinite(acc).all():
        raise ValueError("acc_g must be finite (read_passage guarantees it)")

    flags: list[str] = []
    transient = detect_wakeup_transient(acc, fs_hz)
    start = 0
    transient_end_s: float | None = None
    if transient is not None:
        start = transient.end_index
        transient_end_s = start / fs_hz
        flags.append("wakeup_transient")
        if transient.overlaps_axles:
            flags.append("transient_overlaps_axles")
    kept = acc[start:]
    peak = float(max(np.max(kept), -np.min(kept))) if kept.size else 0.0

    def result(reason: str | None) -> Screening:
        return Screening(
            accepted=reason is None,
            reason=reason,
            start_index=start,
            transient_end_s=transient_end_s,
            flags=flags,
            peak_acc_g=peak,
        )

    clip = clipping_reason(kept, fs_hz, sensor_range_g)
    if clip is not None:
        return result(clip)
    if peak < min_peak_g:
        return result(
            f"too weak: max |a| is {peak:.3g} g, below {min_peak_g:g} g (no real passage)"
        )
    if kept.size < fs_hz * _MIN_KEPT_S:
        if transient_end_s is None:
            return result(
                f"too short: the recording is {kept.size / fs_hz:.3g} s, at least "
                f"{_MIN_KEPT_S:g} s is needed"
            )
        return result(
            f"too short: {kept.size / fs_hz:.3g} s left after cutting the wake-up transient "
            f"at {transient_end_s:.3g} s, at least {_MIN_KEPT_S:g} s is needed"
        )
    return result(None)


# --------------------------------------------------------------------------------------------
# Clipping


def clipping_reason(acc_g: np.ndarray, fs_hz: float, sensor_range_g: float) -> str | None:
    """Why the signal is clipped, or None.

    Two signatures: |a| reaches the sensor range, or the signal is flat-topped at its own
    extreme (saturation of the sensor, amplifier or gateway below the nominal range): a run of
    several samples exactly at the maximum (or minimum), or several separate runs there. A real
    peak is a smooth maximum held by at most two or three samples, even after 16-bit
    quantisation, and never repeated to the last digit at several peaks.
    """
    if acc_g.size == 0:
        return None
    hi, lo = float(np.max(acc_g)), float(np.min(acc_g))
    peak = max(hi, -lo)
    limit = sensor_range_g * (1.0 - _RANGE_TOL)
    if peak >= limit:
        at_range = int(np.count_nonzero(acc_g >= limit) + np.count_nonzero(acc_g <= -limit))
        return (
            f"clipped: |a| reaches the sensor range ({peak:.4g} g >= {sensor_range_g:g} g) in "
            f"{at_range} sample(s)"
        )
    min_run = max(_FLAT_MIN_RUN, round(_FLAT_MIN_RUN_S * fs_hz))
    for sign, extreme in ((+1, hi), (-1, lo)):
        if sign * extreme <= 0:
            continue
        tol = _FLAT_REL_TOL * abs(extreme)
        # indices on the ceiling (few): runs are consecutive indices
        idx = np.flatnonzero(sign * acc_g >= sign * extreme - tol)
        runs = _run_lengths_of_indices(idx)
        longest = int(runs.max()) if runs.size else 0
        multi = int(np.count_nonzero(runs >= 2))
        if longest >= min_run or multi >= _FLAT_MIN_RUNS:
            side = "+" if sign > 0 else "-"
            return (
                f"clipped: flat-topped at {side}{abs(extreme):.4g} g (longest run {longest} "
                f"samples, {multi} run(s) of 2 or more at that value), below the sensor range "
                f"{sensor_range_g:g} g: the sensor or gateway saturated"
            )
    return None


def _run_lengths_of_indices(idx: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive integers in a sorted index array."""
    if idx.size == 0:
        return np.zeros(0, dtype=int)
    breaks = np.flatnonzero(np.diff(idx) != 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks + 1, [idx.size]])
    return ends - starts


# --------------------------------------------------------------------------------------------
# Wake-up transient


def detect_wakeup_transient(acc_g: np.ndarray, fs_hz: float) -> WakeupTransient | None:
    """Find a non-physical wake-up transient at the start of a recording (see module doc).

    Parameters
    ----------
    acc_g : np.ndarray
        Acceleration, g, shape (n,).
    fs_hz : float
        Sample rate, Hz.

    Returns
    -------
    WakeupTransient or None
        ``end_index`` is the first sample to keep.
    """
    block = max(1, round(_BLOCK_S * fs_hz))
    nb = acc_g.size // block
    horizon = min(nb, int(_MAX_TRANSIENT_S / _BLOCK_S))
    n_onset = max(1, round(_ONSET_S / _BLOCK_S))
    width = max(1, round(_SMOOTH_S / _BLOCK_S))
    if nb < 4 * n_onset:
        return None
    # Bias is not a transient: remove the recording's median (robust to the burst itself).
    bias = _median_bias(acc_g)
    x = acc_g[: nb * block] - bias
    blocks = x.reshape(nb, block)
    env = np.sqrt(np.einsum("ij,ij->i", blocks, blocks) / block)  # 5 ms RMS envelope, g
    floor = max(float(np.percentile(env, _FLOOR_PERCENTILE)), 1e-12)

    # 1. sustained onset well above the at-rest floor
    onset = float(np.median(env[:n_onset]))
    if onset < _ONSET_OVER_FLOOR * floor:
        return None

    # 2. slow, smooth decay. The trend is the running minimum of the smoothed envelope: later
    # impacts only add energy, so they do not lift it.
    smooth = _sliding_rms(env[: horizon + width], width)[:horizon]
    trend_width = max(1, round(_TREND_S / _BLOCK_S))
    slow = _sliding_rms(env[: horizon + trend_width], trend_width)[:horizon]
    trend = np.minimum.accumulate(np.minimum(slow, onset))
    below = np.flatnonzero(trend <= _END_OVER_FLOOR * floor)
    end_block = int(below[0]) if below.size else horizon
    # the sustain test uses the sharper 25 ms trend: a bogie's plateau must not be stretched
    half = np.flatnonzero(np.minimum.accumulate(smooth) < 0.5 * onset)
    sustain_blocks = int(half[0]) if half.size else horizon
    if sustain_blocks * _BLOCK_S < _MIN_SUSTAIN_S or end_block * _BLOCK_S < _MIN_DURATION_S:
        return None  # decays like a single axle event, not like a wake-up transient
    # ... and slower than any comparable event of this train later on
    body_decay = _longest_body_decay(env[horizon:], width, 0.5 * onset, horizon)
    if _BODY_DECAY_FACTOR * body_decay >= sustain_blocks:
        return None  # the train's own events decay as slowly: a train already on the sensor

    # 3. overlap with axles: inside the transient the 25 ms envelope rises well above the
    # decaying trend (a new event, sustained over two blocks, not hiss), or a sample spikes far
    # above the local trend RMS (a wheel impact).
    seg = slice(n_onset, end_block)
    peaks = np.max(np.abs(blocks[:end_block]), axis=1)
    rises = smooth[seg] > _RISE_FACTOR * trend[seg] + floor
    spikes = peaks[seg] > _SPIKE_FACTOR * (trend[seg] + floor)
    sustained_rise = bool(np.any(rises[1:] & rises[:-1])) if rises.size > 1 else False
    overlaps = sustained_rise or bool(np.any(spikes))
    # 4. non-physical: the onset swings the integrated velocity beyond what a sleeper can do
    # (mm-scale displacement) and far more than any stretch of the same length later on. A
    # decaying offset or slow ring does; a bogie passage at the start of a recording that began
    # with the train already on the sensor does not, however loud and long it is.
    if not _velocity_swing_unique(acc_g, fs_hz, block, end_block, horizon):
        return None

    # The trend reaches the floor band before the burst has quite died away: cut a little
    # longer, but stop before the next event (the first axle) if it comes sooner.
    extended = round(_EXTEND_FACTOR * end_block)
    louder = np.flatnonzero(smooth[end_block:] > _NEXT_EVENT_OVER_FLOOR * floor)
    if louder.size:
        extended = min(extended, end_block + int(louder[0]) - width)
    end_block = max(end_block, min(extended, horizon))
    return WakeupTransient(end_index=min(acc_g.size, end_block * block), overlaps_axles=overlaps)


def _median_bias(acc_g: np.ndarray) -> float:
    """Robust bias estimate, g: the median of at most ~200 k evenly spread samples."""
    step = max(1, acc_g.size // 200_000)
    return float(np.median(acc_g[::step]))


def _sliding_rms(env: np.ndarray, width: int) -> np.ndarray:
    return np.sqrt(uniform_filter1d(env * env, width, mode="nearest"))


def _longest_body_decay(body_env: np.ndarray, width: int, level: float, cap: int) -> int:
    """Longest time (blocks, at most ``cap``) any event at least ``level`` high takes to fall
    to half its peak."""
    if body_env.size < 2 * width:
        return 0
    smooth = _sliding_rms(body_env, width)
    peak_idx, _ = find_peaks(smooth, height=level, distance=width)
    longest = 0
    for p in peak_idx:
        below = np.flatnonzero(smooth[p : p + cap] < 0.5 * smooth[p])
        longest = max(longest, int(below[0]) if below.size else min(cap, body_env.size - p))
    return longest


def _velocity_swing_unique(
    acc_g: np.ndarray, fs_hz: float, block: int, end_block: int, horizon: int
) -> bool:
    """True if the onset's velocity swing is non-physical (see step 4 of the detector).

    Swing = max |v(t) - v(0)| over the transient, v the integrated acceleration in m/s. It must
    exceed _PHYS_SWING_MPS and _VELOCITY_FACTOR x the swing of every later window of the same
    length.
    """
    nb = acc_g.size // block
    body_ref = acc_g[horizon * block : nb * block]
    span = max(1, end_block)
    bias = _median_bias(body_ref) if body_ref.size else _median_bias(acc_g)
    x = acc_g[: nb * block] - bias
    # integrated velocity at block boundaries, m/s
    v = np.concatenate([[0.0], np.cumsum(x.reshape(nb, block).sum(axis=1))]) * (G_MPS2 / fs_hz)
    onset_swing = float(np.max(np.abs(v[: span + 1] - v[0])))
    if onset_swing <= _PHYS_SWING_MPS:
        return False
    body = v[horizon:]
    if body.size <= 2 * span:
        return True  # nothing later to compare with
    # swing of every window [j, j + span] about its first value (origin shifts it right)
    hi = maximum_filter1d(body, span + 1, origin=-(span // 2), mode="nearest")
    lo = minimum_filter1d(body, span + 1, origin=-(span // 2), mode="nearest")
    swing = np.maximum(hi - body, body - lo)[: body.size - span]
    return onset_swing > _VELOCITY_FACTOR * float(swing.max())
