"""Single-file upload: acceptance, durability, duplicates (acceptance 4)."""

from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor

from sqlalchemy import select

from app.db.models import Job, Passage
from tests.api.helpers import CODE, passage_csv


def test_upload_accepted_then_duplicate(api):
    data = passage_csv(seed=1)
    r = api.upload(data)
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] == "queued" and body["duplicate"] is False
    assert body["status_url"] == f"/api/v1/passages/{body['passage_id']}"
    sha = hashlib.sha256(data).hexdigest()
    assert body["sha256"] == sha
    # Durable and referenced before the answer.
    assert api.store.get(sha) == data
    with api.client.app.state.session_factory() as s:
        p = s.get(Passage, body["passage_id"])
        assert p.storage_key == sha and p.size_bytes == len(data) and p.format == "csv"
        jobs = s.scalars(select(Job).where(Job.passage_id == p.id)).all()
        assert [j.status for j in jobs] == ["queued"]

    again = api.upload(data)
    assert again.status_code == 200
    assert again.json()["duplicate"] is True
    assert again.json()["passage_id"] == body["passage_id"]
    assert api.counts() == (1, 1)

    status = api.client.get(body["status_url"])
    assert status.status_code == 200
    assert status.json()["status"] == "queued"
    assert status.json()["crossing_code"] == CODE
    assert status.json()["metadata"] == {"fs_hz": "2000"}
    assert status.json()["fs_hz"] == 2000.0 and status.json()["duration_s"] == 1.5
    raw = api.client.get(f"{body['status_url']}/raw")
    assert raw.content == data


def test_ten_concurrent_duplicates_make_one_passage_one_job(api):
    data = passage_csv(seed=2)

    def send(_i):
        return api.upload(data)

    with ThreadPoolExecutor(10) as pool:
        responses = list(pool.map(send, range(10)))
    codes = sorted(r.status_code for r in responses)
    assert codes.count(202) == 1 and codes.count(200) == 9, codes
    ids = {r.json()["passage_id"] for r in responses}
    assert len(ids) == 1
    assert sum(r.json()["duplicate"] for r in responses) == 9
    assert api.counts() == (1, 1)
    assert api.store.tmp_files() == []


def test_same_content_other_crossing_is_a_new_passage(api):
    c = api.client
    admin = {"Authorization": "Bearer test-admin-token"}
    assert c.post("/api/v1/crossings", json={"code": "HOR-22B"}, headers=admin).status_code == 201
    key = c.post(
        "/api/v1/keys", json={"name": "gw-2", "crossings": [CODE, "HOR-22B"]}, headers=admin
    ).json()["key"]
    data = passage_csv(seed=3)
    h = {"Authorization": f"Bearer {key}", "Content-Type": "text/csv"}
    a = c.post(f"/api/v1/crossings/{CODE}/passages", content=data, headers=h)
    b = c.post("/api/v1/crossings/HOR-22B/passages", content=data, headers=h)
    assert a.status_code == b.status_code == 202
    assert a.json()["passage_id"] != b.json()["passage_id"]
    assert api.counts() == (2, 2)


def test_fifo_slots_admit_in_arrival_order_and_bound_concurrency():
    import threading
    import time

    from app.api.ingestion import FifoSlots

    slots = FifoSlots(1)
    order: list[int] = []
    slots.acquire()  # held: every thread below has to queue
    threads = []
    for i in range(6):
        t = threading.Thread(target=lambda i=i: (slots.acquire(), order.append(i), slots.release()))
        t.start()
        threads.append(t)
        deadline = time.monotonic() + 5
        while len(slots._waiters) < i + 1:  # wait until it queued before starting the next
            assert time.monotonic() < deadline
            time.sleep(0.001)
    slots.release()
    for t in threads:
        t.join(5)
    assert order == list(range(6))

    two = FifoSlots(2)
    inside = peak = 0
    lock = threading.Lock()

    def work() -> None:
        nonlocal inside, peak
        with two:
            with lock:
                inside += 1
                peak = max(peak, inside)
            time.sleep(0.005)
            with lock:
                inside -= 1

    workers = [threading.Thread(target=work) for _ in range(8)]
    for t in workers:
        t.start()
    for t in workers:
        t.join(5)
    assert peak == 2 and inside == 0
