"""Acceptance 7: an acknowledged upload survives the API process being killed right after
the 2xx (kill -9 of a real ``crossmon serve``): the file is in the store with the right
hash and the passage and its job are in the database."""

from __future__ import annotations

import hashlib
import os
import signal

import httpx
from sqlalchemy import select

from app.db import crossings as crossings_repo
from app.db import gateway_keys as keys_repo
from app.db.models import Job, Passage
from app.db.session import make_engine, make_session_factory
from app.storage import FilesystemStore
from tests.api.helpers import CODE, passage_csv
from tests.api.server import serve


def test_acknowledged_upload_survives_kill_9(database_url, tmp_path):
    data_dir = tmp_path / "data"
    engine = make_engine(database_url)
    factory = make_session_factory(engine)
    with factory() as s:
        crossing = crossings_repo.create_crossing(s, CODE)
        _row, key = keys_repo.create_key(s, "gw", [crossing])
        s.commit()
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
