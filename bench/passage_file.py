"""Parse speed of read_passage on a maximal recording: 120 s at 20 kHz (2.4 M samples).

    python bench/passage_file.py [--repeat 3]

Prints the median wall time per format (CSV with a time column, single-column CSV, TSV,
gzip CSV, npy, npz, npz.gz) and the file sizes. Inputs are built with numpy here.
"""

from __future__ import annotations

import argparse
import gzip
import io
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from app.processing.passage_file import read_passage

FS_HZ = 20_000.0
DURATION_S = 120.0


def build() -> dict[str, tuple[bytes, dict]]:
    n = int(FS_HZ * DURATION_S)
    rng = np.random.default_rng(0)
    acc = rng.normal(0.0, 3.0, n)
    t = np.arange(n) / FS_HZ
    meta = "# fs_hz: 20000\n# crossing: HOR-22A\n# recorded_at: 2017-10-02T08:14:00Z\n"
    buf = io.StringIO()
    buf.write(meta + "t_s,acc_g\n")
    np.savetxt(buf, np.column_stack([t, acc]), fmt=["%.5f", "%.6f"], delimiter=",")
    csv_time = buf.getvalue().encode()
    buf = io.StringIO()
    buf.write(meta + "acc_g\n")
    np.savetxt(buf, acc, fmt="%.9g")
    csv_single = buf.getvalue().encode()
    npy = io.BytesIO()
    np.save(npy, acc)
    npz = io.BytesIO()
    np.savez(npz, acc_g=acc, fs_hz=FS_HZ, crossing="HOR-22A")
    return {
        "csv (t_s,acc_g)": (csv_time, {}),
        "csv (acc_g only)": (csv_single, {}),
        "tsv (t_s,acc_g)": (csv_time.replace(b",", b"\t"), {}),
        "csv.gz (t_s,acc_g)": (gzip.compress(csv_time, compresslevel=6), {}),
        "npy": (npy.getvalue(), {"fs_hz": FS_HZ}),
        "npz": (npz.getvalue(), {}),
        "npz.gz": (gzip.compress(npz.getvalue(), compresslevel=6), {}),
    }


# VmHWM (peak RSS of this process image; ru_maxrss survives exec on Linux, VmHWM does not)
_CHILD = """
import sys
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
from app.processing.passage_file import read_passage
data = open(sys.argv[1], "rb").read()
kw = {"fs_hz": 20000.0} if sys.argv[2] == "npy" else {}
before = hwm()
read_passage(data, **kw)
print(hwm() - before, len(data) / 1e6)
"""


def peak_memory_mb(name: str, data: bytes) -> float:
    """Extra peak RSS of one parse in a fresh process (file bytes already loaded), MiB."""
    with tempfile.NamedTemporaryFile(delete=False) as f:
        f.write(data)
    try:
        out = subprocess.run(
            [sys.executable, "-c", _CHILD, f.name, name.split()[0]],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
    finally:
        os.unlink(f.name)
    return float(out[0])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    files = build()
    print(f"read_passage, {DURATION_S:g} s x {FS_HZ:g} Hz = {int(DURATION_S * FS_HZ)} samples")
    # CPU time as well: on a loaded machine the wall time says more about the neighbours
    print(
        f"{'format':22s} {'size MB':>9s} {'median s':>9s} {'min s':>7s} {'min CPU s':>10s} "
        f"{'+peak RSS MiB':>14s}"
    )
    for name, (data, kwargs) in files.items():
        times, cpu = [], []
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            rec = read_passage(data, **kwargs)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        assert rec.acc_g.size == int(DURATION_S * FS_HZ), name
        mem = peak_memory_mb(name, data)
        print(
            f"{name:22s} {len(data) / 1e6:9.1f} {statistics.median(times):9.3f} "
            f"{min(times):7.3f} {min(cpu):10.3f} {mem:14.0f}"
        )


if __name__ == "__main__":
    main()
