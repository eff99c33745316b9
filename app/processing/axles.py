"""Axles and bogies of one passage (paper section 4.4, METHOD.md "Axles and bogies").

The paper finds bogie centres as peaks of the displacement low-passed at a 10 m wavelength and
then the two largest displacement maxima around each centre. At a crossing that merges the
bogies of neighbouring cars (about 6.7 m apart in an X2), so the default here uses the wheel
impacts in the acceleration, which mark every wheel crossing the transition:

1. with impact strengths, drop secondary bursts much weaker than an impact less than a
   wheelbase away (a voided sleeper closing its gap as a bogie arrives or leaves);
2. merge impacts closer than ``merge_m`` of travel into one wheel event (multiple impacts of
   one wheel at a worn crossing);
3. keep events that pair with a neighbour at a plausible wheelbase; a lone event counts if
   the sleeper is loaded under it or, at the recording's edge (partner outside it), if it hits
   like the paired wheels next to the train; noise impacts in the at-rest gaps are dropped;
4. estimate the constant lag between a wheel's impact and its passage over the sensor sleeper
   (the sensor is not exactly at the transition) from the displacement under all wheels;
5. if many wheels are still without a partner (several bursts per wheel), choose one burst per
   wheel by a common lag instead (:func:`comb_select`);
6. pair neighbouring axles into bogies by plausible wheelbase, shortest gaps first (the gap
   inside a bogie is shorter than the gap between the inner axles of two coupled cars); the
   displacement maximum of each axle is taken around it (the synthetic truth's definition).

Without impacts the paper's low-pass method is used (``method="displacement"``) and flagged.
All times are seconds from the first sample of ``disp_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal

# Plausible axle spacing inside one bogie, metres (freight Y25: 1.8 m; passenger: 2.5-3 m).
DEFAULT_WHEELBASE_RANGE_M = (1.4, 3.4)


@dataclass(frozen=True)
class AxleDetection:
    """Axles and bogies found in one passage.

    Attributes
    ----------
    axle_times_s : ndarray, shape (n_axles,)
        Time of each axle over the sensor sleeper, s from the first sample, increasing: the
        wheel impact shifted by the median impact-to-maximum lag (``method="impacts"``), or the
        displacement maximum (``method="displacement"``).
    axle_disp_mm : ndarray, shape (n_axles,)
        Displacement maximum under each axle, mm, positive down.
    bogie_times_s : ndarray, shape (n_bogies,)
        Bogie centres (mean time of the bogie's axles), s.
    bogie_max_disp_mm : ndarray, shape (n_bogies,)
        Maximum displacement between the first and last axle of each bogie (windows included), mm.
    bogie_axles : list of tuple of int
        Indices into the axle arrays of each bogie's axles.
    last_bogie : int or None
        Index of the last bogie in time (paper section 6: free of neighbouring-car interference).
    method : str
        ``"impacts"`` or ``"displacement"`` (paper 4.4 low-pass fallback).
    impact_lag_s : float
        Median lag of the displacement maximum after the wheel impact, s (0 without impacts).
    flags : list of str
        Quality flags, e.g. ``"unpaired_axles"``, ``"no_bogies"``, ``"axles_from_displacement"``.
    """

    axle_times_s: np.ndarray
    axle_disp_mm: np.ndarray
    bogie_times_s: np.ndarray
    bogie_max_disp_mm: np.ndarray
    bogie_axles: list[tuple[int, ...]]
    last_bogie: int | None
    method: str
    impact_lag_s: float = 0.0
    flags: list[str] = field(default_factory=list)

    @property
    def n_axles(self) -> int:
        return int(self.axle_times_s.size)


def axle_maxima(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    axle_times_s: np.ndarray,
    *,
    window_m: float = 1.25,
    spacing_fraction: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Displacement maximum under each axle, searched in a short window around its time.

    The half-window is ``window_m`` of travel, but never more than ``spacing_fraction`` of the
    distance to the nearest other axle, so a neighbour's basin is not taken. The defaults are
    the definition of ``SyntheticPassage.true_axle_max_disp_mm`` (half the distance to the
    nearest axle, capped at 1.25 m), so reconstructed and true per-axle maxima compare 1:1.

    Parameters
    ----------
    disp_mm : ndarray, shape (n,)
        Displacement, mm, positive down.
    fs_hz : float
        Sample rate, Hz.
    speed_mps : float
        Train speed, m/s.
    axle_times_s : ndarray, shape (n_axles,)
        Approximate axle times, s from the first sample.
    window_m, spacing_fraction : float
        Half-window in metres and its cap as a fraction of the nearest axle spacing.

    Returns
    -------
    times_s, disp_mm : ndarray, shape (n_axles,)
        Time of each maximum (s) and its value (mm).
    """
    disp_mm = np.asarray(disp_mm, dtype=float)
    t = np.asarray(axle_times_s, dtype=float)
    n = disp_mm.size
    out_t = np.empty(t.size)
    out_d = np.empty(t.size)
    if t.size == 0:
        return out_t, out_d
    gaps = np.diff(t)
    nearest = np.full(t.size, np.inf)
    if t.size > 1:
        nearest[:-1] = gaps
        nearest[1:] = np.minimum(nearest[1:], gaps)
    half_s = np.minimum(window_m / speed_mps, spacing_fraction * nearest)
    for i, (ti, hi) in enumerate(zip(t, half_s, strict=True)):
        lo = int(np.clip(np.floor((ti - hi) * fs_hz), 0, n - 1))
        up = int(np.clip(np.ceil((ti + hi) * fs_hz), lo, n - 1))
        k = lo + int(np.argmax(disp_mm[lo : up + 1]))
        out_t[i] = k / fs_hz
        out_d[i] = disp_mm[k]
    return out_t, out_d


def drop_weak_bursts(
    impact_times_s: np.ndarray,
    strength: np.ndarray,
    speed_mps: float,
    *,
    radius_m: float = 1.7,
    ratio: float = 0.45,
) -> np.ndarray:
    """Drop bursts much weaker than a burst less than ``radius_m`` away (secondary bursts).

    A voided sleeper closing its gap as a bogie arrives or leaves gives a burst about 1.4-1.6 m
    before the first or after the last wheel, typically a quarter of the wheel impact. The
    radius stays below the shortest wheelbase (Y25: 1.8 m), because the two wheels of one
    bogie can differ by more than 2x in impact strength.

    Parameters
    ----------
    impact_times_s, strength : ndarray, shape (n,)
        Burst times (s) and a strength (e.g. the impact envelope at each time, g).
    speed_mps : float
        Train speed, m/s.
    radius_m, ratio : float
        A burst within ``radius_m`` of one more than ``1 / ratio`` times stronger is dropped.

    Returns
    -------
    ndarray
        Times kept, s, increasing.
    """
    t = np.asarray(impact_times_s, dtype=float)
    st = np.asarray(strength, dtype=float)
    order = np.argsort(t)
    t, st = t[order], st[order]
    near = np.abs(t[:, None] - t[None, :]) <= radius_m / speed_mps
    strongest = np.max(np.where(near, st[None, :], -np.inf), axis=1)
    return t[st >= ratio * strongest]


def merge_impacts(impact_times_s: np.ndarray, speed_mps: float, merge_m: float) -> np.ndarray:
    """Merge impacts closer than ``merge_m`` of travel into one wheel event (first impact kept).

    Parameters
    ----------
    impact_times_s : ndarray
        Impact times, s.
    speed_mps : float
        Train speed, m/s.
    merge_m : float
        Impacts within this travel distance of the cluster's first impact belong to one wheel.

    Returns
    -------
    ndarray
        Time of the first impact of every wheel event, s, increasing.
    """
    t = np.sort(np.asarray(impact_times_s, dtype=float))
    if t.size == 0:
        return t
    merge_s = merge_m / speed_mps
    keep = [t[0]]
    for ti in t[1:]:
        if ti - keep[-1] > merge_s:
            keep.append(ti)
    return np.asarray(keep)


def pair_bogies(
    axle_times_s: np.ndarray, speed_mps: float, wheelbase_range_m: tuple[float, float]
) -> list[tuple[int, ...]]:
    """Group axles into bogies: neighbouring axles whose spacing is a plausible wheelbase.

    Gaps are taken shortest first, so the bogie's own gap wins over the gap to the next car.
    An axle left over next to a bogie at (almost) the same spacing joins it (three-axle bogie).

    Returns
    -------
    list of tuple of int
        Axle indices per bogie, in time order.
    """
    t = np.asarray(axle_times_s, dtype=float)
    if t.size < 2:
        return []
    gaps_m = np.diff(t) * speed_mps
    lo, hi = wheelbase_range_m
    owner = np.full(t.size, -1)
    groups: list[list[int]] = []
    for g in np.argsort(gaps_m, kind="stable"):
        if not lo <= gaps_m[g] <= hi:
            continue
        a, b = int(g), int(g) + 1
        if owner[a] < 0 and owner[b] < 0:
            owner[a] = owner[b] = len(groups)
            groups.append([a, b])
    # Three-axle bogies (Co'Co' locomotives): a lone axle at the same spacing as its bogie.
    for i in np.flatnonzero(owner < 0):
        for j, side in ((i - 1, "left"), (i + 1, "right")):
            if not 0 <= j < t.size or owner[j] < 0:
                continue
            grp = groups[owner[j]]
            at_edge = j == grp[-1] if side == "left" else j == grp[0]
            if len(grp) != 2 or not at_edge:
                continue
            own_gap = (t[grp[1]] - t[grp[0]]) * speed_mps
            gap = abs(t[i] - t[j]) * speed_mps
            if lo <= gap <= hi and abs(gap - own_gap) <= 0.15 * own_gap:
                grp.append(int(i))
                grp.sort()
                owner[i] = owner[j]
                break
    groups.sort(key=lambda grp: grp[0])
    return [tuple(grp) for grp in groups]


def impact_lag(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    events_s: np.ndarray,
    search_m: float,
    step_m: float = 0.01,
) -> float:
    """Constant lag from the wheel impacts to the axles' passage over the sensor sleeper, s.

    The sensor sleeper is not exactly at the wing-rail/crossing-nose transition, so all wheels
    hit a fixed distance before (or after) they load it. The lag maximises the summed
    displacement under all lagged impacts: unlike a per-axle argmax this stays centred when the
    two basins of a short bogie merge into one.
    """
    lags_s = np.arange(-search_m, search_m + 0.5 * step_m, step_m) / speed_mps
    # Displacement at every (lag, event) pair at once; sample positions, linear interpolation.
    pos = (np.asarray(events_s)[None, :] + lags_s[:, None]) * fs_hz
    score = np.interp(pos, np.arange(disp_mm.size), disp_mm, left=0.0, right=0.0).sum(axis=1)
    return float(lags_s[int(np.argmax(score))])


def comb_select(
    impact_times_s: np.ndarray,
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    wheelbase_range_m: tuple[float, float],
    *,
    search_m: float = 1.5,
    step_m: float = 0.05,
    nms_m: float = 1.3,
    local_m: float = 3.5,
    local_fraction: float = 0.5,
) -> tuple[np.ndarray, float]:
    """One event per axle when wheels produce several bursts (e.g. over voided sleepers).

    A voided sleeper closing its gap gives a burst about a metre before and after the wheel,
    as strong as the crossing impact, so timing alone cannot tell which burst is the wheel.
    All bursts of one kind share one lag to the axle, so for every trial lag the lagged events
    are thinned (largest displacement first, none closer than ``nms_m``), events far below
    their neighbours' displacement are dropped (they sit in the gap before a bogie), and the
    lag that leaves the most axles in bogie pairs wins (ties: largest summed displacement).

    Returns
    -------
    axle_times_s : ndarray
        Lagged events kept, s, increasing.
    lag_s : float
        The chosen lag, s.
    """
    ev = np.sort(np.asarray(impact_times_s, dtype=float))
    t = np.arange(disp_mm.size) / fs_hz
    best: tuple[tuple[int, float], np.ndarray, float] | None = None
    nms_s, local_s = nms_m / speed_mps, local_m / speed_mps
    for lag_m in np.arange(-search_m, search_m + 0.5 * step_m, step_m):
        lag = lag_m / speed_mps
        c = ev + lag
        c = c[(c >= 0) & (c <= t[-1])]
        if c.size == 0:
            continue
        h = np.interp(c, t, disp_mm)
        kept: list[int] = []
        for i in np.argsort(-h, kind="stable"):
            if all(abs(c[i] - c[k]) > nms_s for k in kept):
                kept.append(int(i))
        kept.sort()
        ck, hk = c[kept], h[kept]
        local = np.array([hk[np.abs(ck - ci) <= local_s].max() for ci in ck])
        ok = hk >= local_fraction * local
        ck, hk = ck[ok], hk[ok]
        groups = pair_bogies(ck, speed_mps, wheelbase_range_m)
        paired = sum(len(g) for g in groups)
        score = (paired - (ck.size - paired), float(hk.sum()))
        if best is None or score > best[0]:
            best = (score, ck, lag)
    if best is None:
        return np.empty(0), 0.0
    return best[1], best[2]


def _low_pass(x: np.ndarray, fs_hz: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass (forward-backward)."""
    cutoff_hz = min(cutoff_hz, 0.45 * fs_hz)
    sos = signal.butter(4, cutoff_hz, btype="low", fs=fs_hz, output="sos")
    return signal.sosfiltfilt(sos, x)


def _axles_from_displacement(
    disp_mm: np.ndarray, fs_hz: float, speed_mps: float, wheelbase_range_m: tuple[float, float]
) -> np.ndarray:
    """Paper section 4.4: bogie centres from the 10 m low-pass, two axle maxima around each."""
    lp = _low_pass(disp_mm, fs_hz, speed_mps / 10.0)
    top = float(np.max(lp)) if lp.size else 0.0
    if top <= 0:
        return np.empty(0)
    peaks, _ = signal.find_peaks(
        lp,
        prominence=0.2 * top,
        height=0.2 * top,
        distance=max(1, int(wheelbase_range_m[1] / speed_mps * fs_hz)),
    )
    reach = int((wheelbase_range_m[1] / 2 + 0.4) / speed_mps * fs_hz)
    guard = int(0.3 * wheelbase_range_m[0] / speed_mps * fs_hz)
    times: list[float] = []
    for c in peaks:
        for lo, up in ((c - reach, c - guard), (c + guard, c + reach)):
            lo, up = max(lo, 0), min(up, disp_mm.size - 1)
            if up <= lo:
                continue
            seg = disp_mm[lo : up + 1]
            loc, _ = signal.find_peaks(seg)
            k = int(loc[np.argmax(seg[loc])]) if loc.size else int(np.argmax(seg))
            times.append((lo + k) / fs_hz)
    return np.unique(np.asarray(times))


def find_axles_and_bogies(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    *,
    impact_times_s: np.ndarray | None = None,
    impact_strength: np.ndarray | None = None,
    wheelbase_range_m: tuple[float, float] = DEFAULT_WHEELBASE_RANGE_M,
    merge_m: float = 1.2,
    min_load_fraction: float = 0.15,
    strong_fraction: float = 0.5,
    max_axle_gap_m: float = 20.0,
    edge_guard_s: float = 0.015,
    axle_window_m: float = 1.25,
    lag_search_m: float = 0.8,
) -> AxleDetection:
    """Find every axle (time and displacement maximum), the bogies and the last bogie.

    Parameters
    ----------
    disp_mm : ndarray, shape (n,)
        Reconstructed sleeper displacement, mm, positive down.
    fs_hz : float
        Sample rate, Hz.
    speed_mps : float
        Train speed, m/s.
    impact_times_s : ndarray or None
        Wheel impact times from the acceleration (``impacts.find_wheel_impacts``), s from the
        first sample. ``None`` or empty: paper 4.4 low-pass method (flag
        ``"axles_from_displacement"``).
    impact_strength : ndarray or None
        Strength of each impact (e.g. ``impacts.impact_envelope`` at its time, g). With it,
        secondary bursts much weaker than a neighbouring impact are dropped first
        (:func:`drop_weak_bursts`, flag ``"weak_bursts_dropped"``).
    wheelbase_range_m : (float, float)
        Plausible axle spacing inside a bogie, m.
    merge_m : float
        Impacts within this travel distance are one wheel, m (below the shortest wheelbase,
        1.8 m, with room for a speed error; wheels often burst 0.6 m before and after).
    min_load_fraction : float
        A wheel event without a partner at a plausible wheelbase counts only if the
        displacement under it reaches this fraction of the 90th percentile of the paired
        events (rejects impacts in the unloaded gaps).
    strong_fraction, max_axle_gap_m : float
        Within a wheelbase of the recording's ends (with ``impact_strength``) a lone event
        counts instead if its strength reaches this fraction of the paired events' median and
        another event is within ``max_axle_gap_m`` (longest axle gap inside a train, m), and
        it is not within ``edge_guard_s`` of the ends (filter ringing at the edges, s).
    axle_window_m : float
        Half-window in which an axle's displacement maximum is searched, m.
    lag_search_m : float
        Half-window used to estimate the impact-to-maximum lag, m.

    Returns
    -------
    AxleDetection
    """
    disp_mm = np.asarray(disp_mm, dtype=float)
    flags: list[str] = []
    lag_s = 0.0
    n = disp_mm.size
    duration_s = n / fs_hz
    events, strength = _impacts_in_recording(impact_times_s, impact_strength, duration_s)
    if strength is not None and events.size:
        events, strength = _without_weak_bursts(events, strength, speed_mps, flags)
    if events.size:
        method = "impacts"
        raw_events = events
        events, strength = _wheel_events(events, strength, speed_mps, merge_m)
        # Impacts in pairs at a plausible wheelbase are wheels of a bogie. A lone impact (noise
        # in an unloaded gap, or an axle whose partner is outside the recording) counts only
        # if the sleeper is loaded under it.
        in_pair = _in_bogie_pair(events, speed_mps, wheelbase_range_m)
        loaded = _loaded_events(
            events, in_pair, disp_mm, fs_hz, speed_mps, min_load_fraction, lag_search_m
        )
        if strength is not None and np.any(in_pair):
            loaded = _with_lone_edge_wheels(
                loaded,
                events,
                strength,
                in_pair,
                speed_mps,
                duration_s,
                wheelbase_range_m,
                strong_fraction=strong_fraction,
                max_axle_gap_m=max_axle_gap_m,
                edge_guard_s=edge_guard_s,
            )
        if np.any(~loaded):
            flags.append("impacts_without_load")
        events = events[loaded]
        if events.size:
            lag_s = impact_lag(disp_mm, fs_hz, speed_mps, events, lag_search_m)
        centres, lag_s = _one_burst_per_wheel(
            events + lag_s, lag_s, raw_events, disp_mm, fs_hz, speed_mps, wheelbase_range_m, flags
        )
    else:
        method = "displacement"
        flags.append("axles_from_displacement")
        centres = _axles_from_displacement(disp_mm, fs_hz, speed_mps, wheelbase_range_m)

    centres = _distinct_centres(centres, n, fs_hz, speed_mps, merge_m)
    _, axle_d = axle_maxima(disp_mm, fs_hz, speed_mps, centres, window_m=axle_window_m)
    # The axle's time is its passage over the sensor (lagged impact), not the argmax: under a
    # short bogie on soft support the two basins merge and the argmax sits between the axles.
    axle_t = centres

    groups = pair_bogies(axle_t, speed_mps, wheelbase_range_m)
    bogie_t = np.array([float(np.mean(axle_t[list(g)])) for g in groups])
    bogie_d = _bogie_maxima(disp_mm, fs_hz, axle_t, axle_d, groups)
    flags += _pairing_flags(axle_t.size, groups)
    return AxleDetection(
        axle_times_s=axle_t,
        axle_disp_mm=axle_d,
        bogie_times_s=bogie_t,
        bogie_max_disp_mm=bogie_d,
        bogie_axles=groups,
        last_bogie=len(groups) - 1 if groups else None,
        method=method,
        impact_lag_s=lag_s,
        flags=flags,
    )


def _impacts_in_recording(
    impact_times_s: np.ndarray | None, impact_strength: np.ndarray | None, duration_s: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """The impacts inside the recording ``[0, duration_s)``: times (s) and strengths (or None)."""
    events = (
        np.empty(0) if impact_times_s is None else np.asarray(impact_times_s, dtype=float).ravel()
    )
    inside = (events >= 0) & (events < duration_s)
    strength = None
    if impact_strength is not None:
        strength = np.asarray(impact_strength, dtype=float).ravel()[inside]
    return events[inside], strength


def _without_weak_bursts(
    events_s: np.ndarray, strength: np.ndarray, speed_mps: float, flags: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Step 1: the impacts (s) and strengths left after :func:`drop_weak_bursts` (flagged)."""
    kept = drop_weak_bursts(events_s, strength, speed_mps)
    if kept.size < events_s.size:
        flags.append("weak_bursts_dropped")
    return events_s[np.isin(events_s, kept)], strength[np.isin(events_s, kept)]


def _wheel_events(
    events_s: np.ndarray, strength: np.ndarray | None, speed_mps: float, merge_m: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Step 2: one event per wheel from impacts closer than ``merge_m`` of travel.

    Without strengths the first impact of each wheel is kept (:func:`merge_impacts`); with
    them the strongest, whose time (s) and strength are returned.
    """
    merged = merge_impacts(events_s, speed_mps, merge_m)
    if strength is None:
        return merged, None
    # A wheel event is its strongest burst: time and strength.
    order = np.argsort(events_s)
    ev_sorted, st_sorted = events_s[order], strength[order]
    cluster = np.searchsorted(merged, ev_sorted, side="right") - 1
    best = [np.flatnonzero(cluster == i)[np.argmax(st_sorted[cluster == i])]
            for i in range(merged.size)]  # fmt: skip
    return ev_sorted[best], st_sorted[best]


def _in_bogie_pair(
    events_s: np.ndarray, speed_mps: float, wheelbase_range_m: tuple[float, float]
) -> np.ndarray:
    """Step 3: which wheel events pair with a neighbour at a plausible wheelbase (bool mask)."""
    in_pair = np.zeros(events_s.size, dtype=bool)
    for g in pair_bogies(events_s, speed_mps, wheelbase_range_m):
        in_pair[list(g)] = True
    return in_pair


def _loaded_events(
    events_s: np.ndarray,
    in_pair: np.ndarray,
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    min_load_fraction: float,
    window_m: float,
) -> np.ndarray:
    """Step 3: paired wheel events, and lone ones under which the sleeper is loaded (bool mask).

    Loaded: the displacement maximum within ``window_m`` (m) reaches ``min_load_fraction`` of
    the 90th percentile of the paired events' maxima (of all events when none is paired).
    """
    _, wide_d = axle_maxima(
        disp_mm, fs_hz, speed_mps, events_s, window_m=window_m, spacing_fraction=0.45
    )
    ref_d = wide_d[in_pair] if np.any(in_pair) else wide_d
    ref = float(np.percentile(ref_d, 90)) if ref_d.size else 0.0
    return in_pair | (wide_d >= min_load_fraction * ref) if ref > 0 else in_pair


def _with_lone_edge_wheels(
    loaded: np.ndarray,
    events_s: np.ndarray,
    strength: np.ndarray,
    in_pair: np.ndarray,
    speed_mps: float,
    duration_s: float,
    wheelbase_range_m: tuple[float, float],
    *,
    strong_fraction: float,
    max_axle_gap_m: float,
    edge_guard_s: float,
) -> np.ndarray:
    """Step 3 at the recording's edges: ``loaded`` with the lone events there decided anew.

    A lone wheel at the recording's edge whose partner would be outside it (e.g. cut with the
    wake-up transient) counts if it hits like the paired wheels (``strong_fraction`` of their
    median strength) and the train follows within one car's axle gap (``max_axle_gap_m``, m),
    unless it is within ``edge_guard_s`` (s) of the ends. The displacement is least reliable
    at the edges, so there this rule replaces the load test.
    """
    reach_s = wheelbase_range_m[1] / speed_mps
    at_edge = (events_s < reach_s) | (events_s > duration_s - reach_s)
    gaps = np.abs(events_s[:, None] - events_s[None, :])
    np.fill_diagonal(gaps, np.inf)
    in_train = gaps.min(axis=1) <= max_axle_gap_m / speed_mps
    strong = strength >= strong_fraction * float(np.median(strength[in_pair]))
    # ... but not within the first/last ms: the impact detector's high-pass rings there when
    # a recording starts or ends loaded.
    clear = (events_s >= edge_guard_s) & (events_s <= duration_s - edge_guard_s)
    edge_ok = strong & in_train & clear
    return np.where(at_edge & ~in_pair, edge_ok, loaded)


def _one_burst_per_wheel(
    centres_s: np.ndarray,
    lag_s: float,
    raw_events_s: np.ndarray,
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    wheelbase_range_m: tuple[float, float],
    flags: list[str],
) -> tuple[np.ndarray, float]:
    """Step 5: the axle centres (s) and lag (s), by :func:`comb_select` if that pairs better.

    Several bursts per wheel (voided sleepers) leave many axles without a partner: then one
    burst per wheel is chosen among all impacts ``raw_events_s`` by a common lag (flagged).
    """
    n_paired = sum(len(g) for g in pair_bogies(centres_s, speed_mps, wheelbase_range_m))
    if centres_s.size - n_paired > max(1, 0.1 * centres_s.size):
        alt, alt_lag = comb_select(raw_events_s, disp_mm, fs_hz, speed_mps, wheelbase_range_m)
        alt_paired = sum(len(g) for g in pair_bogies(alt, speed_mps, wheelbase_range_m))
        if alt.size - alt_paired < centres_s.size - n_paired and alt_paired >= 0.8 * n_paired:
            flags.append("several_bursts_per_wheel")
            return alt, alt_lag
    return centres_s, lag_s


def _distinct_centres(
    centres_s: np.ndarray, n: int, fs_hz: float, speed_mps: float, merge_m: float
) -> np.ndarray:
    """Axle centres (s) sorted, inside the ``n`` samples, one per ``merge_m`` of travel."""
    centres_s = np.sort(np.clip(centres_s, 0.0, (n - 1) / fs_hz))
    # Two events closer than the merge distance after the lag shift are one wheel.
    if centres_s.size > 1:
        distinct = np.concatenate([[True], np.diff(centres_s) > merge_m / speed_mps])
        centres_s = centres_s[distinct]
    return centres_s


def _bogie_maxima(
    disp_mm: np.ndarray,
    fs_hz: float,
    axle_times_s: np.ndarray,
    axle_disp_mm: np.ndarray,
    groups: list[tuple[int, ...]],
) -> np.ndarray:
    """Step 6: maximum displacement of each bogie, mm.

    Its axles' maxima and everything between its first and last axle.
    """
    out = []
    for g in groups:
        first, last = int(axle_times_s[g[0]] * fs_hz), int(axle_times_s[g[-1]] * fs_hz)
        between = float(np.max(disp_mm[first : last + 1]))
        out.append(max(float(np.max(axle_disp_mm[list(g)])), between))
    return np.array(out)


def _pairing_flags(n_axles: int, groups: list[tuple[int, ...]]) -> list[str]:
    """``"no_axles"``, ``"no_bogies"`` or ``"unpaired_axles"`` (at most one), or none."""
    paired = sum(len(g) for g in groups)
    if n_axles == 0:
        return ["no_axles"]
    if not groups:
        return ["no_bogies"]
    if paired < n_axles:
        return ["unpaired_axles"]
    return []
