"""Dashboard pages and figure endpoints through the real app (SQLite)."""

from __future__ import annotations

import json
import re

import pytest


def _units(title: str) -> bool:
    return bool(re.search(r"\(.+\)", title))


@pytest.mark.parametrize(
    "path", ["/", "/crossings/HOR-22A", "/alerts", "/alerts?state=all", "/upload", "/passages/1"]
)
def test_pages_render(client, path):
    r = client.get(path)
    assert r.status_code == 200, r.text[:500]
    assert r.headers["content-type"].startswith("text/html")
    html = r.text
    assert "<script>" not in html and "onclick" not in html  # no inline scripts
    assert "/static/vendor/plotly.min.js" in html


def test_overview_shows_status_and_projection(client):
    html = client.get("/").text
    row = html[html.index("HOR-22A") : html.index("STE-21B")]
    assert "warning" in row
    assert re.search(r"20\d\d-\d\d-\d\d", row)  # a projected date
    assert '<svg class="spark"' in html


def test_unknown_things_404(client):
    assert client.get("/crossings/NOPE").status_code == 404
    assert client.get("/passages/999999").status_code == 404
    assert client.get("/data/crossings/NOPE/trend").status_code == 404
    assert client.get("/static/../app/main.py").status_code == 404


def test_plotly_served_locally(client):
    r = client.get("/static/vendor/plotly.min.js")
    assert r.status_code == 200 and len(r.content) > 1_000_000
    assert client.get("/static/js/dashboard.js").status_code == 200


@pytest.mark.parametrize("indicator", ["max_disp_mm", "band_rms_mm", "peak_acc_g"])
def test_trend_figure_has_data_and_units(client, indicator):
    fig = client.get(f"/data/crossings/HOR-22A/trend?indicator={indicator}").json()
    names = [t.get("name", "") for t in fig["data"]]
    assert any("moving average (25 passages)" in n for n in names)
    assert _units(fig["layout"]["xaxis"]["title"]["text"])
    assert _units(fig["layout"]["yaxis"]["title"]["text"])
    if indicator == "max_disp_mm":
        assert any(n.startswith("limit 3") for n in names)
        assert any(n.startswith("warning 2.4") for n in names)
        assert any("projection" in n for n in names)


def test_trend_filter_by_train_type_and_window(client):
    all_ = client.get("/data/crossings/HOR-22A/trend").json()
    x2 = client.get("/data/crossings/HOR-22A/trend?types=X2&window=5").json()
    assert "X2" in x2["layout"]["title"]["text"]
    assert any("5 passages" in t.get("name", "") for t in x2["data"])
    n_all = _n_points(all_["data"][0])
    n_x2 = _n_points(x2["data"][0])
    assert 0 < n_x2 < n_all


def _n_points(trace):
    x = trace["x"]
    return len(x) if isinstance(x, list) else len(x["bdata"])  # dates come as a list


def test_band_spectrum_and_bandpassed(client):
    body = client.get("/data/crossings/HOR-22A/band?vmin=30&vmax=45").json()
    assert set(body) == {"band", "spectrum", "bandpassed"}
    band = body["band"]
    assert any("90 % band" in t.get("name", "") for t in band["data"])
    assert (
        sum(1 for t in band["data"] if t.get("name", "").startswith(("low", "typical", "high")))
        == 3
    )
    for fig in body.values():
        assert _units(fig["layout"]["xaxis"]["title"]["text"])
        assert _units(fig["layout"]["yaxis"]["title"]["text"])
    empty = client.get("/data/crossings/HOR-22A/band?vmin=200").json()
    assert empty["band"]["layout"]["annotations"][0]["text"].startswith("no signatures")


def test_summary_endpoint(client):
    s = client.get("/data/crossings/HOR-22A/summary").json()
    assert s["recorded"] == 400 and s["rejected_clipped"] == 40 and s["accepted"] == 360
    json.dumps(s)


def test_acknowledge_and_resolve_through_forms(client):
    html = client.get("/alerts").text
    ids = re.findall(r'data-alert-id="(\d+)"', html)
    assert ids
    aid = ids[0]
    # Without the session's CSRF token the form is refused (the cookie alone is not enough).
    r = client.post(f"/alerts/{aid}/acknowledge", data={"comment": "x"}, follow_redirects=False)
    assert r.status_code == 403 and r.json()["code"] == "csrf_failed"
    r = client.post(
        f"/alerts/{aid}/acknowledge",
        data={"comment": "on it", "csrf_token": client.csrf},
        follow_redirects=False,
    )
    assert r.status_code == 303
    html = client.get("/alerts").text
    # Who acted is the signed-in user, not a form field.
    assert "acknowledged by anna" in html and "on it" in html
    r = client.post(
        f"/alerts/{aid}/acknowledge", data={"csrf_token": client.csrf}, follow_redirects=False
    )
    assert r.status_code == 409
    r = client.post(
        f"/alerts/{aid}/resolve",
        data={"comment": "tamped", "back": "//evil.example", "csrf_token": client.csrf},
        follow_redirects=False,
    )
    assert r.status_code == 303 and r.headers["location"] == "/alerts"
    assert f'data-alert-id="{aid}"' not in client.get("/alerts").text  # no longer active
    assert "tamped" in client.get("/alerts?state=resolved").text


def test_filter_form_with_empty_fields(client):
    # what the browser sends when the speed fields are left empty
    r = client.get(
        "/crossings/HOR-22A?types=X2&start=2024-01-01&end=2024-02-01&vmin=&vmax=&window=25"
    )
    assert r.status_code == 200
    assert client.get("/crossings/HOR-22A?vmin=fast").status_code == 422
