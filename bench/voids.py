"""Voided sleepers with a gap: axles and displacement error, ``python bench/voids.py [N] [SEED]``.

Over a voided sleeper with a gap the sleeper closes and reopens it as each axle approaches and
leaves; the acceleration bursts of those contacts must not be taken as wheels. Prints, for ``N``
voided passages (1-3 voided sleepers, gap 0-2 mm, ballast 10-30 MN/m/m, all train types,
20-60 m/s, soft/nominal/stiff pads, facing/trailing; paper noise and the sensor noise in turn)
plus the demo "ballast" scenario (freight at 22.6 m/s, day 60 and day 100), ``analyse_passage``
with the speed given: axles found / true, relative error of the passage maximum and of the mean
per-axle maximum, and the flags. Truth is taken over the analysed part (after the transient cut).
Both noise models and all figures are printed per case, then a summary.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import sys

import numpy as np

from app.processing import synthetic as syn
from app.processing.passage_file import Recording
from app.processing.pipeline import analyse_passage


def cases(n: int, seed: int) -> list[tuple[str, dict, syn.NoiseParams, str]]:
    rng = np.random.default_rng(seed)
    noises = [("paper", syn.paper_noise()), ("sensor", syn.sensor_noise())]
    out = []
    for k in range(n):
        track = syn.TrackParams(
            ballast_stiffness_mn_m2=float(rng.uniform(10.0, 30.0)),
            pad=str(rng.choice(["soft", "nominal", "stiff"])),  # type: ignore[arg-type]
            direction=str(rng.choice(["facing", "trailing"])),  # type: ignore[arg-type]
            voided_sleepers=int(rng.integers(1, 4)),
            void_gap_mm=float(rng.choice([0.0, rng.uniform(0.2, 2.0)])),
            crossing_seed=int(rng.integers(0, 1000)),
        )
        spec = {
            "train": str(rng.choice(sorted(syn.TRAINS))),
            "speed_mps": float(rng.uniform(20.0, 60.0)),
            "track": track,
            "seed": int(rng.integers(0, 2**31 - 1)),
        }
        name, noise = noises[k % 2]
        label = (
            f"{spec['train']:8s} {spec['speed_mps']:4.1f} m/s {track.pad:7s} "
            f"kb {track.ballast_stiffness_mn_m2:4.1f} {track.voided_sleepers}v "
            f"gap {track.void_gap_mm:3.1f}"
        )
        out.append((label, spec, noise, name))
    # the demo ballast scenario (app/commands/demo.py): slow freight over 3 voided sleepers
    for gap in (0.6, 1.32):
        track = syn.TrackParams(
            ballast_stiffness_mn_m2=10.1, pad="soft", voided_sleepers=3, void_gap_mm=gap,
            crossing_seed=2,
        )  # fmt: skip
        spec = {"train": "freight", "speed_mps": 22.6, "track": track, "seed": 106, "cars": 6}
        for name, noise in noises:
            out.append((f"demo ballast freight 22.6 m/s gap {gap}", spec, noise, name))
    return out


def main(n: int, seed: int) -> None:
    rows = []
    for label, spec, noise, nname in cases(n, seed):
        p = syn.simulate_passage(noise=noise, **spec)
        r = analyse_passage(Recording(acc_g=p.acc_g, fs_hz=p.fs_hz, format="npy"),
                            speed_mps=p.speed_mps)  # fmt: skip
        if r.status != "ok":
            print(f"{label} {nname:6s} rejected: {r.reject_reason}")
            continue
        start = p.n_samples - r.displacement_mm.size
        t0 = start / p.fs_hz
        sel = p.axle_times_s >= t0
        true_max = float(p.disp_mm[start:].max())
        true_mean = float(np.mean(p.true_axle_max_disp_mm[sel]))
        e_max = 100.0 * (r.max_disp_mm - true_max) / true_max
        e_mean = 100.0 * ((r.mean_axle_max_disp_mm or 0.0) - true_mean) / true_mean
        n_true = int(sel.sum())
        rows.append((len(r.axles) == n_true, e_max, e_mean))
        print(
            f"{label} {nname:6s} axles {len(r.axles):3d}/{n_true:3d} true max {true_max:5.2f} "
            f"got {r.max_disp_mm:5.2f} ({e_max:+6.1f} %) mean/axle {e_mean:+6.1f} % "
            f"flags {','.join(f for f in r.flags if not f.startswith('speed'))}",
            flush=True,
        )
    ok = np.array([x[0] for x in rows])
    em = np.abs([x[1] for x in rows])
    ea = np.abs([x[2] for x in rows])
    print(
        f"\n{len(rows)} passages: axle count exact {ok.sum()}/{ok.size}; |max error| median "
        f"{np.median(em):.1f} % p90 {np.percentile(em, 90):.1f} % worst {em.max():.1f} %; "
        f"|mean per-axle error| median {np.median(ea):.1f} % p90 {np.percentile(ea, 90):.1f} % "
        f"worst {ea.max():.1f} %"
    )


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3]]
    main(*(args + [16, 1][len(args) :]))
