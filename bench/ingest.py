"""Ingestion benchmark against the real ``crossmon serve`` (uvicorn) process.

Prints

1. upload latency p50/p95/max (and uploads/s, server and client CPU per upload) for ~400 KB
   passage files at 1, 10 and 50 concurrent clients, with ``serve --workers 0`` so that the
   figure is the API's own, once per ``--latency-api-workers`` (default 1 and 2 processes);
2. end-to-end throughput (passages/s from the first upload to the last stored result) with
   ``serve --workers 2`` on SQLite and on PostgreSQL, for ``--passages`` (default 2000)
   synthetic passages.

Targets (issue 3, 2-core machine): p95 < 100 ms at 10 concurrent; >= 15 passages/s.

The files are synthetic X2 / X31 passages (37-45 m/s) at 20 kHz written as ``.npz`` with
float32 acceleration and ``fs_hz`` (about 400 KB for a 5 s passage: what a gateway that
stores 4-byte samples sends). Each upload is made unique by a ``seq`` metadata member so that
no upload is a duplicate. ``--format csv.gz`` uses gzip-compressed CSV instead (~550 KB,
slower to parse).

Every figure comes with the load average; the throughput phase also prints the CPU time per
passage (server processes from ``/proc``, workers from their log's ``compute_cpu_s`` /
``store_cpu_s``), which stays comparable when the machine is shared.

Usage::

    python bench/ingest.py                       # everything
    python bench/ingest.py --phase latency
    python bench/ingest.py --phase throughput --backends sqlite --passages 500
    python bench/ingest.py --phase throughput --passages 2000   # both backends, ~4.5 min
                                                                # on a quiet 2-core machine
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CODE = "BENCH-1"
PG_ADMIN_URL = os.environ.get(
    "CROSSMON_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


# --- files -----------------------------------------------------------------------------------


def base_passages(n: int = 12, seed: int = 0) -> list[tuple[np.ndarray, float]]:
    """A few simulated passages (acc_g float32, fs_hz) to derive unique uploads from."""
    from app.processing.synthetic import paper_noise, simulate_passage

    rng = np.random.default_rng(seed)
    trains = ["X2", "X31"]
    out = []
    for i in range(n):
        p = simulate_passage(
            trains[i % len(trains)], float(rng.uniform(37, 45)), seed=seed + i, noise=paper_noise()
        )
        out.append((p.acc_g.astype("<f4"), float(p.fs_hz)))
    return out


def make_file(base: tuple[np.ndarray, float], seq: int, fmt: str) -> bytes:
    acc, fs = base
    if fmt == "npz":
        buf = io.BytesIO()
        np.savez(buf, acc_g=acc, fs_hz=np.float64(fs), seq=np.str_(str(seq)))
        return buf.getvalue()
    import gzip

    text = "\n".join([f"# fs_hz: {fs:g}", f"# seq: {seq}", "acc_g", *(f"{v:.6g}" for v in acc)])
    return gzip.compress(text.encode(), compresslevel=6, mtime=0)


CTYPE = {"npz": "application/octet-stream", "csv.gz": "application/gzip"}


# --- server ----------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(env: dict[str, str], *args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return out.stdout


@contextlib.contextmanager
def serve(data_dir: Path, workers: int, env: dict[str, str], api_workers: int = 1) -> Iterator[str]:
    port = free_port()
    log = open(data_dir.parent / "serve.log", "ab")  # noqa: SIM115 - closed below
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
            "--log-level",
            "warning",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=ROOT,
        start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"serve exited, see {log.name}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"serve not ready, see {log.name}")
            time.sleep(0.1)
        yield base
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


@contextlib.contextmanager
def database(backend: str, tmp: Path) -> Iterator[dict[str, str]]:
    """Environment for a fresh database of ``backend``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CROSSMON_")}
    env["PYTHONPATH"] = str(ROOT)
    env["CROSSMON_UPLOAD_RATE_PER_MINUTE"] = "0"  # measure ingestion, not the rate limiter
    if backend == "sqlite":
        yield env
        return
    import psycopg
    from sqlalchemy.engine import make_url

    name = f"crossmon_bench_{uuid.uuid4().hex[:10]}"
    admin = make_url(PG_ADMIN_URL).set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(admin, autocommit=True) as c:
        c.execute(f'CREATE DATABASE "{name}"')
    env["CROSSMON_DATABASE_URL"] = make_url(PG_ADMIN_URL).set(database=name).render_as_string(False)
    try:
        yield env
    finally:
        with psycopg.connect(admin, autocommit=True) as c:
            c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def setup_crossing(env: dict[str, str], data_dir: Path) -> str:
    cli(env, "crossings", "add", CODE, "--name", "bench", "--data-dir", str(data_dir))
    return (
        cli(
            env,
            "keys",
            "create",
            "--name",
            "bench",
            "--crossing",
            CODE,
            "--data-dir",
            str(data_dir),
        )
        .strip()
        .splitlines()[-1]
    )


# --- load ------------------------------------------------------------------------------------


async def upload_all(
    base: str, key: str, files: list[bytes], concurrency: int, ctype: str
) -> tuple[list[float], float, dict[int, int]]:
    """Upload ``files`` with ``concurrency`` clients; (latencies s, wall s, status counts)."""
    latencies: list[float] = []
    codes: dict[int, int] = {}
    queue: asyncio.Queue[bytes] = asyncio.Queue()
    for f in files:
        queue.put_nowait(f)
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(
        base_url=base,
        timeout=120,
        limits=limits,
        headers={"Authorization": f"Bearer {key}", "Content-Type": ctype},
    ) as client:

        async def one_client() -> None:
            while not queue.empty():
                data = queue.get_nowait()
                t = time.perf_counter()
                r = await client.post(f"/api/v1/crossings/{CODE}/passages", content=data)
                latencies.append(time.perf_counter() - t)
                codes[r.status_code] = codes.get(r.status_code, 0) + 1
                if r.status_code >= 300:
                    print(f"  upload refused: {r.status_code} {r.text[:200]}", file=sys.stderr)

        t0 = time.perf_counter()
        await asyncio.gather(*(one_client() for _ in range(concurrency)))
        wall = time.perf_counter() - t0
    return latencies, wall, codes


async def raw_upload_all(
    base: str, key: str, files: list[bytes], concurrency: int, ctype: str
) -> tuple[list[float], float, dict[int, int]]:
    """Same as :func:`upload_all` with a minimal HTTP/1.1 keep-alive client on raw sockets.

    httpx costs 2-7 ms of CPU per 400 KB upload (more with more connections) on the same two
    cores as the server, and its connection pool queues requests of its own: at 50 clients
    the server saw p95 0.5 s while httpx reported 3-4 s. This client costs next to nothing,
    so the latency measured is the server's (plus the loopback).
    """
    host, _, port = base.removeprefix("http://").partition(":")
    latencies: list[float] = []
    codes: dict[int, int] = {}
    queue: asyncio.Queue[bytes] = asyncio.Queue()
    for f in files:
        queue.put_nowait(f)
    path = f"/api/v1/crossings/{CODE}/passages"

    async def one_client() -> None:
        reader, writer = await asyncio.open_connection(host, int(port))
        try:
            while not queue.empty():
                data = queue.get_nowait()
                head = (
                    f"POST {path} HTTP/1.1\r\nHost: {host}:{port}\r\n"
                    f"Authorization: Bearer {key}\r\nContent-Type: {ctype}\r\n"
                    f"Content-Length: {len(data)}\r\n\r\n"
                ).encode()
                t = time.perf_counter()
                writer.write(head)
                writer.write(data)
                await writer.drain()
                status = int((await reader.readline()).split()[1])
                length, close = 0, False
                while (line := await reader.readline()) not in (b"\r\n", b""):
                    name, _, value = line.decode("latin-1").partition(":")
                    if name.lower() == "content-length":
                        length = int(value)
                    elif name.lower() == "connection" and "close" in value.lower():
                        close = True
                body = await reader.readexactly(length)
                latencies.append(time.perf_counter() - t)
                codes[status] = codes.get(status, 0) + 1
                if status >= 300:
                    print(f"  upload refused: {status} {body[:200]!r}", file=sys.stderr)
                if close:
                    writer.close()
                    reader, writer = await asyncio.open_connection(host, int(port))
        finally:
            writer.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(one_client() for _ in range(concurrency)))
    return latencies, time.perf_counter() - t0, codes


def load() -> str:
    """The 1/5/15-minute load average: figures taken on a busy machine are not comparable."""
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def descendants_cpu_s(root: int | None = None) -> float:
    """CPU seconds (user + system) used so far by every live descendant of ``root``.

    The latency phase divides the server's CPU by the uploads: on a shared machine that
    figure is comparable between runs where wall-clock latencies are not.
    """
    root = os.getpid() if root is None else root
    parent: dict[int, int] = {}
    ticks: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            raw = stat.read_text()
        except OSError:
            continue
        fields = raw[raw.rindex(")") + 2 :].split()
        pid = int(stat.parent.name)
        parent[pid] = int(fields[1])
        ticks[pid] = int(fields[11]) + int(fields[12])  # utime + stime
    total = 0
    for pid in ticks:
        p = parent.get(pid)
        while p is not None and p not in (0, 1, root):
            p = parent.get(p)
        if p == root and pid != root:
            total += ticks[pid]
    return total / os.sysconf("SC_CLK_TCK")


def pg_backends_cpu_s(url: str | None) -> float:
    """CPU seconds used so far by the PostgreSQL backends serving ``url``'s database (their
    process titles name it); 0 for SQLite, whose work is done in the server's own processes.

    Only backends alive at the time are counted, so take the difference over a run during
    which the service keeps its connections (the workers' and the API's pools do)."""
    if not url or not url.startswith("postgresql"):
        return 0.0
    from sqlalchemy.engine import make_url

    name = f" {make_url(url).database} ".encode()
    total = 0
    for cmd in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if not cmd.read_bytes().startswith(b"postgres: ") or name not in cmd.read_bytes():
                continue
            raw = (cmd.parent / "stat").read_text()
        except OSError:
            continue
        fields = raw[raw.rindex(")") + 2 :].split()
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


# --- phases ----------------------------------------------------------------------------------


def latency_phase(
    args: argparse.Namespace, bases: list[tuple[np.ndarray, float]], api_workers: int
) -> None:
    print(
        f"\n== upload latency, crossmon serve --workers 0 --api-workers {api_workers}, "
        f"backend {args.latency_backend}, client {args.client}, "
        f"load average {load()}"
    )
    print(
        f"{'format':<8} {'size KB':>8} {'clients':>8} {'uploads':>8} {'p50 ms':>8} "
        f"{'p95 ms':>8} {'max ms':>8} {'uploads/s':>10} {'srv CPU ms':>10} {'cli CPU ms':>10}"
        "  load 1/5/15 min"
    )
    upload = raw_upload_all if args.client == "raw" else upload_all
    seq = 0
    with tempfile.TemporaryDirectory() as tmp, database(args.latency_backend, Path(tmp)) as env:
        data_dir = Path(tmp) / "data"
        with serve(data_dir, 0, env, api_workers) as base:
            key = setup_crossing(env, data_dir)
            for fmt in args.formats:
                for conc in args.concurrency:
                    n = max(args.requests, 4 * conc)
                    files = []
                    for _ in range(n + conc):
                        files.append(make_file(bases[seq % len(bases)], seq, fmt))
                        seq += 1
                    # Warm-up (connections, first-request imports) is not measured.
                    asyncio.run(upload(base, key, files[:conc], conc, CTYPE[fmt]))
                    srv0, cli0 = descendants_cpu_s(), time.process_time()
                    lat, wall, codes = asyncio.run(
                        upload(base, key, files[conc:], conc, CTYPE[fmt])
                    )
                    # Per upload: the server process(es) and this client (same two cores).
                    srv_ms = (descendants_cpu_s() - srv0) / n * 1e3
                    cli_ms = (time.process_time() - cli0) / n * 1e3
                    size_kb = statistics.mean(len(f) for f in files) / 1000
                    ok = codes.get(202, 0)
                    print(
                        f"{fmt:<8} {size_kb:>8.0f} {conc:>8} {ok:>8} {pct(lat, 50) * 1e3:>8.1f} "
                        f"{pct(lat, 95) * 1e3:>8.1f} {max(lat) * 1e3:>8.1f} {n / wall:>10.1f} "
                        f"{srv_ms:>10.2f} {cli_ms:>10.2f}  {load()}"
                        + ("" if ok == n else f"  (status codes {codes})"),
                        flush=True,
                    )


def finished_counts(engine: Any) -> dict[str, int]:
    """Passages by status, read from the database itself (not through the API's /metrics, so
    that polling costs the two cores next to nothing while the workers run)."""
    from sqlalchemy import text

    with engine.connect() as conn:
        rows = conn.execute(text("SELECT status, count(*) FROM passages GROUP BY status"))
        return {str(k): int(v) for k, v in rows}


def throughput_phase(
    args: argparse.Namespace, bases: list[tuple[np.ndarray, float]], backend: str
) -> None:
    n = args.passages
    print(
        f"\n== end-to-end throughput, {backend}, crossmon serve --workers {args.workers}, "
        f"{n} passages ({args.formats[0]}), {args.upload_clients} upload clients, "
        f"load average {load()}",
        flush=True,
    )
    files = [make_file(bases[i % len(bases)], 10_000_000 + i, args.formats[0]) for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp, database(backend, Path(tmp)) as env:
        data_dir = Path(tmp) / "data"
        url = env.get("CROSSMON_DATABASE_URL") or f"sqlite:///{data_dir / 'crossmon.db'}"
        with serve(data_dir, args.workers, env, args.api_workers) as base:
            key = setup_crossing(env, data_dir)
            pg_url = env.get("CROSSMON_DATABASE_URL")
            srv0, cli0, pg0 = descendants_cpu_s(), time.process_time(), pg_backends_cpu_s(pg_url)
            t0 = time.perf_counter()
            lat, wall, codes = asyncio.run(
                upload_all(base, key, files, args.upload_clients, CTYPE[args.formats[0]])
            )
            print(
                f"  uploads: {codes.get(202, 0)} accepted in {wall:.1f} s "
                f"({n / wall:.1f}/s; p50 {pct(lat, 50) * 1e3:.0f} ms, "
                f"p95 {pct(lat, 95) * 1e3:.0f} ms while the workers run; load {load()})",
                flush=True,
            )
            from app.db.session import make_engine, reader

            engine = reader(make_engine(url, pool_size=1))  # one connection, kept
            deadline = time.monotonic() + args.timeout_s
            next_report = time.monotonic() + 30
            while True:
                c = finished_counts(engine)
                finished = c.get("done", 0) + c.get("rejected", 0) + c.get("failed", 0)
                if finished >= n or time.monotonic() > deadline:
                    break
                if time.monotonic() > next_report:
                    next_report += 30
                    print(
                        f"  ... {finished}/{n} processed after {time.perf_counter() - t0:.0f} s"
                        f" (load {load()})",
                        flush=True,
                    )
                time.sleep(0.25)
            elapsed = time.perf_counter() - t0
            engine.dispose()
            srv_cpu = descendants_cpu_s() - srv0
            cli_cpu = time.process_time() - cli0
            pg_cpu = pg_backends_cpu_s(pg_url) - pg0
            print(f"  processed: {c} after {elapsed:.1f} s (load average {load()})")
            pg = f", PostgreSQL backends {pg_cpu / n * 1e3:.0f} ms" if pg_url else ""
            print(
                f"  CPU per passage, upload to stored result: server (API + {args.workers} "
                f"workers) {srv_cpu / n * 1e3:.0f} ms{pg}, upload client "
                f"{cli_cpu / n * 1e3:.0f} ms; CPU-bound ceiling on {os.cpu_count()} cores "
                f"{(os.cpu_count() or 1) / max(1e-9, (srv_cpu + cli_cpu + pg_cpu) / n):.1f}"
                " passages/s"
            )
        job_times(data_dir.parent / "serve.log")
        print(
            f"  END-TO-END THROUGHPUT {backend}: {finished / elapsed:.2f} passages/s "
            f"({finished}/{n} passages, upload to stored result, {args.workers} workers, "
            f"load average {load()})" + ("" if finished >= n else "  ** timed out **"),
            flush=True,
        )


def job_times(log_path: Path) -> None:
    """Per-job compute and store seconds (wall and CPU) from the workers' JSON log lines."""
    import json

    keys = ("compute_s", "store_s", "compute_cpu_s", "store_cpu_s")
    vals: dict[str, list[float]] = {k: [] for k in keys}
    for line in log_path.read_text(errors="replace").splitlines():
        if '"event":"job"' not in line:
            continue
        with contextlib.suppress(ValueError):
            rec = json.loads(line[line.index("{") :])
            for k in keys:
                if k in rec:
                    vals[k].append(rec[k])
    if not vals["compute_s"]:
        return

    def p50_95(k: str) -> str:
        return f"p50 {pct(vals[k], 50) * 1e3:.0f} / p95 {pct(vals[k], 95) * 1e3:.0f} ms"

    print(
        f"  per job (worker log, {len(vals['compute_s'])} jobs): wall compute {p50_95('compute_s')}"
        f", store {p50_95('store_s')}"
    )
    if vals["compute_cpu_s"]:
        per_job = statistics.mean(vals["compute_cpu_s"]) + statistics.mean(vals["store_cpu_s"])
        print(
            f"  per job CPU: compute {p50_95('compute_cpu_s')}, store + alert hook "
            f"{p50_95('store_cpu_s')}; mean {per_job * 1e3:.0f} ms, i.e. one core's ceiling "
            f"{1.0 / per_job:.1f} passages/s"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phase", choices=["latency", "throughput", "all"], default="all")
    ap.add_argument(
        "--backends",
        nargs="+",
        default=["sqlite", "postgresql"],
        choices=["sqlite", "postgresql"],
        help="for the throughput phase",
    )
    ap.add_argument("--latency-backend", default="sqlite", choices=["sqlite", "postgresql"])
    ap.add_argument(
        "--formats",
        nargs="+",
        default=["npz"],
        choices=["npz", "csv.gz"],
        help="latency: each; throughput: the first",
    )
    ap.add_argument("--concurrency", nargs="+", type=int, default=[1, 10, 50])
    ap.add_argument("--requests", type=int, default=200, help="uploads per latency level")
    ap.add_argument("--passages", type=int, default=2000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--api-workers", type=int, default=1, help="crossmon serve --api-workers")
    ap.add_argument(
        "--client",
        choices=["raw", "httpx"],
        default="raw",
        help="latency: load generator (raw: minimal keep-alive HTTP/1.1 client, ~free; httpx)",
    )
    ap.add_argument(
        "--latency-api-workers",
        nargs="+",
        type=int,
        default=[1, 2],
        help="latency: one run per value of crossmon serve --api-workers (default 1 2)",
    )
    ap.add_argument("--upload-clients", type=int, default=4)
    ap.add_argument("--timeout-s", type=float, default=1800)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    t = time.perf_counter()
    bases = base_passages()
    sizes = [len(make_file(b, 0, args.formats[0])) for b in bases]
    print(
        f"{len(bases)} base passages simulated in {time.perf_counter() - t:.1f} s; "
        f"{args.formats[0]} file size {min(sizes) / 1000:.0f}-{max(sizes) / 1000:.0f} KB; "
        f"{os.cpu_count()} CPUs"
    )
    if args.phase in ("latency", "all"):
        for api_workers in args.latency_api_workers or [args.api_workers]:
            latency_phase(args, bases, api_workers)
    if args.phase in ("throughput", "all"):
        for backend in args.backends:
            throughput_phase(args, bases, backend)
    return 0


if __name__ == "__main__":
    sys.exit(main())
