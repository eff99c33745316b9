"""read_passage: round trips of every format and one test per malformed-input class.

Inputs are built here with numpy (no dependency on app.processing.synthetic).
"""

from __future__ import annotations

import gzip
import io
import re
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from app.processing.passage_file import (
    ERROR_CODES,
    G_MPS2,
    PassageFileError,
    Recording,
    read_passage,
)

FS = 2000.0  # small files keep the suite fast; the parser does not care about the rate
N = 3000  # 1.5 s at FS


def signal(n: int = N, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 3.0, n)


def csv_bytes(
    acc: np.ndarray,
    *,
    fs_hz: float | None = FS,
    column: str = "acc_g",
    time: str | None = None,
    delimiter: str = ",",
    meta: dict[str, str] | None = None,
    header: bool = True,
    fmt: str = "%.9g",
) -> bytes:
    lines = []
    if fs_hz is not None:
        lines.append(f"# fs_hz: {fs_hz:g}")
    for k, v in (meta or {}).items():
        lines.append(f"# {k}: {v}")
    if time is not None:
        if header:
            lines.append(f"{time}{delimiter}{column}")
        t = np.arange(acc.size) / (fs_hz or FS)
        lines += [f"{ti:.7f}{delimiter}{fmt % a}" for ti, a in zip(t, acc, strict=True)]
    else:
        if header:
            lines.append(column)
        lines += [fmt % a for a in acc]
    return ("\n".join(lines) + "\n").encode()


def npy_bytes(arr: np.ndarray) -> bytes:
    bio = io.BytesIO()
    np.save(bio, arr, allow_pickle=False)
    return bio.getvalue()


def npz_bytes(compressed: bool = False, **arrays: object) -> bytes:
    bio = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(bio, **arrays)
    return bio.getvalue()


def expect_error(data: bytes, code: str, *needles: str, **kwargs: object) -> PassageFileError:
    with pytest.raises(PassageFileError) as info:
        read_passage(data, **kwargs)
    err = info.value
    assert err.code == code, f"expected {code}, got {err.code}: {err}"
    assert err.code in ERROR_CODES
    for needle in needles:
        assert re.search(needle, str(err), re.IGNORECASE), f"{needle!r} not in {err}"
    return err


# ------------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize("gz", [False, True])
@pytest.mark.parametrize("delimiter,fmt", [(",", "csv"), ("\t", "tsv")])
def test_text_round_trip_with_metadata(gz: bool, delimiter: str, fmt: str) -> None:
    acc = signal()
    meta = {
        "crossing": "HOR-22A",
        "recorded_at": "2017-10-02T08:14:00Z",
        "Train_Type": "X2",
        "speed_mps": "44.4",
        "unit": "g",
    }
    data = csv_bytes(acc, time="t_s", delimiter=delimiter, meta=meta)
    rec = read_passage(gzip.compress(data) if gz else data)
    assert isinstance(rec, Recording)
    assert rec.format == fmt + (".gz" if gz else "")
    assert rec.fs_hz == FS
    np.testing.assert_allclose(rec.acc_g, acc, rtol=1e-8)
    assert rec.acc_g.dtype == np.float64
    assert rec.metadata["crossing"] == "HOR-22A"
    assert rec.metadata["recorded_at"] == "2017-10-02T08:14:00Z"
    assert rec.metadata["train_type"] == "X2"  # keys are lower-cased
    assert rec.metadata["speed_mps"] == "44.4"
    assert rec.duration_s == pytest.approx(N / FS)


def test_single_column_mps2_is_converted_to_g() -> None:
    acc_g = signal()
    rec = read_passage(csv_bytes(acc_g * G_MPS2, column="acc_mps2"))
    np.testing.assert_allclose(rec.acc_g, acc_g, rtol=1e-8)


def test_unit_metadata_with_generic_column() -> None:
    acc_g = signal()
    rec = read_passage(csv_bytes(acc_g * G_MPS2, column="acc", meta={"unit": "m/s^2"}))
    np.testing.assert_allclose(rec.acc_g, acc_g, rtol=1e-8)


@pytest.mark.parametrize("fs_hz", [20000.0, 25600.0, 1234.5])
def test_fs_from_time_column_only(fs_hz: float) -> None:
    n = int(1.2 * fs_hz)
    acc = signal(n)
    t = np.arange(n) / fs_hz
    body = "time_s,acc_g\n" + "\n".join(f"{ti:.6f},{a:.6f}" for ti, a in zip(t, acc, strict=True))
    rec = read_passage(body.encode())
    assert rec.fs_hz == pytest.approx(fs_hz, rel=1e-6)
    assert rec.acc_g.size == n


def test_time_in_milliseconds() -> None:
    acc = signal()
    t_ms = np.arange(N) / FS * 1000.0
    body = "t_ms,acc_g\n" + "\n".join(f"{t:.4f},{a:.6f}" for t, a in zip(t_ms, acc, strict=True))
    assert read_passage(body.encode()).fs_hz == pytest.approx(FS)


def test_headerless_columns_crlf_and_bom() -> None:
    acc = signal()
    data = csv_bytes(acc, fs_hz=None, header=False).replace(b"\n", b"\r\n")
    rec = read_passage(b"\xef\xbb\xbf" + data, fs_hz=FS)
    np.testing.assert_allclose(rec.acc_g, acc, rtol=1e-8)
    rec2 = read_passage(csv_bytes(acc, fs_hz=None, header=False, time="t_s"))
    assert rec2.fs_hz == pytest.approx(FS)


def test_explicit_fs_that_agrees_is_accepted() -> None:
    rec = read_passage(csv_bytes(signal(), time="t_s"), fs_hz=FS * (1 + 1e-5))
    assert rec.fs_hz == pytest.approx(FS * (1 + 1e-5))


@pytest.mark.parametrize("gz", [False, True])
@pytest.mark.parametrize("dtype", [np.float64, np.float32, ">f8", np.int16])
def test_npy_round_trip(gz: bool, dtype: object) -> None:
    acc = (signal() * 100).astype(dtype)
    data = npy_bytes(acc)
    rec = read_passage(gzip.compress(data) if gz else data, fs_hz=FS)
    assert rec.format == "npy" + (".gz" if gz else "")
    np.testing.assert_array_equal(rec.acc_g, acc.astype(np.float64))
    assert rec.metadata == {}


@pytest.mark.parametrize("gz", [False, True])
@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("key,scale", [("acc_g", 1.0), ("acc_mps2", G_MPS2)])
def test_npz_round_trip(gz: bool, compressed: bool, key: str, scale: float) -> None:
    acc_g = signal()
    data = npz_bytes(
        compressed,
        **{key: acc_g * scale},
        fs_hz=np.float64(FS),
        crossing="STE-21A",
        speed_mps=np.float64(38.5),
        axle_count=np.int64(22),
    )
    rec = read_passage(gzip.compress(data) if gz else data)
    assert rec.format == "npz" + (".gz" if gz else "")
    assert rec.fs_hz == FS
    np.testing.assert_allclose(rec.acc_g, acc_g, rtol=1e-12)
    assert rec.metadata == {"crossing": "STE-21A", "speed_mps": "38.5", "axle_count": "22"}


def test_npz_fs_from_time_array_and_from_argument() -> None:
    acc = signal()
    rec = read_passage(npz_bytes(acc_g=acc, t_s=np.arange(N) / FS))
    assert rec.fs_hz == pytest.approx(FS)
    assert read_passage(npz_bytes(acc_g=acc), fs_hz=FS).fs_hz == FS


def test_exactly_max_duration_is_accepted() -> None:
    rec = read_passage(npy_bytes(np.zeros(2 * int(FS))), fs_hz=FS, max_duration_s=2.0)
    assert rec.duration_s == 2.0


def test_format_is_detected_from_content_not_name() -> None:
    # The same bytes give the same result whatever a caller thinks the file is: there is no
    # name argument at all, and a .npy that starts like CSV cannot exist.
    acc = signal()
    assert read_passage(npy_bytes(acc), fs_hz=FS).format == "npy"
    assert read_passage(csv_bytes(acc)).format == "csv"


# ------------------------------------------------------------------------------------------
# Malformed input: one test per class, asserting type, code and that the message names it


def test_empty() -> None:
    expect_error(b"", "empty", "empty")
    expect_error(b"  \n\t\n", "empty", "empty")
    expect_error(gzip.compress(b""), "empty", "gzip", "nothing")


def test_binary_garbage() -> None:
    rng = np.random.default_rng(1)
    expect_error(rng.bytes(5000), "unknown_format", "binary|unknown format", "CSV")
    expect_error(b"PNG\x00\x01\x02 binary", "unknown_format", "control characters")


def test_latin1_text() -> None:
    expect_error("# unit: m/s²\nacc\n1\n".encode("latin-1"), "bad_encoding", "UTF-8", "offset")


def test_non_numeric_cell_names_line_and_column() -> None:
    good = csv_bytes(signal(), time="t_s").decode().splitlines()
    good[10] = good[10].split(",")[0] + ",12,5"  # decimal comma: a third cell
    expect_error("\n".join(good).encode(), "ragged_rows", "line 11", "3 cells", "2 column")
    good = csv_bytes(signal(), time="t_s").decode().splitlines()
    good[20] = good[20].split(",")[0] + ",abc"
    expect_error("\n".join(good).encode(), "non_numeric", "line 21", "column 2", "'abc'")
    good = csv_bytes(signal(), time="t_s").decode().splitlines()
    good[30] = good[30].split(",")[0] + ","
    expect_error("\n".join(good).encode(), "non_numeric", "line 31", "empty")


@pytest.mark.parametrize("bad", ["nan", "inf", "-Infinity", "1e999"])
def test_nan_and_inf_in_csv_name_the_line(bad: str) -> None:
    lines = csv_bytes(signal()).decode().splitlines()
    lines[100] = bad  # line 101 of the file
    expect_error("\n".join(lines).encode(), "non_finite", "NaN or infinite", "line 101")


def test_nan_in_npy_and_npz() -> None:
    acc = signal()
    acc[7] = np.nan
    expect_error(npy_bytes(acc), "non_finite", "NaN", "sample 7", fs_hz=FS)
    expect_error(npz_bytes(acc_g=acc, fs_hz=FS), "non_finite", "acc_g", "sample 7")


def test_signalling_nan_in_float32_npy_is_refused_without_a_warning() -> None:
    # Before: numpy's "invalid value encountered in cast" RuntimeWarning escaped first.
    acc = signal().astype(np.float32)
    acc.view(np.uint32)[7] = 0x7F800001  # a signalling NaN
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        expect_error(npy_bytes(acc), "non_finite", "NaN", "sample 7", fs_hz=FS)


def test_2d_arrays() -> None:
    expect_error(npy_bytes(np.zeros((N, 2))), "not_1d", r"shape \(3000, 2\)", "1-D", fs_hz=FS)
    expect_error(npy_bytes(np.float64(1.0)), "not_1d", "1-D", fs_hz=FS)
    expect_error(npz_bytes(acc_g=np.zeros((2, N)), fs_hz=FS), "not_1d", "acc_g", "1-D")


def test_non_numeric_dtypes() -> None:
    expect_error(npy_bytes(np.array(["a", "b"])), "bad_dtype", "dtype", "real numbers", fs_hz=FS)
    expect_error(npy_bytes(np.zeros(N, complex)), "bad_dtype", "dtype", fs_hz=FS)
    rec = np.zeros(N, dtype=[("a", "f8")])
    expect_error(npy_bytes(rec), "bad_dtype", "dtype", fs_hz=FS)


def test_object_npy_is_refused_without_unpickling() -> None:
    bio = io.BytesIO()
    np.save(bio, np.array([{"x": 1}, None], dtype=object), allow_pickle=True)
    expect_error(bio.getvalue(), "bad_dtype", "dtype", fs_hz=FS)


def test_missing_sample_rate() -> None:
    expect_error(csv_bytes(signal(), fs_hz=None), "missing_fs", "sample rate", "fs_hz")
    expect_error(npy_bytes(signal()), "missing_fs", "sample rate")
    expect_error(npz_bytes(acc_g=signal()), "missing_fs", "sample rate")


@pytest.mark.parametrize("value", ["0", "-20000", "fast", "nan"])
def test_non_positive_or_unreadable_sample_rate_metadata(value: str) -> None:
    data = b"# fs_hz: " + value.encode() + b"\nacc_g\n" + b"1.0\n" * 100
    expect_error(data, "invalid_fs", "fs_hz", re.escape(repr(value)))


def test_non_positive_sample_rate_argument_and_npz_field() -> None:
    expect_error(npy_bytes(signal()), "invalid_fs", "positive", fs_hz=0.0)
    expect_error(npy_bytes(signal()), "invalid_fs", "positive", fs_hz=-1.0)
    expect_error(npz_bytes(acc_g=signal(), fs_hz=-5.0), "invalid_fs", "fs_hz", "positive")


def test_sample_rate_above_supported_maximum() -> None:
    expect_error(npy_bytes(signal()), "fs_out_of_range", "Hz", fs_hz=1e7)


def test_explicit_fs_contradicting_file_is_an_error() -> None:
    err = expect_error(
        csv_bytes(signal()), "fs_conflict", "2000 Hz", "20000 Hz", "given", fs_hz=20000.0
    )
    assert "metadata" in str(err)
    expect_error(
        npz_bytes(acc_g=signal(), fs_hz=FS), "fs_conflict", "fs_hz", "1000 Hz", fs_hz=1000.0
    )
    expect_error(
        csv_bytes(signal(), fs_hz=None, time="t_s"), "fs_conflict", "time column", fs_hz=3000.0
    )


def test_metadata_contradicting_time_column() -> None:
    acc = signal()
    data = csv_bytes(acc, fs_hz=FS, time="t_s").replace(b"# fs_hz: 2000", b"# fs_hz: 4000")
    expect_error(data, "fs_conflict", "4000 Hz", "2000 Hz", "time column")


def test_irregular_time_column() -> None:
    lines = csv_bytes(signal(), time="t_s").decode().splitlines()
    del lines[500]  # one missing sample: a double step
    expect_error("\n".join(lines).encode(), "irregular_time", "irregular", "line 501", "step")
    lines = csv_bytes(signal(), time="t_s").decode().splitlines()
    lines[400], lines[401] = lines[401], lines[400]
    expect_error("\n".join(lines).encode(), "irregular_time", "does not increase", "line")
    # 3 decimals at 2 kHz: times repeat
    acc = signal()
    t = np.arange(N) / FS
    body = "t_s,acc_g\n" + "\n".join(f"{ti:.3f},{a:.3f}" for ti, a in zip(t, acc, strict=True))
    expect_error(body.encode(), "irregular_time", "increase", "decimals")


def test_unknown_unit() -> None:
    expect_error(
        csv_bytes(signal(), meta={"unit": "mg"}, column="acc"), "unknown_unit", "'mg'", "m/s"
    )
    expect_error(csv_bytes(signal(), column="acc_ms2"), "unknown_unit", "acc_ms2", "acc_g")


def test_unit_conflict() -> None:
    expect_error(csv_bytes(signal(), meta={"unit": "m/s^2"}), "unit_conflict", "unit", "acc_g")
    expect_error(npz_bytes(acc_g=signal(), fs_hz=FS, unit="m/s^2"), "unit_conflict", "unit")


def test_bad_header() -> None:
    expect_error(b"# fs_hz: 2000\nvoltage\n1\n", "bad_header", "'voltage'", "acc_g")
    expect_error(b"t_s,acc_g,temp_c\n0,1,2\n", "bad_header", "3 columns")
    expect_error(b"acc_g,acc_mps2\n1,2\n", "bad_header", "two acceleration")
    expect_error(b"t_s;acc_g\n0;1\n", "bad_header", "';'")
    expect_error(b"t_s,time_s\n0,1\n", "bad_header", "time columns")


def test_bad_metadata() -> None:
    expect_error(csv_bytes(signal(), meta={"speed_mps": "fast"}), "bad_metadata", "speed_mps")
    expect_error(
        csv_bytes(signal(), meta={"recorded_at": "yesterday"}),
        "bad_metadata",
        "recorded_at",
        "ISO 8601",
    )
    data = b"# crossing: A\n# crossing: B\n" + csv_bytes(signal())
    expect_error(data, "bad_metadata", "line 2", "crossing")
    expect_error(b"# x: " + b"y" * 5000 + b"\nacc_g\n1\n", "bad_metadata", "line 1", "characters")


def test_header_without_rows() -> None:
    expect_error(b"# fs_hz: 20000\nt_s,acc_g\n", "no_data", "no sample rows", "line 2")
    expect_error(b"# fs_hz: 20000\n# unit: g\n", "no_data", "no header")


def test_shorter_than_one_second() -> None:
    expect_error(csv_bytes(signal(int(FS) - 1)), "too_short", "0.9995 s", "at least 1 s")


def test_longer_than_maximum() -> None:
    data = npy_bytes(np.zeros(int(3 * FS)))
    expect_error(data, "too_long", "6000 samples", "3 s", "2 s", fs_hz=FS, max_duration_s=2.0)
    # the explicit limit also applies to CSV and is checked before parsing all rows
    expect_error(csv_bytes(signal(int(3 * FS))), "too_long", "2 s", max_duration_s=2.0)


def test_too_many_samples() -> None:
    expect_error(
        npy_bytes(np.zeros(N)),
        "too_many_samples",
        "3000 samples",
        "2500",
        fs_hz=FS,
        max_samples=2500,
    )
    expect_error(csv_bytes(signal()), "too_many_samples", "2500", max_samples=2500)


def test_huge_npy_header_is_refused_before_allocating() -> None:
    # A 60-byte file whose header declares 10^12 float64 values (8 TB).
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }"
    header += " " * (64 - 10 - len(header) - 1) + "\n"
    data = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode()
    expect_error(data, "too_long", "1000000000000 samples", fs_hz=FS)


def test_truncated_npy() -> None:
    data = npy_bytes(signal())
    expect_error(data[:-100], "truncated_npy", "truncated", "bytes", fs_hz=FS)
    expect_error(data + b"xx", "corrupt_npy", "unexpected bytes", fs_hz=FS)
    expect_error(data[:12], "corrupt_npy", "header", fs_hz=FS)


def test_truncated_and_corrupt_gzip() -> None:
    gz = gzip.compress(csv_bytes(signal()))
    expect_error(gz[: len(gz) // 2], "truncated_gzip", "truncated", "complete file")
    expect_error(gz[:-4], "truncated_gzip", "truncated")
    bad_crc = gz[:-8] + bytes([gz[-8] ^ 0xFF]) + gz[-7:]
    expect_error(bad_crc, "corrupt_gzip", "corrupt")
    expect_error(gz + b"garbage", "corrupt_gzip", "unexpected bytes")
    expect_error(gzip.compress(gz), "unknown_format", "gzip inside gzip")


def test_multi_member_gzip_is_accepted() -> None:
    data = csv_bytes(signal())
    half = data.index(b"\n", len(data) // 2) + 1
    rec = read_passage(gzip.compress(data[:half]) + gzip.compress(data[half:]))
    assert rec.acc_g.size == N


def test_gzip_bomb_is_refused_in_bounded_memory() -> None:
    # 100 MB of zeros compress to ~100 kB; the limit for 2 s at 2 kHz is ~1.3 MB.
    bomb = gzip.compress(b"0\n" * 50_000_000, compresslevel=9)
    expect_error(bomb, "too_large", "gzip bomb", max_duration_s=2.0, fs_hz=FS)


def test_bad_npz_keys() -> None:
    expect_error(npz_bytes(acc=signal(), fs_hz=FS), "bad_npz_keys", "acc_g", "'acc'")
    expect_error(npz_bytes(acc_g=signal(), acc_mps2=signal(), fs_hz=FS), "bad_npz_keys", "both")
    expect_error(npz_bytes(acc_g=signal(), fs_hz=np.array([FS, FS])), "bad_npz_keys", "fs_hz")
    expect_error(npz_bytes(acc_g=signal(), t_s=np.arange(10.0)), "bad_npz_keys", "t_s")


def test_corrupt_npz() -> None:
    data = npz_bytes(acc_g=signal(), fs_hz=FS)
    expect_error(data[: len(data) // 2], "corrupt_npz", "cannot be read")
    bio = io.BytesIO()
    with zipfile.ZipFile(bio, "w") as zf:
        zf.writestr("acc_g.npy", b"not an npy at all")
    expect_error(bio.getvalue(), "corrupt_npy", "acc_g", "header", fs_hz=FS)


def test_invalid_arguments() -> None:
    with pytest.raises(PassageFileError) as info:
        read_passage("acc_g\n1\n", fs_hz=FS)  # type: ignore[arg-type]
    assert info.value.code == "invalid_argument" and "bytes" in str(info.value)
    expect_error(b"acc_g\n1\n", "invalid_argument", "max_duration_s", max_duration_s=0)
    expect_error(b"acc_g\n1\n", "invalid_argument", "max_samples", max_samples=-3)


def test_error_is_a_value_error_with_code_and_message() -> None:
    err = expect_error(b"", "empty")
    assert isinstance(err, ValueError)
    assert err.message == str(err)


def test_every_error_code_is_documented() -> None:
    doc = (Path(__file__).parents[2] / "docs" / "passage-files.md").read_text()
    missing = [code for code in ERROR_CODES if f"`{code}`" not in doc]
    assert not missing, f"codes not documented in docs/passage-files.md: {missing}"


def test_every_raised_code_is_listed() -> None:
    source = (Path(__file__).parents[2] / "app" / "processing" / "passage_file.py").read_text()
    raised = set(re.findall(r'PassageFileError\(\s*"([a-z_0-9]+)"', source))
    raised |= {"too_many_samples", "too_long"}
    assert raised <= set(ERROR_CODES), raised - set(ERROR_CODES)
    assert set(ERROR_CODES) <= raised, set(ERROR_CODES) - raised
