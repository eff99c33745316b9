"""Regularised low-frequency restoration: fit of the quasi-static deflection basins.

Why: under the paper's noise model (white noise at 20 % of an impact-dominated RMS), the doubly
integrated noise wanders by tenths of a millimetre between the points where the baseline can be
pinned, and that wander lives exactly where the displacement has to be recovered from pins
(below ~2 Hz). Raising the high-pass cuts the wander (its variance falls as f_p^-3) but removes
real displacement. Here the removed band is restored from a physical model instead of from pins:

    d(t) ~ sum_i P_i w_beta(v (t - t_i) - delta)

with t_i the wheel-impact times, one amplitude P_i per axle, and the influence line of a beam on
an elastic foundation ``w(x) = exp(-beta|x|) (cos beta|x| + sin beta|x|)`` (shared stiffness
parameter beta and impact-to-axle offset delta, both fitted). Its Fourier transform is analytic,
``W(xi) = 8 beta^3 / (xi^4 + 4 beta^4)``, so the whole fit happens on the FFT bins already
computed for the integration: the model is fitted to the measured displacement spectrum in a
band where the acceleration carries the basin with a good signal-to-noise ratio (3-15 Hz,
weighted by omega^2), and its spectrum replaces the bins below f_p. Everything above f_p,
including the dynamic (impact) response, still comes from the measurement.

With the measured at-rest noise PSD the fit is redone with noise-aware weights (generalised
least squares) and reports the noise-induced uncertainty of the mean amplitude; above f_p,
:func:`shrink_residual` gives the Wiener-type estimate model + W (measured - model) instead of
the raw bins (docs/reconstruction.md, "Accuracy step"). Under noise beta is what carries the
fit error; a beta known from earlier passages over the same sleeper (``beta_prior``, pooled by
:func:`pool_beta`) is combined with the passage's own (docs/reconstruction.md, "Basin shape
under noise").

Limits: voided sleepers make the basin non-linear in the load and wider than a Winkler line; the
restored low band is then biased (a few % to ~20 % at 3 fully voided sleepers on stiff fixings).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import linalg
from scipy.ndimage import uniform_filter1d


@dataclass(frozen=True)
class BasinFit:
    """Result of :func:`fit_basins`.

    Attributes
    ----------
    beta_per_m : float
        Fitted characteristic wavenumber of the basin, 1/m.
    delta_m : float
        Fitted offset of the basin centre after the impact, m.
    amplitude_mm : ndarray, shape (n_axles,)
        Peak of each axle's own basin, mm (the superposition is what is compared).
    residual : float
        Weighted residual of the fit (relative to the weighted data energy).
    amplitude_rel_std : float
        Standard deviation of the mean amplitude caused by the measured noise, relative to the
        mean amplitude (linear error propagation through the weighted fit, including the
        uncertainty of beta and delta); NaN without a noise PSD.
    beta_std_per_m : float
        Standard deviation of beta caused by the measured noise, 1/m, from this passage's data
        alone (a ``beta_prior`` is not included, so fits can be pooled without counting a prior
        twice, see :func:`pool_beta`); NaN without a noise PSD.
    beta_own_per_m : float
        This passage's own beta, 1/m, before it was combined with a ``beta_prior`` (what
        :func:`pool_beta` pools); equal to ``beta_per_m`` without a prior (the default).
    delta_std_m : float
        Standard deviation of delta caused by the measured noise, m, from this passage's data
        alone (as ``beta_std_per_m``); NaN without a noise PSD.
    delta_own_m : float
        This passage's own delta, m, before any prior (``beta_prior`` or ``delta_prior``)
        moved it; equal to ``delta_m`` without priors.
    """

    beta_per_m: float
    delta_m: float
    amplitude_mm: np.ndarray
    residual: float
    amplitude_rel_std: float = float("nan")
    beta_std_per_m: float = float("nan")
    beta_own_per_m: float = float("nan")
    delta_std_m: float = float("nan")
    delta_own_m: float = float("nan")

    def __post_init__(self) -> None:
        if np.isnan(self.beta_own_per_m):  # no prior: the own beta is the fitted one
            object.__setattr__(self, "beta_own_per_m", self.beta_per_m)
        if np.isnan(self.delta_own_m):
            object.__setattr__(self, "delta_own_m", self.delta_m)


_PHASOR_BLOCK = 32


def _phasors(om0: float, dom: float, n_bins: int, t: np.ndarray) -> np.ndarray:
    """exp(-i (om0 + dom k) t_j) for k < n_bins (rows) and every t_j (columns).

    Why: the basin model and fit need this matrix on thousands of uniformly spaced bins; one
    complex exp per element is most of their cost. Rows k = B a + b are exp(-i om0 t) times
    exp(-i dom B t)^a (a short cumulative product, a <= ~70 for 80 Hz at 5 s) times
    exp(-i dom b t) (exact), so only (B + 2) exps per axle are evaluated; the phase error grows
    by ~1e-16 per product step, the same order as the rounding of the exp argument itself.
    """
    u, vb = _phasor_blocks(om0, dom, n_bins, t)
    z = (u[:, None, :] * vb[None, :, :]).reshape(-1, u.shape[1])
    return z[:n_bins]


def _phasor_blocks(
    om0: float, dom: float, n_bins: int, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Block factors of :func:`_phasors`: rows exp(-i (om0 + dom B a) t), shape (blocks, n),
    and exp(-i dom b t) for b < B, shape (B, n)."""
    t = np.asarray(t, dtype=np.float64)
    blk = _PHASOR_BLOCK
    n_a = -(-n_bins // blk)
    u = np.empty((n_a, t.size), dtype=complex)
    u[0] = np.exp(-1j * om0 * t)
    if n_a > 1:
        u[1:] = np.exp(-1j * (dom * blk) * t)
        np.cumprod(u, axis=0, out=u)
    vb = np.exp(-1j * np.outer(dom * np.arange(blk), t))
    return u, vb


def _phasor_sum(om0: float, dom: float, n_bins: int, t: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """sum_j amp_j exp(-i (om0 + dom k) t_j) for k < n_bins, as :func:`_phasors` @ amp.

    The (blocks x axles) @ (axles x B) product never forms the (bins x axles) matrix.
    """
    u, vb = _phasor_blocks(om0, dom, n_bins, t)
    u *= np.asarray(amp, dtype=np.float64)
    return (u @ vb.T).reshape(-1)[:n_bins]


def winkler_spectrum(xi_per_m: np.ndarray, beta_per_m: float) -> np.ndarray:
    """Fourier transform of exp(-b|x|)(cos b|x| + sin b|x|), m (real, even)."""
    b = beta_per_m
    return 8.0 * b**3 / (xi_per_m**4 + 4.0 * b**4)


def fit_basins(
    spec: np.ndarray,
    n_fft: int,
    fs_hz: float,
    speed_mps: float,
    axle_times_s: np.ndarray,
    *,
    band_hz: tuple[float, float] = (3.0, 15.0),
    weight_exponent: float = 2.0,
    max_bins: int = 800,
    noise_psd: float = 0.0,
    n_samples: int = 0,
    beta_prior: tuple[float, float] | None = None,
    delta_prior: tuple[float, float] | None = None,
) -> BasinFit:
    """Fit per-axle Winkler basins to a displacement spectrum.

    Parameters
    ----------
    spec : ndarray, complex, shape (N//2+1,)
        Displacement spectrum (mm), as from ``displacement_spectrum``.
    n_fft : int
        N.
    fs_hz : float
        Sampling rate, Hz.
    speed_mps : float
        Train speed, m/s.
    axle_times_s : ndarray
        Wheel impact (or axle) times, s.
    band_hz : (float, float)
        Fitting band, Hz.
    weight_exponent : float
        Bins weighted by omega**weight_exponent (4 would whiten the integrated noise; 2 trades
        that against the dynamic response leaking into the top of the band).
    max_bins : int
        At most this many bins are used (every k-th bin for long recordings).
    noise_psd : float
        One-sided acceleration noise PSD measured at rest, (mm/s^2)^2/Hz; > 0 enables the
        generalised-least-squares refit and the uncertainty estimate.
    n_samples : int
        Recording length T, samples (scale of the noise power per bin).
    beta_prior : (float, float), optional
        Independent knowledge of beta, (mean, std) in 1/m, e.g. :func:`pool_beta` of earlier
        passages over the same sleeper (beta is a property of the track, not of the train).
        Combined with this passage's own estimate by precision weighting (needs ``noise_psd``;
        ignored without it), then delta and the amplitudes are refitted at the combined beta.
        Why: under noise, beta is the parameter that carries the basin-fit error (its noise
        std is ~2 % and the restored amplitude moves ~1.7x as much, in the opposite
        direction); the 3-15 Hz band cannot identify it better on one passage (see
        docs/reconstruction.md, "Basin shape under noise").
    delta_prior : (float, float), optional
        Independent knowledge of delta, (mean, std) in m (the impact point relative to the
        sensor sleeper is fixed by the crossing geometry and the running direction), e.g.
        :func:`pool_beta` of earlier passages' own deltas in the same direction. Combined
        with this passage's delta (after the beta prior, at the combined beta) by precision
        weighting (needs ``noise_psd``), then the amplitudes are refitted; a std <= 0 means
        delta is known.

    Notes
    -----
    beta is searched on 0.5-1.6 1/m (ballast 10-45 MN/m/m with any pad), delta on +-0.8 m,
    coarse then fine; the amplitudes are the exact weighted least-squares solution for each.

    Returns
    -------
    BasinFit
    """
    t = np.asarray(axle_times_s, dtype=np.float64)
    if t.size == 0:  # nothing to fit (the phasors of no axles cannot even be formed)
        return BasinFit(1.0, 0.0, np.zeros(0), 1.0)
    band = _basin_band(spec, n_fft, fs_hz, speed_mps, t, band_hz, weight_exponent, max_bins)
    if float(np.sum(band.wt * np.abs(band.y) ** 2)) <= 0:
        return BasinFit(1.0, 0.0, np.zeros(t.size), 1.0)
    grid = _band_grid(band)
    # Coarse grid, then a finer one around the best (the residual is smooth in both).
    coarse = _scan(grid, np.arange(0.5, 1.6001, 0.15), np.arange(-0.8, 0.8001, 0.1), band.wt)
    best = _fine_scan(grid, coarse.beta, coarse.delta, band.wt)
    if noise_psd <= 0 or n_samples <= 0:
        return BasinFit(best.beta, best.delta, best.amp, best.residual / best.energy)
    gls = _gls_weights(band, best, noise_psd, n_samples, n_fft)
    # The reweighting moves the optimum by a few grid steps at most: a fine scan around it.
    best = _fine_scan(grid, best.beta, best.delta, gls.wt, half=0.15)
    cov = _band_covariance(band, gls, best)
    beta_std = float(np.sqrt(max(cov[t.size, t.size], 0.0)))
    delta_std = float(np.sqrt(max(cov[t.size + 1, t.size + 1], 0.0)))
    own = best
    if beta_prior is not None and beta_std > 0:
        best, cov = _refit_at_beta_prior(grid, gls, best, cov, beta_std, beta_prior)
    if delta_prior is not None and delta_std > 0:
        best, cov = _refit_at_delta_prior(grid, gls, best, cov, delta_std, delta_prior)
    return BasinFit(
        best.beta,
        best.delta,
        best.amp,
        best.residual / best.energy,
        _mean_rel_std(cov, best.amp),
        beta_std,
        own.beta,
        delta_std,
        own.delta,
    )


@dataclass(frozen=True)
class _BasinBand:
    """The fitting band's bins, their weights and the axles' phasors (see :func:`fit_basins`).

    Attributes
    ----------
    om : ndarray, shape (K,)
        Angular frequency of the used bins, rad/s (every ``stride``-th bin of the band).
    y : ndarray, complex, shape (K,)
        Measured displacement spectrum at those bins, mm (DFT scale).
    wt : ndarray, shape (K,)
        First-fit weights omega**weight_exponent.
    z : ndarray, complex, shape (K, n_axles)
        exp(-i om t_j) for the axle (impact) times t_j.
    dom : float
        Spacing of the used bins, rad/s.
    stride : int
        Every how many FFT bins one is used.
    v : float
        Train speed, m/s.
    fs_hz : float
        Sampling rate, Hz.
    """

    om: np.ndarray
    y: np.ndarray
    wt: np.ndarray
    z: np.ndarray
    dom: float
    stride: int
    v: float
    fs_hz: float


def _basin_band(
    spec: np.ndarray,
    n_fft: int,
    fs_hz: float,
    speed_mps: float,
    t: np.ndarray,
    band_hz: tuple[float, float],
    weight_exponent: float,
    max_bins: int,
) -> _BasinBand:
    """Bins of ``band_hz`` (Hz) used by the fit, their weights and the phasors of axle times
    ``t`` (s); arguments as :func:`fit_basins`."""
    v = float(speed_mps)
    k0 = max(1, int(np.ceil(band_hz[0] * n_fft / fs_hz)))
    k1 = min(spec.size - 1, int(np.floor(band_hz[1] * n_fft / fs_hz)))
    # Long recordings have a finer bin spacing than the basins need: keep <= max_bins bins.
    stride = max(1, int(np.ceil((k1 - k0 + 1) / max_bins)))
    k = np.arange(k0, k1 + 1, stride)
    om = 2.0 * np.pi * fs_hz / n_fft * k
    y = spec[k]
    wt = om**weight_exponent
    dom = 2.0 * np.pi * fs_hz / n_fft * stride  # uniform bins: phasors by products
    z = _phasors(float(om[0]), dom, k.size, t)  # exp(-i om t), (K, n_axles)
    return _BasinBand(om, y, wt, z, dom, stride, v, fs_hz)


@dataclass(frozen=True)
class _BandGrid:
    """What every grid scan of :func:`fit_basins` shares: the band and its Gram-matrix parts.

    Attributes
    ----------
    band : _BasinBand
        Bins, weights and phasors.
    zr, zi : ndarray, shape (K, n_axles)
        Real and imaginary parts of ``band.z`` (contiguous).
    iu, ju : ndarray of int
        Row and column indices of the upper triangle of an (n_axles x n_axles) matrix.
    pair : ndarray, shape (K, n_axles (n_axles + 1) / 2), or None
        Re(conj(z_ki) z_kj) for i <= j; None when the scans loop over beta (long trains).
    """

    band: _BasinBand
    zr: np.ndarray
    zi: np.ndarray
    iu: np.ndarray
    ju: np.ndarray
    pair: np.ndarray | None


def _band_grid(band: _BasinBand) -> _BandGrid:
    """The Gram-matrix parts of :class:`_BandGrid` for ``band``."""
    z = band.z
    n_axles = z.shape[1]
    zr, zi = np.ascontiguousarray(z.real), np.ascontiguousarray(z.imag)
    # The Gram matrices of all betas of a scan are one batched product
    # (zr^T diag(w_b) zr + zi^T diag(w_b) zi); long trains (K n^2 large) keep the per-beta loop,
    # whose memory is O(K n).
    batched = band.om.size * n_axles * n_axles <= 2_000_000
    # Re(conj(z_ki) z_kj) per bin for i <= j (the Gram matrices are symmetric), once for the
    # three scans: each scan's Gram matrices are then one (n_beta x K) @ (K x n(n+1)/2) product.
    pair = None
    iu, ju = np.triu_indices(n_axles)
    if batched:
        pair = zr[:, iu] * zr[:, ju]
        pair += zi[:, iu] * zi[:, ju]
    return _BandGrid(band, zr, zi, iu, ju, pair)


class _GridBest(NamedTuple):
    """Best point of a grid scan: weighted residual and energy (mm^2), beta (1/m), delta (m),
    per-axle amplitudes (mm)."""

    residual: float
    beta: float
    delta: float
    amp: np.ndarray
    energy: float


def _scan(grid: _BandGrid, betas: np.ndarray, deltas: np.ndarray, wt: np.ndarray) -> _GridBest:
    """Best (residual, beta, delta, amplitudes, weighted energy) on the grid, all betas.

    Parameters
    ----------
    grid : _BandGrid
        Band data shared by the scans.
    betas, deltas : ndarray
        Grid of beta, 1/m, and of delta, m.
    wt : ndarray, shape (K,)
        Weight of each bin.
    """
    if grid.pair is None:
        return _scan_per_beta(grid, betas, deltas, wt)
    band = grid.band
    om, y, v, fs_hz = band.om, band.y, band.v, band.fs_hz
    iu, ju = grid.iu, grid.ju
    yy = float(np.sum(wt * np.abs(y) ** 2))
    nb, nd, na = betas.size, deltas.size, band.z.shape[1]
    g = winkler_spectrum((om / v)[None, :], betas[:, None]) * (fs_hz / v)  # (nb, K)
    tri = (wt * g * g) @ grid.pair  # zr^T diag(w_b) zr + zi^T diag(w_b) zi, upper triangles
    gm = np.empty((nb, na, na))
    gm[:, iu, ju] = tri
    gm[:, ju, iu] = tri
    reg = 1e-12 * np.trace(gm, axis1=1, axis2=2) / na
    gm[:, np.arange(na), np.arange(na)] += reg[:, None]
    shift = _phasors(float(om[0]), band.dom, om.size, -deltas / v)  # exp(i om delta / v)
    m = (wt * y)[:, None, None] * g.T[:, :, None] * shift[:, None, :]  # (K, nb, nd)
    m = m.reshape(om.size, nb * nd)
    rhs = (grid.zr.T @ m.real + grid.zi.T @ m.imag).reshape(na, nb, nd).transpose(1, 0, 2)
    try:
        np.linalg.cholesky(gm)  # same definiteness test as the reference form
    except np.linalg.LinAlgError:
        return _scan_per_beta(grid, betas, deltas, wt)
    p = np.linalg.solve(gm, rhs)  # (nb, n, nd)
    res = yy - np.sum(rhs * p, axis=1)  # (nb, nd)
    ib, jd = np.unravel_index(int(np.argmin(res)), res.shape)
    return _GridBest(
        float(res[ib, jd]), float(betas[ib]), float(deltas[jd]), p[ib, :, jd].copy(), yy
    )


def _scan_per_beta(
    grid: _BandGrid, betas: np.ndarray, deltas: np.ndarray, wt: np.ndarray
) -> _GridBest:
    """:func:`_scan` in its reference form, one Cholesky factorisation per beta (1/m).

    Used for long trains and when a batched Gram matrix is not definite; a beta whose Gram
    matrix is not definite is skipped.
    """
    band = grid.band
    om, y, z, v, fs_hz = band.om, band.y, band.z, band.v, band.fs_hz
    na = z.shape[1]
    yy = float(np.sum(wt * np.abs(y) ** 2))
    best = _GridBest(np.inf, 1.0, 0.0, np.zeros(na), yy)
    shift = _phasors(float(om[0]), band.dom, om.size, -deltas / v)  # exp(i om delta / v)
    for b in betas:
        g = winkler_spectrum(om / v, float(b)) * (fs_hz / v)  # sampled-DFT scale
        gm = ((z.conj().T * (wt * g * g)) @ z).real
        gm += 1e-12 * np.trace(gm) / na * np.eye(na)
        rhs = (z.conj().T @ ((wt * g * y)[:, None] * shift)).real  # (n, n_delta)
        try:
            cf = linalg.cho_factor(gm, check_finite=False)
        except linalg.LinAlgError:
            continue
        p = linalg.cho_solve(cf, rhs, check_finite=False)
        res = yy - np.sum(rhs * p, axis=0)
        j = int(np.argmin(res))
        if res[j] < best.residual:
            best = _GridBest(float(res[j]), float(b), float(deltas[j]), p[:, j].copy(), yy)
    return best


def _fine_scan(
    grid: _BandGrid, beta: float, delta: float, wt: np.ndarray, half: float = 0.1
) -> _GridBest:
    """:func:`_scan` on beta +- ``half`` (1/m, steps 0.025, within 0.3-2.5) and delta
    +- 0.075 m (steps 0.025) around (``beta``, ``delta``)."""
    return _scan(
        grid,
        np.clip(beta + np.arange(-half, half + 1e-4, 0.025), 0.3, 2.5),
        delta + np.arange(-0.075, 0.0751, 0.025),
        wt,
    )


@dataclass(frozen=True)
class _GlsWeights:
    """Noise-aware weights of the second fit (see :func:`_gls_weights`).

    Attributes
    ----------
    wt : ndarray, shape (K,)
        Weight of each used bin.
    noise : ndarray, shape (K,)
        Power of the doubly integrated at-rest noise per used bin, mm^2 (DFT scale).
    oversampling : float
        N / (T stride): correlation of neighbouring bins of the zero-padded spectrum.
    """

    wt: np.ndarray
    noise: np.ndarray
    oversampling: float


def _gls_weights(
    band: _BasinBand, first: _GridBest, noise_psd: float, n_samples: int, n_fft: int
) -> _GlsWeights:
    """Generalised-least-squares weights from the first fit and the at-rest noise PSD.

    Why: the doubly integrated noise has the known power N_k (at-rest PSD / omega^4) and
    swamps the lowest bins of the band on noisy passages, where omega^2 alone still gives them
    weight and pulls beta. The refit uses omega^2 / (1 + N_k / |M_k|^2) (M_k: the first fit),
    i.e. omega^2 where the basin dominates, omega^2 x SNR where the noise does.

    Parameters
    ----------
    band : _BasinBand
        Bins, first-fit weights and phasors.
    first : _GridBest
        The first (omega^weight_exponent weighted) fit.
    noise_psd : float
        One-sided acceleration noise PSD at rest, (mm/s^2)^2/Hz.
    n_samples, n_fft : int
        Recording length T and FFT length N, samples.
    """
    om, z, v, fs_hz = band.om, band.z, band.v, band.fs_hz
    b, dl, p = first.beta, first.delta, first.amp
    # (basin_spectrum at the fitted bins, with the phasors already at hand)
    m1 = winkler_spectrum(om / v, b) * (fs_hz / v) * np.exp(-1j * om * dl / v) * (z @ p)
    noise = n_samples * fs_hz * 0.5 * noise_psd / om**4
    wt2 = band.wt / (1.0 + noise / np.maximum(np.abs(m1) ** 2, 1e-300))
    return _GlsWeights(wt2, noise, n_fft / (n_samples * band.stride))


def _band_covariance(band: _BasinBand, gls: _GlsWeights, fit: _GridBest) -> np.ndarray:
    """:func:`_fit_covariance` of (P_1..P_n (mm), beta (1/m), delta (m)) at ``fit``."""
    return _fit_covariance(
        fit.beta,
        fit.delta,
        fit.amp,
        band.om,
        band.z,
        band.fs_hz,
        band.v,
        gls.wt,
        gls.noise,
        gls.oversampling,
    )


def _refit_at_beta_prior(
    grid: _BandGrid,
    gls: _GlsWeights,
    fit: _GridBest,
    cov: np.ndarray,
    beta_std: float,
    prior: tuple[float, float],
) -> tuple[_GridBest, np.ndarray]:
    """The fit and its covariance after combining beta with ``prior`` (mean, std), 1/m.

    ``beta_std`` is this fit's own std of beta, 1/m; delta and the amplitudes are refitted
    at the combined beta (one beta, the fine delta steps) when it differs.
    """
    n = grid.band.z.shape[1]
    b_post, post_std = _combine_beta(fit.beta, beta_std, prior)
    if b_post != fit.beta:
        fit = _fine_scan(grid, b_post, fit.delta, gls.wt, half=0.0)._replace(beta=b_post)
        cov = _band_covariance(grid.band, gls, fit)
    return fit, _condition_on(cov, n, post_std)


def _refit_at_delta_prior(
    grid: _BandGrid,
    gls: _GlsWeights,
    fit: _GridBest,
    cov: np.ndarray,
    delta_std: float,
    prior: tuple[float, float],
) -> tuple[_GridBest, np.ndarray]:
    """The fit and its covariance after combining delta with ``prior`` (mean, std), m.

    delta given beta (the std of delta at the current, possibly combined, beta; this fit's
    own ``delta_std``, m, if that is 0), then the amplitudes at the combined delta; beta is
    not refitted, so the beta-prior step before is unchanged.
    """
    n = grid.band.z.shape[1]
    d_std = float(np.sqrt(max(cov[n + 1, n + 1], 0.0)))
    d_post, d_post_std = _combine(fit.delta, d_std if d_std > 0 else delta_std, prior)
    if d_post != fit.delta:
        best = _scan(grid, np.array([fit.beta]), np.array([d_post]), gls.wt)
        fit = best._replace(beta=fit.beta)
        cov_b = cov[n, n]
        cov = _band_covariance(grid.band, gls, fit)
        cov = _condition_on(cov, n, float(np.sqrt(max(cov_b, 0.0))))
    return fit, _condition_on(cov, n + 1, d_post_std)


def _fit_covariance(
    beta: float,
    delta: float,
    amp: np.ndarray,
    om: np.ndarray,
    z: np.ndarray,
    fs_hz: float,
    v: float,
    wt: np.ndarray,
    noise: np.ndarray,
    oversampling: float,
) -> np.ndarray:
    """Noise covariance of (P_1..P_n, beta, delta) by linear error propagation.

    Jacobian of the model w.r.t. (P_1..P_n, beta, delta) at the optimum; sandwich covariance
    H^-1 (J^H W N W J / 2) H^-1 with H = Re(J^H W J); ``oversampling`` (N / T per used bin)
    accounts for the correlation of neighbouring bins of the zero-padded spectrum.
    """
    ph = np.exp(-1j * om * delta / v)
    g = winkler_spectrum(om / v, beta) * (fs_hz / v)
    db = 1e-4 * beta
    dg = (winkler_spectrum(om / v, beta + db) - winkler_spectrum(om / v, beta - db)) / (2 * db)
    zp = z @ amp
    jac = np.column_stack(
        [(g * ph)[:, None] * z, dg * (fs_hz / v) * ph * zp, g * ph * zp * (-1j * om / v)]
    )
    h = ((jac.conj().T * wt) @ jac).real
    m = ((jac.conj().T * (wt * wt * noise)) @ jac).real / 2.0
    hi = np.linalg.pinv(h)
    return hi @ m @ hi * oversampling


def _mean_rel_std(cov: np.ndarray, amp: np.ndarray) -> float:
    """Std of the mean amplitude relative to it, from the covariance of :func:`_fit_covariance`."""
    grad = np.zeros(cov.shape[0])
    grad[: amp.size] = 1.0 / amp.size
    var = float(grad @ cov @ grad)
    mean = float(np.mean(amp))
    return float(np.sqrt(max(var, 0.0)) / mean) if mean > 0 else float("inf")


def _combine_beta(beta: float, beta_std: float, prior: tuple[float, float]) -> tuple[float, float]:
    """Precision-weighted beta from this fit (beta, beta_std) and a prior (mean, std), 1/m;
    returns (beta, its std). A prior std <= 0 means beta is known."""
    if not float(prior[0]) > 0:
        return beta, beta_std
    return _combine(beta, beta_std, prior)


def _combine(value: float, std: float, prior: tuple[float, float]) -> tuple[float, float]:
    """Precision-weighted mean of this fit's (value, std) and a prior (mean, std), same units;
    returns (value, its std). A prior std <= 0 means the value is known; a non-finite prior
    is ignored."""
    mu, s = float(prior[0]), float(prior[1])
    if not (np.isfinite(mu) and np.isfinite(s)):
        return value, std
    if s <= 0:
        return mu, 0.0
    w_fit, w_prior = 1.0 / std**2, 1.0 / s**2
    post = (w_fit * value + w_prior * mu) / (w_fit + w_prior)
    return float(post), float(1.0 / np.sqrt(w_fit + w_prior))


def _condition_on(cov: np.ndarray, i: int, std: float) -> np.ndarray:
    """The fit covariance when parameter ``i`` (beta or delta) has the (smaller) std ``std``.

    Gaussian conditioning: the part of each parameter explained by parameter i (slope
    C[:, i] / C[i, i]) keeps the reduced variance, the rest is unchanged.
    """
    cii = cov[i, i]
    if not cii > 0:
        return cov
    slope = cov[:, i] / cii
    cond = cov - np.outer(cov[:, i], cov[:, i]) / cii
    return cond + np.outer(slope, slope) * std**2


def pool_beta(
    beta_per_m: np.ndarray,
    beta_std_per_m: np.ndarray,
    *,
    overdispersion: float = 2.0,
    keep_newest: int = 6,
) -> tuple[float, float]:
    """Pool the betas of several passages over the same sleeper into a prior (mean, std), 1/m.

    Inverse-variance weighted mean of the fits' own betas with their noise
    ``beta_std_per_m``; its std is the larger of the propagated one and the weighted scatter
    of the fits around the mean (divided by n - 1): trains of different loads see slightly
    different effective basins on voided sleepers, which the noise std does not cover.
    Non-finite or non-positive entries are ignored; returns (nan, nan) if none is left.

    When the fits scatter more than ``overdispersion`` times their own noise (the root of
    the reduced chi-square about the weighted mean), the track's effective beta differs
    between passages (voided sleepers: the basin depends on the load and speed), so a
    passage's own effective beta need not be the track's mean: then only the newest
    ``keep_newest`` fits are pooled, so the prior keeps the weight of a few passages instead
    of tightening as 1 / sqrt(n) with the history. Measured with ``bench/noise_floor.py
    --history`` (docs/reconstruction.md, "How many earlier passages"): with 15 or 40
    passages this changed 12 of 19 voided and 1-2 of 61 other passages and lowered the voided
    passages' mean |error| by 0.4-0.7 points; a looser prior for every track (a between-
    passage variance term, a std floor of 1-2 %) was worse.

    Parameters
    ----------
    beta_per_m, beta_std_per_m : ndarray, shape (n,)
        :attr:`BasinFit.beta_own_per_m` (never a combined beta: a prior would count twice) and
        :attr:`BasinFit.beta_std_per_m` of earlier passages, newest first.
    overdispersion : float
        Root reduced chi-square above which only the newest fits are pooled (inf: never).
    keep_newest : int
        How many of the newest usable fits are pooled then.

    Returns
    -------
    (float, float)
        Prior for :func:`fit_basins` (``beta_prior``).
    """
    b = np.asarray(beta_per_m, dtype=np.float64).ravel()
    s = np.asarray(beta_std_per_m, dtype=np.float64).ravel()
    ok = np.isfinite(b) & np.isfinite(s) & (b > 0) & (s > 0)
    b, s = b[ok], s[ok]
    if b.size == 0:
        return float("nan"), float("nan")
    mean, var_noise, var_scatter = _pool_moments(b, s)
    # var_scatter / var_noise is the reduced chi-square sum w (b - mean)^2 / (n - 1)
    if b.size > keep_newest >= 1 and var_scatter > overdispersion**2 * var_noise:
        mean, var_noise, var_scatter = _pool_moments(b[:keep_newest], s[:keep_newest])
    return mean, float(np.sqrt(max(var_noise, var_scatter)))


def _pool_moments(b: np.ndarray, s: np.ndarray) -> tuple[float, float, float]:
    """Weighted mean, its propagated variance and the weighted scatter variance / (n - 1)."""
    w = 1.0 / s**2
    mean = float(np.sum(w * b) / np.sum(w))
    var_noise = 1.0 / float(np.sum(w))
    var_scatter = float(np.sum(w * (b - mean) ** 2) / np.sum(w)) / max(1, b.size - 1)
    return mean, var_noise, var_scatter


def basin_spectrum(
    fit: BasinFit,
    bins: np.ndarray,
    n_fft: int,
    fs_hz: float,
    speed_mps: float,
    axle_times_s: np.ndarray,
) -> np.ndarray:
    """Spectrum (same scale as ``displacement_spectrum``) of the fitted basins at ``bins``."""
    v = float(speed_mps)
    om = 2.0 * np.pi * fs_hz / n_fft * np.asarray(bins, dtype=np.float64)
    g = winkler_spectrum(om / v, fit.beta_per_m) * (fs_hz / v)
    phase = np.exp(-1j * om * fit.delta_m / v)
    t = np.asarray(axle_times_s, dtype=np.float64)
    kb = np.asarray(bins)
    if kb.size >= 2 and t.size and np.all(np.diff(kb) == kb[1] - kb[0]):
        # Uniform bins (every caller): phasors by blocked products, no (bins x axles) matrix.
        dom = 2.0 * np.pi * fs_hz / n_fft * float(kb[1] - kb[0])
        zp = _phasor_sum(float(om[0]), dom, om.size, t, fit.amplitude_mm)
        return g * phase * zp
    # Blocks of bins keep the (bins x axles) phasor matrix small for long recordings.
    step = max(1, 2**18 // max(1, t.size))
    zp = np.empty(om.size, dtype=complex)
    for a in range(0, om.size, step):
        zp[a : a + step] = np.exp(-1j * np.outer(om[a : a + step], t)) @ fit.amplitude_mm
    return g * phase * zp


def shrink_residual(
    measured: np.ndarray,
    fit: BasinFit,
    bins: np.ndarray,
    n_fft: int,
    n_samples: int,
    fs_hz: float,
    speed_mps: float,
    axle_times_s: np.ndarray,
    noise_psd: float,
    *,
    smooth_hz: float = 1.0,
    model: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Wiener-type estimate of measured bins above f_p: model + W (measured - model).

    Why: above the cut-off the reconstruction used the measured bins as they are, so the doubly
    integrated noise between f_p and a few tens of Hz (variance ~ f_p^-3) stayed in the
    result, and the per-axle maxima pick it up. What the basin model does not explain there
    (dynamic response, misfit) has power S_r, the noise has the known power N (at-rest PSD /
    omega^4); the minimum mean-square-error combination keeps a share W = S_r / (S_r + N) of
    the residual. S_r is estimated by spectral subtraction from |measured - model|^2 smoothed
    over ``smooth_hz`` (floored at 0); without noise W = 1 and nothing changes.

    Parameters
    ----------
    measured : ndarray, complex, shape (K,)
        Displacement spectrum at ``bins`` (DFT scale of ``displacement_spectrum``), mm.
    fit : BasinFit
        Fitted basins.
    bins : ndarray of int, shape (K,)
        Consecutive bin indices (all > 0).
    n_fft, n_samples : int
        N and the recording length T (samples).
    fs_hz, speed_mps : float
        Sampling rate, Hz; speed, m/s.
    axle_times_s : ndarray
        Axle (impact) times used by the fit, s.
    noise_psd : float
        One-sided acceleration noise PSD measured at rest, (mm/s^2)^2/Hz.
    smooth_hz : float
        Width of the moving average of the residual power, Hz (results were flat for
        0.3-4 Hz on the dev sets).
    model : ndarray, complex, shape (K,), optional
        ``basin_spectrum(fit, bins, ...)`` if the caller already has it (saves recomputing it).

    Returns
    -------
    change : ndarray, complex, shape (K,)
        New minus measured value per bin, mm (add it to the spectrum).
    weight : ndarray, shape (K,)
        W per bin.
    """
    k = np.asarray(bins)
    om = 2.0 * np.pi * fs_hz / n_fft * k
    if model is None:
        model = basin_spectrum(fit, k, n_fft, fs_hz, speed_mps, axle_times_s)
    r = measured - model
    noise = n_samples * fs_hz * 0.5 * noise_psd / om**4  # E|D_k|^2 of the noise, mm^2
    size = max(1, round(smooth_hz * n_fft / fs_hz))
    pr = uniform_filter1d(np.abs(r) ** 2, size=size, mode="nearest")
    sr = np.maximum(pr - noise, 0.0)
    w = sr / np.maximum(sr + noise, 1e-300)
    return (w - 1.0) * r, w
