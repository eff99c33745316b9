"""Wheel-impact and void-burst detection (app/processing/impacts.py) against a plain reference.

The module evaluates its filters only where they are needed (exact states at the bursts, peak
search on the samples above the threshold, median by selection); the reference below is the
straightforward version it replaced: whole-record ``sosfiltfilt``, ``np.median``,
``find_peaks``, and every burst's band strengths on its own excerpt padded by 10 periods of the
lowest band edge. Wheel times, void times and wheel strengths must be identical; the band
strengths agree to ~1e-9 (the reference's own padding transient is ~1e-10).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal
from scipy.ndimage import uniform_filter1d

from app.processing import impacts
from app.processing import synthetic as syn

# ---------------------------------------------------------------------------------------------
# Reference implementation (the code before the fast path), kept deliberately plain
# ---------------------------------------------------------------------------------------------


def _ref_envelope(a: np.ndarray, fs: float, highpass_hz: float = 100.0) -> np.ndarray:
    sos = signal.butter(2, min(highpass_hz / (fs / 2.0), 0.9), btype="highpass", output="sos")
    hp = signal.sosfiltfilt(sos, a - np.mean(a))
    env = uniform_filter1d(hp * hp, size=max(1, round(0.004 * fs)), mode="nearest")
    return np.sqrt(np.maximum(env, 0.0))


def _ref_bands(a: np.ndarray, fs: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = a - np.mean(a)
    nyq = fs / 2.0
    m, half = max(1, round(0.004 * fs)), max(1, round(0.005 * fs))
    pad = max(round(10.0 / 100.0 * fs), 4 * m)
    sos_lo = signal.butter(2, [100.0 / nyq, min(250.0 / nyq, 0.9)], btype="bandpass", output="sos")
    sos_hi = signal.butter(2, min(300.0 / nyq, 0.9), btype="highpass", output="sos")
    high, low = np.zeros(t.size), np.zeros(t.size)
    for i, ti in enumerate(t):
        c = round(ti * fs)
        lo_i, hi_i = max(0, c - half - pad), min(a.size, c + half + pad + 1)
        seg = a[lo_i:hi_i]
        w = slice(max(0, c - half - lo_i), min(seg.size, c + half + 1 - lo_i))
        e_lo = uniform_filter1d(signal.sosfiltfilt(sos_lo, seg) ** 2, size=m, mode="nearest")[w]
        e_hi = uniform_filter1d(signal.sosfiltfilt(sos_hi, seg) ** 2, size=m, mode="nearest")[w]
        low[i], high[i] = np.sqrt(e_lo.max()), np.sqrt(e_hi.max())
    return high, low


def _ref_bursts(acc: np.ndarray, fs: float):
    a = np.asarray(acc, dtype=float)
    env = _ref_envelope(a, fs)
    floor = float(np.median(env))
    dist = round(0.015 * fs)
    peaks, props = signal.find_peaks(env, height=4.0 * floor, distance=dist)
    if peaks.size == 0:
        t, strength = np.zeros(0), np.zeros(0)
    else:
        h = props["peak_heights"]
        prom = signal.peak_prominences(env, peaks, wlen=4 * dist)[0]
        keep = (h >= 0.08 * float(np.percentile(h, 90))) & (prom >= 0.5 * (h - floor))
        t, strength = peaks[keep] / fs, h[keep]
    high, low = _ref_bands(a, fs, t)
    wheel = high >= low
    if np.any(wheel):
        wheel |= high >= 0.25 * float(np.median(high[wheel]))
    if not np.any(wheel):
        wheel = np.ones(t.size, dtype=bool)
    return t[wheel], t[~wheel], strength[wheel], high, low


def _assert_same(acc: np.ndarray, fs: float) -> impacts.Bursts:
    b = impacts.find_bursts(acc, fs)
    wheels, voids, strength, high, low = _ref_bursts(acc, fs)
    np.testing.assert_array_equal(b.wheel_times_s, wheels)
    np.testing.assert_array_equal(b.void_times_s, voids)
    np.testing.assert_array_equal(b.wheel_strength_g, strength)
    np.testing.assert_allclose(b.high_g, high, rtol=1e-7, atol=0.0)
    np.testing.assert_allclose(b.low_g, low, rtol=1e-7, atol=0.0)
    np.testing.assert_array_equal(impacts.find_wheel_impacts(acc, fs), wheels)
    return b


# ---------------------------------------------------------------------------------------------
# Passages
# ---------------------------------------------------------------------------------------------

VOIDED = syn.TrackParams(
    ballast_stiffness_mn_m2=10.1, pad="soft", voided_sleepers=3, void_gap_mm=1.32, crossing_seed=2
)


@pytest.mark.parametrize(
    ("train", "speed_mps", "track", "noise", "seed"),
    [
        ("X2", 40.0, syn.TrackParams(), "paper", 3),
        ("regional", 26.0, syn.TrackParams(15.6, "nominal", "trailing", 3, 1.6), "sensor", 3),
        ("freight", 22.6, VOIDED, "paper", 106),
        ("X2", 55.0, syn.TrackParams(30.0, "stiff"), "clean", 1),
    ],
)
def test_bursts_equal_the_reference(
    train: str, speed_mps: float, track: syn.TrackParams, noise: str, seed: int
) -> None:
    nz = {"paper": syn.paper_noise(), "sensor": syn.sensor_noise(), "clean": None}[noise]
    kw = {"cars": 2} if train == "freight" else {}
    p = syn.simulate_passage(train, speed_mps, track=track, noise=nz, seed=seed, **kw)
    b = _assert_same(p.acc_g, p.fs_hz)
    assert b.wheel_times_s.size >= 4
    if track.void_gap_mm > 0 and noise != "clean":
        assert b.void_times_s.size > 0  # the classification is exercised, not only the wheels
    # bursts near both ends of the record take the excerpt path, the others the state path
    n = int(5.0 * p.fs_hz)
    for part in (p.acc_g[:n], p.acc_g[-n // 2 :], p.acc_g[n // 3 : n // 3 + n // 2]):
        _assert_same(part, p.fs_hz)


def test_zero_padded_record_equals_the_reference() -> None:
    # the benchmark pads short passages with zeros to 5 s: over half the record is then zero,
    # the noise floor is zero and every local maximum of the envelope is a candidate peak
    p = syn.simulate_passage("X2", 40.0, noise=syn.paper_noise(), seed=5)
    n = int(5.0 * p.fs_hz)
    a = np.pad(p.acc_g[: n // 3], (0, n - n // 3))
    assert float(np.median(_ref_envelope(a, p.fs_hz))) < 1e-6
    _assert_same(a, p.fs_hz)


def test_impact_envelope_is_the_reference_envelope() -> None:
    p = syn.simulate_passage("regional", 35.0, noise=syn.paper_noise(), seed=2)
    np.testing.assert_array_equal(
        impacts.impact_envelope(p.acc_g, p.fs_hz), _ref_envelope(p.acc_g, p.fs_hz)
    )


def test_band_strengths_near_and_beyond_the_ends() -> None:
    p = syn.simulate_passage("X2", 40.0, noise=syn.paper_noise(), seed=7)
    fs, dur = p.fs_hz, p.acc_g.size / p.fs_hz
    t = np.array([0.001, 0.05, 0.12, 0.2, dur / 2, dur - 0.2, dur - 0.05, dur - 0.001])
    high, low = impacts.burst_band_strengths(p.acc_g, fs, t)
    ref_high, ref_low = _ref_bands(p.acc_g, fs, t)
    np.testing.assert_allclose(high, ref_high, rtol=1e-7)
    np.testing.assert_allclose(low, ref_low, rtol=1e-7)
    assert np.all(high > 0) and np.all(low > 0)
    # times outside the record have no strength (the reference has no excerpt for them)
    high, low = impacts.burst_band_strengths(p.acc_g, fs, np.array([-1.0, dur + 1.0, dur / 2]))
    assert high[0] == low[0] == high[1] == low[1] == 0.0
    assert high[2] == pytest.approx(ref_high[4], rel=1e-7)


def test_zero_phase_rows_are_the_whole_record_filter() -> None:
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.standard_normal(40_000)) * 0.01 + rng.standard_normal(40_000)
    sos = signal.butter(2, [0.01, 0.025], btype="bandpass", output="sos")
    k = impacts._state_length(sos)
    full = signal.sosfiltfilt(sos, x)
    start = np.array([k, 9_000, 20_000, x.size - k - 300])
    spans = np.lib.stride_tricks.sliding_window_view(x, 2 * k + 300)[start - k]
    rows = impacts._zero_phase_rows(sos, k, spans, 300)
    for r, s in zip(rows, start, strict=True):
        np.testing.assert_allclose(r, full[s : s + 300], rtol=0, atol=1e-10 * np.abs(full).max())


def test_peak_search_equals_scipy(monkeypatch) -> None:
    rng = np.random.default_rng(0)
    fallback = []
    real_find_peaks = signal.find_peaks

    def counted(*args, **kw):  # type: ignore[no-untyped-def]
        fallback.append(1)
        return real_find_peaks(*args, **kw)

    fast = 0
    for trial in range(400):
        n = int(rng.integers(3, 3000))
        x = rng.standard_normal(n)
        if trial % 4 == 1:
            x = uniform_filter1d(np.abs(x), int(rng.integers(1, 60)))
        elif trial % 4 == 2:
            x = np.round(x * 2.0) / 2.0  # plateaus and equal heights (scipy's own search)
        elif trial % 4 == 3:
            x = np.where(rng.random(n) < 0.3, 0.0, np.abs(x))
            x[n // 2 :] = 0.0
        if trial % 8 < 4:  # low thresholds: many samples above, mostly the fallback
            height = float(rng.choice([-1.0, 0.0, np.quantile(x, rng.random())]))
        else:  # high thresholds, as on impact envelopes: the fast path
            height = float(np.quantile(x, 0.8 + 0.19 * rng.random()))
        distance = int(rng.integers(1, 400))
        expected = real_find_peaks(x, height=height, distance=distance)[0]
        fallback.clear()
        with monkeypatch.context() as m:
            m.setattr(impacts.signal, "find_peaks", counted)
            got = impacts._find_peaks(x, height, distance)
        fast += not fallback
        np.testing.assert_array_equal(got, expected)
    assert fast >= 100, f"only {fast} of 400 trials took the fast path"


def test_median_equals_numpy() -> None:
    rng = np.random.default_rng(1)
    cases = [rng.standard_normal(n) for n in (1, 2, 5, 4096, 4097, 100_000, 100_001)]
    cases += [np.zeros(50_000), np.r_[np.zeros(60_000), rng.random(40_000)]]
    cases += [np.round(rng.standard_normal(30_000), 1), np.sort(rng.random(20_000))]
    for x in cases:
        assert impacts._median(x) == float(np.median(x))
    x = rng.random(10_000)
    x[123] = np.nan
    assert np.isnan(impacts._median(x))


def test_zero_phase_span_of_a_short_record_is_scipys_bitwise() -> None:
    # a record within k samples of both ends: the span is sosfiltfilt of the whole record
    rng = np.random.default_rng(2)
    for sos in (
        signal.butter(2, [0.01, 0.025], btype="bandpass", output="sos"),
        signal.butter(2, 0.03, btype="highpass", output="sos"),
    ):
        k = impacts._state_length(sos)
        for n in (16, 700, min(9_000, k)):
            x = np.cumsum(rng.standard_normal(n))
            np.testing.assert_array_equal(
                impacts._zero_phase_span(sos, k, x, 3, n - 3), signal.sosfiltfilt(sos, x)[3 : n - 3]
            )


def test_zero_phase_span_is_the_whole_record_filter() -> None:
    rng = np.random.default_rng(6)
    x = np.cumsum(rng.standard_normal(30_000)) * 0.01 + rng.standard_normal(30_000)
    for sos in (
        signal.butter(2, [0.01, 0.025], btype="bandpass", output="sos"),
        signal.butter(2, 0.03, btype="highpass", output="sos"),
    ):
        k = impacts._state_length(sos)
        full = signal.sosfiltfilt(sos, x)
        for lo, hi in ((0, 500), (10, 400), (20_000, 30_000), (28_000, 29_990), (5_000, 9_000)):
            np.testing.assert_allclose(
                impacts._zero_phase_span(sos, k, x, lo, hi),
                full[lo:hi],
                rtol=0,
                atol=1e-10 * np.abs(full).max(),
            )


def test_without_scipys_compiled_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    # the private in-place sosfilt kernel may be missing in another scipy: the public sosfilt
    # then gives the same results
    nz = syn.paper_noise()
    p = syn.simulate_passage("freight", 22.6, track=VOIDED, noise=nz, seed=106, cars=2)
    fast = impacts.find_bursts(p.acc_g, p.fs_hz)
    monkeypatch.setattr(impacts, "_kernel", lambda: None)
    b = _assert_same(p.acc_g, p.fs_hz)
    np.testing.assert_array_equal(b.high_g, fast.high_g)
    np.testing.assert_array_equal(b.low_g, fast.low_g)
    assert impacts._kernel() is None


def test_long_record_equals_the_reference() -> None:
    # over 256 bursts: the band strengths go through their excerpts in chunks
    ps = [
        syn.simulate_passage("freight", 40.0, noise=syn.paper_noise(), seed=s, cars=20)
        for s in range(4)
    ]
    b = _assert_same(np.concatenate([p.acc_g for p in ps]), ps[0].fs_hz)
    assert b.wheel_times_s.size > 256
