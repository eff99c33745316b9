"""screen(): clipping, too weak, wake-up transient cut and flags.

The passages are built here with numpy (impacts, P2 ringing and a quasi-static basin per axle,
white noise at 20 % of the signal RMS), independent of app.processing.synthetic.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.processing.screening import Screening, clipping_reason, screen

FS = 10_000.0
SPEED = 40.0
# One X2-like car pair: bogie wheelbase 2.9 m, bogie centres 17.7 m apart in a car, 6.7 m
# between the last bogie of a car and the first of the next.
_BOGIES_M = np.array([0.0, 17.7, 24.4, 42.1, 48.8, 66.5])
AXLES_M = np.sort(np.concatenate([_BOGIES_M - 1.45, _BOGIES_M + 1.45])) + 1.45


def passage(
    seed: int = 0, *, lead_in_s: float = 0.6, peak_g: float = 12.0, noise: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """(acc_g, axle_times_s) of a simple crossing passage; impacts dominate the peak."""
    rng = np.random.default_rng(seed)
    t_axle = lead_in_s + AXLES_M / SPEED
    n = int((t_axle[-1] + 0.6) * FS)
    t = np.arange(n) / FS
    acc = np.zeros(n)
    sigma_s = 0.8 / SPEED  # quasi-static basin, ~0.8 m wide
    for tk in t_axle:
        amp = peak_g * rng.lognormal(0.0, 0.25)
        u = t - tk
        on = u >= 0
        acc[on] += amp * np.exp(-u[on] / 0.002) * np.sin(2 * np.pi * 450.0 * u[on])  # P1
        acc[on] += 0.25 * amp * np.exp(-u[on] / 0.012) * np.sin(2 * np.pi * 60.0 * u[on])  # P2
        g = np.exp(-0.5 * (u / sigma_s) ** 2)
        acc += 1.5e-3 * (u**2 / sigma_s**4 - 1 / sigma_s**2) * g / 9.80665  # d2/dt2 of 1.5 mm
    rms = np.sqrt(np.mean(acc**2))
    acc += rng.normal(0.0, noise * rms, n)
    return acc, t_axle


def wakeup(
    n: int,
    seed: int,
    *,
    dur_s: float = 0.3,
    amp_g: float = 8.0,
    ring_hz: float = 60.0,
    offset: float = 0.3,
) -> np.ndarray:
    """A non-physical burst at the start: ringing + hiss + a decaying offset, peak amp_g."""
    rng = np.random.default_rng(1000 + seed)
    m = min(n, int(dur_s * FS))
    t = np.arange(m) / FS
    env = np.exp(-4.0 * t / dur_s) * 0.5 * (1 + np.cos(np.pi * t / dur_s))
    burst = env * (
        0.6 * np.sin(2 * np.pi * ring_hz * t + rng.uniform(0, 6.28))
        + 0.3 * rng.standard_normal(m)
        + offset
    )
    out = np.zeros(n)
    out[:m] = burst * amp_g / np.max(np.abs(burst))
    return out


def test_clean_passage_is_accepted_untouched() -> None:
    acc, _ = passage()
    res = screen(acc, FS)
    assert isinstance(res, Screening)
    assert res.accepted and res.reason is None
    assert res.start_index == 0 and res.transient_end_s is None and res.flags == []
    assert res.peak_acc_g == pytest.approx(np.max(np.abs(acc)))


def test_clipped_at_sensor_range_is_rejected() -> None:
    acc, _ = passage(peak_g=45.0)
    clipped = np.clip(acc, -50.0, 50.0)
    assert np.max(np.abs(acc)) > 50.0  # the test signal really exceeds the range
    res = screen(clipped, FS)
    assert not res.accepted
    assert res.reason.startswith("clipped:") and "50 g" in res.reason


def test_range_is_configurable() -> None:
    acc, _ = passage(peak_g=12.0)
    peak = np.max(np.abs(acc))
    assert screen(acc, FS, sensor_range_g=peak * 1.1).accepted
    res = screen(np.clip(acc, -0.8 * peak, 0.8 * peak), FS, sensor_range_g=0.8 * peak)
    assert not res.accepted and "sensor range" in res.reason


def test_flat_topped_below_range_is_rejected() -> None:
    acc, _ = passage(peak_g=12.0)
    level = 0.6 * np.max(acc)
    res = screen(np.minimum(acc, level), FS)  # saturation at +0.6 x peak only, far below 50 g
    assert not res.accepted
    assert res.reason.startswith("clipped:") and "flat-topped" in res.reason
    assert f"{level:.4g}" in res.reason


@pytest.mark.parametrize("seed", range(4))
def test_quantised_but_unclipped_is_not_flat_topped(seed: int) -> None:
    acc, _ = passage(seed, peak_g=15.0)
    step = 100.0 / 2**16  # 16 bits over +-50 g
    quantised = np.round(acc / step) * step
    assert clipping_reason(quantised, FS, 50.0) is None
    assert screen(quantised, FS).accepted


def test_too_weak_is_rejected() -> None:
    acc, _ = passage()
    weak = acc * (0.6 / np.max(np.abs(acc)))
    res = screen(weak, FS)
    assert not res.accepted and res.reason.startswith("too weak:")
    assert res.peak_acc_g == pytest.approx(0.6)
    assert screen(weak, FS, min_peak_g=0.5).accepted


@pytest.mark.parametrize(
    "seed,dur_s,amp_g,ring_hz,offset",
    [
        (0, 0.3, 8.0, 60.0, 0.3),
        (1, 0.2, 12.0, 150.0, -0.2),
        (2, 0.5, 4.0, 25.0, 0.4),
        (3, 0.4, 15.0, 100.0, 0.15),
        (4, 0.2, 6.0, 40.0, 0.35),
    ],
)
def test_wakeup_transient_at_rest_is_cut(
    seed: int, dur_s: float, amp_g: float, ring_hz: float, offset: float
) -> None:
    acc, t_axle = passage(seed)
    res = screen(
        acc + wakeup(acc.size, seed, dur_s=dur_s, amp_g=amp_g, ring_hz=ring_hz, offset=offset), FS
    )
    assert res.accepted
    assert res.flags == ["wakeup_transient"]
    assert res.transient_end_s == pytest.approx(res.start_index / FS)
    # cut most of the burst, and no axle
    assert 0.3 * dur_s <= res.transient_end_s < t_axle[0] - 0.02


def test_decaying_offset_transient_is_cut() -> None:
    # Another shape: a pure exponential offset (a settling high-pass filter), no ringing.
    acc, t_axle = passage(5)
    t = np.arange(acc.size) / FS
    res = screen(acc + 6.0 * np.exp(-t / 0.06), FS)
    assert "wakeup_transient" in res.flags
    assert 0.1 < res.transient_end_s < t_axle[0]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("where", ["gap", "axle", "mid_bogie", "just_before_axle"])
def test_recording_starting_with_train_on_sensor_is_not_cut(seed: int, where: str) -> None:
    acc, t_axle = passage(seed)
    k = 2 + 2 * seed  # a later bogie: the recording starts mid-train
    start_s = {
        "gap": 0.5 * (t_axle[k - 1] + t_axle[k]),
        "axle": t_axle[k] - 0.001,
        "mid_bogie": 0.5 * (t_axle[k] + t_axle[k + 1]),
        "just_before_axle": t_axle[k] - 0.01,
    }[where]
    res = screen(acc[int(start_s * FS) :], FS)
    assert res.accepted
    assert res.start_index == 0 and res.flags == [], res


def test_transient_overlapping_axles_is_cut_and_flagged() -> None:
    acc, t_axle = passage(6)
    start_s = t_axle[2] - 0.05  # late wake-up: the train is already there
    late = acc[int(start_s * FS) :]
    res = screen(late + wakeup(late.size, 6, dur_s=0.4, amp_g=15.0, ring_hz=30.0, offset=0.4), FS)
    assert res.flags == ["wakeup_transient", "transient_overlaps_axles"]
    assert res.start_index > 0 and res.accepted


def test_clipping_inside_the_cut_transient_does_not_reject() -> None:
    acc, _ = passage(7)
    burst = wakeup(acc.size, 7, dur_s=0.3, amp_g=80.0)
    res = screen(np.clip(acc + burst, -50.0, 50.0), FS)
    assert "wakeup_transient" in res.flags
    assert res.accepted, res.reason
    assert res.peak_acc_g < 50.0


def test_bias_alone_is_not_a_transient() -> None:
    acc, _ = passage(8)
    res = screen(acc + 0.7, FS)
    assert res.accepted and res.flags == []


def test_invalid_input() -> None:
    with pytest.raises(ValueError):
        screen(np.zeros((10, 2)), FS)
    with pytest.raises(ValueError):
        screen(np.array([np.nan, 1.0]), FS)
    with pytest.raises(ValueError):
        screen(np.ones(100), 0.0)


def test_too_short_after_cut_is_rejected() -> None:
    acc, t_axle = passage(9, lead_in_s=0.6)
    n = int((t_axle[3] + 0.05) * FS)  # 0.6 s at rest and the first two bogies: ~1.1 s
    res = screen(acc[:n] + wakeup(n, 9, dur_s=0.4, amp_g=15.0, offset=0.4), FS)
    assert "wakeup_transient" in res.flags
    assert not res.accepted and res.reason.startswith("too short:")
    assert "transient" in res.reason
    i0 = int(t_axle[0] * FS)
    res = screen(acc[i0 : i0 + int(0.5 * FS)], FS)
    assert not res.accepted and res.reason.startswith("too short:")


@pytest.mark.parametrize("seed", range(3))
def test_wakeup_without_offset_before_the_first_wheel_is_cut(seed: int) -> None:
    # Ringing and hiss only (little velocity swing): still energy before the first wheel impact
    # that no wheel made, so it is cut, and no axle with it.
    acc, t_axle = passage(seed)
    res = screen(acc + wakeup(acc.size, seed, dur_s=0.3, amp_g=4.0, ring_hz=150.0, offset=0.0), FS)
    assert res.flags == ["wakeup_transient"]
    assert 0.1 <= res.transient_end_s < t_axle[0] - 0.02


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("ring_hz", [120.0, 200.0])
def test_mid_train_burst_without_velocity_swing_is_cut_and_flagged(
    seed: int, ring_hz: float
) -> None:
    # A late wake-up over the first axles whose ringing and hiss barely move the integrated
    # velocity (no offset, >= 120 Hz: swing ~0.06 m/s, below what a sleeper can do): it is
    # still cut, as energy between the impacts that no wheel made, sustained over the whole
    # burst, far above this train's own level between its impacts.
    acc, t_axle = passage(seed)
    start_s = t_axle[2] - 0.03  # the recording starts 30 ms before an axle, mid-train
    late = acc[int(start_s * FS) :]
    dur_s = 0.25
    res = screen(
        late + wakeup(late.size, seed, dur_s=dur_s, amp_g=10.0, ring_hz=ring_hz, offset=0.0), FS
    )
    assert res.flags == ["wakeup_transient", "transient_overlaps_axles"]
    assert res.accepted
    axles_s = t_axle - start_s
    # most of the burst (its envelope is at ~13 % of its peak at 0.1 s), no axle after it
    assert res.transient_end_s >= 0.1
    assert not np.any((axles_s >= dur_s) & (axles_s < res.transient_end_s))
    # the same recording without the burst is not cut
    twin = screen(late, FS)
    assert twin.accepted and twin.start_index == 0 and twin.flags == []


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("k", [1, 5])
@pytest.mark.parametrize("after_s", [0.006, 0.008])
def test_recording_starting_on_an_impact_tail_is_not_cut(seed: int, k: int, after_s: float) -> None:
    # The sensor woken by an impact: the recording starts on its ringing tail, a few ms after
    # the second axle of a bogie, with the next bogie >= 0.35 s away (so the start looks "at
    # rest"). That tail rings and decays like this train's other impacts: no wake-up, no cut.
    acc, t_axle = passage(seed)
    late = acc[int((t_axle[k] + after_s) * FS) :]
    res = screen(late, FS)
    assert res.accepted
    assert res.start_index == 0 and res.flags == [], res
    # a real burst at the same start is still cut, and no axle with it
    dur_s = 0.2
    res = screen(late + wakeup(late.size, seed, dur_s=dur_s, amp_g=6.0, ring_hz=40.0), FS)
    assert res.flags == ["wakeup_transient"]
    assert 0.3 * dur_s <= res.transient_end_s < t_axle[k + 1] - t_axle[k] - after_s - 0.02
