"""Response time of the crossing-page data endpoints with 100 000 passages in the database.

    python bench/dashboard.py                 # SQLite (temp file) and PostgreSQL (127.0.0.1)
    python bench/dashboard.py --backend sqlite --passages 100000 --repeat 30

Fills a fresh database (schema by Alembic) with the paper's data-set size: 8 crossings x
110 days, ~114 passages per crossing per day, every one with a current result and a
last-bogie signature (float32 on the 161-point grid), ~8 % rejected. Then times, through the
real ASGI app (``fastapi.testclient``, so routing, SQL, analytics, plotly JSON and
serialisation are all in), for one crossing over its 110 days:

    trend     /data/crossings/{code}/trend?indicator=max_disp_mm   target p95 < 300 ms
    band      /data/crossings/{code}/band                          target p95 < 500 ms
    summary   /data/crossings/{code}/summary
    overview  /                                                    (all 8 crossings)

Prints p50 / p95 / max in ms per endpoint and backend. Not a test: a figure to look at.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import statistics
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

CODES = ["HOR-21A", "HOR-21B", "HOR-22A", "HOR-22B", "STE-21A", "STE-21B", "STE-31A", "STE-32B"]
PG_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"


def fill(url: str, n_passages: int, days: int = 110, seed: int = 0) -> None:
    """Bulk-insert crossings, passages and current results (fast path, not the worker)."""
    from sqlalchemy import insert

    from app.db.models import Crossing, Passage, PassageResult
    from app.db.session import make_engine
    from app.processing.result import SIGNATURE_GRID_M

    rng = np.random.default_rng(seed)
    engine = make_engine(url)
    g = SIGNATURE_GRID_M
    base_sig = np.exp(-((g - 1.2) ** 2) / 0.5) + np.exp(-((g + 1.2) ** 2) / 0.5)
    end = dt.datetime(2018, 1, 24, tzinfo=dt.UTC)
    start = end - dt.timedelta(days=days)
    per = n_passages // len(CODES)
    types = np.array(["X2", "X31", "regional", "freight", None], dtype=object)
    with engine.begin() as conn:
        ids = []
        for code in CODES:
            r = conn.execute(
                insert(Crossing).returning(Crossing.id),
                [
                    {
                        "code": code,
                        "name": code,
                        "design": "EV-60E",
                        "rail_pad": "soft",
                        "direction": "facing",
                        "disp_limit_mm": 3.0,
                        "created_at": start,
                    }
                ],
            )
            ids.append(r.scalar_one())
    pid = 0
    now = dt.datetime.now(dt.UTC)
    for cid, code in zip(ids, CODES, strict=True):
        secs = np.sort(rng.uniform(0, days * 86400.0, per))
        disp = 1.0 + 0.8 * secs / (days * 86400.0) + rng.normal(0, 0.15, per)
        rejected = rng.random(per) < 0.08
        chunk = 5000
        for a in range(0, per, chunk):
            b = min(per, a + chunk)
            prow, rrow = [], []
            for i in range(a, b):
                pid += 1
                t = start + dt.timedelta(seconds=float(secs[i]))
                h = hashlib.sha256(f"{code}-{i}".encode()).hexdigest()
                status = "rejected" if rejected[i] else "done"
                prow.append(
                    {
                        "id": pid,
                        "crossing_id": cid,
                        "recorded_at": t,
                        "received_at": now,
                        "sha256": h,
                        "size_bytes": 800_000,
                        "format": "npz",
                        "storage_key": h,
                        "status": status,
                        "reject_reason": "clipped: 50 g" if rejected[i] else None,
                        "algorithm_version": "bench",
                        "fs_hz": 20000.0,
                        "duration_s": 6.0,
                        "updated_at": now,
                    }
                )
                ok = not rejected[i]
                sig = (base_sig * disp[i] / 1.0).astype("<f4").tobytes() if ok else None
                rrow.append(
                    {
                        "passage_id": pid,
                        "algorithm_version": "bench",
                        "is_current": True,
                        "created_at": now,
                        "status": "ok" if ok else "rejected",
                        "reject_reason": None if ok else "clipped: 50 g",
                        "fs_hz": 20000.0,
                        "duration_s": 6.0,
                        "peak_acc_g": float(10 + 5 * rng.random()),
                        "speed_mps": float(rng.uniform(20, 50)),
                        "train_type": types[i % 5] if ok else None,
                        "max_disp_mm": float(disp[i]) if ok else None,
                        "band_rms_mm": float(0.03 + 0.005 * rng.random()) if ok else None,
                        "cutoff_hz": 0.8,
                        "axle_count": 8,
                        "bogie_count": 4,
                        "flags": [],
                        "params": {},
                        "axles": [],
                        "bogies": [],
                        "last_bogie_signature": sig,
                    }
                )
            with engine.begin() as conn:
                conn.execute(insert(Passage), prow)
                conn.execute(insert(PassageResult), rrow)
    if engine.dialect.name == "postgresql":
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.exec_driver_sql("VACUUM ANALYZE")
    else:
        with engine.begin() as conn:
            conn.exec_driver_sql("ANALYZE")
    engine.dispose()


def time_endpoints(
    url: str, repeat: int, data_dir: Path
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall-clock and CPU milliseconds per request (CPU of this process: app + client; on
    PostgreSQL the server's own CPU is not in it). On a busy shared machine the wall clock
    measures the machine, the CPU time measures the code."""
    from fastapi.testclient import TestClient

    from app.config import Settings
    from app.db.alerts_hook import on_result_stored
    from app.db.session import make_engine, make_session_factory
    from app.main import create_app

    # Alert state as the worker would have left it (one evaluation per crossing).
    eng = make_engine(url)
    f = make_session_factory(eng)
    from sqlalchemy import func, select

    from app.db.models import Passage

    with f() as s, s.begin():
        for cid in range(1, len(CODES) + 1):
            last = s.scalar(select(func.max(Passage.id)).where(Passage.crossing_id == cid))
            on_result_stored(s, last)
    eng.dispose()

    # Reads need a viewer (issue 6): the admin token as Bearer (no database lookup per request).
    app = create_app(Settings(data_dir=data_dir, database_url=url, admin_token="bench-token"))
    code = CODES[2]
    urls = {
        "trend": f"/data/crossings/{code}/trend?indicator=max_disp_mm",
        "band": f"/data/crossings/{code}/band",
        "summary": f"/data/crossings/{code}/summary",
        "overview": "/",
    }
    out: dict[str, list[float]] = {k: [] for k in urls}
    cpu: dict[str, list[float]] = {k: [] for k in urls}
    with TestClient(app, headers={"Authorization": "Bearer bench-token"}) as client:
        for u in urls.values():
            r = client.get(u)  # warm-up (imports, plans, caches)
            assert r.status_code == 200, (u, r.status_code, r.text[:300])
        for _ in range(repeat):
            for k, u in urls.items():
                c0, t0 = time.process_time(), time.perf_counter()
                r = client.get(u)
                out[k].append((time.perf_counter() - t0) * 1000.0)
                cpu[k].append((time.process_time() - c0) * 1000.0)
                assert r.status_code == 200
    return out, cpu


def _p95(v: list[float]) -> float:
    v = sorted(v)
    return v[min(len(v) - 1, round(0.95 * (len(v) - 1)))]


def report(
    backend: str, n: int, fill_s: float, res: dict[str, list[float]], cpu: dict[str, list[float]]
) -> None:
    import os

    targets = {"trend": 300.0, "band": 500.0}
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"\n{backend}: {n} passages (filled in {fill_s:.0f} s), load average {load:.1f}, "
        f"{os.cpu_count()} CPUs"
    )
    print(
        f"  {'endpoint':9s} {'wall p50':>9s} {'wall p95':>9s} {'wall max':>9s} "
        f"{'cpu p50':>8s} {'cpu p95':>8s}  target (wall p95)"
    )
    for k, v in res.items():
        p95 = _p95(v)
        t = targets.get(k)
        verdict = "" if t is None else (f"< {t:.0f} ms: " + ("met" if p95 < t else "MISSED"))
        print(
            f"  {k:9s} {statistics.median(v):9.1f} {p95:9.1f} {max(v):9.1f} "
            f"{statistics.median(cpu[k]):8.1f} {_p95(cpu[k]):8.1f}  {verdict}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backend", choices=("sqlite", "postgresql", "both"), default="both")
    ap.add_argument("--passages", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    from app.db.session import upgrade_to_head

    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    with tempfile.TemporaryDirectory() as tmp:
        for backend in backends:
            if backend == "sqlite":
                url = f"sqlite:///{Path(tmp) / 'bench.db'}"
                drop = None
            else:
                import psycopg
                from sqlalchemy.engine import make_url

                name = f"crossmon_bench_{uuid.uuid4().hex[:8]}"
                dsn = make_url(PG_ADMIN).set(drivername="postgresql").render_as_string(False)
                with psycopg.connect(dsn, autocommit=True) as c:
                    c.execute(f'CREATE DATABASE "{name}"')
                url = make_url(PG_ADMIN).set(database=name).render_as_string(False)

                def drop(name: str = name, dsn: str = dsn) -> None:
                    with psycopg.connect(dsn, autocommit=True) as c:
                        c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

            try:
                upgrade_to_head(url)
                t0 = time.perf_counter()
                fill(url, args.passages)
                fill_s = time.perf_counter() - t0
                res, cpu = time_endpoints(url, args.repeat, Path(tmp) / backend)
                report(backend, args.passages, fill_s, res, cpu)
            finally:
                if drop is not None:
                    drop()


if __name__ == "__main__":
    main()
