"""analyse_passage: screening outcomes, speed sources, time base, parameters and version."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from app.processing import pipeline
from app.processing.passage_file import Recording
from app.processing.pipeline import ALGORITHM_VERSION, ProcessingParams, analyse_passage
from app.processing.result import SIGNATURE_GRID_M
from app.processing.synthetic import NoiseParams, TrackParams, simulate_passage


@pytest.fixture(scope="module")
def x2():
    """A short clean X2 (1 coach) at 40 m/s on soft pads (peaks well inside the 50 g range)."""
    p = simulate_passage("X2", 40.0, noise=None, cars=1, seed=11, track=TrackParams(pad="soft"))
    assert 2.0 < np.max(np.abs(p.acc_g)) < 45.0
    return p


def as_recording(acc_g: np.ndarray, fs_hz: float = 20000.0) -> Recording:
    return Recording(acc_g=np.asarray(acc_g, dtype=float), fs_hz=fs_hz, format="npy")


def test_clipped_passage_is_rejected_not_raised(x2) -> None:
    acc = x2.acc_g / np.max(np.abs(x2.acc_g)) * 60.0
    r = analyse_passage(as_recording(np.clip(acc, -50.0, 50.0)))
    assert r.status == "rejected"
    assert r.reject_reason and r.reject_reason.startswith("clipped")
    assert r.algorithm_version == ALGORITHM_VERSION
    assert r.params == ProcessingParams().as_dict()
    assert r.displacement_mm is None and r.axles == []
    json.dumps(r.to_json(), allow_nan=False)


def test_weak_passage_is_rejected(x2) -> None:
    acc = 0.5 * x2.acc_g / np.max(np.abs(x2.acc_g))
    r = analyse_passage(as_recording(acc))
    assert r.status == "rejected"
    assert r.reject_reason and r.reject_reason.startswith("too weak")
    assert r.peak_acc_g == pytest.approx(0.5, rel=1e-6)


def test_sensor_range_is_a_parameter(x2) -> None:
    peak = float(np.max(np.abs(x2.acc_g)))
    r = analyse_passage(
        as_recording(x2.acc_g), speed_mps=40.0, params=ProcessingParams(sensor_range_g=peak)
    )
    assert r.status == "rejected"
    assert r.params["sensor_range_g"] == peak


def test_given_speed_axles_bogies_and_indicators(x2) -> None:
    r = analyse_passage(as_recording(x2.acc_g), speed_mps=40.0)
    assert r.status == "ok" and r.reject_reason is None
    assert r.speed_source == "given" and r.speed_mps == 40.0
    assert r.algorithm_version == ALGORITHM_VERSION
    assert len(r.axles) == x2.n_axles
    t = np.array([a.t_s for a in r.axles])
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, x2.axle_times_s, atol=0.2 / 40.0)
    assert len(r.bogies) == x2.bogie_times_s.size
    assert r.bogies[-1].t_s == pytest.approx(x2.bogie_times_s[-1], abs=0.2 / 40.0)
    axle_max = np.array([a.disp_mm for a in r.axles])
    assert r.mean_axle_max_disp_mm == pytest.approx(np.mean(axle_max))
    assert r.max_disp_mm >= max(b.max_disp_mm for b in r.bogies) >= r.mean_axle_max_disp_mm
    assert r.last_bogie_max_disp_mm == r.bogies[-1].max_disp_mm
    assert r.last_bogie_signature_mm.shape == SIGNATURE_GRID_M.shape
    assert 0.5 < r.long_wave_energy_share <= 1.0
    assert r.band_rms_mm > 0 and r.cutoff_hz is not None and 0 < r.cutoff_hz <= 2.0
    assert r.displacement_mm.shape == r.band_disp_mm.shape == r.at_rest.shape
    json.dumps(r.to_json(), allow_nan=False)


@pytest.mark.parametrize("bad", [0.0, -40.0, float("nan")])
def test_invalid_given_speed_is_ignored_and_flagged(x2, bad: float) -> None:
    r = analyse_passage(as_recording(x2.acc_g), speed_mps=bad)
    assert r.status == "ok" and r.speed_source == "estimated"
    assert any(f.startswith("given_speed_invalid") for f in r.flags)


def test_estimated_speed_has_source_and_uncertainty(x2) -> None:
    r = analyse_passage(as_recording(x2.acc_g))
    assert r.status == "ok"
    assert r.speed_source == "estimated"
    assert r.speed_uncertainty_mps is not None and r.speed_uncertainty_mps > 0
    # The reference-free estimate is used as is when plausible, else retried on the main
    # impacts (this soft-pad passage has a weak second burst 0.6 m after every wheel).
    est = pipeline.speed.estimate_speed(x2.acc_g, x2.fs_hz)
    lo, hi = ProcessingParams().speed_retry_range_mps
    if lo <= est.speed_mps <= hi:
        assert r.speed_mps == pytest.approx(est.speed_mps)
        assert r.speed_uncertainty_mps == pytest.approx(est.uncertainty_mps)
    else:
        assert "speed_from_main_impacts" in r.flags
        assert r.speed_mps == pytest.approx(40.0, rel=0.1)
    assert f"speed_method:{est.method}" in r.flags


def test_speed_retry_on_main_impacts_ignores_secondary_bursts() -> None:
    v, wheelbase = 38.0, 2.7
    centres = np.arange(6) * 20.0
    wheels = np.sort(np.concatenate([centres - wheelbase / 2, centres + wheelbase / 2])) / v
    bursts = wheels + 0.64 / v  # a weak second burst after every wheel
    t = np.concatenate([wheels, bursts])
    strength = np.concatenate([np.full(wheels.size, 2.0), np.full(bursts.size, 0.4)])
    order = np.argsort(t)
    t, strength = t[order], strength[order]
    raw = pipeline.speed.speed_from_impacts(t)
    assert raw.speed_mps > 90.0  # the intra-wheel interval taken for a wheelbase
    est = pipeline._speed_from_main_impacts(t, strength, ProcessingParams())
    # speed.py assumes a 2.75 m wheelbase: 2.7 m bogies read 1.9 % fast.
    assert est.speed_mps == pytest.approx(v * 2.75 / wheelbase, rel=0.01)


def test_wakeup_transient_is_cut_and_times_stay_on_the_recording_base() -> None:
    noise = NoiseParams(
        noise_rms_ratio=0.0, wakeup=True, wakeup_duration_s=0.3, wakeup_amplitude_g=15.0
    )
    p = simulate_passage("regional", 30.0, noise=noise, seed=5, lead_in_s=1.0)
    r = analyse_passage(as_recording(p.acc_g), speed_mps=30.0)
    assert r.status == "ok"
    assert "wakeup_transient" in r.flags
    assert r.transient_end_s is not None and r.transient_end_s > 0.1
    assert r.displacement_mm.size < p.acc_g.size
    assert len(r.axles) == p.n_axles
    np.testing.assert_allclose([a.t_s for a in r.axles], p.axle_times_s, atol=0.2 / 30.0)


def test_band_wavelengths_change_band_rms(x2) -> None:
    wide = analyse_passage(as_recording(x2.acc_g), speed_mps=40.0)
    narrow = analyse_passage(
        as_recording(x2.acc_g),
        speed_mps=40.0,
        params=ProcessingParams(band_wavelengths_m=(0.2, 1.0)),
    )
    assert narrow.params["band_wavelengths_m"] == [0.2, 1.0]
    assert narrow.band_rms_mm <= wide.band_rms_mm
    assert narrow.band_rms_mm != wide.band_rms_mm


def test_identified_speed_wins_over_estimate(x2, monkeypatch) -> None:
    seen = {}

    def fake_identify(acc_g, fs_hz, references):
        seen["refs"] = references
        return SimpleNamespace(
            train_type="X2/X31",
            train_subtype="X2",
            similarity=0.93,
            similarities={"X2": 0.93, "freight": 0.4},
            speed_mps=40.2,
            reference_set_version="v1",
        )

    monkeypatch.setattr(pipeline, "_identify", fake_identify)
    refs = object()
    r = analyse_passage(as_recording(x2.acc_g), references=refs)
    assert seen["refs"] is refs
    assert r.speed_source == "identified" and r.speed_mps == 40.2
    assert (r.train_type, r.train_subtype, r.similarity) == ("X2/X31", "X2", 0.93)
    assert r.reference_set_version == "v1" and r.similarities["freight"] == 0.4
    # A given speed still wins, the train type is still reported.
    r = analyse_passage(as_recording(x2.acc_g), references=refs, speed_mps=39.0)
    assert r.speed_source == "given" and r.train_type == "X2/X31"


def test_unidentified_passage_falls_back_to_estimate(x2, monkeypatch) -> None:
    monkeypatch.setattr(
        pipeline,
        "_identify",
        lambda *a: SimpleNamespace(
            train_type=None,
            train_subtype=None,
            similarity=0.3,
            similarities={"X2": 0.3},
            speed_mps=None,
            reference_set_version="v1",
        ),
    )
    r = analyse_passage(as_recording(x2.acc_g), references=object())
    assert r.speed_source == "estimated" and r.train_type is None
    assert r.similarity == 0.3


def test_failing_identification_is_a_flag_not_an_error(x2, monkeypatch) -> None:
    def boom(*a):
        raise ValueError("passage shorter than every reference")

    monkeypatch.setattr(pipeline, "_identify", boom)
    r = analyse_passage(as_recording(x2.acc_g), references=object(), speed_mps=40.0)
    assert r.status == "ok" and r.train_type is None
    assert "identification_failed: passage shorter than every reference" in r.flags


def test_processing_failure_is_a_rejection(x2, monkeypatch) -> None:
    def boom(*a, **k):
        raise ValueError("no at-rest samples")

    monkeypatch.setattr(pipeline.reconstruction, "reconstruct_displacement", boom)
    r = analyse_passage(as_recording(x2.acc_g), speed_mps=40.0)
    assert r.status == "rejected"
    assert r.reject_reason == "processing failed: no at-rest samples"


def test_params_as_dict_is_json_and_complete() -> None:
    d = ProcessingParams().as_dict()
    assert json.loads(json.dumps(d)) == d
    for key in (
        "sensor_range_g",
        "min_peak_g",
        "max_duration_s",
        "method",
        "band_wavelengths_m",
        "signature_grid_m",
        "disp_limit_mm",
    ):
        assert key in d
    np.testing.assert_allclose(ProcessingParams().grid_m(), SIGNATURE_GRID_M)


@pytest.mark.parametrize("case", ["noise", "spike", "sine", "ramp", "one_second"])
def test_odd_recordings_never_raise(case: str) -> None:
    rng = np.random.default_rng(1)
    fs, n = 20000.0, 60000
    acc = {
        "noise": 5.0 * rng.standard_normal(n),
        "spike": np.r_[np.zeros(n // 2), [20.0], np.zeros(n // 2)],
        "sine": 3.0 * np.sin(2 * np.pi * 50.0 * np.arange(n) / fs),
        "ramp": np.linspace(-5.0, 5.0, n),
        "one_second": 3.0 * rng.standard_normal(int(fs)),
    }[case]
    r = analyse_passage(as_recording(acc, fs))
    assert r.status in ("ok", "rejected")
    json.dumps(r.to_json(), allow_nan=False)
    if r.status == "ok":
        # No train: no loaded wheel impacts, so no axles from impacts.
        assert "axles_from_displacement" in r.flags or "no_axles" in r.flags
