"""Screening of one recording before analysis: clipping, too weak, sensor wake-up transient.

Paper section 2.1: the accelerometer wakes up on track vibration, so each recording is one
passage and may begin with a non-physical wake-up transient; recordings that reach the
+-50 g measurement limit are corrupted, and those below 1 g hold no real passage. Both are
discarded there; here they are rejected *with a reason* (never silently dropped).

Wake-up transient (what the detector assumes)
---------------------------------------------
A burst of energy (ringing, hiss and/or a decaying offset) that starts at the very first sample
and dies away over roughly 0.05-1 s. It is energy that does not come from a wheel: the detector
works on a 5 ms RMS envelope with the blocks around every wheel impact and void-contact burst
(``impacts.find_bursts``; from 10 ms before to 30 ms after each) masked out, so what is left is
the energy *between* impacts, and asks:

1. Does the recording start at rest? Until ~0.05 s before the first wheel impact (one as strong
   as this train's wheels that stands out of its own surroundings, which a peak of a burst's
   hiss does not; an impact at the very first samples counts too) the sleeper is at
   rest, so the envelope there should sit at the noise floor (10th percentile of the envelope;
   a noise-only lead-in reads <= 1.4x the floor on the synthetic sets).
2. At rest: an onset (median over the first 20 ms) above 2x the floor once the impacts are
   masked (in effect 3x: the cheap exit before the masking already asks 3x of the unmasked
   onset) and not negligible against the train (clean lead-ins are < 1 % of the train's
   between-impact level) is a wake-up. It ends after the last block of the lead-in whose
   25 ms RMS is above 1.3x the floor,
   before the quietest point of the lead-in (the approach of the first wheel lifts the envelope
   again); if it is still loud there it runs into the train and ends where its decaying trend
   (running minimum of the 50 ms RMS) reaches the train's between-impact level.
3. Train already on the sensor: the onset must stand 3x above the floor and 2x above the train's
   own between-impact level (95th percentile of the masked envelope after 1 s), die away within
   1 s, and be something no wheel made: either energy between the impacts that passes the
   onset test (3x the floor, 2x the train's level) in unmasked 5 ms blocks for at least 40 ms
   in all (the tail of an impact that outlasts its mask gives less), which needs the train's
   level measured after the horizon (inside the span of its wheels: a train that has left by
   then leaves only rest to compare with); or a swing of the integrated velocity beyond what a
   sleeper can move (0.25 m/s, and twice any later window). A loud stretch of the train itself
   passes none of these. (Short bursts of ringing and hiss move the velocity by only
   0.1-0.25 m/s: the energy test finds those.)

4. Not the tail of an impact just before the first sample: a sensor woken by an impact starts
   on that impact's decaying ringing, which looks like a short burst at rest (until the next
   bogie). Against this train's own impacts (the envelope after each one's loudest block, cut
   before the next event; the median over them from the lag where it has decayed to the
   onset's level): an onset with no more excess energy over the floor than that tail (2.6x;
   such starts 0.5-2.1x, bursts >= 2.5x on the synthetic seeds 11+5) and no larger share of it
   above 1 kHz (at most the tails' share or 10 %; such starts 2-6 %, the bursts' hiss
   19-34 %) is that tail, not a wake-up, and is kept whole.

The cut is stretched by up to 1.5x for the residual tail, never into the approach of the next
wheel, and (a burst running into the train) never ends inside an impact's masked block, but
after it. If a wheel impact lies inside the cut, or (train on the sensor) the envelope rises
well above the decaying trend or a sample spikes far above it like an impact, the transient
overlaps axles: it is still cut (paper 2.1: "the corrupted part of the signal was discarded")
and the passage is flagged ``transient_overlaps_axles``. At rest the cut ends where the burst
sinks into the floor, but a long one goes on under the noise: its excess power decays
exponentially (a log-linear fit over its loud blocks), and if that decay, extrapolated to the
approach of the first wheel after the cut, is still above 0.3x the floor the burst reaches the
axles and is flagged too (no cut moves; synthetic 0.8-1.0 s bursts before a first axle at
0.61 s). Figures: bench/screening_wakeup.py.

Clipping and the weak-signal test are judged on the part that is kept (after the cut), so a
burst that saturated the sensor during wake-up does not reject an otherwise good passage.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d

from app.processing.impacts import find_bursts, impact_envelope

G_MPS2 = 9.80665

# --- wake-up detector constants (module docstring; figures from bench/screening_wakeup.py) ---
_BLOCK_S = 0.005  # envelope resolution: shorter than an axle event, longer than P1 ringing
_ONSET_S = 0.020  # onset window: sustained energy, a single impact (1-2 blocks) does not count
_SMOOTH_S = 0.025  # sliding RMS of the envelope: smooths the phase of a ring ...
_TREND_S = 0.050  # ... and over a whole period of a 20 Hz ring for the decay trend
_FLOOR_PERCENTILE = 10.0  # at-rest floor: every passage has rest before/after or between bogies
_REST_ONSET_OVER_FLOOR = 2.0  # at rest: masked onset this far above the floor (noise: <= 1.4;
# binding only when an impact is masked at the start, the cheap exit asks 3x unmasked) ...
_MIN_ONSET_OF_BODY = 0.2  # ... and not negligible against the train (clean lead-ins: < 0.01)
_REST_END_OVER_FLOOR = 1.3  # at rest the transient lasts while its 25 ms RMS is above this
_REST_MARGIN_BLOCKS = 2  # ... plus this many blocks
_ONSET_OVER_FLOOR = 3.0  # train on the sensor: onset must be this far above the floor ...
_ONSET_OVER_BODY = 2.0  # ... and above the train's own level between its impacts
_BODY_PERCENTILE = 95.0  # that level: a high percentile of the masked envelope after the horizon
_MIN_BODY_BLOCKS = 20  # (0.1 s of blocks at least, else no train level is used)
_END_OVER_FLOOR = 3.0  # transient ends where its decaying trend enters this band ...
_END_OVER_BODY = 1.0  # ... or, once the train is there, the train's between-impact level
_MIN_SUSTAIN_S = 0.010  # trend must stay above half the onset level at least this long ...
_MIN_DURATION_S = 0.020  # ... and above the end band at least this long
_MAX_TRANSIENT_S = 1.0  # search horizon; the train level is taken after it
_EXCERPT_S = 10.0  # impacts are looked for in this first part of the recording
_MASK_BEFORE_S = 0.010  # blocks from this long before a wheel impact or void burst ...
_MASK_AFTER_S = 0.030  # ... to this long after it are masked (its ringing dies away after it)
_WHEEL_STRENGTH_FRACTION = 0.3  # a wheel is at least this x the median wheel strength ...
_WHEEL_PROMINENCE = 3.5  # ... and this x the median of its high-passed envelope over +-_LOCAL_S
_LOCAL_S = 0.05
_EDGE_LATE_S = (0.025, 0.045)  # an impact at the first samples has died away by then ...
_EDGE_DECAY = 0.3  # ... to below this fraction of its peak
_EDGE_STRENGTH_FRACTION = 0.15  # (a wheel at the edge is weakened by the filter's start-up)
_MIN_REST_S = 0.1  # a lead-in at rest at least this long (before the approach) to judge it
# Train on the sensor at the start: the between-impact level after the horizon may be rest (a
# short train), so there the onset must also be non-physical for a sleeper (velocity swing).
_VELOCITY_FACTOR = 2.0
_PHYS_SWING_MPS = 0.25  # onset velocity swing beyond what mm-scale sleeper motion gives, m/s
# ... or, instead of the swing, energy that no impact explains: unmasked blocks that pass the
# onset test (3x the floor, 2x the train's between-impact level) for this long in all. An
# impact's tail that outlasts its mask (stiff pad, fast train) gives less, at the start of a
# mid-train recording too (synthetic seeds 11+5, such starts without a burst: <= 10 ms in all,
# the bursts at that stage: up to 150 ms); a wake-up of >= 0.1 s gives more.
_MIN_LOUD_FREE_S = 0.040
_APPROACH_S = 0.05  # the sleeper is at rest until this long before the first wheel impact
_RISE_FACTOR = 2.0  # a new event: envelope this far above the running minimum of the trend
_SPIKE_FACTOR = 4.0  # an impact inside the transient: sample peak / local trend RMS
_EXTEND_FACTOR = 1.5  # the residual tail: cut 1.5x as long, but never into the next event
_NEXT_EVENT_OVER_FLOOR = 5.0  # where the next event (an axle) starts
# At rest, the burst's exponential decay (fit over its loud blocks, at least this many)
# extrapolated to the first wheel's approach: above this x the floor it overlaps the axles.
_MIN_DECAY_BLOCKS = 4
_RESIDUAL_AT_WHEEL = 0.3
_MIN_KEPT_S = 1.0  # as read_passage's minimum duration
# A recording that starts on the ringing tail of an impact just before its first sample (the
# sensor woken by that impact) looks like a short burst at rest. It is compared with this
# train's own impact tails (seeds 11+5: such starts 0.5-2.1x the energy of the median tail from
# their level on and 1.6-6 % of the excess energy above 1 kHz; wake-up bursts >= 2.5x, or
# 19-34 % above 1 kHz, the model's hiss):
_TAIL_S = 0.15  # an impact tail is looked at this long after its peak block (P2 dies away)
_TAIL_EXCERPT_S = 3.0  # ... for the impacts in this first part (a few bogies even at 20 m/s)
_MIN_TAIL_ROWS = 2  # impacts needed for a template (a bogie's pair)
_TAIL_START_BLOCKS = 2  # the onset's level: its loudest of the first blocks
_TAIL_ENERGY_MAX = 2.6  # onset energy / tail energy, between 2.1 (tails) and 2.5-3.2 (bursts)
_TAIL_HIGHPASS_HZ = 1000.0  # above the P2 ringing and the train's low-frequency response
# The onset's high-band share at most that of the tails (a tail caught later in its decay has
# less: P1 rings out first) or this (tails with hardly any high band; bursts >= 0.19):
_TAIL_HF_MIN_SHARE = 0.1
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
    n_onset = max(1, round(_ONSET_S / _BLOCK_S))
    width = max(1, round(_SMOOTH_S / _BLOCK_S))
    if nb < 4 * n_onset:
        return None
    blocks, env, floor = _block_envelope(acc_g, block, nb)
    # cheap exit: nothing at the onset stands out of the at-rest floor
    if float(np.median(env[:n_onset])) < _ONSET_OVER_FLOOR * floor:
        return None
    # The energy between the impacts, and (step 1) an onset that stands out of it.
    m = _masked_envelope(acc_g, fs_hz, env, min(nb, int(_EXCERPT_S / _BLOCK_S)))
    if m is None:
        return None
    ref = _onset_reference(m, floor, min(nb, int(_MAX_TRANSIENT_S / _BLOCK_S)), n_onset)
    if ref is None:
        return None
    h = ref.h

    # It must die away (module doc, steps 2 and 3): at rest after the last loud block of the
    # lead-in, else where its decaying trend reaches the train's between-impact level.
    smooth, slow, trend = _envelope_trends(m.envm, h, width, ref.onset)
    train_end_level = max(_END_OVER_FLOOR * floor, _END_OVER_BODY * ref.body_level)
    if ref.starts_at_rest:
        end_block, from_trend = _end_at_rest(
            smooth, slow, trend, floor, train_end_level, ref, n_onset
        )
    else:
        train_end = _end_on_train(trend, train_end_level)
        if train_end is None:
            return None  # does not die away: a train already on the sensor, not a wake-up
        end_block, from_trend = train_end, True
    if not _is_wakeup(acc_g, fs_hz, m, floor, ref, smooth, end_block):
        return None

    # The cut: stretched for the residual tail, then flagged if it overlaps axles.
    unmasked = _sliding_rms(m.env[: h + width], width)[:h]
    end_block = _stretch_cut(end_block, from_trend, unmasked, floor, width, m, h)
    overlaps = _overlaps_axles(blocks, unmasked, trend, floor, m, ref, end_block, n_onset)
    if ref.starts_at_rest and not overlaps:
        overlaps = _decay_reaches_wheel(smooth, floor, m.wheels_s, end_block, n_onset)
    return WakeupTransient(end_index=min(acc_g.size, end_block * block), overlaps_axles=overlaps)


@dataclass(frozen=True)
class _MaskedEnvelope:
    """The 5 ms RMS envelope with its wheel impacts and void bursts masked (module doc)."""

    env: np.ndarray  # 5 ms RMS envelope of the whole recording, g
    envm: np.ndarray  # its first _EXCERPT_S, masked blocks interpolated across, g
    t_block: np.ndarray  # centre of each block of ``envm``, s
    events_s: np.ndarray  # wheel impacts and void bursts, s, sorted
    wheels_s: np.ndarray  # credible wheels from _MASK_BEFORE_S on (+ 0.0: an edge impact), s
    flag_wheels_s: np.ndarray  # wheels that flag an overlap inside the cut, s
    near: np.ndarray  # blocks masked around every event
    near_impact: np.ndarray  # blocks masked around ``wheels_s`` and the voids only


@dataclass(frozen=True)
class _OnsetReference:
    """Step 1: the onset and what it was judged against."""

    onset: float  # median masked envelope over the first _ONSET_S, g
    body_level: float  # the train's between-impact level after the horizon, g (0: none)
    train_level_known: bool  # ... taken inside the span of the train's wheels
    h: int  # search horizon, blocks
    rest_blocks: int  # blocks at rest before the approach of the first wheel
    starts_at_rest: bool


def _block_envelope(acc_g: np.ndarray, block: int, nb: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Bias-free samples as ``(nb, block)`` blocks, g; their RMS envelope, g; its floor, g."""
    # Bias is not a transient: remove the recording's median (robust to the burst itself).
    bias = _median_bias(acc_g)
    x = acc_g[: nb * block] - bias
    blocks = x.reshape(nb, block)
    env = np.sqrt(np.einsum("ij,ij->i", blocks, blocks) / block)  # 5 ms RMS envelope, g
    floor = max(float(np.percentile(env, _FLOOR_PERCENTILE)), 1e-12)
    return blocks, env, floor


def _masked_envelope(
    acc_g: np.ndarray, fs_hz: float, env: np.ndarray, n_ex: int
) -> _MaskedEnvelope | None:
    """Mask the impacts in the first ``n_ex`` blocks of ``env`` (g); None if nothing is left.

    Wheel impacts and void-contact bursts (impacts.find_bursts) in an excerpt long enough for
    the horizon and a stretch of the train after it; their blocks are masked out, so what is
    left is the energy *between* the impacts: at rest the noise floor, during the train the
    sleeper's low-frequency response and the noise. A wake-up burst lifts exactly that.
    """
    block = max(1, round(_BLOCK_S * fs_hz))
    bursts = find_bursts(acc_g[: n_ex * block], fs_hz)
    events = np.sort(np.concatenate([bursts.wheel_times_s, bursts.void_times_s]))
    hp_env = impact_envelope(acc_g[: round((_MAX_TRANSIENT_S + 0.1) * fs_hz)], fs_hz)
    wheels, flag_wheels = _credible_wheels(
        bursts.wheel_times_s, bursts.wheel_strength_g, hp_env, fs_hz
    )
    t_block = (np.arange(n_ex) + 0.5) * _BLOCK_S
    near = _near_events(t_block, events, _MASK_BEFORE_S, _MASK_AFTER_S)
    wheels = wheels[wheels >= _MASK_BEFORE_S]
    if _edge_impact(hp_env, bursts.wheel_strength_g, fs_hz):
        near |= t_block < _MASK_AFTER_S
        wheels = np.concatenate([[0.0], wheels])
    # The sustained-energy test (step 3) masks only these wheels and the voids: the peaks of a
    # burst's hiss that passed for a wheel are part of the burst.
    near_impact = _near_events(
        t_block,
        np.sort(np.concatenate([wheels, bursts.void_times_s])),
        _MASK_BEFORE_S,
        _MASK_AFTER_S,
    )
    envm = env[:n_ex].copy()
    free = np.flatnonzero(~near)
    if free.size == 0:  # impacts everywhere in the excerpt: no lead-in to judge
        return None
    envm[near] = np.interp(np.flatnonzero(near), free, envm[free])
    return _MaskedEnvelope(env, envm, t_block, events, wheels, flag_wheels, near, near_impact)


def _credible_wheels(
    wheels_s: np.ndarray, strength_g: np.ndarray, hp_env: np.ndarray, fs_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """The wheels that are wheels, s, and those that flag an overlap, s.

    Inside a loud burst its hiss can pass for an impact: a wheel counts (for where the train
    begins and for the overlap flag) only if it is about as strong as this train's wheels and,
    within the horizon, stands out of its own surroundings as an impact does (its high-passed
    envelope ``hp_env``, g / the median of that envelope over +-50 ms: wheels 4.6-100, peaks of
    a burst's hiss <= 2.6 on the synthetic sets, at 2 and 20 kHz).
    """
    if not wheels_s.size:
        return wheels_s, wheels_s
    credible = strength_g >= _WHEEL_STRENGTH_FRACTION * float(np.median(strength_g))
    # (a real wheel inside a loud burst may not stand out: it still flags the overlap)
    flag_wheels = wheels_s[credible & (wheels_s >= _MASK_BEFORE_S)]
    half = max(1, round(_LOCAL_S * fs_hz))
    for j in np.flatnonzero(credible & (wheels_s < _MAX_TRANSIENT_S)):
        k = min(hp_env.size - 1, round(wheels_s[j] * fs_hz))
        local = float(np.median(hp_env[max(0, k - half) : k + half]))
        credible[j] = hp_env[k] >= _WHEEL_PROMINENCE * local
    return wheels_s[credible], flag_wheels


def _edge_impact(hp_env: np.ndarray, strength_g: np.ndarray, fs_hz: float) -> bool:
    """Does the recording start at a wheel impact (``hp_env``, ``strength_g`` in g)?

    An impact in the first few ms may have no rising edge for find_bursts to see, and the
    abrupt start of a burst may pass for one: it is an impact if its high-passed envelope is as
    strong as this train's wheels and dies away within ~25 ms (P1 ringing lasts a few ms; a
    burst's hiss is sustained).
    """
    if not strength_g.size:
        return False
    n_edge = max(1, round(_MASK_BEFORE_S * fs_hz))
    n_late = round(_EDGE_LATE_S[1] * fs_hz)
    edge_peak = float(np.max(hp_env[:n_edge]))
    late_peak = float(np.max(hp_env[round(_EDGE_LATE_S[0] * fs_hz) : n_late]))
    return (
        edge_peak >= _EDGE_STRENGTH_FRACTION * float(np.median(strength_g))
        and late_peak < _EDGE_DECAY * edge_peak
    )


def _onset_reference(
    m: _MaskedEnvelope, floor: float, horizon: int, n_onset: int
) -> _OnsetReference | None:
    """Step 1: a sustained onset well above the floor (g), or None.

    Before the approach of the first wheel the sleeper is at rest, so there the floor is the
    reference; a recording that starts with the train on the sensor must also stand out of the
    train's own level between its impacts (``horizon``, ``n_onset`` in blocks).
    """
    onset = float(np.median(m.envm[:n_onset]))
    body_level, train_level_known = _between_impact_level(
        m.envm, m.near, m.t_block, m.wheels_s, horizon
    )
    h = min(horizon, m.envm.size)
    first_wheel_s = float(m.wheels_s[0]) if m.wheels_s.size else np.inf
    rest_blocks = int(min(h, max(0.0, (first_wheel_s - _APPROACH_S) / _BLOCK_S)))
    starts_at_rest = rest_blocks * _BLOCK_S >= _MIN_REST_S
    if starts_at_rest:
        if onset < _REST_ONSET_OVER_FLOOR * floor or onset < _MIN_ONSET_OF_BODY * body_level:
            return None
    elif onset < _ONSET_OVER_FLOOR * floor or onset < _ONSET_OVER_BODY * body_level:
        return None
    return _OnsetReference(onset, body_level, train_level_known, h, rest_blocks, starts_at_rest)


def _envelope_trends(
    envm: np.ndarray, h: int, width: int, onset: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The masked envelope's 25 ms and 50 ms sliding RMS over the first ``h`` blocks, g, and
    its decaying trend (the running minimum of the 50 ms RMS, capped at ``onset``), g.

    A burst still loud when the train arrives, or one that starts with the train there, ends
    where that trend reaches the train's between-impact level.
    """
    smooth = _sliding_rms(envm[: h + width], width)[:h]
    trend_width = max(1, round(_TREND_S / _BLOCK_S))
    slow = _sliding_rms(envm[: h + trend_width], trend_width)[:h]
    trend = np.minimum.accumulate(np.minimum(slow, onset))
    return smooth, slow, trend


def _end_on_train(trend: np.ndarray, train_end_level: float) -> int | None:
    """Train on the sensor: the first block where the ``trend`` (g) reaches the train's level
    (g), or None if it never does within the horizon."""
    below = np.flatnonzero(trend <= train_end_level)
    return int(below[0]) if below.size else None


def _end_at_rest(
    smooth: np.ndarray,
    slow: np.ndarray,
    trend: np.ndarray,
    floor: float,
    train_end_level: float,
    ref: _OnsetReference,
    n_onset: int,
) -> tuple[int, bool]:
    """Step 2 at rest: the end block of the transient, and whether its trend (g) gave it.

    The approach of the first wheel lifts the envelope again before its impact (slow trains on
    soft ballast: from ~0.1 s before it), so the lead-in ends at its quietest point; a burst
    that is still above the floor band there reaches the train.
    """
    quiet = n_onset + int(np.argmin(slow[n_onset : ref.rest_blocks]))
    loud = np.flatnonzero(smooth[: quiet + 1] > _REST_END_OVER_FLOOR * floor)
    end_block = min(quiet, int(loud[-1]) + 1 + _REST_MARGIN_BLOCKS) if loud.size else 0
    from_trend = bool(slow[quiet] > _REST_END_OVER_FLOOR * floor)
    if from_trend:
        below = np.flatnonzero(trend[quiet:] <= train_end_level)
        end_block = quiet + int(below[0]) if below.size else ref.h
    return end_block, from_trend


def _is_wakeup(
    acc_g: np.ndarray,
    fs_hz: float,
    m: _MaskedEnvelope,
    floor: float,
    ref: _OnsetReference,
    smooth: np.ndarray,
    end_block: int,
) -> bool:
    """Steps 3-4: is the onset ``[0, end_block)`` (blocks) a wake-up, and not too short?

    Not if it is too short to be one (and to matter), if it is the tail of an impact just
    before the first sample, or (train on the sensor) if a wheel could have made it.
    """
    half = np.flatnonzero(np.minimum.accumulate(smooth) < 0.5 * ref.onset)
    sustain_blocks = int(half[0]) if half.size else ref.h
    if sustain_blocks * _BLOCK_S < _MIN_SUSTAIN_S or end_block * _BLOCK_S < _MIN_DURATION_S:
        return False
    n_ex = m.envm.size
    if _looks_like_impact_tail(
        acc_g, fs_hz, m.env[:n_ex], floor, m.wheels_s, m.events_s, end_block
    ):
        return False
    loud_level = max(_ONSET_OVER_FLOOR * floor, _ONSET_OVER_BODY * ref.body_level)
    return ref.starts_at_rest or _non_physical_onset(
        acc_g, fs_hz, m.env, m.near_impact, end_block, ref.h, loud_level, ref.train_level_known
    )


def _stretch_cut(
    end_block: int,
    from_trend: bool,
    unmasked: np.ndarray,
    floor: float,
    width: int,
    m: _MaskedEnvelope,
    h: int,
) -> int:
    """The cut's end block, stretched for the residual tail (``unmasked``, ``floor`` in g).

    The trend reaches the end band before the burst has quite died away: cut a little longer,
    but stop before the next wheel (its approach) or any louder event. (At rest the end is
    already the last loud block: the lead-in after it is kept for the reconstruction.)
    """
    extended = round(_EXTEND_FACTOR * end_block) if from_trend else end_block
    louder = np.flatnonzero(unmasked[end_block:] > _NEXT_EVENT_OVER_FLOOR * floor)
    if louder.size:
        extended = min(extended, end_block + int(louder[0]) - width)
    later = m.wheels_s[m.wheels_s >= end_block * _BLOCK_S]
    if later.size:
        extended = min(extended, int((later[0] - _APPROACH_S) / _BLOCK_S))
    end_block = max(end_block, min(extended, h))
    if from_trend:
        end_block = min(h, _past_impacts(end_block, m.events_s))
    return end_block


def _overlaps_axles(
    blocks: np.ndarray,
    unmasked: np.ndarray,
    trend: np.ndarray,
    floor: float,
    m: _MaskedEnvelope,
    ref: _OnsetReference,
    end_block: int,
    n_onset: int,
) -> bool:
    """Does the cut ``[0, end_block)`` (blocks) overlap axles? (``blocks``, levels in g)

    A wheel impact inside the cut, or inside the transient the 25 ms envelope rises well above
    the decaying trend (a new event, sustained over two blocks, not hiss), or a sample spikes
    far above the local trend RMS (an impact the burst hid).
    """
    e = min(end_block, trend.size)
    seg = slice(n_onset, e)
    peaks = np.max(np.abs(blocks[:e]), axis=1)
    rises = unmasked[seg] > _RISE_FACTOR * trend[seg] + floor
    spikes = peaks[seg] > _SPIKE_FACTOR * (trend[seg] + floor)
    sustained_rise = bool(np.any(rises[1:] & rises[:-1])) if rises.size > 1 else False
    # (a wheel in the first few ms may be the abrupt start of a burst: not counted here)
    overlaps = bool(np.any(m.flag_wheels_s < end_block * _BLOCK_S))
    if not (ref.starts_at_rest and end_block <= ref.rest_blocks):
        # (at rest, before the first wheel's approach, a rise or a peak is that approach)
        overlaps = overlaps or sustained_rise or bool(np.any(spikes))
    return overlaps


def _decay_reaches_wheel(
    smooth: np.ndarray, floor: float, wheels_s: np.ndarray, end_block: int, n_onset: int
) -> bool:
    """At rest: does the burst, decaying at its own rate, still reach the first wheel?

    The cut ends where the burst's 25 ms RMS (``smooth``, g) sinks into the floor (``floor``,
    g), but it goes on below the noise: a long burst cut shortly before the first wheel leaves
    energy over the first axles that no envelope test can see. Its excess power above the floor
    decays exponentially (a log-linear fit over the loud blocks after the onset); extrapolated
    to the approach of the first wheel after the cut, its RMS must be below
    _RESIDUAL_AT_WHEEL x the floor, else the transient overlaps the axles.
    """
    later = wheels_s[wheels_s > end_block * _BLOCK_S]
    if later.size == 0:
        return False
    k = np.arange(n_onset, min(end_block, smooth.size))
    k = k[smooth[k] > _REST_END_OVER_FLOOR * floor]
    if k.size < _MIN_DECAY_BLOCKS:
        return False
    t_s = (k + 0.5) * _BLOCK_S
    slope, icpt = np.polyfit(t_s, np.log(smooth[k] ** 2 - floor**2), 1)
    if slope >= 0:
        return False
    at_s = later[0] - _APPROACH_S
    return bool(0.5 * (icpt + slope * at_s) > np.log(_RESIDUAL_AT_WHEEL * floor))


def _impact_tail_spans(
    env: np.ndarray, wheels_s: np.ndarray, events_s: np.ndarray, n_tail: int
) -> list[tuple[int, int]]:
    """Block spans ``[k + 1, stop)`` of this recording's wheel impact tails: from after the
    loudest block within +-_MASK_BEFORE_S of each wheel (the edge impact at 0 s left out) for at
    most ``n_tail`` blocks, cut before the next event's mask (the bogie partner's impact would
    lengthen the tail)."""
    spans = []
    for w in wheels_s[wheels_s >= _MASK_BEFORE_S]:
        lo = max(0, int((w - _MASK_BEFORE_S) / _BLOCK_S))
        hi = min(env.size, int(np.ceil((w + _MASK_BEFORE_S) / _BLOCK_S)))
        if hi <= lo:
            continue
        k = lo + int(np.argmax(env[lo:hi]))
        nxt = events_s[events_s > w + _MASK_BEFORE_S]
        stop = int((nxt[0] - _MASK_BEFORE_S) / _BLOCK_S) if nxt.size else env.size
        stop = min(stop, k + 1 + n_tail, env.size)
        if stop > k + 1:
            spans.append((k + 1, stop))
    return spans


def _excess_energy(env: np.ndarray, floor: float) -> float:
    """Energy of a 5 ms envelope above its floor, g^2 x blocks."""
    return float(np.sum(np.maximum(env * env - floor * floor, 0.0)))


def _tail_energy_ratio(
    env: np.ndarray, floor: float, spans: list[tuple[int, int]], end_block: int
) -> float:
    """Excess energy of the onset ``[0, end_block)`` / that of the median impact tail from the
    lag where it has decayed to the onset's level (inf: louder than any tail, or too few)."""
    n_tail = int(_TAIL_S / _BLOCK_S)
    if len(spans) < _MIN_TAIL_ROWS:
        return np.inf
    rows = np.full((len(spans), n_tail), np.nan)
    for i, (a, b) in enumerate(spans):
        rows[i, : b - a] = env[a:b]
    reached = np.isfinite(rows).any(axis=0)  # lag 0 always; later lags by fewer impacts
    tail = np.full(n_tail, floor)
    tail[reached] = np.nanmedian(rows[:, reached], axis=0)
    decayed = np.minimum.accumulate(tail) <= float(np.max(env[:_TAIL_START_BLOCKS]))
    if not decayed.any():
        return np.inf  # the onset is louder than this train's impact tails
    lag = int(np.argmax(decayed))
    return _excess_energy(env[:end_block], floor) / max(_excess_energy(tail[lag:], floor), 1e-300)


def _high_band_share(
    env: np.ndarray, hf_env: np.ndarray, floor: float, hf_floor: float, a: int, b: int
) -> float:
    """Share of the excess energy of blocks ``[a, b)`` above _TAIL_HIGHPASS_HZ."""
    total = _excess_energy(env[a:b], floor)
    return _excess_energy(hf_env[a:b], hf_floor) / total if total > 0 else 0.0


def _looks_like_impact_tail(
    acc_g: np.ndarray,
    fs_hz: float,
    env: np.ndarray,
    floor: float,
    wheels_s: np.ndarray,
    events_s: np.ndarray,
    end_block: int,
) -> bool:
    """Is the onset ``[0, end_block)`` the decaying tail of an impact just before sample 0?

    Compared with this recording's own wheel impacts in its first _TAIL_EXCERPT_S (after their
    peak block): no more excess energy than their median tail holds from the onset's level on
    (_TAIL_ENERGY_MAX), and no larger share of it at high frequency than their tails have
    (_TAIL_HF_MIN_SHARE). Bursts mostly fail the cheap energy test first.
    """
    env = env[: int(_TAIL_EXCERPT_S / _BLOCK_S)]
    spans = _impact_tail_spans(env, wheels_s, events_s, int(_TAIL_S / _BLOCK_S))
    if _tail_energy_ratio(env, floor, spans, end_block) > _TAIL_ENERGY_MAX:
        return False
    block = max(1, round(_BLOCK_S * fs_hz))
    n = env.size * block
    hf = impact_envelope(acc_g[:n], fs_hz, highpass_hz=_TAIL_HIGHPASS_HZ, window_s=_BLOCK_S / 5)
    hf_env = np.sqrt(np.mean(hf.reshape(env.size, block) ** 2, axis=1))
    hf_floor = float(np.percentile(hf_env, _FLOOR_PERCENTILE))
    onset_share = _high_band_share(env, hf_env, floor, hf_floor, 0, end_block)
    tail_share = float(
        np.median(
            [
                _high_band_share(env, hf_env, floor, hf_floor, a, min(b, a + end_block))
                for a, b in spans
            ]
        )
    )
    return onset_share <= max(tail_share, _TAIL_HF_MIN_SHARE)


def _past_impacts(end_block: int, events_s: np.ndarray) -> int:
    """The first block at or after ``end_block`` that is not inside an impact's masked block.

    A cut that ends inside an impact keeps a chopped impact (its rising edge or its ringing
    without the peak); it ends after it instead (a wheel there is then inside the cut and flags
    the overlap).
    """
    t_block = (end_block + 0.5) * _BLOCK_S
    for ev in events_s:
        if ev - _MASK_BEFORE_S <= t_block < ev + _MASK_AFTER_S:
            end_block = int(np.ceil((ev + _MASK_AFTER_S) / _BLOCK_S - 0.5))
            t_block = (end_block + 0.5) * _BLOCK_S
    return end_block


def _median_bias(acc_g: np.ndarray) -> float:
    """Robust bias estimate, g: the median of at most ~200 k evenly spread samples."""
    step = max(1, acc_g.size // 200_000)
    return float(np.median(acc_g[::step]))


def _sliding_rms(env: np.ndarray, width: int) -> np.ndarray:
    return np.sqrt(uniform_filter1d(env * env, width, mode="nearest"))


def _near_events(
    t_s: np.ndarray, events_s: np.ndarray, before_s: float, after_s: float
) -> np.ndarray:
    """True where ``t_s`` lies from ``before_s`` before to ``after_s`` after any of the sorted
    ``events_s``."""
    if events_s.size == 0:
        return np.zeros(t_s.size, dtype=bool)
    j = np.searchsorted(events_s, t_s)  # events_s[j - 1] <= t_s < events_s[j]
    since = t_s - events_s[np.clip(j - 1, 0, events_s.size - 1)]
    until = events_s[np.clip(j, 0, events_s.size - 1)] - t_s
    return ((since >= 0) & (since < after_s)) | ((until >= 0) & (until < before_s))


def _between_impact_level(
    envm: np.ndarray, near: np.ndarray, t_s: np.ndarray, wheels_s: np.ndarray, start: int
) -> tuple[float, bool]:
    """High percentile of the masked envelope after ``start`` (the train's own level between
    its impacts; the span of the wheels when it holds enough blocks, else everything), g, and
    whether it was taken inside that span (the train goes on after ``start``)."""
    free = ~near
    free[:start] = False
    if wheels_s.size >= 2:
        inside = free & (t_s > wheels_s[0]) & (t_s < wheels_s[-1])
        if np.count_nonzero(inside) >= _MIN_BODY_BLOCKS:
            return float(np.percentile(envm[inside], _BODY_PERCENTILE)), True
    if np.count_nonzero(free) < _MIN_BODY_BLOCKS:
        return 0.0, False
    return float(np.percentile(envm[free], _BODY_PERCENTILE)), False


def _non_physical_onset(
    acc_g: np.ndarray,
    fs_hz: float,
    env: np.ndarray,
    near: np.ndarray,
    end_block: int,
    horizon: int,
    loud_level: float,
    train_level_known: bool,
) -> bool:
    """Train on the sensor at the start: is the onset something no wheel made?

    Either its energy between the impacts is sustained above ``loud_level``
    (:func:`_sustained_between_impacts`; only against a train level measured after the horizon:
    if the train has left by then, that level is rest and says nothing about the train), or its
    velocity swing is non-physical (:func:`_velocity_swing_unique`).
    """
    if train_level_known and _sustained_between_impacts(env, near, end_block, loud_level):
        return True
    block = max(1, round(_BLOCK_S * fs_hz))
    return _velocity_swing_unique(acc_g, fs_hz, block, end_block, horizon)


def _sustained_between_impacts(
    env: np.ndarray, near: np.ndarray, end_block: int, level: float
) -> bool:
    """True if at least _MIN_LOUD_FREE_S of the unmasked 5 ms blocks before ``end_block`` (real
    envelope, not interpolated across an impact) stand above ``level``, g."""
    free = ~near[:end_block]
    loud = int(np.count_nonzero(free & (env[:end_block] > level)))
    return loud * _BLOCK_S >= _MIN_LOUD_FREE_S


def _velocity_swing_unique(
    acc_g: np.ndarray, fs_hz: float, block: int, end_block: int, horizon: int
) -> bool:
    """True if the onset's velocity swing is non-physical (see step 3 of the detector).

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
