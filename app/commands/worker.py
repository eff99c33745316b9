"""``crossmon worker [--concurrency N] [--data-dir DIR]``: standalone job workers.

Runs anywhere that reaches the database (``CROSSMON_DATABASE_URL``, default SQLite under the
data directory) and the raw file store (``CROSSMON_STORE_DIR``, default ``<data-dir>/store``).
Stop with SIGTERM or Ctrl-C: the current job is finished first (a second signal releases it).
"""

from __future__ import annotations

import argparse

NAME = "worker"
HELP = "Run job workers: claim queued passages, analyse them, store the indicators."


def add_worker_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``crossmon worker`` and ``python -m worker``."""
    parser.add_argument("--concurrency", "-c", type=int, default=1, help="worker processes")
    parser.add_argument("--data-dir", default=None, help="data directory (CROSSMON_DATA_DIR)")
    parser.add_argument("--database-url", default=None, help="overrides CROSSMON_DATABASE_URL")
    parser.add_argument("--store-dir", default=None, help="overrides CROSSMON_STORE_DIR")
    parser.add_argument("--lease-s", type=float, default=None, help="job lease, s (default 60)")
    parser.add_argument("--heartbeat-s", type=float, default=None, help="default lease/3, s")
    parser.add_argument("--poll-s", type=float, default=0.5, help="idle wait between claims, s")
    parser.add_argument("--retry-base-s", type=float, default=2.0, help="retry backoff base, s")
    parser.add_argument("--retry-cap-s", type=float, default=600.0, help="retry backoff cap, s")
    parser.add_argument(
        "--job-timeout-s", type=float, default=None,
        help="kill a job after this long, s (CROSSMON_JOB_TIMEOUT_S, default 120; 0: none)",
    )  # fmt: skip
    parser.add_argument(
        "--job-memory-mb", type=int, default=None,
        help="memory limit of the job process, MB (CROSSMON_JOB_MEMORY_MB, default 2048; 0: none)",
    )  # fmt: skip
    parser.add_argument(
        "--exit-when-idle", action="store_true", help="exit once no job is runnable"
    )
    parser.add_argument("--max-jobs", type=int, default=None, help="exit after N jobs (each)")
    parser.add_argument(
        "--migrate", action="store_true", help="apply database migrations before starting"
    )
    parser.add_argument(
        "--wait-schema-s",
        type=float,
        default=60.0,
        help="wait this long for the schema to reach head (another process migrates), s",
    )
    parser.add_argument("--handler", default="worker.jobs:run_job", help=argparse.SUPPRESS)


def configure(parser: argparse.ArgumentParser) -> None:
    add_worker_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from worker.__main__ import run_from_args

    return run_from_args(args)
