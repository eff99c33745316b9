"""Spatial spectrum and band-pass of signatures."""

import numpy as np
import pytest

from app.monitoring.spectra import (
    band_pass_signature,
    band_rms,
    long_wave_energy_share,
    long_wave_signature,
    spatial_spectrum,
)

DX = 0.05
X = np.arange(160) * DX  # 8 m periodic length: wavenumbers m / 8 m are exact FFT bins


def wave(k_per_m, amp):
    """Cosine shifted by half a sample: N-periodic AND equal at both end points, so the
    end-point detrend only touches the mean and the filters can be checked exactly."""
    return amp * np.cos(2 * np.pi * k_per_m * (X + DX / 2))


def test_sine_amplitude_and_wavenumber():
    sig = wave(2.5, 0.2)  # 0.4 m wavelength, 0.2 mm
    s = spatial_spectrum(sig, DX)
    i = np.argmax(s.amplitude_mm)
    assert s.wavenumber_per_m[i] == pytest.approx(2.5)
    assert s.amplitude_mm[i] == pytest.approx(0.2, rel=1e-9)


def test_band_pass_keeps_0p1_to_1m_only():
    long = wave(0.25, 1.0)  # 4 m wavelength: removed
    mid = wave(4.0, 0.05)  # 0.25 m: kept
    ramp = 0.3 + 0.01 * np.arange(X.size)  # a tilt of the whole basin: not dynamic
    b = band_pass_signature(long + mid + ramp, DX)
    np.testing.assert_allclose(b, mid, atol=1e-9)
    # RMS of a sinusoid is A / sqrt(2)
    assert band_rms(long + mid + ramp, DX) == pytest.approx(0.05 / np.sqrt(2), rel=1e-6)
    lw = long_wave_signature(long + mid + ramp, DX)
    np.testing.assert_allclose(lw, long + ramp, atol=1e-9)


def test_end_point_line_is_not_band_energy():
    # a pure ramp has no dynamic content, only the periodic-extension jump would create some
    ramp = np.linspace(0.0, 1.0, 161)
    assert band_rms(ramp, DX) < 1e-12


def test_long_wave_share_of_a_basin_is_high():
    g = np.linspace(-4, 4, 161)
    basin = 1.5 * np.exp(-(g**2) / (2 * 1.0**2))
    assert long_wave_energy_share(basin, DX) > 0.99
    noisy = basin + 0.3 * np.sin(2 * np.pi * 5.0 * (g + 4))
    assert long_wave_energy_share(noisy, DX) < long_wave_energy_share(basin, DX)
