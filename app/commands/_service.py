"""Options shared by the service commands (serve, crossings, keys, import).

Every service command honours ``--data-dir`` and ``CROSSMON_DATABASE_URL`` the same way:
``--data-dir`` is exported as ``CROSSMON_DATA_DIR`` before the settings are read, so the
worker processes that ``serve`` spawns (fresh interpreters) see the same configuration.
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sqlalchemy.orm import Session, sessionmaker

    from app.config import Settings


def add_data_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data-dir",
        default=None,
        help="SQLite database and raw file store live here (default ./crossmon-data or "
        "CROSSMON_DATA_DIR); CROSSMON_DATABASE_URL=postgresql+psycopg://... uses PostgreSQL",
    )


def settings_from_args(args: argparse.Namespace, *, migrate: bool = True) -> Settings:
    """Settings of this invocation; applies pending migrations first when ``migrate``."""
    from app.config import Settings, get_settings

    if getattr(args, "data_dir", None):
        os.environ["CROSSMON_DATA_DIR"] = str(args.data_dir)
        get_settings.cache_clear()
    settings = Settings()
    if migrate:
        from app.db.session import upgrade_to_head

        settings.data_dir.mkdir(parents=True, exist_ok=True)
        upgrade_to_head(settings.effective_database_url)
    return settings


def session_factory(settings: Settings) -> sessionmaker[Session]:
    from app.db.session import make_engine, make_session_factory

    return make_session_factory(make_engine(settings.effective_database_url))
