"""Reconstruction core: FDI exactness, sign, exhaustive search == brute force, masks."""

from __future__ import annotations

import re

import numpy as np
import pytest

from app.processing.at_rest import (
    axle_at_rest_mask,
    paper_at_rest_mask,
    quadratic_detrend,
    segments,
)
from app.processing.reconstruction import (
    G0_MPS2,
    CutoffProblem,
    PaperBaseline,
    SplineBaseline,
    conv_length,
    displacement_spectrum,
    eq11_objective,
    fft_length,
    full_band_conv,
    integrate_acceleration,
    low_bins,
    low_bins_from_conv_spectrum,
    low_sinusoid_sum,
    low_sinusoids_conv_spectrum,
    reconstruct_displacement,
)

FS = 2000.0


def _gauss(t: np.ndarray, t0: float, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian bump (mm) and its exact second derivative (mm/s^2)."""
    u = (t - t0) / s
    g = np.exp(-0.5 * u * u)
    return g, g * (u * u - 1.0) / (s * s)


def _bumps(t: np.ndarray, spec: list[tuple[float, float, float]]):
    d = np.zeros_like(t)
    a = np.zeros_like(t)
    for amp, t0, s in spec:
        g, g2 = _gauss(t, t0, s)
        d += amp * g
        a += amp * g2
    return d, a / (G0_MPS2 * 1000.0)  # mm, g


SIX_AXLES_S = np.array([1.0, 1.07, 1.5, 1.57, 2.6, 2.67])


def _six_axle_record(seed: int, noise_g: float) -> tuple[np.ndarray, np.ndarray]:
    """4 s at FS: three bogies of Gaussian 1 mm bumps plus white noise; (t_s, acc_g)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(4.0 * FS)) / FS
    _d, a_g = _bumps(t, [(1.0, ta, 0.03) for ta in SIX_AXLES_S])
    return t, a_g + rng.normal(0, noise_g, t.size)


def test_fft_length_resolution() -> None:
    assert fft_length(100_000, 20_000.0) == 2**19
    assert fft_length(2_400_000, 20_000.0) == 2**22  # 120 s: next power of two
    for fs in (1000.0, 5000.0, 48_000.0):
        n = fft_length(1000, fs)
        assert fs / n <= 0.04 and fs / (n // 2) > 0.04


def test_fdi_exact_on_analytic_signal() -> None:
    # Zero-area displacement: its acceleration has no quadratic trend and the circular
    # double integral has no offset, so FDI must return it to rounding error.
    t = np.arange(int(4.0 * FS)) / FS
    d, a_g = _bumps(t, [(1.0, 1.3, 0.05), (-0.5, 2.4, 0.06), (-0.4, 3.0, 0.05)])
    rec = integrate_acceleration(a_g, FS, cutoff_hz=0.0)
    assert np.max(np.abs(rec - d)) < 1e-6


def test_highpass_removes_exactly_the_low_bins() -> None:
    t = np.arange(int(4.0 * FS)) / FS
    _d, a_g = _bumps(t, [(1.0, 1.3, 0.05), (-1.0, 2.4, 0.05)])
    n_fft = fft_length(t.size, FS)
    spec = displacement_spectrum(a_g, FS, n_fft)
    cut = 0.5
    hp = integrate_acceleration(a_g, FS, cut)
    # Inside the window, hp = full band minus the sinusoids of bins 1..p (Eq. 8-9).
    diff = integrate_acceleration(a_g, FS, 0.0) - hp
    p = int(np.floor(cut * n_fft / FS))
    k = np.arange(1, p + 1)
    n = np.arange(t.size)
    sinus = (
        (2.0 / n_fft) * spec[1 : p + 1][:, None] * np.exp(2j * np.pi * np.outer(k, n) / n_fft)
    ).real.sum(axis=0)
    assert np.max(np.abs(sinus)) > 1e-3  # the test is not vacuous
    assert np.max(np.abs(diff - sinus)) < 1e-9


def test_positive_down_sign() -> None:
    # A downward (positive) basin has negative acceleration at its centre; the
    # reconstruction must give a positive displacement there.
    t = np.arange(int(4.0 * FS)) / FS
    _d, a_g = _bumps(t, [(1.5, 1.5, 0.04), (1.5, 1.58, 0.04), (1.2, 2.6, 0.04), (1.2, 2.68, 0.04)])
    assert a_g[int(1.5 * FS)] < 0
    for method in ("robust", "paper"):
        r = reconstruct_displacement(
            a_g, FS, 40.0, method=method, axle_times_s=np.array([1.5, 1.58, 2.6, 2.68])
        )
        i = int(np.argmax(np.abs(r.disp_mm)))
        assert r.disp_mm[i] > 0.5
        assert abs(t[i] - 1.54) < 0.1 or abs(t[i] - 2.64) < 0.1


@pytest.mark.parametrize("method", ["robust", "paper"])
def test_exhaustive_equals_brute_force(method: str) -> None:
    t, a_g = _six_axle_record(3, 0.02)
    a_g = a_g + 0.01 * np.sin(np.pi * t / t[-1])
    axles = SIX_AXLES_S
    n_fft = fft_length(t.size, FS)
    spec = displacement_spectrum(a_g, FS, n_fft)
    q = 4
    p_max = int(np.floor(2.0 * n_fft / FS))
    rest = axle_at_rest_mask(t.size, FS, 40.0, axles, basin_half_length_m=4.0)[::q]
    if method == "paper":
        op = PaperBaseline(rest, FS / q, 4.0)
        prob = CutoffProblem(
            spec, n_fft, t.size, FS, q, p_max, op, lambda x, ps: eq11_objective(x, q)
        )
    else:
        op = SplineBaseline(rest, FS / q, 4.0)
        prob = CutoffProblem(
            spec,
            n_fft,
            t.size,
            FS,
            q,
            p_max,
            op,
            lambda x, ps: np.mean(x[..., rest] ** 2, axis=-1) + 1e-4 * ps,
        )
    scores = prob.exhaustive()
    d_full = prob.full_band()
    brute = np.array([prob.candidate(p)[0] for p in range(1, p_max + 1)])
    assert scores.shape == brute.shape == (p_max,)
    np.testing.assert_allclose(scores, brute, rtol=1e-7, atol=1e-12)
    assert int(np.argmin(scores)) == int(np.argmin(brute))
    # Small chunks (several phasor blocks per chunk, a partial last chunk) give the same scores.
    np.testing.assert_allclose(prob.exhaustive(chunk=12), brute, rtol=1e-7, atol=1e-12)
    # The full-rate displacement of any candidate from the exhaustive path is exact too.
    p = p_max // 2
    _, d_brute, _ = prob.candidate(p)
    np.testing.assert_allclose(d_full - prob.sinusoid_sum(p), d_brute, atol=1e-10)
    # Two-stage never beats exhaustive on the same criterion.
    _, j_two, _, _ = prob.two_stage()
    assert scores.min() <= j_two * (1 + 1e-9) + 1e-15  # equal up to rounding


@pytest.mark.parametrize("offset", [0.0, 0.05])
def test_exhaustive_with_lower_bound_finds_the_same_optimum(offset: float) -> None:
    # With a valid lower bound (the score minus a term >= 0) the search solves only the bins
    # that can still win: the same minimum, bin and coarse samples, bit for bit, as scoring
    # every bin, and the bins it scored have exactly the full search's scores.
    t, a_g = _six_axle_record(4, 0.02)
    axles = SIX_AXLES_S
    n_fft = fft_length(t.size, FS)
    spec = displacement_spectrum(a_g, FS, n_fft)
    q, p_max = 4, int(np.floor(4.0 * n_fft / FS))
    rest = axle_at_rest_mask(t.size, FS, 40.0, axles, basin_half_length_m=4.0)[::q]
    ps = np.arange(1, p_max + 1)
    # a decreasing "noise tail" plus an increasing "bias": the optimum is inside the range
    bound = 0.2 / ps + 1e-3 * ps + offset
    prob = CutoffProblem(
        spec,
        n_fft,
        t.size,
        FS,
        q,
        p_max,
        SplineBaseline(rest, FS / q, 4.0),
        lambda x, p: np.mean(x[..., rest] ** 2, axis=-1) + (0.2 / p + 1e-3 * p + offset),
    )
    full = prob.exhaustive()
    coarse_full = prob.best_coarse.copy()
    pruned = prob.exhaustive(lower=bound)
    assert int(np.argmin(pruned)) == int(np.argmin(full))
    assert pruned.min() == full.min()
    np.testing.assert_array_equal(prob.best_coarse, coarse_full)
    scored = np.isfinite(pruned)
    np.testing.assert_array_equal(pruned[scored], full[scored])
    assert np.all(bound[~scored] > full.min())  # only bins that could not win were skipped
    assert 0 < scored.sum() < p_max  # the bound did skip some, not all


def test_masks() -> None:
    n = int(4.0 * FS)
    axles = np.array([1.0, 1.07, 2.0, 2.07])
    rest = axle_at_rest_mask(n, FS, 40.0, axles, basin_half_length_m=4.0)
    for ta in axles:
        lo, hi = int((ta - 0.1) * FS), int((ta + 0.1) * FS)
        assert not rest[lo:hi].any()  # 4 m at 40 m/s = 0.1 s each side
    assert rest[: int(0.85 * FS)].all() and rest[int(1.2 * FS) : int(1.85 * FS)].all()
    assert segments(rest).shape == (3, 2)
    # Paper mask: quiet acceleration between two bursts is at rest.
    t = np.arange(n) / FS
    a = np.zeros(n)
    for ta in axles:
        a += 5.0 * np.exp(-(((t - ta) / 0.005) ** 2))
    pm = paper_at_rest_mask(a, FS, 40.0)
    assert pm[int(0.5 * FS)] and pm[int(1.5 * FS)] and not pm[int(1.0 * FS)]


@pytest.mark.parametrize("n", [8000, 12_345])
def test_convolution_path_pieces_equal_padded_fft(n: int) -> None:
    # The low bins (chirp-z), the full-band output (length ~2T convolution with the cached
    # kernel) and the full-rate low sinusoids (block Taylor series) against the N-point
    # transforms they replace, on a record with a strong low-frequency content.
    rng = np.random.default_rng(5)
    t = np.arange(n) / FS
    a = quadratic_detrend(rng.normal(0, 1.0, n) + 3.0 * np.sin(2 * np.pi * 0.7 * t))
    n_fft = fft_length(n, FS)
    ref = np.fft.rfft(a, n_fft)
    k = 1000
    got = low_bins(a, n_fft, k)
    assert np.max(np.abs(got - ref[:k])) < 1e-12 * np.max(np.abs(ref))
    spec = displacement_spectrum(a, FS, n_fft)
    full_ref = np.fft.irfft(spec, n_fft)[:n]
    full = full_band_conv(a, FS, n_fft)
    assert np.max(np.abs(full_ref)) > 1.0  # not vacuous
    assert np.max(np.abs(full - full_ref)) < 1e-9 * np.max(np.abs(full_ref))
    p = 70
    amp = (2.0 / n_fft) * spec[1 : p + 1]
    kk = np.arange(1, p + 1)
    exact = (amp[:, None] * np.exp(2j * np.pi * np.outer(kk, np.arange(n)) / n_fft)).real.sum(0)
    got_s = low_sinusoid_sum(amp, n_fft, n, step=4)
    assert np.max(np.abs(got_s - exact)) < 1e-10 * np.max(np.abs(exact))


@pytest.mark.parametrize(
    ("n", "fs_hz"), [(8000, FS), (12_345, FS), (48_000, 20000.0), (100_000, 20000.0)]
)
def test_low_bins_from_conv_spectrum_equal_padded_fft(n: int, fs_hz: float) -> None:
    # The N-point low bins interpolated from the length-L spectrum of the convolution path
    # (window weights in closed form) against the N-point FFT itself, for records of several
    # ladder steps, up to the N/(2q) bins the search needs.
    rng = np.random.default_rng(n)
    t = np.arange(n) / fs_hz
    a = quadratic_detrend(rng.normal(0, 1.0, n) + 3.0 * np.sin(2 * np.pi * 0.7 * t))
    a[n // 3 : n // 3 + 50] += 40.0  # an impact-like burst: a broad spectrum
    n_fft, n_conv = fft_length(n, fs_hz), conv_length(n)
    k = n_fft // 128 + 1
    ref = np.fft.rfft(a, n_fft)[:k]
    got = low_bins_from_conv_spectrum(np.fft.rfft(a, n_conv), n_conv, n_fft, k)
    assert got is not None
    assert np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref))
    # the chirp-z transform's result is as close (the same rounding level)
    assert np.max(np.abs(low_bins(a, n_fft, k) - ref)) < 1e-12 * np.max(np.abs(ref))


@pytest.mark.parametrize(("n", "p"), [(12_345, 30), (100_000, 105), (100_000, 1)])
def test_low_sinusoids_removed_in_conv_spectrum(n: int, p: int) -> None:
    # full_band_conv with the low sinusoids' windowed spectrum subtracted (and the DC offset
    # added) against the full-band output minus their exact sum at every sample.
    fs_hz = FS if n < 50_000 else 20000.0
    rng = np.random.default_rng(p)
    a = quadratic_detrend(rng.normal(0, 1.0, n))
    n_fft, n_conv = fft_length(n, fs_hz), conv_length(n)
    spec = displacement_spectrum(a, fs_hz, n_fft)
    amp = (2.0 / n_fft) * spec[1 : p + 1]
    kk = np.arange(1, p + 1)
    exact = (amp[:, None] * np.exp(2j * np.pi * np.outer(kk, np.arange(n)) / n_fft)).real.sum(0)
    ref = full_band_conv(a, fs_hz, n_fft) - exact + 0.25
    minus = low_sinusoids_conv_spectrum(amp, n_conv, n_fft)
    assert minus is not None and minus.size < 1000
    got = full_band_conv(a, fs_hz, n_fft, None, minus, 0.25)
    assert np.max(np.abs(exact)) > 1e-3 * np.max(np.abs(ref))  # not vacuous
    assert np.max(np.abs(got - ref)) < 1e-11 * np.max(np.abs(ref))


def test_low_bins_from_conv_spectrum_declines_many_phases() -> None:
    # L = 172800 and N = 2^19 have 2048 fractional bin offsets: no table, the caller uses the
    # chirp-z transform (reconstruct_displacement does).
    n = 80_000
    n_fft, n_conv = fft_length(n, 20000.0), conv_length(n)
    assert n_conv == 172_800
    spec = np.fft.rfft(np.ones(n), n_conv)
    assert low_bins_from_conv_spectrum(spec, n_conv, n_fft, 100) is None


@pytest.mark.parametrize("method", ["robust", "paper"])
def test_convolution_path_equals_padded(method: str) -> None:
    _t, a_g = _six_axle_record(8, 0.05)
    axles = SIX_AXLES_S
    kw = dict(method=method, axle_times_s=axles if method == "robust" else None)
    pad = reconstruct_displacement(a_g, FS, 40.0, fft_path="padded", **kw)
    conv = reconstruct_displacement(a_g, FS, 40.0, fft_path="convolution", **kw)
    assert pad.params["fft_path"] == "padded" and conv.params["fft_path"] == "convolution"
    assert conv.cutoff_hz == pad.cutoff_hz
    np.testing.assert_allclose(conv.objective, pad.objective, rtol=1e-9)
    assert np.max(np.abs(pad.disp_mm)) > 0.5
    np.testing.assert_allclose(conv.disp_mm, pad.disp_mm, atol=1e-9)
    with pytest.raises(ValueError):
        reconstruct_displacement(
            a_g, FS, 40.0, cutoff_search="two_stage", fft_path="convolution", **kw
        )


def test_fdi_factor_streamed_for_long_records() -> None:
    # Above 2^20 bins the factor is applied in blocks instead of being cached: same spectrum.
    rng = np.random.default_rng(9)
    n_fft = 2**21
    a = rng.normal(0, 1.0, 20_000)
    spec = displacement_spectrum(a, FS, n_fft)
    omega = 2.0 * np.pi * FS / n_fft * np.arange(1, n_fft // 2 + 1)
    ref = np.fft.rfft(quadratic_detrend(a), n_fft)
    ref[0] = 0.0
    ref[1:] *= -G0_MPS2 * 1000.0 / omega**2
    np.testing.assert_allclose(spec, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))


def test_spline_baseline_equals_dense_normal_equations() -> None:
    # apply() solves (lam D2^T D2 + W) b = W m with unit-diagonal banded factors; compare with a
    # dense solve of the same normal equations, for a batch and a single row.
    rng = np.random.default_rng(3)
    n, fs_c, fc = 400, 312.5, 4.0
    rest = np.ones(n, dtype=bool)
    rest[60:150] = False
    rest[260:300] = False
    op = SplineBaseline(rest, fs_c, fc)
    lam = (fs_c / (2.0 * np.pi * fc)) ** 4
    d2 = np.diff(np.eye(n), 2, axis=0)
    a = lam * d2.T @ d2 + np.diag(rest.astype(float))
    m = rng.standard_normal((7, n))
    ref = np.linalg.solve(a, (m * rest).T).T
    got = op.apply(m)
    assert got.shape == m.shape
    assert np.max(np.abs(got - ref)) <= 1e-8 * np.max(np.abs(ref))
    assert np.allclose(op.apply(m[2]), got[2], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("kw", "names"),
    [
        ({"method": "literal"}, "unknown method 'literal'"),
        ({"cutoff_search": "grid"}, "unknown cutoff_search 'grid'"),
        ({"cutoff_search": "grid", "cutoff_hz": 1.0}, "unknown cutoff_search 'grid'"),
        ({"cutoff_hz": 5.0}, "cutoff_hz must be within [0, fmax_hz = 4 Hz], got 5.0"),
        ({"cutoff_hz": 3.0, "method": "paper"}, "fmax_hz = 2 Hz], got 3.0"),
        ({"cutoff_hz": -0.5}, "got -0.5"),
        ({"fmax_hz": 0.0}, "fmax_hz must be positive"),
    ],
)
@pytest.mark.parametrize("fft_path", ["padded", "auto"])
def test_invalid_options_are_refused_with_what_is_wrong(
    kw: dict, names: str, fft_path: str
) -> None:
    # Before: a cut-off above fmax on the padded path failed with numpy's broadcast error, and
    # an unknown search with a fixed cut-off was accepted and recorded.
    _t, a_g = _six_axle_record(8, 0.05)
    with pytest.raises(ValueError, match=re.escape(names)):
        reconstruct_displacement(a_g, FS, 40.0, fft_path=fft_path, **kw)
