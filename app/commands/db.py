"""``crossmon db upgrade|current``: apply migrations, show the schema revision.

Both honour ``--data-dir`` / ``CROSSMON_DATA_DIR`` and ``--database-url`` /
``CROSSMON_DATABASE_URL`` (default: SQLite ``<data-dir>/crossmon.db``).
"""

from __future__ import annotations

import argparse
import os
import sys

NAME = "db"
HELP = "Database schema: apply migrations (upgrade) or show the revision (current)."


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("upgrade", "current"), help="what to do")
    parser.add_argument("--data-dir", default=None, help="data directory (CROSSMON_DATA_DIR)")
    parser.add_argument("--database-url", default=None, help="overrides CROSSMON_DATABASE_URL")


def _url(args: argparse.Namespace) -> str:
    if args.data_dir:
        os.environ["CROSSMON_DATA_DIR"] = str(args.data_dir)
    if args.database_url:
        os.environ["CROSSMON_DATABASE_URL"] = args.database_url
    from app.config import Settings

    return Settings().effective_database_url


def run(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import DBAPIError

    from app.db.session import current_revisions, head_revisions, make_engine, upgrade_to_head

    url = _url(args)
    shown = make_url_safe(url)
    try:
        if args.action == "upgrade":
            upgrade_to_head(url)
        engine = make_engine(url)
        try:
            current = current_revisions(engine)
        finally:
            engine.dispose()
    except DBAPIError as exc:
        print(f"crossmon db: cannot reach {shown}: {exc.orig}", file=sys.stderr)
        return 1
    heads = head_revisions()
    state = "at head" if current == heads else f"behind (head {', '.join(sorted(heads))})"
    print(f"{shown}: revision {', '.join(sorted(current)) or 'none'} ({state})")
    return 0 if args.action == "current" or current == heads else 1


def make_url_safe(url: str) -> str:
    """The URL with its password hidden, for messages."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)
