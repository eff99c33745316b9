"""How well screen() finds and cuts wake-up transients, on app.processing.synthetic passages.

    python bench/screening_wakeup.py [--n 40] [--seed 11]

Four situations per simulated passage (validation_specs: all trains, 20-60 m/s, all pads):

A. starts at rest + wake-up burst (the synthetic model's own, 0.15-0.6 s, 2-15 g):
   detection rate, cut end relative to the burst's end, axles cut (must be 0), false overlap
   flags;
B. starts at rest, no burst: false detections;
C. starts with the train on the sensor (random start inside the train, and 4 ms before an
   axle), no burst: false detections and real axles cut;
D. C plus a burst (a late wake-up): detection rate; the overlap flag against the truth "an axle
   lies inside the cut".

Figures (seed 11, n 40; before = the velocity-gated detector, after = masked between-impact
energy, commit eded3cb): A detected 30/40 -> 39/40 (cut/burst end median 0.71 -> 0.82, axles cut
0 -> 0), B 0/40 -> 0/40, C 1/200 -> 1/200 (axles cut 2 -> 1), D 52/80 -> 61/80 (overlap flag
31 right / 0 false / 6 missed -> 35 / 1 / 3); 120 s: 65 -> 25 ms (varies with machine load).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from app.processing import synthetic as syn
from app.processing.screening import screen


def burst(n: int, fs: float, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Same burst as synthetic.NoiseParams(wakeup=True), added to any slice."""
    clean = np.zeros(n)
    noisy = syn._corrupt(  # private, but it is the model's own burst
        clean, np.zeros(0), 40.0, fs,
        syn.NoiseParams(noise_rms_ratio=0.0, wakeup=True), rng,
    )
    return noisy[0], float(noisy[1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    a_n = a_det = a_axles_cut = a_flag = 0
    ratios: list[float] = []
    b_n = b_fp = 0
    c_n = c_fp = c_axles = 0
    d_n = d_det = 0
    d_tp = d_fp = d_fn = 0
    for i, spec in enumerate(syn.validation_specs(args.n, args.seed)):
        rng = np.random.default_rng(10_000 + i)
        p = syn.simulate_passage(noise=syn.NoiseParams(), **spec)
        fs, acc, ax = p.fs_hz, p.acc_g, p.axle_times_s
        # A
        b, end_true = burst(acc.size, fs, rng)
        r = screen(acc + b, fs)
        a_n += 1
        if "wakeup_transient" in r.flags:
            a_det += 1
            ratios.append(r.transient_end_s / end_true)
            a_axles_cut += int(np.sum(ax < r.transient_end_s))
            a_flag += "transient_overlaps_axles" in r.flags
        # B
        b_n += 1
        b_fp += bool(screen(acc, fs).flags)
        # C and D
        starts = [rng.uniform(ax[0] - 0.05, max(ax[0], ax[-1] - 1.5)) for _ in range(3)]
        starts += [ax[int(rng.integers(len(ax) - 2))] - 0.004 for _ in range(2)]
        for k, t0 in enumerate(starts):
            i0 = int(max(t0, 0.0) * fs)
            sl = acc[i0:]
            rel = ax - i0 / fs
            r = screen(sl, fs)
            c_n += 1
            if "wakeup_transient" in r.flags:
                c_fp += 1
                c_axles += int(np.sum((rel >= 0) & (rel < r.transient_end_s)))
            if k < 2:
                b, _ = burst(sl.size, fs, rng)
                r = screen(sl + b, fs)
                d_n += 1
                if "wakeup_transient" in r.flags:
                    d_det += 1
                    truth = bool(np.any((rel >= 0) & (rel < r.transient_end_s)))
                    flag = "transient_overlaps_axles" in r.flags
                    d_tp += truth and flag
                    d_fp += flag and not truth
                    d_fn += truth and not flag
    q = np.percentile(ratios, [10, 50, 90]) if ratios else [np.nan] * 3
    print(f"A at rest + burst:   detected {a_det}/{a_n}; cut end / burst end p10 {q[0]:.2f} "
          f"median {q[1]:.2f} p90 {q[2]:.2f}; axles cut {a_axles_cut}; overlap flags {a_flag}")
    print(f"B at rest, no burst: false detections {b_fp}/{b_n}")
    print(f"C train on sensor:   false detections {c_fp}/{c_n}; real axles cut {c_axles}")
    print(f"D late wake-up:      detected {d_det}/{d_n}; overlap flag vs truth: "
          f"{d_tp} right, {d_fp} false, {d_fn} missed")
    # speed on the longest accepted recording: 120 s at 20 kHz (passages end to end)
    p = syn.simulate_passage("X2", 40.0, noise=syn.sensor_noise(), seed=1)
    long = np.tile(p.acc_g, int(np.ceil(120 * p.fs_hz / p.acc_g.size)))[: int(120 * p.fs_hz)]
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        screen(long, p.fs_hz)
        times.append(time.perf_counter() - t0)
    print(f"screen() on 120 s x 20 kHz: median {1e3 * float(np.median(times)):.0f} ms")


if __name__ == "__main__":
    main()
