"""Displacement time series recomputed from the stored raw file (real pipeline), JSON and
CSV by Accept; multipart form fields; the raw file endpoint."""

from __future__ import annotations

import csv
import importlib
import io

import numpy as np
import pytest

from tests.api.helpers import CODE


def _pipeline_or_skip():
    try:
        return importlib.import_module("app.processing.pipeline").analyse_passage
    except (ImportError, AttributeError) as exc:
        pytest.skip(f"processing pipeline not available yet (app.processing.pipeline): {exc}")


@pytest.fixture
def synthetic_file() -> bytes:
    from app.processing.synthetic import passage_file_bytes, simulate_passage

    return passage_file_bytes(simulate_passage("X2", 40.0, seed=5), fmt="npz")


# The recomputation does not touch the database beyond one read: SQLite is enough.
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_displacement_json_and_csv_match_the_pipeline(api, synthetic_file):
    analyse_passage = _pipeline_or_skip()
    from app.processing.passage_file import read_passage

    r = api.client.post(
        f"/api/v1/crossings/{CODE}/passages",
        headers=api.auth,
        files={"file": ("p.npz", synthetic_file, "application/octet-stream")},
        data={"recorded_at": "2024-05-01T10:00:00+02:00"},
    )
    assert r.status_code == 202, r.text
    url = r.json()["status_url"]
    body = api.client.get(url).json()
    assert body["recorded_at"].startswith("2024-05-01T08:00:00")  # form field, as UTC
    assert body["format"] == "npz" and body["fs_hz"] == 20000.0

    expected = analyse_passage(read_passage(synthetic_file))
    assert expected.status == "ok"
    j = api.client.get(f"{url}/displacement", params={"step": 10})
    assert j.status_code == 200, j.text
    out = j.json()
    assert out["step"] == 10 and out["fs_hz"] == pytest.approx(2000.0)
    np.testing.assert_allclose(out["disp_mm"], expected.displacement_mm[::10], atol=1e-5)
    assert out["algorithm_version"] == expected.algorithm_version

    c = api.client.get(f"{url}/displacement", params={"step": 10}, headers={"Accept": "text/csv"})
    assert c.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(c.text)))
    assert rows[0] == ["t_s", "disp_mm"]
    t = np.array([float(r[0]) for r in rows[1:]])
    d = np.array([float(r[1]) for r in rows[1:]])
    np.testing.assert_allclose(d, out["disp_mm"], atol=1e-5)
    np.testing.assert_allclose(np.diff(t), 1 / 2000.0, atol=1e-6)
    assert api.client.get(f"{url}/raw").content == synthetic_file


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_displacement_recomputed_with_the_stored_beta_prior(api, synthetic_file):
    """A result the worker computed with a beta prior from the crossing's history is shown
    with that prior: the curve matches the stored indicators, not a prior-free rerun."""
    analyse_passage = _pipeline_or_skip()
    from app.db.results import store_result
    from app.processing.passage_file import read_passage

    r = api.client.post(
        f"/api/v1/crossings/{CODE}/passages",
        headers=api.auth,
        files={"file": ("p.npz", synthetic_file, "application/octet-stream")},
    )
    assert r.status_code == 202, r.text
    recording = read_passage(synthetic_file)
    free = analyse_passage(recording)
    prior = (0.8 * free.params["basin_beta_own_per_m"], 1e-4)
    pinned = analyse_passage(recording, speed_mps=free.speed_mps, beta_prior=prior)
    assert pinned.params["basin_beta_prior"] == pytest.approx(list(prior))
    # (noise-free file: the low band is mostly pinned, yet the prior moves it 100x the atol)
    assert np.max(np.abs(pinned.displacement_mm - free.displacement_mm)) > 1e-3
    with api.client.app.state.session_factory() as s:
        store_result(s, r.json()["passage_id"], pinned)
        s.commit()
    out = api.client.get(r.json()["status_url"] + "/displacement", params={"step": 10}).json()
    np.testing.assert_allclose(out["disp_mm"], pinned.displacement_mm[::10], atol=1e-5)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_displacement_of_a_screened_out_passage_is_409(api):
    _pipeline_or_skip()
    # Sensor noise only: a valid file for the parser, rejected by screening (too weak).
    noise = np.random.default_rng(0).normal(0.0, 0.01, 4000)
    flat = ("# fs_hz: 2000\nacc_g\n" + "".join(f"{v:.5f}\n" for v in noise)).encode()
    r = api.upload(flat)
    assert r.status_code == 202, r.text
    d = api.client.get(r.json()["status_url"] + "/displacement")
    assert d.status_code == 409 and d.json()["code"] == "no_displacement"
    assert "weak" in d.json()["detail"]


def test_form_fs_hz_and_bad_form_values(api):
    npy = io.BytesIO()
    np.save(npy, np.sin(np.linspace(0, 200, 3000)) * 5)
    h = api.auth
    url = f"/api/v1/crossings/{CODE}/passages"
    r = api.client.post(
        url, headers=h, files={"file": ("a.npy", npy.getvalue())}, data={"fs_hz": "abc"}
    )
    assert r.status_code == 422 and "fs_hz" in r.json()["detail"]
    r = api.client.post(url, headers=h, files={"file": ("a.npy", npy.getvalue())})
    assert r.status_code == 422 and r.json()["code"] == "missing_fs"
    r = api.client.post(
        url,
        headers=h,
        files={"file": ("a.npy", npy.getvalue())},
        data={"fs_hz": "2000", "recorded_at": "soon"},
    )
    assert r.status_code == 422 and r.json()["code"] == "bad_recorded_at"
    api.assert_nothing_stored()
    r = api.client.post(
        url, headers=h, files={"file": ("a.npy", npy.getvalue())}, data={"fs_hz": "2000"}
    )
    assert r.status_code == 202, r.text
    assert api.client.get(r.json()["status_url"]).json()["duration_s"] == pytest.approx(1.5)
