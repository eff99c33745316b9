"""Crossings, gateway keys, passage status with results, listing with keyset pagination,
reprocess, health, readiness, metrics and the OpenAPI document (SQLite and PostgreSQL)."""

from __future__ import annotations

import datetime as dt

import numpy as np
from sqlalchemy import func, select

from app.db.models import Job, PassageResult
from app.db.results import store_result
from app.processing.result import SIGNATURE_GRID_M, Axle, Bogie
from app.processing.result import PassageResult as CoreResult
from tests.api.helpers import ADMIN, CODE, passage_csv

T0 = dt.datetime(2024, 3, 1, 8, 0, tzinfo=dt.UTC)


def core_result(train_type: str, max_disp_mm: float, version: str = "v-test-1") -> CoreResult:
    return CoreResult(
        status="ok",
        reject_reason=None,
        fs_hz=2000.0,
        duration_s=1.5,
        peak_acc_g=8.0,
        algorithm_version=version,
        params={"method": "robust"},
        speed_mps=40.0,
        speed_source="estimated",
        train_type=train_type,
        cutoff_hz=0.8,
        axles=[Axle(0.3, max_disp_mm * 0.9), Axle(0.5, max_disp_mm)],
        bogies=[Bogie(0.4, max_disp_mm)],
        max_disp_mm=max_disp_mm,
        mean_axle_max_disp_mm=max_disp_mm * 0.95,
        last_bogie_max_disp_mm=max_disp_mm,
        last_bogie_signature_mm=np.linspace(0, 1, SIGNATURE_GRID_M.size),
    )


def upload_series(api, n: int) -> list[int]:
    ids = []
    for i in range(n):
        r = api.upload(
            passage_csv(seed=200 + i),
            params={"recorded_at": (T0 + dt.timedelta(hours=i)).isoformat()},
        )
        assert r.status_code == 202, r.text
        ids.append(r.json()["passage_id"])
    return ids


def finish(api, passage_id: int, train_type: str, disp: float, version: str = "v-test-1"):
    """What a worker does: store the result and mark the job done."""
    with api.client.app.state.session_factory() as s:
        store_result(s, passage_id, core_result(train_type, disp, version))
        for job in s.scalars(select(Job).where(Job.passage_id == passage_id)):
            job.status = "done"
        s.commit()


def test_crossings_crud_and_admin_auth(client):
    c = client
    body = {
        "code": "HOR-22A",
        "name": "Hornsby",
        "design": "EV-60E",
        "rail_pad": "soft",
        "direction": "facing",
        "radius_m": 760,
        "disp_limit_mm": 3.0,
    }
    assert c.post("/api/v1/crossings", json=body).status_code == 401
    assert (
        c.post(
            "/api/v1/crossings", json=body, headers={"Authorization": "Bearer wrong"}
        ).status_code
        == 401
    )
    r = c.post("/api/v1/crossings", json=body, headers=ADMIN)
    assert r.status_code == 201 and r.headers["location"] == "/api/v1/crossings/HOR-22A"
    assert r.json()["rail_pad"] == "soft" and r.json()["disp_limit_mm"] == 3.0
    assert c.post("/api/v1/crossings", json=body, headers=ADMIN).json()["code"] == "crossing_exists"
    bad = c.post(
        "/api/v1/crossings", json={**body, "code": "X", "rail_pad": "jelly"}, headers=ADMIN
    )
    assert bad.status_code == 422 and bad.json()["code"] == "validation_error"
    assert "rail_pad" in bad.json()["detail"]
    assert c.post("/api/v1/crossings", json={"code": "../x"}, headers=ADMIN).status_code == 422
    r = c.patch(
        "/api/v1/crossings/HOR-22A", json={"disp_limit_mm": 2.5, "name": None}, headers=ADMIN
    )
    assert r.status_code == 200, r.text
    assert r.json()["disp_limit_mm"] == 2.5 and r.json()["name"] is None
    assert r.json()["design"] == "EV-60E"  # untouched
    assert (
        c.patch(
            "/api/v1/crossings/HOR-22A", json={"disp_limit_mm": None}, headers=ADMIN
        ).status_code
        == 422
    )
    assert c.patch("/api/v1/crossings/NOPE", json={}, headers=ADMIN).status_code == 404
    assert [x["code"] for x in c.get("/api/v1/crossings").json()] == ["HOR-22A"]
    assert c.get("/api/v1/crossings/HOR-22A").json()["disp_limit_mm"] == 2.5
    assert c.get("/api/v1/crossings/NOPE").json()["code"] == "unknown_crossing"


def test_gateway_keys_shown_once_hashed_scoped_revocable(api):
    c = api.client
    keys = c.get("/api/v1/keys", headers=ADMIN).json()
    assert len(keys) == 1 and "key" not in keys[0] and keys[0]["crossings"] == [CODE]
    assert keys[0]["last_used_at"] is None
    from app.db.models import GatewayKey

    with c.app.state.session_factory() as s:
        row = s.scalars(select(GatewayKey)).one()
        secret = api.key.split("_", 2)[2]
        assert secret not in row.key_hash and row.key_hash.startswith("scrypt$")
    assert api.upload(passage_csv(seed=300)).status_code == 202
    assert c.get("/api/v1/keys", headers=ADMIN).json()[0]["last_used_at"] is not None
    # A gateway key is not an admin token.
    r = c.get("/api/v1/keys", headers=api.auth)
    assert r.status_code == 403 and r.json()["code"] == "gateway_key_forbidden"
    assert (
        c.post("/api/v1/keys", json={"name": "x", "crossings": ["NOPE"]}, headers=ADMIN).status_code
        == 404
    )
    assert (
        c.post("/api/v1/keys", json={"name": "x", "crossings": []}, headers=ADMIN).status_code
        == 422
    )
    r = c.post(f"/api/v1/keys/{keys[0]['id']}:revoke", headers=ADMIN)
    assert r.json()["revoked_at"] is not None
    assert api.upload(passage_csv(seed=301)).status_code == 401
    assert c.post("/api/v1/keys/999:revoke", headers=ADMIN).status_code == 404


def test_passage_status_with_result_and_listing(api):
    c = api.client
    ids = upload_series(api, 7)
    finish(api, ids[1], "X2", 1.2)
    finish(api, ids[2], "freight", 2.9)
    finish(api, ids[4], "X2", 1.4)

    body = c.get(f"/api/v1/passages/{ids[2]}").json()
    assert body["status"] == "done" and body["pending_jobs"] == 0
    res = body["result"]
    assert res["train_type"] == "freight" and res["max_disp_mm"] == 2.9
    assert [a["disp_mm"] for a in res["axles"]] == [2.9 * 0.9, 2.9]
    assert res["bogies"] == [{"t_s": 0.4, "max_disp_mm": 2.9}]
    assert len(res["last_bogie_signature_mm"]) == SIGNATURE_GRID_M.size
    assert body["links"]["raw"] == f"/api/v1/passages/{ids[2]}/raw"
    queued = c.get(f"/api/v1/passages/{ids[0]}").json()
    assert queued["status"] == "queued" and queued["result"] is None
    assert queued["pending_jobs"] == 1
    assert c.get("/api/v1/passages/99999").json()["code"] == "unknown_passage"
    assert c.get("/api/v1/passages/abc").status_code == 422

    url = f"/api/v1/crossings/{CODE}/passages"
    # Newest first, pages of 3 through an opaque cursor.
    seen, cursor = [], None
    while True:
        page = c.get(url, params={"limit": 3, **({"cursor": cursor} if cursor else {})}).json()
        seen += [p["id"] for p in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == ids[::-1]
    only_x2 = c.get(url, params={"train_type": "X2"}).json()["items"]
    assert [p["id"] for p in only_x2] == [ids[4], ids[1]]
    assert only_x2[0]["max_disp_mm"] == 1.4
    done = c.get(url, params={"status": "done"}).json()["items"]
    assert {p["id"] for p in done} == {ids[1], ids[2], ids[4]}
    window = c.get(
        url,
        params={
            "from": (T0 + dt.timedelta(hours=2)).isoformat(),
            "to": (T0 + dt.timedelta(hours=5)).isoformat(),
        },
    ).json()
    assert [p["id"] for p in window["items"]] == [ids[4], ids[3], ids[2]]
    assert c.get(url, params={"cursor": "garbage"}).json()["code"] == "bad_cursor"
    assert c.get(url, params={"status": "nonsense"}).status_code == 422
    assert c.get("/api/v1/crossings/NOPE/passages").status_code == 404


def test_reprocess_enqueues_again_and_keeps_old_results(api):
    c = api.client
    ids = upload_series(api, 3)
    for pid in ids[:2]:
        finish(api, pid, "X2", 1.0)
    assert c.post(f"/api/v1/crossings/{CODE}:reprocess").status_code == 401
    r = c.post(f"/api/v1/crossings/{CODE}:reprocess", headers=ADMIN)
    assert r.status_code == 202, r.text
    # The third passage still has its first job queued: not enqueued twice.
    assert r.json() == {"crossing_code": CODE, "enqueued": 2, "skipped": 1}
    body = c.get(f"/api/v1/passages/{ids[0]}").json()
    assert body["pending_jobs"] == 1
    assert body["result"]["max_disp_mm"] == 1.0  # old result readable meanwhile
    finish(api, ids[0], "X2", 1.7, version="v-test-2")
    body = c.get(f"/api/v1/passages/{ids[0]}").json()
    assert body["result"]["algorithm_version"] == "v-test-2"
    assert body["result"]["max_disp_mm"] == 1.7
    with c.app.state.session_factory() as s:
        assert s.scalar(select(func.count(PassageResult.id))) == 3  # both versions kept
    assert c.post("/api/v1/crossings/NOPE:reprocess", headers=ADMIN).status_code == 404


def test_health_ready_metrics(api):
    c = api.client
    assert c.get("/healthz").json() == {"status": "ok"}
    ready = c.get("/readyz")
    assert ready.status_code == 200 and ready.json()["migrations_at_head"] is True
    ids = upload_series(api, 2)
    finish(api, ids[0], "X2", 1.0)
    text = c.get("/metrics").text
    assert c.get("/metrics").headers["content-type"].startswith("text/plain")
    assert 'crossmon_jobs{status="queued"} 1' in text
    assert 'crossmon_jobs{status="done"} 1' in text
    assert "crossmon_jobs_processed_total 1" in text
    assert 'crossmon_passages{status="done"} 1' in text
    assert "# TYPE crossmon_jobs gauge" in text


def test_readyz_reports_unmigrated_database(tmp_path):
    from fastapi.testclient import TestClient

    from app.config import Settings
    from app.main import create_app

    app = create_app(Settings(data_dir=tmp_path, database_url=f"sqlite:///{tmp_path}/empty.db"))
    with TestClient(app) as c:
        r = c.get("/readyz")
        assert r.status_code == 503
        assert r.json()["database"] is True and r.json()["migrations_at_head"] is False
    app = create_app(
        Settings(
            data_dir=tmp_path,
            database_url="postgresql+psycopg://nobody@127.0.0.1:1/none?connect_timeout=1",
        )
    )
    with TestClient(app) as c:
        r = c.get("/readyz")
        assert r.status_code == 503 and r.json()["database"] is False


def test_openapi_document(client):
    spec = client.get("/openapi.json").json()
    assert spec["components"]["schemas"]["Problem"]["properties"]["code"]
    upload = spec["paths"]["/api/v1/crossings/{code}/passages"]["post"]
    assert {"text/csv", "application/gzip", "multipart/form-data"} <= set(
        upload["requestBody"]["content"]
    )
    assert {"202", "200", "401", "403", "404", "413", "415", "422"} <= set(upload["responses"])
    assert "/api/v1/crossings/{code}/passages:batch" in spec["paths"]
    assert client.get("/docs").status_code == 200


def test_wrong_methods_are_405_with_the_full_allow_header(client):
    r = client.delete("/api/v1/crossings")
    assert r.status_code == 405 and r.json()["code"] == "method_not_allowed"
    assert r.headers["allow"] == "GET, POST"
    r = client.patch("/api/v1/crossings/HOR-22A:reprocess", json={})
    assert r.status_code == 405 and r.headers["allow"] == "POST"
    r = client.put("/api/v1/crossings/HOR-22A")
    assert r.status_code == 405 and r.headers["allow"] == "GET, PATCH"
