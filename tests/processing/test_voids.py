"""Voided sleepers with a gap: void-contact bursts are not wheels, axles and maxima stay right.

Over a voided sleeper with a gap the sleeper closes and reopens it as each axle approaches and
leaves, ~2 m from every wheel. Before the burst classification (impacts.find_bursts) those
bursts were taken as wheels: 42-44 axles for 28 and a 4.4-18 mm maximum for 3.4 mm true on the
demo "ballast" scenario. Passages are short (1-3 cars) so the module runs in a few seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.processing import synthetic as syn
from app.processing.impacts import find_bursts, find_wheel_impacts
from app.processing.passage_file import Recording
from app.processing.pipeline import analyse_passage

# demo "ballast" scenario at day 100 of 110: soft ballast, 3 voided sleepers with a 1.3 mm gap
HANGING = syn.TrackParams(
    ballast_stiffness_mn_m2=10.1, pad="soft", voided_sleepers=3, void_gap_mm=1.32, crossing_seed=2
)
SPEED_MPS = 22.6


def _impact_times(p: syn.SyntheticPassage, track: syn.TrackParams) -> np.ndarray:
    """True wheel impact times at the transition, s (synthetic impact point offset)."""
    return p.axle_times_s + syn._IMPACT_OFFSET_M[track.direction] / p.speed_mps


@pytest.fixture(scope="module")
def freight_clean() -> syn.SyntheticPassage:
    return syn.simulate_passage("freight", SPEED_MPS, track=HANGING, seed=106, cars=2)


def _analyse(p: syn.SyntheticPassage):
    rec = Recording(acc_g=p.acc_g, fs_hz=p.fs_hz, format="npy")
    return analyse_passage(rec, speed_mps=p.speed_mps)


def _truth(p: syn.SyntheticPassage, r) -> tuple[int, float, float]:
    """Axles, passage maximum and mean per-axle maximum of the analysed part (after a cut)."""
    start = p.n_samples - r.displacement_mm.size
    sel = p.axle_times_s >= start / p.fs_hz
    return (
        int(sel.sum()),
        float(p.disp_mm[start:].max()),
        float(p.true_axle_max_disp_mm[sel].mean()),
    )


def test_void_bursts_are_not_wheels(freight_clean: syn.SyntheticPassage) -> None:
    p = freight_clean
    truth = _impact_times(p, HANGING)
    b = find_bursts(p.acc_g, p.fs_hz)
    assert b.void_times_s.size >= truth.size // 2  # the sleeper closes its gap around each bogie
    # every wheel found once, and nothing else
    d_wheel_m = np.abs(b.wheel_times_s[:, None] - truth[None, :]).min(axis=1) * p.speed_mps
    assert b.wheel_times_s.size == truth.size
    assert np.all(d_wheel_m < 0.3)
    # the void bursts sit 1-3 m from a wheel, never at one
    d_void_m = np.abs(b.void_times_s[:, None] - truth[None, :]).min(axis=1) * p.speed_mps
    assert np.all((d_void_m > 1.0) & (d_void_m < 3.0))
    np.testing.assert_array_equal(find_wheel_impacts(p.acc_g, p.fs_hz), b.wheel_times_s)
    # the former behaviour (every burst a wheel) is still available and does count them
    assert find_wheel_impacts(p.acc_g, p.fs_hz, min_band_ratio=0.0).size > truth.size


def test_hanging_sleeper_clean(freight_clean: syn.SyntheticPassage) -> None:
    r = _analyse(freight_clean)
    n_true, true_max, true_mean = _truth(freight_clean, r)
    assert len(r.axles) == n_true
    assert "void_contact_bursts" in r.flags
    assert abs(r.max_disp_mm - true_max) <= 0.08 * true_max
    assert abs(r.mean_axle_max_disp_mm - true_mean) <= 0.05 * true_mean


@pytest.mark.parametrize(
    ("train", "speed_mps", "track", "noise", "seed", "max_tol"),
    [
        ("freight", SPEED_MPS, HANGING, "paper", 106, 0.2),
        ("regional", 26.0, syn.TrackParams(15.6, "nominal", "trailing", 3, 1.6), "sensor", 3, 0.2),
        # stiff pads: 33 g impacts, so the paper noise (20 % of the RMS) is large and its wander
        # puts the passage maximum +30-50 % off with or without voids (docs/reconstruction.md)
        ("X2", 45.0, syn.TrackParams(12.0, "stiff", "facing", 2, 1.0), "paper", 8, None),
    ],
)
def test_voided_noisy_axles_and_maxima(
    train: str,
    speed_mps: float,
    track: syn.TrackParams,
    noise: str,
    seed: int,
    max_tol: float | None,
) -> None:
    nz = syn.paper_noise() if noise == "paper" else syn.sensor_noise()
    cars = {"freight": 2, "X2": 1}.get(train)
    kw = {"cars": cars} if cars else {}
    p = syn.simulate_passage(train, speed_mps, track=track, noise=nz, seed=seed, **kw)
    r = _analyse(p)
    assert r.status == "ok"
    n_true, true_max, true_mean = _truth(p, r)
    assert len(r.axles) == n_true
    # Under the paper noise the passage maximum carries the integrated-noise wander (a few
    # tenths of a mm, as without voids); before the fix it was +35-64 % (4.6-5.5 mm for 3.37).
    if max_tol is not None:
        assert abs(r.max_disp_mm - true_max) <= max_tol * true_max
    assert abs(r.mean_axle_max_disp_mm - true_mean) <= 0.08 * true_mean


def test_sound_track_not_flagged() -> None:
    p = syn.simulate_passage("regional", 35.0, track=syn.TrackParams(25.0, "soft"), seed=4)
    r = _analyse(p)
    n_true, true_max, _ = _truth(p, r)
    assert len(r.axles) == n_true
    assert "void_contact_bursts" not in r.flags
    assert abs(r.max_disp_mm - true_max) <= 0.03 * true_max


def test_no_high_band_keeps_every_burst() -> None:
    # a sensor low-passed below the split has no wheel/rail band to classify by: the bursts are
    # then all kept as wheels (the former behaviour) instead of all being dropped
    from scipy import signal

    p = syn.simulate_passage("regional", 30.0, track=syn.TrackParams(25.0, "soft"), seed=1)
    sos = signal.butter(8, 200.0, fs=p.fs_hz, output="sos")
    a = signal.sosfiltfilt(sos, p.acc_g)
    kept = find_wheel_impacts(a, p.fs_hz)
    assert kept.size > 0
    np.testing.assert_array_equal(kept, find_wheel_impacts(a, p.fs_hz, min_band_ratio=0.0))
