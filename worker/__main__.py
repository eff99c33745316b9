"""``python -m worker``: the same as ``crossmon worker`` (see app/commands/worker.py)."""

from __future__ import annotations

import argparse
import os
import sys
import time


def _given(value: float | None, default: float) -> float:
    return default if value is None else value


def run_from_args(args: argparse.Namespace) -> int:
    """Configure from CLI options (exported as CROSSMON_* so child processes agree) and run."""
    if args.data_dir:
        os.environ["CROSSMON_DATA_DIR"] = str(args.data_dir)
    if args.database_url:
        os.environ["CROSSMON_DATABASE_URL"] = args.database_url
    if args.store_dir:
        os.environ["CROSSMON_STORE_DIR"] = str(args.store_dir)

    from app.config import Settings
    from app.db.session import make_engine, schema_is_current, upgrade_to_head
    from worker.loop import WorkerConfig, configure_logging, log, run_pool

    configure_logging()
    settings = Settings()
    url = settings.effective_database_url
    if args.migrate:
        upgrade_to_head(url)
    engine = make_engine(url)
    deadline = time.monotonic() + args.wait_schema_s
    try:
        while not schema_is_current(engine):
            if time.monotonic() > deadline:
                print(
                    f"crossmon worker: database schema is not at head ({url}); "
                    "run `crossmon db upgrade` (or pass --migrate)",
                    file=sys.stderr,
                )
                return 2
            log.info('{"event":"waiting_for_schema"}')
            time.sleep(1.0)
    finally:
        engine.dispose()

    config = WorkerConfig(
        database_url=url,
        store_dir=str(settings.effective_store_dir),
        handler=args.handler,
        lease_s=args.lease_s if args.lease_s is not None else settings.job_lease_s,
        heartbeat_s=args.heartbeat_s,
        poll_s=args.poll_s,
        retry_base_s=args.retry_base_s,
        retry_cap_s=args.retry_cap_s,
        exit_when_idle=args.exit_when_idle,
        max_jobs=args.max_jobs,
        job_timeout_s=_given(args.job_timeout_s, settings.job_timeout_s),
        job_memory_mb=_given(args.job_memory_mb, settings.job_memory_mb),
    )
    return run_pool(config, args.concurrency)


def main(argv: list[str] | None = None) -> int:
    from app.commands.worker import HELP, add_worker_arguments

    parser = argparse.ArgumentParser(prog="python -m worker", description=HELP)
    add_worker_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
