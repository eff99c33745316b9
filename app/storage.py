"""Content-addressed store of the raw passage files.

Every accepted upload is written here, durably, *before* the API answers 2xx: the key is the
SHA-256 hex digest of the bytes exactly as uploaded (compressed files stay compressed), so the
same content always lands under the same key and a repeated ``put`` is a cheap no-op.

The interface
-------------
``FileStore`` is a small protocol so that the API and the workers can share raw files across
machines without changing any caller:

``put(data, *, key=None) -> key``
    Store the bytes and return their SHA-256 hex key. Must be durable when it returns (the API
    acknowledges the upload right after) and idempotent (same bytes, same key, no error).
    ``key``, when given, is the caller's own :func:`content_key` of ``data`` (the API has
    already hashed the upload; hashing 400 KB again costs a quarter of a millisecond).
``get(key) -> bytes``
    The exact bytes; ``KeyError`` if the key is unknown.
``exists(key) -> bool``
    Whether the key is stored (used by the resumable import and by tests).

Implementations
---------------
``FilesystemStore(root)`` (this module): one file per key under ``root/ab/cd/<key>``. A write
goes to a temporary file in ``root/.tmp`` (same file system, so the rename is atomic), is
fsync'ed, renamed into place, and the directory entry is fsync'ed too (as are the entries of
``ab/`` and ``ab/cd/`` in their parents when the write created them). A crash leaves either
the whole file or nothing under its key; at worst an orphan in ``.tmp`` that
``FilesystemStore.cleanup_tmp`` removes (it runs when the store is opened).

Several machines: point ``CROSSMON_STORE_DIR`` of every API and worker process at the same
shared volume (NFS, CephFS, a docker named volume on one host). ``rename`` and ``fsync`` keep
their meaning on NFSv4 and CephFS.

An S3-compatible store (MinIO, Ceph RGW, AWS S3) implements the same three methods:
``put`` = ``PutObject`` of ``<prefix>/<key>`` (S3 acknowledges only once the object is durable;
send ``x-amz-checksum-sha256`` so the server verifies the bytes), ``get`` = ``GetObject``,
``exists`` = ``HeadObject``. Such a class only has to be returned by :func:`get_store` for a
``store_url`` such as ``s3://bucket/prefix``; nothing else in the service changes.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from app.config import Settings

_KEY_RE = re.compile(r"^[0-9a-f]{64}$")
_TMP_DIR = ".tmp"
# Temp files older than this are leftovers of a crashed writer, never an ongoing write.
_STALE_TMP_S = 3600.0


def content_key(data: bytes) -> str:
    """SHA-256 hex digest of ``data``: the store key and the passage's ``sha256``."""
    return hashlib.sha256(data).hexdigest()


@runtime_checkable
class FileStore(Protocol):
    """Where raw passage files live (see the module docstring for the contract)."""

    def put(self, data: bytes, *, key: str | None = None) -> str: ...

    def get(self, key: str) -> bytes: ...

    def exists(self, key: str) -> bool: ...


def _fsync_dir(path: Path) -> None:
    # The rename is only durable once the directory entry itself reached the disk.
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _make_dirs(path: Path) -> None:
    """``mkdir -p path``, durably: a directory created here is fsync'ed into its parent, else
    a crash could lose ``ab/cd/`` and with it a file acknowledged inside."""
    if path.is_dir():
        return
    _make_dirs(path.parent)
    # A concurrent writer may have just created it without having synced it yet: sync anyway.
    with contextlib.suppress(FileExistsError):
        path.mkdir()
    _fsync_dir(path.parent)


class FilesystemStore:
    """Content-addressed files under ``root`` (a local directory or a shared volume)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.tmp_dir = self.root / _TMP_DIR
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        self.cleanup_tmp()

    def path_for(self, key: str) -> Path:
        """Path of the file for ``key``; ``ValueError`` for anything but a sha256 hex key."""
        if not _KEY_RE.match(key):
            # Keys come from our own database, but never let one escape the root.
            raise ValueError(f"not a sha256 hex key: {key!r}")
        return self.root / key[:2] / key[2:4] / key

    def put(self, data: bytes, *, key: str | None = None) -> str:
        """Store ``data`` durably; return its SHA-256 hex key (idempotent).

        ``key``: the caller's :func:`content_key` of ``data``, to skip hashing it again.
        """
        key = key or content_key(data)
        final = self.path_for(key)
        if final.exists():
            return key
        _make_dirs(final.parent)
        fd, tmp_name = tempfile.mkstemp(prefix=key[:16] + ".", suffix=".part", dir=self.tmp_dir)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fdatasync(fh.fileno())  # data and size; the mtime is not worth a write
            # os.replace is atomic on one file system; a concurrent writer of the same
            # content replaces identical bytes, so the race is harmless.
            os.replace(tmp_name, final)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp_name)
            raise
        _fsync_dir(final.parent)
        return key

    def get(self, key: str) -> bytes:
        """The stored bytes of ``key``; ``KeyError`` if absent."""
        try:
            return self.path_for(key).read_bytes()
        except (FileNotFoundError, ValueError) as exc:
            raise KeyError(key) from exc

    def exists(self, key: str) -> bool:
        """Whether ``key`` is stored."""
        try:
            return self.path_for(key).is_file()
        except ValueError:
            return False

    def delete(self, key: str) -> None:
        """Remove ``key`` (maintenance only: the service never deletes raw files)."""
        with contextlib.suppress(FileNotFoundError):
            self.path_for(key).unlink()

    def keys(self) -> list[str]:
        """Every stored key (maintenance and tests; walks the whole tree)."""
        return sorted(
            p.name for p in self.root.glob("??/??/*") if p.is_file() and _KEY_RE.match(p.name)
        )

    def tmp_files(self) -> list[Path]:
        """Temporary files currently present (normally none between requests)."""
        return sorted(p for p in self.tmp_dir.iterdir() if p.is_file())

    def cleanup_tmp(self, older_than_s: float = _STALE_TMP_S) -> int:
        """Remove temp files left by a crashed writer; return how many were removed."""
        now = time.time()
        removed = 0
        for p in self.tmp_files():
            with contextlib.suppress(FileNotFoundError):
                if now - p.stat().st_mtime > older_than_s:
                    p.unlink()
                    removed += 1
        return removed


def get_store(settings: Settings) -> FileStore:
    """The store configured by ``settings`` (filesystem under ``effective_store_dir``)."""
    return FilesystemStore(settings.effective_store_dir)
