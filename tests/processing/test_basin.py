"""Basin restoration: GLS fit under noise, Wiener-type residual shrinkage, uncertainty."""

from __future__ import annotations

import numpy as np
from scipy import fft as sfft

from app.processing.basin import (
    BasinFit,
    _phasors,
    basin_spectrum,
    fit_basins,
    pool_beta,
    shrink_residual,
    winkler_spectrum,
)
from app.processing.reconstruction import fft_length

FS = 2000.0
V = 40.0
AXLES = np.array([1.0, 1.07, 1.5, 1.57, 2.4, 2.47, 2.9, 2.97])
TRUE = BasinFit(1.0, 0.1, np.array([1.0, 1.1, 0.9, 1.0, 1.2, 1.0, 1.0, 0.95]), 0.0)


def _spectra(noise_std_mm_s2: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Displacement spectrum of the TRUE basins + doubly integrated white noise; its PSD."""
    n = int(4.0 * FS)
    n_fft = fft_length(n, FS)
    bins = np.arange(n_fft // 2 + 1)
    spec = basin_spectrum(TRUE, bins, n_fft, FS, V, AXLES)
    noise = np.random.default_rng(seed).normal(0.0, noise_std_mm_s2, n)
    om = 2.0 * np.pi * FS / n_fft * bins[1:]
    nspec = sfft.rfft(noise, n=n_fft)
    spec[1:] += -nspec[1:] / om**2
    spec[0] = 0.0
    psd = 2.0 * noise_std_mm_s2**2 / FS  # one-sided, (mm/s^2)^2/Hz
    return spec, np.array([psd]), n, n_fft


def test_fit_recovers_basins_without_noise() -> None:
    spec, _, _, n_fft = _spectra(0.0)
    fit = fit_basins(spec, n_fft, FS, V, AXLES)
    assert abs(fit.beta_per_m - TRUE.beta_per_m) < 0.03
    assert abs(fit.delta_m - TRUE.delta_m) < 0.03
    np.testing.assert_allclose(fit.amplitude_mm, TRUE.amplitude_mm, rtol=0.03)
    assert np.isnan(fit.amplitude_rel_std)  # no noise PSD given: no uncertainty estimate


def test_fit_without_axles_returns_an_empty_fit() -> None:
    # A recording with no impact found has nothing to fit; it used to fail inside the phasors.
    spec, psd, n, n_fft = _spectra(0.0)
    for kw in ({}, {"noise_psd": float(psd[0]), "n_samples": n}):
        fit = fit_basins(spec, n_fft, FS, V, np.array([]), **kw)
        assert fit.amplitude_mm.size == 0
        assert fit.residual == 1.0


def test_gls_fit_under_noise_and_its_uncertainty() -> None:
    stds = []
    errs = []
    for level in (300.0, 1200.0):
        e, s = [], []
        for seed in range(4):
            spec, psd, n, n_fft = _spectra(level, seed)
            fit = fit_basins(spec, n_fft, FS, V, AXLES, noise_psd=float(psd[0]), n_samples=n)
            e.append(np.mean(fit.amplitude_mm) / np.mean(TRUE.amplitude_mm) - 1.0)
            s.append(fit.amplitude_rel_std)
        errs.append(np.sqrt(np.mean(np.square(e))))
        stds.append(float(np.median(s)))
    # The mean amplitude stays close at the lower level, and the estimated uncertainty grows
    # with the noise and is of the size of the actual scatter (within a factor of 3).
    assert errs[0] < 0.05
    assert stds[1] > 2.0 * stds[0] > 0.0
    for err, std in zip(errs, stds, strict=True):
        assert std / 3.0 < max(err, 1e-3) < 3.0 * std


def test_shrink_without_noise_changes_nothing() -> None:
    spec, _, n, n_fft = _spectra(0.0)
    k = np.arange(int(4.0 * n_fft / FS), int(60.0 * n_fft / FS))
    measured = spec[k] + 0.01 * np.exp(1j * k)  # a residual the model does not explain
    change, w = shrink_residual(measured, TRUE, k, n_fft, n, FS, V, AXLES, 0.0)
    assert np.all(w == 1.0)
    assert np.all(change == 0.0)


def test_shrink_removes_noise_where_it_dominates() -> None:
    spec, psd, n, n_fft = _spectra(1200.0, seed=5)
    k = np.arange(int(4.0 * n_fft / FS), int(60.0 * n_fft / FS))
    model = basin_spectrum(TRUE, k, n_fft, FS, V, AXLES)  # the exact model: residual = noise
    change, w = shrink_residual(spec[k], TRUE, k, n_fft, n, FS, V, AXLES, float(psd[0]))
    before = np.sum(np.abs(spec[k] - model) ** 2)
    after = np.sum(np.abs(spec[k] + change - model) ** 2)
    assert after < 0.3 * before
    assert np.all((w >= 0.0) & (w <= 1.0))
    # Where a real residual is much stronger than the noise it is kept (W close to 1).
    strong = spec[k] + 50.0 * np.sqrt(n * FS * 0.5 * psd[0]) / (2 * np.pi * 30.0) ** 2
    _, w2 = shrink_residual(strong, TRUE, k, n_fft, n, FS, V, AXLES, float(psd[0]))
    hi = (k * FS / n_fft > 20.0) & (k * FS / n_fft < 40.0)
    assert np.median(w2[hi]) > 0.9


def test_blocked_phasors_equal_direct_exp() -> None:
    # The model spectrum uses blocked products for uniform bins; compare with one exp per
    # element (the former form) on bins that span several blocks, also with a stride.
    n_fft = 2**16
    dom = 2.0 * np.pi * FS / n_fft
    for bins in (np.arange(0, 2100), np.arange(37, 837, 3)):
        om = dom * bins
        direct = (
            winkler_spectrum(om / V, TRUE.beta_per_m)
            * (FS / V)
            * np.exp(-1j * om * TRUE.delta_m / V)
            * (np.exp(-1j * np.outer(om, AXLES)) @ TRUE.amplitude_mm)
        )
        got = basin_spectrum(TRUE, bins, n_fft, FS, V, AXLES)
        assert np.max(np.abs(got - direct)) <= 1e-12 * np.max(np.abs(direct))
    z = _phasors(float(dom * 5), dom * 2, 300, AXLES)
    ref = np.exp(-1j * np.outer(dom * (5 + 2 * np.arange(300)), AXLES))
    assert z.shape == ref.shape
    assert np.max(np.abs(z - ref)) <= 1e-12


def test_shrink_with_precomputed_model_is_the_same() -> None:
    spec, psd, n, n_fft = _spectra(2.0)
    k = np.arange(40, 600)
    model = basin_spectrum(TRUE, k, n_fft, FS, V, AXLES)
    a = shrink_residual(spec[k], TRUE, k, n_fft, n, FS, V, AXLES, float(psd[0]))
    b = shrink_residual(spec[k], TRUE, k, n_fft, n, FS, V, AXLES, float(psd[0]), model=model)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_beta_prior_reduces_amplitude_scatter() -> None:
    # Under noise beta carries most of the amplitude error (a wider basin trades for a lower
    # peak). A prior from earlier passages over the same sleeper (here: the true beta, 1 %)
    # must shrink the scatter of the mean amplitude; an uninformative one must change nothing.
    plain, prior, vague, b_err, b_std = [], [], [], [], []
    for seed in range(8):
        spec, psd, n, n_fft = _spectra(1200.0, seed)
        kw = dict(noise_psd=float(psd[0]), n_samples=n)
        f0 = fit_basins(spec, n_fft, FS, V, AXLES, **kw)
        f1 = fit_basins(spec, n_fft, FS, V, AXLES, beta_prior=(TRUE.beta_per_m, 0.01), **kw)
        f2 = fit_basins(spec, n_fft, FS, V, AXLES, beta_prior=(TRUE.beta_per_m, 10.0), **kw)
        for fits, f in ((plain, f0), (prior, f1), (vague, f2)):
            fits.append(np.mean(f.amplitude_mm) / np.mean(TRUE.amplitude_mm) - 1.0)
        # the reported beta std is this passage's own (data only), with or without a prior
        assert f1.beta_std_per_m == f0.beta_std_per_m > 0.0
        assert abs(f2.beta_per_m - f0.beta_per_m) < 1e-4
        # the prior-informed uncertainty of the mean amplitude is smaller
        assert f1.amplitude_rel_std < f0.amplitude_rel_std
        b_err.append(f0.beta_per_m - TRUE.beta_per_m)
        b_std.append(f0.beta_std_per_m)
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(prior) < 0.75 * rms(plain)  # measured: 6.2 % against 10.4 %
    np.testing.assert_allclose(vague, plain, atol=2e-3)
    # the beta std estimate is of the size of the actual scatter of beta
    assert np.median(b_std) / 3.0 < max(rms(b_err), 1e-3) < 3.0 * np.median(b_std)


def test_beta_prior_with_zero_std_fixes_beta() -> None:
    spec, psd, n, n_fft = _spectra(300.0, seed=2)
    fit = fit_basins(
        spec, n_fft, FS, V, AXLES, noise_psd=float(psd[0]), n_samples=n, beta_prior=(0.93, 0.0)
    )
    assert fit.beta_per_m == 0.93
    # without a noise PSD there is no beta std to weigh it against: the prior is ignored
    fit0 = fit_basins(spec, n_fft, FS, V, AXLES, beta_prior=(0.93, 0.0))
    assert fit0.beta_per_m != 0.93 and np.isnan(fit0.beta_std_per_m)


def test_pool_beta() -> None:
    # inverse-variance weighted mean; its std is the propagated one when the fits agree...
    mean, std = pool_beta(np.array([1.0, 1.0, 1.0, 1.0]), np.array([0.02, 0.02, 0.04, np.nan]))
    assert mean == 1.0
    np.testing.assert_allclose(std, 1.0 / np.sqrt(2 / 0.02**2 + 1 / 0.04**2))
    # ...and the scatter between the fits when they do not (e.g. load-dependent voids)
    b = np.array([0.9, 1.1, 0.9, 1.1])
    mean, std = pool_beta(b, np.full(4, 0.01))
    np.testing.assert_allclose(mean, 1.0)
    np.testing.assert_allclose(std, 0.1 / np.sqrt(3))
    assert np.isnan(pool_beta(np.array([np.nan]), np.array([0.01]))[0])


def test_delta_std_and_own_delta() -> None:
    # The fit reports delta's own noise std (data only, as beta's): of the size of the actual
    # scatter of delta, and the own delta equals the fitted one without priors.
    d_err, d_std = [], []
    for seed in range(8):
        spec, psd, n, n_fft = _spectra(1200.0, seed)
        f = fit_basins(spec, n_fft, FS, V, AXLES, noise_psd=float(psd[0]), n_samples=n)
        assert f.delta_own_m == f.delta_m
        d_err.append(f.delta_m - TRUE.delta_m)
        d_std.append(f.delta_std_m)
    rms = float(np.sqrt(np.mean(np.square(d_err))))
    assert np.median(d_std) > 0.0
    assert np.median(d_std) / 3.0 < max(rms, 5e-3) < 3.0 * np.median(d_std)
    spec, _, _, n_fft = _spectra(0.0)
    assert np.isnan(fit_basins(spec, n_fft, FS, V, AXLES).delta_std_m)  # no noise PSD


def test_delta_prior_fixes_or_leaves_delta() -> None:
    spec, psd, n, n_fft = _spectra(1200.0, seed=3)
    kw = dict(noise_psd=float(psd[0]), n_samples=n)
    f0 = fit_basins(spec, n_fft, FS, V, AXLES, **kw)
    # a known delta (std 0) is used as it is; the own delta and both stds stay the data's
    f1 = fit_basins(spec, n_fft, FS, V, AXLES, delta_prior=(-0.137, 0.0), **kw)
    assert f1.delta_m == -0.137 and f1.delta_own_m == f0.delta_m
    assert f1.delta_std_m == f0.delta_std_m and f1.beta_std_per_m == f0.beta_std_per_m
    assert f1.beta_per_m == f0.beta_per_m  # beta is not refitted at the new delta
    assert not np.allclose(f1.amplitude_mm, f0.amplitude_mm)  # the amplitudes are
    # a vague prior changes nothing that matters; a tight one moves delta most of the way
    f2 = fit_basins(spec, n_fft, FS, V, AXLES, delta_prior=(TRUE.delta_m + 0.3, 10.0), **kw)
    assert abs(f2.delta_m - f0.delta_m) < 1e-4
    np.testing.assert_allclose(f2.amplitude_mm, f0.amplitude_mm, rtol=1e-3)
    target = f0.delta_m + 0.1
    f3 = fit_basins(spec, n_fft, FS, V, AXLES, delta_prior=(target, 0.1 * f0.delta_std_m), **kw)
    assert abs(f3.delta_m - target) < 0.002  # precision weights 100 : 1
    # knowing delta takes its share out of the amplitude uncertainty (at the same delta)
    f6 = fit_basins(spec, n_fft, FS, V, AXLES, delta_prior=(f0.delta_m, 1e-6), **kw)
    assert f6.amplitude_rel_std < f0.amplitude_rel_std
    # combined with a beta prior: beta from its prior, delta from its own
    f4 = fit_basins(
        spec, n_fft, FS, V, AXLES, beta_prior=(0.95, 0.0), delta_prior=(0.05, 0.0), **kw
    )
    assert f4.beta_per_m == 0.95 and f4.delta_m == 0.05 and f4.beta_own_per_m == f0.beta_per_m
    # without a noise PSD there is no delta std to weigh it against: the prior is ignored
    f5 = fit_basins(spec, n_fft, FS, V, AXLES, delta_prior=(-0.137, 0.0))
    assert f5.delta_m != -0.137


def test_pool_beta_keeps_the_newest_when_the_fits_scatter_beyond_their_noise() -> None:
    rng = np.random.default_rng(4)
    std = np.full(40, 0.02)
    # Fits that agree within their noise: all 40 are pooled (the std shrinks with n), and the
    # rule never fires on them (reduced chi-square > 4 at 39 dof: p = 6e-16; 1e-3 at 5 dof).
    fired = 0
    for _ in range(200):
        b = 1.0 + rng.normal(0.0, 0.02, 40)
        mean, s = pool_beta(b, std)
        fired += not np.isclose(mean, np.mean(b))
    assert fired == 0
    # A voided-like track: the fits scatter 4x their noise. Only the newest 6 (first) count.
    b = 1.0 + rng.normal(0.0, 0.08, 40)
    mean, s = pool_beta(b, std)
    ref = pool_beta(b[:6], std[:6], overdispersion=np.inf)
    assert (mean, s) == ref
    np.testing.assert_allclose(mean, np.mean(b[:6]))
    assert s > pool_beta(b, std, overdispersion=np.inf)[1]  # the prior stays loose
    # the newest 6 of the USABLE fits: invalid entries are dropped first
    b2, std2 = np.r_[np.nan, b], np.r_[0.02, std]
    assert pool_beta(b2, std2) == ref
    # switched off, or with no more fits than it keeps: the plain pool
    np.testing.assert_allclose(pool_beta(b, std, overdispersion=np.inf)[0], np.mean(b))
    np.testing.assert_allclose(pool_beta(b[:6], std[:6])[0], np.mean(b[:6]))
