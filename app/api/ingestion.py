"""Accepting passage files: bounded body reading, validation, durable storage, one commit.

The order is what makes an acknowledged upload safe and a refused one leave nothing behind:

1. authenticate and resolve the crossing (dependency, before the body is read);
2. read the body, refusing with 413 as soon as it exceeds the limit (never read whole);
3. hash, parse and validate with :func:`app.processing.passage_file.read_passage` (4xx on
   error, nothing written yet);
4. write the raw bytes to the content-addressed store (temp file, fsync, rename, fsync dir);
5. insert the passage and its job and commit, in one short transaction (SQLite: behind the
   :class:`WriteGate`, so concurrent uploads queue on a lock instead of polling SQLite's);
6. only then answer 2xx.

Everything slow happens before the transaction: on SQLite the write lock is held for two
INSERTs and the commit only. A crash between 4 and 5 leaves an unreferenced file under its
hash (harmless: a retry of the upload reuses it). Duplicates are decided by the UNIQUE
(crossing_id, sha256) constraint (``INSERT ... ON CONFLICT DO NOTHING``), so concurrent
uploads of the same content end as one passage and one job.
"""

from __future__ import annotations

import collections
import contextlib
import datetime as dt
import fcntl
import logging
import os
import threading
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app.api.problems import ProblemError
from app.config import Settings
from app.db import gateway_keys as keys_repo
from app.db import ingest
from app.db.models import utcnow
from app.processing.passage_file import PassageFileError, Recording, read_passage
from app.storage import FileStore, content_key

log = logging.getLogger(__name__)

# Content types of a single raw passage file (the parser sniffs the actual format).
RAW_CONTENT_TYPES = frozenset(
    {
        "application/octet-stream",
        "text/csv",
        "text/plain",
        "text/tab-separated-values",
        "application/gzip",
        "application/x-gzip",
        "application/x-npy",
    }
)
MULTIPART = "multipart/form-data"


def media_type(content_type: str | None) -> str:
    """``"text/csv"`` of ``"text/csv; charset=utf-8"``; empty string if absent."""
    return (content_type or "").split(";", 1)[0].strip().lower()


def too_large(limit: int, what: str = "request body") -> ProblemError:
    return ProblemError(
        413,
        "payload_too_large",
        f"{what} exceeds the limit of {limit} bytes",
        limit_bytes=limit,
    )


async def read_limited(
    stream: AsyncIterator[bytes], content_length: str | None, limit: int
) -> bytes:
    """Read a request body of at most ``limit`` bytes.

    A declared ``Content-Length`` above the limit is refused before any byte is read; an
    undeclared (chunked) or lying body is refused as soon as the running count passes it.
    """
    if content_length is not None:
        try:
            declared = int(content_length)
        except ValueError:
            raise ProblemError(
                400, "bad_content_length", "Content-Length is not an integer"
            ) from None
        if declared > limit:
            raise too_large(limit)
    buf = bytearray()
    async for chunk in stream:
        buf += chunk
        if len(buf) > limit:
            raise too_large(limit)
    return bytes(buf)


@dataclass(frozen=True)
class IngestOutcome:
    passage_id: int
    status: str
    duplicate: bool
    sha256: str


def parse_timestamp(value: str, what: str) -> dt.datetime:
    """ISO 8601 to aware UTC; a naive value is taken as UTC (gateways log UTC)."""
    try:
        ts = dt.datetime.fromisoformat(value.strip().replace("Z", "+00:00"))
    except ValueError:
        raise ProblemError(
            422, "bad_recorded_at", f"{what} {value!r} is not an ISO 8601 timestamp"
        ) from None
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=dt.UTC)
    return ts.astimezone(dt.UTC)


def parse_passage(data: bytes, *, fs_hz: float | None, settings: Settings) -> Recording:
    """Validate ``data`` as a passage file; any refusal becomes a 422 problem."""
    if not data:
        raise ProblemError(422, "empty", "the uploaded file is empty")
    try:
        return read_passage(data, fs_hz=fs_hz, max_duration_s=settings.max_duration_s)
    except PassageFileError as exc:
        raise ProblemError(422, exc.code, exc.message) from None
    except Exception as exc:  # a parser bug must not look like a server crash to a gateway
        log.exception("read_passage raised an untyped error")
        raise ProblemError(
            422, "unreadable", f"the file could not be read as a passage ({type(exc).__name__})"
        ) from None


def _recorded_at(
    explicit: dt.datetime | None, recording: Recording, fallback: dt.datetime | None
) -> dt.datetime:
    if explicit is not None:
        if explicit.tzinfo is None:
            explicit = explicit.replace(tzinfo=dt.UTC)
        return explicit.astimezone(dt.UTC)
    meta = recording.metadata.get("recorded_at")
    if meta:
        return parse_timestamp(meta, "metadata recorded_at")
    return fallback or dt.datetime.now(dt.UTC)


def _outcome(passage: Any, duplicate: bool) -> IngestOutcome:
    return IngestOutcome(passage.id, passage.status, duplicate, passage.sha256)


class FifoSlots:
    """A counting semaphore that admits waiting threads in arrival order.

    ``threading.Semaphore`` lets a newcomer overtake a waiter that was just woken, which then
    waits again at the back of the queue; under load a few uploads wait many turns (a long
    p95 tail). Here ``release`` hands the slot directly to the oldest waiter.
    """

    def __init__(self, slots: int) -> None:
        if slots < 1:
            raise ValueError("slots must be >= 1")
        self._free = slots
        self._waiters: collections.deque[threading.Lock] = collections.deque()
        self._mutex = threading.Lock()

    def acquire(self) -> None:
        with self._mutex:
            if self._free > 0 and not self._waiters:
                self._free -= 1
                return
            baton = threading.Lock()
            baton.acquire()
            self._waiters.append(baton)
        baton.acquire()  # released by release(): the slot is ours

    def release(self) -> None:
        with self._mutex:
            if self._waiters:
                self._waiters.popleft().release()
            else:
                self._free += 1

    def __enter__(self) -> FifoSlots:
        self.acquire()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


# Hashing and parsing hold the GIL most of the time. The threadpool runs up to 40 uploads at
# once; letting all of them into the CPU part only makes them take turns on the GIL (5 ms
# switch interval) while every request's latency grows. Two slots keep one upload computing
# while another waits for its fsync.
_CPU_SLOTS = FifoSlots(2)


class WriteGate:
    """Serialises the upload transactions of this process, and on SQLite of every process.

    SQLite has one writer at a time; a connection that finds the write lock taken polls it
    from its busy handler, sleeping 1, 2, 5, 10, 15, 20, 25 ... ms between tries. Ten
    concurrent uploads then spend more time asleep than the ~1 ms their transaction needs.
    Waiting on a lock instead wakes the next writer as soon as the previous one committed:
    a FIFO lock between threads, and an ``flock`` on ``<database>-uploads.lock``
    between the API processes of ``serve --api-workers N`` (the kernel wakes the waiter).
    Workers and CLI commands do not take it: SQLite's own lock stays the arbiter, the gate
    only makes the API's writers queue instead of poll. PostgreSQL needs no gate (row locks).
    """

    def __init__(self, lock_file: Path | None, *, serialise: bool) -> None:
        self._lock = FifoSlots(1) if serialise else None
        self._lock_file = lock_file
        self._fd: int | None = None

    @contextlib.contextmanager
    def __call__(self) -> Iterator[None]:
        if self._lock is None:
            yield
            return
        with self._lock:
            if self._lock_file is None:
                yield
                return
            if self._fd is None:
                self._fd = os.open(self._lock_file, os.O_RDWR | os.O_CREAT, 0o600)
            fcntl.flock(self._fd, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(self._fd, fcntl.LOCK_UN)


_gates: dict[str, WriteGate] = {}
_gates_lock = threading.Lock()


def write_gate(session_factory: sessionmaker[Session]) -> WriteGate:
    """The :class:`WriteGate` of the database behind ``session_factory`` (one per URL)."""
    engine = session_factory.kw["bind"]
    url = engine.url
    name = url.render_as_string(hide_password=True)
    with _gates_lock:
        gate = _gates.get(name)
        if gate is None:
            if url.get_backend_name() != "sqlite":
                gate = WriteGate(None, serialise=False)
            elif url.database and url.database != ":memory:":
                gate = WriteGate(Path(f"{url.database}-uploads.lock"), serialise=True)
            else:
                gate = WriteGate(None, serialise=True)
            _gates[name] = gate
    return gate


def ingest_bytes(
    data: bytes,
    *,
    crossing_id: int,
    crossing_code: str,
    key_id: int | None,
    session_factory: sessionmaker[Session],
    read_session_factory: sessionmaker[Session],
    store: FileStore,
    settings: Settings,
    key_last_used_at: dt.datetime | None = None,
    recorded_at: dt.datetime | None = None,
    fs_hz: float | None = None,
    recorded_at_fallback: dt.datetime | None = None,
    user_id: int | None = None,
) -> IngestOutcome:
    """Validate, store and enqueue one passage file (blocking: run it in a worker thread).

    Raises :class:`ProblemError` (4xx) for a refused file; nothing is written then. A
    duplicate is found by the insert itself (``ON CONFLICT DO NOTHING``), inside the write
    transaction; ``read_session_factory`` is accepted for the callers but no longer used (a
    separate look-up before parsing cost a session and a transaction on every upload).
    """
    if len(data) > settings.max_upload_bytes:
        raise too_large(settings.max_upload_bytes, "passage file")
    with _CPU_SLOTS:
        sha = content_key(data)
        recording = parse_passage(data, fs_hz=fs_hz, settings=settings)
    meta_crossing = recording.metadata.get("crossing")
    if meta_crossing and meta_crossing.strip() != crossing_code:
        raise ProblemError(
            422,
            "crossing_mismatch",
            f"the file's metadata names crossing {meta_crossing.strip()!r}, "
            f"but it was uploaded to {crossing_code!r}",
        )
    when = _recorded_at(recorded_at, recording, recorded_at_fallback)

    # Durable before the row that points to it is committed. Everything slow (hash, parse,
    # write, fsync) is done by now: the transaction below only inserts passage and job.
    key = store.put(data, key=sha)
    with write_gate(session_factory)(), session_factory() as session:
        try:
            passage = ingest.add_passage(
                session,
                crossing_id=crossing_id,
                sha256=sha,
                size_bytes=len(data),
                format=recording.format,
                storage_key=key,
                recorded_at=when,
                fs_hz=float(recording.fs_hz),
                duration_s=float(recording.duration_s),
                metadata=dict(recording.metadata),
                max_attempts=settings.job_max_attempts,
                uploaded_by_key_id=key_id,
                uploaded_by_user_id=user_id,
            )
            if passage is None:
                # Already stored (by an earlier or a concurrent upload): theirs stands.
                existing = ingest.find_stored(session, crossing_id, sha)
                session.rollback()
                if existing is None:  # cannot happen: the conflicting row is committed
                    raise RuntimeError(f"passage {sha} conflicted but is not visible")
                return _outcome(existing, True)
            if key_id is not None and (
                key_last_used_at is None
                or utcnow() - key_last_used_at >= keys_repo.LAST_USED_RESOLUTION
            ):
                keys_repo.touch(session, key_id)
            session.commit()
        except IntegrityError:
            # Defensive: the insert skips conflicts, but a raced UNIQUE violation means the same.
            session.rollback()
            existing = ingest.find_stored(session, crossing_id, sha)
            session.rollback()
            if existing is None:
                raise
            return _outcome(existing, True)
        return _outcome(passage, False)
