"""Spatial spectrum and wavelength band of a displacement signature (paper Figs. 23 and 24).

A signature is sampled on a uniform spatial grid (``dx_m`` apart, typically 0.05 m, so the
Nyquist wavenumber is 10 1/m = a 0.1 m wavelength). Wavenumber k = 1 / wavelength, in 1/m.

The signature is not periodic: the basin starts and ends at different (small) displacements.
Before any Fourier filtering we subtract the straight line joining its end points so the periodic
extension has no jump; a jump would leak energy to every wavenumber and put a fake "dynamic"
component into the 0.1-1.0 m band. The line is added back to the long-wave part only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BAND_MIN_WAVELENGTH_M = 0.1
BAND_MAX_WAVELENGTH_M = 1.0


@dataclass(frozen=True)
class Spectrum:
    """Single-sided amplitude spectrum.

    ``wavenumber_per_m`` shape (m,), ``amplitude_mm`` shape (m,): amplitude of the sinusoid at
    that wavenumber, mm (a pure sine of amplitude A on a whole number of periods gives A).
    """

    wavenumber_per_m: np.ndarray
    amplitude_mm: np.ndarray


def _clean(signature_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill interior NaNs linearly, drop none (edges as nearest); return (x, end-point line)."""
    x = np.asarray(signature_mm, dtype=float).copy()
    ok = np.isfinite(x)
    if not ok.any():
        raise ValueError("signature has no finite values")
    if not ok.all():
        i = np.arange(x.size)
        x = np.interp(i, i[ok], x[ok])
    line = np.linspace(x[0], x[-1], x.size)
    return x, line


def spatial_spectrum(signature_mm: np.ndarray, dx_m: float, *, detrend: bool = True) -> Spectrum:
    """Single-sided amplitude spectrum of a signature over wavenumber (paper Fig. 23).

    Parameters
    ----------
    signature_mm : ndarray, shape (g,)
        Displacement on a uniform grid, mm.
    dx_m : float
        Grid step, m.
    detrend : bool
        Subtract the end-point line first (see module docstring).
    """
    x, line = _clean(signature_mm)
    if detrend:
        x = x - line
    n = x.size
    X = np.fft.rfft(x)
    amp = np.abs(X) / n
    # Single-sided: double every bin that has a negative-frequency twin (not DC, not Nyquist).
    amp[1 : (n + 1) // 2] *= 2.0
    return Spectrum(np.fft.rfftfreq(n, dx_m), amp)


def _band_filter(x: np.ndarray, dx_m: float, k_lo: float, k_hi: float) -> np.ndarray:
    X = np.fft.rfft(x)
    k = np.fft.rfftfreq(x.size, dx_m)
    X[(k < k_lo - 1e-12) | (k > k_hi + 1e-12)] = 0.0
    return np.fft.irfft(X, n=x.size)


def band_pass_signature(
    signature_mm: np.ndarray,
    dx_m: float,
    *,
    min_wavelength_m: float = BAND_MIN_WAVELENGTH_M,
    max_wavelength_m: float = BAND_MAX_WAVELENGTH_M,
) -> np.ndarray:
    """Band-passed signature between two wavelengths (paper Fig. 24, dashed line), mm.

    Ideal (brick-wall, zero-phase) filter in the wavenumber domain keeping
    ``1/max_wavelength_m <= k <= 1/min_wavelength_m`` of the end-point-detrended signature.
    """
    if not 0 < min_wavelength_m < max_wavelength_m:
        raise ValueError("need 0 < min_wavelength_m < max_wavelength_m")
    x, line = _clean(signature_mm)
    return _band_filter(x - line, dx_m, 1.0 / max_wavelength_m, 1.0 / min_wavelength_m)


def long_wave_signature(
    signature_mm: np.ndarray, dx_m: float, *, min_wavelength_m: float = BAND_MAX_WAVELENGTH_M
) -> np.ndarray:
    """Part of the signature at wavelengths above ``min_wavelength_m`` (Fig. 24 dotted line), mm.

    This is the quasi-static deflection that carries the ballast condition.
    """
    x, line = _clean(signature_mm)
    return line + _band_filter(x - line, dx_m, 0.0, 1.0 / min_wavelength_m * (1 - 1e-9))


def band_rms(signature_mm: np.ndarray, dx_m: float, **kwargs: float) -> float:
    """RMS of :func:`band_pass_signature`, mm (Fig. 24: 0.031 mm Höör 22b, 0.065 mm Stehag 21b)."""
    b = band_pass_signature(signature_mm, dx_m, **kwargs)
    return float(np.sqrt(np.mean(b**2)))


def long_wave_energy_share(
    signature_mm: np.ndarray, dx_m: float, *, min_wavelength_m: float = 0.5
) -> float:
    """Share of the signature's energy at wavelengths above ``min_wavelength_m`` (0..1).

    Energy is the sum of squared Fourier amplitudes of the signature *including* its mean and
    end-point line (wavelength "infinite", i.e. long): the paper finds 90-99 % above 0.5 m.
    """
    x, _ = _clean(signature_mm)
    X = np.fft.rfft(x)
    k = np.fft.rfftfreq(x.size, dx_m)
    w = np.full(k.size, 2.0)
    w[0] = 1.0
    if x.size % 2 == 0:
        w[-1] = 1.0
    e = w * np.abs(X) ** 2
    total = e.sum()
    if total == 0:
        return float("nan")
    return float(e[k < 1.0 / min_wavelength_m].sum() / total)
