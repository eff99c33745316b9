"""Equality check for refactors of the passage-file reader (read_passage). Prints figures.

    python bench/check_reader_equal.py --save /tmp/reader_ref.pkl     # with the code before
    python bench/check_reader_equal.py --compare /tmp/reader_ref.pkl  # with the changed code

The corpus (deterministic, fixed seeds) holds good and malformed files with the call arguments
to read each with:

- good files of every format from ``synthetic.passage_file_bytes`` (CSV/TSV with and without a
  time column, npy, npz; g and m/s^2; with and without metadata; each also gzip-compressed) of
  two simulated passages (2 and 20 kHz), read with and without the sample rate, with limits
  that refuse them (too long, too many samples) and a contradicting sample rate;
- the malformed inputs of tests/processing/test_passage_file.py, built the same way (empty,
  binary garbage, Latin-1, non-numeric / ragged / empty cells, NaN and inf, 2-D arrays, bad
  dtypes, missing / non-positive / unreadable / too high / contradicting sample rates, irregular
  time columns, unknown units, unit conflicts, bad headers, bad metadata, no rows, too short,
  too long, too many samples, huge / truncated .npy, truncated / corrupt / nested gzip, bad
  npz keys, corrupt npz, invalid arguments);
- the generators of tests/processing/test_passage_file_fuzz.py driven by a seeded numpy
  generator instead of hypothesis: mutated seed files (truncate, flip, set, insert, delete,
  splice; some gzip-compressed after mutation), the CSV token grammar, hand-made .npy headers,
  random bytes bare and behind each magic number, and every truncation prefix of the seeds.

Each case's outcome is saved: for a Recording, a SHA-256 of acc_g (dtype, shape, bytes) with its
dtype, shape and contiguity, fs_hz, format and the metadata items in order; for an exception, its
type, code, message, str() (object addresses such as ``at 0x7f..`` masked: they change
between runs), and its cause / context (``from None``). ``--compare`` prints the
number of cases, how many were accepted, how many differ, and the first differences.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import io
import pickle
import re
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.processing import synthetic as syn
from app.processing.passage_file import G_MPS2, Recording, read_passage
from tests.processing.test_passage_file import FS, N, csv_bytes, npz_bytes, signal
from tests.processing.test_passage_file_fuzz import _seed_files as _fuzz_seed_files

Case = tuple[str, bytes | object, dict]


def gz(data: bytes, compresslevel: int = 9) -> bytes:
    """gzip with mtime 0: the corpus must be the same bytes in every run."""
    return gzip.compress(data, compresslevel=compresslevel, mtime=0)


# --------------------------------------------------------------------------------------------
# Good files of every format


def good_cases() -> Iterator[Case]:
    """Files of every format from synthetic.passage_file_bytes, read several ways."""
    passages = [
        syn.simulate_passage("X2", 40.0, fs_hz=2000.0, noise=syn.NoiseParams(), seed=3),
        syn.simulate_passage("regional", 30.0, seed=4),
    ]
    extra = {"crossing": "HOR-22A", "recorded_at": "2017-10-02T08:14:00Z", "Train_Type": "X2"}
    for ip, p in enumerate(passages):
        metas = {"none": None, "labelled": syn.labelled_metadata(p), "extra": extra}
        for fmt in ("csv", "tsv", "npy", "npz"):
            for unit in ("g", "mps2"):
                if fmt == "npy" and unit != "g":
                    continue
                for tc in (False, True) if fmt in ("csv", "tsv") else (False,):
                    for mname, meta in metas.items():
                        if fmt == "npy" and mname != "none":
                            continue
                        for gz in (False, True):
                            data = syn.passage_file_bytes(
                                p, fmt, gz=gz, metadata=meta, unit=unit, time_column=tc
                            )
                            name = f"good{ip}/{fmt}/{unit}/t{int(tc)}/{mname}/gz{int(gz)}"
                            yield name, data, {}
                            yield name + "/fs", data, {"fs_hz": p.fs_hz}
                            yield name + "/fs_conflict", data, {"fs_hz": p.fs_hz * 1.01}
                            yield name + "/short_max", data, {"max_duration_s": 2.0}
                            yield (
                                name + "/max_samples",
                                data,
                                {"fs_hz": p.fs_hz, "max_samples": 5000},
                            )


# --------------------------------------------------------------------------------------------
# The unit tests' malformed inputs


def npy_bytes(arr: np.ndarray, allow_pickle: bool = False) -> bytes:
    """The unit tests' npy_bytes, plus object arrays (``allow_pickle``) for the refusal case."""
    bio = io.BytesIO()
    np.save(bio, arr, allow_pickle=allow_pickle)
    return bio.getvalue()


def _lines_edit(data: bytes, edit) -> bytes:
    lines = data.decode().splitlines()
    edit(lines)
    return "\n".join(lines).encode()


def test_cases() -> Iterator[Case]:
    """Every input tests/processing/test_passage_file.py reads, plus close variants."""
    acc = signal()
    yield "t/empty", b"", {}
    yield "t/blank", b"  \n\t\n", {}
    yield "t/empty_gz", gz(b""), {}
    yield "t/garbage", np.random.default_rng(1).bytes(5000), {}
    yield "t/control", b"PNG\x00\x01\x02 binary", {}
    yield "t/latin1", "# unit: m/s²\nacc\n1\n".encode("latin-1"), {}
    good = csv_bytes(acc, time="t_s")

    def cell(i: int, tail: str):
        def edit(lines: list[str]) -> None:
            lines[i] = lines[i].split(",")[0] + tail

        return edit

    yield "t/ragged", _lines_edit(good, cell(10, ",12,5")), {}
    yield "t/abc", _lines_edit(good, cell(20, ",abc")), {}
    yield "t/empty_cell", _lines_edit(good, cell(30, ",")), {}
    yield "t/long_cell", _lines_edit(good, cell(30, "," + "x" * 60)), {}
    for bad in ("nan", "inf", "-Infinity", "1e999"):

        def put(lines: list[str], bad: str = bad) -> None:
            lines[100] = bad

        yield f"t/nonfinite_{bad}", _lines_edit(csv_bytes(acc), put), {}
        yield f"t/nonfinite_time_{bad}", _lines_edit(good, cell(50, "," + bad)), {}
    a7 = acc.copy()
    a7[7] = np.nan
    yield "t/nan_npy", npy_bytes(a7), {"fs_hz": FS}
    yield "t/nan_npz", npz_bytes(acc_g=a7, fs_hz=FS), {}
    t_nan = np.arange(N) / FS
    t_nan[9] = np.inf
    yield "t/inf_npz_time", npz_bytes(acc_g=acc, t_s=t_nan), {}
    yield "t/2d_npy", npy_bytes(np.zeros((N, 2))), {"fs_hz": FS}
    yield "t/0d_npy", npy_bytes(np.float64(1.0)), {"fs_hz": FS}
    yield "t/2d_npz", npz_bytes(acc_g=np.zeros((2, N)), fs_hz=FS), {}
    yield "t/str_npy", npy_bytes(np.array(["a", "b"])), {"fs_hz": FS}
    yield "t/complex_npy", npy_bytes(np.zeros(N, complex)), {"fs_hz": FS}
    yield "t/record_npy", npy_bytes(np.zeros(N, dtype=[("a", "f8")])), {"fs_hz": FS}
    obj = np.array([{"x": 1}, None], dtype=object)
    yield "t/object_npy", npy_bytes(obj, allow_pickle=True), {"fs_hz": FS}
    yield "t/missing_fs_csv", csv_bytes(acc, fs_hz=None), {}
    yield "t/missing_fs_npy", npy_bytes(acc), {}
    yield "t/missing_fs_npz", npz_bytes(acc_g=acc), {}
    for value in ("0", "-20000", "fast", "nan", "inf", "1e9", " 2000 "):
        data = b"# fs_hz: " + value.encode() + b"\nacc_g\n" + b"1.0\n" * 2500
        yield f"t/fs_meta_{value}", data, {}
    for fs_arg in (0.0, -1.0, 1e7, float("nan"), True, "2000", np.float32(FS), 2000):
        yield f"t/fs_arg_{fs_arg!r}", npy_bytes(acc), {"fs_hz": fs_arg}
    yield "t/fs_npz_neg", npz_bytes(acc_g=acc, fs_hz=-5.0), {}
    yield "t/fs_npz_high", npz_bytes(acc_g=acc, fs_hz=1e6), {}
    yield "t/fs_npz_int", npz_bytes(acc_g=acc, fs_hz=np.int64(2000)), {}
    yield "t/fs_conflict_csv", csv_bytes(acc), {"fs_hz": 20000.0}
    yield "t/fs_conflict_npz", npz_bytes(acc_g=acc, fs_hz=FS), {"fs_hz": 1000.0}
    yield "t/fs_conflict_time", csv_bytes(acc, fs_hz=None, time="t_s"), {"fs_hz": 3000.0}
    yield "t/fs_agree", good, {"fs_hz": FS * (1 + 1e-5)}
    yield "t/fs_meta_vs_time", good.replace(b"# fs_hz: 2000", b"# fs_hz: 4000"), {}

    def drop(lines: list[str]) -> None:
        del lines[500]

    def swap(lines: list[str]) -> None:
        lines[400], lines[401] = lines[401], lines[400]

    yield "t/time_gap", _lines_edit(good, drop), {}
    yield "t/time_swap", _lines_edit(good, swap), {}
    t = np.arange(N) / FS
    rows = "\n".join(f"{ti:.3f},{a:.3f}" for ti, a in zip(t, acc, strict=True))
    yield "t/time_repeats", ("t_s,acc_g\n" + rows).encode(), {}
    yield "t/time_one_row", b"t_s,acc_g\n0.0,1.0\n", {}
    for fs_t in (20000.0, 25600.0, 1234.5):
        n = int(1.2 * fs_t)
        tt = np.arange(n) / fs_t
        rows = "\n".join(f"{ti:.6f},{a:.6f}" for ti, a in zip(tt, signal(n), strict=True))
        yield f"t/time_only_{fs_t}", ("time_s,acc_g\n" + rows).encode(), {}
    t_ms = np.arange(N) / FS * 1000.0
    rows = "\n".join(f"{x:.4f},{a:.6f}" for x, a in zip(t_ms, acc, strict=True))
    yield "t/time_ms", ("t_ms,acc_g\n" + rows).encode(), {}
    yield (
        "t/headerless_crlf_bom",
        b"\xef\xbb\xbf" + csv_bytes(acc, fs_hz=None, header=False).replace(b"\n", b"\r\n"),
        {"fs_hz": FS},
    )
    yield "t/headerless_time", csv_bytes(acc, fs_hz=None, header=False, time="t_s"), {}
    yield "t/cr_only", csv_bytes(acc).replace(b"\n", b"\r"), {}
    yield "t/tsv_time", csv_bytes(acc, time="t_s", delimiter="\t"), {}
    yield "t/unit_mg", csv_bytes(acc, meta={"unit": "mg"}, column="acc"), {}
    yield "t/unit_acc_ms2", csv_bytes(acc, column="acc_ms2"), {}
    yield "t/unit_conflict_csv", csv_bytes(acc, meta={"unit": "m/s^2"}), {}
    yield "t/unit_conflict_npz", npz_bytes(acc_g=acc, fs_hz=FS, unit="m/s^2"), {}
    yield "t/unit_npz_bad", npz_bytes(acc_g=acc, fs_hz=FS, unit="furlong"), {}
    yield "t/unit_meta_mps2", csv_bytes(acc * G_MPS2, column="acc", meta={"unit": "m/s^2"}), {}
    yield "t/unit_col_mps2", csv_bytes(acc * G_MPS2, column="acc_mps2"), {}
    yield "t/unit_meta_agrees", csv_bytes(acc, meta={"unit": "G"}), {}
    yield "t/unit_acceleration", csv_bytes(acc, column="acceleration"), {}
    yield "t/hdr_voltage", b"# fs_hz: 2000\nvoltage\n1\n", {}
    yield "t/hdr_long_name", b"# fs_hz: 2000\n" + b"v" * 80 + b"\n1\n", {}
    yield "t/hdr_3cols", b"t_s,acc_g,temp_c\n0,1,2\n", {}
    yield "t/hdr_two_acc", b"acc_g,acc_mps2\n1,2\n", {}
    yield "t/hdr_semicolon", b"t_s;acc_g\n0;1\n", {}
    yield "t/hdr_two_time", b"t_s,time_s\n0,1\n", {}
    yield "t/hdr_no_acc", b"t_s\n0\n", {}
    yield "t/hdr_quoted", csv_bytes(acc, column='"acc_g"'), {}
    yield "t/hdr_too_long", b"acc_g" + b"x" * 5000 + b"\n1\n", {}
    yield "t/meta_speed", csv_bytes(acc, meta={"speed_mps": "fast"}), {}
    yield "t/meta_speed_neg", csv_bytes(acc, meta={"speed_mps": "-1"}), {}
    yield "t/meta_recorded", csv_bytes(acc, meta={"recorded_at": "yesterday"}), {}
    yield "t/meta_twice", b"# crossing: A\n# crossing: B\n" + csv_bytes(acc), {}
    yield "t/meta_twice_same", b"# crossing: A\n# crossing: A\n" + csv_bytes(acc), {}
    yield "t/meta_long", b"# x: " + b"y" * 5000 + b"\nacc_g\n1\n", {}
    yield "t/meta_many", b"# c\n" * 300 + csv_bytes(acc), {}
    yield "t/meta_comment", b"# a free comment\n# Key With Space: 5\n# 1x: y\n" + csv_bytes(acc), {}
    yield "t/no_rows", b"# fs_hz: 20000\nt_s,acc_g\n", {}
    yield "t/no_header", b"# fs_hz: 20000\n# unit: g\n", {}
    yield "t/too_short", csv_bytes(signal(int(FS) - 1)), {}
    yield "t/too_long_npy", npy_bytes(np.zeros(int(3 * FS))), {"fs_hz": FS, "max_duration_s": 2.0}
    yield "t/too_long_csv", csv_bytes(signal(int(3 * FS))), {"max_duration_s": 2.0}
    yield (
        "t/too_long_csv_nofs",
        csv_bytes(signal(int(3 * FS)), fs_hz=None),
        {"max_duration_s": 1e-3},
    )
    yield "t/exact_max", npy_bytes(np.zeros(2 * int(FS))), {"fs_hz": FS, "max_duration_s": 2.0}
    yield "t/too_many_npy", npy_bytes(np.zeros(N)), {"fs_hz": FS, "max_samples": 2500}
    yield "t/too_many_csv", csv_bytes(acc), {"max_samples": 2500}
    yield "t/too_many_npz", npz_bytes(acc_g=acc, fs_hz=FS), {"max_samples": 2500}
    yield "t/too_large", csv_bytes(acc), {"fs_hz": FS, "max_duration_s": 1e-3, "max_samples": 1}
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }"
    header += " " * (64 - 10 - len(header) - 1) + "\n"
    huge = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode()
    yield "t/huge_npy", huge, {"fs_hz": FS}
    yield "t/huge_npy_nofs", huge, {}
    npy = npy_bytes(acc)
    yield "t/npy_truncated", npy[:-100], {"fs_hz": FS}
    yield "t/npy_extra", npy + b"xx", {"fs_hz": FS}
    yield "t/npy_header_cut", npy[:12], {"fs_hz": FS}
    for dt in (np.float32, ">f8", np.int16, np.uint8):
        yield f"t/npy_{np.dtype(dt).str}", npy_bytes((acc * 100).astype(dt)), {"fs_hz": FS}
    zipped = gz(csv_bytes(acc))
    yield "t/gz_half", zipped[: len(zipped) // 2], {}
    yield "t/gz_no_trailer", zipped[:-4], {}
    yield "t/gz_bad_crc", zipped[:-8] + bytes([zipped[-8] ^ 0xFF]) + zipped[-7:], {}
    yield "t/gz_garbage", zipped + b"garbage", {}
    yield "t/gz_zero_pad", zipped + b"\x00" * 10, {}
    yield "t/gz_nested", gz(zipped), {}
    data = csv_bytes(acc)
    half = data.index(b"\n", len(data) // 2) + 1
    yield "t/gz_members", gz(data[:half]) + gz(data[half:]), {}
    bomb = gz(b"0\n" * 5_000_000, compresslevel=9)
    yield "t/gz_bomb", bomb, {"max_duration_s": 2.0, "fs_hz": FS}
    yield "t/npz_acc", npz_bytes(acc=acc, fs_hz=FS), {}
    yield "t/npz_both", npz_bytes(acc_g=acc, acc_mps2=acc, fs_hz=FS), {}
    yield "t/npz_fs_vector", npz_bytes(acc_g=acc, fs_hz=np.array([FS, FS])), {}
    yield "t/npz_short_time", npz_bytes(acc_g=acc, t_s=np.arange(10.0)), {}
    yield "t/npz_time", npz_bytes(acc_g=acc, t_s=np.arange(N) / FS), {}
    yield "t/npz_time_2d", npz_bytes(acc_g=acc, time_s=np.zeros((N, 1))), {}
    yield "t/npz_time_irregular", npz_bytes(acc_g=acc, t_s=np.arange(N) ** 1.01 / FS), {}
    yield "t/npz_fs_arg", npz_bytes(acc_g=acc), {"fs_hz": FS}
    for compressed in (False, True):
        for key, scale in (("acc_g", 1.0), ("acc_mps2", G_MPS2)):
            d = npz_bytes(
                compressed,
                **{key: acc * scale},
                fs_hz=np.float64(FS),
                crossing="STE-21A",
                speed_mps=np.float64(38.5),
                axle_count=np.int64(22),
                train_type=np.bytes_(b"X2"),
                bad_text=np.bytes_(b"\xff\xfe"),
                note=np.zeros(10000),
                flag=np.bool_(True),
                Upper="kept?",
            )
            yield f"t/npz_meta_{compressed}_{key}", d, {}
            yield f"t/npz_meta_{compressed}_{key}.gz", gz(d), {}
    d = npz_bytes(acc_g=acc, fs_hz=FS)
    yield "t/npz_half", d[: len(d) // 2], {}
    bio = io.BytesIO()
    with zipfile.ZipFile(bio, "w") as zf:
        zf.writestr("acc_g.npy", b"not an npy at all")
    yield "t/npz_member_not_npy", bio.getvalue(), {"fs_hz": FS}
    bio = io.BytesIO()
    with zipfile.ZipFile(bio, "w") as zf:
        zf.writestr("acc_g.npy", npy_bytes(acc))
        zf.writestr("acc_g", npy_bytes(acc))
    yield "t/npz_key_twice", bio.getvalue(), {"fs_hz": FS}
    bio = io.BytesIO()
    with zipfile.ZipFile(bio, "w") as zf:
        zf.writestr("acc_g.npy", npy_bytes(acc))
        for i in range(70):
            zf.writestr(f"m{i}.npy", npy_bytes(np.float64(i)))
    yield "t/npz_many_members", bio.getvalue(), {"fs_hz": FS}
    bio = io.BytesIO()
    with zipfile.ZipFile(bio, "w") as zf:
        zf.writestr("acc_g.npy", npy_bytes(acc))
        zf.writestr("crossing.npy", npy_bytes(np.array("STE"))[:-2])
    yield "t/npz_meta_cut", bio.getvalue(), {"fs_hz": FS}
    yield "t/arg_str", "acc_g\n1\n", {"fs_hz": FS}
    yield "t/arg_bytearray", bytearray(csv_bytes(acc)), {}
    yield "t/arg_memoryview", memoryview(csv_bytes(acc)), {}
    yield "t/arg_max_duration", b"acc_g\n1\n", {"max_duration_s": 0}
    yield "t/arg_max_duration_nan", b"acc_g\n1\n", {"max_duration_s": float("nan")}
    yield "t/arg_max_samples", b"acc_g\n1\n", {"max_samples": -3}
    yield "t/arg_max_samples_bool", b"acc_g\n1\n", {"max_samples": True}
    yield "t/arg_max_samples_float", b"acc_g\n1\n", {"max_samples": 3.0}
    yield "t/arg_max_samples_np", csv_bytes(acc), {"max_samples": np.int32(10**6)}


# --------------------------------------------------------------------------------------------
# The fuzz tests' generators, driven by a seeded numpy generator


def seed_files() -> dict[str, bytes]:
    """The fuzz tests' seed files, their .gz twins made again with mtime 0 (the fuzz module's
    gzip stamps the current time, and the corpus must be the same bytes in every run)."""
    plain = {k: v for k, v in _fuzz_seed_files().items() if not k.endswith(".gz")}
    return {**plain, **{f"{k}.gz": gz(v, compresslevel=1) for k, v in plain.items()}}


_KWARG_CHOICES = {
    "fs_hz": [FS, 20000.0, 1.0, 1e-300, 1e300],
    "max_duration_s": [1.0, 1.3, 5.0, 120.0],
    "max_samples": [1, 2400, 2600, 10**9],
}
_SET_BYTES = [0, 0xFF, 0x7F, *b",\n#e-.9"]
_TOKENS = [
    "# fs_hz: 2000", "# fs_hz: 0", "# fs_hz: -1", "# fs_hz: nan", "# fs_hz: 1e9", "# unit: g",
    "# unit: m/s^2", "# unit: furlong", "# speed_mps: x", "# recorded_at: 2017-10-02T08:14:00Z",
    "# recorded_at: never", "# : :", "#", "t_s,acc_g", "acc_g", "acc_mps2", "t_s\tacc_g",
    "time_ms,acc", "acc_g,acc_g", "a;b", "0.0005,1.5", "1.5", "-2e-3", "nan", "inf", "", ",",
    "\t", "1,2,3", "1e999", '"1.0"', "0.001,1", "0.0005,", "\ufeff", "\r", "１", "1_000",
]  # fmt: skip
_DESCRS = [
    "'<f8'", "'>f4'", "'|O'", "'<U3'", "'<c16'", "'<i2'", "[('a', '<f8')]", "'<f8x'", "None",
    "'V0'", "('<f8', (2,))",
]  # fmt: skip
_SHAPES = [
    "(2500,)", "()", "(0,)", "(-1,)", "(10**12,)", "(2, 1250)", "(99999999999999999999,)",
    "(2500, 0)", "'x'", "(1.5,)",
]  # fmt: skip
_MAGICS = [
    b"", b"\x1f\x8b", b"\x1f\x8b\x08\x00", b"\x93NUMPY", b"\x93NUMPY\x01\x00", b"PK\x03\x04",
    b"PK\x05\x06", b"\xef\xbb\xbf",
]  # fmt: skip


def _pick(rng: np.random.Generator, seq: list):
    return seq[int(rng.integers(len(seq)))]


def _kwargs(rng: np.random.Generator) -> dict:
    return {k: _pick(rng, v) for k, v in _KWARG_CHOICES.items() if rng.random() < 0.5}


def _mutate(rng: np.random.Generator, seeds: dict[str, bytes]) -> bytes:
    names = sorted(seeds)
    data = bytearray(seeds[_pick(rng, names)])
    for _ in range(int(rng.integers(1, 5))):
        if not data:
            break
        op = int(rng.integers(6))
        i = int(rng.integers(len(data)))
        if op == 0:
            del data[i:]
        elif op == 1:
            data[i] ^= 1 << int(rng.integers(8))
        elif op == 2:
            data[i] = _pick(rng, _SET_BYTES)
        elif op == 3:
            data[i:i] = rng.bytes(int(rng.integers(1, 33)))
        elif op == 4:
            del data[i : i + int(rng.integers(1, 257))]
        else:
            other = seeds[_pick(rng, names)]
            j = int(rng.integers(len(other)))
            data[i:i] = other[j : j + int(rng.integers(1, 513))]
    if rng.random() < 0.25:
        return gz(bytes(data), compresslevel=1)
    return bytes(data)


def _grammar(rng: np.random.Generator) -> bytes:
    lines = [_pick(rng, _TOKENS) for _ in range(int(rng.integers(0, 31)))]
    if rng.random() < 0.5:
        lines += [_pick(rng, ["1.5", "-0.25", "2"])] * _pick(rng, [10, 1999, 2000, 2600])
    if rng.random() < 0.5:
        alphabet = "abc019.,;:#\t eE+-_\ufeff\u00e9\u0661"
        for _ in range(int(rng.integers(0, 6))):
            lines.append("".join(_pick(rng, list(alphabet)) for _ in range(rng.integers(0, 21))))
    return "\n".join(lines).encode("utf-8", "surrogatepass")


def _npy_header(rng: np.random.Generator) -> bytes:
    fortran = _pick(rng, ["False", "True", "0"])
    header = f"{{'descr': {_pick(rng, _DESCRS)}, 'fortran_order': {fortran}, "
    header += f"'shape': {_pick(rng, _SHAPES)}, }}"
    header += _pick(rng, ["", " " * 20, "\n", "(" * 300])
    raw = header.encode("latin-1")
    version = _pick(rng, [b"\x01\x00", b"\x02\x00", b"\x03\x00", b"\x09\x09"])
    length = len(raw) if rng.random() < 0.5 else int(rng.integers(0, 70001))
    if length < 65536 or version != b"\x01\x00":
        size_field = length.to_bytes(2 if version == b"\x01\x00" else 4, "little")
    else:
        size_field = b"\xff\xff"
    body = _pick(rng, [b"", b"\x00" * 8 * 2500, b"\x00" * 20001, b"\x01" * 7])
    return b"\x93NUMPY" + version + size_field + raw + body


def fuzz_cases(n: int) -> Iterator[Case]:
    """``n`` inputs per generator of the fuzz tests, and every truncation prefix of the seeds."""
    seeds = seed_files()
    rng = np.random.default_rng(20261212)
    for i in range(n):
        yield f"f/mutated{i}", _mutate(rng, seeds), _kwargs(rng)
        yield f"f/grammar{i}", _grammar(rng), _kwargs(rng)
        yield f"f/npy_header{i}", _npy_header(rng), _kwargs(rng)
        tail = rng.bytes(int(rng.integers(0, 2049)))
        yield f"f/magic{i}", _pick(rng, _MAGICS) + tail, _kwargs(rng)
    for i in range(n // 4):
        yield f"f/random{i}", rng.bytes(int(rng.integers(0, 4097))), _kwargs(rng)
    for name in sorted(seeds):
        data = seeds[name]
        cuts = set(range(0, min(len(data), 300))) | set(range(max(0, len(data) - 64), len(data)))
        cuts |= set(np.linspace(0, len(data), 200, dtype=int).tolist())
        for cut in sorted(cuts):
            yield f"f/prefix/{name}/{cut}", data[:cut], {"fs_hz": FS}
    for name in sorted(seeds):
        kw = {"fs_hz": FS} if name.startswith("npy") else {}
        yield f"f/seed/{name}", seeds[name], kw


# --------------------------------------------------------------------------------------------
# Outcomes


_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")


def _no_address(text: str) -> str:
    """``text`` without object addresses (numpy's header parser quotes ``<ast... at 0x..>``)."""
    return _ADDRESS.sub(" at 0x?", text)


def outcome(data: object, kwargs: dict) -> tuple:
    """What read_passage does with ``data``: the Recording's fields or the exception's."""
    try:
        rec = read_passage(data, **kwargs)  # type: ignore[arg-type]
    except Exception as e:  # any exception type is part of the outcome
        cause = type(e.__cause__).__name__ if e.__cause__ is not None else None
        context = type(e.__context__).__name__ if e.__context__ is not None else None
        message = getattr(e, "message", None)
        return (
            "error",
            f"{type(e).__module__}.{type(e).__qualname__}",
            getattr(e, "code", None),
            _no_address(message) if isinstance(message, str) else message,
            _no_address(str(e)),
            cause,
            context,
            e.__suppress_context__,
        )
    assert isinstance(rec, Recording)
    a = rec.acc_g
    digest = hashlib.sha256(a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes()).hexdigest()
    return (
        "ok",
        type(rec).__name__,
        digest,
        a.dtype.str,
        a.shape,
        bool(a.flags.c_contiguous),
        type(rec.fs_hz).__name__,
        rec.fs_hz,
        rec.format,
        list(rec.metadata.items()),
    )


def run(n_fuzz: int) -> dict[str, tuple]:
    res: dict[str, tuple] = {}
    for gen in (good_cases(), test_cases(), fuzz_cases(n_fuzz)):
        for name, data, kwargs in gen:
            assert name not in res, name
            res[name] = outcome(data, kwargs)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--compare", type=Path)
    ap.add_argument("--n-fuzz", type=int, default=1500, help="inputs per fuzz generator")
    args = ap.parse_args()
    res = run(args.n_fuzz)
    n_ok = sum(r[0] == "ok" for r in res.values())
    codes = {r[2] for r in res.values() if r[0] == "error"}
    print(f"{len(res)} cases: {n_ok} accepted, {len(res) - n_ok} refused ({len(codes)} codes)")
    if args.save:
        with open(args.save, "wb") as f:
            pickle.dump(res, f)
        print(f"saved to {args.save}")
        return
    with open(args.compare, "rb") as f:
        ref = pickle.load(f)
    if set(ref) != set(res):
        print(f"CASE SETS DIFFER: {len(set(ref) ^ set(res))} names in only one of them")
    common = sorted(set(ref) & set(res))
    diff = [k for k in common if ref[k] != res[k]]
    for k in diff[:10]:
        print(f"DIFFERS {k}:\n  before {ref[k]}\n  after  {res[k]}")
    print(f"compared {len(common)} cases: {len(diff)} differences")
    print("EQUAL" if not diff and set(ref) == set(res) else "NOT EQUAL")


if __name__ == "__main__":
    main()
