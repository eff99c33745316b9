"""Read one train passage from bytes: format detection, validation, clear errors.

CONTRACT: ``read_passage``, ``Recording`` and ``PassageFileError`` are what the rest of the
system relies on (docs/CONTRACTS.md). The file format reference for gateway integrators is
docs/passage-files.md; keep it in step with ``ERROR_CODES`` below.

Supported content (detected from the bytes, never from a file name):

- CSV / TSV text, UTF-8: optional ``# key: value`` metadata lines at the top, a header row,
  then one acceleration column or a time column plus an acceleration column;
- NumPy ``.npy``: one 1-D numeric array, acceleration in g;
- NumPy ``.npz``: ``acc_g`` or ``acc_mps2``, optionally ``fs_hz``, ``t_s`` and scalar metadata;
- any of these gzip-compressed (decompressed in bounded chunks: gzip bombs are refused).

Everything that cannot be accepted raises :class:`PassageFileError` with a stable ``code``;
no other exception escapes :func:`read_passage` (tests/processing/test_passage_file_fuzz.py).
"""

from __future__ import annotations

import functools
import io
import math
import re
import warnings
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

DEFAULT_MAX_DURATION_S = 120.0
G_MPS2 = 9.80665

# Shortest recording that can hold a bogie passage worth analysing.
MIN_DURATION_S = 1.0
# Highest sample rate accepted. It also bounds how much data an upload may expand to before
# its own sample rate is known (120 s x 100 kHz = 12 M samples).
MAX_FS_HZ = 100_000.0
# Budget of bytes per sample when bounding decompression and text size: a generous CSV row
# ("119.99995,-12.345678901234567\n" is 30 bytes; "%.18e,%.18e" rows are 52).
_BYTES_PER_SAMPLE = 64
_BYTES_SLACK = 1 << 20  # header, metadata lines, npz directory
_GZIP_CHUNK = 1 << 20
# Relative tolerances. A time column written with 6 decimals at 25.6 kHz jitters by ~2.6 % per
# step from rounding alone; a missing sample is a 100 % jump. Sample rates given in two places
# must agree to 0.1 % (far above clock drift, far below any real rate mix-up).
_TIME_JITTER_REL = 0.05
_FS_AGREE_REL = 1e-3
_MAX_META_LINES = 256
_MAX_LINE_CHARS = 4096
_MAX_NPZ_MEMBERS = 64
_MAX_NPY_HEADER = 10_000

GZIP_MAGIC = b"\x1f\x8b"
NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")

# Every code read_passage can raise, with what it means. docs/passage-files.md lists the same
# codes (a test keeps them in step).
ERROR_CODES: dict[str, str] = {
    "invalid_argument": "the call itself is wrong (data is not bytes, a limit is not positive)",
    "empty": "no bytes, or only whitespace",
    "unknown_format": "not gzip, .npy, .npz or CSV/TSV text (binary data)",
    "bad_encoding": "text that is not valid UTF-8",
    "too_large": "the (decompressed) file is larger than the limits allow",
    "corrupt_gzip": "gzip data that cannot be decompressed (bad header, CRC, trailing bytes)",
    "truncated_gzip": "gzip stream that ends before its end marker",
    "corrupt_npy": "a .npy whose header cannot be read or whose length is wrong",
    "truncated_npy": "a .npy with fewer data bytes than its header declares",
    "bad_dtype": "an array that does not hold real numbers",
    "not_1d": "an acceleration array that is not one-dimensional",
    "corrupt_npz": "a .npz (zip) archive that cannot be read",
    "bad_npz_keys": "a .npz without exactly one of acc_g / acc_mps2, or with a bad fs_hz / t_s",
    "bad_header": "a CSV/TSV header row with unknown, duplicate or too many columns",
    "unknown_unit": "an acceleration unit other than g or m/s^2",
    "unit_conflict": "the unit metadata line contradicts the column name",
    "bad_metadata": "a metadata line or value that cannot be read",
    "no_data": "a header but no sample rows",
    "non_numeric": "a cell that is not a number",
    "ragged_rows": "a row with a different number of cells than the header",
    "non_finite": "NaN or infinite samples",
    "missing_fs": "no sample rate anywhere (argument, metadata, fs_hz field, time column)",
    "invalid_fs": "a sample rate that is not a positive finite number",
    "fs_out_of_range": "a sample rate above the supported maximum",
    "fs_conflict": "two sample-rate sources disagree",
    "irregular_time": "a time column that does not advance in regular steps",
    "too_short": "shorter than 1 s",
    "too_long": "longer than max_duration_s",
    "too_many_samples": "more samples than max_samples",
}


class PassageFileError(ValueError):
    """A passage file that cannot be accepted.

    ``code`` is a stable machine-readable slug (e.g. ``"empty"``, ``"non_finite"``,
    ``"missing_fs"``, ``"too_short"``); ``str(err)`` is a sentence a gateway integrator understands.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class Recording:
    """One passage: vertical sleeper acceleration in g (positive down) sampled at ``fs_hz``."""

    acc_g: np.ndarray
    fs_hz: float
    format: str  # "csv", "tsv", "npy", "npz" (+ ".gz" when compressed)
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return self.acc_g.size / self.fs_hz


# --------------------------------------------------------------------------------------------
# Limits


@dataclass(frozen=True)
class _Limits:
    max_duration_s: float
    max_samples: int | None
    fs_hint_hz: float | None  # the explicit fs argument, if any

    @property
    def samples(self) -> int:
        """Most samples a file may hold before its own sample rate is known."""
        fs = self.fs_hint_hz if self.fs_hint_hz is not None else MAX_FS_HZ
        by_duration = math.ceil(self.max_duration_s * fs) + 1
        if self.max_samples is not None:
            return min(by_duration, self.max_samples)
        return by_duration

    @property
    def bytes(self) -> int:
        return self.samples * _BYTES_PER_SAMPLE + _BYTES_SLACK

    def too_many(self, n: int) -> PassageFileError:
        if self.max_samples is not None and n > self.max_samples:
            return PassageFileError(
                "too_many_samples",
                f"the file holds {n} samples; at most {self.max_samples} samples are accepted",
            )
        if self.fs_hint_hz is not None:
            held = f"{n} samples ({_fmt(n / self.fs_hint_hz)} s at {_fmt(self.fs_hint_hz)} Hz)"
        else:
            held = (
                f"{n} samples, more than {_fmt(self.max_duration_s)} s even at the highest "
                f"supported sample rate ({_fmt(MAX_FS_HZ)} Hz)"
            )
        return PassageFileError(
            "too_long",
            f"the file holds {held}; recordings longer than {_fmt(self.max_duration_s)} s are "
            "not accepted",
        )


def _fmt(x: float) -> str:
    """Short human-readable number for messages."""
    return f"{x:.6g}"


# --------------------------------------------------------------------------------------------
# Entry point


def read_passage(
    data: bytes,
    *,
    fs_hz: float | None = None,
    max_duration_s: float = DEFAULT_MAX_DURATION_S,
    max_samples: int | None = None,
) -> Recording:
    """Parse one passage file (CSV/TSV, .npy, .npz, optionally gzip) into a :class:`Recording`.

    Parameters
    ----------
    data : bytes
        The whole file. The format is detected from the content.
    fs_hz : float, optional
        Sample rate in Hz given by the caller. Required when the file carries none (a bare
        ``.npy`` or a single-column CSV without ``# fs_hz:``); when the file does carry one, the
        two must agree within 0.1 %.
    max_duration_s : float
        Longest accepted recording in seconds (default 120 s).
    max_samples : int, optional
        Most samples accepted, whatever the sample rate. Also tightens the decompression limit.

    Returns
    -------
    Recording
        ``acc_g`` float64 1-D in g (positive down), ``fs_hz`` in Hz, ``format`` (``"csv"``,
        ``"tsv"``, ``"npy"``, ``"npz"``, with ``".gz"`` appended when compressed) and the
        file's metadata with lower-case keys.

    Raises
    ------
    PassageFileError
        For every input that cannot be accepted, with ``code`` one of ``ERROR_CODES``. No other
        exception is raised.
    """
    data, limits = _checked_call(data, fs_hz, max_duration_s, max_samples)
    if _blank(data):
        raise PassageFileError("empty", "the file is empty: it contains no samples")
    data, suffix = _unpacked(data, limits)
    parsed, fmt = _parsed_content(data, limits)
    fs = _resolve_fs(limits.fs_hint_hz, parsed)
    acc_g = parsed.acc
    if parsed.unit == "mps2":
        acc_g = acc_g / G_MPS2
    _check_length(acc_g.size, fs, limits)
    return Recording(
        acc_g=np.ascontiguousarray(acc_g, dtype=np.float64),
        fs_hz=fs,
        format=fmt + suffix,
        metadata=parsed.metadata,
    )


def _checked_call(
    data: bytes, fs_hz: float | None, max_duration_s: float, max_samples: int | None
) -> tuple[bytes, _Limits]:
    """The arguments of :func:`read_passage` checked: the file as bytes and its limits.

    Parameters
    ----------
    data : bytes
        The file (a bytearray or memoryview is copied to bytes; anything else is refused).
    fs_hz : float or None
        Sample rate given by the caller, Hz.
    max_duration_s : float
        Longest accepted recording, s.
    max_samples : int or None
        Most samples accepted.
    """
    if isinstance(data, bytearray | memoryview):
        data = bytes(data)
    if not isinstance(data, bytes):
        raise PassageFileError(
            "invalid_argument", f"the passage file must be bytes, not {type(data).__name__}"
        )
    fs_arg = _check_fs_argument(fs_hz)
    if not _positive_finite(max_duration_s):
        raise PassageFileError(
            "invalid_argument", f"max_duration_s must be a positive number, not {max_duration_s!r}"
        )
    if max_samples is not None and (
        isinstance(max_samples, bool)
        or not isinstance(max_samples, int | np.integer)
        or max_samples <= 0
    ):
        raise PassageFileError(
            "invalid_argument", f"max_samples must be a positive integer, not {max_samples!r}"
        )
    limits = _Limits(
        float(max_duration_s), None if max_samples is None else int(max_samples), fs_arg
    )
    return data, limits


def _unpacked(data: bytes, limits: _Limits) -> tuple[bytes, str]:
    """The file's content, gunzipped if it is gzip, and the format suffix (``".gz"`` or "").

    Parameters
    ----------
    data : bytes
        The whole (non-blank) file.
    limits : _Limits
        Bound of the (decompressed) size, bytes.
    """
    suffix = ""
    if data.startswith(GZIP_MAGIC):
        data = _gunzip(data, limits.bytes)
        suffix = ".gz"
        if _blank(data):
            raise PassageFileError(
                "empty", "the gzip file decompresses to nothing: it contains no samples"
            )
        if data.startswith(GZIP_MAGIC):
            raise PassageFileError(
                "unknown_format",
                "the file is gzip inside gzip; compress the passage file only once",
            )
    elif len(data) > limits.bytes:
        raise PassageFileError(
            "too_large",
            f"the file is {len(data)} bytes; at most {limits.bytes} bytes are accepted for "
            f"{limits.samples} samples",
        )
    return data, suffix


def _parsed_content(data: bytes, limits: _Limits) -> tuple[_Parsed, str]:
    """The content parsed by the reader of its format (.npy, .npz or CSV/TSV text) and the
    format name (``"npy"``, ``"npz"``, ``"csv"`` or ``"tsv"``)."""
    if data.startswith(NPY_MAGIC):
        return _read_npy_passage(data, limits), "npy"
    if data.startswith(ZIP_MAGICS):
        return _read_npz_passage(data, limits), "npz"
    parsed = _read_text_passage(data, limits)
    return parsed, parsed.fmt


def _check_length(n: int, fs: float, limits: _Limits) -> None:
    """Refuse ``n`` samples at ``fs`` Hz beyond ``limits`` or shorter than MIN_DURATION_S (s)."""
    if limits.max_samples is not None and n > limits.max_samples:
        raise limits.too_many(n)
    duration_s = n / fs
    # Half a sample of slack so that exactly max_duration_s * fs samples pass.
    if duration_s > limits.max_duration_s + 0.5 / fs:
        raise PassageFileError(
            "too_long",
            f"the recording is {_fmt(duration_s)} s long ({n} samples at {_fmt(fs)} Hz); "
            f"recordings longer than {_fmt(limits.max_duration_s)} s are not accepted",
        )
    if duration_s < MIN_DURATION_S:
        raise PassageFileError(
            "too_short",
            f"the recording is only {_fmt(duration_s)} s long ({n} samples at {_fmt(fs)} Hz); "
            f"at least {_fmt(MIN_DURATION_S)} s is needed",
        )


@dataclass
class _Parsed:
    acc: np.ndarray  # float64 1-D, finite, in `unit`
    unit: str  # "g" or "mps2"
    metadata: dict[str, str]
    # Sample-rate sources found in the file: (description, fs_hz).
    fs_sources: list[tuple[str, float]]
    fmt: str = ""


def _blank(data: bytes) -> bool:
    # Only strip the whole buffer when its start is blank (stripping copies it).
    return not data[:4096].strip() and not data.strip()


def _positive_finite(x: object) -> bool:
    if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating):
        return False
    return bool(np.isfinite(x) and x > 0)


def _check_fs_argument(fs_hz: object) -> float | None:
    if fs_hz is None:
        return None
    if not _positive_finite(fs_hz):
        raise PassageFileError(
            "invalid_fs", f"the sample rate given (fs_hz={fs_hz!r}) must be a positive number in Hz"
        )
    fs = float(fs_hz)  # type: ignore[arg-type]
    _check_fs_range(fs, "the sample rate given (fs_hz)")
    return fs


def _check_fs_range(fs: float, source: str) -> None:
    if fs > MAX_FS_HZ:
        raise PassageFileError(
            "fs_out_of_range",
            f"{source} is {_fmt(fs)} Hz; at most {_fmt(MAX_FS_HZ)} Hz is supported",
        )


def _resolve_fs(fs_arg: float | None, parsed: _Parsed) -> float:
    sources = list(parsed.fs_sources)
    if fs_arg is not None:
        sources.insert(0, ("the sample rate given with the file (fs_hz, --fs-hz)", fs_arg))
    if not sources:
        raise PassageFileError(
            "missing_fs",
            "the sample rate is unknown: give it with the file (the fs_hz request parameter, "
            "crossmon analyze --fs-hz), a '# fs_hz: 20000' "
            "metadata line, an fs_hz field (.npz) or a time column t_s",
        )
    first_name, first = sources[0]
    for name, value in sources[1:]:
        if abs(value - first) > _FS_AGREE_REL * first:
            raise PassageFileError(
                "fs_conflict",
                f"{first_name} is {_fmt(first)} Hz but {name} is {_fmt(value)} Hz; they must "
                f"agree within {_FS_AGREE_REL:.1%}",
            )
    return first


def _parse_fs_value(text: str, source: str) -> float:
    try:
        fs = float(text)
    except ValueError:
        raise PassageFileError(
            "invalid_fs", f"{source} is {text!r}, which is not a number in Hz"
        ) from None
    if not (math.isfinite(fs) and fs > 0):
        raise PassageFileError(
            "invalid_fs", f"{source} is {text!r}; the sample rate must be a positive number in Hz"
        )
    _check_fs_range(fs, source)
    return fs


def _check_finite(acc: np.ndarray, where: str, line_of: object = None) -> None:
    bad = ~np.isfinite(acc)
    if bad.any():
        i = int(np.argmax(bad))
        count = int(bad.sum())
        loc = line_of(i) if callable(line_of) else f"sample {i}"
        raise PassageFileError(
            "non_finite",
            f"{where} contains {count} NaN or infinite value(s); the first is {float(acc[i])!r} at "
            f"{loc}",
        )


# --------------------------------------------------------------------------------------------
# gzip


def _gunzip(data: bytes, limit: int) -> bytes:
    """Decompress gzip in bounded chunks; refuse more than ``limit`` bytes of output."""
    out = io.BytesIO()  # getvalue() hands over its buffer: no second copy as b"".join makes
    total = 0
    buf = data
    while True:  # one iteration per gzip member (concatenated members are valid gzip)
        d = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
        while not d.eof:
            try:
                chunk = d.decompress(buf, _GZIP_CHUNK)
            except zlib.error as e:
                raise PassageFileError(
                    "corrupt_gzip", f"the gzip data is corrupt and cannot be decompressed ({e})"
                ) from None
            total += len(chunk)
            if total > limit:
                raise PassageFileError(
                    "too_large",
                    f"the gzip file expands to more than {limit} bytes, more than the sample "
                    "limit allows; it is refused (possible gzip bomb)",
                )
            out.write(chunk)
            buf = d.unconsumed_tail
            if not buf and not chunk and not d.eof:
                raise PassageFileError(
                    "truncated_gzip",
                    f"the gzip file is truncated: the compressed stream ends after {len(data)} "
                    "bytes without its end marker; upload the complete file",
                )
        rest = d.unused_data
        if not rest or not rest.strip(b"\x00"):
            break  # trailing zero padding is tolerated, as gzip(1) does
        if not rest.startswith(GZIP_MAGIC):
            raise PassageFileError(
                "corrupt_gzip",
                f"the gzip file has {len(rest)} unexpected bytes after the compressed stream",
            )
        buf = rest
    return out.getvalue()


# --------------------------------------------------------------------------------------------
# .npy / .npz


def _npy_header(buf: bytes, what: str) -> tuple[tuple[int, ...], np.dtype, int]:
    """Read a .npy header safely: (shape, dtype, offset of the data). Never allocates data."""
    bio = io.BytesIO(buf)
    try:
        major, minor = np.lib.format.read_magic(bio)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if (major, minor) == (1, 0):
                shape, _fortran, dtype = np.lib.format.read_array_header_1_0(
                    bio, max_header_size=_MAX_NPY_HEADER
                )
            elif (major, minor) == (2, 0):
                shape, _fortran, dtype = np.lib.format.read_array_header_2_0(
                    bio, max_header_size=_MAX_NPY_HEADER
                )
            else:
                raise PassageFileError(
                    "corrupt_npy",
                    f"{what} is .npy version {major}.{minor}; only versions 1.0 and 2.0 "
                    "(written by numpy.save) are supported",
                )
    except PassageFileError:
        raise
    except Exception as e:  # numpy's header parser: ValueError, EOFError, SyntaxError, ...
        raise PassageFileError(
            "corrupt_npy", f"{what} has an unreadable .npy header ({_short(e)})"
        ) from None
    return shape, dtype, bio.tell()


def _short(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def _npy_array(buf: bytes, what: str, limits: _Limits, *, max_count: int) -> np.ndarray:
    """Decode a whole .npy held in ``buf`` into a float64 array (any shape), bounded."""
    shape, dtype, offset = _npy_header(buf, what)
    if (
        dtype.hasobject
        or dtype.fields is not None
        or dtype.subdtype is not None
        or (dtype.kind not in "fiu")
    ):
        raise PassageFileError(
            "bad_dtype",
            f"{what} has dtype {dtype.str!r}; acceleration must be stored as real numbers "
            "(float64, float32 or integers)",
        )
    if any(s < 0 for s in shape):
        raise PassageFileError("corrupt_npy", f"{what} declares an invalid shape {shape}")
    count = math.prod(shape)
    if count > max_count:
        raise limits.too_many(count)
    need = count * dtype.itemsize
    have = len(buf) - offset
    if have < need:
        raise PassageFileError(
            "truncated_npy",
            f"{what} is truncated: its header declares {count} values ({need} bytes) but only "
            f"{have} bytes follow",
        )
    if have > need:
        raise PassageFileError(
            "corrupt_npy",
            f"{what} has {have - need} unexpected bytes after its {count} declared values",
        )
    flat = np.frombuffer(buf, dtype=dtype, count=count, offset=offset)
    # a signalling NaN warns when cast; it is refused as non-finite right after, by name
    with np.errstate(invalid="ignore"):
        return flat.astype(np.float64).reshape(shape)


def _as_acc_vector(arr: np.ndarray, what: str) -> np.ndarray:
    if arr.ndim != 1:
        raise PassageFileError(
            "not_1d",
            f"{what} has shape {arr.shape}; expected a 1-D array of acceleration samples "
            "(one value per sample)",
        )
    return arr


def _read_npy_passage(data: bytes, limits: _Limits) -> _Parsed:
    arr = _npy_array(data, "the .npy file", limits, max_count=limits.samples)
    acc = _as_acc_vector(arr, "the .npy array")
    _check_finite(acc, "the .npy array")
    return _Parsed(acc=acc, unit="g", metadata={}, fs_sources=[])


_ACC_KEYS = {"acc_g": "g", "acc_mps2": "mps2"}
_TIME_KEYS = {"t_s": 1.0, "time_s": 1.0}


def _read_npz_passage(data: bytes, limits: _Limits) -> _Parsed:
    """.npz archive: one of acc_g / acc_mps2, optionally fs_hz, a time array, scalar metadata.

    Parameters
    ----------
    data : bytes
        The (decompressed) file.
    limits : _Limits
        Most samples and bytes accepted per member.
    """
    zf, members = _open_npz(data)
    acc_key = _npz_acc_key(members)
    acc = _as_acc_vector(
        _load_npz_member(zf, members[acc_key], acc_key, limits, limits.samples),
        f"the .npz member '{acc_key}'",
    )
    _check_finite(acc, f"the .npz member '{acc_key}'")
    unit = _ACC_KEYS[acc_key]
    fs_sources, metadata = _npz_fields(zf, members, acc_key, acc.size, limits)
    _validate_metadata(metadata, "the .npz archive")
    if "unit" in metadata:
        declared = _parse_unit(metadata["unit"], "the .npz field 'unit'")
        if declared != unit:
            raise PassageFileError(
                "unit_conflict",
                f"the .npz field 'unit' says {metadata['unit']!r} but the acceleration is "
                f"stored as '{acc_key}'",
            )
    return _Parsed(acc=acc, unit=unit, metadata=metadata, fs_sources=fs_sources)


def _open_npz(data: bytes) -> tuple[zipfile.ZipFile, dict[str, zipfile.ZipInfo]]:
    """The archive and its members by key (member name without ``.npy``)."""
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        infos = zf.infolist()
    except Exception as e:  # zipfile raises many types on hostile archives
        raise PassageFileError(
            "corrupt_npz", f"the .npz (zip) archive cannot be read ({_short(e)})"
        ) from None
    if len(infos) > _MAX_NPZ_MEMBERS:
        raise PassageFileError(
            "corrupt_npz",
            f"the .npz archive has {len(infos)} members; at most {_MAX_NPZ_MEMBERS} are accepted",
        )
    members: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        name = info.filename
        key = name[:-4] if name.endswith(".npy") else name
        if key in members:
            raise PassageFileError("bad_npz_keys", f"the .npz archive has '{key}' twice")
        members[key] = info
    return zf, members


def _npz_acc_key(members: dict[str, zipfile.ZipInfo]) -> str:
    """The one acceleration key of the archive (``"acc_g"`` or ``"acc_mps2"``)."""
    acc_keys = [k for k in _ACC_KEYS if k in members]
    if len(acc_keys) != 1:
        found = ", ".join(repr(k) for k in sorted(members)) or "none"
        problem = "both" if acc_keys else "neither"
        raise PassageFileError(
            "bad_npz_keys",
            f"the .npz archive must hold exactly one of 'acc_g' or 'acc_mps2' ({problem} "
            f"found; keys present: {found})",
        )
    return acc_keys[0]


def _read_npz_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str) -> bytes:
    """The bytes of member ``key`` (``info``); a damaged member is a ``corrupt_npz`` error."""
    try:
        return zf.read(info)
    except Exception as e:
        raise PassageFileError(
            "corrupt_npz", f"the .npz member '{key}' cannot be read ({_short(e)})"
        ) from None


def _load_npz_member(
    zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str, limits: _Limits, max_count: int
) -> np.ndarray:
    """Member ``key`` (``info``) as a float64 array of at most ``max_count`` values, bounded."""
    if info.file_size > limits.bytes:
        raise PassageFileError(
            "too_large",
            f"the .npz member '{key}' expands to {info.file_size} bytes; at most "
            f"{limits.bytes} bytes are accepted",
        )
    raw = _read_npz_member(zf, info, key)
    return _npy_array(raw, f"the .npz member '{key}'", limits, max_count=max_count)


def _npz_fields(
    zf: zipfile.ZipFile,
    members: dict[str, zipfile.ZipInfo],
    acc_key: str,
    n_acc: int,
    limits: _Limits,
) -> tuple[list[tuple[str, float]], dict[str, str]]:
    """The members other than ``acc_key``, by key: the sample-rate sources (description, Hz)
    of fs_hz and a time array of ``n_acc`` samples, and the scalar metadata as text."""
    fs_sources: list[tuple[str, float]] = []
    metadata: dict[str, str] = {}
    for key in sorted(members):
        if key == acc_key:
            continue
        lkey = key.lower()
        if lkey == "fs_hz":
            fs_sources.append(
                ("the .npz field fs_hz", _npz_fs_field(zf, members[key], key, limits))
            )
        elif lkey in _TIME_KEYS:
            fs = _npz_time_fs(zf, members[key], key, acc_key, n_acc, limits)
            fs_sources.append((f"the time array '{key}'", fs))
        elif _META_KEY.match(lkey):
            value = _npz_scalar_text(members[key], zf, key, limits)
            if value is not None:
                metadata[lkey] = value
    return fs_sources, metadata


def _npz_fs_field(zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str, limits: _Limits) -> float:
    """The sample rate stored in the fs_hz member ``key``, Hz."""
    arr = _load_npz_member(zf, info, key, limits, 1024)
    if arr.size != 1:
        raise PassageFileError(
            "bad_npz_keys",
            f"the .npz member 'fs_hz' must be a single number, not shape {arr.shape}",
        )
    return _parse_fs_value(repr(float(arr.ravel()[0])), "the .npz field fs_hz")


def _npz_time_fs(
    zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str, acc_key: str, n_acc: int, limits: _Limits
) -> float:
    """The sample rate (Hz) from the time array member ``key`` (s), which must match the
    ``n_acc`` samples of ``acc_key`` one to one."""
    t = _load_npz_member(zf, info, key, limits, limits.samples)
    if t.ndim != 1 or t.size != n_acc:
        raise PassageFileError(
            "bad_npz_keys",
            f"the .npz member '{key}' has shape {t.shape} but '{acc_key}' has "
            f"{n_acc} samples; a time array must match it one to one",
        )
    _check_finite(t, f"the .npz member '{key}'")
    return _fs_from_time(t * _TIME_KEYS[key.lower()], key, None)


def _npz_scalar_text(
    info: zipfile.ZipInfo, zf: zipfile.ZipFile, key: str, limits: _Limits
) -> str | None:
    """A scalar metadata member as text; non-scalar extra arrays are ignored (not read)."""
    if info.file_size > 64 * 1024:
        return None  # an extra data array, not metadata
    raw = _read_npz_member(zf, info, key)
    what = f"the .npz member '{key}'"
    shape, dtype, offset = _npy_header(raw, what)
    if math.prod(shape) != 1 or any(s < 0 for s in shape):
        return None
    if dtype.kind in "US" and dtype.fields is None and dtype.subdtype is None:
        need = dtype.itemsize
        if len(raw) - offset != need:
            raise PassageFileError("corrupt_npy", f"{what} has the wrong length for its header")
        value = np.frombuffer(raw, dtype=dtype, count=1, offset=offset)[0]
        if isinstance(value, bytes):
            try:
                return value.decode("utf-8").strip()
            except UnicodeDecodeError:
                raise PassageFileError("bad_metadata", f"{what} is not valid UTF-8 text") from None
        return str(value).strip()
    if dtype.kind in "fiu" and dtype.fields is None and dtype.subdtype is None:
        v = float(_npy_array(raw, what, limits, max_count=1).ravel()[0])
        return str(int(v)) if dtype.kind in "iu" else repr(v)
    return None


# --------------------------------------------------------------------------------------------
# Metadata (shared by text and npz)

_META_KEY = re.compile(r"^[a-z][a-z0-9_.\-]{0,63}$")
_UNITS = {
    "g": "g",
    "m/s^2": "mps2",
    "m/s2": "mps2",
    "m/s²": "mps2",
    "mps2": "mps2",
    "m s^-2": "mps2",
    "m s-2": "mps2",
    "m·s⁻²": "mps2",
}


def _parse_unit(text: str, source: str) -> str:
    unit = _UNITS.get(text.strip().lower())
    if unit is None:
        raise PassageFileError(
            "unknown_unit",
            f"{source} gives the unit {text!r}, which is not supported; use 'g' or 'm/s^2'",
        )
    return unit


def _validate_metadata(metadata: dict[str, str], where: str) -> None:
    """Check the values of known metadata keys (the rest pass through as text)."""
    if "speed_mps" in metadata:
        raw = metadata["speed_mps"]
        try:
            v = float(raw)
        except ValueError:
            v = float("nan")
        if not (math.isfinite(v) and v >= 0):
            raise PassageFileError(
                "bad_metadata",
                f"{where} gives speed_mps {raw!r}; it must be a non-negative number in m/s",
            )
    if "recorded_at" in metadata:
        raw = metadata["recorded_at"]
        try:
            datetime.fromisoformat(raw)
        except ValueError:
            raise PassageFileError(
                "bad_metadata",
                f"{where} gives recorded_at {raw!r}, which is not an ISO 8601 timestamp "
                "(e.g. 2017-10-02T08:14:00Z)",
            ) from None


# --------------------------------------------------------------------------------------------
# CSV / TSV text

# Bytes that never occur in CSV/TSV text (tab, newlines, vertical tab and form feed do).
_CONTROL_BYTES = bytes([*range(0x00, 0x09), *range(0x0E, 0x20), 0x7F])
_NUMBER = re.compile(
    r"^[ \t\x0b\x0c]*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)[ \t\x0b\x0c]*$",
    re.IGNORECASE,
)
_TIME_COLUMNS = {"t_s": 1.0, "time_s": 1.0, "t_ms": 1e-3, "time_ms": 1e-3}
_ACC_COLUMNS = {"acc_g": "g", "acc_mps2": "mps2", "acc": None, "acceleration": None}


def _check_text(data: bytes) -> bytes:
    """Validate UTF-8 text without control characters; returns it without a BOM.

    The text stays bytes: numpy parses bytes directly, and a str copy of a large file (and
    worse, io.StringIO's 4-byte-per-character buffer) would multiply the memory.
    """
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        if not data.isascii():  # ASCII (the usual case) is valid UTF-8: no decoded copy
            data.decode("utf-8")  # validation only; the decoded copy is dropped at once
    except UnicodeDecodeError as e:
        sample = data[:4096]
        printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in sample)
        if printable >= 0.9 * len(sample):
            raise PassageFileError(
                "bad_encoding",
                f"the text is not valid UTF-8 (byte 0x{data[e.start]:02x} at offset {e.start}); "
                "save the CSV/TSV as UTF-8",
            ) from None
        raise PassageFileError(
            "unknown_format",
            "the file is binary data of an unknown format; expected CSV/TSV text, .npy, .npz, "
            "or one of these gzip-compressed",
        ) from None
    # bytes.translate is a C loop: far cheaper than a regex over tens of megabytes.
    if len(data.translate(None, _CONTROL_BYTES)) != len(data):
        i = next(k for k, b in enumerate(data) if b in _CONTROL_BYTES)
        raise PassageFileError(
            "unknown_format",
            f"the file contains binary control characters (0x{data[i]:02x} at byte {i}); "
            "expected CSV/TSV text, .npy, .npz, or one of these gzip-compressed",
        )
    return data


def _read_text_passage(data: bytes, limits: _Limits) -> _Parsed:
    """CSV/TSV text: metadata lines, a header row (or none), one or two sample columns.

    Parameters
    ----------
    data : bytes
        The (decompressed) file.
    limits : _Limits
        Most rows accepted.
    """
    text = _check_text(data)
    if b"\r" in text:
        text = text.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    head = _text_head(text)
    delimiter, names, has_header = _split_header(head.header_line, head.header_lineno)
    # Header-less files: the first row is already data.
    body_start = head.body_pos if has_header else head.header_pos
    first_data_lineno = head.header_lineno + 1 if has_header else head.header_lineno
    _check_row_count(text, body_start, limits)
    roles = _column_roles(names, head.header_lineno, has_header)
    unit = _text_unit(head.metadata, roles, names)
    _validate_metadata(head.metadata, "the metadata")

    table = _loadtxt(text, first_data_lineno - 1, delimiter, len(names))
    if table.shape[0] == 0:
        raise PassageFileError(
            "no_data", f"the file has a header row (line {head.header_lineno}) but no sample rows"
        )
    if table.shape[0] > limits.samples:
        raise limits.too_many(table.shape[0])
    line_of = functools.partial(_data_line, text, body_start, first_data_lineno)
    acc = np.ascontiguousarray(table[:, roles["acc"]])
    col = names[roles["acc"]] if has_header else f"column {roles['acc'] + 1}"
    _check_finite(acc, f"the acceleration column {col!r}", line_of)
    fs_sources = _text_fs_sources(head.metadata, table, roles, names, line_of)
    fmt = "tsv" if delimiter == "\t" else "csv"
    return _Parsed(acc=acc, unit=unit, metadata=head.metadata, fs_sources=fs_sources, fmt=fmt)


@dataclass(frozen=True)
class _TextHead:
    """What precedes the sample rows of a CSV/TSV text.

    Attributes
    ----------
    metadata : dict
        The ``# key: value`` lines, lower-case keys.
    header_line : str
        The first other non-blank line, stripped (a header row, or the first data row).
    header_lineno : int
        Its line number, 1-based.
    header_pos, body_pos : int
        Byte offsets of that line and of the line after it.
    """

    metadata: dict[str, str]
    header_line: str
    header_lineno: int
    header_pos: int
    body_pos: int


def _text_head(text: bytes) -> _TextHead:
    """Walk the lines of ``text`` one by one: metadata lines up to the header row."""
    metadata: dict[str, str] = {}
    pos = 0
    lineno = 0
    meta_lines = 0
    while pos < len(text):
        line_pos = pos
        line, pos = _text_line(text, pos)
        lineno += 1
        if len(line) > _MAX_LINE_CHARS:
            raise PassageFileError(
                "bad_header" if not line.lstrip().startswith("#") else "bad_metadata",
                f"line {lineno} is {len(line)} characters long; header and metadata lines may "
                f"have at most {_MAX_LINE_CHARS}",
            )
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            meta_lines += 1
            if meta_lines > _MAX_META_LINES:
                raise PassageFileError(
                    "bad_metadata",
                    f"more than {_MAX_META_LINES} '#' lines before the header row",
                )
            _metadata_line(stripped, lineno, metadata)
            continue
        return _TextHead(metadata, stripped, lineno, line_pos, pos)
    raise PassageFileError(
        "no_data", "the file has metadata lines but no header row and no samples"
    )


def _text_line(text: bytes, pos: int) -> tuple[str, int]:
    """The line starting at byte ``pos``, decoded without its newline, and the byte offset of
    the next line."""
    # UTF-8 has at most 4 bytes per character: never scan further than that for a line end
    reach = pos + 4 * _MAX_LINE_CHARS + 4
    end = text.find(b"\n", pos, reach)
    if end < 0:
        end = len(text) if len(text) <= reach else reach
    # a cut inside a character only happens in a too long line, which the caller refuses
    return text[pos:end].decode("utf-8", "ignore"), end + 1


def _check_row_count(text: bytes, body_start: int, limits: _Limits) -> None:
    """Refuse absurd row counts (rows from byte ``body_start`` on) before parsing anything."""
    if text.count(b"\n", body_start) + 1 > limits.samples:
        rows = _count_data_rows(text[body_start:])
        if rows > limits.samples:
            raise limits.too_many(rows)


def _text_unit(metadata: dict[str, str], roles: dict, names: list[str]) -> str:
    """Unit of the acceleration column (``"g"`` or ``"mps2"``): the ``# unit`` line, which
    must agree with the column name, or the column name's, or g."""
    unit_col = roles["unit"]
    if "unit" in metadata:
        declared = _parse_unit(metadata["unit"], f"the metadata line '# unit: {metadata['unit']}'")
        if unit_col is not None and declared != unit_col:
            raise PassageFileError(
                "unit_conflict",
                f"the metadata line '# unit: {metadata['unit']}' contradicts the column "
                f"'{names[roles['acc']]}'",
            )
        return declared
    return unit_col or "g"


def _data_line(text: bytes, body_start: int, first_lineno: int, row: int) -> str:
    """``"line N"``: where parsed data row ``row`` is in the file (error messages only)."""
    return f"line {_data_line_number(text[body_start:], row, first_lineno)}"


def _text_fs_sources(
    metadata: dict[str, str],
    table: np.ndarray,
    roles: dict,
    names: list[str],
    line_of: Callable[[int], str],
) -> list[tuple[str, float]]:
    """The text's sample-rate sources (description, Hz): the ``# fs_hz`` line, the time column."""
    fs_sources: list[tuple[str, float]] = []
    if "fs_hz" in metadata:
        fs_sources.append(
            (
                "the metadata line '# fs_hz'",
                _parse_fs_value(metadata["fs_hz"], "the metadata line '# fs_hz'"),
            )
        )
    if roles["time"] is not None:
        tcol = names[roles["time"]]
        t = table[:, roles["time"]] * roles["time_scale"]
        _check_finite(t, f"the time column {tcol!r}", line_of)
        fs_sources.append((f"the time column '{tcol}'", _fs_from_time(t, tcol, line_of)))
    return fs_sources


def _count_data_rows(body: bytes) -> int:
    """Rows numpy will parse: non-empty lines (slow path, only near the limit)."""
    return sum(1 for line in body.split(b"\n") if line.split(b"#", 1)[0].strip())


def _metadata_line(stripped: str, lineno: int, metadata: dict[str, str]) -> None:
    content = stripped.lstrip("#").strip()
    if ":" not in content:
        return  # a free comment
    key, value = content.split(":", 1)
    key = key.strip().lower().replace(" ", "_")
    value = value.strip()
    if not _META_KEY.match(key):
        return  # a comment that happens to contain a colon
    if key in metadata and metadata[key] != value:
        raise PassageFileError(
            "bad_metadata",
            f"line {lineno} sets '{key}' to {value!r} but it was already set to {metadata[key]!r}",
        )
    metadata[key] = value


def _split_header(line: str, lineno: int) -> tuple[str, list[str], bool]:
    if "\t" in line:
        delimiter = "\t"
    elif "," in line:
        delimiter = ","
    elif ";" in line:
        raise PassageFileError(
            "bad_header",
            f"line {lineno} is separated by ';'; use ',' (CSV) or a tab (TSV) between columns "
            "and '.' as the decimal mark",
        )
    else:
        delimiter = ","
    cells = [c.strip().strip('"').strip("'").strip() for c in line.split(delimiter)]
    has_header = not all(_NUMBER.match(c) for c in cells)
    names = [c.lower() for c in cells]
    if len(names) > 2:
        raise PassageFileError(
            "bad_header",
            f"line {lineno} has {len(names)} columns; expected one acceleration column "
            "(acc_g or acc_mps2), optionally preceded by a time column (t_s)",
        )
    return delimiter, names, has_header


def _column_roles(names: list[str], lineno: int, has_header: bool) -> dict:
    roles: dict = {"acc": None, "time": None, "time_scale": 1.0, "unit": None}
    if not has_header:
        # Header-less numbers: one column is acceleration, two are time then acceleration.
        roles["acc"] = len(names) - 1
        roles["time"] = 0 if len(names) == 2 else None
        return roles
    for i, name in enumerate(names):
        if name in _ACC_COLUMNS:
            if roles["acc"] is not None:
                raise PassageFileError(
                    "bad_header",
                    f"line {lineno} has two acceleration columns ('{names[roles['acc']]}' and "
                    f"'{name}'); send one",
                )
            roles["acc"] = i
            roles["unit"] = _ACC_COLUMNS[name]
        elif name in _TIME_COLUMNS:
            if roles["time"] is not None:
                raise PassageFileError(
                    "bad_header", f"line {lineno} has two time columns; send one"
                )
            roles["time"] = i
            roles["time_scale"] = _TIME_COLUMNS[name]
        elif name.startswith("acc_"):
            raise PassageFileError(
                "unknown_unit",
                f"the column '{name}' (line {lineno}) declares the unit '{name[4:]}', which is "
                "not supported; name the column acc_g (g) or acc_mps2 (m/s^2)",
            )
        else:
            shown = name if len(name) <= 40 else name[:37] + "..."
            raise PassageFileError(
                "bad_header",
                f"the column '{shown}' (line {lineno}) is not recognised; expected acc_g or "
                "acc_mps2, optionally with a time column t_s",
            )
    if roles["acc"] is None:
        raise PassageFileError(
            "bad_header",
            f"the header on line {lineno} has no acceleration column; name it acc_g or acc_mps2",
        )
    return roles


def _loadtxt(text: bytes, skip_lines: int, delimiter: str, ncols: int) -> np.ndarray:
    """Parse the rows after ``skip_lines`` lines with numpy; on failure find the bad line.

    The whole text goes to numpy with skiprows: io.BytesIO shares a bytes object's buffer, so
    the body is never copied.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" for an empty body
            table = np.loadtxt(
                io.BytesIO(text),
                delimiter=delimiter,
                dtype=np.float64,
                ndmin=2,
                comments="#",
                encoding="utf-8",
                skiprows=skip_lines,
            )
    except ValueError as e:
        _raise_first_bad_line(_after_lines(text, skip_lines), delimiter, ncols, skip_lines + 1, e)
    if table.size == 0:
        return np.empty((0, ncols))
    if table.shape[1] != ncols:
        _raise_first_bad_line(
            _after_lines(text, skip_lines), delimiter, ncols, skip_lines + 1, None
        )
    return table


def _after_lines(text: bytes, n: int) -> bytes:
    pos = 0
    for _ in range(n):
        pos = text.index(b"\n", pos) + 1
    return text[pos:]


def _raise_first_bad_line(
    body: bytes, delimiter: str, ncols: int, first_lineno: int, err: Exception | None
) -> None:
    sep = "a tab" if delimiter == "\t" else "','"
    for k, raw in enumerate(body.decode("utf-8").split("\n")):
        lineno = first_lineno + k
        line = raw.split("#", 1)[0]
        if not line:
            continue
        cells = line.split(delimiter)
        if len(cells) != ncols:
            raise PassageFileError(
                "ragged_rows",
                f"line {lineno} has {len(cells)} cells but the header has {ncols} column(s) "
                f"separated by {sep}",
            )
        for j, cell in enumerate(cells):
            if not _NUMBER.match(cell):
                shown = cell.strip()
                shown = shown if len(shown) <= 40 else shown[:37] + "..."
                what = f"{shown!r} is not a number" if shown else "the cell is empty"
                raise PassageFileError(
                    "non_numeric",
                    f"line {lineno}, column {j + 1}: {what}; every sample cell must be a "
                    "decimal number such as -0.125 or 1.5e-3",
                )
    detail = f" ({_short(err)})" if err is not None else ""
    raise PassageFileError("non_numeric", f"the sample rows could not be read as numbers{detail}")


def _data_line_number(body: bytes, row: int, first_lineno: int) -> int:
    """Line number (1-based, in the file) of parsed data row ``row`` (error path only)."""
    seen = -1
    for k, raw in enumerate(body.split(b"\n")):
        if raw.split(b"#", 1)[0]:
            seen += 1
            if seen == row:
                return first_lineno + k
    return first_lineno + row


def _fs_from_time(t_s: np.ndarray, name: str, line_of: object) -> float:
    """Sample rate from a time column that must advance in regular steps."""

    def where(i: int) -> str:
        return line_of(i) if callable(line_of) else f"sample {i}"

    if t_s.size < 2:
        raise PassageFileError(
            "irregular_time", f"the time column '{name}' needs at least two samples"
        )
    dt = np.diff(t_s)
    bad = dt <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise PassageFileError(
            "irregular_time",
            f"the time column '{name}' does not increase at {where(i)} ({float(t_s[i])!r} after "
            f"{float(t_s[i - 1])!r}); times must strictly increase (write enough decimals)",
        )
    step = (t_s[-1] - t_s[0]) / (t_s.size - 1)
    dev = np.abs(dt - step)
    i = int(np.argmax(dev))
    if dev[i] > _TIME_JITTER_REL * step:
        raise PassageFileError(
            "irregular_time",
            f"the time column '{name}' is irregular: the step to {where(i + 1)} is "
            f"{dt[i]:.6g} s but the mean step is {step:.6g} s (more than "
            f"{_TIME_JITTER_REL:.0%} apart: missing samples or an unsteady clock)",
        )
    fs = 1.0 / step
    nearest = round(fs)
    if nearest > 0 and abs(fs - nearest) <= 1e-6 * fs:
        fs = float(nearest)  # undo decimal rounding of the time stamps
    _check_fs_range(fs, f"the sample rate from the time column '{name}'")
    return fs
