"""Benchmark of the displacement reconstruction (issue 2 acceptance). Prints figures.

    python bench/reconstruction.py            # full run (~ several minutes)
    python bench/reconstruction.py --n 12     # quicker

1. Error table on the same passages for: the robust default, the literal paper method, the
   robust method without the basin restoration (ablation), and the paper's time-domain peers
   (Trifunac-Lee, Converse BAP, Chiu; Butterworth high-pass orders 4/6/8 at 0.8 Hz, Simpson).
   Metric: relative error of the mean per-axle maximum (windows around the TRUE axle times) vs
   the truth. Sets: tuning set (seed 11, paper noise), held-out set (seed 2027, paper noise,
   never used for tuning), clean set (seed 11 without noise).
2. Per-class figures of the default on the noisy sets.
3. Exhaustive vs two-stage cut-off search on the same criterion: optimum never worse.
4. Timing (single-threaded): median ms per 5 s / 20 kHz passage, exhaustive vs two-stage.
5. Peak memory for a 120 s / 20 kHz recording, in subprocesses: reconstruct_displacement alone,
   the whole analysis (read_passage + analyse_passage) and ``crossmon analyze`` on a .npz file.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # single-threaded BLAS, as the targets are stated

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.processing import synthetic as syn  # noqa: E402
from app.processing.peers import PEERS, peer_displacement  # noqa: E402
from app.processing.reconstruction import reconstruct_displacement  # noqa: E402

TUNE_SEED = 11
HELDOUT_SEED = 2027


def methods() -> dict[str, object]:
    out: dict[str, object] = {
        "robust (default, exhaustive)": lambda p: (
            reconstruct_displacement(p.acc_g, p.fs_hz, p.speed_mps).disp_mm
        ),
        "paper (literal, two-stage)": lambda p: (
            reconstruct_displacement(
                p.acc_g, p.fs_hz, p.speed_mps, method="paper", cutoff_search="two_stage"
            ).disp_mm
        ),
        "robust w/o basin restoration": lambda p: (
            reconstruct_displacement(
                p.acc_g, p.fs_hz, p.speed_mps, basin_restore=False, fmax_hz=2.0
            ).disp_mm
        ),
    }
    for peer in PEERS:
        for order in (4, 6, 8):
            out[f"{peer} (Butterworth {order}, 0.8 Hz)"] = lambda p, peer=peer, order=order: (
                peer_displacement(p.acc_g, p.fs_hz, peer, order=order)
            )
    return out


def summary(errs: list[float]) -> str:
    a = np.abs(np.asarray(errs)) * 100
    if a.size == 0:
        return "   (none)"
    return (
        f"{np.median(a):8.2f} {np.percentile(a, 90):8.2f} {100 * np.mean(errs):+9.2f} {a.size:4d}"
    )


def accuracy(
    n: int, all_methods: bool, fresh_seed: int | None = None, sensitivity: bool = False
) -> dict[str, list]:
    meths = methods()
    if not all_methods:
        meths = {k: v for k, v in meths.items() if not k.startswith(PEERS)}
    sets: dict[str, tuple[int, bool | syn.NoiseParams]] = {
        "tuning (seed 11, paper noise)": (TUNE_SEED, True),
        "held-out (seed 2027, paper noise)": (HELDOUT_SEED, True),
        "clean (seed 11, no noise)": (TUNE_SEED, False),
    }
    if fresh_seed is not None:
        sets[f"fresh (seed {fresh_seed}, paper noise)"] = (fresh_seed, True)
        sets[f"fresh clean (seed {fresh_seed}, no noise)"] = (fresh_seed, False)
    if sensitivity:
        # Sensitivity to the reading of the paper's sine (5 % of the white noise's RMS instead
        # of its peak); not the validation figure (docs/reconstruction.md).
        rms = syn.NoiseParams(sine_reference="rms")
        sets["sensitivity: tuning (seed 11, sine 5 % of RMS)"] = (TUNE_SEED, rms)
        sets["sensitivity: held-out (seed 2027, sine 5 % of RMS)"] = (HELDOUT_SEED, rms)
    per_class: dict[str, list] = defaultdict(list)
    flags: dict[str, list[tuple[float, bool]]] = defaultdict(list)
    for set_name, (seed, noise) in sets.items():
        errs: dict[str, list[float]] = defaultdict(list)
        t0 = time.perf_counter()
        paper_noise = noise is True and seed in (TUNE_SEED, HELDOUT_SEED)
        for p in syn.iter_validation_set(n, seed=seed, noise=noise):
            for name, fn in meths.items():
                if not noise and name.startswith(PEERS):
                    continue
                if name.startswith("robust (default"):
                    r = reconstruct_displacement(p.acc_g, p.fs_hz, p.speed_mps)
                    e = p.mean_axle_max_error(r.disp_mm)
                    flags[set_name].append((e, bool(r.params.get("uncertain", False))))
                else:
                    e = p.mean_axle_max_error(fn(p))  # type: ignore[operator]
                errs[name].append(e)
                if name.startswith("robust (default") and paper_noise:
                    tr = p.track
                    per_class[f"pad={tr.pad}"].append(e)
                    per_class[f"voided={'yes' if tr.voided_sleepers else 'no'}"].append(e)
                    per_class[f"train={p.train}"].append(e)
                    per_class[f"direction={tr.direction}"].append(e)
                    band = (
                        "20-33"
                        if p.speed_mps < 33.3
                        else "33-47"
                        if p.speed_mps < 46.7
                        else "47-60"
                    )
                    per_class[f"speed={band} m/s"].append(e)
                    kb = tr.ballast_stiffness_mn_m2
                    per_class[
                        f"ballast={'10-20' if kb < 20 else '20-32' if kb < 32 else '32-45'}"
                    ].append(e)
        print(f"\n== {set_name}: {n} passages ({time.perf_counter() - t0:.0f} s)")
        print(f"{'method':40s} {'median%':>8s} {'p90%':>8s} {'mean±%':>9s} {'n':>4s}")
        for name in meths:
            if errs[name]:
                print(f"{name:40s} {summary(errs[name])}")
    print("\n== default method: passages flagged params['uncertain'] (they still count above)")
    for set_name, rows in flags.items():
        e = np.array([r[0] for r in rows])
        f = np.array([r[1] for r in rows])
        parts = [f"{f.sum():3d} of {f.size:3d} flagged"]
        for label, sel in (("flagged", f), ("not flagged", ~f)):
            if sel.any():
                a = np.abs(e[sel]) * 100
                parts.append(f"{label} median {np.median(a):.2f} p90 {np.percentile(a, 90):.2f} %")
        print(f"{set_name:52s} " + "; ".join(parts))
    print("\n== default method per class (tuning and held-out paper-noise sets pooled)")
    print(f"{'class':24s} {'median%':>8s} {'p90%':>8s} {'mean±%':>9s} {'n':>4s}")
    for cls in sorted(per_class):
        print(f"{cls:24s} {summary(per_class[cls])}")
    return per_class


def five_second(p: syn.SyntheticPassage) -> np.ndarray:
    """The first 5 s of the recording; a shorter one goes on recording its own sensor noise.

    (Until 2026-12-12 the rest was digital zeros, which no sensor records: an all-zero tail
    has no noise floor, so the impact detector met every rounding-level wiggle there as a
    candidate peak. Figures before and after the change are in docs/reconstruction.md.)
    """
    n = int(5.0 * p.fs_hz)
    a = p.acc_g[:n]
    if a.size >= n:
        return a
    noise_rms = float(np.std(p.acc_g - p.acc_clean_g))
    tail = np.random.default_rng(p.seed).standard_normal(n - a.size) * noise_rms
    return np.concatenate([a, tail])


def fft_pair_ms(n: int, n_fft: int) -> float:
    """One rfft + irfft of the zero-padded length (thread CPU time): the unit of cost."""
    from scipy import fft as sfft

    x = np.random.default_rng(0).standard_normal(n)
    t0 = time.thread_time()
    sfft.irfft(sfft.rfft(x, n=n_fft, workers=1), n=n_fft, workers=1)
    return (time.thread_time() - t0) * 1e3


def _load() -> str:
    try:
        return "/".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def timing(repeats: int) -> None:
    """Interleaved timing in one process, thread CPU time (the machine may be shared).

    Every repeat runs, for every passage, the default (exhaustive) and the two-stage scan back
    to back, for the robust and the paper method, first as a plain call (impacts detected
    inside) and then with the wheel-impact times supplied as the pipeline does
    (``axle_times_s``), so load changes hit all variants alike.
    """
    from app.processing import reconstruction as rec
    from app.processing.impacts import find_wheel_impacts

    specs = syn.validation_specs(8, seed=99)
    passages = [syn.simulate_passage(noise=syn.NoiseParams(), **s) for s in specs]
    accs = [five_second(p) for p in passages]
    impacts = [find_wheel_impacts(a, p.fs_hz) for a, p in zip(accs, passages, strict=True)]
    variants = [
        ("robust", "exhaustive", False),
        ("robust", "two_stage", False),
        ("paper", "exhaustive", False),
        ("paper", "two_stage", False),
        ("robust", "exhaustive", True),
        ("robust", "two_stage", True),
    ]
    # One-time constants of the convolution path (kernel spectrum, chirp-z constants): the
    # first call for a new length ladder step pays them; measure that once, then warm up.
    for cache in (
        rec._fdi_kernel,
        rec._fdi_kernel_spectrum,
        rec._czt_constants,
        rec._low_bins_kernel,
    ):
        cache.cache_clear()
    p0 = passages[0]
    t0 = time.thread_time()
    reconstruct_displacement(accs[0], p0.fs_hz, p0.speed_mps)
    cold_ms = (time.thread_time() - t0) * 1e3
    t0 = time.thread_time()
    reconstruct_displacement(accs[0], p0.fs_hz, p0.speed_mps)
    warm_ms = (time.thread_time() - t0) * 1e3
    load_start = _load()
    cpu: dict[tuple, list[list[float]]] = {v: [[] for _ in passages] for v in variants}
    search: dict[tuple, list[list[float]]] = {v: [[] for _ in passages] for v in variants}
    objective: dict[tuple, list[float]] = {v: [0.0] * len(passages) for v in variants}
    visited: list[int] = []
    units: list[float] = []
    for _ in range(repeats):
        units.append(fft_pair_ms(accs[0].size, 2**19))
        for i, (acc, p) in enumerate(zip(accs, passages, strict=True)):
            for v in variants:
                method, how, given = v
                kw = {"axle_times_s": impacts[i]} if given else {}
                t0 = time.thread_time()
                r = reconstruct_displacement(
                    acc, p.fs_hz, p.speed_mps, method=method, cutoff_search=how, **kw
                )
                cpu[v][i].append(time.thread_time() - t0)
                search[v][i].append(r.params["search_s"])
                objective[v][i] = r.objective
                if how == "two_stage":
                    visited.append(r.params.get("visited", 0))
    load_end = _load()
    unit = float(np.median(units))

    def med(d: dict, v: tuple) -> float:
        return float(np.median([np.median(x) for x in d[v]])) * 1e3

    print(
        f"\n== timing: median over 8 passages (5 s / 20 kHz) of the median of {repeats} "
        "interleaved repeats; thread CPU time, single-threaded"
    )
    print(
        f"load average (1/5/15 min) at start {load_start}, at end {load_end}, {os.cpu_count()} CPUs"
    )
    print(f"one rfft+irfft pair of N = 2^19 (the two-stage scan's unit) takes {unit:.1f} ms now")
    print(f"{'method / search':34s} {'total ms':>9s} {'pairs':>6s} {'search ms':>10s}")
    for v in variants:
        method, how, given = v
        name = f"{method} {how}" + (" (impacts given)" if given else "")
        tot = med(cpu, v)
        print(f"{name:34s} {tot:9.1f} {tot / unit:6.2f} {med(search, v):10.1f}")
    for method, given in (("robust", False), ("paper", False), ("robust", True)):
        ex, two = med(cpu, (method, "exhaustive", given)), med(cpu, (method, "two_stage", given))
        tag = f"{method}" + (", impacts given" if given else "")
        print(f"{tag}: two-stage / exhaustive = {two / ex:.1f}x in total (target >= 10x, <= 40 ms)")
    print(
        f"two-stage scan visited a median {np.median(visited):.0f} candidates "
        "(one N-point inverse FFT each, from the N-point spectrum)"
    )
    worse = checks = 0
    for method in ("robust", "paper"):
        for i in range(len(passages)):
            j_exh = objective[(method, "exhaustive", False)][i]
            j_two = objective[(method, "two_stage", False)][i]
            checks += 1
            worse += int(j_exh > j_two * (1 + 1e-9) + 1e-15)
    print(
        f"exhaustive optimum worse than two-stage on the same criterion: {worse} of {checks} "
        "(must be 0)"
    )
    print(
        f"first default call in a fresh process (kernel + chirp-z constants for this length "
        f"step computed): {cold_ms:.1f} ms; the same call again: {warm_ms:.1f} ms"
    )


# Put before every child script (_child): hwm() is the peak RSS in MB since reset_peak() (Linux).
PEAK_RSS = r"""
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return float(line.split()[1]) / 1024
def reset_peak():
    try:
        open("/proc/self/clear_refs", "w").write("5")
    except OSError:
        pass
"""

MEM_CHILD = r"""
import sys, tracemalloc, time
import numpy as np
from app.processing.reconstruction import reconstruct_displacement
acc = np.load(sys.argv[1]); fs = float(sys.argv[2]); v = float(sys.argv[3])
reset_peak()
base = hwm()
tracemalloc.start()
t0 = time.perf_counter()
r = reconstruct_displacement(acc, fs, v)
dt = time.perf_counter() - t0
cur, peak = tracemalloc.get_traced_memory()
rss = hwm()
print(f"{peak/2**20:.1f} {rss:.1f} {base:.1f} {dt:.2f} {r.params['n_fft']}")
"""


ANALYSIS_CHILD = r"""
import sys
from pathlib import Path
from app.processing.passage_file import read_passage
from app.processing.pipeline import ProcessingParams, analyse_passage
reset_peak()
base = hwm()
rec = read_passage(Path(sys.argv[1]).read_bytes(), max_duration_s=ProcessingParams().max_duration_s)
r = analyse_passage(rec)
print(f"{hwm():.1f} {base:.1f} {r.status}")
"""

# A fresh process whose only child is the CLI: RUSAGE_CHILDREN's peak is then the CLI's.
CLI_CHILD = r"""
import resource, subprocess, sys
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)
print(f"{resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024:.1f}")
"""


PRIME_N = 2_399_993


def _child(code: str, *args: str) -> list[str]:
    """Run ``python -c PEAK_RSS+code args`` from the repository root; its stdout split in
    words."""
    return subprocess.run(
        [sys.executable, "-c", PEAK_RSS + code, *args],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[1],
    ).stdout.split()


def memory() -> None:
    v = 20.0
    p = syn.simulate_passage(
        "freight", v, noise=syn.NoiseParams(), seed=5, lead_in_s=30.0, lead_out_s=30.0, cars=25
    )
    n = int(120.0 * p.fs_hz)
    acc = np.pad(p.acc_g, (0, max(0, n - p.acc_g.size)))[:n]
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "acc.npy"
        np.save(f, acc)
        peak, rss, base, dt, nfft = _child(MEM_CHILD, str(f), str(p.fs_hz), str(v))
        # The whole analysis as a user runs it: the passage file, speed not given.
        npz = Path(d) / "passage.npz"
        np.savez(npz, acc_g=acc, fs_hz=p.fs_hz)
        a_rss, a_base, a_status = _child(ANALYSIS_CHILD, str(npz))
        cli = [sys.executable, "-m", "app.cli", "analyze", str(npz), "--json"]
        (cli_rss,) = _child(CLI_CHILD, *cli)
        # 2 399 993 samples (a prime): scipy's DCT of the indicators then runs Bluestein, as
        # it does for most record lengths (any with a large prime factor).
        np.savez(npz, acc_g=acc[:PRIME_N], fs_hz=p.fs_hz)
        b_rss, _, b_status = _child(ANALYSIS_CHILD, str(npz))
    print("\n== memory: 120 s recording at 20 kHz (default method, subprocess)")
    print(
        f"reconstruct_displacement: tracemalloc peak {peak} MB (numpy buffers), peak RSS "
        f"{rss} MB (of which {base} MB before the call: interpreter, numpy/scipy, the input), "
        f"N = {nfft}, {dt} s; target < 300 MB"
    )
    print(
        f"whole analysis (read_passage of the .npz + analyse_passage, speed estimated, "
        f"{a_status}): peak RSS {a_rss} MB (of which {a_base} MB before: interpreter, imports); "
        f"target < 300 MB"
    )
    print(f"crossmon analyze FILE.npz --json: peak RSS {cli_rss} MB; target < 300 MB")
    print(
        f"whole analysis of the first {PRIME_N} samples ({PRIME_N / p.fs_hz:.4f} s, a prime "
        f"length, {b_status}): peak RSS {b_rss} MB; target < 300 MB"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=40, help="passages per accuracy set")
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats per passage")
    ap.add_argument("--no-peers", action="store_true", help="skip the time-domain peers")
    ap.add_argument("--skip", default="", help="comma list of: accuracy,timing,memory")
    ap.add_argument("--fresh-seed", type=int, default=None, help="add a set with this seed")
    ap.add_argument(
        "--sensitivity", action="store_true", help="add the sets with the sine at 5 %% of RMS"
    )
    args = ap.parse_args()
    skip = set(args.skip.split(",")) - {""}
    if "accuracy" not in skip:
        accuracy(args.n, not args.no_peers, args.fresh_seed, args.sensitivity)
    if "timing" not in skip:
        timing(args.repeats)
    if "memory" not in skip:
        memory()


if __name__ == "__main__":
    main()
