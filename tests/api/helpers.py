"""Helpers of the API tests: small valid passage files and a client wrapper."""

from __future__ import annotations

import gzip
from dataclasses import dataclass

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.config import Settings
from app.db.models import Job, Passage
from app.storage import FilesystemStore

ADMIN_TOKEN = "test-admin-token"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
CODE = "HOR-22A"


def reads_as_admin(client: TestClient) -> TestClient:
    """Reads need a viewer since issue 6: GET/HEAD without an Authorization header get the
    admin token. Writes stay exactly as each test sends them (anonymous stays anonymous)."""

    def add_auth(request) -> None:  # type: ignore[no-untyped-def]
        if request.method in ("GET", "HEAD") and "authorization" not in request.headers:
            request.headers["Authorization"] = ADMIN["Authorization"]

    client.event_hooks = {**client.event_hooks, "request": [add_auth]}
    return client


def passage_csv(
    seconds: float = 1.5,
    fs_hz: float = 2000.0,
    seed: int = 0,
    impacts_s: tuple[float, ...] = (0.3, 0.5, 0.9, 1.1),
    **meta: str,
) -> bytes:
    """A small valid passage: noise plus impact-like bursts at ``impacts_s``, with ``# fs_hz``."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fs_hz)
    t = np.arange(n) / fs_hz
    acc = 0.05 * rng.standard_normal(n)
    for t_imp in impacts_s:
        acc += 8.0 * np.exp(-(((t - t_imp) / 0.002) ** 2)) * np.sin(2 * np.pi * 300 * (t - t_imp))
    lines = [f"# fs_hz: {fs_hz:g}"] + [f"# {k}: {v}" for k, v in meta.items()] + ["acc_g"]
    lines += [f"{v:.6f}" for v in acc]
    return ("\n".join(lines) + "\n").encode()


def one_bogie_csv() -> bytes:
    """A valid file with the two impacts of one bogie: no reference (that needs 3 bogies)."""
    return passage_csv(seed=3, impacts_s=(0.70, 0.76))


def synthetic_npz(
    train: str, speed_mps: float, seed: int, meta: dict[str, str] | None = None
) -> bytes:
    """A simulated passage of ``train`` at ``speed_mps`` as ``.npz`` (no noise)."""
    from app.processing.synthetic import TRAINS, passage_file_bytes, simulate_passage

    passage = simulate_passage(TRAINS[train], speed_mps, seed=seed)
    return passage_file_bytes(passage, fmt="npz", metadata=meta)


@dataclass
class Api:
    client: TestClient
    settings: Settings
    key: str

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}

    @property
    def store(self) -> FilesystemStore:
        return self.client.app.state.store  # type: ignore[attr-defined]

    def upload(self, data: bytes, content_type: str = "text/csv", code: str = CODE, **kw):
        headers = {**self.auth, "Content-Type": content_type, **kw.pop("headers", {})}
        return self.client.post(
            f"/api/v1/crossings/{code}/passages", content=data, headers=headers, **kw
        )

    def counts(self) -> tuple[int, int]:
        """(passages, jobs) rows in the database."""
        with self.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
            return (
                s.scalar(select(func.count(Passage.id))) or 0,
                s.scalar(select(func.count(Job.id))) or 0,
            )

    def assert_nothing_stored(self) -> None:
        assert self.counts() == (0, 0)
        assert self.store.keys() == []
        assert self.store.tmp_files() == []


def gz(data: bytes) -> bytes:
    return gzip.compress(data, mtime=0)
