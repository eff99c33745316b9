"""Job bodies for the worker tests, imported by worker subprocesses (``--handler``).

Every completion also inserts a row into ``test_executions`` in the job's fenced transaction,
so a test can count how many times each job was *completed* (not merely run) and by whom.
Behaviour is configured by environment variables so the test controls the subprocess.
"""

from __future__ import annotations

import os
import signal
import time

from sqlalchemy import text

from app.db.results import store_result
from app.processing.result import PassageResult

EXECUTIONS_DDL = (
    "CREATE TABLE test_executions (job_id INTEGER NOT NULL, passage_id INTEGER NOT NULL, "
    "attempt INTEGER NOT NULL, worker VARCHAR(128) NOT NULL, started_at FLOAT NOT NULL)"
)


def fake_result(passage_id: int) -> PassageResult:
    return PassageResult(
        status="ok",
        reject_reason=None,
        fs_hz=1000.0,
        duration_s=1.0,
        peak_acc_g=5.0,
        algorithm_version="test-1",
        params={"handler": "test"},
        max_disp_mm=float(passage_id),
    )


def _ids(var: str) -> set[int]:
    return {int(x) for x in os.environ.get(var, "").split(",") if x.strip()}


def fast(ctx):
    started = time.time()
    job = ctx.job

    def store(session) -> None:
        session.execute(
            text(
                "INSERT INTO test_executions (job_id, passage_id, attempt, worker, started_at) "
                "VALUES (:j, :p, :a, :w, :t)"
            ),
            {"j": job.id, "p": job.passage_id, "a": job.attempt, "w": ctx.worker_id, "t": started},
        )
        store_result(session, job.passage_id, fake_result(job.passage_id), job_id=job.id)

    return store


def sleepy(ctx):
    """Sleeps ``XM_TEST_SLEEP_S`` seconds (default 1) before storing: kills land mid-job.

    With ``XM_TEST_SELF_STOP=1`` the worker first stops itself (SIGSTOP to its process group:
    the worker and its job process, as in a VM freeze), i.e. it is paused exactly inside the
    job body and never inside a transaction.
    """
    started = time.time()
    if os.environ.get("XM_TEST_SELF_STOP") == "1":
        os.killpg(os.getpgid(0), signal.SIGSTOP)
    time.sleep(float(os.environ.get("XM_TEST_SLEEP_S", "1.0")))
    store = fast(ctx)

    def stamped(session) -> None:
        store(session)
        session.execute(
            text("UPDATE test_executions SET started_at = :t WHERE job_id = :j AND attempt = :a"),
            {"t": started, "j": ctx.job.id, "a": ctx.job.attempt},
        )

    return stamped


def poison(ctx):
    """Raises for passages in ``XM_TEST_RAISE_IDS``, kills the process for ``XM_TEST_CRASH_IDS``."""
    pid = ctx.job.passage_id
    if pid in _ids("XM_TEST_RAISE_IDS"):
        raise RuntimeError(f"poison passage {pid}: the pipeline raised")
    if pid in _ids("XM_TEST_CRASH_IDS"):
        os._exit(3)  # the job process dies on this file (segfault, OOM kill, ...)
    time.sleep(float(os.environ.get("XM_TEST_SLEEP_S", "0")))
    return fast(ctx)


def runaway(ctx):
    """Passages in ``XM_TEST_SPIN_IDS`` loop forever on the CPU, those in ``XM_TEST_HOG_IDS``
    allocate memory without bound (1 MB bytearrays, touched); others are ``fast``."""
    pid = ctx.job.passage_id
    if pid in _ids("XM_TEST_SPIN_IDS"):
        n = 0
        while True:  # a pure-Python busy loop: only a kill ends it
            n += 1
    if pid in _ids("XM_TEST_HOG_IDS"):
        hoard = []
        while True:
            hoard.append(bytearray(b"x" * (1 << 20)))
    return fast(ctx)
