"""The content-addressed raw file store (no database)."""

from __future__ import annotations

import hashlib
import os
import threading

import pytest

from app.storage import FilesystemStore, content_key


def test_put_get_roundtrip_key_is_sha256(tmp_path):
    store = FilesystemStore(tmp_path / "store")
    data = b"t_s,acc_g\n0,1\n"
    key = store.put(data)
    assert key == hashlib.sha256(data).hexdigest() == content_key(data)
    assert store.exists(key)
    assert store.get(key) == data
    assert store.path_for(key).relative_to(store.root).parts[:2] == (key[:2], key[2:4])
    assert store.tmp_files() == []


def test_put_is_idempotent_and_concurrent_safe(tmp_path):
    store = FilesystemStore(tmp_path / "store")
    data = os.urandom(200_000)
    keys: list[str] = []
    threads = [threading.Thread(target=lambda: keys.append(store.put(data))) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(keys)) == 1
    assert store.keys() == [keys[0]]
    assert store.get(keys[0]) == data
    assert store.tmp_files() == []


def test_unknown_and_hostile_keys(tmp_path):
    store = FilesystemStore(tmp_path / "store")
    with pytest.raises(KeyError):
        store.get("0" * 64)
    assert not store.exists("../../etc/passwd")
    with pytest.raises(ValueError):
        store.path_for("../../etc/passwd")


def test_failed_write_leaves_no_temp_file(tmp_path, monkeypatch):
    store = FilesystemStore(tmp_path / "store")

    def boom(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        store.put(b"abc")
    assert store.tmp_files() == []
    assert store.keys() == []


def test_stale_temp_files_are_cleaned_on_open(tmp_path):
    root = tmp_path / "store"
    FilesystemStore(root)
    stale = root / ".tmp" / "x.part"
    stale.write_bytes(b"half")
    os.utime(stale, (0, 0))
    fresh = root / ".tmp" / "y.part"
    fresh.write_bytes(b"writing")
    store = FilesystemStore(root)
    assert store.tmp_files() == [fresh]
