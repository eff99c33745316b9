"""The analyse job builds the basin beta prior from the crossing's earlier analysed passages."""

from __future__ import annotations

import datetime as dt
import logging

import pytest
from sqlalchemy import select

from app.config import get_settings
from app.db.models import Crossing, Passage
from app.db.queue import enqueue
from app.db.results import current_result
from app.processing.basin import pool_beta
from app.storage import FilesystemStore
from worker.loop import Worker, WorkerConfig

T0 = dt.datetime(2024, 6, 1, 8, tzinfo=dt.UTC)


@pytest.fixture(scope="module")
def files() -> list[bytes]:
    """Small noisy passages (one car, ~0.05 s to analyse each), all different files."""
    from app.processing.synthetic import NoiseParams, passage_file_bytes, simulate_passage

    return [
        passage_file_bytes(
            simulate_passage("regional", 33.0 + i, noise=NoiseParams(), cars=1, seed=40 + i),
            fmt="npz",
        )
        for i in range(9)
    ]


def _ingest(factory, store: FilesystemStore, data: bytes, code: str, at: dt.datetime) -> int:
    key = store.put(data)
    with factory() as s, s.begin():
        crossing = s.scalar(select(Crossing).where(Crossing.code == code))
        if crossing is None:
            crossing = Crossing(code=code, design="EV-60E")
            s.add(crossing)
            s.flush()
        p = Passage(
            crossing_id=crossing.id, recorded_at=at, sha256=key, size_bytes=len(data),
            format="npz", storage_key=key,
        )  # fmt: skip
        s.add(p)
        s.flush()
        enqueue(s, p.id, max_attempts=2)
        return p.id


def _run(database_url: str, store_dir, caplog) -> None:
    cfg = WorkerConfig(
        database_url=database_url, store_dir=str(store_dir), exit_when_idle=True, lease_s=60
    )
    cfg.job_timeout_s, cfg.job_memory_mb = 0, 0  # in this process: the test's settings apply
    with caplog.at_level(logging.INFO, logger="crossmon.worker"):
        Worker(cfg).run()


def _params(factory, pid: int) -> dict:
    with factory() as s:
        row = current_result(s, pid)
        assert row is not None and row.status == "ok", (pid, row and row.reject_reason)
        return dict(row.params)


@pytest.fixture
def prior_settings(monkeypatch):
    monkeypatch.setenv("CROSSMON_BETA_PRIOR_MIN_PASSAGES", "6")
    monkeypatch.setenv("CROSSMON_BETA_PRIOR_WINDOW_DAYS", "14")
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_prior_from_six_earlier_passages_of_the_crossing_in_the_window(
    database_url, session_factory, tmp_path, files, caplog, prior_settings
):
    store = FilesystemStore(tmp_path / "store")
    f = session_factory
    old = _ingest(f, store, files[0], "A", T0 - dt.timedelta(days=20))  # outside the window
    other = _ingest(f, store, files[1], "B", T0 + dt.timedelta(minutes=30))  # another crossing
    five = [_ingest(f, store, files[2 + i], "A", T0 + dt.timedelta(hours=i)) for i in range(5)]
    _run(database_url, tmp_path / "store", caplog)
    for pid in [old, other, *five]:  # each had fewer than 6 earlier passages: no prior
        p = _params(f, pid)
        assert "basin_beta_prior" not in p
        assert p["basin_beta_own_per_m"] == p["basin_beta_per_m"] > 0
        assert p["basin_beta_std_per_m"] > 0

    # 7 analysed passages exist before this one, but only 5 of crossing A in the window.
    sixth = _ingest(f, store, files[7], "A", T0 + dt.timedelta(hours=10))
    _run(database_url, tmp_path / "store", caplog)
    assert "basin_beta_prior" not in _params(f, sixth)

    # Now 6 (the five and the sixth): the prior is their pooled own betas, newest first.
    nxt = _ingest(f, store, files[8], "A", T0 + dt.timedelta(hours=11))
    _run(database_url, tmp_path / "store", caplog)
    p = _params(f, nxt)
    earlier = [_params(f, pid) for pid in [sixth, *five[::-1]]]
    expected = pool_beta(
        [e["basin_beta_own_per_m"] for e in earlier], [e["basin_beta_std_per_m"] for e in earlier]
    )
    assert p["basin_beta_prior"] == pytest.approx(list(expected), rel=1e-12)
    assert len({e["basin_beta_own_per_m"] for e in earlier}) > 1  # a real pool, not one value
    assert p["basin_beta_own_per_m"] > 0 and p["basin_beta_per_m"] > 0
