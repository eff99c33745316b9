"""Labelled reference passages through the API, and the worker identifying against them.

SQLite and PostgreSQL (``database_url``). The passages are synthetic trains
(``app.processing.synthetic``): references of two types (X2, freight), unknown X2 passages.
"""

from __future__ import annotations

import datetime as dt
import logging
from types import SimpleNamespace

import pytest
from sqlalchemy import select

import app.config
from app.db import users as users_repo
from app.db.auth_models import AuditEvent
from app.db.results import current_result
from tests.api.helpers import ADMIN, CODE, Api, one_bogie_csv, synthetic_npz
from worker import jobs
from worker.loop import Worker, WorkerConfig

OTHER = "STE-21B"
PASSWORD = "a-long-password-1"
PROBLEM = "application/problem+json"
X2_SPEED, FREIGHT_SPEED, UNKNOWN_SPEED = 42.0, 30.0, 35.0


@pytest.fixture(scope="module")
def files() -> dict[str, bytes]:
    return {
        "x2": synthetic_npz("X2", X2_SPEED, 1),
        "x2_b": synthetic_npz("X2", 47.0, 4),
        "x2_meta": synthetic_npz("X2", 38.0, 5, {"train_type": "X2", "speed_mps": "38.0"}),
        "freight": synthetic_npz("freight", FREIGHT_SPEED, 2),
        "unknown": synthetic_npz("X2", UNKNOWN_SPEED, 7),
        "unknown_2": synthetic_npz("X2", 51.0, 8),
    }


@pytest.fixture
def tok(api: Api) -> dict[str, dict[str, str]]:
    """Authorization headers per role (API tokens of real users), plus the gateway key."""
    headers = {"gateway": api.auth}
    with api.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        for role in ("viewer", "engineer"):
            user = users_repo.create_user(s, role, PASSWORD, role)
            _row, token = users_repo.open_session(
                s, user, kind="api", lifetime=dt.timedelta(hours=1)
            )
            headers[role] = {"Authorization": f"Bearer {token}"}
        s.commit()
    return headers


def _upload(api: Api, data: bytes, code: str = CODE, minute: int = 0) -> int:
    r = api.upload(
        data,
        "application/octet-stream",
        code=code,
        params={"recorded_at": f"2024-05-01T12:{minute:02d}:00Z"},
    )
    assert r.status_code == 202, r.text
    return r.json()["passage_id"]


def _label(api: Api, headers: dict[str, str], code: str = CODE, **body):
    return api.client.post(f"/api/v1/crossings/{code}/references", json=body, headers=headers)


def _refs(api: Api, code: str = CODE, **params) -> list[dict]:
    r = api.client.get(f"/api/v1/crossings/{code}/references", params=params)
    assert r.status_code == 200, r.text
    return r.json()


def _audit(api: Api, action: str) -> list[AuditEvent]:
    with api.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        return list(s.scalars(select(AuditEvent).where(AuditEvent.action == action)))


def _problem(r, status: int, code: str) -> None:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    assert r.json()["code"] == code and r.json()["status"] == status


def test_label_list_deactivate_and_audit(api: Api, tok, files) -> None:
    pid = _upload(api, files["x2"])
    assert _refs(api) == []
    r = _label(api, tok["engineer"], passage_id=pid, train_type="X2", speed_mps=X2_SPEED)
    assert r.status_code == 201, r.text
    ref = r.json()
    assert ref["passage_id"] == pid and ref["crossing_code"] == CODE
    assert (ref["train_type"], ref["train_subtype"], ref["train_class"]) == ("X2", None, "X2/X31")
    assert (ref["speed_mps"], ref["speed_source"]) == (X2_SPEED, "label")
    assert ref["labelled_by"] == "user:engineer" and ref["active"] is True
    assert ref["deactivated_by"] is None and ref["passage_url"] == f"/api/v1/passages/{pid}"
    # A viewer reads the list.
    r = api.client.get(f"/api/v1/crossings/{CODE}/references", headers=tok["viewer"])
    assert r.status_code == 200 and [x["id"] for x in r.json()] == [ref["id"]]
    (event,) = _audit(api, "reference.label")
    assert (event.actor, event.target) == ("user:engineer", f"reference:{ref['id']}")
    assert event.details["passage_id"] == pid and event.details["train_type"] == "X2"

    r = api.client.delete(
        f"/api/v1/crossings/{CODE}/references/{ref['id']}", headers=tok["engineer"]
    )
    assert r.status_code == 200, r.text
    gone = r.json()
    assert gone["active"] is False and gone["deactivated_by"] == "user:engineer"
    assert gone["deactivated_at"] is not None
    assert _refs(api) == []
    assert [x["id"] for x in _refs(api, include_inactive="true")] == [ref["id"]]
    (event,) = _audit(api, "reference.deactivate")
    assert event.target == f"reference:{ref['id']}"
    # Deactivating again changes nothing (and is not audited twice).
    r = api.client.delete(
        f"/api/v1/crossings/{CODE}/references/{ref['id']}", headers=tok["engineer"]
    )
    assert r.status_code == 200 and r.json()["deactivated_at"] == gone["deactivated_at"]
    assert len(_audit(api, "reference.deactivate")) == 1
    # The passage can be labelled again (a new label; the old one stays on record).
    r = _label(
        api,
        tok["engineer"],
        passage_id=pid,
        train_type="X2/X31",
        train_subtype="X2",
        speed_mps=X2_SPEED,
    )
    assert r.status_code == 201, r.text
    assert r.json()["id"] != ref["id"] and r.json()["train_class"] == "X2/X31"
    assert len(_refs(api, include_inactive="true")) == 2 and len(_refs(api)) == 1


def test_role_refusals(api: Api, tok, files) -> None:
    pid = _upload(api, files["x2"])
    body = {"passage_id": pid, "train_type": "X2", "speed_mps": X2_SPEED}
    _problem(_label(api, tok["viewer"], **body), 403, "insufficient_role")
    _problem(_label(api, tok["gateway"], **body), 403, "gateway_key_forbidden")
    _problem(_label(api, {}, **body), 401, "not_authenticated")
    assert _refs(api, include_inactive="true") == [] and _audit(api, "reference.label") == []
    r = _label(api, ADMIN, **body)  # an admin is an engineer too
    assert r.status_code == 201, r.text
    ref_id = r.json()["id"]
    url = f"/api/v1/crossings/{CODE}/references/{ref_id}"
    _problem(api.client.delete(url, headers=tok["viewer"]), 403, "insufficient_role")
    _problem(api.client.delete(url, headers=tok["gateway"]), 403, "gateway_key_forbidden")
    _problem(api.client.delete(url), 401, "not_authenticated")
    _problem(
        api.client.get(f"/api/v1/crossings/{CODE}/references", headers=tok["gateway"]),
        403,
        "gateway_key_forbidden",
    )
    assert [x["active"] for x in _refs(api)] == [True]


def test_label_refusals(api: Api, tok, files) -> None:
    eng = tok["engineer"]
    r = api.client.post("/api/v1/crossings", json={"code": OTHER}, headers=ADMIN)
    assert r.status_code == 201
    pid = _upload(api, files["x2"])
    # The gateway key is scoped to CODE only: upload to OTHER as the admin.
    r = api.client.post(
        f"/api/v1/crossings/{OTHER}/passages",
        content=files["x2_b"],
        headers={**ADMIN, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 202, r.text
    other_pid = r.json()["passage_id"]

    ok = {"train_type": "X2", "speed_mps": X2_SPEED}
    _problem(_label(api, eng, code="NOPE-1", passage_id=pid, **ok), 404, "unknown_crossing")
    _problem(_label(api, eng, passage_id=10**9, **ok), 404, "unknown_passage")
    # A passage of another crossing is refused, for that crossing's code it is accepted.
    _problem(_label(api, eng, passage_id=other_pid, **ok), 409, "wrong_crossing")
    assert _refs(api) == []
    # Body validation.
    for bad in (
        {"passage_id": pid, "train_type": "", "speed_mps": 40.0},
        {"passage_id": pid, "train_type": "X2", "speed_mps": -1.0},
        # a near-zero speed stretched the reference without bound (schemathesis found 5e-324)
        {"passage_id": pid, "train_type": "X2", "speed_mps": 5e-324},
        {"passage_id": pid, "train_type": "X2", "speed_mps": 101.0},
        {"passage_id": pid, "train_type": "X2", "speed_mps": "40"},
        {"passage_id": pid, "train_type": "X2", "speed_mps": 40.0, "extra": 1},
        {"passage_id": pid, "train_type": "X2\n", "speed_mps": 40.0},
        {"train_type": "X2", "speed_mps": 40.0},
    ):
        _problem(_label(api, eng, **bad), 422, "validation_error")
    # No known speed: neither in the request nor in the file.
    _problem(_label(api, eng, passage_id=pid, train_type="X2"), 422, "speed_required")
    # A passage without the bogies a reference needs.
    weak = _upload(api, one_bogie_csv(), minute=5)
    _problem(_label(api, eng, passage_id=weak, **ok), 422, "unusable_reference")
    assert _refs(api, include_inactive="true") == []

    # The speed from the file's metadata.
    meta_pid = _upload(api, files["x2_meta"], minute=6)
    r = _label(api, eng, passage_id=meta_pid, train_type="X2")
    assert r.status_code == 201, r.text
    assert (r.json()["speed_mps"], r.json()["speed_source"]) == (38.0, "file")
    # Labelled twice; the same label in another class.
    _problem(_label(api, eng, passage_id=meta_pid, **ok), 409, "already_labelled")
    _problem(
        _label(api, eng, passage_id=pid, train_type="X2", train_subtype="X2", speed_mps=X2_SPEED),
        409,
        "label_conflict",
    )
    # Raw file gone from the store.
    with api.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        from app.db.models import Passage

        key = s.get(Passage, pid).storage_key
    api.store.path_for(key).unlink()
    _problem(_label(api, eng, passage_id=pid, **ok), 409, "raw_file_missing")
    assert len(_refs(api, include_inactive="true")) == 1
    # Deactivation: unknown id, or an id of another crossing.
    ref_id = _refs(api)[0]["id"]
    _problem(
        api.client.delete(f"/api/v1/crossings/{CODE}/references/{ref_id + 100}", headers=eng),
        404,
        "unknown_reference",
    )
    _problem(
        api.client.delete(f"/api/v1/crossings/{OTHER}/references/{ref_id}", headers=eng),
        404,
        "unknown_reference",
    )
    _problem(api.client.get("/api/v1/crossings/NOPE-1/references"), 404, "unknown_crossing")
    assert [x["active"] for x in _refs(api)] == [True]


def _run_worker(api: Api, caplog) -> None:
    cfg = WorkerConfig(
        database_url=api.settings.database_url,
        store_dir=str(api.settings.effective_store_dir),
        exit_when_idle=True,
        lease_s=60,
        job_timeout_s=0,
        job_memory_mb=0,
    )
    with caplog.at_level(logging.INFO, logger="crossmon.worker"):
        Worker(cfg).run()


def _result(api: Api, pid: int):
    with api.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        return current_result(s, pid)


@pytest.fixture
def worker_settings(api: Api, monkeypatch) -> None:
    """The worker reads the test's settings (its data_dir has no reference directory)."""
    monkeypatch.setattr(app.config, "get_settings", lambda: api.settings)


def test_end_to_end_label_then_identify_and_reprocess(
    api: Api, tok, files, worker_settings, caplog
) -> None:
    eng = tok["engineer"]
    x2, freight = _upload(api, files["x2"], minute=1), _upload(api, files["freight"], minute=2)
    unknown = _upload(api, files["unknown"], minute=3)
    _run_worker(api, caplog)
    before = _result(api, unknown)
    assert before.status == "ok" and before.speed_source == "estimated"
    assert before.train_type is None and before.reference_set_version is None

    for pid, train, speed in ((x2, "X2", X2_SPEED), (freight, "freight", FREIGHT_SPEED)):
        r = _label(api, eng, passage_id=pid, train_type=train, speed_mps=speed)
        assert r.status_code == 201, r.text
    # A passage uploaded after labelling is identified by its first analysis...
    unknown_2 = _upload(api, files["unknown_2"], minute=4)
    # ... and the old ones after reprocessing.
    r = api.client.post(f"/api/v1/crossings/{CODE}:reprocess", headers=eng)
    assert r.status_code == 202 and r.json()["enqueued"] == 3, r.text
    _run_worker(api, caplog)
    for pid, speed in ((unknown, UNKNOWN_SPEED), (unknown_2, 51.0)):
        row = _result(api, pid)
        assert row.status == "ok" and row.speed_source == "identified", row.flags
        # X2 is in the paper's class X2/X31 (not separable here: no X31 references).
        assert row.train_type == "X2/X31" and row.train_subtype is None
        assert row.similarity >= 0.8 and row.similarities["X2"] > row.similarities["freight"]
        assert abs(row.speed_mps - speed) / speed < 0.01
        assert row.reference_set_version
    # The freight reference is identified as freight against the set including itself.
    assert _result(api, freight).train_type == "freight"
    assert _result(api, unknown).reference_set_version == _result(api, x2).reference_set_version


def test_worker_reference_cache_follows_the_labels(api: Api, tok, files, worker_settings) -> None:
    """``worker.jobs._references``: DB labels first (cached until they change), else the
    reference directory."""
    eng = tok["engineer"]
    store_dir = str(api.settings.effective_store_dir)
    ctx = SimpleNamespace(
        resources={},
        config=SimpleNamespace(store_dir=store_dir),
        reading=api.client.app.state.read_session_factory,  # type: ignore[attr-defined]
    )
    assert jobs._references(ctx, CODE) is None  # no labels, no directory
    ref_dir = api.settings.data_dir / "references" / CODE
    ref_dir.mkdir(parents=True)
    labelled_file = synthetic_npz("X2", 44.0, 9, {"train_type": "X2", "speed_mps": "44"})
    (ref_dir / "x2.npz").write_bytes(labelled_file)
    ctx.resources.clear()
    from_dir = jobs._references(ctx, CODE)
    assert from_dir.train_types == ["X2"]

    freight = _upload(api, files["freight"], minute=1)
    r = _label(api, eng, passage_id=freight, train_type="freight", speed_mps=FREIGHT_SPEED)
    ref_id = r.json()["id"]
    first = jobs._references(ctx, CODE)
    assert first.train_types == ["freight"]  # the database labels, not the directory
    assert jobs._references(ctx, CODE) is first  # cached while the labels are unchanged

    x2 = _upload(api, files["x2"], minute=2)
    assert _label(api, eng, passage_id=x2, train_type="X2", speed_mps=X2_SPEED).status_code == 201
    second = jobs._references(ctx, CODE)
    assert second is not first and second.train_types == ["X2", "freight"]
    assert second.version != first.version
    assert {s.source for s in second.segments} >= {f"reference {ref_id} (passage {freight})"}

    r = api.client.delete(f"/api/v1/crossings/{CODE}/references/{ref_id}", headers=eng)
    assert r.status_code == 200
    third = jobs._references(ctx, CODE)
    assert third.train_types == ["X2"] and third.version not in (first.version, second.version)
    # The last label deactivated: back to the directory.
    x2_ref = [x["id"] for x in _refs(api)]
    for rid in x2_ref:
        api.client.delete(f"/api/v1/crossings/{CODE}/references/{rid}", headers=eng)
    assert jobs._references(ctx, CODE) is from_dir
