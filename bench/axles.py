"""Axle count and pipeline timing on a wide synthetic set: ``python bench/axles.py [N] [SEED]``.

Prints, for passages drawn by ``synthetic.validation_specs`` (all train types, 20-60 m/s,
soft/nominal/stiff pads, ballast 10-45 MN/m/m, voids, facing/trailing) with a share of missing
first bogies, under two noise models (the paper's section 4.3 noise; the paper noise plus a
field sensor: wake-up transient, 50 g range, 16-bit), how often ``analyse_passage`` finds
exactly the recorded number of axles, with the speed given and with the speed estimated. The
reference count is the number of true axles after the analysed start (the transient cut).
Passages rejected by screening are counted apart (they have no axles by design). Then the
median time of ``analyse_passage`` for a 5 s / 20 kHz passage, single-threaded.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import sys
import time
from collections import defaultdict

import numpy as np

from app.processing import synthetic as syn
from app.processing.passage_file import Recording
from app.processing.pipeline import analyse_passage


def run(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed + 1000)
    noises = {"paper": syn.paper_noise(), "sensor": syn.sensor_noise()}
    tally: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0, 0])  # exact, n, rej
    per_class: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    misses: list[str] = []
    reasons: dict[str, int] = defaultdict(int)
    for k, spec in enumerate(syn.validation_specs(n, seed)):
        missing = int(rng.integers(1, 3)) if rng.random() < 0.25 else 0
        noise_name = "paper" if k % 2 == 0 else "sensor"
        p = syn.simulate_passage(noise=noises[noise_name], first_bogies_missing=missing, **spec)
        rec = Recording(acc_g=p.acc_g, fs_hz=p.fs_hz, format="npy")
        for mode in ("given", "estimated"):
            r = analyse_passage(rec, speed_mps=p.speed_mps if mode == "given" else None)
            cell = tally[(noise_name, mode)]
            if r.status != "ok":
                cell[2] += 1
                if mode == "given":
                    reasons[(r.reject_reason or "?").split(":")[0]] += 1
                continue
            t0 = r.duration_s - r.displacement_mm.size / r.fs_hz
            n_true = int(np.sum(p.axle_times_s >= t0))
            exact = len(r.axles) == n_true
            cell[0] += exact
            cell[1] += 1
            if mode == "given":
                tr = spec["track"]
                cls = f"{spec['train']}/{tr.pad}/{'void' if tr.voided_sleepers else 'novoid'}"
                per_class[(cls, noise_name)][0] += exact
                per_class[(cls, noise_name)][1] += 1
            if not exact:
                tr = spec["track"]
                misses.append(
                    f"  {mode:9s} {noise_name:6s} {spec['train']:8s} {p.speed_mps:5.1f} m/s "
                    f"{tr.pad:7s} {tr.direction:8s} voids={tr.voided_sleepers} "
                    f"missing={missing} true={n_true} found={len(r.axles)} "
                    f"v_used={r.speed_mps:.1f} flags={','.join(r.flags)}"
                )
    print(f"Axle count exact (N={n} passages, seed {seed}; each under one noise model):")
    total_exact = total_n = 0
    for (noise_name, mode), (ex, cnt, rej) in sorted(tally.items()):
        rate = ex / cnt if cnt else float("nan")
        print(
            f"  speed {mode:9s} noise {noise_name:6s}: {ex}/{cnt} exact = {100 * rate:.1f} %"
            f"   ({rej} rejected by screening/processing)"
        )
        if mode == "given":
            total_exact += ex
            total_n += cnt
    if total_n:
        print(
            f"  speed given, all noise: {total_exact}/{total_n} = "
            f"{100 * total_exact / total_n:.1f} %"
        )
    print("Rejections (speed given), by reason:", dict(reasons))
    print("Per class (speed given): exact/n")
    for (cls, noise_name), (ex, cnt) in sorted(per_class.items()):
        print(f"  {cls:32s} {noise_name:6s} {ex}/{cnt}")
    if misses:
        print("Misses:")
        print("\n".join(misses))


def y25(n: int = 12, seed: int = 7) -> None:
    """Freight with Y25 bogies (1.8 m wheelbase; not in ``TRAINS``), paper noise."""
    rng = np.random.default_rng(seed)
    counts = {"given": [0, 0], "estimated": [0, 0]}
    for i in range(n):
        track = syn.TrackParams(
            ballast_stiffness_mn_m2=float(rng.uniform(10, 45)),
            pad=str(rng.choice(["soft", "nominal", "stiff"])),  # type: ignore[arg-type]
            direction=str(rng.choice(["facing", "trailing"])),  # type: ignore[arg-type]
        )
        p = syn.simulate_passage(
            "freight_y25", float(rng.uniform(20, 60)), cars=6, track=track,
            noise=syn.paper_noise(), seed=seed * 100 + i,
        )  # fmt: skip
        rec = Recording(acc_g=p.acc_g, fs_hz=p.fs_hz, format="npy")
        for mode in counts:
            r = analyse_passage(rec, speed_mps=p.speed_mps if mode == "given" else None)
            if r.status != "ok":
                continue
            counts[mode][1] += 1
            counts[mode][0] += len(r.axles) == p.n_axles
    for mode, (ex, cnt) in counts.items():
        print(f"Y25 freight (1.8 m bogies), speed {mode}: {ex}/{cnt} exact")


def timing(repeats: int = 7) -> None:
    p = syn.simulate_passage(
        "X2", 44.0, noise=syn.paper_noise(), seed=5, lead_in_s=0.6, lead_out_s=0.6
    )
    n5 = int(5.0 * p.fs_hz)
    acc = np.concatenate([p.acc_g, np.zeros(max(0, n5 - p.acc_g.size))])[:n5]
    rec = Recording(acc_g=acc, fs_hz=p.fs_hz, format="npy")
    for mode, v in (("given", 44.0), ("estimated", None)):
        analyse_passage(rec, speed_mps=v)
        wall, cpu = [], []
        for _ in range(repeats):
            t, c = time.perf_counter(), time.process_time()
            analyse_passage(rec, speed_mps=v)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        # CPU time of this (single-threaded) process is the figure that survives a loaded
        # machine; wall time is printed too.
        print(
            f"analyse_passage 5 s / 20 kHz, speed {mode}: "
            f"median CPU {1000 * np.median(cpu):.1f} ms,"
            f" wall {1000 * np.median(wall):.1f} ms (min wall {1000 * np.min(wall):.1f}, "
            f"{repeats} runs, load average {os.getloadavg()[0]:.1f})"
        )


if __name__ == "__main__":
    n_arg = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    seed_arg = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    run(n_arg, seed_arg)
    y25()
    timing()
