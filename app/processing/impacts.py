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

Cost (a 5 s / 20 kHz record: ~2.5 ms, from ~7 ms): the envelope is the whole-record zero-phase
high-pass, bitwise as before, since its median is the noise floor. Everything else is evaluated
only where it is needed, with the same results: peaks among the samples above the threshold,
the median by selection within a bracket, and the band strengths from the exact filter states
at each burst instead of filtering long padded excerpts (:func:`_zero_phase_rows`). The tests
(tests/processing/test_impacts.py) compare with a plain reference implementation.
"""

from __future__ import annotations

from collections.abc import Callable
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
    return _envelope(np.asarray(acc_g, dtype=np.float64), fs_hz, highpass_hz, window_s)[0]


class _Centred:
    """The mean-free record ``acc - mean``, computed slice by slice where it is read (the same
    values as the whole array, without a record-sized copy)."""

    def __init__(self, acc: np.ndarray, mean: float) -> None:
        self.acc, self.mean, self.size = acc, mean, acc.size

    def __getitem__(self, index: int | slice) -> np.ndarray:
        return self.acc[index] - self.mean


def _envelope(
    acc: np.ndarray, fs_hz: float, highpass_hz: float, window_s: float
) -> tuple[np.ndarray, _Centred]:
    """:func:`impact_envelope` of ``acc``, and the mean-free record.

    The 2nd-order high-pass runs forwards and backwards (4th-order magnitude, zero phase, half
    the cost) as ``scipy.signal.sosfiltfilt`` does it (odd padding of the default length, the
    same two ``sosfilt`` passes, so bitwise its result), on a buffer that holds the padding and
    the centred record (one pass and one record-sized array fewer than sosfiltfilt's way, which
    matters when the record is no longer in the cache). Not ``lfilter``: ~20 % faster but it
    adds the terms in another order, ~1e-14 relative, except where a zero-padded record decays
    towards zero, which it takes to exactly zero where sosfilt leaves ~1e-7 g: the median noise
    floor of a record more than half zeros moved.
    """
    wn = min(highpass_hz / (fs_hz / 2.0), 0.9)
    sos = _highpass_sos(float(wn))
    # sosfiltfilt's default padding: 3 x (2 n_sections + 1 - trailing zero coefficients)
    ntaps = 3 - min(int(sos[0, 2] == 0), int(sos[0, 5] == 0))
    n, edge, mean = acc.size, 3 * ntaps, np.mean(acc)
    ext = np.empty(n + 2 * edge)
    a = ext[edge : edge + n]
    np.subtract(acc, mean, out=a)
    if n <= edge:
        signal.sosfiltfilt(sos, a)  # raises for too short a record, as it always did
    ext[:edge] = 2 * a[0] - a[edge:0:-1]
    ext[edge + n :] = 2 * a[-1] - a[-2 : -edge - 2 : -1]
    zi = _sosfilt_zi(sos)
    y = ext
    _sosfilt_inplace(sos, y, zi * y[0])
    y2 = y[::-1].copy()
    _sosfilt_inplace(sos, y2, zi * y2[0])
    hp = y2[-edge - 1 : edge - 1 : -1]
    m = max(1, round(window_s * fs_hz))
    np.multiply(hp, hp, out=hp)
    env = uniform_filter1d(hp, size=m, mode="nearest", output=y[:n])  # y is free again
    np.maximum(env, 0.0, out=env)
    return np.sqrt(env, out=env), _Centred(acc, mean)


def _sosfilt_inplace(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt`` along the last axis of ``x`` (1-D or 2-D, C-contiguous float64),
    in place, from the states ``zi`` ((n_sec, 2), or (rows, 2 n_sec) for rows); returns the
    final states in the same layout.

    Calls scipy's compiled kernel directly when it is there and gives sosfilt's result
    bitwise (checked once): the public wrapper copies, validates and moves axes, ~0.2 ms a
    call on a 5 s record that is no longer in the cache. Otherwise the public sosfilt.
    """
    n_sec = sos.shape[0]
    rows = x.reshape(-1, x.shape[-1])
    z = np.array(zi, dtype=np.float64).reshape(rows.shape[0], n_sec, 2)
    if _kernel() is not None:
        _kernel()(sos, rows, z)
    else:
        y, zf = signal.sosfilt(sos, rows, axis=-1, zi=z.transpose(1, 0, 2))
        rows[...] = y
        z = zf.transpose(1, 0, 2)
    return z.reshape(np.shape(zi))


@lru_cache(maxsize=1)
def _kernel() -> Callable[..., None] | None:
    """scipy's in-place sosfilt kernel (private: ``scipy.signal._sosfilt._sosfilt``), or None if
    it is missing or does not reproduce the public sosfilt bitwise on a test signal."""
    try:
        from scipy.signal._sosfilt import _sosfilt as kernel

        rng = np.random.default_rng(0)
        sos = signal.butter(4, [0.05, 0.3], btype="bandpass", output="sos")
        x, zi = rng.standard_normal((3, 64)), rng.standard_normal((3, sos.shape[0], 2))
        y, zf = x.copy(), zi.copy()
        kernel(sos, y, zf)
        y_ref, zf_ref = signal.sosfilt(sos, x, axis=-1, zi=zi.transpose(1, 0, 2))
        if np.array_equal(y, y_ref) and np.array_equal(zf, zf_ref.transpose(1, 0, 2)):
            return kernel
    except Exception:  # any incompatibility: the public function
        pass
    return None


def _sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi``, cached per section array (the ones of this module are)."""
    return _sosfilt_zi_cached(sos.tobytes(), sos.shape[0])


@lru_cache(maxsize=8)
def _sosfilt_zi_cached(key: bytes, n_sec: int) -> np.ndarray:
    return signal.sosfilt_zi(np.frombuffer(key).reshape(n_sec, 6))


@lru_cache(maxsize=8)
def _highpass_sos(wn: float) -> np.ndarray:
    """2nd-order Butterworth high-pass sections, cached (scipy's sosfilt wants a writable array;
    it does not modify it). Designing them costs as much as a filter pass over a short record."""
    return signal.butter(2, wn, btype="highpass", output="sos")


def _median(x: np.ndarray) -> float:
    """``np.median(x)`` of a 1-D array, exactly, by selecting within a bracket.

    The bracket is the middle 1/16 of the ranks of every 16th sample (on the validation sets'
    480 envelopes it always held the middle ranks with 1/64); counting the samples below and
    above it and partitioning only those inside (~6 %) costs about half of ``np.median``'s
    partition of the whole record. Falls back to ``np.median`` if the bracket misses the
    middle ranks; NaN gives NaN, as with ``np.median``.
    """
    n = x.size
    if n < 4096:
        return float(np.median(x))
    sub = x[::16]
    k = sub.size
    ranks = (k // 2 - k // 32, k // 2 + k // 32)
    sub = np.partition(sub, ranks)
    lo_v, hi_v = sub[ranks[0]], sub[ranks[1]]
    below, above = x < lo_v, x > hi_v
    n_lo = int(np.count_nonzero(below))
    np.logical_or(below, above, out=below)
    inside = x[~below]
    r1, r2 = (n - 1) // 2 - n_lo, n // 2 - n_lo
    if r1 < 0 or r2 >= inside.size:
        return float(np.median(x))
    if lo_v == hi_v and np.count_nonzero(inside == lo_v) == inside.size:
        return float(lo_v)  # all inside are equal (a floor of zeros)
    part = np.partition(inside, (r1, r2, -1))
    if np.isnan(part[-1]):  # a NaN is never below nor above: it is inside, sorted last
        return float("nan")
    return float((part[r1] + part[r2]) / 2.0) if r1 != r2 else float(part[r1])


def _find_peaks(env: np.ndarray, height: float, distance: int) -> np.ndarray:
    """``scipy.signal.find_peaks(env, height=height, distance=distance)[0]``, same peaks.

    Only samples at or above ``height`` can be peaks, so the local-maximum test runs on those
    alone (scipy's scans the whole record), and those peaks go through scipy's distance
    selection in Python.
    """
    n = env.size
    idx = np.flatnonzero(env >= height)
    if idx.size > n // 4:  # (2-13 % on the validation sets) a floor near zero: no gain here
        return signal.find_peaks(env, height=height, distance=distance)[0]
    idx = idx[(idx > 0) & (idx < n - 1)]
    if idx.size == 0:
        return idx
    h, left, right = env[idx], env[idx - 1], env[idx + 1]
    peaks = idx[(left < h) & (right < h)]
    if peaks.size > max(2000, n // 50) or np.any(h == left) or np.any(h == right):
        # A plateau (whose peak scipy puts at its middle) or very many peaks: scipy's own
        # compiled scan and selection (~4 ns a sample; the loop below takes ~0.25 us a peak,
        # and the validation sets' 5 s records have 24-880 peaks above the threshold).
        return signal.find_peaks(env, height=height, distance=distance)[0]
    if peaks.size < 2 or distance <= 1:
        return peaks
    # scipy's _select_by_peak_distance: from the highest peak (np.argsort order) down, drop the
    # peaks closer than `distance` to a kept one.
    pk = peaks.tolist()
    keep = [True] * len(pk)
    for j in np.argsort(env[peaks])[::-1].tolist():
        if not keep[j]:
            continue
        k = j - 1
        while k >= 0 and pk[j] - pk[k] < distance:
            keep[k] = False
            k -= 1
        k = j + 1
        while k < len(pk) and pk[k] - pk[j] < distance:
            keep[k] = False
            k += 1
    return peaks[np.array(keep)]


def _candidate_bursts(
    env: np.ndarray,
    fs_hz: float,
    *,
    min_separation_s: float,
    snr: float,
    rel_height: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of the impact envelope ``env`` that stand out of the noise (wheels and void bursts).

    Returns their times, s, and the envelope at each, g.
    """
    floor = _median(env)
    dist = max(1, round(min_separation_s * fs_hz))
    peaks = _find_peaks(env, snr * floor, dist)
    if peaks.size == 0:
        return np.zeros(0), np.zeros(0)
    h = env[peaks]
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

    Notes
    -----
    The zero-phase filters are those of the whole record (``sosfiltfilt``), evaluated only
    where the envelopes are needed: around each burst, from the exact filter states there
    (:func:`_zero_phase_rows`); the bursts near either end of the record share one stretch from
    that end (:func:`_zero_phase_span`): within ~1e-12 of filtering the whole record. Filtering
    every burst on its own excerpt padded by 10 periods of the lowest band edge (the former way)
    is within ~1e-9 of both at the default bands (4e-8 on clean records, whose low band is
    tiny); a narrower low band rings longer than that padding (150-250 Hz: 3e-5).
    """
    a = np.asarray(acc_g, dtype=np.float64)
    return _band_strengths(
        _Centred(a, np.mean(a)),
        fs_hz,
        np.asarray(times_s, dtype=np.float64),
        highpass_hz=highpass_hz,
        low_band_top_hz=low_band_top_hz,
        split_hz=split_hz,
        window_s=window_s,
        search_s=search_s,
    )


def _band_strengths(
    a: _Centred,
    fs_hz: float,
    t: np.ndarray,
    *,
    highpass_hz: float = 100.0,
    low_band_top_hz: float = 250.0,
    split_hz: float = 300.0,
    window_s: float = 0.004,
    search_s: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`burst_band_strengths` of the mean-free record ``a``."""
    high, low = np.zeros(t.size), np.zeros(t.size)
    if t.size == 0 or a.size < 16:
        return high, low
    nyq = fs_hz / 2.0
    m = max(1, round(window_s * fs_hz))
    half = max(1, round(search_s * fs_hz))
    sos_lo = _band_sos(highpass_hz / nyq, min(low_band_top_hz / nyq, 0.9))
    sos_hi = _highpass_sos(min(split_hz / nyq, 0.9))
    centres = np.rint(t * fs_hz).astype(np.int64)  # round(), half to even, as before
    # The envelope maximum within +-half of a burst needs the filtered signal on this region:
    start = centres - half - m // 2
    length = 2 * half + m
    k_lo, k_hi = _state_length(sos_lo), _state_length(sos_hi)
    k = max(k_lo, k_hi)
    inner = (start - k >= 0) & (start + length + k <= a.size)
    cols = slice(m // 2, m // 2 + 2 * half + 1)
    rows = np.flatnonzero(inner)
    if rows.size:
        windows = np.lib.stride_tricks.sliding_window_view(a.acc, 2 * k + length)
    for chunk in range(0, rows.size, 256):  # ~12 MB of excerpts at a time on long records
        sel = rows[chunk : chunk + 256]
        spans = windows[start[sel] - k]
        spans -= a.mean  # (a gathered copy) now of the mean-free record
        for sos, kk, out in ((sos_lo, k_lo, low), (sos_hi, k_hi, high)):
            f = _zero_phase_rows(sos, kk, spans, length)
            np.multiply(f, f, out=f)
            e = uniform_filter1d(f, size=m, axis=-1, mode="nearest")[:, cols]
            out[sel] = np.sqrt(e.max(axis=1))
    # Near either end of the record: the bursts there share one stretch from that end to the
    # last (first) of their windows, filtered with sosfiltfilt's end padding at the end and
    # from the exact state at the other side.
    head = ~inner & (start - k < 0)
    for group in (head, ~inner & ~head):
        if not np.any(group):
            continue
        c = centres[group]
        lo_i = 0 if group is head else max(0, int(c.min()) - half - m // 2)
        hi_i = min(a.size, int(c.max()) + half + m) if group is head else a.size
        w_lo = np.maximum(0, c - half - lo_i)
        w_hi = np.minimum(hi_i - lo_i, c + half + 1 - lo_i)
        ok = w_lo < w_hi  # times given outside the record keep zero strengths
        if hi_i - lo_i < 1 or not np.any(ok):
            continue
        rows = np.flatnonzero(group)[ok]
        for sos, kk, out in ((sos_lo, k_lo, low), (sos_hi, k_hi, high)):
            f = _zero_phase_span(sos, kk, a, lo_i, hi_i)
            e = uniform_filter1d(f * f, size=m, mode="nearest")
            out[rows] = [np.sqrt(e[i:j].max()) for i, j in zip(w_lo[ok], w_hi[ok], strict=True)]
    return high, low


def _state_length(sos: np.ndarray) -> int:
    """Samples after which the slowest pole of ``sos`` has decayed below 1e-13 (cached)."""
    return _state_length_cached(sos.tobytes(), sos.shape[0])


@lru_cache(maxsize=8)
def _state_length_cached(key: bytes, n_sec: int) -> int:
    sos = np.frombuffer(key).reshape(n_sec, 6)
    r = float(np.max(np.abs(signal.sos2zpk(sos)[1])))
    return int(np.ceil(np.log(1e-13) / np.log(r))) if 0.0 < r < 1.0 else 1


def _zero_phase_rows(sos: np.ndarray, k: int, spans: np.ndarray, length: int) -> np.ndarray:
    """``sosfiltfilt(sos, a)`` of a long record ``a`` on short rows of it, from exact states.

    ``spans`` (rows, margin + length + margin) are excerpts of the record, each a row of
    ``length`` samples with ``margin >= k`` samples of record on either side. The forward
    filter's state at the start of a row is a weighted sum of the ``k`` samples before it (the
    filter has forgotten anything older to < 1e-13), and the backward filter's state at the
    end of a row a weighted sum of the forward state there and of the ``k`` samples after it.
    With those states two short passes per row give the filtered record on the row, as if the
    whole record had been filtered (which a long padded excerpt only approximates). Returns
    (rows, length).
    """
    q, p_mat, g = _state_kernels(sos.tobytes(), sos.shape[0], k)
    margin = (spans.shape[1] - length) // 2
    s_f = spans[:, margin - k : margin] @ q  # state before the first sample of each row
    y, s_e = _filter_rows(sos, spans[:, margin : margin + length], s_f)
    # backward state before the last sample of a row (processed in reverse)
    s_b = s_e @ p_mat + spans[:, margin + length : margin + length + k] @ g
    return _filter_rows(sos, y[:, ::-1], s_b)[0][:, ::-1]


def _zero_phase_span(sos: np.ndarray, k: int, a: _Centred, lo: int, hi: int) -> np.ndarray:
    """``sosfiltfilt(sos, a)[lo:hi]`` (whole record ``a``), filtering about ``a[lo:hi]`` only.

    A side that is the end of the record (or within ``k`` samples of it, then extended to it)
    gets sosfiltfilt's odd padding and initial state; a side inside the record the exact state
    from the ``k`` samples beyond it (:func:`_zero_phase_rows`).
    """
    n = a.size
    lo_f, hi_f = (0 if lo < k else lo), (n if hi + k > n else hi)
    if lo_f == 0 and hi_f == n:
        return signal.sosfiltfilt(sos, a[:])[lo:hi]
    q, p_mat, g = _state_kernels(sos.tobytes(), sos.shape[0], k)
    n_sec = sos.shape[0]
    edge = 3 * (2 * n_sec + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))
    zi = _sosfilt_zi(sos)
    pre = 2 * a[0] - a[edge:0:-1] if lo_f == 0 else a[:0]
    post = 2 * a[-1] - a[-2 : -edge - 2 : -1] if hi_f == n else a[:0]
    y = np.concatenate((pre, a[lo_f:hi_f], post))
    s0 = zi * y[0] if lo_f == 0 else (a[lo_f - k : lo_f] @ q).reshape(n_sec, 2)
    zf = _sosfilt_inplace(sos, y, s0)
    # backward state: sosfiltfilt's at the record's end, else from the forward state at the
    # end of the stretch and the k samples after it
    s_b = (
        zi * y[-1] if hi_f == n else (zf.ravel() @ p_mat + a[hi_f : hi_f + k] @ g).reshape(n_sec, 2)
    )
    y = y[::-1].copy()
    _sosfilt_inplace(sos, y, s_b)
    off = pre.size + lo - lo_f
    return y[::-1][off : off + hi - lo]


def _filter_rows(sos: np.ndarray, rows: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sosfilt`` along the rows from the states ``s`` (rows, 2 n_sec); also the final states."""
    y = np.array(rows, dtype=np.float64, order="C")  # a copy: rows are views of the record
    return y, _sosfilt_inplace(sos, y, s)


@lru_cache(maxsize=8)
def _state_kernels(key: bytes, n_sec: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights of the forward and backward filter states of :func:`_zero_phase_rows`.

    The state-space form of sosfilt's cascade (its ``zi`` flattened, n = 2 n_sec states) is
    read off sosfilt itself: s' = A s + b x, y = c s + d x. Returns ``q`` (k, n), with the
    state before sample t = x[t-k:t] @ q; ``p_mat`` (n, n) and ``g`` (k, n), with the backward
    state before sample t (run in reverse) = s_f(t+1) @ p_mat + x[t+1:t+k+1] @ g, where s_f(t+1)
    is the forward state after sample t.
    """
    sos = np.frombuffer(key).reshape(n_sec, 6).copy()
    n = 2 * n_sec

    def step(x0: float, s: np.ndarray) -> tuple[float, np.ndarray]:
        y, zf = signal.sosfilt(sos, np.array([x0]), zi=s.reshape(n_sec, 2))
        return float(y[0]), zf.ravel()

    d, b = step(1.0, np.zeros(n))
    a_mat, c = np.empty((n, n)), np.empty(n)
    for i in range(n):
        c[i], a_mat[:, i] = step(0.0, np.eye(n)[i])
    # q_j = A^(j-1) b and r_j = (A^T)^(j-1) c, j = 1..k
    q_fw, r_fw = _powers(a_mat, b, k), _powers(a_mat.T, c, k)
    h = np.concatenate(([d], q_fw[: k - 1] @ c))  # impulse response h_0 = d, h_j = c A^(j-1) b
    # backward state = sum_j q_j y[t+j]; y[t+j] = r_j . s_f(t+1) + sum_i h_i x[t+j-i]
    p_mat = r_fw.T @ q_fw  # (n, n): s_f @ p_mat = sum_j q_j (r_j . s_f)
    # g[i-1] = sum_{j>=i} q_j h_(j-i): weight of x[t+i]
    g = np.stack(
        [
            signal.correlate(q_fw[:, col], h, mode="full", method="fft")[k - 1 : 2 * k - 1]
            for col in range(n)
        ],
        axis=1,
    )
    return np.ascontiguousarray(q_fw[::-1]), p_mat, g


def _powers(a_mat: np.ndarray, v: np.ndarray, k: int) -> np.ndarray:
    """Rows v, A v, A^2 v, ..., A^(k-1) v, by doubling (log2 k matrix products, not k)."""
    out = np.empty((k, v.size))
    out[0] = v
    m, p = 1, a_mat
    while m < k:
        c = min(m, k - m)
        out[m : m + c] = out[:c] @ p.T  # A^m A^i v
        m, p = 2 * m, p @ p
    return out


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
    acc = np.asarray(acc_g, dtype=np.float64)
    if acc.size < 16:
        t, strength, a = np.zeros(0), np.zeros(0), acc
    else:
        env, a = _envelope(acc, fs_hz, highpass_hz, 0.004)
        t, strength = _candidate_bursts(
            env, fs_hz, min_separation_s=min_separation_s, snr=snr, rel_height=rel_height
        )
    high, low = _band_strengths(a, fs_hz, t, highpass_hz=highpass_hz, split_hz=split_hz)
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
