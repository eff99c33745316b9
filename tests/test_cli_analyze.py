"""``crossmon analyze``: JSON lines, errors per file, displacement CSV, plot, summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.commands.analyze import JSON_KEYS
from app.processing.synthetic import (
    NoiseParams,
    TrackParams,
    passage_file_bytes,
    simulate_passage,
)

REQUIRED_KEYS = {
    "file", "status", "reject_reason", "fs_hz", "duration_s", "peak_acc_g", "speed_mps",
    "speed_source", "train_type", "cutoff_hz", "axles", "bogies", "max_disp_mm",
    "mean_axle_max_disp_mm", "band_rms_mm", "flags", "algorithm_version",
}  # fmt: skip


@pytest.fixture(scope="module")
def passage():
    return simulate_passage(
        "regional", 35.0, noise=NoiseParams(), cars=2, seed=21, track=TrackParams(pad="soft")
    )


@pytest.fixture()
def files(tmp_path: Path, passage) -> dict[str, Path]:
    good = tmp_path / "good.csv"
    good.write_bytes(passage_file_bytes(passage, "csv", metadata={"crossing": "HOR-22A"}))
    other = tmp_path / "other.npz.gz"  # the name says nothing reliable; content is detected
    other.write_bytes(passage_file_bytes(passage, "npz", gz=True))
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"# fs_hz: 20000\nacc_g\n0.1\nabc\n0.3\n")
    clipped = simulate_passage(
        "regional",
        35.0,
        noise=NoiseParams(clip_g=50.0),
        cars=2,
        seed=21,
        track=TrackParams(pad="stiff"),
    )
    big = tmp_path / "clipped.npy"
    acc = clipped.acc_g * (60.0 / np.max(np.abs(clipped.acc_g)))
    big.write_bytes(_npy(np.clip(acc, -50.0, 50.0)))
    return {"good": good, "other": other, "bad": bad, "clipped": big}


def _npy(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def run_cli(capsys, *argv: str) -> tuple[int, list[str], list[str]]:
    code = main(["analyze", *argv])
    out, err = capsys.readouterr()
    return code, out.splitlines(), err.splitlines()


def test_json_lines_with_required_keys(capsys, files, passage) -> None:
    code, out, err = run_cli(
        capsys, str(files["good"]), str(files["other"]), "--json", "--fs-hz", "20000"
    )
    assert code == 0, err
    assert len(out) == 2
    rows = [json.loads(line) for line in out]
    for row, name in zip(rows, ("good", "other"), strict=True):
        assert set(row) >= REQUIRED_KEYS
        assert list(row)[: len(JSON_KEYS)] == list(JSON_KEYS)
        assert row["file"] == str(files[name])
        assert row["status"] == "ok" and row["reject_reason"] is None
        assert row["speed_source"] == "estimated"
        assert row["train_type"] is None
        assert row["fs_hz"] == 20000.0
        assert row["duration_s"] == pytest.approx(passage.duration_s, abs=1e-3)
        t = [a["t_s"] for a in row["axles"]]
        assert t == sorted(t) and all(set(a) == {"t_s", "disp_mm"} for a in row["axles"])
        assert all(set(b) == {"t_s", "max_disp_mm"} for b in row["bogies"])
        assert isinstance(row["flags"], list)
    # Same samples in another format (CSV text rounds the last digits).
    a0, a1 = rows[0]["axles"], rows[1]["axles"]
    assert [a["t_s"] for a in a0] == pytest.approx([a["t_s"] for a in a1])
    assert [a["disp_mm"] for a in a0] == pytest.approx([a["disp_mm"] for a in a1], abs=1e-6)


def test_given_speed(capsys, files, passage) -> None:
    code, out, _ = run_cli(capsys, str(files["good"]), "--json", "--speed-mps", "35")
    row = json.loads(out[0])
    assert code == 0
    assert row["speed_source"] == "given" and row["speed_mps"] == 35.0
    assert len(row["axles"]) == passage.n_axles
    np.testing.assert_allclose(
        [a["t_s"] for a in row["axles"]], passage.axle_times_s, atol=0.3 / 35.0
    )


def test_bad_file_is_one_stderr_line_and_others_still_analysed(capsys, files) -> None:
    missing = files["good"].parent / "nope.csv"
    code, out, err = run_cli(
        capsys, str(files["bad"]), str(missing), str(files["good"]), "--json", "--speed-mps", "35"
    )
    assert code != 0
    assert len(err) == 2
    assert str(files["bad"]) in err[0] and "crossmon analyze" in err[0]
    assert str(missing) in err[1]
    # one JSON object per input file, in order: the unreadable ones say why, with every key
    rows = [json.loads(line) for line in out]
    assert [r["file"] for r in rows] == [str(files["bad"]), str(missing), str(files["good"])]
    assert [r["status"] for r in rows] == ["rejected", "rejected", "ok"]
    assert (
        rows[0]["error_code"] == "non_numeric"
        and "'abc' is not a number" in rows[0]["reject_reason"]
    )
    assert rows[1]["reject_reason"].startswith("file refused: cannot read")
    assert all(set(r) >= REQUIRED_KEYS for r in rows)
    assert rows[0]["axles"] == [] and rows[0]["flags"] == ["file_refused"]


def test_unwritable_output_is_one_stderr_line_and_others_still_analysed(
    capsys, files, tmp_path
) -> None:
    blocked = tmp_path / "out"
    blocked.mkdir()
    (blocked / "good.csv.disp.csv").mkdir()  # a directory where the CSV must go
    code, out, err = run_cli(
        capsys, str(files["good"]), str(files["other"]), "--json",
        "--speed-mps", "35", "--displacement-out", str(blocked),
    )  # fmt: skip
    assert code == 1
    assert len(err) == 1 and "good.csv" in err[0] and "cannot write" in err[0]
    assert [json.loads(line)["status"] for line in out] == ["ok", "ok"]
    assert (blocked / "other.npz.gz.disp.csv").read_text().startswith("t_s,disp_mm")


def test_max_duration_option(capsys, files) -> None:
    code, out, err = run_cli(capsys, str(files["good"]), "--json", "--max-duration-s", "1.5")
    assert code == 1
    assert len(err) == 1 and "longer than 1.5 s" in err[0]
    assert json.loads(out[0])["error_code"] == "too_long"


def test_rejected_passage_is_a_result_not_an_error(capsys, files) -> None:
    code, out, err = run_cli(capsys, str(files["clipped"]), "--json", "--fs-hz", "20000")
    assert code == 0, err
    row = json.loads(out[0])
    assert row["status"] == "rejected"
    assert row["reject_reason"].startswith("clipped")
    assert row["axles"] == [] and row["algorithm_version"]


def test_displacement_csv_one_file_and_directory(capsys, files, tmp_path) -> None:
    one = tmp_path / "disp.csv"
    code, _, _ = run_cli(
        capsys, str(files["good"]), "--speed-mps", "35", "--displacement-out", str(one)
    )
    assert code == 0
    lines = one.read_text().splitlines()
    assert lines[0] == "t_s,disp_mm"
    data = np.loadtxt(one, delimiter=",", skiprows=1)
    assert data.shape[1] == 2 and np.all(np.diff(data[:, 0]) > 0)
    assert data[-1, 0] == pytest.approx(files_duration(files["good"]) - 1 / 20000, abs=1e-5)
    outdir = tmp_path / "disp"
    code, _, err = run_cli(
        capsys,
        str(files["good"]),
        str(files["other"]),
        str(files["clipped"]),
        "--fs-hz",
        "20000",
        "--displacement-out",
        str(outdir),
    )
    assert code == 0
    written = sorted(p.name for p in outdir.iterdir())
    assert written == ["good.csv.disp.csv", "other.npz.gz.disp.csv"]
    assert any("clipped.npy" in line and "no displacement" in line for line in err)


def files_duration(path: Path) -> float:
    from app.processing.passage_file import read_passage

    rec = read_passage(path.read_bytes())
    return rec.acc_g.size / rec.fs_hz


def test_plot_is_self_contained_html(capsys, files, tmp_path) -> None:
    html = tmp_path / "p.html"
    code, _, _ = run_cli(capsys, str(files["good"]), "--speed-mps", "35", "--plot", str(html))
    assert code == 0
    text = html.read_text()
    assert "Plotly.newPlot" in text
    assert 'src="https://cdn.plot.ly' not in text and len(text) > 1_000_000  # plotly.js inside
    for label in ("acceleration (g", "displacement (mm", "band-passed (mm", "time from first"):
        assert label in text
    # A rejected passage still gets its acceleration plotted, with the reason as title.
    rej = tmp_path / "rejected.html"
    code, _, _ = run_cli(capsys, str(files["clipped"]), "--fs-hz", "20000", "--plot", str(rej))
    assert code == 0
    assert "Rejected: clipped" in rej.read_text()


def test_readable_summary(capsys, files) -> None:
    code, out, _ = run_cli(capsys, str(files["good"]), "--speed-mps", "35")
    assert code == 0
    text = "\n".join(out)
    assert text.startswith(f"{files['good']}: ok")
    assert "axles" in text and "speed 35.00 m/s (given)" in text and "band RMS" in text


def test_speed_must_be_positive(capsys, files) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(files["good"]), "--speed-mps", "-3"])
    assert exc.value.code == 2
    assert "--speed-mps" in capsys.readouterr().err


def test_references_dir_that_does_not_exist(capsys, files, tmp_path) -> None:
    code, out, err = run_cli(capsys, str(files["good"]), "--references", str(tmp_path / "none"))
    assert code == 2 and out == []
    assert len(err) == 1 and "none" in err[0]


def test_console_script_entry_point(files) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "analyze", str(files["bad"]), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert json.loads(proc.stdout)["error_code"] == "non_numeric"
    assert proc.stderr.count("\n") == 1 and "bad.csv" in proc.stderr


def test_references_dir_identifies_type_and_speed(capsys, tmp_path) -> None:
    from app.processing.synthetic import labelled_metadata

    soft = TrackParams(pad="soft")
    refdir = tmp_path / "refs"
    refdir.mkdir()
    for i, (train, v) in enumerate((("X2", 38.0), ("X2", 46.0), ("freight", 25.0))):
        p = simulate_passage(train, v, track=soft, noise=NoiseParams(), seed=100 + i, cars=2)
        (refdir / f"ref{i}.csv").write_bytes(
            passage_file_bytes(p, "csv", metadata=labelled_metadata(p))
        )
    (refdir / "unlabelled.csv").write_bytes(passage_file_bytes(p, "csv"))
    unknown = simulate_passage("X2", 42.0, track=soft, noise=NoiseParams(), seed=7, cars=2)
    f = tmp_path / "unknown.csv"
    f.write_bytes(passage_file_bytes(unknown, "csv"))
    code, out, err = run_cli(capsys, str(f), "--json", "--references", str(refdir))
    assert code == 0
    assert any("unlabelled.csv" in line and "skipped" in line for line in err)
    row = json.loads(out[0])
    assert row["status"] == "ok"
    assert row["train_type"] == "X2/X31"
    assert row["speed_source"] == "identified"
    assert row["speed_mps"] == pytest.approx(42.0, rel=0.02)
    assert row["similarity"] >= 0.8
    assert row["reference_set_version"]


def test_output_directory_that_is_a_file(capsys, files, tmp_path) -> None:
    taken = tmp_path / "taken"
    taken.write_text("x")
    code, out, err = run_cli(
        capsys, str(files["good"]), str(files["other"]), "--displacement-out", str(taken)
    )
    assert code == 2 and out == []
    assert len(err) == 1 and str(taken) in err[0]
