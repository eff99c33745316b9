"""The real analyse job: stored file -> read_passage -> analyse_passage -> results + hooks."""

from __future__ import annotations

import datetime as dt
import logging

import pytest
from sqlalchemy import select

from app.db import results as results_mod
from app.db.models import Crossing, Job, Passage
from app.db.queue import enqueue
from app.db.results import current_result
from app.storage import FilesystemStore
from worker.loop import Worker, WorkerConfig


@pytest.fixture(scope="module")
def passage_bytes() -> bytes:
    from app.processing.synthetic import TRAINS, passage_file_bytes, simulate_passage

    return passage_file_bytes(simulate_passage(TRAINS["regional"], 30.0, seed=3), fmt="npz")


def _ingest(factory, store: FilesystemStore, data: bytes, *, code: str = "HOR-22A") -> int:
    key = store.put(data)
    with factory() as s, s.begin():
        crossing = Crossing(code=code, design="EV-60E")
        s.add(crossing)
        s.flush()
        p = Passage(
            crossing_id=crossing.id,
            recorded_at=dt.datetime(2024, 5, 1, 12, tzinfo=dt.UTC),
            sha256=key,
            size_bytes=len(data),
            format="npz",
            storage_key=key,
        )
        s.add(p)
        s.flush()
        enqueue(s, p.id, max_attempts=2)
        return p.id


def _run_worker(database_url: str, store_dir, caplog, *, limits: bool = True) -> list[str]:
    """Run a worker until idle. ``limits=False`` runs jobs in this process (no executor), so
    the test sees the hooks' side effects and the job's log records."""
    cfg = WorkerConfig(
        database_url=database_url, store_dir=str(store_dir), exit_when_idle=True, lease_s=60
    )
    if not limits:
        cfg.job_timeout_s, cfg.job_memory_mb = 0, 0
    with caplog.at_level(logging.INFO, logger="crossmon.worker"):
        Worker(cfg).run()
    return [r.getMessage() for r in caplog.records if r.name == "crossmon.worker"]


def test_analyse_job_stores_indicators_and_runs_hooks(
    database_url, session_factory, tmp_path, passage_bytes, caplog, monkeypatch
):
    store = FilesystemStore(tmp_path / "store")
    pid = _ingest(session_factory, store, passage_bytes)
    seen: list[tuple[int, int]] = []

    def hook(session, passage, row) -> None:
        seen.append((passage.id, row.passage_id))

    def broken(session, passage, row) -> None:
        raise RuntimeError("alert rule bug")

    monkeypatch.setattr(results_mod, "after_result_hooks", [hook, broken])
    lines = _run_worker(database_url, tmp_path / "store", caplog, limits=False)

    with session_factory() as s:
        job = s.scalar(select(Job))
        passage = s.get(Passage, pid)
        row = current_result(s, pid)
    assert job.status == "done" and job.attempts == 1
    assert passage.status == "done"  # a clean synthetic passage: accepted and analysed
    assert row is not None and row.status == "ok"
    assert row.algorithm_version == passage.algorithm_version
    assert row.max_disp_mm is not None and row.max_disp_mm > 0
    assert row.axle_count == len(row.axles) > 0
    assert row.last_bogie_signature_mm is not None
    assert seen == [(pid, pid)]  # the hook ran once, in the job's transaction
    # A failing hook is rolled back alone and logged; the result is kept.
    assert any("after-result hook failed" in m for m in lines)
    job_lines = [m for m in lines if '"event":"job"' in m]
    assert len(job_lines) == 1 and '"status":"done"' in job_lines[0]
    assert f'"passage_id":{pid}' in job_lines[0] and '"seconds":' in job_lines[0]


def test_analyse_job_under_the_default_limits(
    database_url, session_factory, tmp_path, passage_bytes, caplog
):
    """The same job in the forked executor (120 s, 2048 MB): stored like in-process."""
    store = FilesystemStore(tmp_path / "store")
    pid = _ingest(session_factory, store, passage_bytes)
    lines = _run_worker(database_url, tmp_path / "store", caplog)
    with session_factory() as s:
        job = s.scalar(select(Job))
        row = current_result(s, pid)
        assert (job.status, job.attempts, job.last_error) == ("done", 1, None)
        assert s.get(Passage, pid).status == "done"
    assert row is not None and row.status == "ok" and row.max_disp_mm > 0
    assert any('"event":"executor_started"' in m for m in lines)
    (job_line,) = [m for m in lines if '"event":"job"' in m]
    assert '"status":"done"' in job_line


def test_missing_raw_file_is_dead_at_once(database_url, session_factory, tmp_path, caplog):
    store = FilesystemStore(tmp_path / "store")
    pid = _ingest(session_factory, store, b"x,y\n1,2\n")
    store.path_for(store.put(b"x,y\n1,2\n")).unlink()  # the file vanished from the store
    _run_worker(database_url, tmp_path / "store", caplog)
    with session_factory() as s:
        job = s.scalar(select(Job))
        assert (job.status, job.attempts) == ("dead", 1)
        assert "missing from the store" in job.last_error
        assert s.get(Passage, pid).status == "failed"


def test_unknown_job_kind_is_dead_at_once(database_url, session_factory, tmp_path, caplog):
    from sqlalchemy import update

    store = FilesystemStore(tmp_path / "store")
    _ingest(session_factory, store, b"x")
    with session_factory() as s, s.begin():
        s.execute(update(Job).values(kind="frobnicate"))
    _run_worker(database_url, tmp_path / "store", caplog)
    with session_factory() as s:
        job = s.scalar(select(Job))
        assert (job.status, job.attempts) == ("dead", 1)
        assert "unknown job kind 'frobnicate'" in job.last_error


@pytest.mark.postgres
@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)  # SQLite: no VARCHAR limit
def test_non_transient_store_error_fails_the_attempt(
    database_url, session_factory, tmp_path, caplog, monkeypatch
):
    """A database error that is not an outage (here a value too long for its column) is a
    failed attempt with the error kept, not an endless retry."""
    import worker.jobs as jobs
    from app.processing.result import PassageResult

    store = FilesystemStore(tmp_path / "store")
    _ingest(session_factory, store, b"x")

    def bad(ctx):
        res = PassageResult(
            status="ok", reject_reason=None, fs_hz=1.0, duration_s=1.0, peak_acc_g=1.0,
            algorithm_version="v" * 500, params={},
        )  # fmt: skip

        def store_fn(session) -> None:
            results_mod.store_result(session, ctx.job.passage_id, res, job_id=ctx.job.id)

        return store_fn

    monkeypatch.setitem(jobs.HANDLERS, "analyse", bad)
    _run_worker(database_url, tmp_path / "store", caplog)
    with session_factory() as s:
        job = s.scalar(select(Job))
    assert job.status == "queued" and job.attempts == 1  # retried later with backoff
    assert "StringDataRightTruncation" in job.last_error or "too long" in job.last_error
