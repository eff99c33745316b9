"""``crossmon demo``: eight synthetic crossings, 110 days of traffic, the real service path.

What it does, in order:

1. Starts ``crossmon serve`` (API + one worker process) on a fresh data directory
   (default ``./crossmon-demo``; SQLite), with a one-off admin token.
2. Registers eight crossings modelled on the paper's Table 1 (Höör: four EV-60E soft-pad,
   Stehag: four UIC60 stiff, two of them radius 760 m / 1:15) through the API, writes labelled
   reference passages per crossing for train identification, and creates a gateway key.
3. Simulates ``--days`` days of passages per crossing (X2, X31, regional, freight; fewer trains
   at night; a few weak recordings; the stiff crossings clip above 50 g by themselves) with
   ``app.processing.synthetic`` and uploads each one over HTTP to the ingestion endpoint, in
   time order across the network, while the worker analyses them. Two tqdm bars show uploads
   and analysed passages.
4. Keeps serving the dashboard until Ctrl-C (``--no-serve`` exits when the queue is empty).

Scenarios: HOR-22A's ballast settles (stiffness 30 -> 7.5 MN/m/m, three sleepers loosening)
so its robust displacement approaches the 3 mm limit; STE-21A's crossing geometry degrades
(dip factor 1 -> 2.2 from day 30: band RMS rises against its own baseline); HOR-21B's sensor
stops 150 h before the end (silent: at two trains a day the silent threshold adapts to
~110 h, see app.monitoring.alerts.silent_threshold_h).

Size: the default 2 passages per crossing per day (8 x 110 x 2, about 1 760 passages) costs
about 0.11 s of CPU to simulate and 0.16 s to analyse each (measured, docs/dashboard.md), which
fits in 10 minutes on a 2-core machine with two worker processes; the paper's real traffic is
~110 passages per crossing per day, so the demo thins it while keeping the trends visible.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

NAME = "demo"
HELP = "Run the dashboard on eight synthetic crossings with 110 days of simulated traffic."

# code, site, name, design, pad, direction, radius m, angle (paper Table 1)
CROSSINGS: list[dict[str, Any]] = [
    {
        "code": "HOR-21A",
        "site": "Höör",
        "design": "EV-60E",
        "pad": "soft",
        "direction": "trailing",
        "radius_m": 1200.0,
        "angle": "1:18.5",
    },
    {
        "code": "HOR-21B",
        "site": "Höör",
        "design": "EV-60E",
        "pad": "soft",
        "direction": "trailing",
        "radius_m": 1200.0,
        "angle": "1:18.5",
        "silent_last_h": 150.0,
    },
    {
        "code": "HOR-22A",
        "site": "Höör",
        "design": "EV-60E",
        "pad": "soft",
        "direction": "facing",
        "radius_m": 1200.0,
        "angle": "1:18.5",
        "scenario": "ballast",
    },
    {
        "code": "HOR-22B",
        "site": "Höör",
        "design": "EV-60E",
        "pad": "soft",
        "direction": "facing",
        "radius_m": 1200.0,
        "angle": "1:18.5",
    },
    {
        "code": "STE-21A",
        "site": "Stehag",
        "design": "UIC60",
        "pad": "stiff",
        "direction": "facing",
        "radius_m": 1200.0,
        "angle": "1:18.5",
        "scenario": "geometry",
    },
    {
        "code": "STE-21B",
        "site": "Stehag",
        "design": "UIC60",
        "pad": "stiff",
        "direction": "facing",
        "radius_m": 1200.0,
        "angle": "1:18.5",
    },
    {
        "code": "STE-31A",
        "site": "Stehag",
        "design": "UIC60",
        "pad": "stiff",
        "direction": "trailing",
        "radius_m": 760.0,
        "angle": "1:15",
    },
    {
        "code": "STE-32B",
        "site": "Stehag",
        "design": "UIC60",
        "pad": "stiff",
        "direction": "facing",
        "radius_m": 760.0,
        "angle": "1:15",
    },
]

# Train mix (share of passages) and speeds, m/s: X2 mostly at 160 km/h, some at 110 km/h.
TRAFFIC = {"X2": 0.25, "X31": 0.20, "regional": 0.35, "freight": 0.20}
FREIGHT_WAGONS = 6  # shorter than a full freight train: keeps the default demo under 10 min
WEAK_SHARE = 0.02  # recordings of a train on the adjacent track: |a| < 1 g
# Relative traffic per hour of day (UTC): quiet 01-05, peaks morning and late afternoon.
HOURLY = [
    0.3,
    0.15,
    0.1,
    0.1,
    0.15,
    0.5,
    1.0,
    1.4,
    1.3,
    1.0,
    0.9,
    0.9,
    0.9,
    0.9,
    1.0,
    1.2,
    1.4,
    1.4,
    1.2,
    1.0,
    0.9,
    0.8,
    0.6,
    0.4,
]


@dataclasses.dataclass(frozen=True)
class Planned:
    """One passage to simulate: which crossing, when, which train at which speed."""

    crossing: str
    recorded_at: dt.datetime
    day: float  # days since the start of the period (drives degradation)
    train: str
    speed_mps: float
    seed: int
    weak: bool = False


def speed_for(train: str, rng: Any) -> float:
    """Plausible speed, m/s (identification grid is 20-60 m/s)."""
    if train in ("X2", "X31"):
        v = 44.4 if rng.random() < 0.7 else 30.6  # 160 or 110 km/h
        return float(v + rng.normal(0, 1.5))
    if train == "regional":
        return float(rng.uniform(28.0, 40.0))
    return float(rng.uniform(20.0, 25.0))  # freight


def plan(
    days: int,
    per_day: float,
    *,
    end: dt.datetime,
    seed: int = 2023,
    crossings: list[dict[str, Any]] = CROSSINGS,
) -> list[Planned]:
    """The demo's traffic: Poisson passages per crossing and day, time-of-day profile.

    Returns the passages of all crossings sorted by time (the upload order).
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    start = end - dt.timedelta(days=days)
    hourly = np.array(HOURLY) / np.sum(HOURLY)
    trains = list(TRAFFIC)
    shares = np.array([TRAFFIC[t] for t in trains])
    out: list[Planned] = []
    for ci, c in enumerate(crossings):
        silent_from = end - dt.timedelta(hours=c.get("silent_last_h", 0.0))
        for d in range(days):
            for _ in range(int(rng.poisson(per_day))):
                hour = int(rng.choice(24, p=hourly))
                t = start + dt.timedelta(days=d, hours=hour, seconds=float(rng.uniform(0, 3600)))
                if t >= silent_from or t >= end:
                    continue
                train = str(rng.choice(trains, p=shares))
                out.append(
                    Planned(
                        crossing=c["code"],
                        recorded_at=t,
                        day=(t - start).total_seconds() / 86400.0,
                        train=train,
                        speed_mps=speed_for(train, rng),
                        seed=int(rng.integers(2**31)) + ci,
                        weak=bool(rng.random() < WEAK_SHARE),
                    )
                )
    out.sort(key=lambda p: p.recorded_at)
    return out


def track_for(c: dict[str, Any], day: float, days: float) -> Any:
    """Track parameters of crossing ``c`` on ``day`` (scenario degradation)."""
    from app.processing.synthetic import TrackParams

    kw: dict[str, Any] = {
        "pad": c["pad"],
        "direction": c["direction"],
        "crossing_seed": CROSSINGS.index(c) if c in CROSSINGS else 0,
    }
    u = min(max(day / days, 0.0), 1.0)
    if c.get("scenario") == "ballast":
        # settlement accelerates slightly: stiffness falls, three sleepers loosen
        s = u**1.3
        kw["ballast_stiffness_mn_m2"] = 30.0 - 22.5 * s
        if s > 0.12:
            kw["voided_sleepers"] = 3
            kw["void_gap_mm"] = 0.15 + 1.35 * (s - 0.12) / 0.88
    elif c.get("scenario") == "geometry":
        g = max(0.0, (day - 30.0) / max(days - 30.0, 1.0))
        kw["geometry_factor"] = 1.0 + 1.2 * min(g, 1.0)
    return TrackParams(**kw)


def render(p: Planned, days: float) -> bytes:
    """Simulate one planned passage and serialise it (npz with fs_hz and metadata)."""
    from app.processing import synthetic as syn

    c = next(x for x in CROSSINGS if x["code"] == p.crossing)
    cars = FREIGHT_WAGONS if p.train == "freight" else None
    sp = syn.simulate_passage(
        p.train,
        p.speed_mps,
        track=track_for(c, p.day, days),
        noise=syn.sensor_noise(),
        seed=p.seed,
        cars=cars,
    )
    if p.weak:
        sp = dataclasses.replace(sp, acc_g=sp.acc_g * 0.03)
    meta = {"crossing": p.crossing, "recorded_at": p.recorded_at.isoformat()}
    return syn.passage_file_bytes(sp, fmt="npz", metadata=meta)


def write_references(root: Path, c: dict[str, Any]) -> int:
    """Labelled reference passages of one crossing in its as-new condition (paper section 5)."""
    from app.processing import synthetic as syn

    d = root / c["code"]
    d.mkdir(parents=True, exist_ok=True)
    n = 0
    for i, (train, v) in enumerate(
        [
            ("X2", 44.4),
            ("X2", 30.6),
            ("X31", 44.4),
            ("X31", 30.6),
            ("regional", 34.0),
            ("freight", 22.0),
        ]
    ):
        cars = FREIGHT_WAGONS if train == "freight" else None
        sp = syn.simulate_passage(
            train,
            v,
            track=track_for(c, 0.0, 1.0),
            noise=syn.sensor_noise(),
            seed=9000 + i,
            cars=cars,
        )
        (d / f"ref-{i:02d}-{train}.npz").write_bytes(
            syn.passage_file_bytes(sp, fmt="npz", metadata=syn.labelled_metadata(sp))
        )
        n += 1
    return n


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data-dir",
        default="crossmon-demo",
        help="where the demo database and files go (default ./crossmon-demo)",
    )
    parser.add_argument("--days", type=int, default=110, help="monitoring period (default 110)")
    parser.add_argument(
        "--per-day",
        type=float,
        default=2.0,
        help="mean passages per crossing and day (default 2; see docs/dashboard.md)",
    )
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--seed", type=int, default=2023)
    parser.add_argument(
        "--reset", action="store_true", help="delete an existing demo data directory first"
    )
    parser.add_argument(
        "--no-serve",
        action="store_true",
        help="exit once every passage is analysed (for CI and benchmarks)",
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")


def _wait_http(base: str, timeout_s: float = 60.0) -> None:
    import httpx

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            if httpx.get(base + "/healthz", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise RuntimeError(f"the server at {base} did not come up in {timeout_s:.0f} s")


def _analysed(engine: Any) -> int:
    from sqlalchemy import func, select

    from app.db.models import Passage

    with engine.connect() as conn:
        return int(
            conn.execute(
                select(func.count())
                .select_from(Passage)
                .where(Passage.status.in_(("done", "rejected", "failed")))
            ).scalar_one()
        )


def run(args: argparse.Namespace) -> int:
    import httpx
    from tqdm import tqdm

    from app.db.session import make_engine

    data = Path(args.data_dir).resolve()
    if data.exists() and args.reset:
        shutil.rmtree(data)
    fresh = not (data / "crossmon.db").exists()
    data.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    env = {**os.environ, "CROSSMON_DATA_DIR": str(data), "CROSSMON_ADMIN_TOKEN": token}
    env["CROSSMON_COOKIE_SECURE"] = "false"  # the demo serves plain http
    env.pop("CROSSMON_DATABASE_URL", None)  # the demo is self-contained (SQLite)
    env.pop("CROSSMON_STORE_DIR", None)
    base = f"http://{args.host}:{args.port}"
    admin = {"Authorization": f"Bearer {token}"}
    log_path = data / "server.log"
    log_file = open(log_path, "ab")  # noqa: SIM115 - lives as long as the server process
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "serve",
            "--host",
            args.host,
            "--port",
            str(args.port),
            "--workers",
            str(args.workers),
            "--log-level",
            "warning",
            "--no-access-log",
        ],
        env=env,
        stdout=log_file,
        stderr=subprocess.STDOUT,
    )

    def stop(*_a: Any) -> None:
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(30)
            except subprocess.TimeoutExpired:
                server.kill()

    try:
        _wait_http(base)
        print(
            f"crossmon demo: dashboard on {base}/ (data in {data}, server log {log_path})",
            flush=True,
        )
        _demo_login(base, admin, httpx)
        engine = make_engine(f"sqlite:///{data / 'crossmon.db'}")
        if fresh:
            _populate(args, data, base, admin, engine, httpx, tqdm)
        else:
            print("crossmon demo: existing demo data found (use --reset to regenerate)")
        if args.no_serve:
            return 0
        print(f"crossmon demo: serving {base}/ — Ctrl-C to stop", flush=True)
        server.wait()
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        stop()
        log_file.close()


DEMO_USER, DEMO_PASSWORD = "demo", "crossmon-demo"  # documented in README "Security"


def _demo_login(base: str, admin: dict[str, str], httpx: Any) -> None:
    """The documented demo login (admin, so every page and action works); kept if present."""
    r = httpx.post(
        f"{base}/api/v1/users",
        headers=admin,
        timeout=30.0,
        json={"username": DEMO_USER, "password": DEMO_PASSWORD, "role": "admin"},
    )
    if r.status_code not in (201, 409):
        raise RuntimeError(f"could not create the demo login: {r.status_code} {r.text}")
    print(f"crossmon demo: sign in as {DEMO_USER} / {DEMO_PASSWORD} (admin)", flush=True)


def _populate(
    args: Any, data: Path, base: str, admin: dict[str, str], engine: Any, httpx: Any, tqdm: Any
) -> None:
    t_start = time.monotonic()
    client = httpx.Client(base_url=base, timeout=60.0)
    for c in CROSSINGS:
        body = {
            "code": c["code"],
            "site": c["site"],
            "name": f"{c['site']} {c['code'][4:]} · {c['angle']}",
            "design": c["design"],
            "rail_pad": c["pad"],
            "direction": c["direction"],
            "radius_m": c["radius_m"],
        }
        r = client.post("/api/v1/crossings", json=body, headers=admin)
        if r.status_code not in (201, 409):
            raise RuntimeError(f"could not register {c['code']}: {r.status_code} {r.text}")
        write_references(data / "references", c)
    r = client.post(
        "/api/v1/keys",
        json={"name": "demo-gateway", "crossings": [c["code"] for c in CROSSINGS]},
        headers=admin,
    )
    r.raise_for_status()
    key = r.json()["key"]
    (data / "demo-gateway-key.txt").write_text(key + "\n")
    print(f"crossmon demo: gateway key for the upload page in {data / 'demo-gateway-key.txt'}")
    end = dt.datetime.now(dt.UTC).replace(microsecond=0)
    planned = plan(args.days, args.per_day, end=end, seed=args.seed)
    cpu0 = time.process_time()
    print(
        f"crossmon demo: {len(planned)} passages over {args.days} days for {len(CROSSINGS)} "
        f"crossings ({args.per_day:g} per crossing per day)",
        flush=True,
    )
    gw = {"Authorization": f"Bearer {key}", "Content-Type": "application/octet-stream"}
    up = tqdm(total=len(planned), desc="simulated+uploaded", unit="passage", position=0)
    done_bar = tqdm(total=len(planned), desc="analysed          ", unit="passage", position=1)
    last_poll = 0.0
    for p in planned:
        body = render(p, args.days)
        r = client.post(
            f"/api/v1/crossings/{p.crossing}/passages",
            content=body,
            headers=gw,
            params={"recorded_at": p.recorded_at.isoformat()},
        )
        if r.status_code not in (200, 202):
            tqdm.write(
                f"upload refused for {p.crossing} {p.recorded_at}: {r.status_code} {r.text[:200]}"
            )
        up.update(1)
        if time.monotonic() - last_poll > 1.0:
            done_bar.n = _analysed(engine)
            done_bar.refresh()
            last_poll = time.monotonic()
    up.close()
    sim_cpu = time.process_time() - cpu0
    while True:
        n = _analysed(engine)
        done_bar.n = n
        done_bar.refresh()
        if n >= len(planned):
            break
        time.sleep(1.0)
    done_bar.close()
    minutes = (time.monotonic() - t_start) / 60.0
    print(
        f"crossmon demo: {len(planned)} passages simulated, uploaded and analysed in "
        f"{minutes:.1f} min ({math.floor(len(planned) / max(minutes, 1e-9))} per minute; "
        f"simulation and upload used {sim_cpu:.0f} s of CPU in this process)",
        flush=True,
    )
