"""At-rest noise floor (robust to a wake-up burst), zeroing of a loud lead-in, passage flags."""

from __future__ import annotations

import numpy as np
import pytest

from app.processing import reconstruction as rc
from app.processing.passage_file import Recording
from app.processing.pipeline import ProcessingParams, analyse_passage
from app.processing.synthetic import NoiseParams, simulate_passage

FS = 20000.0
G_MM = rc.G0_MPS2 * 1000.0


def _white(n: int, psd: float, seed: int) -> np.ndarray:
    """White noise in g with the one-sided PSD ``psd`` in (mm/s^2)^2/Hz."""
    sigma = np.sqrt(psd * FS / 2.0) / G_MM
    return np.random.default_rng(seed).normal(0.0, sigma, n)


def _burst(n: int, dur_s: float, amp_g: float, seed: int) -> np.ndarray:
    """A wake-up-like burst at the start: decaying ringing + hiss + offset (as synthetic.py)."""
    rng = np.random.default_rng(seed)
    m = int(dur_s * FS)
    t = np.arange(m) / FS
    env = np.exp(-4.0 * t / dur_s) * 0.5 * (1 + np.cos(np.pi * t / dur_s))
    b = amp_g * env * (0.6 * np.sin(2 * np.pi * 47.0 * t) + 0.3 * rng.standard_normal(m) + 0.3)
    out = np.zeros(n)
    out[:m] = b
    return out


def _rest_mask(n: int) -> np.ndarray:
    """Lead-in at rest for 0.8 s, then 0.7 s loaded / 0.5 s at rest like a train, 0.5 s at
    rest at the end."""
    rest = np.ones(n, dtype=bool)
    for a in np.arange(0.8, n / FS - 1.2, 1.2):
        rest[int(a * FS) : int((a + 0.7) * FS)] = False
    return rest


PSD = 30.0  # (mm/s^2)^2/Hz, about the demo's sensor noise floor


def test_floor_of_white_noise_is_its_psd_and_nothing_is_zeroed() -> None:
    n = int(20.0 * FS)  # ~80 blocks of 0.1 s at rest: std of the level ~2.7 %
    rest = _rest_mask(n)
    for seed in range(3):
        acc = _white(n, PSD, seed)
        floor, n_zero = rc._rest_noise_floor(acc, FS, rest)
        assert floor == pytest.approx(PSD, rel=0.1)
        assert n_zero == 0


def test_floor_ignores_a_wakeup_burst_at_the_start() -> None:
    n = int(20.0 * FS)
    rest = _rest_mask(n)
    acc = _white(n, PSD, 1)
    quiet, _ = rc._rest_noise_floor(acc, FS, rest)
    burst = _burst(n, 0.4, 8.0, 2)
    floor, n_zero = rc._rest_noise_floor(acc + burst, FS, rest)
    assert floor == pytest.approx(quiet, rel=0.05)  # the lead-in's 7 of ~80 blocks left out
    assert floor == pytest.approx(PSD, rel=0.1)
    assert rc._rest_noise_psd(acc + burst, FS, rest) == floor
    # The single periodogram of the first 2^15 at-rest samples (the previous estimate) reads
    # the burst: it is what this replaces.
    assert rc._rest_noise_psd_periodogram(acc + burst, FS, rest) > 100.0 * PSD
    # The loud lead-in is reported for zeroing: past the burst, never into the first basin.
    assert int(0.4 * FS) <= n_zero <= int(0.8 * FS)


def test_floor_ignores_the_burst_when_the_lead_in_is_most_of_the_rest() -> None:
    # Only the lead-in and one short piece are at rest: the floor comes from all blocks,
    # the median keeps the burst out.
    n = int(3.0 * FS)
    rest = np.zeros(n, dtype=bool)
    rest[: int(1.6 * FS)] = True
    rest[int(2.5 * FS) :] = True
    acc = _white(n, PSD, 3)
    floor, n_zero = rc._rest_noise_floor(acc + _burst(n, 0.4, 8.0, 4), FS, rest)
    assert floor == pytest.approx(PSD, rel=0.15)
    assert n_zero > int(0.4 * FS)


def test_digital_zeros_at_rest_are_not_the_floor() -> None:
    # A record padded with zeros (or a dropout): the empty blocks would make the median 0 and
    # every noisy lead-in block "loud".
    n = int(20.0 * FS)
    rest = _rest_mask(n)
    acc = _white(n, PSD, 6)
    acc[int(8.0 * FS) :] = 0.0
    floor, n_zero = rc._rest_noise_floor(acc, FS, rest)
    assert floor == pytest.approx(PSD, rel=0.15)
    assert n_zero == 0


def test_quiet_deterministic_lead_in_without_noise_is_not_zeroed() -> None:
    # A noise-free simulation has a floor of ~0: lead-in content many times the floor but
    # tiny against the record is not wake-up remains.
    n = int(5.0 * FS)
    rest = _rest_mask(n)
    t = np.arange(n) / FS
    acc = np.where(rest, 0.0, 5.0 * np.sin(2 * np.pi * 400.0 * t))
    acc[: int(0.8 * FS)] += 1e-3 * np.sin(2 * np.pi * 60.0 * t[: int(0.8 * FS)])
    acc += _white(n, 1e-6, 5)
    _, n_zero = rc._rest_noise_floor(acc, FS, rest)
    assert n_zero == 0


def test_zero_lead_in_ramps_and_copies() -> None:
    acc = np.ones(1000)
    out = rc._zero_lead_in(acc, 1000.0, 500)
    assert np.all(acc == 1.0)  # the input is not modified
    assert np.all(out[:480] == 0.0) and np.all(out[500:] == 1.0)
    assert np.all(np.diff(out[480:501]) > 0)


@pytest.fixture(scope="module")
def woken():
    """Regional at 30 m/s, paper noise and a 0.3 s, 10 g wake-up well before the first axle."""
    noise = NoiseParams(wakeup=True, wakeup_duration_s=0.3, wakeup_amplitude_g=10.0)
    return simulate_passage("regional", 30.0, noise=noise, seed=5, lead_in_s=1.0)


def _mean_axle_max(disp: np.ndarray, p, start: int = 0) -> float:
    from app.processing.axles import axle_maxima

    return float(np.mean(axle_maxima(disp, p.fs_hz, p.speed_mps, p.axle_times_s - start / FS)[1]))


def test_wakeup_left_in_the_record_is_zeroed_and_reads_like_a_clean_cut(woken) -> None:
    p = woken
    true = p.mean_true_axle_max_disp_mm
    cut = int(np.ceil(p.wakeup_end_s * FS))
    ref = rc.reconstruct_displacement(p.acc_g[cut:], FS, p.speed_mps)
    assert ref.params["lead_in_zeroed_s"] == 0.0
    r = rc.reconstruct_displacement(p.acc_g, FS, p.speed_mps)
    assert p.wakeup_end_s <= r.params["lead_in_zeroed_s"] < p.axle_times_s[0]
    # ... and then reads like the record cut after the burst (the noise floor the same, too).
    assert r.params["noise_psd_mm2_s4_hz"] == pytest.approx(
        ref.params["noise_psd_mm2_s4_hz"], rel=0.05
    )
    assert _mean_axle_max(r.disp_mm, p) == pytest.approx(
        _mean_axle_max(ref.disp_mm, p, cut), rel=0.02
    )
    assert abs(_mean_axle_max(r.disp_mm, p) / true - 1) < 0.08
    assert np.max(np.abs(r.disp_mm[: int(p.wakeup_end_s * FS)])) < 0.1 * np.max(p.disp_mm)
    # Without the zeroing the burst is integrated into the result.
    off = rc.reconstruct_displacement(p.acc_g, FS, p.speed_mps, zero_loud_lead_in=False)
    assert "lead_in_zeroed_s" in off.params and off.params["lead_in_zeroed_s"] == 0.0
    assert np.max(np.abs(off.disp_mm[: int(p.wakeup_end_s * FS)])) > 0.3 * np.max(p.disp_mm)


def _rec(acc: np.ndarray) -> Recording:
    return Recording(acc_g=np.asarray(acc, dtype=float), fs_hz=FS, format="npy")


def test_pipeline_flags_a_lead_in_it_zeroed(woken) -> None:
    p = woken
    kept = analyse_passage(
        _rec(p.acc_g), speed_mps=30.0, params=ProcessingParams(cut_transient=False)
    )
    assert kept.status == "ok" and "lead_in_zeroed" in kept.flags
    cut = analyse_passage(_rec(p.acc_g), speed_mps=30.0)
    assert cut.status == "ok" and "wakeup_transient" in cut.flags
    assert "lead_in_zeroed" not in cut.flags


def test_displacement_uncertain_flag_follows_the_threshold_and_keeps_the_result(woken) -> None:
    p = woken
    flagged = analyse_passage(
        _rec(p.acc_g), speed_mps=30.0, params=ProcessingParams(max_disp_rel_uncertainty=0.0)
    )
    plain = analyse_passage(
        _rec(p.acc_g), speed_mps=30.0, params=ProcessingParams(max_disp_rel_uncertainty=np.inf)
    )
    assert "displacement_uncertain" in flagged.flags
    assert "displacement_uncertain" not in plain.flags
    # A flagged passage is a normal result: same indicators, stored and shown like any other.
    assert flagged.status == "ok"
    assert flagged.max_disp_mm == plain.max_disp_mm
    assert flagged.mean_axle_max_disp_mm == plain.mean_axle_max_disp_mm
    assert flagged.params["max_disp_rel_uncertainty"] == 0.0
    # The default threshold is the reconstruction's own ``uncertain`` verdict.
    from app.processing.impacts import find_bursts

    default = analyse_passage(_rec(p.acc_g), speed_mps=30.0)
    a = p.acc_g[round((default.duration_s - default.displacement_mm.size / FS) * FS) :]
    r = rc.reconstruct_displacement(a, FS, 30.0, axle_times_s=find_bursts(a, FS).wheel_times_s)
    assert ("displacement_uncertain" in default.flags) == bool(r.params["uncertain"])


def test_paper_method_sets_no_uncertainty_flag(woken) -> None:
    r = analyse_passage(
        _rec(woken.acc_g),
        speed_mps=30.0,
        params=ProcessingParams(method="paper", max_disp_rel_uncertainty=0.0),
    )
    assert r.status == "ok" and "displacement_uncertain" not in r.flags
