"""Axles and bogies (paper 4.4): every axle from the wheel impacts, bogies by wheelbase."""

from __future__ import annotations

import numpy as np
import pytest

from app.processing.axles import (
    axle_maxima,
    drop_weak_bursts,
    find_axles_and_bogies,
    merge_impacts,
    pair_bogies,
)

FS_HZ = 20000.0


def zimmermann_mm(x_m: np.ndarray, amp_mm: float, char_len_m: float) -> np.ndarray:
    """Beam on elastic foundation deflection under one axle at distance ``x_m``."""
    bx = np.abs(x_m) / char_len_m
    return amp_mm * np.exp(-bx) * (np.cos(bx) + np.sin(bx))


def coupled_cars(
    n_cars: int, wheelbase_m: float = 2.9, inner_m: float = 17.7, between_m: float = 6.7
) -> np.ndarray:
    """Axle positions (m) of cars whose neighbouring bogies are ``between_m`` apart (X2-like)."""
    centres = []
    x = 0.0
    for _ in range(n_cars):
        centres += [x, x + inner_m]
        x += inner_m + between_m
    return np.sort(
        np.concatenate([np.array(centres) - wheelbase_m / 2, np.array(centres) + wheelbase_m / 2])
    )


def passage(
    axle_pos_m: np.ndarray,
    speed_mps: float,
    *,
    char_len_m: float = 1.0,
    loads: np.ndarray | None = None,
    lead_s: float = 1.0,
):
    """Displacement (mm) of the sensor sleeper and the true axle times (s)."""
    axle_t = lead_s + axle_pos_m / speed_mps
    dur = axle_t[-1] + lead_s
    t = np.arange(int(dur * FS_HZ)) / FS_HZ
    loads = np.ones(axle_t.size) if loads is None else loads
    disp = np.zeros_like(t)
    for ta, w in zip(axle_t, loads, strict=True):
        disp += zimmermann_mm((t - ta) * speed_mps, 1.2 * w, char_len_m)
    return disp, axle_t


def test_every_axle_found_where_lowpass_merges_neighbouring_cars() -> None:
    v = 44.0
    pos = coupled_cars(5)
    disp, axle_t = passage(pos, v)
    # Impacts at the transition 0.3 m before the sensor sleeper, some wheels hit twice.
    impacts = axle_t - 0.3 / v
    impacts = np.sort(np.concatenate([impacts, impacts[::3] + 0.12 / v]))
    det = find_axles_and_bogies(disp, FS_HZ, v, impact_times_s=impacts)
    assert det.n_axles == axle_t.size
    assert det.method == "impacts"
    np.testing.assert_allclose(det.axle_times_s, axle_t, atol=0.25 / v)
    assert len(det.bogie_axles) == axle_t.size // 2
    assert all(len(g) == 2 for g in det.bogie_axles)
    true_centres = (axle_t[0::2] + axle_t[1::2]) / 2
    np.testing.assert_allclose(det.bogie_times_s, true_centres, atol=0.02 / v)
    assert det.last_bogie == len(det.bogie_axles) - 1
    assert "unpaired_axles" not in det.flags
    # The paper's 10 m low-pass merges the 6.7 m-spaced bogies of coupled cars: the reason
    # the impacts are used. If this ever finds every axle, the fallback got better.
    fallback = find_axles_and_bogies(disp, FS_HZ, v)
    assert fallback.method == "displacement"
    assert "axles_from_displacement" in fallback.flags
    assert fallback.n_axles < axle_t.size


def test_paper_fallback_finds_well_separated_bogies() -> None:
    v = 30.0
    centres = np.array([0.0, 15.0, 30.0, 45.0])
    pos = np.sort(np.concatenate([centres - 1.3, centres + 1.3]))
    disp, axle_t = passage(pos, v, char_len_m=0.8)
    det = find_axles_and_bogies(disp, FS_HZ, v)
    assert det.n_axles == axle_t.size
    np.testing.assert_allclose(det.axle_times_s, axle_t, atol=0.3 / v)
    assert len(det.bogie_axles) == 4


def test_noise_impacts_in_unloaded_gaps_are_dropped() -> None:
    v = 25.0
    pos = coupled_cars(2)
    disp, axle_t = passage(pos, v)
    gap_t = 0.5 * (axle_t[1] + axle_t[2])  # 14.8 m between the bogies of one car: unloaded
    impacts = np.sort(np.concatenate([axle_t, [gap_t, 0.2]]))
    det = find_axles_and_bogies(disp, FS_HZ, v, impact_times_s=impacts)
    assert det.n_axles == axle_t.size
    assert "impacts_without_load" in det.flags


def test_short_freight_bogie_single_basin_still_two_axles() -> None:
    # 1.8 m wheelbase on soft support: one displacement basin per bogie, no per-axle maximum.
    v = 20.0
    centres = np.array([0.0, 10.0, 16.0, 26.0])
    pos = np.sort(np.concatenate([centres - 0.9, centres + 0.9]))
    disp, axle_t = passage(pos, v, char_len_m=1.3)
    det = find_axles_and_bogies(disp, FS_HZ, v, impact_times_s=axle_t - 0.2 / v)
    assert det.n_axles == 8
    assert [len(g) for g in det.bogie_axles] == [2, 2, 2, 2]
    np.testing.assert_allclose(det.bogie_times_s, 1.0 + centres / v, atol=0.02 / v)


def test_axle_maxima_match_isolated_axle_loads() -> None:
    v = 40.0
    pos = np.array([0.0, 12.0, 24.0])
    loads = np.array([1.0, 0.5, 1.5])
    disp, axle_t = passage(pos, v, loads=loads)
    t, d = axle_maxima(disp, FS_HZ, v, axle_t + 0.1 / v)
    np.testing.assert_allclose(d, 1.2 * loads, rtol=1e-3)
    np.testing.assert_allclose(t, axle_t, atol=2 / FS_HZ)


def test_three_axle_bogie_and_lone_axle() -> None:
    v = 30.0
    # Co'Co' loco bogies (2.0 m + 2.0 m), then a two-axle wagon with 9 m axle spacing.
    t = np.array([0.0, 2.0, 4.0, 14.0, 16.0, 18.0, 25.0, 34.0]) / v
    groups = pair_bogies(t, v, (1.4, 3.4))
    assert groups == [(0, 1, 2), (3, 4, 5)]


def test_pairing_prefers_bogie_gap_over_coupling_gap() -> None:
    v = 40.0
    # Bogie 2.9 m, coupled-car inner axles 3.3 m apart: both inside the plausible range.
    x = np.array([0.0, 2.9, 6.2, 9.1, 26.8, 29.7])
    assert pair_bogies(x / v, v, (1.4, 3.4)) == [(0, 1), (2, 3), (4, 5)]


@pytest.mark.parametrize("speed_mps", [20.0, 60.0])
def test_merge_impacts_by_distance(speed_mps: float) -> None:
    t = np.array([1.0, 1.0 + 0.3 / speed_mps, 1.0 + 2.5 / speed_mps, 1.0 + 2.7 / speed_mps])
    merged = merge_impacts(t[::-1], speed_mps, merge_m=1.0)
    np.testing.assert_allclose(merged, [t[0], t[2]])


@pytest.mark.parametrize(
    ("train", "cars", "speed_mps", "missing"),
    [
        ("X2", None, 55.0, 0),
        ("X31", 3, 22.0, 0),
        ("freight", 4, 30.0, 1),
        ("regional", None, 40.0, 0),
        ("freight_y25", 3, 25.0, 0),
    ],
)
def test_synthetic_trains_every_axle_and_bogie(
    train: str, cars: int | None, speed_mps: float, missing: int
) -> None:
    from app.processing.synthetic import simulate_passage

    p = simulate_passage(
        train, speed_mps, noise=None, cars=cars, first_bogies_missing=missing, seed=3
    )
    # Impacts 0.4 m before the sensor sleeper, every third wheel twice; the lag is estimated.
    # Located to 0.1 m of travel (a sixth of the sleeper spacing).
    imp = p.axle_times_s - 0.4 / speed_mps
    imp = np.sort(np.concatenate([imp, imp[::3] + 0.1 / speed_mps]))
    det = find_axles_and_bogies(p.disp_mm, p.fs_hz, speed_mps, impact_times_s=imp)
    assert det.n_axles == p.n_axles
    np.testing.assert_allclose(det.axle_times_s, p.axle_times_s, atol=0.1 / speed_mps)
    assert len(det.bogie_axles) == p.bogie_times_s.size
    np.testing.assert_allclose(det.bogie_times_s, p.bogie_times_s, atol=0.1 / speed_mps)
    last = det.bogie_times_s[det.last_bogie]
    assert last == pytest.approx(p.bogie_times_s[-1], abs=0.1 / speed_mps)
    # Same per-axle maximum definition as the synthetic truth.
    np.testing.assert_allclose(det.axle_disp_mm, p.true_axle_max_disp_mm, rtol=0.01)


def test_secondary_bursts_of_voided_sleepers_are_dropped_by_strength() -> None:
    # A void closing as a bogie arrives: a burst 1.4 m before its first wheel, a quarter as
    # strong. By timing alone it pairs with the first wheel (1.4 m looks like a wheelbase).
    v = 30.0
    pos = coupled_cars(3, wheelbase_m=2.5)
    disp, axle_t = passage(pos, v, char_len_m=1.3)
    first = axle_t[0::2]
    imp = np.concatenate([axle_t, first - 1.4 / v])
    strength = np.concatenate([np.full(axle_t.size, 2.0), np.full(first.size, 0.5)])
    det = find_axles_and_bogies(disp, FS_HZ, v, impact_times_s=imp, impact_strength=strength)
    assert det.n_axles == axle_t.size
    assert "weak_bursts_dropped" in det.flags
    assert [len(g) for g in det.bogie_axles] == [2] * (axle_t.size // 2)
    np.testing.assert_allclose(det.axle_times_s, axle_t, atol=0.1 / v)
    assert "several_bursts_per_wheel" not in det.flags  # no lag-comb rescue was needed


def test_drop_weak_bursts_keeps_both_wheels_of_a_short_bogie() -> None:
    v = 20.0
    t = np.array([1.0, 1.0 + 1.8 / v, 1.0 + 3.0 / v])
    kept = drop_weak_bursts(t, np.array([1.0, 0.6, 0.2]), v)
    np.testing.assert_allclose(kept, t[:2])  # 0.6 is not "much weaker"; 0.2 is, 1.2 m away


def test_lone_strong_wheel_at_the_start_is_kept() -> None:
    # The partner of the first wheel was cut with the wake-up transient and the displacement
    # at the recording's start is unreliable (here: zero); its impact is as strong as the rest.
    v = 40.0
    pos = coupled_cars(2)
    full, axle_t = passage(pos, v)
    # The recording (after the transient cut) starts 0.3 m after the first wheel.
    start = int((axle_t[0] + 0.3 / v) * FS_HZ)
    disp = full[start:].copy()
    wheels = axle_t[1:] - start / FS_HZ
    disp[: int((wheels[0] + 1.5 / v) * FS_HZ)] = 0.0  # unreliable displacement at the start
    strength = np.ones(wheels.size)
    det = find_axles_and_bogies(disp, FS_HZ, v, impact_times_s=wheels, impact_strength=strength)
    assert det.n_axles == wheels.size
    assert "unpaired_axles" in det.flags
    no_strength = find_axles_and_bogies(disp, FS_HZ, v, impact_times_s=wheels)
    assert no_strength.n_axles == wheels.size - 1
    # A strong burst far ahead of the train (an undetected transient) is not a wheel.
    early = np.concatenate([[0.01], wheels + 25.0 / v])
    disp2 = np.concatenate([np.zeros(int(25.0 / v * FS_HZ)), disp])
    det2 = find_axles_and_bogies(
        disp2, FS_HZ, v, impact_times_s=early, impact_strength=np.ones(early.size)
    )
    assert det2.n_axles == wheels.size - 1  # the early burst and the lone wheel (now inside)
    # ... even when the reconstruction leaves a spurious bump at the recording's start.
    disp2[: int(0.1 * FS_HZ)] = 0.8
    det3 = find_axles_and_bogies(
        disp2, FS_HZ, v, impact_times_s=early, impact_strength=np.ones(early.size)
    )
    assert det3.n_axles == wheels.size - 1
    # A burst in the first milliseconds (the detector's filter ringing at a loaded start) is
    # not a wheel even with the train 8 m on.
    shift = 8.0 / v
    ring = np.concatenate([[0.004], wheels + shift])
    disp4 = np.concatenate([np.full(int(shift * FS_HZ), 0.8), disp])
    det4 = find_axles_and_bogies(
        disp4, FS_HZ, v, impact_times_s=ring, impact_strength=np.ones(ring.size)
    )
    assert det4.n_axles == wheels.size - 1
