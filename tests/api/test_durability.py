"""Acceptance 7: an acknowledged upload survives the API process being killed right after
the 2xx (kill -9 of a real ``crossmon serve``): the file is in the store with the right
hash and the passage and its job are in the database."""

from __future__ import annotations

import hashlib
import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, sessionmaker

from app.db import crossings as crossings_repo
from app.db import gateway_keys as keys_repo
from app.db.models import Job, Passage
from app.db.session import make_engine, make_session_factory
from app.storage import FilesystemStore, content_key
from tests.api.helpers import CODE, passage_csv
from tests.api.server import serve


def _crossing_with_key(database_url: str) -> tuple[Engine, sessionmaker[Session], str]:
    """Engine, session factory and a gateway key for a new crossing ``CODE``."""
    engine = make_engine(database_url)
    factory = make_session_factory(engine)
    with factory() as s:
        crossing = crossings_repo.create_crossing(s, CODE)
        _row, key = keys_repo.create_key(s, "gw", [crossing])
        s.commit()
    return engine, factory, key


def test_acknowledged_upload_survives_kill_9(database_url, tmp_path):
    data_dir = tmp_path / "data"
    engine, factory, key = _crossing_with_key(database_url)
    files = [passage_csv(seed=100 + i) for i in range(3)]
    acked = []
    env = {"CROSSMON_DATABASE_URL": database_url}
    with serve(data_dir, workers=0, env=env) as (base, proc):
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}) as c:
            for data in files:
                r = c.post(
                    f"/api/v1/crossings/{CODE}/passages",
                    content=data,
                    headers={"Content-Type": "text/csv"},
                )
                assert r.status_code == 202, r.text
                acked.append((r.json(), data))
        # Right after the last 2xx: no graceful shutdown, no chance to flush anything.
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)

    store = FilesystemStore(data_dir / "store")
    with factory() as s:
        for body, data in acked:
            sha = hashlib.sha256(data).hexdigest()
            assert body["sha256"] == sha
            assert hashlib.sha256(store.get(sha)).hexdigest() == sha
            p = s.get(Passage, body["passage_id"])
            assert p is not None and p.sha256 == sha and p.storage_key == sha
            jobs = s.scalars(select(Job).where(Job.passage_id == p.id)).all()
            assert [j.status for j in jobs] == ["queued"]
    assert store.tmp_files() == []
    engine.dispose()


def test_two_api_processes_one_database_and_no_orphans(database_url, tmp_path):
    """``serve --api-workers 2``: uploads (new and 8 concurrent duplicates) spread over both
    processes end as one passage and one job each, durable; and ``kill -9`` of serve alone
    (not its process group) stops the API processes too: the port stops answering."""
    data_dir = tmp_path / "data"
    engine, factory, key = _crossing_with_key(database_url)
    files = [passage_csv(seed=200 + i) for i in range(8)]
    sent = files + [files[0]] * 8
    env = {"CROSSMON_DATABASE_URL": database_url, "CROSSMON_UPLOAD_RATE_PER_MINUTE": "0"}
    with serve(data_dir, workers=0, api_workers=2, env=env) as (base, proc):

        def upload(data: bytes) -> httpx.Response:
            # One connection per upload, so that both API processes accept some.
            return httpx.post(
                f"{base}/api/v1/crossings/{CODE}/passages",
                content=data,
                headers={"Authorization": f"Bearer {key}", "Content-Type": "text/csv"},
                timeout=60,
            )

        with ThreadPoolExecutor(8) as pool:
            responses = list(pool.map(upload, sent))
        assert all(r.status_code in (200, 202) for r in responses), [r.text for r in responses]
        by_sha: dict[str, set[int]] = {}
        for r in responses:
            by_sha.setdefault(r.json()["sha256"], set()).add(r.json()["passage_id"])
        assert len(by_sha) == len(files) and all(len(ids) == 1 for ids in by_sha.values())
        assert sum(r.status_code == 202 for r in responses) == len(files)

        os.kill(proc.pid, signal.SIGKILL)  # the supervisor only; its API children remain
        proc.wait(10)
        deadline = time.monotonic() + 20
        while True:
            try:
                httpx.get(f"{base}/healthz", timeout=1)
            except httpx.TransportError:
                break  # nothing listens any more
            assert time.monotonic() < deadline, "API processes outlived crossmon serve"
            time.sleep(0.2)

    store = FilesystemStore(data_dir / "store")
    with factory() as s:
        passages = s.scalars(select(Passage)).all()
        assert sorted(p.sha256 for p in passages) == sorted(content_key(f) for f in files)
        for p in passages:
            assert content_key(store.get(p.storage_key)) == p.sha256
            assert [j.status for j in s.scalars(select(Job).where(Job.passage_id == p.id))] == [
                "queued"
            ]
    assert store.tmp_files() == []
    engine.dispose()
