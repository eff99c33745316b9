"""Start the real ``crossmon serve`` process for tests that need a live server."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str, env: dict[str, str] | None = None, timeout: float = 60) -> str:
    """Run ``crossmon ARGS`` in a subprocess; return stdout (raises on failure)."""
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    if out.returncode != 0:
        raise AssertionError(f"crossmon {' '.join(args)} failed: {out.stderr}\n{out.stdout}")
    return out.stdout


@contextlib.contextmanager
def serve(
    data_dir: Path,
    *,
    workers: int = 0,
    api_workers: int = 1,
    env: dict[str, str] | None = None,
    unset_env: tuple[str, ...] = (),
    timeout: float = 60,
) -> Iterator[tuple[str, subprocess.Popen]]:
    """``crossmon serve`` on a free port; yields (base URL, process); stops it afterwards.

    ``env`` is added to this process's environment, ``unset_env`` names are removed from it.
    """
    port = free_port()
    proc_env = {k: v for k, v in {**os.environ, **(env or {})}.items() if k not in unset_env}
    log = open(data_dir.parent / f"serve-{port}.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(data_dir),
            "--workers",
            str(workers),
            "--api-workers",
            str(api_workers),
            "--no-access-log",
        ],
        env=proc_env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group: the workers die with it
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"serve exited: {Path(log.name).read_text()[-3000:]}")
            try:
                if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"serve not ready: {Path(log.name).read_text()[-3000:]}")
            time.sleep(0.1)
        yield base, proc
    finally:
        if proc.poll() is None or api_workers > 1:  # children may outlive a killed parent
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        log.close()
