"""Reading zip and tar(.gz) archives of passage files without trusting them.

Nothing is ever extracted to disk: members are read into memory one at a time, bounded.
The whole archive is refused (before any member is stored) when it is hostile or absurd:

* a member name that is absolute, has a ``..`` component, a drive letter, a backslash
  traversal or a NUL byte (``unsafe_member_name``);
* a symlink, hard link, device or FIFO member (``unsafe_member_type``);
* more than ``max_members`` files (``too_many_members``);
* a declared or actual expanded size above ``max_expanded_bytes``, or an expansion ratio above
  :data:`MAX_RATIO` for content of more than :data:`RATIO_FLOOR_BYTES` (``archive_bomb``).

A member that is merely a bad passage file is reported per member by the caller.
"""

from __future__ import annotations

import datetime as dt
import io
import stat
import tarfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import PurePosixPath

from app.api.problems import ProblemError

# Real passage CSVs compress about 3-6x, gzip of zeros about 1000x.
MAX_RATIO = 100.0
# Tiny files can have huge ratios legitimately (a few header lines); only police real volume.
RATIO_FLOOR_BYTES = 1024 * 1024


@dataclass(frozen=True)
class Member:
    name: str
    data: bytes
    mtime: dt.datetime | None


def sniff_archive(data: bytes) -> str | None:
    """ "zip", "tar" (possibly compressed) or None."""
    if data[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
        return "zip"
    if data[:2] == b"\x1f\x8b" or data[:3] == b"BZh" or data[:6] == b"\xfd7zXZ\x00":
        return "tar"
    if len(data) >= 262 and data[257:262] == b"ustar":
        return "tar"
    return None


def check_member_name(name: str) -> None:
    """Refuse names that would escape an extraction directory on any OS."""
    bad = (
        not name
        or "\x00" in name
        or name.startswith(("/", "\\"))
        or (len(name) >= 2 and name[1] == ":")
        or any(part == ".." for part in name.replace("\\", "/").split("/"))
    )
    if bad:
        raise ProblemError(
            422,
            "unsafe_member_name",
            f"archive member name {name!r} is absolute or leaves the archive (path traversal);"
            " the archive was refused as a whole",
        )


def _skippable(name: str) -> bool:
    # Finder and editor litter, not passages.
    p = PurePosixPath(name.replace("\\", "/"))
    return p.name.startswith("._") or p.name == ".DS_Store" or "__MACOSX" in p.parts


def _bomb(detail: str) -> ProblemError:
    return ProblemError(413, "archive_bomb", detail + "; the archive was refused as a whole")


def _check_totals(expanded: int, compressed: int, max_expanded: int) -> None:
    if expanded > max_expanded:
        raise _bomb(f"archive expands to more than {max_expanded} bytes")
    if expanded > RATIO_FLOOR_BYTES and expanded > MAX_RATIO * max(compressed, 1):
        raise _bomb(
            f"archive expands {expanded / max(compressed, 1):.0f}x (limit {MAX_RATIO:.0f}x)"
        )


def _too_many(max_members: int) -> ProblemError:
    return ProblemError(413, "too_many_members", f"archive has more than {max_members} files")


def iter_members(
    data: bytes, *, max_members: int, max_expanded_bytes: int, max_member_bytes: int
) -> Iterator[Member | tuple[str, ProblemError]]:
    """Validate the archive structure, then yield its files.

    Yields a :class:`Member`, or ``(name, problem)`` for a member too large to read (that
    member is refused, the others go on). Raises :class:`ProblemError` for a refused archive;
    for a zip every check runs before the first member is yielded.
    """
    kind = sniff_archive(data)
    if kind == "zip":
        yield from _zip_members(data, max_members, max_expanded_bytes, max_member_bytes)
    elif kind == "tar":
        yield from _tar_members(data, max_members, max_expanded_bytes, max_member_bytes)
    else:
        raise ProblemError(
            415, "unsupported_archive", "the body is not a zip, tar or tar.gz archive"
        )


def _zip_members(
    data: bytes, max_members: int, max_expanded: int, max_member: int
) -> Iterator[Member | tuple[str, ProblemError]]:
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        infos = zf.infolist()
    except (zipfile.BadZipFile, ValueError, EOFError) as exc:
        raise ProblemError(422, "bad_archive", f"the zip archive cannot be read: {exc}") from None
    files = []
    for info in infos:
        check_member_name(info.filename)
        mode = info.external_attr >> 16
        if mode and (
            stat.S_ISLNK(mode)
            or stat.S_ISCHR(mode)
            or stat.S_ISBLK(mode)
            or stat.S_ISFIFO(mode)
            or stat.S_ISSOCK(mode)
        ):
            raise ProblemError(
                422,
                "unsafe_member_type",
                f"archive member {info.filename!r} is a link or special file;"
                " the archive was refused as a whole",
            )
        if info.is_dir() or _skippable(info.filename):
            continue
        files.append(info)
    if len(files) > max_members:
        raise _too_many(max_members)
    # Declared sizes first (cheap); actual bytes are counted again while reading, since the
    # central directory can lie.
    _check_totals(sum(i.file_size for i in files), len(data), max_expanded)
    expanded = 0
    for info in files:
        if info.file_size > max_member:
            yield info.filename, _member_too_large(info.filename, max_member)
            continue
        try:
            with zf.open(info) as fh:
                content = fh.read(max_member + 1)
        except Exception as exc:  # BadZipFile, zlib.error, NotImplementedError (method), ...
            yield (
                info.filename,
                ProblemError(
                    422, "bad_member", f"member {info.filename!r} cannot be decompressed: {exc}"
                ),
            )
            continue
        if len(content) > max_member:
            yield info.filename, _member_too_large(info.filename, max_member)
            continue
        expanded += len(content)
        _check_totals(expanded, len(data), max_expanded)
        try:
            mtime = dt.datetime(*info.date_time, tzinfo=dt.UTC)
        except ValueError:
            mtime = None
        yield Member(info.filename, content, mtime)


def _member_too_large(name: str, limit: int) -> ProblemError:
    return ProblemError(
        413, "payload_too_large", f"member {name!r} exceeds the limit of {limit} bytes"
    )


def _tar_members(
    data: bytes, max_members: int, max_expanded: int, max_member: int
) -> Iterator[Member | tuple[str, ProblemError]]:
    try:
        tf = tarfile.open(fileobj=io.BytesIO(data), mode="r:*")  # noqa: SIM115 (closed below)
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise ProblemError(422, "bad_archive", f"the tar archive cannot be read: {exc}") from None
    try:
        yield from _tar_read(tf, data, max_members, max_expanded, max_member)
    finally:
        tf.close()


def _tar_read(
    tf: tarfile.TarFile, data: bytes, max_members: int, max_expanded: int, max_member: int
) -> Iterator[Member | tuple[str, ProblemError]]:
    # Tar headers are interleaved with the data, so the structure is checked member by member
    # while streaming: the full list first (cheap: data is skipped, not kept), then the reads.
    infos = []
    count = 0
    try:
        for m in tf:
            check_member_name(m.name)
            if m.issym() or m.islnk() or m.isdev() or m.isfifo():
                raise ProblemError(
                    422,
                    "unsafe_member_type",
                    f"archive member {m.name!r} is a link or special file;"
                    " the archive was refused as a whole",
                )
            _check_totals(m.offset_data + m.size, len(data), max_expanded)
            if not m.isfile() or _skippable(m.name):
                continue
            count += 1
            if count > max_members:
                raise _too_many(max_members)
            infos.append(m)
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise ProblemError(422, "bad_archive", f"the tar archive cannot be read: {exc}") from None
    for m in infos:
        if m.size > max_member:
            yield m.name, _member_too_large(m.name, max_member)
            continue
        try:
            fh = tf.extractfile(m)
            content = fh.read() if fh is not None else b""
        except (tarfile.TarError, EOFError, OSError) as exc:
            yield (
                m.name,
                ProblemError(422, "bad_member", f"member {m.name!r} cannot be read: {exc}"),
            )
            continue
        mtime = dt.datetime.fromtimestamp(m.mtime, dt.UTC) if m.mtime else None
        yield Member(m.name, content, mtime)
