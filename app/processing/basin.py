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

Limits: voided sleepers make the basin non-linear in the load and wider than a Winkler line; the
restored low band is then biased (a few % to ~20 % at 3 fully voided sleepers on stiff fixings).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg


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
    """

    beta_per_m: float
    delta_m: float
    amplitude_mm: np.ndarray
    residual: float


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

    Notes
    -----
    beta is searched on 0.5-1.6 1/m (ballast 10-45 MN/m/m with any pad), delta on +-0.8 m,
    coarse then fine; the amplitudes are the exact weighted least-squares solution for each.

    Returns
    -------
    BasinFit
    """
    t = np.asarray(axle_times_s, dtype=np.float64)
    v = float(speed_mps)
    k0 = max(1, int(np.ceil(band_hz[0] * n_fft / fs_hz)))
    k1 = min(spec.size - 1, int(np.floor(band_hz[1] * n_fft / fs_hz)))
    # Long recordings have a finer bin spacing than the basins need: keep <= max_bins bins.
    stride = max(1, int(np.ceil((k1 - k0 + 1) / max_bins)))
    k = np.arange(k0, k1 + 1, stride)
    om = 2.0 * np.pi * fs_hz / n_fft * k
    y = spec[k]
    wt = om**weight_exponent
    z = np.exp(-1j * np.outer(om, t))  # (K, n_axles)
    yy = float(np.sum(wt * np.abs(y) ** 2))
    if yy <= 0 or t.size == 0:
        return BasinFit(1.0, 0.0, np.zeros(t.size), 1.0)

    zr, zi = np.ascontiguousarray(z.real), np.ascontiguousarray(z.imag)
    # The Gram matrices of all betas of a scan are one batched product
    # (zr^T diag(w_b) zr + zi^T diag(w_b) zi); long trains (K n^2 large) keep the per-beta loop,
    # whose memory is O(K n).
    batched = k.size * t.size * t.size <= 2_000_000
    zrt, zit = zr.T[None, :, :], zi.T[None, :, :]

    def scan_loop(betas: np.ndarray, deltas: np.ndarray) -> tuple[float, float, float, np.ndarray]:
        # Reference form (one Cholesky per beta); used when a Gram matrix is not definite.
        best = (np.inf, 1.0, 0.0, np.zeros(t.size))
        shift = np.exp(1j * np.outer(om, deltas) / v)  # (K, n_delta)
        for b in betas:
            g = winkler_spectrum(om / v, float(b)) * (fs_hz / v)  # sampled-DFT scale
            gm = ((z.conj().T * (wt * g * g)) @ z).real
            gm += 1e-12 * np.trace(gm) / t.size * np.eye(t.size)
            rhs = (z.conj().T @ ((wt * g * y)[:, None] * shift)).real  # (n, n_delta)
            try:
                cf = linalg.cho_factor(gm, check_finite=False)
            except linalg.LinAlgError:
                continue
            p = linalg.cho_solve(cf, rhs, check_finite=False)
            res = yy - np.sum(rhs * p, axis=0)
            j = int(np.argmin(res))
            if res[j] < best[0]:
                best = (float(res[j]), float(b), float(deltas[j]), p[:, j].copy())
        return best

    def scan(betas: np.ndarray, deltas: np.ndarray) -> tuple[float, float, float, np.ndarray]:
        """Best (residual, beta, delta, amplitudes) on the grid, all betas at once."""
        if not batched:
            return scan_loop(betas, deltas)
        nb, nd, na = betas.size, deltas.size, t.size
        g = winkler_spectrum((om / v)[None, :], betas[:, None]) * (fs_hz / v)  # (nb, K)
        w = (wt * g * g)[:, None, :]  # (nb, 1, K)
        gm = (zrt * w) @ zr + (zit * w) @ zi  # (nb, n, n)
        reg = 1e-12 * np.trace(gm, axis1=1, axis2=2) / na
        gm[:, np.arange(na), np.arange(na)] += reg[:, None]
        shift = np.exp(1j * np.outer(om, deltas) / v)  # (K, n_delta)
        m = (wt * y)[:, None, None] * g.T[:, :, None] * shift[:, None, :]  # (K, nb, nd)
        m = m.reshape(k.size, nb * nd)
        rhs = (zr.T @ m.real + zi.T @ m.imag).reshape(na, nb, nd).transpose(1, 0, 2)
        try:
            np.linalg.cholesky(gm)  # same definiteness test as the reference form
        except np.linalg.LinAlgError:
            return scan_loop(betas, deltas)
        p = np.linalg.solve(gm, rhs)  # (nb, n, nd)
        res = yy - np.sum(rhs * p, axis=1)  # (nb, nd)
        ib, jd = np.unravel_index(int(np.argmin(res)), res.shape)
        return float(res[ib, jd]), float(betas[ib]), float(deltas[jd]), p[ib, :, jd].copy()

    # Coarse grid, then a finer one around the best (the residual is smooth in both).
    res, b, dl, p = scan(np.arange(0.5, 1.6001, 0.15), np.arange(-0.8, 0.8001, 0.1))
    res, b, dl, p = scan(
        np.clip(b + np.arange(-0.1, 0.1001, 0.025), 0.3, 2.5),
        dl + np.arange(-0.075, 0.0751, 0.025),
    )
    return BasinFit(b, dl, p, res / yy)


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
    z = np.exp(-1j * np.outer(om, np.asarray(axle_times_s, dtype=np.float64)))
    return g * phase * (z @ fit.amplitude_mm)
