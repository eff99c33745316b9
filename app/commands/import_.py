"""``crossmon import DIR --crossing CODE``: load a folder of passage files, resumably.

Two ways in, the same rules as an upload (validated, stored durably, queued, duplicates by
content hash):

* directly (default): into the database and file store of ``--data-dir`` /
  ``CROSSMON_DATABASE_URL``; files whose SHA-256 is already stored for the crossing are skipped
  before they are even parsed, so an interrupted import just runs again;
* through the API (``--url http://host:8000 --key <gateway key>``): each file is POSTed; the
  server answers 200 "duplicate" for content it has, without parsing it again.

Exit status 0 when every file was imported or skipped, 1 when some were refused (listed).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from app.commands._service import add_data_dir, settings_from_args

if TYPE_CHECKING:
    from app.config import Settings

NAME = "import"
HELP = "Import a folder of passage files for one crossing (resumable: skips stored files)."

SUFFIXES = (".csv", ".tsv", ".txt", ".npy", ".npz", ".gz")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, help="folder of passage files (searched recursively)")
    parser.add_argument("--crossing", required=True, metavar="CODE")
    parser.add_argument("--fs-hz", type=float, default=None, help="sample rate if files lack it")
    parser.add_argument("--url", default=None, help="upload through this API instead")
    parser.add_argument(
        "--key", default=os.environ.get("CROSSMON_GATEWAY_KEY"), help="gateway key for --url"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_data_dir(parser)


def find_files(root: Path) -> list[Path]:
    """Passage files under ``root``, sorted, hidden files and folders left out."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if not name.startswith(".") and name.lower().endswith(SUFFIXES):
                out.append(Path(dirpath) / name)
    return out


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    if not args.dir.is_dir():
        print(f"error: {args.dir} is not a directory", file=sys.stderr)
        return 2
    files = find_files(args.dir)
    try:
        if args.url:
            if not args.key:
                print("error: --url needs --key (or CROSSMON_GATEWAY_KEY)", file=sys.stderr)
                return 2
            sender: _HttpSender | _DirectSender = _HttpSender(
                args.url, args.key, args.crossing, args.fs_hz
            )
        else:
            sender = _DirectSender(settings_from_args(args), args.crossing, args.fs_hz)
    except _FatalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    counts = {"imported": 0, "skipped": 0, "refused": 0}
    refused: list[str] = []
    bar = tqdm(files, unit="file", disable=args.no_progress, file=sys.stderr)
    try:
        for path in bar:
            outcome, why = sender.send(path)
            counts[outcome] += 1
            if outcome == "refused":
                refused.append(f"{path}: {why}")
            bar.set_postfix(counts, refresh=False)
    except _FatalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
        sender.close()
    for line in refused:
        print(f"refused {line}", file=sys.stderr)
    print(
        f"{len(files)} files: {counts['imported']} imported, {counts['skipped']} already "
        f"stored, {counts['refused']} refused"
    )
    return 1 if refused else 0


class _FatalError(Exception):
    """Stop the import (unknown crossing, bad key): no point trying other files."""


class _DirectSender:
    def __init__(self, settings: Settings, code: str, fs_hz: float | None) -> None:
        from app.db import crossings as crossings_repo
        from app.db import ingest
        from app.db.session import make_engine, make_session_factory
        from app.storage import get_store

        self.settings = settings
        self.fs_hz = fs_hz
        self.engine = make_engine(settings.effective_database_url)
        self.factory = make_session_factory(self.engine)
        self.read_factory = make_session_factory(
            self.engine.execution_options(sqlite_begin="DEFERRED")
            if self.engine.dialect.name == "sqlite"
            else self.engine
        )
        self.store = get_store(settings)
        with self.read_factory() as s:
            crossing = crossings_repo.get_by_code(s, code)
            if crossing is None:
                self.engine.dispose()
                raise _FatalError(f"no crossing with code {code!r}")
            self.crossing_id, self.code = crossing.id, crossing.code
            # Resumable: one query up front, then no database round trip per stored file.
            self.known = ingest.known_hashes(s, crossing.id)

    def send(self, path: Path) -> tuple[str, str]:
        from app.api.ingestion import ingest_bytes
        from app.api.problems import ProblemError

        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() in self.known:
            return "skipped", ""
        try:
            outcome = ingest_bytes(
                data,
                crossing_id=self.crossing_id,
                crossing_code=self.code,
                key_id=None,
                session_factory=self.factory,
                read_session_factory=self.read_factory,
                store=self.store,
                settings=self.settings,
                fs_hz=self.fs_hz,
            )
        except ProblemError as exc:
            return "refused", f"{exc.code}: {exc.detail}"
        self.known.add(outcome.sha256)
        return ("skipped" if outcome.duplicate else "imported"), ""

    def close(self) -> None:
        self.engine.dispose()


class _HttpSender:
    def __init__(self, url: str, key: str, code: str, fs_hz: float | None) -> None:
        import httpx

        self.client = httpx.Client(
            base_url=url.rstrip("/"), headers={"Authorization": f"Bearer {key}"}, timeout=60
        )
        self.path = f"/api/v1/crossings/{code}/passages"
        self.params = {"fs_hz": fs_hz} if fs_hz else {}

    def send(self, path: Path) -> tuple[str, str]:
        ctype = "application/gzip" if path.suffix == ".gz" else "application/octet-stream"
        r = self.client.post(
            self.path,
            content=path.read_bytes(),
            headers={"Content-Type": ctype},
            params=self.params,
        )
        if r.status_code == 202:
            return "imported", ""
        if r.status_code == 200:
            return "skipped", ""
        try:
            body = r.json()
            why = f"{body.get('code')}: {body.get('detail')}"
        except ValueError:
            why = r.text[:200]
        if r.status_code in (401, 403, 404):
            raise _FatalError(f"HTTP {r.status_code} {why}")
        return "refused", f"HTTP {r.status_code} {why}"

    def close(self) -> None:
        self.client.close()
