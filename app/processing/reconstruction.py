"""Sleeper displacement from sleeper acceleration (paper section 4.2, and our robust default).

Both methods share the same machinery:

1. quadratic detrend of the acceleration, zero-padding to a power of two N with a frequency
   resolution of at most 0.04 Hz (N = 2^19 at 20 kHz),
2. frequency-domain double integration (FDI): real FFT, multiply by -1/omega^2 (0 at DC),
   brick-wall high-pass zeroing every bin with f <= f_p, inverse FFT, first T samples,
3. a linear baseline operator fitted to the at-rest samples and subtracted,
4. f_p chosen in (0, fmax] by a criterion.

``method="paper"`` is the literal reference: 2 m envelope mask (Eq. 1-3), piecewise-linear
baseline through the at-rest samples smoothed by a 10 m low-pass (Eq. 10), Eq. 11 objective.
``method="robust"`` (default): mask from the wheel impacts (every axle, a basin half-length
around it), a smoothing-spline baseline (the optimal interpolant of doubly integrated noise
across an unpinned gap), and a held-out criterion: part of the at-rest samples is left out of the
baseline fit and f_p minimises the baseline's prediction error there.

The cut-off search works on a coarse grid (every q-th sample, ~500 Hz). Every candidate's
coarse samples are the full-band result minus a few low-frequency sinusoids (the high-pass only
removes bins 1..p), so all candidates in (0, fmax] are built from ONE inverse FFT and scored in
one batch (``cutoff_search="exhaustive"``). ``"two_stage"`` is the paper's scan (0.2 Hz steps,
then every bin within 0.2 Hz of the best), one full inverse FFT per visited candidate, scored on
exactly the same coarse samples with the same operator, so the two are directly comparable.

The N-point transforms define the result; for short records the exhaustive (or fixed) search
evaluates it without them (``fft_path``): the output from a length ~2T convolution with the
cached FDI kernel (:func:`full_band_conv`), and the low bins interpolated from that
convolution's spectrum (:func:`low_bins_from_conv_spectrum`; a chirp-z transform,
:func:`low_bins`, for the few lengths where that does not apply), equal to the N-point result
to rounding. The two-stage reference always uses the N-point transforms.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal

import numpy as np
from scipy import fft as sfft
from scipy import linalg, signal
from scipy.linalg import lapack

from app.processing.at_rest import (
    axle_at_rest_mask,
    paper_at_rest_mask,
    quadratic_detrend,
    segments,
)
from app.processing.basin import BasinFit, basin_spectrum, fit_basins, shrink_residual

G0_MPS2 = 9.80665  # standard gravity, m/s^2 per g

Method = Literal["robust", "paper"]
Search = Literal["exhaustive", "two_stage"]
FftPath = Literal["auto", "padded", "convolution"]


@dataclass(frozen=True)
class Reconstruction:
    """Result of :func:`reconstruct_displacement`.

    Attributes
    ----------
    disp_mm : ndarray, shape (T,)
        Sleeper displacement relative to the at-rest position, mm, positive down.
    at_rest : ndarray of bool, shape (T,)
        Samples treated as at rest (baseline pinned there).
    cutoff_hz : float
        Chosen brick-wall high-pass frequency f_p, Hz.
    objective : float
        Criterion value at the chosen f_p (Eq. 11 for "paper", held-out mean square in mm^2 for
        "robust").
    method : str
        "robust" or "paper".
    params : dict
        Everything needed to reproduce the result (n_fft, search, masks, criteria, ...).
    """

    disp_mm: np.ndarray
    at_rest: np.ndarray
    cutoff_hz: float
    objective: float
    method: str
    params: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# FDI
# --------------------------------------------------------------------------------------------


def fft_length(n_samples: int, fs_hz: float, max_resolution_hz: float = 0.04) -> int:
    """Zero-padded FFT length: a power of two, >= n_samples, resolution <= max_resolution_hz.

    Parameters
    ----------
    n_samples : int
        Recording length, samples.
    fs_hz : float
        Sampling rate, Hz.
    max_resolution_hz : float
        Largest acceptable bin spacing fs/N, Hz (paper: about 0.04 Hz).

    Returns
    -------
    int
        N (2^19 for up to 26 s at 20 kHz).
    """
    need = max(int(n_samples), int(np.ceil(fs_hz / max_resolution_hz)), 2)
    return 1 << int(np.ceil(np.log2(need)))


_FACTOR_CACHE_MAX_N = 1 << 20  # cache -g0/omega^2 up to 4 MB; longer records stream it


def _fdi_factor(n_fft: int, fs_hz: float, n_bins: int | None = None) -> np.ndarray:
    """-g0 / omega^2 for rfft bins 0..n_bins-1 (0 at DC), mm/s^2 per g times s^2; read-only.

    Computing it is three full-length temporaries, more than the multiply that uses it, and it
    only depends on (N, fs), so it is cached for N <= 2^20. Beyond, caching it would add 16 MB
    or more to the peak memory of a long record (N = 2^22 at 120 s); there it is computed for
    the bins asked for (:func:`_apply_fdi_factor` streams it in blocks).
    """
    n_all = n_fft // 2 + 1
    n_bins = n_all if n_bins is None else min(int(n_bins), n_all)
    if n_fft <= _FACTOR_CACHE_MAX_N:
        return _fdi_factor_cached(int(n_fft), float(fs_hz))[:n_bins]
    return _fdi_factor_block(int(n_fft), float(fs_hz), 0, n_bins)


def _fdi_factor_block(n_fft: int, fs_hz: float, k0: int, k1: int) -> np.ndarray:
    omega = 2.0 * np.pi * fs_hz / n_fft * np.arange(k0, k1)
    fac = np.empty(k1 - k0)
    with np.errstate(divide="ignore"):
        np.divide(-G0_MPS2 * 1000.0, omega * omega, out=fac)
    if k0 == 0 and k1 > 0:
        fac[0] = 0.0
    return fac


@lru_cache(maxsize=2)
def _fdi_factor_cached(n_fft: int, fs_hz: float) -> np.ndarray:
    fac = _fdi_factor_block(n_fft, fs_hz, 0, n_fft // 2 + 1)
    fac.flags.writeable = False
    return fac


def _apply_fdi_factor(spec: np.ndarray, n_fft: int, fs_hz: float) -> None:
    """spec *= -g0/omega^2 in place (cached factor, or in blocks for long records)."""
    if n_fft <= _FACTOR_CACHE_MAX_N:
        spec *= _fdi_factor_cached(int(n_fft), float(fs_hz))[: spec.size]
        return
    block = 1 << 16
    for k0 in range(0, spec.size, block):
        k1 = min(spec.size, k0 + block)
        spec[k0:k1] *= _fdi_factor_block(int(n_fft), float(fs_hz), k0, k1)


def displacement_spectrum(acc_g: np.ndarray, fs_hz: float, n_fft: int) -> np.ndarray:
    """Real-FFT spectrum of the doubly integrated, quadratically detrended acceleration.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Acceleration, g, positive down.
    fs_hz : float
        Sampling rate, Hz.
    n_fft : int
        Zero-padded length N.

    Returns
    -------
    ndarray of complex128, shape (N//2 + 1,)
        Displacement spectrum in mm (``irfft(..., n_fft)[:T]`` is the displacement); the DC bin
        is zero (H[0] = 0 in Eq. 7).
    """
    spec = sfft.rfft(quadratic_detrend(acc_g), n=n_fft, workers=1)
    _apply_fdi_factor(spec, n_fft, fs_hz)
    return spec


# --------------------------------------------------------------------------------------------
# Convolution path: the same FDI without the N-point transforms (exact to rounding)
# --------------------------------------------------------------------------------------------
#
# The zero-padded N-point FDI is a circular convolution of the T-sample record with the even
# kernel h = irfft(-g0/omega^2, N). Its first T output samples only involve the lags |j| < T,
# so one rfft/irfft pair of length L >= 2T - 1 (about 2T instead of N ~ 5T at 20 kHz and 5 s)
# gives exactly the same full-band displacement. The cut-off search only needs the lowest
# N/(2q) bins of the N-point spectrum; they are interpolated from the convolution's own
# length-L spectrum (below), or for a few (L, N) pairs come from a chirp-z transform (Bluestein,
# exact integer chirp phases, the real record packed into a complex one of half the length). The
# convolution length L comes from a ladder of fast FFT sizes (8 per octave, <= 9 % above 2T),
# and both the kernel spectrum (all lags up to L/2) and the chirp-z constants depend on L only,
# so a worker sees a handful of cached constants whatever its record lengths are.

_STEPS_PER_OCTAVE = 8


def _chirp(m: np.ndarray, n_fft: int) -> np.ndarray:
    """exp(-i pi m^2 / N) with the phase reduced exactly in integers (no rounding growth)."""
    m = np.asarray(m, dtype=np.int64)
    return np.exp((-1j * np.pi / n_fft) * ((m * m) % (2 * n_fft)))


@lru_cache(maxsize=12)
def _czt_constants(
    n_fft: int, half: int, n_bins: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bluestein constants for bins -K..K (K = n_bins - 1) of a packed record of ``half``."""
    k_max = n_bins - 1
    m = _fast_len(half + 2 * k_max)
    j = np.arange(-(half - 1), 2 * k_max + 1)
    g = np.zeros(m, dtype=complex)
    g[j % m] = np.conj(_chirp(j - k_max, n_fft))
    g_spec = sfft.fft(g, workers=1)
    c_n = _chirp(np.arange(half), n_fft)
    c_k = _chirp(np.arange(-k_max, k_max + 1), n_fft)
    k = np.arange(n_bins, dtype=np.int64)
    twiddle = np.exp((-2j * np.pi / n_fft) * ((half * k) % n_fft))
    for arr in (g_spec, c_n, c_k, twiddle):
        arr.flags.writeable = False
    return g_spec, c_n, c_k, twiddle


def low_bins(a: np.ndarray, n_fft: int, n_bins: int) -> np.ndarray:
    """The first ``n_bins`` bins of ``rfft(a, n_fft)`` without the N-point transform.

    Parameters
    ----------
    a : ndarray, shape (T,)
        Real record, T <= N (zero-padded to N implicitly).
    n_fft : int
        N.
    n_bins : int
        Number of bins wanted (k = 0 .. n_bins-1), at most N//2 + 1.

    Returns
    -------
    ndarray of complex128, shape (n_bins,)
        Equal to ``scipy.fft.rfft(a, n_fft)[:n_bins]`` to rounding (~1e-15 relative).
    """
    a = np.asarray(a, dtype=np.float64)
    half = -(-conv_length(a.size) // 4)  # >= ceil(T / 2), one value per ladder step
    g_spec, c_n, c_k, twiddle = _czt_constants(int(n_fft), half, int(n_bins))
    # Built zero-padded to the transform length and transformed in place (no padded copy).
    z = np.zeros(g_spec.size, dtype=complex)
    z.real[: min(a.size, half)] = a[:half]
    if a.size > half:
        z.imag[: a.size - half] = a[half:]
    z[:half] *= c_n
    spec = sfft.fft(z, workers=1, overwrite_x=True)
    spec *= g_spec
    out = sfft.ifft(spec, workers=1, overwrite_x=True)[: 2 * n_bins - 1]
    out *= c_k
    k_max = n_bins - 1
    zp = out[k_max:]  # Z(k), k = 0..K
    zm = np.conj(out[k_max::-1])  # conj(Z(-k))
    # Z = A1 + i A2 with A1, A2 the spectra of the two real halves; X = A1 + w^(H k) A2.
    return 0.5 * (zp + zm) - 0.5j * twiddle * (zp - zm)


# Low bins from the convolution's own spectrum. The record occupies [0, T) of the L-circle,
# T <= L/2 + 1, and is zero on the rest, so its spectrum at ANY frequency is a weighted sum of
# its L-point bins, with the weights of any window that is 1 on the record (the window's
# transform, shifted). A window that is 1 on [0, L/2 + 1) and falls to 0 across the zero part
# like an erf (a box convolved with a Gaussian: its transform is known in closed form, a
# Dirichlet-like sinc times a Gaussian) makes the weights fall below 1e-19 of the central one
# within 100 bins, while it differs from 1 on the record by < 3e-17. N and L share a period of
# Q fractional bin offsets (L/N = P/Q in lowest terms), so the weights of all wanted N-point
# bins are one (P + 2J + 2, Q) table per (L, N) and the bins one small complex product: the
# chirp-z transform's two FFTs are not needed when the length-L spectrum is at hand anyway.
_LOW_TAPS = 100  # J: L-point bins used on either side of each wanted N-point bin
_LOW_ERF_SCALE = 12.0  # taper half-width / erf scale: plateau error erfc(6) = 2e-17
_LOW_MAX_PHASES = 256  # larger Q (rare ladder steps): the chirp-z transform instead


@lru_cache(maxsize=4)
def _low_bins_kernel(n_conv: int, n_fft: int) -> tuple[int, int, np.ndarray] | None:
    """(P, Q, weights) of :func:`low_bins_from_conv_spectrum` for (L, N), or None if Q is
    above _LOW_MAX_PHASES. weights[i, f] multiplies L-bin P r + i - J - 1 for N-bin Q r + f."""
    g = math.gcd(int(n_conv), int(n_fft))
    p_, q_ = n_conv // g, n_fft // g
    if q_ > _LOW_MAX_PHASES or n_conv < 4096:  # short circles: erf edges of < 100 samples
        return None
    jt = _LOW_TAPS
    t_max = n_conv // 2 + 1  # longest record of this ladder step
    taper = 0.5 * (n_conv - t_max)  # samples of zeros on either side of the plateau
    s = taper / _LOW_ERF_SCALE
    t1, t2 = -0.5 * taper, t_max - 1 + 0.5 * taper  # centres of the two erf edges
    f = np.arange(q_)
    m_f = (f * p_) // q_
    x_f = (f * p_ - m_f * q_) / q_  # exact fractions of 1/Q
    j = np.arange(p_ + 2 * jt + 2)[:, None] - m_f[None, :] - jt - 1
    nu = (x_f[None, :] - j) / n_conv  # cycles per sample
    span = t2 - t1
    with np.errstate(invalid="ignore", divide="ignore"):
        box = np.where(nu == 0, span, np.sin(np.pi * span * nu) / (np.pi * nu))
    w = np.exp((-2j * np.pi * 0.5 * (t1 + t2)) * nu) * (box * np.exp(-((np.pi * s * nu) ** 2)))
    w /= n_conv
    w[np.abs(j) > jt] = 0.0
    w.flags.writeable = False
    return p_, q_, w


def low_bins_from_conv_spectrum(
    spec_conv: np.ndarray, n_conv: int, n_fft: int, n_bins: int
) -> np.ndarray | None:
    """The first ``n_bins`` bins of ``rfft(a, n_fft)`` from ``rfft(a, n_conv)``.

    Parameters
    ----------
    spec_conv : ndarray, complex, shape (L//2 + 1,)
        ``scipy.fft.rfft(a, n_conv)`` of a real record of T <= L/2 + 1 samples.
    n_conv : int
        L (:func:`conv_length` of T).
    n_fft : int
        N.
    n_bins : int
        Number of bins wanted (k = 0 .. n_bins-1).

    Returns
    -------
    ndarray of complex128, shape (n_bins,), or None
        Equal to ``scipy.fft.rfft(a, n_fft)[:n_bins]`` to rounding (~1e-15 of the largest
        bin, like :func:`low_bins`); None when (L, N) has too many fractional offsets or the
        bins reach beyond the given spectrum (then use :func:`low_bins`).
    """
    kern = _low_bins_kernel(int(n_conv), int(n_fft))
    if kern is None:
        return None
    p_, q_, w = kern
    jt = _LOW_TAPS
    rows = -(-int(n_bins) // q_)
    width = p_ + 2 * jt + 2
    n_ext = p_ * (rows - 1) + width  # L-bins -(J+1) .. n_ext - J - 2
    if n_ext - jt - 1 > spec_conv.size:
        return None
    ext = np.empty(n_ext, dtype=complex)
    ext[: jt + 1] = np.conj(spec_conv[jt + 1 : 0 : -1])  # negative bins of the real record
    ext[jt + 1 :] = spec_conv[: n_ext - jt - 1]
    # rows of P-strided windows of the L-bins (a small gathered copy, then one product)
    win = np.lib.stride_tricks.sliding_window_view(ext, width)[::p_]
    return (np.ascontiguousarray(win) @ w).reshape(-1)[:n_bins]


def low_sinusoids_conv_spectrum(amp: np.ndarray, n_conv: int, n_fft: int) -> np.ndarray | None:
    """Length-L spectrum of the sum of the low N-point sinusoids, for :func:`full_band_conv`.

    The same window as :func:`low_bins_from_conv_spectrum`, the other way round: the signal
    s(n) = sum_k Re(amp[k-1] exp(2 i pi k n / N)), k = 1..p, times the window (1 on the
    record, 0 across the zero part of the L-circle) has a length-L spectrum concentrated on
    ~p L / N + 100 bins, with the same weights (conjugated). Subtracting it from the
    convolution's spectrum before its inverse FFT gives the output minus s on the record, to
    rounding, instead of evaluating s at every sample (:func:`low_sinusoid_sum`).

    Parameters
    ----------
    amp : ndarray, complex, shape (p,)
        Amplitudes of bins 1..p (``2/N`` times the spectrum values), mm.
    n_conv, n_fft : int
        L and N.

    Returns
    -------
    ndarray, complex, or None
        Bins 0 .. M-1 of that spectrum (M ~ p L / N + 100; the rest is < 1e-19 of the
        largest), or None when :func:`low_bins_from_conv_spectrum` declines (L, N).
    """
    kern = _low_bins_kernel(int(n_conv), int(n_fft))
    amp = np.asarray(amp, dtype=complex)
    if kern is None:
        return None
    p_, q_, w = kern
    jt = _LOW_TAPS
    rows = -(-(amp.size + 1) // q_)
    a_mat = np.zeros(rows * q_, dtype=complex)
    a_mat[1 : amp.size + 1] = amp  # bin k = Q r + f (k = 0 has no sinusoid)
    # bin k contributes amp_k / 2 * W((j - x_k) / L) = amp_k / 2 * L * conj(w[i, f]) at L-bin
    # P r + i - J - 1 (i = m_f + j + J + 1): one product, then overlap-add of the rows
    c = (0.5 * n_conv) * (a_mat.reshape(rows, q_) @ np.conj(w).T)  # (rows, P + 2J + 2)
    width = c.shape[1]
    t1 = np.zeros(p_ * (rows - 1) + width, dtype=complex)  # L-bins -(J+1) ..
    for r in range(rows):
        t1[p_ * r : p_ * r + width] += c[r]
    out = t1[jt + 1 :].copy()  # L-bins 0 ..
    if out.size < jt + 2 or out.size > n_conv // 2 + 1:
        return None
    # the real signal's spectrum: the positive-frequency term plus the conjugate mirror of the
    # negative-frequency bins
    out[: jt + 2] += np.conj(t1[jt + 1 :: -1])
    return out


@lru_cache(maxsize=2)
def _fdi_kernel(n_fft: int, fs_hz: float) -> np.ndarray:
    """Lags 0..N/2 of the even FDI kernel h = irfft(-g0/omega^2, N) (one irfft per (N, fs))."""
    h = sfft.irfft(_fdi_factor(n_fft, fs_hz), n=n_fft, workers=1)[: n_fft // 2 + 1].copy()
    h.flags.writeable = False
    return h


@lru_cache(maxsize=12)
def _fdi_kernel_spectrum(n_fft: int, fs_hz: float, n_conv: int) -> np.ndarray:
    """rfft of the kernel lags -(L/2)..L/2 on a circle of L = n_conv (real: h is even).

    Any record of T <= L/2 + 1 samples only meets lags |j| < T, so one spectrum per L serves
    every record length that maps to L.
    """
    h = _fdi_kernel(n_fft, fs_hz)
    j = np.arange(n_conv)
    c = h[np.minimum(j, n_conv - j)]
    g = np.ascontiguousarray(sfft.rfft(c, workers=1).real)
    g.flags.writeable = False
    return g


def _fast_len(n: int) -> int:
    """Smallest 256 * (5-smooth) >= n: pocketfft is ~20 % slower on odd-heavy sizes such as
    3^10 = 59049, which is what ``next_fast_len`` returns for a chirp-z of 5 s at 20 kHz."""
    if n <= 4096:
        return sfft.next_fast_len(int(n), real=True)
    return 256 * sfft.next_fast_len(-(-int(n) // 256), real=True)


def conv_length(n_samples: int) -> int:
    """Convolution FFT length L >= 2T - 1 for a T-sample record: the next ladder step."""
    need = max(2 * int(n_samples) - 1, 16)
    e = int(np.ceil(_STEPS_PER_OCTAVE * np.log2(need) - 1e-9))
    while True:
        n_conv = _fast_len(int(np.ceil(2.0 ** (e / _STEPS_PER_OCTAVE))))
        if n_conv >= need:
            return n_conv
        e += 1


def conv_path_pays(n_samples: int, n_fft: int, n_bins: int) -> bool:
    """True when the convolution path is cheaper than the two N-point transforms.

    Cost model in real-FFT sample units: rfft + irfft of L, plus two complex FFTs of about
    L/4 + 2K for the chirp-z (a complex FFT costs about two real ones), against two real FFTs
    of N, which also pay for zero-padding and full-length temporaries. Calibrated at 20 kHz
    (N = 2^19, thread CPU time, interleaved): convolution 26.5 vs padded 30.8 ms at T = 130 000,
    41.5 vs 43.9 at 200 000, 58.4 vs 52.3 at 260 000 (there L > N, excluded anyway).
    """
    if n_fft > _FACTOR_CACHE_MAX_N:  # bounded cache memory: long records take the N path
        return False
    n_conv = conv_length(n_samples)
    return 2 * n_conv + 4 * (n_conv // 4 + 2 * n_bins) < 1.2 * 2 * n_fft and n_conv <= n_fft


def full_band_conv(
    a_detrended: np.ndarray,
    fs_hz: float,
    n_fft: int,
    spec_conv: np.ndarray | None = None,
    minus_spec: np.ndarray | None = None,
    offset: float = 0.0,
) -> np.ndarray:
    """``irfft(rfft(a) * (-g0/omega^2), N)[:T]`` from a length-L ~ 2T convolution.

    Parameters
    ----------
    a_detrended : ndarray, shape (T,)
        Detrended acceleration, g.
    fs_hz : float
        Sampling rate, Hz.
    n_fft : int
        N of the zero-padded FDI being reproduced (T <= N/2).
    spec_conv : ndarray, complex, optional
        ``rfft(a_detrended, conv_length(T))`` if already computed; it is overwritten.
    minus_spec : ndarray, complex, optional
        Subtracted from the lowest bins of the length-L output spectrum
        (:func:`low_sinusoids_conv_spectrum`), mm.
    offset : float
        Added to every output sample, mm (the DC bin the FDI leaves at 0).

    Returns
    -------
    ndarray, shape (T,)
        Full-band displacement (no high-pass, DC bin 0), minus the signal of ``minus_spec``,
        plus ``offset``, mm; equal to the N-point result to rounding.
    """
    n = a_detrended.size
    n_conv = conv_length(n)
    if n_conv > n_fft:
        raise ValueError("convolution path needs 2T - 1 <= N")
    g = _fdi_kernel_spectrum(int(n_fft), float(fs_hz), n_conv)
    if spec_conv is None:
        spec_conv = sfft.rfft(a_detrended, n=n_conv, workers=1)
    spec_conv *= g
    if minus_spec is not None:
        spec_conv[: minus_spec.size] -= minus_spec
    spec_conv[0] += offset * n_conv
    return sfft.irfft(spec_conv, n=n_conv, workers=1, overwrite_x=True)[:n]


def low_sinusoid_sum(amp: np.ndarray, n_fft: int, n_samples: int, step: int = 64) -> np.ndarray:
    """sum_k Re(amp[k-1] exp(2 i pi k n / N)), k = 1..p, at every sample n < T, to rounding.

    The sum is band-limited far below the sampling rate, so around the centre of every block
    of ``step`` samples it is its Taylor series in the offset s: the derivatives come from one
    small batched inverse FFT, the blocks from a (blocks x M) @ (M x step) real product (M terms,
    enough for 1e-17 relative truncation), instead of T x p complex products.

    Parameters
    ----------
    amp : ndarray, complex, shape (p,)
        Amplitude of bins 1..p (``2/N`` times the spectrum values), mm.
    n_fft : int
        N.
    n_samples : int
        T.
    step : int
        Block length, samples; a power of two dividing N.

    Returns
    -------
    ndarray, shape (T,)
        mm.
    """
    amp = np.asarray(amp, dtype=complex)
    p = amp.size
    if p == 0:
        return np.zeros(n_samples)
    grid = n_fft // step
    if 2 * p >= grid:
        raise ValueError("too many bins for the block step")
    theta = 2.0 * np.pi / n_fft
    half = step // 2
    x = theta * p * half  # largest |theta k s|
    m_terms, term = 1, 1.0
    while term > 1e-17 and m_terms < 40:
        term *= x / m_terms
        m_terms += 1
    k = np.arange(1, p + 1)
    # b[m, k] = amp_k (i theta k)^m / m!, shifted to the block centres (n = step j + half).
    b = np.empty((m_terms, p), dtype=complex)
    b[0] = amp * np.exp(1j * theta * k * half)
    for m in range(1, m_terms):
        b[m] = b[m - 1] * (1j * theta * k / m)
    # Only Re(D_m) is needed (s is real): an irfft of half the size of the complex ifft, whose
    # 2/grid scale goes into the (M x step) powers.
    coef = np.zeros((m_terms, grid // 2 + 1), dtype=complex)
    coef[:, 1 : p + 1] = b
    n_blocks = -(-n_samples // step)
    d = sfft.irfft(coef, n=grid, axis=1, workers=1)[:, :n_blocks]  # Re(D_m) * 2 / grid
    s = np.arange(step, dtype=np.float64) - half
    powers = s[None, :] ** np.arange(m_terms)[:, None] * (0.5 * grid)  # (M, step)
    return (d.T @ powers).reshape(-1)[:n_samples]


def integrate_acceleration(
    acc_g: np.ndarray, fs_hz: float, cutoff_hz: float, *, n_fft: int | None = None
) -> np.ndarray:
    """FDI with a brick-wall high-pass at ``cutoff_hz`` and no baseline correction.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Acceleration, g, positive down.
    fs_hz : float
        Sampling rate, Hz.
    cutoff_hz : float
        Bins with f <= cutoff_hz are zeroed (Eq. 8), Hz.
    n_fft : int, optional
        Zero-padded length; default :func:`fft_length`.

    Returns
    -------
    ndarray, shape (T,)
        Displacement, mm, positive down, zero phase.
    """
    acc_g = np.asarray(acc_g, dtype=np.float64)
    n = acc_g.size
    n_fft = n_fft or fft_length(n, fs_hz)
    spec = displacement_spectrum(acc_g, fs_hz, n_fft)
    p = int(np.floor(cutoff_hz * n_fft / fs_hz + 1e-9))
    spec[: p + 1] = 0.0
    return sfft.irfft(spec, n=n_fft, workers=1)[:n]


# --------------------------------------------------------------------------------------------
# Linear baseline operators on the coarse grid (rows of M are candidate signals)
# --------------------------------------------------------------------------------------------


def _pli_index(rest: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left/right at-rest neighbours and weights: pli = w*M[:, left] + (1-w)*M[:, right]."""
    idx = np.flatnonzero(rest)
    n = rest.size
    pos = np.arange(n)
    j = np.searchsorted(idx, pos, side="right") - 1  # last rest index <= pos
    left = idx[np.clip(j, 0, idx.size - 1)]
    right = idx[np.clip(j + 1, 0, idx.size - 1)]
    # Constant extrapolation before the first / after the last rest sample (np.interp rule).
    left = np.where(j < 0, idx[0], left)
    right = np.where(j < 0, idx[0], right)
    span = (right - left).astype(np.float64)
    w = np.where(span > 0, (right - pos) / np.where(span > 0, span, 1.0), 1.0)
    w = np.where(rest, 1.0, w)
    right = np.where(rest, pos, right)
    left = np.where(rest, pos, left)
    return left, right, w


class PaperBaseline:
    """Eq. 10: piecewise-linear through the at-rest samples, then a 10 m low-pass.

    Parameters
    ----------
    rest : ndarray of bool, shape (Tc,)
        At-rest samples of the coarse grid.
    fs_hz : float
        Coarse-grid rate, Hz.
    cutoff_hz : float
        Low-pass cut-off (speed / 10 m), Hz; zero-phase 4th-order Butterworth (sosfiltfilt).
    """

    def __init__(self, rest: np.ndarray, fs_hz: float, cutoff_hz: float) -> None:
        self.rest = np.asarray(rest, dtype=bool)
        self.has_rest = bool(self.rest.any())
        if self.has_rest:
            self.left, self.right, self.w = _pli_index(self.rest)
        wn = min(cutoff_hz / (fs_hz / 2.0), 0.99)
        self.sos = signal.butter(4, wn, output="sos")

    def apply(self, m: np.ndarray) -> np.ndarray:
        """Baseline of every row of ``m`` (shape (K, Tc) or (Tc,)), same shape."""
        if not self.has_rest:
            return np.zeros_like(m)
        pli = self.w * m[..., self.left] + (1.0 - self.w) * m[..., self.right]
        if pli.shape[-1] <= 3 * (2 * len(self.sos) + 1):
            return pli
        return signal.sosfiltfilt(self.sos, pli, axis=-1)


class _ZeroBaseline:
    """No baseline (the identity's complement): used when pins are switched off."""

    def apply(self, m: np.ndarray) -> np.ndarray:
        return np.zeros_like(m)


class SplineBaseline:
    """Smoothing spline through the at-rest samples (discrete, second-difference penalty).

    Minimises sum_rest (m - b)^2 + lam * sum (b[i-1] - 2 b[i] + b[i+1])^2. Across an unpinned gap
    the solution is a cubic spline, the posterior mean of doubly integrated white noise given its
    values and slopes at the gap edges, i.e. the best linear predictor of the integration wander.
    Inside at-rest segments it follows the data with a low-pass of cut-off ``cutoff_hz``.

    Parameters
    ----------
    rest : ndarray of bool, shape (Tc,)
        At-rest samples of the coarse grid.
    fs_hz : float
        Coarse-grid rate, Hz.
    cutoff_hz : float
        Smoothing cut-off inside at-rest segments, Hz (lam = (fs / (2 pi fc))^4).
    """

    def __init__(self, rest: np.ndarray, fs_hz: float, cutoff_hz: float) -> None:
        self.rest = np.asarray(rest, dtype=bool)
        n = self.rest.size
        self.has_rest = int(self.rest.sum()) >= 2 and n >= 3
        if not self.has_rest:
            return
        lam = (fs_hz / (2.0 * np.pi * cutoff_hz)) ** 4
        main = np.full(n, 6.0)
        main[[0, -1]] = 1.0
        main[[1, -2]] = 5.0
        off1 = np.full(n - 1, -4.0)
        off1[[0, -1]] = -2.0
        ab = np.zeros((3, n))
        ab[0, 2:] = lam
        ab[1, 1:] = lam * off1
        ab[2] = lam * main + self.rest
        self.cb = linalg.cholesky_banded(ab, lower=False, check_finite=False)  # once
        self.wf = self.rest.astype(np.float64)
        # U = D V with V unit upper triangular (rows of U divided by its diagonal), so that
        # A = V^T D^2 V: the two banded triangular solves then have no division in their
        # row-to-row dependency chain (~40 % faster for ~100 right-hand sides), and D^-2 is one
        # vectorised scaling in between.
        d = self.cb[2].copy()
        self.cu = self.cb.copy()
        self.cu[0, 2:] /= d[:-2]  # U[j-2, j] / d[j-2]
        self.cu[1, 1:] /= d[:-1]  # U[j-1, j] / d[j-1]
        self.cu[2] = 1.0
        self.inv_d2 = (1.0 / (d * d))[:, None]

    def apply(self, m: np.ndarray) -> np.ndarray:
        """Baseline of every row of ``m`` (shape (K, Tc) or (Tc,)), same shape."""
        if not self.has_rest:
            return np.zeros_like(m)
        # LAPACK directly on the Fortran-ordered transpose, solved in place: the scipy wrapper's
        # validation and copies cost as much as the solve itself for ~100 right-hand sides.
        # V^T y = W m, y <- D^-2 y, V x = y (unit diagonals, see __init__).
        rhs = np.multiply(np.atleast_2d(m), self.wf).T
        y, info = lapack.dtbtrs(self.cu, rhs, uplo="U", trans="T", diag="U", overwrite_b=1)
        if info != 0:
            raise linalg.LinAlgError(f"dtbtrs failed ({info})")
        y *= self.inv_d2
        sol, info = lapack.dtbtrs(self.cu, y, uplo="U", trans="N", diag="U", overwrite_b=1)
        if info != 0:
            raise linalg.LinAlgError(f"dtbtrs failed ({info})")
        return sol.T.reshape(m.shape)


# --------------------------------------------------------------------------------------------
# Criteria (rows of d_bd are candidates on the coarse grid)
# --------------------------------------------------------------------------------------------


def eq11_objective(d_bd: np.ndarray, decimation: int) -> np.ndarray:
    """Eq. 11: number of negative samples times the standard deviation of d_bd.

    The count is taken on the coarse grid and scaled by the decimation factor so that it
    estimates the full-rate count.
    """
    neg = np.count_nonzero(d_bd < 0.0, axis=-1) * float(decimation)
    return neg * np.std(d_bd, axis=-1)


def heldout_objective(d_bd: np.ndarray, held: np.ndarray) -> np.ndarray:
    """Mean square of the baseline-corrected displacement on held-out at-rest samples, mm^2."""
    if not held.any():
        return np.zeros(d_bd.shape[:-1])
    return np.mean(d_bd[..., held] ** 2, axis=-1)


def heldout_mask(rest: np.ndarray, fs_hz: float, gap_s: float, pin_s: float) -> np.ndarray:
    """Pieces of the at-rest segments left out of the baseline fit for the held-out criterion.

    Inside every at-rest segment, pieces of length ``gap_s`` alternate with pins of length
    ``pin_s`` (the segment starts and ends with a pin), so each piece is an artificial unpinned
    gap of the length the real loaded gaps have, with true displacement ~0.
    """
    held = np.zeros(rest.size, dtype=bool)
    g = max(2, round(gap_s * fs_hz))
    pin = max(2, round(pin_s * fs_hz))
    segs = segments(rest)
    for a, b in segs:
        pos = a + pin
        while pos + g + pin <= b:
            held[pos : pos + g] = True
            pos += g + pin
    if not held.any() and segs.size:
        a, b = max(segs, key=lambda s: s[1] - s[0])
        third = (b - a) // 3
        if third >= 2:
            held[a + third : b - third] = True
    return held


_PSD_BLOCK_S = 0.1  # at-rest block length for the noise floor, s (~19 bins in 20-200 Hz)
_PSD_TRIM = 3.0  # blocks above this multiple of the median level are not noise floor
_LEAD_IN_LOUD = 4.0  # a lead-in block this many times the floor is wake-up remains ...
_LEAD_IN_SHARE = 0.01  # ... if its mean square is also at least this share of the record's


def _rest_block_levels(
    acc_g: np.ndarray, fs_hz: float, rest: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean one-sided PSD at 20-200 Hz of whole blocks of the at-rest segments.

    Returns the block starts (samples), their levels ((mm/s^2)^2/Hz) and the block length.
    Every segment is cut into whole blocks of ~0.1 s (a power of two, centred in the segment;
    shorter blocks, down to ~25 ms, when fewer than 8 fit), each block's mean removed: one
    periodogram per block (rectangular window: white noise bins stay independent).
    """
    segs = segments(rest)
    lengths = segs[:, 1] - segs[:, 0] if segs.size else np.zeros(0, dtype=int)
    blk = 1 << max(6, round(float(np.log2(_PSD_BLOCK_S * fs_hz))))
    while blk > max(64, _PSD_BLOCK_S * fs_hz / 4.0) and int(np.sum(lengths // blk)) < 8:
        blk //= 2
    starts = []
    for a, n_seg in zip(segs[:, 0], lengths, strict=True):
        nb = int(n_seg // blk)
        if nb:
            off = a + (int(n_seg) - nb * blk) // 2
            starts.append(off + blk * np.arange(nb))
    if not starts:
        return np.zeros(0, dtype=int), np.zeros(0), blk
    st = np.concatenate(starts)
    f = sfft.rfftfreq(blk, 1.0 / fs_hz)
    band = (f >= 20.0) & (f <= 200.0)
    if not band.any():
        return st, np.zeros(st.size), blk
    lev = np.empty(st.size)
    ar = np.arange(blk)
    step = max(1, (1 << 18) // blk)  # <= 2^18 samples at a time: bounded memory on long records
    for i in range(0, st.size, step):
        x = acc_g[st[i : i + step, None] + ar] * (G0_MPS2 * 1000.0)
        x -= x.mean(axis=1, keepdims=True)
        pxx = np.abs(sfft.rfft(x, axis=1, workers=1)[:, band]) ** 2
        lev[i : i + step] = 2.0 * pxx.mean(axis=1) / (fs_hz * blk)
    return st, lev, blk


def _floor_level(levels: np.ndarray, reference: np.ndarray) -> float:
    """Noise floor: mean of the block levels up to 3x the median level of ``reference``.

    The median makes it robust (a wake-up burst, a passing train on the next track, knocks);
    the trimmed mean keeps the efficiency of one long periodogram for stationary noise
    (a block's level has ~36 degrees of freedom: 3x the median is > 8 standard deviations).
    """
    med = float(np.median(reference))
    return float(np.mean(levels[levels <= _PSD_TRIM * med]))


def _rest_noise_floor(acc_g: np.ndarray, fs_hz: float, rest: np.ndarray) -> tuple[float, int]:
    """At-rest noise floor and the end of a loud lead-in (wake-up remains), samples.

    The floor is :func:`_floor_level` of all at-rest blocks, trimmed relative to the median
    of the blocks after the lead-in segment (the at-rest samples before the first axle) when
    they are >= 4, else of all of them (a wake-up can fill most of a short record's rest);
    without the lead-in's blocks when it is loud (the burst's tail is in them).
    If the record starts at rest and a block of that lead-in is louder than 4x the floor
    (non-stationary junk the screening left: a wake-up transient) with a mean square of at
    least 1 % of the record's, the second value is the end of the last block above 4x the
    floor plus two blocks (at most the end of the lead-in), else 0.
    """
    st, lev, blk = _rest_block_levels(acc_g, fs_hz, rest)
    # Blocks without any content (digital zeros: padding, a dropout) are not a noise floor.
    live = lev > 1e-15 * (float(lev.max()) if lev.size else 0.0)
    st, lev = st[live], lev[live]
    if st.size == 0:
        return _rest_noise_psd_periodogram(acc_g, fs_hz, rest), 0
    lead_end = 0
    if rest[0]:
        off = np.flatnonzero(~rest)
        lead_end = int(off[0]) if off.size else rest.size
    in_lead = st + blk <= lead_end
    later = lev[~in_lead]
    floor = _floor_level(lev, later if later.size >= 4 else lev)
    loud = np.flatnonzero(in_lead & (lev > _LEAD_IN_LOUD * floor))
    if lead_end >= rest.size or loud.size == 0:
        return floor, 0
    # ... and large enough to matter: without sensor noise (a clean simulation) the floor is
    # ~0 and any deterministic lead-in content is "many times the floor"; wake-up remains
    # have a mean square of several times the record's, clean lead-ins < 1e-3 of it.
    ms = [float(np.mean(acc_g[i : i + blk] ** 2)) for i in st[loud]]
    if max(ms) < _LEAD_IN_SHARE * float(np.dot(acc_g, acc_g)) / acc_g.size:
        return floor, 0
    if later.size >= 4:
        floor = _floor_level(later, later)
    # Zeroed up to two blocks past the last loud one (the decaying offset outlasts the
    # ringing a little), never into the first axle's basin.
    return floor, min(lead_end, int(st[loud[-1]]) + 2 * blk)


def _zero_lead_in(acc_g: np.ndarray, fs_hz: float, n_zero: int) -> np.ndarray:
    """A copy of ``acc_g`` with the first ``n_zero`` samples zeroed (raised-cosine ramp of 20 ms
    at their end, inside them)."""
    out = acc_g.copy()
    r = min(n_zero, max(1, round(0.02 * fs_hz)))
    out[: n_zero - r] = 0.0
    out[n_zero - r : n_zero] *= 0.5 - 0.5 * np.cos(np.pi * (np.arange(r) + 0.5) / r)
    return out


def _rest_noise_psd(acc_g: np.ndarray, fs_hz: float, rest: np.ndarray) -> float:
    """One-sided PSD of the acceleration noise floor at 20-200 Hz at rest, (mm/s^2)^2/Hz.

    At rest the sleeper carries no load, so what the sensor sees there is the noise floor;
    see :func:`_rest_noise_floor` for why it is a robust level of short blocks.
    """
    return _rest_noise_floor(acc_g, fs_hz, rest)[0]


def _rest_noise_psd_periodogram(acc_g: np.ndarray, fs_hz: float, rest: np.ndarray) -> float:
    """One periodogram of the first <= 2^15 at-rest samples (pieces too short for blocks)."""
    segs = segments(rest)
    pieces, total = [], 0
    for a, b in segs:
        if b - a >= 16:
            pieces.append(acc_g[a:b] - acc_g[a:b].mean())
            total += b - a
            if total >= 32768:  # only the first 2^15 samples are used below
                break
    if not pieces:
        return 0.0
    x = np.concatenate(pieces)
    # 2^15 samples are plenty for one level; a power of two keeps the FFT cheap.
    m = 1 << int(np.floor(np.log2(min(x.size, 32768))))
    x = x[:m] * (G0_MPS2 * 1000.0)
    # One periodogram of the concatenated rest samples: white noise has no structure the
    # joins could distort beyond a small broadband leak.
    f = sfft.rfftfreq(x.size, 1.0 / fs_hz)
    band = (f >= 20.0) & (f <= 200.0)
    if not band.any():
        return 0.0
    pxx = 2.0 * np.abs(sfft.rfft(x, workers=1)[band]) ** 2 / (fs_hz * x.size)
    return float(np.mean(pxx))


def _restoration_bias(
    spec: np.ndarray,
    model: np.ndarray,
    n_fft: int,
    n: int,
    fs_hz: float,
    acc_g: np.ndarray,
    rest: np.ndarray,
    p_max: int,
    psd: float | None = None,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Expected mean-square error (mm^2 over the record) added by restoring each bin 1..p_max.

    The relative misfit of the basin model is measured where the measurement is trustworthy
    (3-15 Hz: misfit energy minus the expected noise energy, over the model energy) and assumed
    to hold in the restored bins; the noise expectation per bin comes from the at-rest PSD.
    """
    if psd is None:
        psd = _rest_noise_psd(acc_g, fs_hz, rest)
    k0 = int(np.ceil(3.0 * n_fft / fs_hz))
    k1 = min(model.size - 1, int(np.floor(15.0 * n_fft / fs_hz)))
    k = np.arange(1, max(p_max + 1, k1) + 1)
    om = 2.0 * np.pi * fs_hz / n_fft * k
    noise_k = n * fs_hz * 0.5 * psd / om**4  # E|D_k|^2 of white acceleration noise, mm^2
    rho = 0.0
    if k1 > k0:
        sl = slice(k0, k1 + 1)
        mis = np.sum(np.abs(spec[sl] - model[sl]) ** 2) - np.sum(noise_k[k0 - 1 : k1])
        rho = float(max(mis, 0.0) / max(np.sum(np.abs(model[sl]) ** 2), 1e-300))
    scale = 2.0 / (n_fft * n)  # |X_k|^2 -> mean square over the record
    bias_k = rho * np.abs(model[1 : p_max + 1]) ** 2 * scale
    # Noise left above f_p, up to 15 Hz (beyond, 1/omega^4 makes it negligible):
    # noise_k[j] is bin j+1, so tail[p] = sum(noise_k[p:]) covers the bins > p.
    upto = max(p_max + 1, k1)
    rev = np.cumsum((noise_k[:upto] * scale)[::-1])[::-1]
    tail = np.append(rev, 0.0)[: p_max + 1]
    return bias_k, tail, rho, psd


# --------------------------------------------------------------------------------------------
# Cut-off search
# --------------------------------------------------------------------------------------------


_PHASOR_BLOCK = 8


def _block_phasors(n_fft: int, q: int, n_coarse: int) -> tuple[np.ndarray, np.ndarray]:
    """exp(i theta b) for b < _PHASOR_BLOCK and exp(i theta _PHASOR_BLOCK) on the coarse grid.

    Cached for short records (<= 8192 coarse samples, 0.1 MB each); long ones compute them.
    """
    if n_coarse <= 8192:
        return _block_phasors_cached(int(n_fft), int(q), int(n_coarse))
    return _block_phasors_compute(n_fft, q, n_coarse)


@lru_cache(maxsize=16)
def _block_phasors_cached(n_fft: int, q: int, n_coarse: int) -> tuple[np.ndarray, np.ndarray]:
    z_b, z_blk = _block_phasors_compute(n_fft, q, n_coarse)
    z_b.flags.writeable = False
    z_blk.flags.writeable = False
    return z_b, z_blk


def _block_phasors_compute(n_fft: int, q: int, n_coarse: int) -> tuple[np.ndarray, np.ndarray]:
    theta = 2.0 * np.pi / n_fft * np.arange(0, n_coarse * q, q)
    z_b = np.exp(1j * theta[None, :] * np.arange(_PHASOR_BLOCK)[:, None])
    z_blk = np.exp(1j * theta * _PHASOR_BLOCK)
    return z_b, z_blk


def _chunk_phasors(
    theta: np.ndarray, z_b: np.ndarray, z_blk: np.ndarray, k0: int, m: int
) -> np.ndarray:
    """exp(i theta k) for k = k0+1 .. k0+m (rows): exact first row, block steps, exact offsets."""
    blk = _PHASOR_BLOCK
    n_a = -(-m // blk)
    z_a = np.empty((n_a, theta.size), dtype=complex)
    z_a[0] = np.exp(1j * theta * (k0 + 1))
    if n_a > 1:
        z_a[1:] = z_blk
        np.cumprod(z_a, axis=0, out=z_a)
    return (z_a[:, None, :] * z_b[None, :, :]).reshape(n_a * blk, -1)[:m]


@lru_cache(maxsize=2)
def _exhaustive_phasors(
    n_fft: int, q: int, n_coarse: int, p_max: int
) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary parts of :func:`_chunk_phasors` of bins 1..p_max on the coarse grid,
    as two contiguous float arrays, cached (read-only)."""
    theta = 2.0 * np.pi / n_fft * np.arange(0, n_coarse * q, q)
    z_b, z_blk = _block_phasors(n_fft, q, n_coarse)
    ph = _chunk_phasors(theta, z_b, z_blk, 0, p_max)
    parts = np.ascontiguousarray(ph.real), np.ascontiguousarray(ph.imag)
    for arr in parts:
        arr.flags.writeable = False
    return parts


def _real_product(re: np.ndarray, im: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """Re(amp[:, None] * (re + i im)) in a new float array (rows scaled by complex amp)."""
    out = np.multiply(re, amp.real[:, None])
    out -= np.multiply(im, amp.imag[:, None])
    return out


class CutoffProblem:
    """All cut-off candidates of one passage, on a shared coarse grid.

    Parameters
    ----------
    spec : ndarray, complex
        Displacement spectrum from :func:`displacement_spectrum` (length N//2+1).
    n_fft : int
        N.
    n_samples : int
        T.
    fs_hz : float
        Sampling rate, Hz.
    decimation : int
        q, a power of two dividing N: the coarse grid is every q-th sample of the displacement
        band-limited to fs/(2q) (exact samples, from the first N/(2q) bins: no aliasing).
    p_max : int
        Largest candidate bin (f_p = p fs / N <= fmax).
    baseline : PaperBaseline | SplineBaseline
        Operator used inside the criterion.
    score : callable
        (d_bd (K, Tc), bins (K,)) -> criterion (K,), lower is better.
    low_spec : ndarray, complex, shape (p_max,), optional
        Values that replace bins 1..p for candidate p (default zeros: brick-wall high-pass).
    """

    def __init__(
        self,
        spec: np.ndarray,
        n_fft: int,
        n_samples: int,
        fs_hz: float,
        decimation: int,
        p_max: int,
        baseline: Any,
        score: Any,
        low_spec: np.ndarray | None = None,
    ) -> None:
        self.spec = spec
        # Candidate p replaces bins 1..p by low_spec[0..p-1] (zeros: the brick-wall high-pass;
        # a model spectrum: the basin restoration). delta is what each bin's removal subtracts.
        self.low = np.zeros(p_max, dtype=complex) if low_spec is None else np.asarray(low_spec)
        self.delta = spec[1 : p_max + 1] - self.low
        self.n_fft = n_fft
        self.n = n_samples
        self.fs = fs_hz
        self.q = decimation
        self.p_max = p_max
        self.baseline = baseline
        self.score = score
        if n_fft % decimation:
            raise ValueError("decimation must divide n_fft")
        self.nc = np.arange(0, n_samples, decimation)
        self.irffts = 0
        self.best_coarse: np.ndarray | None = None

    def full_band(self) -> np.ndarray:
        """Full-rate displacement of the spectrum as given (bins 1..p_max not replaced)."""
        self.irffts += 1
        return sfft.irfft(self.spec, n=self.n_fft, workers=1)[: self.n]

    def coarse(self, s: np.ndarray) -> np.ndarray:
        """Exact coarse-grid samples of spectrum ``s`` band-limited below fs/(2q)."""
        nc_fft = self.n_fft // self.q
        part = s[: nc_fft // 2 + 1].copy()
        part[-1] = 0.0
        return sfft.irfft(part, n=nc_fft, workers=1)[: self.nc.size] / self.q

    def _unit_phasors(self, idx: np.ndarray) -> np.ndarray:
        """exp(2j pi k n / N) for k = 1..p_max (rows) at sample indices idx (columns)."""
        z1 = np.exp(2j * np.pi / self.n_fft * idx)
        return np.cumprod(np.broadcast_to(z1, (self.p_max, idx.size)), axis=0)

    def low_sinusoids(self) -> np.ndarray:
        """c_k on the coarse grid: the time-domain contribution of bin k = 1..p_max, mm."""
        amp = (2.0 / self.n_fft) * self.delta
        return (amp[:, None] * self._unit_phasors(self.nc)).real

    def exhaustive(self, chunk: int | None = None, lower: np.ndarray | None = None) -> np.ndarray:
        """Score every bin 1..p_max from one small inverse FFT.

        Candidates are built on the coarse grid as the full-band result minus cumulative sums of
        the low-bin sinusoids, ``chunk`` bins at a time (bounded memory for 120 s recordings).
        The coarse samples of the best candidate are kept in ``self.best_coarse`` (what
        :meth:`from_full_band` would recompute with one more small inverse FFT).

        ``lower`` (optional, shape (p_max,)): a lower bound of every bin's score that holds in
        floating point (the robust criterion without its held-out term, which is >= 0). Then,
        for short records (one chunk), the baseline solves and scores are only computed for the
        bins whose bound does not exceed the best score found (the 8 lowest bounds first, then
        every bin left that could still win); the others get +inf. The minimum, its bin and
        its coarse samples are the same as without the bound, bit for bit (each bin's solve
        and score do not depend on which other bins are in the batch).

        Returns
        -------
        ndarray, shape (p_max,)
            scores[p-1] is the criterion for f_p = p fs / N (+inf where ``lower`` excluded it).
        """
        if chunk is None:
            chunk = int(np.clip(1_000_000 // max(1, self.nc.size), 4, 256))
            chunk = max(8, chunk // 8 * 8)  # whole phasor blocks (blk below): no spare rows
        run = self.coarse(self.spec)
        scores = np.empty(self.p_max)
        amp = (2.0 / self.n_fft) * self.delta
        theta = 2.0 * np.pi / self.n_fft * self.nc
        # exp(i theta b), b < blk, exact; rows of a chunk are exp(i theta (k0+1)) (exact) times
        # exp(i theta blk a) (short cumprod) times these: at most ~20 rounding steps per phasor.
        z_b, z_blk = _block_phasors(self.n_fft, self.q, self.nc.size)
        best: float | None = None
        for k0 in range(0, self.p_max, chunk):
            m = min(chunk, self.p_max - k0)
            # Re(amp * phasor) is the bin's sinusoid; only real parts are formed and summed
            # (the real part of a complex cumulative sum is the sum of the real parts).
            if k0 == 0 and m == self.p_max and m * self.nc.size <= 700_000:
                # Short records, one chunk: the phasors depend on (N, q, Tc, p_max) only
                # (<= 11 MB cached, 2.6 MB at 5 s / 20 kHz).
                ph_re, ph_im = _exhaustive_phasors(self.n_fft, self.q, self.nc.size, m)
                cand = _real_product(ph_re, ph_im, amp)
            else:
                ph = _chunk_phasors(theta, z_b, z_blk, k0, m)
                cand = _real_product(ph.real, ph.imag, amp[k0 : k0 + m])
                del ph
            for i in range(1, m):  # cumulative sum over bins, row by row (2.5x np.cumsum's time)
                np.add(cand[i - 1], cand[i], out=cand[i])
            np.subtract(run[None, :], cand, out=cand)
            if lower is not None and m == self.p_max and np.all(np.isfinite(lower)):
                return self._bounded_scores(cand, np.asarray(lower, dtype=np.float64))
            ps = np.arange(k0 + 1, k0 + m + 1)
            d_bd = self.baseline.apply(cand)
            np.subtract(cand, d_bd, out=d_bd)
            sc = self.score(d_bd, ps)
            scores[k0 : k0 + m] = sc
            j = int(np.argmin(sc))
            if best is None or sc[j] < best:  # first minimum, as np.argmin over all scores
                best, self.best_coarse = float(sc[j]), cand[j].copy()
            run = cand[-1].copy()
        return scores

    def _bounded_scores(self, cand: np.ndarray, lower: np.ndarray) -> np.ndarray:
        """:meth:`exhaustive`'s scores of all candidate rows ``cand`` (bins 1..p_max) that can
        beat the best, given the lower bounds ``lower``; +inf for the others."""
        scores = np.full(cand.shape[0], np.inf)
        done = np.zeros(cand.shape[0], dtype=bool)
        todo = np.sort(np.argsort(lower, kind="stable")[:8])
        best = np.inf
        while todo.size:
            sub = cand[todo]
            d_bd = self.baseline.apply(sub)
            np.subtract(sub, d_bd, out=d_bd)
            sc = self.score(d_bd, todo + 1)
            scores[todo], done[todo] = sc, True
            best = min(best, float(np.min(sc)))
            # score >= lower exactly, so a bin whose bound exceeds the best cannot win or tie
            todo = np.flatnonzero(~done & (lower <= best))
        j = int(np.argmin(scores))  # first minimum, as over all scores
        self.best_coarse = cand[j].copy()
        return scores

    def candidate(self, p: int) -> tuple[float, np.ndarray, np.ndarray]:
        """Brute force: one full inverse FFT for bin p, scored on the same coarse samples.

        Returns (score, full-rate displacement, coarse samples).
        """
        # Replace the bins in place and put them back: no copy of a 2^22-bin spectrum.
        saved = self.spec[1 : p + 1].copy()
        self.spec[1 : p + 1] = self.low[:p]
        try:
            self.irffts += 1
            d = sfft.irfft(self.spec, n=self.n_fft, workers=1)[: self.n].copy()
            dc = self.coarse(self.spec)
        finally:
            self.spec[1 : p + 1] = saved
        score = self.score((dc - self.baseline.apply(dc))[None, :], np.array([p]))
        return float(score[0]), d, dc

    def from_full_band(
        self,
        p: int,
        full_band: np.ndarray,
        known: tuple[float, np.ndarray] | None = None,
        removed: bool = False,
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """Candidate p from the full-band output of :func:`full_band_conv`, no N-point IFFT.

        ``full_band`` has every bin of the spectrum except DC; candidate p is that plus the DC
        bin minus the low sinusoids of bins 1..p (:func:`low_sinusoid_sum`). Same result as
        :meth:`candidate` to rounding, and ``self.spec`` may hold only the low bins. ``known``:
        (score, coarse samples) of candidate p if already computed (:meth:`exhaustive`).
        ``removed``: ``full_band`` already is the candidate (:func:`full_band_conv` with the
        :meth:`low_amplitudes` removed and the DC bin added); it is used as it is.

        Returns (score, full-rate displacement, coarse samples).
        """
        if removed:
            d = full_band
        else:
            amp = self.low_amplitudes(p)
            step = 64
            while step > 1 and self.n_fft // step <= 2 * p:
                step //= 2
            d = full_band - low_sinusoid_sum(amp, self.n_fft, self.n, step=step)
            d += self.dc_offset()
        if known is not None:
            return float(known[0]), d, known[1]
        s = self.spec[: self.n_fft // (2 * self.q) + 1].copy()
        s[1 : p + 1] = self.low[:p]
        dc = self.coarse(s)
        score = self.score((dc - self.baseline.apply(dc))[None, :], np.array([p]))
        return float(score[0]), d, dc

    def low_amplitudes(self, p: int) -> np.ndarray:
        """Amplitudes (2/N times the bin values) of what candidate p removes from bins 1..p."""
        return (2.0 / self.n_fft) * self.delta[:p]

    def dc_offset(self) -> float:
        """The DC bin's constant in the time domain, mm."""
        return float(self.spec[0].real / self.n_fft)

    def two_stage(
        self, coarse_step_hz: float = 0.2
    ) -> tuple[int, float, tuple[np.ndarray, np.ndarray], dict]:
        """Paper scan: every coarse_step_hz, then every bin within one step of the best.

        Returns (best bin, its score, (full-rate, coarse) displacement, info).
        """
        step = coarse_step_hz * self.n_fft / self.fs
        coarse = sorted(
            {
                min(self.p_max, max(1, round(j * step)))
                for j in range(1, 1 + int(np.floor(self.p_max / step + 1e-9)))
            }
            or {self.p_max}
        )
        seen: dict[int, float] = {}
        best_d: tuple[np.ndarray, np.ndarray] | None = None
        best_p = -1
        for p in coarse:
            seen[p], d, dc = self.candidate(p)
            if best_p < 0 or seen[p] < seen[best_p]:
                best_p, best_d = p, (d, dc)
        lo = max(1, int(np.floor(best_p - step)))
        hi = min(self.p_max, int(np.ceil(best_p + step)))
        for p in range(lo, hi + 1):
            if p in seen:
                continue
            seen[p], d, dc = self.candidate(p)
            if seen[p] < seen[best_p]:
                best_p, best_d = p, (d, dc)
        assert best_d is not None
        return best_p, seen[best_p], best_d, {"visited": len(seen)}

    def sinusoid_sum(self, p: int) -> np.ndarray:
        """sum_{k=1..p} c_k at full rate, exact, via a (Tc x p) @ (p x q) complex product."""
        if p <= 0:
            return np.zeros(self.n)
        q = self.q
        amp = (2.0 / self.n_fft) * self.delta[:p]
        outer = amp[:, None] * self._unit_phasors(self.nc)[:p]  # (p, Tc)
        r = np.arange(q)
        inner = np.cumprod(
            np.broadcast_to(np.exp(2j * np.pi / self.n_fft * r), (p, q)), axis=0
        )  # (p, q)
        full = (outer.T @ inner).real.reshape(-1)
        return full[: self.n]


# --------------------------------------------------------------------------------------------
# Public entry point
# --------------------------------------------------------------------------------------------


def _interp_regular(values: np.ndarray, step: int, n: int) -> np.ndarray:
    """``np.interp(arange(n), arange(0, n, step), values)`` without the per-sample search.

    Same arithmetic as numpy's (slope * offset + left value, constant after the last point).
    """
    nb = values.size
    slope = np.zeros(nb)
    np.divide(np.diff(values), float(step), out=slope[:-1])
    out = slope[:, None] * np.arange(step, dtype=np.float64)[None, :]
    out += values[:, None]
    return out.reshape(-1)[:n]


def _decimation(fs_hz: float, coarse_hz: float, n_fft: int) -> int:
    """Largest power of two <= fs/coarse_hz (it must divide the power-of-two N)."""
    q = 1 << max(0, int(np.floor(np.log2(max(1.0, fs_hz / coarse_hz)))))
    return min(q, n_fft)


# --------------------------------------------------------------------------------------------
# Steps of reconstruct_displacement
# --------------------------------------------------------------------------------------------

_Score = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (d_bd (K, Tc), bins (K,)) -> (K,)
_BaselineOp = PaperBaseline | SplineBaseline | _ZeroBaseline


def _checked_acceleration(acc_g: np.ndarray, fs_hz: float, speed_mps: float) -> np.ndarray:
    """Sleeper acceleration as a 1-D float64 array, g; ValueError for invalid arguments."""
    acc_g = np.asarray(acc_g, dtype=np.float64)
    if acc_g.ndim != 1 or acc_g.size < 8:
        raise ValueError("acc_g must be a 1-D array of at least 8 samples")
    if not (fs_hz > 0 and speed_mps > 0):
        raise ValueError("fs_hz and speed_mps must be positive")
    return acc_g


def _check_options(
    method: str, cutoff_search: str, cutoff_hz: float | None, fmax_hz: float
) -> None:
    """ValueError for an unknown method or search, or a fixed cut-off (Hz) outside
    [0, fmax_hz], before any transform is computed."""
    if method not in ("robust", "paper"):
        raise ValueError(f"unknown method {method!r}")
    if cutoff_search not in ("exhaustive", "two_stage"):
        raise ValueError(f"unknown cutoff_search {cutoff_search!r}")
    if not fmax_hz > 0:
        raise ValueError(f"fmax_hz must be positive, got {fmax_hz!r}")
    if cutoff_hz is not None and not 0 <= cutoff_hz <= fmax_hz:
        raise ValueError(
            f"cutoff_hz must be within [0, fmax_hz = {fmax_hz:g} Hz], got {cutoff_hz!r}"
        )


@dataclass(frozen=True)
class _FdiSetup:
    """Record, FFT length, coarse grid, cut-off range and FFT path of one reconstruction.

    Attributes
    ----------
    n : int
        Samples of the record, T.
    fs_hz : float
        Sampling rate, Hz.
    speed_mps : float
        Train speed, m/s.
    n_fft : int
        Zero-padded FFT length N.
    q : int
        Decimation of the coarse grid (a power of two dividing N).
    fs_c : float
        Rate of the coarse grid, Hz.
    fmax_hz : float
        Upper end of the cut-off search, Hz.
    p_max : int
        Largest candidate bin (f_p = p fs / N <= fmax).
    base_cut_hz : float
        Cut-off of the baseline low-pass (speed / baseline wavelength), Hz.
    n_bins : int
        Low bins 0..n_bins-1 that the search needs.
    use_conv : bool
        The N-point FDI is evaluated from the length ~2T convolution, not padded transforms.
    """

    n: int
    fs_hz: float
    speed_mps: float
    n_fft: int
    q: int
    fs_c: float
    fmax_hz: float
    p_max: int
    base_cut_hz: float
    n_bins: int
    use_conv: bool


def _fdi_setup(
    n: int,
    fs_hz: float,
    speed_mps: float,
    fmax_hz: float,
    *,
    baseline_wavelength_m: float,
    coarse_hz: float,
    max_resolution_hz: float,
    cutoff_search: Search,
    cutoff_hz: float | None,
    fft_path: FftPath,
) -> _FdiSetup:
    """FFT length N, coarse grid, candidate bins and FFT path for a record of ``n`` samples.

    Rates in Hz, the baseline wavelength in m, the speed in m/s (see
    :func:`reconstruct_displacement`). ValueError for an FFT path that cannot serve.
    """
    n_fft = fft_length(n, fs_hz, max_resolution_hz)
    q = _decimation(fs_hz, coarse_hz, n_fft)
    p_max = max(1, int(np.floor(fmax_hz * n_fft / fs_hz + 1e-9)))
    # Bins the search needs: the coarse grid's band (N/(2q)), the basin fit and the bias
    # (<= 15 Hz) and the candidates (<= fmax).
    n_bins = min(
        n_fft // 2 + 1,
        max(n_fft // (2 * q) + 1, int(np.floor(15.0 * n_fft / fs_hz)) + 2, p_max + 2),
    )
    return _FdiSetup(
        n=n,
        fs_hz=fs_hz,
        speed_mps=speed_mps,
        n_fft=n_fft,
        q=q,
        fs_c=fs_hz / q,
        fmax_hz=fmax_hz,
        p_max=p_max,
        base_cut_hz=speed_mps / baseline_wavelength_m,
        n_bins=n_bins,
        use_conv=_use_conv_path(fft_path, cutoff_search, cutoff_hz, n, n_fft, n_bins),
    )


def _use_conv_path(
    fft_path: FftPath,
    cutoff_search: Search,
    cutoff_hz: float | None,
    n: int,
    n_fft: int,
    n_bins: int,
) -> bool:
    """Whether the N-point FDI is evaluated from the length ~2T convolution.

    ``n`` samples, N = ``n_fft``, ``n_bins`` low bins needed, ``cutoff_hz`` in Hz.
    ValueError for an unknown ``fft_path`` or a convolution path that cannot serve.
    """
    if fft_path == "auto":
        return cutoff_search != "two_stage" and conv_path_pays(n, n_fft, n_bins)
    if fft_path not in ("padded", "convolution"):
        raise ValueError(f"unknown fft_path {fft_path!r}")
    use_conv = fft_path == "convolution"
    if use_conv and (cutoff_search == "two_stage" and cutoff_hz is None):
        raise ValueError("the two-stage scan needs the padded N-point spectrum")
    if use_conv and conv_length(n) > n_fft:
        raise ValueError("convolution path needs 2T - 1 <= N")
    return use_conv


@dataclass(frozen=True)
class _AxleRest:
    """The robust method's axle mask, at-rest noise floor and zeroed lead-in.

    Attributes
    ----------
    axle_times_s : ndarray
        Axle times, s (given or found; may be empty).
    rest : ndarray of bool, shape (T,), or None
        At rest outside every axle's basin; None without axles.
    floor_psd : float
        At-rest acceleration noise floor, (mm/s^2)^2/Hz (0 without axles).
    n_zeroed : int
        Samples of the loud lead-in set to zero (0 when none was).
    """

    axle_times_s: np.ndarray
    rest: np.ndarray | None
    floor_psd: float
    n_zeroed: int


def _axle_rest(
    acc_g: np.ndarray,
    setup: _FdiSetup,
    axle_times_s: np.ndarray | None,
    basin_half_length_m: float,
    zero_loud_lead_in: bool,
) -> tuple[_AxleRest, np.ndarray]:
    """Axle mask and noise floor, and the acceleration with a loud lead-in zeroed, g.

    Axle times in s (None: :func:`find_wheel_impacts`), basin half-length in m.
    Done before any transform, so that a loud at-rest lead-in (wake-up remains: ringing, hiss
    and a decaying offset that the double integration turns into metres) is zeroed before the
    spectrum is taken.
    """
    fs_hz, speed_mps = setup.fs_hz, setup.speed_mps
    if axle_times_s is None:
        from app.processing.impacts import find_wheel_impacts

        axle_times_s = find_wheel_impacts(acc_g, fs_hz)
    axle_times_s = np.asarray(axle_times_s, dtype=np.float64)
    if not axle_times_s.size:
        return _AxleRest(axle_times_s, None, 0.0, 0), acc_g
    rest = axle_at_rest_mask(
        setup.n, fs_hz, speed_mps, axle_times_s, basin_half_length_m=basin_half_length_m
    )
    floor_psd, n_zeroed = _rest_noise_floor(acc_g, fs_hz, rest)
    if n_zeroed and zero_loud_lead_in:
        acc_g = _zero_lead_in(acc_g, fs_hz, n_zeroed)
    else:
        n_zeroed = 0
    return _AxleRest(axle_times_s, rest, floor_psd, n_zeroed), acc_g


def _search_spectrum(
    acc_g: np.ndarray, setup: _FdiSetup
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Displacement spectrum for the search, and the convolution path's pieces.

    Returns
    -------
    spec : ndarray, complex
        Displacement bins, mm (unnormalised FFT): 0..n_bins-1 on the convolution path, else
        all N//2+1 (:func:`displacement_spectrum`).
    a_det : ndarray or None
        Detrended acceleration, g (convolution path only).
    spec_conv : ndarray or None
        Its length-L spectrum (convolution path only), reused by :func:`full_band_conv`.
    """
    if not setup.use_conv:
        return displacement_spectrum(acc_g, setup.fs_hz, setup.n_fft), None, None
    a_det = quadratic_detrend(acc_g)
    # The length-L spectrum of the convolution serves the low bins too (and is reused by
    # full_band_conv after the search); the chirp-z transform for the rare (L, N) pairs
    # with too many fractional offsets.
    n_conv = conv_length(setup.n)
    spec_conv = sfft.rfft(a_det, n=n_conv, workers=1)
    spec = low_bins_from_conv_spectrum(spec_conv, n_conv, setup.n_fft, setup.n_bins)
    if spec is None:
        spec = low_bins(a_det, setup.n_fft, setup.n_bins)
    spec *= _fdi_factor(setup.n_fft, setup.fs_hz, setup.n_bins)
    return spec, a_det, spec_conv


def _base_params(method: str, cutoff_search: str, setup: _FdiSetup) -> dict[str, Any]:
    """The ``params`` every result has: method, search, FFT and coarse grid (Hz, bins)."""
    return {
        "method": method,
        "cutoff_search": cutoff_search,
        "fmax_hz": setup.fmax_hz,
        "n_fft": setup.n_fft,
        "bin_hz": setup.fs_hz / setup.n_fft,
        "decimation": setup.q,
        "baseline_cutoff_hz": setup.base_cut_hz,
        "fft_path": "convolution" if setup.use_conv else "padded",
    }


@dataclass(frozen=True)
class _BasinRestoration:
    """Fitted Winkler basins and what they add to the robust criterion.

    Attributes
    ----------
    fit : BasinFit
        The fitted basins (:func:`.basin.fit_basins`).
    axle_times_s : ndarray
        Axle times the basins belong to, s.
    model_all : ndarray, complex
        Model displacement spectrum, mm (unnormalised FFT), of bins 0..k_model: the largest of
        p_max, the 15 Hz bin and the ``shrink_fmax_hz`` bin (within the spectrum).
    bias_k : ndarray, shape (p_max,)
        Expected mean-square error added by restoring each bin 1..p_max, mm^2.
    tail_k : ndarray, shape (p_max + 1,)
        Integrated noise left above f_p for p = 0..p_max, mm^2.
    noise_psd : float
        At-rest acceleration noise PSD, (mm/s^2)^2/Hz.
    """

    fit: BasinFit
    axle_times_s: np.ndarray
    model_all: np.ndarray
    bias_k: np.ndarray
    tail_k: np.ndarray
    noise_psd: float


@dataclass(frozen=True)
class _BasinOptions:
    """The basin-restoration options of :func:`reconstruct_displacement` (its ``basin_band_hz``,
    ``basin_gls``, ``basin_beta_prior``, ``basin_delta_prior``, ``shrink_fmax_hz`` and
    ``uncertain_above``, same units)."""

    band_hz: tuple[float, float] | None
    gls: bool
    beta_prior: tuple[float, float] | None
    delta_prior: tuple[float, float] | None
    shrink_fmax_hz: float
    uncertain_above: float


def _restore_basins(
    spec: np.ndarray,
    acc_g: np.ndarray,
    rest: np.ndarray,
    setup: _FdiSetup,
    axles: _AxleRest,
    params: dict[str, Any],
    opts: _BasinOptions,
) -> _BasinRestoration:
    """Fit the basins, their model spectrum and the restoration bias (robust method).

    ``spec[0]`` (the DC the integration cannot see) is set to the model's, in place; the fit's
    figures and the relative uncertainty go into ``params``.
    """
    fs_hz, speed_mps, n_fft, p_max = setup.fs_hz, setup.speed_mps, setup.n_fft, setup.p_max
    basin_band_hz = opts.band_hz
    if basin_band_hz is None:
        scale = max(1.0, speed_mps / 40.0)
        basin_band_hz = (3.0 * scale, 15.0 * scale)
    noise_psd = axles.floor_psd
    fit = fit_basins(
        spec,
        n_fft,
        fs_hz,
        speed_mps,
        axles.axle_times_s,
        band_hz=basin_band_hz,
        noise_psd=noise_psd if opts.gls else 0.0,
        n_samples=setup.n,
        beta_prior=opts.beta_prior,
        delta_prior=opts.delta_prior,
    )
    k15 = max(p_max, int(np.floor(15.0 * n_fft / fs_hz)))
    # One model spectrum for the bias (bins 0..k15) and, after the search, the
    # Wiener-type estimate (bins p_opt+1..k_hi <= shrink_fmax_hz): sliced, not redone.
    k_model = max(k15, min(spec.size - 1, int(np.floor(opts.shrink_fmax_hz * n_fft / fs_hz))))
    model_all = basin_spectrum(
        fit, np.arange(k_model + 1), n_fft, fs_hz, speed_mps, axles.axle_times_s
    )
    model = model_all[: k15 + 1]
    bias_k, tail_k, rho, noise_psd = _restoration_bias(
        spec, model, n_fft, setup.n, fs_hz, acc_g, rest, p_max, psd=noise_psd
    )
    spec[0] = model[0]  # the DC the integration cannot see
    params.update(_restoration_params(fit, basin_band_hz, rho, noise_psd, opts))
    return _BasinRestoration(fit, axles.axle_times_s, model_all, bias_k, tail_k, noise_psd)


def _restoration_params(
    fit: BasinFit,
    basin_band_hz: tuple[float, float],
    rho: float,
    noise_psd: float,
    opts: _BasinOptions,
) -> dict[str, Any]:
    """The ``params`` of the basin restoration: fit (1/m, m), band (Hz), PSD, uncertainty.

    ``rho`` is the relative model misfit of :func:`_restoration_bias`, ``noise_psd`` in
    (mm/s^2)^2/Hz.
    """
    out: dict[str, Any] = dict(
        restoration="winkler_basins",
        basin_beta_per_m=fit.beta_per_m,
        basin_delta_m=fit.delta_m,
        basin_residual=fit.residual,
        basin_band_hz=list(basin_band_hz),
        basin_relative_error=rho,
        basin_amplitude_rel_std=fit.amplitude_rel_std,
        basin_beta_std_per_m=fit.beta_std_per_m,
        basin_beta_own_per_m=fit.beta_own_per_m,
        basin_delta_std_m=fit.delta_std_m,
        basin_delta_own_m=fit.delta_own_m,
        noise_psd_mm2_s4_hz=noise_psd,
    )
    if opts.beta_prior is not None:
        out["basin_beta_prior"] = [float(x) for x in opts.beta_prior]
    if opts.delta_prior is not None:
        out["basin_delta_prior"] = [float(x) for x in opts.delta_prior]
    # Per-passage relative uncertainty of the restored basins: noise propagated
    # through the fit, combined with the measured model misfit (both relative to the
    # basin amplitude). A screening aid, see docs/reconstruction.md for how well it
    # ranks the actual errors.
    unc = float(np.hypot(fit.amplitude_rel_std, np.sqrt(rho)))
    out.update(disp_rel_uncertainty=unc, uncertain=bool(not unc <= opts.uncertain_above))
    return out


@dataclass(frozen=True)
class _Criterion:
    """Mask, baselines and score of one method's cut-off criterion.

    Attributes
    ----------
    rest : ndarray of bool, shape (T,)
        At-rest samples (the result's ``at_rest``).
    final_op : PaperBaseline | SplineBaseline | _ZeroBaseline
        Baseline subtracted from the result (on the coarse grid).
    crit_op : PaperBaseline | SplineBaseline | _ZeroBaseline
        Baseline inside the criterion (the robust one without the held-out samples).
    score : callable
        (d_bd (K, Tc), bins (K,)) -> criterion (K,), lower is better (Eq. 11, or mm^2).
    lower_bound : ndarray, shape (p_max,), or None
        A floating-point lower bound of every bin's score, with which the search skips the
        bins that cannot win (robust; Eq. 11 has no useful one).
    low_spec : ndarray, complex, shape (p_max,), or None
        Model bins that replace the removed bins 1..p, mm (None: brick-wall high-pass).
    restoration : _BasinRestoration or None
        The fitted basins (robust with restoration), for the Wiener-type step.
    """

    rest: np.ndarray
    final_op: _BaselineOp
    crit_op: _BaselineOp
    score: _Score
    lower_bound: np.ndarray | None
    low_spec: np.ndarray | None
    restoration: _BasinRestoration | None

    def cutoff_problem(self, spec: np.ndarray, setup: _FdiSetup) -> CutoffProblem:
        """The cut-off candidates of displacement spectrum ``spec`` (mm) under this criterion."""
        return CutoffProblem(
            spec,
            setup.n_fft,
            setup.n,
            setup.fs_hz,
            setup.q,
            setup.p_max,
            self.crit_op,
            self.score,
            self.low_spec,
        )


def _paper_criterion(acc_g: np.ndarray, setup: _FdiSetup, params: dict[str, Any]) -> _Criterion:
    """Paper method: 2 m envelope mask, PLI + 10 m low-pass baseline, Eq. 11 (acc_g in g)."""
    rest = paper_at_rest_mask(acc_g, setup.fs_hz, setup.speed_mps)
    final_op = PaperBaseline(rest[:: setup.q], setup.fs_c, setup.base_cut_hz)
    q = setup.q
    params.update(mask="envelope_2m_2pct", baseline="pli_lowpass", criterion="eq11")
    return _Criterion(
        rest=rest,
        final_op=final_op,
        crit_op=final_op,
        score=lambda d, ps: eq11_objective(d, q),
        lower_bound=None,
        low_spec=None,
        restoration=None,
    )


def _robust_rest_mask(
    acc_g: np.ndarray, setup: _FdiSetup, axles: _AxleRest, params: dict[str, Any]
) -> np.ndarray:
    """At-rest samples of the robust method: the axle mask, or without axles the envelope mask.

    The choice (and the zeroed lead-in, s) goes into ``params``; ``acc_g`` in g.
    """
    if axles.rest is not None:
        params["mask"] = "axles"
        params["lead_in_zeroed_s"] = axles.n_zeroed / setup.fs_hz
        return axles.rest
    rest = paper_at_rest_mask(acc_g, setup.fs_hz, setup.speed_mps)
    params["mask"] = "envelope_2m_2pct (no impacts found)"
    return rest


def _heldout_rest(
    rest_c: np.ndarray, fs_c: float, q: int, n_zeroed: int
) -> tuple[np.ndarray, float]:
    """Held-out at-rest coarse samples of the robust criterion, and the gap they mimic, s.

    The gap is the median loaded segment on the coarse grid (rate ``fs_c``, Hz; 0.3 s
    without one), clipped to 0.05-1 s; the ``n_zeroed`` zeroed lead-in samples (full rate,
    decimation ``q``) are never held out.
    """
    loaded = segments(~rest_c)
    gap_s = float(np.median(loaded[:, 1] - loaded[:, 0])) / fs_c if loaded.size else 0.3
    gap_s = float(np.clip(gap_s, 0.05, 1.0))
    held = heldout_mask(rest_c, fs_c, gap_s, pin_s=max(0.05, 0.5 * gap_s))
    held[: -(-n_zeroed // q)] = False  # zeroed samples tell nothing about the wander
    return held, gap_s


def _robust_score(
    bias_k: np.ndarray,
    tail_k: np.ndarray,
    held: np.ndarray,
    rest_c: np.ndarray,
    final_op: _BaselineOp,
    setup: _FdiSetup,
    pin_baseline: bool,
) -> tuple[_BaselineOp, _Score, np.ndarray, str]:
    """Criterion baseline, score (mm^2), the score's lower bound and the criterion's name.

    ``bias_k`` and ``tail_k`` as in :class:`_BasinRestoration` (zeros without restoration),
    ``held`` the held-out coarse samples of the at-rest ``rest_c``.
    """
    # Criterion: expected mean-square error of the result, in mm^2:
    #   measured residual on held-out at-rest pieces (what the pins leave)
    # + restoration bias of the bins 1..p (basin misfit, see _restoration_bias)
    # + integrated noise left above f_p (at-rest noise PSD / omega^4, unpinned).
    bias = np.concatenate([[0.0], np.cumsum(bias_k)])
    tail = tail_k
    # The score minus its held-out term (>= 0): a floating-point lower bound of every bin's
    # score, with which the search skips the bins that cannot win (same optimum).
    ps_all = np.arange(1, setup.p_max + 1)
    lower_bound = bias[ps_all] + tail[ps_all]
    if not held.any():
        name = "restoration_bias + noise_tail (no held-out rest)"
        return final_op, lambda d, ps: bias[ps] + tail[ps], lower_bound, name
    crit_op = (
        SplineBaseline(rest_c & ~held, setup.fs_c, setup.base_cut_hz) if pin_baseline else final_op
    )

    def score(d: np.ndarray, ps: np.ndarray) -> np.ndarray:
        return heldout_objective(d, held) + bias[ps] + tail[ps]

    return crit_op, score, lower_bound, "heldout_rest + restoration_bias + noise_tail"


def _robust_criterion(
    acc_g: np.ndarray,
    spec: np.ndarray,
    setup: _FdiSetup,
    axles: _AxleRest,
    params: dict[str, Any],
    *,
    basin_half_length_m: float,
    basin_restore: bool,
    basin: _BasinOptions,
    pin_baseline: bool,
) -> _Criterion:
    """Robust method: axle mask, basin restoration, spline baseline, held-out criterion.

    May set ``spec[0]`` in place (:func:`_restore_basins`); the choices go into ``params``.
    Options as in :func:`reconstruct_displacement` (m, Hz).
    """
    rest = _robust_rest_mask(acc_g, setup, axles, params)
    rest_c = rest[:: setup.q]
    restoration = None
    if basin_restore and axles.axle_times_s.size:
        restoration = _restore_basins(spec, acc_g, rest, setup, axles, params, basin)
        bias_k, tail_k = restoration.bias_k, restoration.tail_k
    else:
        bias_k, tail_k = np.zeros(setup.p_max), np.zeros(setup.p_max + 1)
        params["restoration"] = "none"
    final_op: _BaselineOp = (
        SplineBaseline(rest_c, setup.fs_c, setup.base_cut_hz) if pin_baseline else _ZeroBaseline()
    )
    held, gap_s = _heldout_rest(rest_c, setup.fs_c, setup.q, axles.n_zeroed)
    params.update(
        baseline="smoothing_spline" if pin_baseline else "none",
        n_axles_mask=int(axles.axle_times_s.size),
        basin_half_length_m=basin_half_length_m,
        heldout_gap_s=gap_s,
        heldout_samples=int(held.sum()),
    )
    crit_op, score, lower_bound, name = _robust_score(
        bias_k, tail_k, held, rest_c, final_op, setup, pin_baseline
    )
    params["criterion"] = name
    low_spec = None if restoration is None else restoration.model_all[1 : setup.p_max + 1]
    return _Criterion(rest, final_op, crit_op, score, lower_bound, low_spec, restoration)


def _cutoff_bin(
    prob: CutoffProblem,
    setup: _FdiSetup,
    cutoff_hz: float | None,
    lower_bound: np.ndarray | None,
) -> tuple[int, tuple[float, np.ndarray] | None]:
    """Cut-off bin p: that of the given ``cutoff_hz`` (Hz), else the exhaustive search's best.

    Returned with the winner's (score, coarse samples) when the search has them, else None.
    """
    if cutoff_hz is not None:
        return max(0, int(np.floor(cutoff_hz * setup.n_fft / setup.fs_hz + 1e-9))), None
    scores = prob.exhaustive(lower=lower_bound)
    p_opt = int(np.argmin(scores)) + 1
    # The search already has the winner's score and coarse samples (equal to what
    # from_full_band recomputes, to rounding).
    if prob.best_coarse is None:
        return p_opt, None
    return p_opt, (float(scores[p_opt - 1]), prob.best_coarse)


def _conv_candidate(
    prob: CutoffProblem,
    setup: _FdiSetup,
    p_opt: int,
    known: tuple[float, np.ndarray] | None,
    a_det: np.ndarray,
    spec_conv: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Criterion value, full-rate displacement (mm) and coarse samples of bin ``p_opt``.

    From the length ~2T convolution of the detrended acceleration ``a_det`` (g) whose
    spectrum is ``spec_conv``; ``known`` as from :func:`_cutoff_bin`.
    """
    if p_opt > setup.p_max:
        raise ValueError("cutoff_hz above fmax_hz on the convolution path")
    prob.irffts += 1
    # The candidate's low sinusoids and DC go into the convolution's spectrum (no
    # evaluation at every sample) where the window weights exist.
    minus = low_sinusoids_conv_spectrum(
        prob.low_amplitudes(p_opt), conv_length(setup.n), setup.n_fft
    )
    if minus is not None:
        full = full_band_conv(a_det, setup.fs_hz, setup.n_fft, spec_conv, minus, prob.dc_offset())
    else:
        full = full_band_conv(a_det, setup.fs_hz, setup.n_fft, spec_conv)
    return prob.from_full_band(p_opt, full, known, minus is not None)


def _search_cutoff(
    prob: CutoffProblem,
    setup: _FdiSetup,
    lower_bound: np.ndarray | None,
    cutoff_search: Search,
    cutoff_hz: float | None,
    a_det: np.ndarray | None,
    spec_conv: np.ndarray | None,
    params: dict[str, Any],
) -> tuple[int, float, np.ndarray, np.ndarray]:
    """Cut-off bin p, its criterion value, full-rate displacement (mm) and coarse samples.

    A fixed ``cutoff_hz`` (Hz) or the exhaustive search, evaluated on the convolution path or
    the padded one; or the two-stage scan (its visited candidates go into ``params``).
    ``a_det`` and ``spec_conv`` as from :func:`_search_spectrum`.
    """
    if cutoff_hz is not None or cutoff_search == "exhaustive":
        p_opt, known = _cutoff_bin(prob, setup, cutoff_hz, lower_bound)
        if setup.use_conv:
            assert a_det is not None and spec_conv is not None  # the convolution path has them
            return (p_opt, *_conv_candidate(prob, setup, p_opt, known, a_det, spec_conv))
        return (p_opt, *prob.candidate(p_opt))
    if cutoff_search == "two_stage":
        p_opt, objective, (d_int, dc), info = prob.two_stage()
        params["visited"] = info["visited"]
        return p_opt, objective, d_int, dc
    raise ValueError(f"unknown cutoff_search {cutoff_search!r}")


def _wiener_above_cutoff(
    d_int: np.ndarray,
    dc: np.ndarray,
    spec: np.ndarray,
    restoration: _BasinRestoration,
    p_opt: int,
    setup: _FdiSetup,
    shrink_fmax_hz: float,
    params: dict[str, Any],
) -> np.ndarray:
    """Wiener-type estimate above f_p: added to ``d_int`` (mm) in place; new coarse samples.

    Bins p_opt+1 .. ``shrink_fmax_hz`` (Hz) become model + W (measured - model)
    (:func:`.basin.shrink_residual`); without such bins ``dc`` is returned as it is.
    """
    n, n_fft, fs_hz, q = setup.n, setup.n_fft, setup.fs_hz, setup.q
    k_hi = min(spec.size - 1, int(np.floor(shrink_fmax_hz * n_fft / fs_hz)))
    if k_hi <= p_opt + 1:
        return dc
    # Above f_p: model + W (measured - model) instead of the raw bins (see basin.py). The
    # change is band-limited below shrink_fmax_hz, so it is added in the time domain from
    # one small inverse FFT on a grid >= 16x that band (linear interpolation error < 1 %
    # of the correction); the search result and its objective are left as they are.
    k = np.arange(p_opt + 1, k_hi + 1)
    change, w = shrink_residual(
        spec[k],
        restoration.fit,
        k,
        n_fft,
        n,
        fs_hz,
        setup.speed_mps,
        restoration.axle_times_s,
        restoration.noise_psd,
        model=restoration.model_all[p_opt + 1 : k_hi + 1],
    )
    q2 = min(q, _decimation(fs_hz, 16.0 * shrink_fmax_hz, n_fft))
    part = np.zeros(n_fft // q2 // 2 + 1, dtype=complex)
    part[k] = change
    corr = sfft.irfft(part, n=n_fft // q2, workers=1)[: -(-n // q2)] / q2
    _add_interpolated(d_int, corr, q2, n)
    params.update(shrink_fmax_hz=shrink_fmax_hz, shrink_mean_weight=float(np.mean(w)))
    return dc + corr[:: q // q2][: dc.size]


def _add_interpolated(d_int: np.ndarray, corr: np.ndarray, step: int, n: int) -> None:
    """Add ``corr`` (every ``step``-th of ``n`` samples, mm) to ``d_int`` interpolated, in place.

    np.interp's arithmetic (no search), in blocks of whole grid steps: no full-length
    temporaries.
    """
    blk = (1 << 18) // step
    for a in range(0, corr.size, blk):
        lo, hi = a * step, min(n, (a + blk) * step)
        seg = corr[a : min(corr.size, a + blk + 1)]
        d_int[lo:hi] += _interp_regular(seg, step, hi - lo)


def reconstruct_displacement(
    acc_g: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    *,
    method: Method = "robust",
    cutoff_search: Search = "exhaustive",
    fmax_hz: float | None = None,
    axle_times_s: np.ndarray | None = None,
    basin_half_length_m: float = 5.0,
    basin_restore: bool = True,
    basin_band_hz: tuple[float, float] | None = None,
    pin_baseline: bool = True,
    baseline_wavelength_m: float = 10.0,
    coarse_hz: float = 300.0,
    max_resolution_hz: float = 0.04,
    cutoff_hz: float | None = None,
    fft_path: FftPath = "auto",
    basin_gls: bool = True,
    shrink_fmax_hz: float = 80.0,
    uncertain_above: float = 0.10,
    zero_loud_lead_in: bool = True,
    basin_beta_prior: tuple[float, float] | None = None,
    basin_delta_prior: tuple[float, float] | None = None,
) -> Reconstruction:
    """Reconstruct sleeper displacement from sleeper acceleration.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Sleeper acceleration, g, positive down (after screening / transient cut).
    fs_hz : float
        Sampling rate, Hz.
    speed_mps : float
        Train speed, m/s (mask lengths and the 10 m baseline low-pass).
    method : {"robust", "paper"}
        "robust" (default, see module docstring) or the literal paper reference.
    cutoff_search : {"exhaustive", "two_stage"}
        Every bin in (0, fmax] from one inverse FFT, or the paper's two-stage scan.
    fmax_hz : float, optional
        Upper end of the cut-off search range, Hz. Default: 2 Hz (paper f0) for "paper", 4 Hz
        for "robust" (its restored low band lets it cut more of the integrated noise).
    axle_times_s : ndarray, optional
        Axle times for the robust mask, s; default: :func:`find_wheel_impacts` on ``acc_g``.
    basin_half_length_m : float
        Robust mask: loaded within this distance of an axle, m (the synthetic influence lines
        are within 0.2 % of their peak beyond 5 m; at 4 m the uplift lobe is still ~3 %).
    basin_restore : bool
        Robust: replace the removed bins by the fitted Winkler basins (:mod:`.basin`).
    basin_band_hz : (float, float), optional
        Robust: band of the basin fit, Hz. Default 3-15 Hz, scaled by speed / 40 m/s above
        40 m/s (a fixed band of wavelengths, 2.7-13 m, where the basin's spectrum has its knee;
        never lower than 3 Hz, where the doubly integrated noise swamps the bins).
    pin_baseline : bool
        Robust: subtract the smoothing-spline baseline through the at-rest samples.
    baseline_wavelength_m : float
        Baseline smoothing wavelength, m (cut-off speed / wavelength; paper: 10 m).
    coarse_hz : float
        Rate of the coarse grid on which baselines and criteria are evaluated, Hz.
    max_resolution_hz : float
        Largest bin spacing of the zero-padded FFT, Hz.
    cutoff_hz : float, optional
        Fix f_p instead of searching (the criterion is still reported).
    fft_path : {"auto", "padded", "convolution"}
        How the N-point FDI is evaluated; the result is the same to rounding. "padded": rfft and
        irfft of N. "convolution": the output from a length ~2T convolution with the cached
        FDI kernel (:func:`full_band_conv`) and the low bins from that convolution's spectrum
        (:func:`low_bins_from_conv_spectrum`, or a chirp-z transform), about 4x cheaper at
        5 s / 20 kHz. "auto" takes the convolution path when it pays
        (:func:`conv_path_pays`) and the search is exhaustive or fixed; the two-stage scan
        always uses the padded N-point transforms of the paper (one IFFT per candidate).
    basin_gls : bool
        Robust: refit the basins with the bins weighted by their expected signal-to-noise ratio
        (generalised least squares with the at-rest noise PSD; :func:`.basin.fit_basins`).
    shrink_fmax_hz : float
        Robust: above f_p and up to this frequency, the measured bins are replaced by the
        Wiener-type estimate model + W (measured - model) (:func:`.basin.shrink_residual`);
        0 disables it.
    uncertain_above : float
        Robust: ``params["uncertain"]`` is set when ``params["disp_rel_uncertainty"]`` (the
        estimated relative standard error of the restored basins) exceeds this.
    zero_loud_lead_in : bool
        Robust, with axles: if the at-rest samples before the first axle hold a block louder
        than 4x the at-rest noise floor (wake-up remains the screening left), they are set
        to zero (a 20 ms raised-cosine ramp at their end) before any transform, and left out
        of the held-out criterion. The sleeper is at rest there, so the true acceleration is
        ~0; ``params["lead_in_zeroed_s"]`` says how much was zeroed.
    basin_beta_prior : (float, float), optional
        Robust: (mean, std) of the basin stiffness parameter beta, 1/m, known from earlier
        passages over the same sleeper (:func:`.basin.pool_beta` of their
        ``params["basin_beta_own_per_m"]`` and ``params["basin_beta_std_per_m"]``); passed to
        :func:`.basin.fit_basins` and recorded as ``params["basin_beta_prior"]``. None
        (default): this passage alone. ``params["basin_beta_own_per_m"]`` is the passage's
        own beta before the prior (equal to ``basin_beta_per_m`` without one).
    basin_delta_prior : (float, float), optional
        Robust: (mean, std) of the basin's impact-to-axle offset delta, m, the same way
        (``params["basin_delta_own_m"]``, ``params["basin_delta_std_m"]``; recorded as
        ``params["basin_delta_prior"]``). None (default): this passage alone.

    Returns
    -------
    Reconstruction
    """
    acc_g = _checked_acceleration(acc_g, fs_hz, speed_mps)
    if fmax_hz is None:
        fmax_hz = 2.0 if method == "paper" else 4.0
    _check_options(method, cutoff_search, cutoff_hz, fmax_hz)
    setup = _fdi_setup(
        acc_g.size,
        fs_hz,
        speed_mps,
        fmax_hz,
        baseline_wavelength_m=baseline_wavelength_m,
        coarse_hz=coarse_hz,
        max_resolution_hz=max_resolution_hz,
        cutoff_search=cutoff_search,
        cutoff_hz=cutoff_hz,
        fft_path=fft_path,
    )
    axles: _AxleRest | None = None
    if method == "robust":
        axles, acc_g = _axle_rest(
            acc_g, setup, axle_times_s, basin_half_length_m, zero_loud_lead_in
        )
    spec, a_det, spec_conv = _search_spectrum(acc_g, setup)
    params = _base_params(method, cutoff_search, setup)
    if method == "paper":
        crit = _paper_criterion(acc_g, setup, params)
    elif method == "robust":
        assert axles is not None  # set above
        crit = _robust_criterion(
            acc_g,
            spec,
            setup,
            axles,
            params,
            basin_half_length_m=basin_half_length_m,
            basin_restore=basin_restore,
            basin=_BasinOptions(
                basin_band_hz,
                basin_gls,
                basin_beta_prior,
                basin_delta_prior,
                shrink_fmax_hz,
                uncertain_above,
            ),
            pin_baseline=pin_baseline,
        )
    else:
        raise ValueError(f"unknown method {method!r}")
    prob = crit.cutoff_problem(spec, setup)
    t_search = time.thread_time()
    p_opt, objective, d_int, dc = _search_cutoff(
        prob, setup, crit.lower_bound, cutoff_search, cutoff_hz, a_det, spec_conv, params
    )
    params["search_s"] = time.thread_time() - t_search  # CPU s, incl. the final inverse FFT
    del spec_conv  # the length-L spectrum is not held through the last steps (peak memory)
    if crit.restoration is not None:
        dc = _wiener_above_cutoff(
            d_int, dc, spec, crit.restoration, p_opt, setup, shrink_fmax_hz, params
        )
    disp = d_int - _interp_regular(crit.final_op.apply(dc), setup.q, setup.n)
    params["inverse_ffts"] = prob.irffts
    return Reconstruction(
        disp_mm=disp,
        at_rest=crit.rest,
        cutoff_hz=p_opt * fs_hz / setup.n_fft,
        objective=objective,
        method=method,
        params=params,
    )
