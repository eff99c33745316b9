"""Percentile bands of signatures against hand-computed cases."""

import numpy as np
import pytest

from app.monitoring.bands import select_signatures, signature_band
from app.processing.result import SIGNATURE_GRID_M


def test_band_of_five_rows_by_hand():
    grid = np.array([-1.0, 0.0, 1.0])
    # column 1 has values 1..5: numpy linear percentile 5 % -> 1 + 0.05*4 = 1.2, 95 % -> 4.8
    S = np.array([[0.0, v, 0.0] for v in (3.0, 1.0, 5.0, 2.0, 4.0)])
    b = signature_band(S, grid, n_examples=0)
    assert b.count == 5
    assert b.low_mm[1] == pytest.approx(1.2)
    assert b.high_mm[1] == pytest.approx(4.8)
    assert b.median_mm[1] == pytest.approx(3.0)
    assert b.low_mm[0] == 0.0 and b.high_mm[2] == 0.0


def test_band_on_signature_grid_contains_90_percent():
    rng = np.random.default_rng(0)
    g = SIGNATURE_GRID_M
    shape = np.exp(-(g**2) / 2.0)
    amp = rng.uniform(0.5, 2.0, 400)
    S = amp[:, None] * shape[None, :]
    b = signature_band(S, g)
    centre = np.argmin(np.abs(g))
    inside = (S[:, centre] >= b.low_mm[centre]) & (S[:, centre] <= b.high_mm[centre])
    assert inside.mean() == pytest.approx(0.90, abs=0.01)
    assert len(b.example_indices) == 3
    peaks = amp[b.example_indices]
    # low, typical and high examples: the passages nearest the 10/50/90 % points of the peaks
    np.testing.assert_allclose(peaks, np.percentile(amp, [10, 50, 90]), atol=0.01)
    assert peaks[0] < 0.8 and 1.1 < peaks[1] < 1.5 and peaks[2] > 1.7


def test_nan_points_and_filters():
    grid = np.array([0.0, 1.0])
    S = np.array([[1.0, np.nan], [2.0, 4.0], [3.0, 6.0], [np.nan, np.nan]])
    types = ["X2", "X31", "freight", "X2"]
    speeds = np.array([30.0, 45.0, 20.0, np.nan])
    m = select_signatures(4, train_types=types, speeds_mps=speeds, include_types=["X2", "X31"])
    assert m.tolist() == [True, True, False, True]
    b = signature_band(S, grid, mask=m, percentiles=(0, 100))
    assert b.count == 2  # the all-NaN row carries nothing
    assert b.low_mm[0] == 1.0 and b.high_mm[0] == 2.0
    assert b.low_mm[1] == 4.0 and b.high_mm[1] == 4.0
    m2 = select_signatures(4, train_types=types, speeds_mps=speeds, speed_range_mps=(25, 40))
    assert m2.tolist() == [True, False, False, False]
    empty = signature_band(S, grid, mask=np.zeros(4, bool))
    assert empty.count == 0 and np.isnan(empty.median_mm).all()


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        signature_band(np.zeros((2, 3)), np.zeros(4))
