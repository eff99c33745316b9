"""Fuzzing read_passage: it returns a valid Recording or raises PassageFileError, nothing else.

Inputs: random bytes (bare and behind each magic number), CSV-like text from a grammar of the
tokens the parser looks at, hand-made .npy headers, and truncated / byte-mutated / spliced
valid files of every format, each also gzip-compressed before or after mutation. Every example
runs under a hypothesis deadline and every test under pytest-timeout, so a hang fails.

The default run is a short campaign (a few seconds); ``pytest -m slow`` runs a long one.
"""

from __future__ import annotations

import gzip
import io
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.processing.passage_file import (
    ERROR_CODES,
    MIN_DURATION_S,
    PassageFileError,
    Recording,
    read_passage,
)

FS = 2000.0
_N = 2500  # 1.25 s: just above the minimum, so many mutations cross the short/long limits

# Short default campaign; the slow profile is the long one.
FAST = settings(
    max_examples=150,
    deadline=2000,  # ms per example: a hang or quadratic blow-up fails here
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
LONG = settings(
    max_examples=4000,
    deadline=2000,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _seed_files() -> dict[str, bytes]:
    rng = np.random.default_rng(7)
    acc = rng.normal(0.0, 4.0, _N)
    t = np.arange(_N) / FS
    rows = "\n".join(f"{ti:.6f},{a:.5f}" for ti, a in zip(t, acc, strict=True))
    csv = (
        "# fs_hz: 2000\n# crossing: HOR-22A\n# recorded_at: 2017-10-02T08:14:00Z\n"
        "# unit: g\n# speed_mps: 44.4\nt_s,acc_g\n" + rows + "\n"
    ).encode()
    tsv = csv.replace(b",", b"\t")
    single = ("# fs_hz: 2000\nacc_mps2\n" + "\n".join(f"{a:.4f}" for a in acc)).encode()
    npy = io.BytesIO()
    np.save(npy, acc.astype(np.float32))
    npz = io.BytesIO()
    np.savez(npz, acc_g=acc, fs_hz=FS, crossing="STE-21A", speed_mps=38.0)
    npzc = io.BytesIO()
    np.savez_compressed(npzc, acc_mps2=acc, t_s=t, train_type="X31")
    plain = {
        "csv": csv,
        "tsv": tsv,
        "single": single,
        "npy": npy.getvalue(),
        "npz": npz.getvalue(),
        "npzc": npzc.getvalue(),
    }
    out = dict(plain)
    out.update({f"{k}.gz": gzip.compress(v, compresslevel=1) for k, v in plain.items()})
    return out


SEEDS = _seed_files()
SEED_NAMES = sorted(SEEDS)


def check(data: bytes, **kwargs: object) -> None:
    """The property: a valid Recording or a PassageFileError with a known code and a message."""
    try:
        rec = read_passage(data, **kwargs)
    except PassageFileError as err:
        assert err.code in ERROR_CODES, err.code
        assert isinstance(str(err), str) and len(str(err)) > 10
        return
    assert isinstance(rec, Recording)
    assert rec.acc_g.ndim == 1 and rec.acc_g.dtype == np.float64
    assert np.isfinite(rec.acc_g).all()
    assert np.isfinite(rec.fs_hz) and rec.fs_hz > 0
    max_duration_s = float(kwargs.get("max_duration_s", 120.0))  # type: ignore[arg-type]
    assert MIN_DURATION_S <= rec.duration_s <= max_duration_s + 1.0 / rec.fs_hz
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in rec.metadata.items())


call_kwargs = st.fixed_dictionaries(
    {},
    optional={
        "fs_hz": st.sampled_from([FS, 20000.0, 1.0, 1e-300, 1e300]),
        "max_duration_s": st.sampled_from([1.0, 1.3, 5.0, 120.0]),
        "max_samples": st.sampled_from([1, 2400, 2600, 10**9]),
    },
)


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A valid seed file, then a few truncations / overwrites / insertions / deletions."""
    data = bytearray(SEEDS[draw(st.sampled_from(SEED_NAMES))])
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["truncate", "flip", "set", "insert", "delete", "splice"]))
        if not data:
            break
        i = draw(st.integers(0, len(data) - 1))
        if op == "truncate":
            del data[i:]
        elif op == "flip":
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set":
            data[i] = draw(
                st.sampled_from(
                    [
                        0,
                        0xFF,
                        0x7F,
                        ord(","),
                        ord("\n"),
                        ord("#"),
                        ord("e"),
                        ord("-"),
                        ord("."),
                        ord("9"),
                    ]
                )
            )
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=32))
        elif op == "delete":
            del data[i : i + draw(st.integers(1, 256))]
        else:  # splice a chunk of another seed in
            other = SEEDS[draw(st.sampled_from(SEED_NAMES))]
            j = draw(st.integers(0, len(other) - 1))
            data[i:i] = other[j : j + draw(st.integers(1, 512))]
    if draw(st.booleans()) and draw(st.booleans()):
        return gzip.compress(bytes(data), compresslevel=1)  # mutated inner file behind gzip
    return bytes(data)


_TOKENS = [
    "# fs_hz: 2000",
    "# fs_hz: 0",
    "# fs_hz: -1",
    "# fs_hz: nan",
    "# fs_hz: 1e9",
    "# unit: g",
    "# unit: m/s^2",
    "# unit: furlong",
    "# speed_mps: x",
    "# recorded_at: 2017-10-02T08:14:00Z",
    "# recorded_at: never",
    "# : :",
    "#",
    "t_s,acc_g",
    "acc_g",
    "acc_mps2",
    "t_s\tacc_g",
    "time_ms,acc",
    "acc_g,acc_g",
    "a;b",
    "0.0005,1.5",
    "1.5",
    "-2e-3",
    "nan",
    "inf",
    "",
    ",",
    "\t",
    "1,2,3",
    "1e999",
    '"1.0"',
    "0.001,1",
    "0.0005,",
    "\ufeff",
    "\r",
    "１",
    "1_000",
]


@st.composite
def text_grammar(draw: st.DrawFn) -> bytes:
    lines = draw(st.lists(st.sampled_from(_TOKENS), max_size=30))
    # Repeat a body line so that some inputs are long enough to be accepted.
    if draw(st.booleans()):
        row = draw(st.sampled_from(["1.5", "-0.25", "2"]))
        lines += [row] * draw(st.sampled_from([10, 1999, 2000, 2600]))
    if draw(st.booleans()):
        lines += draw(st.lists(st.text(max_size=20), max_size=5))
    return "\n".join(lines).encode("utf-8", "surrogatepass")


@st.composite
def npy_header(draw: st.DrawFn) -> bytes:
    """Hand-made .npy headers: odd shapes, dtypes, versions, lengths; data short or long."""
    descr = draw(
        st.sampled_from(
            [
                "'<f8'",
                "'>f4'",
                "'|O'",
                "'<U3'",
                "'<c16'",
                "'<i2'",
                "[('a', '<f8')]",
                "'<f8x'",
                "None",
                "'V0'",
                "('<f8', (2,))",
            ]
        )
    )
    shape = draw(
        st.sampled_from(
            [
                "(2500,)",
                "()",
                "(0,)",
                "(-1,)",
                "(10**12,)",
                "(2, 1250)",
                "(99999999999999999999,)",
                "(2500, 0)",
                "'x'",
                "(1.5,)",
            ]
        )
    )
    fortran = draw(st.sampled_from(["False", "True", "0"]))
    header = f"{{'descr': {descr}, 'fortran_order': {fortran}, 'shape': {shape}, }}"
    header += draw(st.sampled_from(["", " " * 20, "\n", "(" * 300]))
    raw = header.encode("latin-1")
    version = draw(st.sampled_from([b"\x01\x00", b"\x02\x00", b"\x03\x00", b"\x09\x09"]))
    length = len(raw) if draw(st.booleans()) else draw(st.integers(0, 70000))
    size_field = (
        length.to_bytes(2 if version == b"\x01\x00" else 4, "little", signed=False)
        if length < 65536 or version != b"\x01\x00"
        else b"\xff\xff"
    )
    body = draw(st.sampled_from([b"", b"\x00" * 8 * 2500, b"\x00" * 20001, b"\x01" * 7]))
    return b"\x93NUMPY" + version + size_field + raw + body


magic_prefixed = st.builds(
    lambda magic, tail: magic + tail,
    st.sampled_from(
        [
            b"",
            b"\x1f\x8b",
            b"\x1f\x8b\x08\x00",
            b"\x93NUMPY",
            b"\x93NUMPY\x01\x00",
            b"PK\x03\x04",
            b"PK\x05\x06",
            b"\xef\xbb\xbf",
        ]
    ),
    st.binary(max_size=2048),
)


@pytest.mark.timeout(60)
@FAST
@given(data=st.binary(max_size=4096), kwargs=call_kwargs)
def test_random_bytes(data: bytes, kwargs: dict) -> None:
    check(data, **kwargs)


@pytest.mark.timeout(60)
@FAST
@given(data=magic_prefixed, kwargs=call_kwargs)
def test_random_bytes_behind_magic_numbers(data: bytes, kwargs: dict) -> None:
    check(data, **kwargs)


@pytest.mark.timeout(120)
@FAST
@given(data=mutated(), kwargs=call_kwargs)
def test_mutated_valid_files(data: bytes, kwargs: dict) -> None:
    check(data, **kwargs)


@pytest.mark.timeout(60)
@FAST
@given(data=text_grammar(), kwargs=call_kwargs)
def test_csv_grammar(data: bytes, kwargs: dict) -> None:
    check(data, **kwargs)


@pytest.mark.timeout(60)
@FAST
@given(data=npy_header(), kwargs=call_kwargs)
def test_npy_headers(data: bytes, kwargs: dict) -> None:
    check(data, **kwargs)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", SEED_NAMES)
def test_every_truncation_prefix_of_small_files(name: str) -> None:
    """Deterministic: every cut point near the start and end, and 200 evenly spread ones."""
    data = SEEDS[name]
    cuts = set(range(0, min(len(data), 300))) | set(range(max(0, len(data) - 64), len(data)))
    cuts |= set(np.linspace(0, len(data), 200, dtype=int).tolist())
    t0 = time.perf_counter()
    for cut in sorted(cuts):
        check(data[:cut], fs_hz=FS)
    assert time.perf_counter() - t0 < 30


def test_seed_files_are_accepted() -> None:
    # The mutation campaign is only meaningful if its starting points are valid files.
    for name in SEED_NAMES:
        kwargs = {"fs_hz": FS} if name.startswith("npy") else {}
        rec = read_passage(SEEDS[name], **kwargs)
        assert rec.acc_g.size == _N, name


@pytest.mark.slow
@pytest.mark.timeout(1800)
@LONG
@given(
    data=st.one_of(
        mutated(), text_grammar(), npy_header(), magic_prefixed, st.binary(max_size=65536)
    ),
    kwargs=call_kwargs,
)
def test_long_campaign(data: bytes, kwargs: dict) -> None:
    check(data, **kwargs)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_long_random_mutation_loop() -> None:
    """Plain numpy-driven mutation loop (no shrinking, many more inputs per second)."""
    rng = np.random.default_rng()
    worst = 0.0
    for _ in range(30_000):
        data = bytearray(SEEDS[SEED_NAMES[rng.integers(len(SEED_NAMES))]])
        for _ in range(rng.integers(1, 8)):
            i = int(rng.integers(len(data))) if data else 0
            op = rng.integers(4)
            if op == 0:
                del data[i:]
            elif op == 1 and data:
                data[i] = int(rng.integers(256))
            elif op == 2:
                data[i:i] = rng.bytes(int(rng.integers(1, 64)))
            else:
                del data[i : i + int(rng.integers(1, 512))]
        t0 = time.perf_counter()
        check(bytes(data), fs_hz=FS if rng.random() < 0.5 else None)
        worst = max(worst, time.perf_counter() - t0)
    assert worst < 2.0
