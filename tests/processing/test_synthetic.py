"""Tests of the synthetic passage generator (app/processing/synthetic.py)."""

from __future__ import annotations

import gzip
import io
import itertools
import re
from dataclasses import replace

import numpy as np
import pytest
from scipy import fft as sfft

from app.processing import synthetic as syn
from app.processing.synthetic import NoiseParams, TrackParams, simulate_passage


@pytest.fixture(scope="module")
def x2() -> syn.SyntheticPassage:
    return simulate_passage("X2", 44.0, seed=3)


@pytest.fixture(scope="module")
def small() -> syn.SyntheticPassage:
    noise = NoiseParams(quantise_bits=16, clip_g=50.0)
    return simulate_passage("regional", 50.0, noise=noise, fs_hz=5000.0)


def _spectral_second_derivative(x_mm: np.ndarray, fs_hz: float) -> np.ndarray:
    n = sfft.next_fast_len(2 * x_mm.size, real=True)
    f = sfft.rfftfreq(n, 1 / fs_hz)
    return sfft.irfft(-((2 * np.pi * f) ** 2) * sfft.rfft(x_mm, n), n)[: x_mm.size] / 1e3 / 9.80665


def test_acceleration_is_second_derivative_of_displacement(x2: syn.SyntheticPassage) -> None:
    # independent check with finite differences (not the generator's own FFT path)
    dt = 1 / x2.fs_hz
    fd = np.diff(x2.disp_mm, 2) / dt**2 / 1e3 / 9.80665
    mid = x2.acc_clean_g[1:-1]
    # central difference is accurate for the band-limited content (< 2 kHz at 20 kHz)
    err = np.sqrt(np.mean((fd - mid) ** 2)) / np.sqrt(np.mean(mid**2))
    assert err < 0.02
    spec = _spectral_second_derivative(x2.disp_mm, x2.fs_hz)
    err2 = np.sqrt(np.mean((spec - x2.acc_clean_g) ** 2)) / np.sqrt(np.mean(x2.acc_clean_g**2))
    assert err2 < 1e-3


def test_at_rest_before_and_after(x2: syn.SyntheticPassage) -> None:
    n_rest = int(0.2 * x2.fs_hz)
    assert np.max(np.abs(x2.disp_mm[:n_rest])) < 1e-4
    assert np.max(np.abs(x2.disp_mm[-n_rest:])) < 1e-4
    assert x2.disp_mm.size == x2.acc_g.size == x2.acc_clean_g.size
    assert x2.acc_g.dtype == np.float64


def test_axles_and_bogies(x2: syn.SyntheticPassage) -> None:
    layout = syn.TRAINS["X2"]
    assert x2.n_axles == layout.n_axles == 28
    assert x2.bogie_times_s.size == 14
    np.testing.assert_allclose(np.diff(x2.axle_times_s), np.diff(layout.axle_positions_m) / 44.0)
    # the displacement has a local maximum close to every axle
    for tk in x2.axle_times_s:
        i = round(tk * x2.fs_hz)
        w = int(0.3 / 44.0 * x2.fs_hz)
        assert x2.disp_mm[i - w : i + w].max() > 0.5 * x2.disp_mm.max()
    # adjacent cars: neighbouring bogie centres ~6.7 m apart, wheelbase 2.9 m
    gaps = np.diff(layout.bogie_centres_m)
    assert np.isclose(gaps.min(), 6.7)
    assert np.allclose(np.diff(layout.axle_positions_m)[::2], 2.9)


def test_ballast_calibration_paper_section_6_2() -> None:
    maxima = []
    for kb in (10.0, 20.0, 30.0, 45.0):
        p = simulate_passage("X2", 44.44, track=TrackParams(ballast_stiffness_mn_m2=kb), seed=1)
        maxima.append(p.disp_mm.max())
    assert all(a > b for a, b in itertools.pairwise(maxima))
    # paper: 30 -> 10 MN/m/m gives 0.71 -> 1.65 mm (facing); allow 10 %
    assert 0.64 < maxima[2] < 0.78
    assert 1.49 < maxima[0] < 1.82


def test_voided_sleepers_raise_displacement() -> None:
    base = simulate_passage("X2", 44.44, seed=1).disp_mm.max()
    three = simulate_passage("X2", 44.44, track=TrackParams(voided_sleepers=3), seed=1)
    assert three.disp_mm.max() > 2.5 * base
    assert 2.6 < three.disp_mm.max() < 3.4  # paper: ~3.0 mm for three fully voided sleepers


def test_seed_determinism() -> None:
    kw = {"noise": NoiseParams(wakeup=True), "fs_hz": 5000.0}
    a = simulate_passage("X31", 30.0, seed=7, **kw)
    b = simulate_passage("X31", 30.0, seed=7, **kw)
    c = simulate_passage("X31", 30.0, seed=8, **kw)
    np.testing.assert_array_equal(a.acc_g, b.acc_g)
    assert not np.array_equal(a.acc_g, c.acc_g)


def test_noise_ratio_as_specified() -> None:
    p = simulate_passage("regional", 35.0, noise=NoiseParams(), seed=2)
    noise = p.acc_g - p.acc_clean_g
    ratio = np.sqrt(np.mean(noise**2)) / np.sqrt(np.mean(p.acc_clean_g**2))
    assert abs(ratio - 0.2) < 1e-9


def test_csv_and_npz_formats(x2: syn.SyntheticPassage) -> None:
    data = syn.passage_file_bytes(x2, "csv", metadata=syn.labelled_metadata(x2))
    text = data.decode()
    assert text.startswith("# fs_hz: 20000\n")
    assert "# train_type: X2\n" in text
    assert "\nacc_g\n" in text
    rows = [ln for ln in text.splitlines() if not ln.startswith("#")]
    assert rows[0] == "acc_g"
    np.testing.assert_allclose(np.array(rows[1:], dtype=float), x2.acc_g, rtol=1e-8, atol=1e-12)
    z = np.load(io.BytesIO(gzip.decompress(syn.passage_file_bytes(x2, "npz", gz=True))))
    np.testing.assert_array_equal(z["acc_g"], x2.acc_g)
    assert float(z["fs_hz"]) == 20000.0


@pytest.mark.parametrize("fmt", ["csv", "tsv", "npy", "npz"])
@pytest.mark.parametrize("gz", [False, True])
@pytest.mark.parametrize("unit", ["g", "mps2"])
def test_round_trip_through_read_passage(
    fmt: str, gz: bool, unit: str, small: syn.SyntheticPassage
) -> None:
    from app.processing.passage_file import read_passage

    p = small
    if fmt == "npy" and unit == "mps2":
        with pytest.raises(ValueError, match="in g"):
            syn.passage_file_bytes(p, fmt, unit=unit)
        return
    meta = syn.labelled_metadata(p) | {"crossing": "HOR-22A"}
    data = syn.passage_file_bytes(p, fmt, gz=gz, metadata=meta, unit=unit)
    rec = read_passage(data, fs_hz=p.fs_hz if fmt == "npy" else None)
    assert rec.fs_hz == p.fs_hz
    np.testing.assert_allclose(rec.acc_g, p.acc_g, rtol=1e-8, atol=1e-9)
    if fmt != "npy":
        assert rec.metadata["train_type"] == "regional"
        assert float(rec.metadata["speed_mps"]) == pytest.approx(50.0)
        assert rec.metadata["crossing"] == "HOR-22A"


def test_time_column_round_trip() -> None:
    from app.processing.passage_file import read_passage

    p = simulate_passage("X31", 40.0, fs_hz=10000.0)
    data = syn.passage_file_bytes(p, "csv", time_column=True)
    text = data.decode()
    assert "\nt_s,acc_g\n" in text
    rec = read_passage(data.replace(b"# fs_hz: 10000\n", b""))  # rate from the time column
    assert rec.fs_hz == pytest.approx(10000.0)
    np.testing.assert_allclose(rec.acc_g, p.acc_g, rtol=1e-8, atol=1e-12)


def test_cli_simulate_writes_labelled_files_and_truth(tmp_path) -> None:
    from app.cli import main
    from app.processing.passage_file import read_passage

    rc = main(
        [
            "simulate",
            "--train",
            "mix",
            "--count",
            "3",
            "--out-dir",
            str(tmp_path),
            "--labelled",
            "--truth",
            "--gzip",
            "--seed",
            "5",
            "--pad",
            "soft",
            "--wakeup",
            "--fs-hz",
            "4000",
        ]
    )
    assert rc == 0
    files = sorted(tmp_path.glob("*.csv.gz"))
    truths = sorted(tmp_path.glob("*.truth.csv"))
    assert len(files) == 3 and len(truths) == 3
    for f, t in zip(files, truths, strict=True):
        rec = read_passage(f.read_bytes())
        assert rec.metadata["train_type"] in {"X2", "X31", "freight", "regional"}
        assert 20.0 <= float(rec.metadata["speed_mps"]) <= 60.0
        assert rec.metadata["train_type"] in f.name
        lines = [ln for ln in t.read_text().splitlines() if not ln.startswith("#")]
        assert lines[0] == "t_s,disp_mm"
        truth = np.array([ln.split(",") for ln in lines[1:]], dtype=float)
        assert truth.shape == (rec.acc_g.size, 2)
        assert truth[:, 1].max() > 0.3  # a train passed: the true displacement is there


def test_cli_simulate_single_file(tmp_path) -> None:
    from app.cli import main
    from app.processing.passage_file import read_passage

    out = tmp_path / "p.npz"
    assert (
        main(
            [
                "simulate",
                "--train",
                "X2",
                "--speed-mps",
                "44",
                "--format",
                "npz",
                "--no-noise",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rec = read_passage(out.read_bytes())
    ref = simulate_passage("X2", 44.0, seed=0)
    np.testing.assert_array_equal(rec.acc_g, ref.acc_g)


def test_voided_sleeper_contact_gives_no_sample_rate_spike() -> None:
    base = simulate_passage("X2", 44.0, track=TrackParams(pad="soft"), seed=3)
    void = simulate_passage(
        "X2", 44.0, track=TrackParams(pad="soft", voided_sleepers=3, void_gap_mm=1.0), seed=3
    )
    assert void.disp_mm.max() > base.disp_mm.max() + 0.5  # the gap has to close first
    # closing the gap adds a ~1 g slap, not an acceleration delta
    assert np.abs(void.acc_clean_g - base.acc_clean_g).max() < 3.0


def test_missing_first_bogies_start_late() -> None:
    full = simulate_passage("X2", 40.0, seed=4)
    late = simulate_passage("X2", 40.0, seed=4, first_bogies_missing=2)
    assert late.n_axles == full.n_axles - 4
    assert late.bogie_times_s.size == full.bogie_times_s.size - 2
    shift = full.axle_times_s[4] - late.axle_times_s[0]
    np.testing.assert_allclose(full.axle_times_s[4:] - shift, late.axle_times_s, atol=1e-12)
    i = round(shift * full.fs_hz)
    np.testing.assert_allclose(late.disp_mm, full.disp_mm[i : i + late.disp_mm.size], atol=1e-9)
    # the first recorded sample lies between two cars: on the shoulders of both basins (1.9 m
    # from an axle), not at rest
    assert 0.02 < late.disp_mm[0] < 0.25 * full.disp_mm.max()


def test_sensor_corruption_parts() -> None:
    clean = simulate_passage("X2", 50.0, track=TrackParams(pad="stiff"), seed=11)
    off = NoiseParams(noise_rms_ratio=0.0)
    biased = simulate_passage(
        "X2", 50.0, track=TrackParams(pad="stiff"), seed=11, noise=replace(off, bias_g=0.3)
    )
    np.testing.assert_allclose(biased.acc_g - clean.acc_clean_g, 0.3, atol=1e-12)
    clipped = simulate_passage(
        "X2",
        50.0,
        track=TrackParams(pad="stiff"),
        seed=11,
        noise=replace(off, clip_g=10.0, quantise_bits=16),
    )
    step = 100.0 / 2**16
    assert np.abs(clipped.acc_g).max() <= 10.0 + step / 2  # saturated, then the nearest code
    assert np.mean(np.abs(clipped.acc_g) >= 10.0 - step) > 0  # it saturates
    np.testing.assert_allclose(clipped.acc_g / step, np.round(clipped.acc_g / step), atol=1e-6)
    woke = simulate_passage(
        "X2",
        50.0,
        seed=11,
        noise=replace(off, wakeup=True, wakeup_duration_s=0.4, wakeup_amplitude_g=12.0),
    )
    assert woke.wakeup_end_s == pytest.approx(0.4)
    burst = woke.acc_g - woke.acc_clean_g
    n = round(0.4 * woke.fs_hz)
    assert np.abs(burst[:n]).max() == pytest.approx(12.0)
    assert np.all(burst[n:] == 0.0)


def test_paper_noise_sine_and_pulsation_parts() -> None:
    p = simulate_passage("X31", 45.0, seed=5)
    only_sine = simulate_passage("X31", 45.0, seed=5, noise=NoiseParams(pulsation=1.0))
    noise = only_sine.acc_g - only_sine.acc_clean_g
    # white 0-5 kHz: nothing above the band edge
    spec = np.abs(sfft.rfft(noise))
    f = sfft.rfftfreq(noise.size, 1 / p.fs_hz)
    assert spec[f > 5100].max() < 1e-6 * spec[f < 4900].max()
    # the 1/(2T) half-sine shows as a mean offset of the noise: positive over the record
    assert noise.mean() > 0
    pulsed = simulate_passage("X31", 45.0, seed=5, noise=NoiseParams(sine_ratio=0.0))
    n2 = pulsed.acc_g - pulsed.acc_clean_g
    fs = p.fs_hz
    near = np.zeros(n2.size, bool)
    for tk in p.axle_times_s:
        near[max(0, round((tk - 0.1 / 45) * fs)) : round((tk + 0.1 / 45) * fs)] = True
    far = np.ones(n2.size, bool)
    for tk in p.axle_times_s:
        far[max(0, round((tk - 1.2 / 45) * fs)) : round((tk + 1.2 / 45) * fs)] = False
    ratio = np.sqrt(np.mean(n2[near] ** 2) / np.mean(n2[far] ** 2))
    assert 1.1 < ratio < 1.3  # up to 1.2x over the axle regions


def test_crossing_geometry_band_rms_ratio_paper_6_2() -> None:
    kw = {"fs_hz": 8000.0}  # the band ends at 444 Hz
    a = [simulate_passage("X2", 44.44, track=syn.crossing_track("A"), seed=s, **kw) for s in (0, 1)]
    b = [simulate_passage("X2", 44.44, track=syn.crossing_track("B"), seed=s, **kw) for s in (0, 1)]
    ra = np.mean([syn.band_rms_mm(p) for p in a])
    rb = np.mean([syn.band_rms_mm(p) for p in b])
    assert 0.015 < ra < 0.04  # paper: 0.025-0.029 mm
    assert 1.6 < rb / ra < 1.95  # paper: about 78 % higher for the worn crossing


def test_validation_specs_are_wide_and_seeded() -> None:
    a = syn.validation_specs(60, seed=1)
    b = syn.validation_specs(60, seed=1)
    c = syn.validation_specs(60, seed=2)
    assert [s["speed_mps"] for s in a] == [s["speed_mps"] for s in b]
    assert [s["speed_mps"] for s in a] != [s["speed_mps"] for s in c]
    assert {s["train"] for s in a} == set(syn.TRAINS)
    assert {s["track"].pad for s in a} == {"soft", "nominal", "stiff"}
    assert {s["track"].direction for s in a} == {"facing", "trailing"}
    assert any(s["track"].voided_sleepers for s in a)
    speeds = np.array([s["speed_mps"] for s in a])
    ballast = np.array([s["track"].ballast_stiffness_mn_m2 for s in a])
    assert speeds.min() >= 20 and speeds.max() <= 60 and np.ptp(speeds) > 30
    assert ballast.min() >= 10 and ballast.max() <= 45 and np.ptp(ballast) > 25
    p = next(syn.iter_validation_set(1, seed=3))
    assert p.noise == NoiseParams()
    assert np.isfinite(p.true_axle_max_disp_mm).all()


def test_mix_specs_and_cli_mix(tmp_path) -> None:
    from app.cli import main
    from app.processing.passage_file import read_passage

    specs = syn.mix_specs(40, 3, speed_profile="realistic", wakeup_share=0.5, missing_share=0.3)
    freight = [s["speed_mps"] for s in specs if s["train"] == "freight"]
    assert freight and max(freight) <= 28.0
    assert 0 < sum(s["noise"].wakeup for s in specs) < 40
    assert 0 < sum(s["first_bogies_missing"] > 0 for s in specs) < 40
    rc = main(
        [
            "simulate",
            "--train",
            "mix",
            "--count",
            "4",
            "--vary-track",
            "--wakeup-share",
            "1",
            "--missing-share",
            "1",
            "--labelled",
            "--fs-hz",
            "4000",
            "--out-dir",
            str(tmp_path),
            "--meta",
            "crossing=HOR-22A",
        ]
    )
    assert rc == 0
    files = sorted(tmp_path.glob("*.csv"))
    assert len(files) == 4
    for f in files:
        rec = read_passage(f.read_bytes())
        assert rec.metadata["train_type"] in syn.TRAINS
        assert rec.metadata["crossing"] == "HOR-22A"


def test_load_spread_changes_only_the_loads() -> None:
    a = simulate_passage("X2", 40.0, seed=2, fs_hz=5000.0)
    b = simulate_passage("X2", 40.0, seed=2, fs_hz=5000.0, load_spread=0.05)
    np.testing.assert_allclose(a.axle_loads_kn, 15.5 * 9.80665)
    per_car = b.axle_loads_kn.reshape(-1, 4)  # four axles per X2 vehicle share one load
    assert np.allclose(per_car, per_car[:, :1])
    assert 0.01 < np.std(per_car[:, 0]) / np.mean(per_car[:, 0]) < 0.12
    assert not np.allclose(a.disp_mm, b.disp_mm)


def test_reversed_train_runs_last_vehicle_first() -> None:
    fwd = simulate_passage("X2", 40.0, seed=1, fs_hz=5000.0)
    rev = simulate_passage("X2", 40.0, seed=1, fs_hz=5000.0, reverse=True)
    gaps_f = np.diff(fwd.axle_times_s)
    np.testing.assert_allclose(np.diff(rev.axle_times_s), gaps_f[::-1], atol=1e-12)
    assert rev.n_axles == fwd.n_axles and rev.bogie_times_s.size == fwd.bogie_times_s.size
    # the power car (10.6 m between its bogie centres) now comes last
    bog = np.diff(rev.bogie_times_s) * 40.0
    assert bog[-1] == pytest.approx(10.6) and bog[0] == pytest.approx(17.7)
    assert syn.reversed_layout(syn.reversed_layout(syn.TRAINS["X2"])).name == "X2"
    late = simulate_passage("X2", 40.0, seed=1, fs_hz=5000.0, reverse=True, first_bogies_missing=1)
    assert late.n_axles == rev.n_axles - 2


def test_bogie_maxima_and_recording(x2: syn.SyntheticPassage) -> None:
    bm = x2.true_bogie_max_disp_mm
    assert bm.size == x2.bogie_times_s.size
    np.testing.assert_allclose(bm, x2.true_axle_max_disp_mm.reshape(-1, 2).max(axis=1))
    rec = x2.as_recording(syn.labelled_metadata(x2))
    np.testing.assert_array_equal(rec.acc_g, x2.acc_g)
    assert rec.fs_hz == x2.fs_hz and rec.metadata["train_type"] == "X2"


def test_cli_validation_set_with_manifest(tmp_path) -> None:
    import json

    from app.cli import main

    rc = main(
        [
            "simulate",
            "--validation",
            "--count",
            "3",
            "--seed",
            "4",
            "--fs-hz",
            "4000",
            "--format",
            "npz",
            "--out-dir",
            str(tmp_path),
        ]
    )
    assert rc == 0
    lines = (tmp_path / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == 3
    specs = syn.validation_specs(3, 4)
    for line, spec in zip(lines, specs, strict=True):
        rec = json.loads(line)
        assert (tmp_path / rec["file"]).exists()
        assert rec["train_type"] == syn.TRAINS[spec["train"]].label
        assert rec["speed_mps"] == pytest.approx(spec["speed_mps"])
        assert rec["track"]["pad"] == spec["track"].pad
        assert len(rec["true_axle_max_disp_mm"]) == rec["n_axles"] == len(rec["axle_times_s"])
        assert rec["mean_true_axle_max_disp_mm"] > 0.3


def test_metadata_cannot_contradict_the_passage(small: syn.SyntheticPassage) -> None:
    with pytest.raises(ValueError, match="fs_hz"):
        syn.passage_file_bytes(small, "csv", metadata={"fs_hz": "20000"})
    data = syn.passage_file_bytes(small, "csv", metadata={"FS_HZ": "5000", "Crossing": "X"})
    assert data.decode().count("# fs_hz:") == 1 and "# crossing: X\n" in data.decode()


@pytest.mark.parametrize(
    ("kw", "names"),
    [
        ({"noise_rms_ratio": -1.0}, "noise_rms_ratio must be >= 0, got -1.0"),
        ({"clip_g": 0.0}, "clip_g must be > 0 or None, got 0.0"),
        ({"quantise_bits": 0}, "quantise_bits must be 2-32 or None, got 0"),
        ({"quantise_bits": 80}, "quantise_bits must be 2-32 or None, got 80"),
        ({"wakeup_duration_s": -0.2}, "wakeup_duration_s must be >= 0 or None"),
        ({"sine_reference": "mean"}, "sine_reference must be 'peak' or 'rms'"),
        ({"clip_g": -1.0, "pulsation": 0.0}, "pulsation must be > 0, got 0.0; clip_g"),
    ],
)
def test_noise_params_out_of_range_are_refused(kw: dict, names: str) -> None:
    # Before: accepted, and a negative ratio or a zero range silently made a corrupt passage
    # (or failed deep inside numpy for a negative wake-up duration).
    with pytest.raises(ValueError, match=re.escape(names)):
        NoiseParams(**kw)


def test_non_positive_sample_rate_is_refused() -> None:
    with pytest.raises(ValueError, match=re.escape("fs_hz must be positive, got -5.0")):
        simulate_passage("X2", 40.0, fs_hz=-5.0)


@pytest.mark.parametrize(
    ("opts", "says"),
    [
        (["--noise-ratio", "-1"], "noise_rms_ratio must be >= 0"),
        (["--clip-g", "0"], "clip_g must be > 0"),
        (["--seed", "-1"], "--seed must be >= 0"),
        (["--speed-mps", "-3"], "speed_mps must be positive"),
        (["--voided-sleepers", "12"], "voided_sleepers must be between 0 and 9"),
        (["--fs-hz", "-5"], "fs_hz must be positive"),
        (["--train", "foo"], "unknown train 'foo'; one of X2, X31"),
    ],
)
def test_cli_simulate_refuses_bad_values_with_a_usage_error(tmp_path, capsys, opts, says) -> None:
    # Before: tracebacks (seed, speed, voids, fs) or silently corrupt passages (noise, clip).
    from app.cli import main

    rc = main(["simulate", "--out", str(tmp_path / "p.csv"), *opts])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("crossmon simulate: ") and says in err and err.count("\n") == 1
    assert not (tmp_path / "p.csv").exists()


def test_cli_simulate_npy_says_it_carries_no_sample_rate(tmp_path, capsys) -> None:
    from app.cli import main

    assert (
        main(["simulate", "--format", "npy", "--fs-hz", "10000", "--out", str(tmp_path / "p.npy")])
        == 0
    )
    err = capsys.readouterr().err
    assert "carries no sample rate" in err and "--fs-hz 10000" in err
