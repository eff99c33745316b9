"""Indicators on hand-checkable signals (paper section 6)."""

from __future__ import annotations

import numpy as np
import pytest

from app.processing.axles import AxleDetection
from app.processing.indicators import (
    compute_indicators,
    fft_filter,
    long_wave_energy_share,
    signature,
    spatial_band,
)
from app.processing.result import SIGNATURE_GRID_M

FS_HZ = 20000.0


def one_bogie(
    centre_s: float, axle_disp_mm=(1.0, 1.2), max_disp_mm: float = 1.2, half_s: float = 0.03
) -> AxleDetection:
    return AxleDetection(
        axle_times_s=np.array([centre_s - half_s, centre_s + half_s]),
        axle_disp_mm=np.array(axle_disp_mm),
        bogie_times_s=np.array([centre_s]),
        bogie_max_disp_mm=np.array([max_disp_mm]),
        bogie_axles=[(0, 1)],
        last_bogie=0,
        method="impacts",
    )


def time_s(duration_s: float) -> np.ndarray:
    return np.arange(int(duration_s * FS_HZ)) / FS_HZ


@pytest.mark.parametrize(
    ("wavelength_m", "in_band"), [(0.5, True), (0.2, True), (2.0, False), (0.05, False)]
)
def test_band_rms_of_pure_sinusoid(wavelength_m: float, in_band: bool) -> None:
    v, amp = 40.0, 0.1
    t = time_s(2.0)
    disp = amp * np.sin(2 * np.pi * v / wavelength_m * t)
    ind = compute_indicators(np.ones_like(t), disp, FS_HZ, v, one_bogie(1.0))
    expected = amp / np.sqrt(2) if in_band else 0.0
    assert ind.band_rms_mm == pytest.approx(expected, abs=0.02 * amp)


def test_band_follows_speed() -> None:
    # The same 0.5 m wavelength is 40 Hz at 20 m/s and 120 Hz at 60 m/s: in band at both.
    t = time_s(2.0)
    for v in (20.0, 60.0):
        disp = np.sin(2 * np.pi * v / 0.5 * t)
        band = spatial_band(disp, FS_HZ, v, 0.1, 1.0)
        assert np.sqrt(np.mean(band[5000:-5000] ** 2)) == pytest.approx(1 / np.sqrt(2), rel=0.02)
    # A 2 m wavelength at 60 m/s is 30 Hz; a fixed 40-400 Hz band would be wrong either way.
    disp = np.sin(2 * np.pi * 30.0 * t)
    assert np.max(np.abs(spatial_band(disp, FS_HZ, 60.0, 0.1, 1.0)[5000:-5000])) < 0.02


def test_fft_filter_is_zero_phase() -> None:
    t = time_s(1.0)
    x = np.sin(2 * np.pi * 50 * t)
    y = fft_filter(x, FS_HZ, 10.0, 100.0)
    mid = slice(4000, 16000)
    # 2 % allows the brick wall's Gibbs ripple; a phase lag of 1.2 degrees would exceed it.
    np.testing.assert_allclose(y[mid], x[mid], atol=0.02)


def test_long_wave_energy_share_of_two_tones() -> None:
    v = 40.0
    t = time_s(0.2)  # 8 m of travel
    a_long, a_short = 1.0, 0.5
    x = a_long * np.sin(2 * np.pi * v / 2.0 * t) + a_short * np.sin(2 * np.pi * v / 0.2 * t)
    share = long_wave_energy_share(x, FS_HZ, v, 0.5)
    assert share == pytest.approx(a_long**2 / (a_long**2 + a_short**2), abs=0.01)
    # Parseval: a constant is all long-wave.
    assert long_wave_energy_share(np.full(1000, 2.0), FS_HZ, v) == pytest.approx(1.0)


def test_signature_on_spatial_grid() -> None:
    v, centre = 50.0, 1.0
    t = time_s(2.0)
    x_m = (t - centre) * v
    disp = np.exp(-((x_m - 0.5) ** 2))  # peak 0.5 m after the centre
    sig = signature(disp, FS_HZ, v, centre)
    assert sig.shape == SIGNATURE_GRID_M.shape
    assert SIGNATURE_GRID_M[np.argmax(sig)] == pytest.approx(0.5)
    np.testing.assert_allclose(sig, np.exp(-((SIGNATURE_GRID_M - 0.5) ** 2)), atol=1e-6)
    # Near the end of the recording the grid leaves the data: NaN, flagged.
    late = compute_indicators(np.ones_like(t), disp, FS_HZ, v, one_bogie(1.95))
    assert np.isnan(late.last_bogie_signature_mm[-1])
    assert "signature_truncated" in late.flags


def test_maxima_means_and_quasi_static() -> None:
    v = 40.0
    t = time_s(2.0)
    x_m = (t - 1.0) * v
    basin = 1.5 * np.exp(-((x_m / 1.5) ** 2))
    ripple = 0.2 * np.sin(2 * np.pi * v / 0.25 * t)  # 0.25 m wavelength: dynamic
    disp = basin + ripple
    det = one_bogie(1.0, axle_disp_mm=(1.4, 1.6), max_disp_mm=1.7)
    ind = compute_indicators(np.array([0.5, -3.0, 2.0]), disp, FS_HZ, v, det)
    assert ind.peak_acc_g == 3.0
    assert ind.mean_axle_max_disp_mm == pytest.approx(1.5)
    assert ind.last_bogie_max_disp_mm == 1.7
    assert ind.max_disp_mm == pytest.approx(np.max(disp))
    assert ind.quasi_static_max_disp_mm == pytest.approx(1.5, abs=0.02)
    assert ind.band_rms_mm == pytest.approx(0.2 / np.sqrt(2), rel=0.05)


@pytest.mark.parametrize("n", [4001, 4002, 9973])  # odd, even, prime lengths
def test_filters_equal_the_mirrored_fft_definition(n: int) -> None:
    # The filters are computed with a DCT-II; they must be the brick wall applied to the rfft
    # of the explicit mirror extension [x, x[::-1]], bin for bin (module docstring).
    from scipy import fft as sfft

    from app.processing.indicators import _band_and_quasi_static

    rng = np.random.default_rng(n)
    x = np.cumsum(rng.standard_normal(n)) + 0.3 * rng.standard_normal(n)
    spec = sfft.rfft(np.concatenate([x, x[::-1]]))
    f = sfft.rfftfreq(2 * n, 1.0 / FS_HZ)

    def reference(keep: np.ndarray) -> np.ndarray:
        return sfft.irfft(np.where(keep, spec, 0.0), 2 * n)[:n]

    v = 37.0
    band, quasi = _band_and_quasi_static(x, FS_HZ, v, (0.1, 1.0), 1.0)
    scale = np.max(np.abs(x))
    np.testing.assert_allclose(band, reference((f >= v / 1.0) & (f <= v / 0.1)), atol=1e-12 * scale)
    np.testing.assert_allclose(quasi, reference(f <= v / 1.0), atol=1e-12 * scale)
    np.testing.assert_allclose(
        fft_filter(x, FS_HZ, 10.0, 500.0), reference((f >= 10.0) & (f <= 500.0)), atol=1e-12 * scale
    )
    np.testing.assert_allclose(
        fft_filter(x, FS_HZ, None, 50.0), reference(f <= 50.0), atol=1e-12 * scale
    )
