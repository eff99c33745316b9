"""``crossmon serve``: the API (uvicorn) plus N in-process worker processes, one command.

Applies the migrations, then starts the worker pool (:func:`worker.loop.run_pool`) in a child
process and uvicorn in this one. Stopping the server (Ctrl-C / SIGTERM) stops the workers
gracefully (each finishes its current job). Embedded default: SQLite and the raw file store
under ``./crossmon-data``; ``CROSSMON_DATABASE_URL=postgresql+psycopg://...`` switches to
PostgreSQL, and then more workers can run anywhere with ``crossmon worker``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from typing import Any

from app.commands._service import add_data_dir, settings_from_args

NAME = "serve"
HELP = "Run the API and background workers (SQLite under ./crossmon-data by default)."


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    add_data_dir(parser)
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="worker processes running the analysis (default 1; 0 = API only)",
    )
    parser.add_argument(
        "--api-workers",
        type=int,
        default=1,
        metavar="N",
        help="API (uvicorn) processes (default 1; more use more cores for uploads)",
    )
    parser.add_argument("--log-level", default="info", help="uvicorn log level (default info)")
    parser.add_argument(
        "--access-log",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="log every request (default on)",
    )


_GRACEFUL_SHUTDOWN_S = 10


def _pool_main(config: dict[str, Any], concurrency: int, parent_pid: int) -> None:
    """Child process: the worker pool, stopped when the server process goes away."""
    from worker.loop import WorkerConfig, run_pool

    _exit_with_parent(parent_pid)
    sys.exit(run_pool(WorkerConfig(**config), concurrency))


def _exit_with_parent(
    parent_pid: int, sig: int = signal.SIGTERM, hard_exit_s: float | None = None
) -> None:
    """Signal this process ``sig`` once ``parent_pid`` is gone (a watcher thread); with
    ``hard_exit_s``, end it outright if it is still alive that many seconds later.

    ``kill -9`` of ``crossmon serve`` must not leave its children running: the worker pool
    would keep claiming jobs, and API processes would keep answering on the shared socket.
    An API process's graceful shutdown is bounded by uvicorn's timeout, but nothing bounds a
    shutdown that hangs (a stuck connection or thread), hence the hard exit: an accepted
    upload is durable before its response, so ending the process loses nothing.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os.kill(os.getpid(), sig)
        if hard_exit_s is not None:
            time.sleep(hard_exit_s)
            os._exit(1)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


def api_app() -> Any:
    """App factory of each API process of ``serve --api-workers N`` (N > 1).

    uvicorn's supervisor spawns the processes; each builds its app from the environment that
    :func:`run` exported (migrations already applied, worker pool already started, both by
    the parent, once) and exits by itself if the supervisor is killed.
    """
    from app.main import create_app

    # uvicorn's graceful shutdown is capped at 10 s (timeout_graceful_shutdown in run()).
    _exit_with_parent(os.getppid(), hard_exit_s=_GRACEFUL_SHUTDOWN_S + 2.0)
    return create_app()


def start_workers(settings: Any, concurrency: int) -> Any:
    """Start the worker pool process for ``settings``; returns it (or None for 0)."""
    if concurrency <= 0:
        return None
    import multiprocessing as mp

    config = {
        "database_url": settings.effective_database_url,
        "store_dir": str(settings.effective_store_dir.resolve()),
        "lease_s": settings.job_lease_s,
        "job_timeout_s": settings.job_timeout_s,
        "job_memory_mb": settings.job_memory_mb,
    }
    proc = mp.get_context("spawn").Process(
        target=_pool_main, args=(config, concurrency, os.getpid()), name="crossmon-workers"
    )
    proc.start()
    return proc


def stop_workers(proc: Any, timeout_s: float = 30.0) -> None:
    if proc is None or not proc.is_alive():
        return
    os.kill(proc.pid, signal.SIGTERM)
    proc.join(timeout_s)
    if proc.is_alive():
        proc.kill()
        proc.join(5)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from app.main import create_app

    settings = settings_from_args(args)  # migrations applied here
    os.environ.setdefault("CROSSMON_DATA_DIR", str(settings.data_dir))
    # Several API processes need an import string: each builds its app from the environment
    # (CROSSMON_DATA_DIR was exported above, CROSSMON_DATABASE_URL is inherited).
    app: Any = create_app(settings) if args.api_workers <= 1 else "app.commands.serve:api_app"
    workers = start_workers(settings, args.workers)
    print(
        f"crossmon: API on http://{args.host}:{args.port} (docs /docs, {args.api_workers} API "
        f"process(es)), {args.workers} worker(s), data in {settings.data_dir.resolve()}",
        file=sys.stderr,
        flush=True,
    )
    try:
        uvicorn.run(
            app,
            factory=args.api_workers > 1,
            workers=args.api_workers if args.api_workers > 1 else None,
            host=args.host,
            port=args.port,
            log_level=args.log_level,
            access_log=args.access_log,
            timeout_graceful_shutdown=_GRACEFUL_SHUTDOWN_S,
        )
    finally:
        stop_workers(workers)
    return 0
