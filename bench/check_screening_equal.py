"""Old vs new screening.py: identical results on the wake-up bench's recordings.

    git show main:app/processing/screening.py > /tmp/screening_old.py
    PYTHONPATH=. python bench/check_screening_equal.py [--old /tmp/screening_old.py] [--seeds 11,5]

Builds the recordings of bench/screening_wakeup.py (sets V, M, D, X for the given seeds and the
default single-seed mode A-D, n 40 seed 11; plus F: set V at 2 and 10 kHz) and compares
``detect_wakeup_transient`` and ``screen`` of both modules exactly (dataclass fields with ==:
every field, None-ness, flags, floats). Exit status 1 on any difference.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import screening_wakeup as bench

from app.processing import screening as new
from app.processing import synthetic as syn


def _load(path: str):
    spec = importlib.util.spec_from_file_location("screening_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["screening_old"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def large_recordings(kind: str, seeds: list[int]) -> Iterator[tuple[str, np.ndarray, float]]:
    for seed in seeds if kind != "D" else [0]:
        for i, spec in enumerate(bench._set_specs(kind, seed)):
            p = syn.simulate_passage(**spec)
            q = syn.simulate_passage(
                **{**spec, "noise": dataclasses.replace(spec["noise"], wakeup=False)}
            )
            yield f"{kind}{seed}#{i}", p.acc_g, p.fs_hz
            yield f"{kind}{seed}#{i} twin", q.acc_g, q.fs_hz
            if kind == "V":
                c = syn.simulate_passage(**{**spec, "noise": None})
                yield f"{kind}{seed}#{i} clean", c.acc_g, c.fs_hz


def other_rate_recordings(seeds: list[int]) -> Iterator[tuple[str, np.ndarray, float]]:
    """F: set V (burst and no-burst twin) simulated at 2 and 10 kHz (other block sizes)."""
    for fs in (2000.0, 10000.0):
        for seed in seeds:
            for i, spec in enumerate(syn.validation_specs(40, seed)):
                for wakeup in (True, False):
                    noise = dataclasses.replace(syn.sensor_noise(), wakeup=wakeup)
                    p = syn.simulate_passage(noise=noise, fs_hz=fs, **spec)
                    yield f"F{fs:g}/{seed}#{i}{'' if wakeup else ' twin'}", p.acc_g, p.fs_hz


def default_recordings(n: int, seed: int) -> Iterator[tuple[str, np.ndarray, float]]:
    for i, (case, acc, fs, _rel, _end) in enumerate(bench.default_cases(n, seed)):
        yield f"{case}#{i}", acc, fs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", default="/tmp/screening_old.py")
    ap.add_argument("--seeds", default="11,5")
    ap.add_argument("--sets", default="default,V,M,D,X,F")
    args = ap.parse_args()
    old = _load(args.old)
    seeds = [int(s) for s in args.seeds.split(",")]
    n = diff = cut = 0
    t0 = time.perf_counter()
    for kind in args.sets.split(","):
        if kind == "default":
            recs = default_recordings(40, 11)
        elif kind == "F":
            recs = other_rate_recordings(seeds)
        elif kind == "X":
            recs = ((n, a, f) for n, a, f, _ in bench.mid_train_starts(seeds))
        else:
            recs = large_recordings(kind, seeds)
        k_n = k_diff = 0
        for name, acc, fs in recs:
            wo, wn = old.detect_wakeup_transient(acc, fs), new.detect_wakeup_transient(acc, fs)
            so, sn = old.screen(acc, fs), new.screen(acc, fs)
            same_w = (wo is None) == (wn is None) and (
                wo is None or (wo.end_index, wo.overlaps_axles) == (wn.end_index, wn.overlaps_axles)
            )
            same_s = dataclasses.astuple(so) == dataclasses.astuple(sn)
            k_n += 1
            cut += wo is not None
            if not (same_w and same_s):
                k_diff += 1
                print(f"DIFF {name}: old {wo} {so} / new {wn} {sn}")
        print(f"[{kind}] {k_n} recordings, {k_diff} differences ({time.perf_counter() - t0:.0f} s)")
        n += k_n
        diff += k_diff
    print(f"total: {n} recordings compared ({cut} with a transient cut), {diff} differences")
    sys.exit(1 if diff else 0)


if __name__ == "__main__":
    main()
