"""Worker-test helpers: real worker subprocesses, their JSON logs, a throwaway PG cluster."""

from __future__ import annotations

import contextlib
import json
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
# job_handlers and workerkit are imported by name, here and by the worker subprocesses.
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from job_handlers import EXECUTIONS_DDL  # noqa: E402

PG_BIN = Path("/usr/lib/postgresql/15/bin")


from workerkit import wait_for  # noqa: E402,F401  (re-exported for the tests)


@dataclass
class WorkerProc:
    proc: subprocess.Popen
    log_path: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log_path.read_text(errors="replace").splitlines():
            with contextlib.suppress(ValueError):
                obj = json.loads(line)
                if isinstance(obj, dict):
                    out.append(obj)
        return out

    def job_events(self, **match: Any) -> list[dict[str, Any]]:
        return [
            e
            for e in self.events()
            if e.get("event") == "job" and all(e.get(k) == v for k, v in match.items())
        ]

    def stop(self, timeout: float = 20) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            code = None
        # Whatever happened, nothing of this worker (pool children included) may outlive it.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        return code if code is not None else self.proc.wait()


@pytest.fixture
def spawn_worker(tmp_path: Path) -> Iterator[Callable[..., WorkerProc]]:
    """``spawn_worker(url, handler="fast", lease_s=.., env={..}, extra=[...])``: start
    ``python -m worker`` as a real process; all are stopped at teardown."""
    procs: list[WorkerProc] = []

    def spawn(
        url: str,
        handler: str = "fast",
        *,
        lease_s: float = 5.0,
        heartbeat_s: float | None = None,
        concurrency: int = 1,
        env: dict[str, str] | None = None,
        extra: list[str] | None = None,
    ) -> WorkerProc:
        log_path = tmp_path / f"worker-{len(procs)}.log"
        cmd = [
            sys.executable, "-m", "worker",
            "--database-url", url,
            "--store-dir", str(tmp_path / "store"),
            "--handler", f"job_handlers:{handler}",
            "--lease-s", str(lease_s),
            "--poll-s", "0.05",
            "--retry-base-s", "0.05",
            "--retry-cap-s", "0.2",
            "--concurrency", str(concurrency),
        ]  # fmt: skip
        if heartbeat_s is not None:
            cmd += ["--heartbeat-s", str(heartbeat_s)]
        cmd += extra or []
        full_env = {**os.environ, **(env or {})}
        full_env["PYTHONPATH"] = os.pathsep.join(
            [str(HERE), str(REPO), full_env.get("PYTHONPATH", "")]
        )
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                cmd,
                cwd=REPO,
                env=full_env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: teardown kills pool children
            )
        wp = WorkerProc(proc, log_path)
        procs.append(wp)
        return wp

    yield spawn
    for wp in procs:
        wp.stop()


@pytest.fixture
def executions(engine) -> Callable[[], list[Any]]:
    """Create ``test_executions``; return a function listing its rows."""
    with engine.begin() as conn:
        conn.execute(text(EXECUTIONS_DDL))

    def rows() -> list[Any]:
        with engine.connect() as conn:
            return conn.execute(
                text("SELECT job_id, passage_id, attempt, worker, started_at FROM test_executions")
            ).all()

    return rows


# ------------------------------------------------------------ a throwaway PostgreSQL cluster


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Cluster:
    """A private PostgreSQL server (initdb + pg_ctl, run as user postgres) on a free port."""

    base: Path
    port: int

    @property
    def admin_url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def url(self, db: str) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{db}"

    def _pg_ctl(self, *args: str) -> None:
        subprocess.run(
            [str(PG_BIN / "pg_ctl"), "-D", str(self.base / "data"), *args],
            check=True, user="postgres", capture_output=True, timeout=60,
        )  # fmt: skip

    def start(self) -> None:
        opts = (
            f"-p {self.port} -k {self.base} -c listen_addresses=127.0.0.1 "
            "-c fsync=off -c synchronous_commit=off -c full_page_writes=off"
        )
        self._pg_ctl("-o", opts, "-l", str(self.base / "server.log"), "-w", "start")

    def stop(self, mode: str = "fast") -> None:
        self._pg_ctl("-m", mode, "-w", "stop")

    def create_database(self, name: str) -> str:
        import psycopg

        with psycopg.connect(
            f"host=127.0.0.1 port={self.port} user=postgres dbname=postgres", autocommit=True
        ) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)


@pytest.fixture
def pg_cluster() -> Iterator[Cluster]:
    if not (PG_BIN / "initdb").exists():
        pytest.skip("PostgreSQL server binaries not installed")
    if os.geteuid() != 0:
        pytest.skip("needs root to run the throwaway cluster as user postgres")
    base = Path(tempfile.mkdtemp(prefix="crossmon-pg-"))
    pw = pwd.getpwnam("postgres")
    os.chown(base, pw.pw_uid, pw.pw_gid)
    subprocess.run(
        [str(PG_BIN / "initdb"), "-D", str(base / "data"), "-U", "postgres", "-A", "trust",
         "--no-sync", "-E", "UTF8"],
        check=True, user="postgres", capture_output=True, timeout=120,
    )  # fmt: skip
    cluster = Cluster(base, _free_port())
    cluster.start()
    try:
        yield cluster
    finally:
        with contextlib.suppress(Exception):
            cluster.stop("immediate")
        shutil.rmtree(base, ignore_errors=True)
