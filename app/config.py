"""Settings from the environment (``CROSSMON_`` prefix) or a ``.env`` file."""

from __future__ import annotations

import ipaddress
import os
from functools import lru_cache
from pathlib import Path

from pydantic import field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Runtime settings. ``database_url`` empty means SQLite under ``data_dir``."""

    # Secrets (CROSSMON_ADMIN_TOKEN, CROSSMON_DATABASE_URL with a password) from the
    # environment, .env, or one file per setting in CROSSMON_SECRETS_DIR (docker/k8s secrets:
    # a file named crossmon_admin_token); never from the command line, never logged.
    model_config = SettingsConfigDict(
        env_prefix="CROSSMON_",
        env_file=".env",
        extra="ignore",
        secrets_dir=os.environ.get("CROSSMON_SECRETS_DIR") or None,
    )

    data_dir: Path = Path("crossmon-data")
    database_url: str = ""
    store_dir: Path | None = None  # raw passage files; default <data_dir>/store
    max_upload_bytes: int = 16 * 1024 * 1024
    max_duration_s: float = 120.0
    sensor_range_g: float = 50.0
    job_max_attempts: int = 5
    job_lease_s: float = 60.0
    job_timeout_s: float = 120.0  # a job running longer is killed (counted as an attempt); 0: none
    job_memory_mb: int = 2048  # memory limit (RLIMIT_DATA) of the job process; 0: none
    # Basin stiffness prior (worker): pool the own beta of the crossing's earlier "ok"
    # passages recorded within the window when at least this many exist; 0 disables.
    beta_prior_min_passages: int = 6
    beta_prior_window_days: float = 14.0
    environment: str = "development"  # "production" disables debug conveniences
    admin_token: str = ""  # Bearer token of the admin endpoints until users/roles exist
    max_batch_bytes: int = 256 * 1024 * 1024  # body of one archive upload
    max_batch_members: int = 1000  # files per archive
    max_batch_expanded_bytes: int = 1024 * 1024 * 1024  # total uncompressed archive content
    # Access control and limits (docs: README "Security").
    cookie_secure: bool = True  # Secure flag on the session cookie; false only for plain-HTTP LANs
    session_hours: float = 12.0  # browser sessions expire after this
    login_rate_per_minute: int = 10  # sign-in attempts per IP and per username
    upload_rate_per_minute: int = 1200  # uploads per gateway key and per IP (0: no limit)
    docs_enabled: bool = True  # serve /docs and /openapi.json
    cors_origins: list[str] = []  # browser origins allowed to call the API (closed by default)
    # Reverse proxies (CIDRs, JSON list) whose X-Forwarded-For names the client IP for rate
    # limits and the audit log; empty: trust nobody, the TCP peer is the client.
    trusted_proxies: list[str] = []

    @field_validator("trusted_proxies")
    @classmethod
    def _cidrs(cls, value: list[str]) -> list[str]:
        return [str(ipaddress.ip_network(v.strip(), strict=False)) for v in value]

    @property
    def effective_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'crossmon.db').resolve()}"

    @property
    def effective_store_dir(self) -> Path:
        return self.store_dir if self.store_dir is not None else self.data_dir / "store"


@lru_cache
def get_settings() -> Settings:
    return Settings()
