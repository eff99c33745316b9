"""Wheel-impact detection: same results as the plain reference, and its cost. Prints figures.

    python bench/impacts.py              # validation sets seeds 11 and 5 (40 passages each)
    python bench/impacts.py --n 12 --repeats 5

1. Equality: ``impacts.find_bursts`` against the plain reference implementation kept in
   tests/processing/test_impacts.py (whole-record sosfiltfilt, np.median, find_peaks, band
   strengths of every burst on its own padded excerpt), on the validation sets (seeds 11 and
   5, paper noise and sensor noise) and on the voided cases of bench/voids.py (seeds 1 and 2),
   each record whole and as its first 5 s (zero-padded to 5 s as bench/reconstruction.py
   does). Wheel times, void-burst times and wheel strengths must be identical; the band
   strengths are printed as their largest relative difference.
2. Cost: thread CPU time of one call per 5 s / 20 kHz record, the implementation before the
   fast path (impacts.py of commit b4d84ca, read with git; without git the plain reference)
   and the current one interleaved, median over the 5 s records of the median of
   ``--repeats`` calls; also with the cache evicted before every call (as inside
   reconstruct_displacement, which finds the impacts after other work).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # single-threaded, as the reconstruction targets are stated

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from app.processing import impacts  # noqa: E402
from app.processing import synthetic as syn  # noqa: E402
from tests.processing.test_impacts import _ref_bursts  # noqa: E402


def five_second(a: np.ndarray, fs_hz: float) -> np.ndarray:
    n = int(5.0 * fs_hz)
    a = a[:n]
    return np.pad(a, (0, n - a.size)) if a.size < n else a


def record_sets(n: int) -> list[tuple[str, list[tuple[np.ndarray, float]]]]:
    import voids

    out = []
    for seed in (11, 5):
        for name, noise in (("paper", syn.paper_noise()), ("sensor", syn.sensor_noise())):
            recs = [(p.acc_g, p.fs_hz) for p in syn.iter_validation_set(n, seed=seed, noise=noise)]
            out.append((f"seed {seed}, {name} noise", recs))
    recs = []
    for seed in (1, 2):
        for _label, spec, noise, _name in voids.cases(16, seed):
            p = syn.simulate_passage(noise=noise, **spec)
            recs.append((p.acc_g, p.fs_hz))
    out.append(("voided (bench/voids.py, seeds 1, 2)", recs))
    return out


def equality(sets: list[tuple[str, list[tuple[np.ndarray, float]]]]) -> None:
    print("== equality with the reference (each record whole and its first 5 s)")
    head = ("records", "wheels", "voids", "differ", "high/low")
    print(f"{'set':38s} " + " ".join(f"{h:>8s}" for h in head))
    for name, recs in sets:
        n_rec = n_wheel = n_void = n_diff = 0
        worst = 0.0
        for acc, fs in recs:
            for a in (acc, five_second(acc, fs)):
                b = impacts.find_bursts(a, fs)
                wheels, voids, strength, high, low = _ref_bursts(a, fs)
                same = (
                    np.array_equal(b.wheel_times_s, wheels)
                    and np.array_equal(b.void_times_s, voids)
                    and np.array_equal(b.wheel_strength_g, strength)
                )
                n_rec += 1
                n_diff += not same
                n_wheel += wheels.size
                n_void += voids.size
                if same and high.size:
                    rel = np.abs(np.r_[b.high_g - high, b.low_g - low]) / np.r_[high, low]
                    worst = max(worst, float(rel.max()))
        print(f"{name:38s} {n_rec:8d} {n_wheel:8d} {n_void:8d} {n_diff:8d} {worst:8.1e}")


PREVIOUS = "b4d84ca"  # the last commit before the fast path


def previous_find_bursts() -> Callable | None:
    """``find_bursts`` of impacts.py at commit PREVIOUS, read with git (None without git)."""
    try:
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{PREVIOUS}:app/processing/impacts.py"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    module = types.ModuleType(f"impacts_{PREVIOUS}")
    sys.modules[module.__name__] = module  # (dataclasses look their module up)
    exec(compile(src, f"impacts_{PREVIOUS}.py", "exec"), module.__dict__)
    return module.find_bursts


def timing(sets: list[tuple[str, list[tuple[np.ndarray, float]]]], repeats: int) -> None:
    recs = [(five_second(a, fs), fs) for _, rs in sets[:1] + sets[2:3] for a, fs in rs]
    junk = np.ones(4_000_000)  # 32 MB: evicts the record from the cache between calls
    prev = previous_find_bursts()
    first = ("plain reference", _ref_bursts) if prev is None else (f"before ({PREVIOUS})", prev)
    impls = dict([first, ("current", impacts.find_bursts)])
    cpu = {(w, c): [[] for _ in recs] for w in impls for c in (False, True)}
    for a, fs in recs[:2]:
        for f in impls.values():
            f(a, fs)
    load_start = "/".join(f"{x:.1f}" for x in os.getloadavg())
    for _ in range(repeats):
        for i, (a, fs) in enumerate(recs):
            for cold in (False, True):
                for who, f in impls.items():
                    if cold:
                        junk += 1.0
                    t0 = time.thread_time()
                    f(a, fs)
                    cpu[(who, cold)][i].append(time.thread_time() - t0)
    load_end = "/".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"\n== cost per 5 s / 20 kHz record ({len(recs)} records: seeds 11 and 5, paper noise), "
        f"median of the per-record median of {repeats}; thread CPU time, ms"
    )
    print(f"load average (1/5/15 min) at start {load_start}, at end {load_end}")
    print(f"{'':14s} " + " ".join(f"{w:>17s}" for w in impls))
    for cold in (False, True):
        per = {w: np.array([np.median(x) for x in cpu[(w, cold)]]) * 1e3 for w in impls}
        print(
            f"{'cache evicted' if cold else 'warm':14s} "
            + " ".join(f"{np.median(v):17.2f}" for v in per.values())
        )
    first = next(iter(impls))
    ratio = np.array([np.median(x) for x in cpu[(first, True)]]) / np.array(
        [np.median(x) for x in cpu[("current", True)]]
    )
    print(f"{first} / current, cache evicted: median {np.median(ratio):.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=40, help="passages per validation set")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip", default="", help="comma list of: equality,timing")
    args = ap.parse_args()
    skip = set(args.skip.split(",")) - {""}
    sets = record_sets(args.n)
    if "equality" not in skip:
        equality(sets)
    if "timing" not in skip:
        timing(sets, args.repeats)


if __name__ == "__main__":
    main()
