"""Who uploaded a passage (issue 6): the gateway key or the user is on the passage row
(migration 0005) and in GET /api/v1/passages/{id}; user uploads are also in the audit log,
gateway uploads are not (the row carries the key). SQLite and PostgreSQL."""

from __future__ import annotations

import io
import zipfile

from sqlalchemy import select

from app.db.auth_models import AuditEvent, User
from app.db.models import Passage
from tests.api.helpers import ADMIN, passage_csv
from tests.security.conftest import SCOPED, World

API = "/api/v1"


def _upload(w: World, who: str, data: bytes, **headers: str):
    return w.client.post(
        f"{API}/crossings/{SCOPED}/passages",
        content=data,
        headers={**w.auth(who), "Content-Type": "text/csv", **headers},
    )


def _row(w: World, passage_id: int) -> Passage:
    with w.client.app.state.session_factory() as s:
        return s.get(Passage, passage_id)


def _audit(w: World, action: str) -> list[AuditEvent]:
    with w.client.app.state.session_factory() as s:
        return list(
            s.scalars(select(AuditEvent).where(AuditEvent.action == action).order_by(AuditEvent.id))
        )


def _key_id(w: World, name: str) -> int:
    keys = w.client.get(f"{API}/keys", headers=ADMIN).json()
    return next(k["id"] for k in keys if k["name"] == name)


def test_gateway_upload_records_the_key_not_the_audit_log(world: World) -> None:
    w = world
    r = _upload(w, "gateway", passage_csv(seed=11))
    assert r.status_code == 202, r.text
    pid = r.json()["passage_id"]
    key_id = _key_id(w, "gw")
    row = _row(w, pid)
    assert (row.uploaded_by_key_id, row.uploaded_by_user_id) == (key_id, None)
    out = w.client.get(f"{API}/passages/{pid}", headers=w.auth("viewer")).json()
    assert out["uploaded_by"] == {"kind": "gateway_key", "id": key_id, "name": "gw"}
    assert [e for e in _audit(w, "passage.upload") if e.target == f"passage:{pid}"] == []
    # A duplicate sent later by someone else keeps the first uploader.
    again = _upload(w, "engineer", passage_csv(seed=11))
    assert again.status_code == 200 and again.json()["passage_id"] == pid
    assert _row(w, pid).uploaded_by_key_id == key_id


def test_user_upload_records_the_user_and_is_audited(world: World) -> None:
    w = world
    r = _upload(w, "engineer", passage_csv(seed=12), **{"X-Forwarded-For": "203.0.113.9"})
    assert r.status_code == 202, r.text
    pid = r.json()["passage_id"]
    with w.client.app.state.session_factory() as s:
        engineer_id = s.scalar(select(User.id).where(User.username == "engineer"))
    row = _row(w, pid)
    assert (row.uploaded_by_key_id, row.uploaded_by_user_id) == (None, engineer_id)
    out = w.client.get(f"{API}/passages/{pid}", headers=w.auth("viewer")).json()
    assert out["uploaded_by"] == {"kind": "user", "id": engineer_id, "name": "engineer"}
    events = [e for e in _audit(w, "passage.upload") if e.target == f"passage:{pid}"]
    assert len(events) == 1
    event = events[0]
    assert event.actor == "user:engineer" and event.outcome == "ok"
    assert event.details["crossing"] == SCOPED and event.details["duplicate"] is False
    # No trusted proxies configured: the forwarded address is not believed.
    assert event.ip == "testclient"


def test_browser_upload_records_the_signed_in_user(world: World) -> None:
    w = world
    csrf = w.login("engineer")
    r = w.client.post(
        f"{API}/crossings/{SCOPED}/passages",
        content=passage_csv(seed=13),
        headers={"Content-Type": "text/csv", "X-CSRF-Token": csrf},
    )
    assert r.status_code == 202, r.text
    out = w.client.get(f"{API}/passages/{r.json()['passage_id']}").json()
    assert out["uploaded_by"]["kind"] == "user" and out["uploaded_by"]["name"] == "engineer"


def test_admin_token_upload_has_no_uploader_row_but_is_audited(world: World) -> None:
    w = world  # the world's two passages were uploaded with the admin token
    out = w.client.get(f"{API}/passages/{w.passage_scoped}", headers=w.auth("viewer")).json()
    assert out["uploaded_by"] is None
    events = [e for e in _audit(w, "passage.upload") if e.target == f"passage:{w.passage_scoped}"]
    assert [e.actor for e in events] == ["admin-token"]


def test_batch_upload_by_a_user_is_one_audit_event(world: World) -> None:
    w = world
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("a.csv", passage_csv(seed=21))
        zf.writestr("b.csv", passage_csv(seed=22))
        zf.writestr("bad.csv", b"acc_g\nnot a number\n")
    r = w.client.post(
        f"{API}/crossings/{SCOPED}/passages:batch",
        content=buf.getvalue(),
        headers={**w.auth("engineer"), "Content-Type": "application/zip"},
    )
    assert r.status_code == 200, r.text
    ids = sorted(m["passage_id"] for m in r.json()["results"] if m.get("passage_id"))
    assert len(ids) == 2
    assert all(_row(w, i).uploaded_by_user_id is not None for i in ids)
    (event,) = _audit(w, "passage.upload_batch")
    assert event.actor == "user:engineer" and sorted(event.details["passage_ids"]) == ids
    assert (event.details["accepted"], event.details["rejected"]) == (2, 1)
    # The same archive through a gateway key: stored per passage, not audited.
    r = w.client.post(
        f"{API}/crossings/{SCOPED}/passages:batch",
        content=buf.getvalue(),
        headers={**w.auth("gateway"), "Content-Type": "application/zip"},
    )
    assert r.status_code == 200 and len(_audit(w, "passage.upload_batch")) == 1
