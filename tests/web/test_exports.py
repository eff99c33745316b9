"""CSV exports: documented columns, ISO 8601 UTC, round trip through pandas."""

from __future__ import annotations

import io

import pandas as pd

from app.web.exports import ALERT_COLUMNS, MAINTENANCE_COLUMNS, PASSAGE_COLUMNS


def _read(client, url):
    r = client.get(url)
    assert r.status_code == 200, r.text[:300]
    assert r.headers["content-type"].startswith("text/csv")
    return r.text, pd.read_csv(io.StringIO(r.text))


def test_passages_csv_round_trip(client):
    text, df = _read(
        client, "/export/passages.csv?crossing=HOR-22A&start=2024-01-10&end=2024-01-19"
    )
    assert list(df.columns) == PASSAGE_COLUMNS
    assert text.count("\n") == len(df) + 1  # one header row
    t = pd.to_datetime(df["recorded_at"], utc=True, format="ISO8601")
    assert t.min() >= pd.Timestamp("2024-01-10T00:00Z")
    assert t.max() < pd.Timestamp("2024-01-20T00:00Z")
    assert df["recorded_at"].str.endswith("Z").all()
    assert len(df) == 60  # 10 days x 6 passages
    assert set(df["crossing"]) == {"HOR-22A"}
    assert (df["status"] == "rejected").sum() == 6
    assert df.loc[df["status"] == "done", "max_disp_mm"].notna().all()
    # round trip: what we read is what the database holds
    trend = client.get("/data/crossings/HOR-22A/summary").json()
    assert trend["recorded"] == 400
    both = _read(client, "/export/passages.csv")[1]
    assert len(both) == 700 and set(both["crossing"]) == {"HOR-22A", "STE-21B"}


def test_unknown_crossing_in_export(client):
    assert client.get("/export/passages.csv?crossing=NOPE").status_code == 404


def test_maintenance_csv(client):
    _, df = _read(client, "/export/maintenance.csv")
    assert list(df.columns) == MAINTENANCE_COLUMNS
    assert len(df) == 2
    row = df.set_index("crossing").loc["HOR-22A"]
    assert row["status"] == "warning"
    assert 2.3 < row["robust_max_disp_mm"] < 2.6
    assert row["trend_slope_mm_per_month"] > 0
    assert pd.Timestamp(row["projected_limit_date"]) > pd.Timestamp(row["last_passage_at"])
    alerts = _read(client, "/export/alerts.csv?crossing=HOR-22A")[1]
    assert row["open_alerts"] == alerts["state"].isin(["open", "acknowledged"]).sum()


def test_alert_history_csv(client):
    _, df = _read(client, "/export/alerts.csv")
    assert list(df.columns) == ALERT_COLUMNS
    assert (df["crossing"] == "HOR-22A").any()
    assert pd.to_datetime(df["opened_at"], utc=True, format="ISO8601").notna().all()
    _, ev = _read(client, "/export/alert_events.csv")
    assert (ev["event"] == "opened").sum() == len(df)
