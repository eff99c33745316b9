"""Per-passage indicators (paper section 6, METHOD.md "Indicators per passage").

Spatial quantities are converted to time with the train speed: a wavelength ``lambda_m``
is the temporal frequency ``speed_mps / lambda_m`` Hz. Filters are zero-phase FFT brick walls
(the paper's spatial band-pass) applied to the recording extended by its mirror image
(``[x, x[::-1]]``): the extension is continuous at both ends, so a recording that starts or
ends loaded (transient cut, missing first bogie) does not ring like a zero-padded step would.

The DFT of that length-2n mirrored extension is, bin for bin, the DCT-II of ``x`` times a unit
phase ``exp(i pi k / 2n)`` (and its bin ``n`` is 0), so masking bins and transforming back is
computed as DCT-II -> mask -> inverse DCT-II of length n: the same filter to rounding (1e-15
relative), without building the extension. That matters for speed: recordings have arbitrary
lengths (often a large prime factor), and pocketfft's Bluestein transforms of 2n points cost
3-4x its DCT of n points (e.g. 20-24 ms vs 6 ms for n = 99373 or the prime 110533).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sfft

from app.processing.axles import AxleDetection
from app.processing.result import SIGNATURE_GRID_M


@dataclass(frozen=True)
class Indicators:
    """Indicators of one passage. Displacements in mm (positive down), accelerations in g.

    ``band_rms_mm`` and ``long_wave_energy_share`` are taken over the last-bogie window
    (``SIGNATURE_GRID_M`` around its centre, as in the paper's Figs. 23-24); without bogies over
    the whole recording (flag ``"band_rms_whole_recording"``).
    """

    peak_acc_g: float
    axle_max_disp_mm: np.ndarray
    bogie_max_disp_mm: np.ndarray
    max_disp_mm: float | None
    mean_axle_max_disp_mm: float | None
    last_bogie_max_disp_mm: float | None
    last_bogie_signature_mm: np.ndarray | None
    band_disp_mm: np.ndarray
    band_rms_mm: float | None
    long_wave_energy_share: float | None
    quasi_static_disp_mm: np.ndarray
    quasi_static_max_disp_mm: float | None
    flags: list[str] = field(default_factory=list)


def fft_filter(
    x: np.ndarray, fs_hz: float, low_hz: float | None = None, high_hz: float | None = None
) -> np.ndarray:
    """Zero-phase brick-wall filter: keep the bins with ``low_hz <= |f| <= high_hz``.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Signal.
    fs_hz : float
        Sample rate, Hz.
    low_hz, high_hz : float or None
        Pass band edges, Hz; ``None`` leaves that side open (low-pass / high-pass).

    Returns
    -------
    ndarray, shape (n,)
        Filtered signal. The mean is removed unless ``low_hz`` is ``None`` or 0.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    if n == 0:
        return x.copy()
    coef, f = _mirrored_spectrum(x, fs_hz)
    keep = np.ones(f.size, dtype=bool)
    if low_hz is not None and low_hz > 0:
        keep &= f >= low_hz
    if high_hz is not None:
        keep &= f <= high_hz
    coef[~keep] = 0.0
    return sfft.idct(coef, type=2, overwrite_x=True)  # coef is ours: no second n-array


def _mirrored_spectrum(x: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Spectrum of ``[x, x[::-1]]`` (continuous circular extension) as DCT-II coefficients.

    Returns the n coefficients and their frequencies ``k fs_hz / (2 n)``, Hz: the bins
    0..n-1 of the extension's real FFT (bin n is 0 by symmetry). Invert with
    ``scipy.fft.idct(coef, type=2)`` (see the module docstring).
    """
    n = x.size
    return sfft.dct(x, type=2), np.arange(n) * (fs_hz / (2.0 * n))


def spatial_band(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    wavelength_min_m: float | None,
    wavelength_max_m: float | None,
) -> np.ndarray:
    """Keep wavelengths between ``wavelength_min_m`` and ``wavelength_max_m`` (``None``: open).

    Frequencies: ``f = speed_mps / wavelength_m``; the longest wavelength is the lowest frequency.
    """
    low_hz = None if wavelength_max_m is None else speed_mps / wavelength_max_m
    high_hz = None if wavelength_min_m is None else speed_mps / wavelength_min_m
    return fft_filter(disp_mm, fs_hz, low_hz, high_hz)


def window_indices(
    n: int, fs_hz: float, speed_mps: float, centre_s: float, half_width_m: float
) -> tuple[int, int]:
    """Sample range ``[lo, hi)`` within ``half_width_m`` of travel around ``centre_s``."""
    half_s = half_width_m / speed_mps
    lo = int(np.clip(np.ceil((centre_s - half_s) * fs_hz), 0, n))
    hi = int(np.clip(np.floor((centre_s + half_s) * fs_hz) + 1, lo, n))
    return lo, hi


def signature(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    centre_s: float,
    grid_m: np.ndarray = SIGNATURE_GRID_M,
) -> np.ndarray:
    """Displacement around a bogie centre resampled to a spatial grid (paper Figs. 19-22).

    Parameters
    ----------
    disp_mm : ndarray, shape (n,)
        Displacement, mm.
    fs_hz, speed_mps : float
        Sample rate (Hz) and train speed (m/s).
    centre_s : float
        Bogie centre, s from the first sample.
    grid_m : ndarray
        Positions of the bogie centre relative to the sensor, m (positive: after passing it).

    Returns
    -------
    ndarray, shape grid_m.shape
        Linear interpolation of the displacement; NaN where the grid leaves the recording.
    """
    t_s = np.arange(disp_mm.size) / fs_hz
    return np.interp(
        centre_s + np.asarray(grid_m) / speed_mps, t_s, disp_mm, left=np.nan, right=np.nan
    )


def long_wave_energy_share(
    segment_mm: np.ndarray, fs_hz: float, speed_mps: float, wavelength_m: float = 0.5
) -> float | None:
    """Share of the segment's energy at wavelengths longer than ``wavelength_m`` (paper Fig. 23).

    Energy is ``sum |X(f)|^2`` of the segment's real FFT (DC included: displacement is relative
    to the at-rest position, so its mean is part of the signature), one-sided bins weighted
    twice except DC and Nyquist, i.e. Parseval's split of ``sum x^2``.
    """
    x = np.asarray(segment_mm, dtype=float)
    if x.size < 4:
        return None
    spec = np.abs(sfft.rfft(x)) ** 2
    weight = np.full(spec.size, 2.0)
    weight[0] = 1.0
    if x.size % 2 == 0:
        weight[-1] = 1.0
    energy = spec * weight
    total = float(energy.sum())
    if total <= 0:
        return None
    f = sfft.rfftfreq(x.size, 1.0 / fs_hz)
    return float(energy[f < speed_mps / wavelength_m].sum() / total)


def _band_and_quasi_static(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    band_wavelengths_m: tuple[float, float],
    quasi_static_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Both spatial filters of :func:`compute_indicators` from one forward FFT.

    Memory: the bins are masked in place and each inverse transform overwrites its input, so
    at most two full-length float arrays (plus the transform's own buffers) are alive at once
    (a 120 s / 20 kHz record is 19 MB per array).
    """
    n = disp_mm.size
    if n == 0:
        return disp_mm.copy(), disp_mm.copy()
    coef, f = _mirrored_spectrum(disp_mm, fs_hz)
    lo_hz, hi_hz = speed_mps / band_wavelengths_m[1], speed_mps / band_wavelengths_m[0]
    band_cut = ~((f >= lo_hz) & (f <= hi_hz))
    quasi_cut = ~(f <= speed_mps / quasi_static_m)
    del f
    band_coef = coef.copy()
    band_coef[band_cut] = 0.0
    band = sfft.idct(band_coef, type=2, overwrite_x=True)
    del band_coef
    coef[quasi_cut] = 0.0  # the last use of the coefficients: the quasi-static part
    quasi = sfft.idct(coef, type=2, overwrite_x=True)
    return band, quasi


def compute_indicators(
    acc_g: np.ndarray,
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    detection: AxleDetection,
    *,
    band_wavelengths_m: tuple[float, float] = (0.1, 1.0),
    long_wave_m: float = 0.5,
    quasi_static_m: float = 1.0,
    grid_m: np.ndarray = SIGNATURE_GRID_M,
) -> Indicators:
    """All per-passage indicators from the displacement and the axles.

    Parameters
    ----------
    acc_g : ndarray, shape (n,)
        Acceleration after the transient cut, g.
    disp_mm : ndarray, shape (n,)
        Reconstructed displacement, mm, positive down.
    fs_hz, speed_mps : float
        Sample rate (Hz), train speed (m/s).
    detection : AxleDetection
        Axles and bogies (times on the same base as ``disp_mm``).
    band_wavelengths_m : (float, float)
        Shortest and longest wavelength of the dynamic band, m (paper: 0.1-1.0 m).
    long_wave_m : float
        Wavelength above which energy counts as long-wave, m (paper: 0.5 m).
    quasi_static_m : float
        Wavelength above which the displacement is quasi-static, m (paper: 1 m).
    grid_m : ndarray
        Spatial grid of the signature, m.

    Returns
    -------
    Indicators
    """
    acc_g = np.asarray(acc_g, dtype=float)
    disp_mm = np.asarray(disp_mm, dtype=float)
    flags: list[str] = []
    n = disp_mm.size
    band, quasi = _band_and_quasi_static(
        disp_mm, fs_hz, speed_mps, band_wavelengths_m, quasi_static_m
    )
    axle_d = detection.axle_disp_mm
    last_sig = last_max = None
    if detection.last_bogie is not None:
        k = detection.last_bogie
        centre = float(detection.bogie_times_s[k])
        last_max = float(detection.bogie_max_disp_mm[k])
        last_sig = signature(disp_mm, fs_hz, speed_mps, centre, grid_m)
        if np.isnan(last_sig).any():
            flags.append("signature_truncated")
        half_m = float(np.max(np.abs(grid_m)))
        lo, hi = window_indices(n, fs_hz, speed_mps, centre, half_m)
    else:
        flags.append("band_rms_whole_recording")
        lo, hi = 0, n
    band_rms = float(np.sqrt(np.mean(band[lo:hi] ** 2))) if hi > lo else None
    share = long_wave_energy_share(disp_mm[lo:hi], fs_hz, speed_mps, long_wave_m)
    return Indicators(
        peak_acc_g=float(np.max(np.abs(acc_g))) if acc_g.size else 0.0,
        axle_max_disp_mm=axle_d,
        bogie_max_disp_mm=detection.bogie_max_disp_mm,
        max_disp_mm=float(np.max(disp_mm)) if n else None,
        mean_axle_max_disp_mm=float(np.mean(axle_d)) if axle_d.size else None,
        last_bogie_max_disp_mm=last_max,
        last_bogie_signature_mm=last_sig,
        band_disp_mm=band,
        band_rms_mm=band_rms,
        long_wave_energy_share=share,
        quasi_static_disp_mm=quasi,
        quasi_static_max_disp_mm=float(np.max(quasi)) if n else None,
        flags=flags,
    )
