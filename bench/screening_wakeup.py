"""How well screen() finds and cuts wake-up transients, on app.processing.synthetic passages.

    python bench/screening_wakeup.py [--n 40] [--seed 11]
    python bench/screening_wakeup.py --sets V,M,D [--seeds 11,5,77]   (the larger check, ~4 min)
    python bench/screening_wakeup.py --sets X [--seeds 11,5,77]       (mid-train, no burst, ~1 min)
    python bench/screening_wakeup.py --sets Xc,W [--seeds 11,5,77]    (the same noise-free; weak
                                                                       short bursts at rest)
    python bench/screening_wakeup.py --sets L [--seeds 11,5,77]       (long bursts at rest,
                                                                       0.7-1.0 s, ~20 s per seed)

Four situations per simulated passage (validation_specs: all trains, 20-60 m/s, all pads):

A. starts at rest + wake-up burst (the synthetic model's own, 0.15-0.6 s, 2-15 g):
   detection rate, cut end relative to the burst's end, axles cut (must be 0), false overlap
   flags;
B. starts at rest, no burst: false detections;
C. starts with the train on the sensor (random start inside the train, and 4 ms before an
   axle), no burst: false detections and real axles cut;
D. C plus a burst (a late wake-up): detection rate; the overlap flag against the truth "an axle
   lies inside the cut".

Figures (seed 11, n 40; before = the velocity-gated detector of 94afcb8, after = masked
between-impact energy, current main): A detected 30/40 -> 39/40 (cut/burst end median 0.71 ->
0.68: the synthetic burst's last ~40 % lies below the noise, see --sets), axles cut 0 -> 0, B 0/40
-> 0/40, C 1/200 -> 1/200 (axles cut 2 -> 1), D 52/80 -> 64/80 (overlap flag 31 right / 0 false /
6 missed -> 38 / 1 / 3); 120 s: 65 -> 25-65 ms (machine load).

The larger check (--sets) uses the synthetic model's own sensor noise end to end
(``sensor_noise()``: paper noise + wake-up burst + 50 g clip + 16 bit) and ``wakeup_end_s`` as
the truth: V = validation_specs (start at rest), M = mix_specs with missing_share=0.5 (half start
mid-train, the burst then often overlaps the first axles), D = the demo's "ballast" cases (7
seeds x days 10/60/100 x 4 speeds). Each passage is simulated a second time without the burst
(same random draws otherwise), so the burst itself is known: the "effective end" is where its
5 ms RMS falls below the at-rest floor (the synthetic burst ends smoothly at wakeup_end_s, its
last ~40 % below the noise), "junk" is burst left after the cut. The no-burst twins (and clean
V passages) count false cuts. Seeds 11, 5, 77 (before -> after):
  V: cut 77/107 -> 105/107 accepted; burst left > 10x floor 27 -> 0, velocity swing left
     > 0.05 m/s 33 -> 6; cut - effective end p10/50/90 -0.185/+0.015/+0.070 ->
     +0.010/+0.025/+0.055 s; axles cut 0 -> 0; false cuts 0/107 -> 0/107 (clean 0/120 -> 0/120)
  M: cut 80/108 -> 96/109; left > 10x floor 26 -> 11; axles cut 53 -> 43 (none after the
     burst's end), overlap flag right 106/108 -> 109/109; false cuts 0/113 -> 0/113
  D: cut 75/84 -> 84/84; left > 10x floor 9 -> 0; cut - effective end +0.010/+0.030/+0.049 s;
     false cuts 0/84 -> 0/84

Train on the sensor, energy test (before = e239ace^, after = current: a mid-train onset is also
a wake-up when >= 40 ms of unmasked blocks pass the onset test against a train level measured
after the horizon; a cut running into the train ends after an impact's block, not inside it).
Tuned on seeds 11+5, seed 77 held out:
  M 11+5: cut 63/73 -> 66/73; left > 10x floor 8 -> 5; velocity swing left 14 -> 11; too early
     18 -> 15; too late 0 -> 0 (axles cut 31 -> 36); overlap flag right 73/73 -> 73/73; false
     cuts 0/76 -> 0/76
  M 77:   cut 33/36 -> 33/36; left > 10x floor 3 -> 3; velocity swing left 4 -> 4; too early
     10 -> 9; too late 0 -> 0 (axles cut 12 -> 12); flag 36/36 -> 36/36; false cuts 0/37 -> 0/37
  V, D: no cut position or flag changed (seeds 11, 5, 77); single seed 11: D 64/80 -> 67/80
     (overlap flag 38 right / 1 false / 3 missed -> 42 / 1 / 2), A, B, C unchanged (C 1/200).
  X (mid-train starts without a burst, seeds 11, 5, 77): false cuts 12/602 -> 12/602, the same
     recordings. Of the 9 of seeds 11+5, 8 start on the tail of an impact that came just before
     the first sample (so not in the record): "at rest" until the next bogie, step 2 cuts the
     tail (50-85 ms); 1 (X31, 60 m/s) passes the velocity test (swing 0.37 m/s).

Impact tail at the first sample (before = 6a8f600, after = step 4 of the detector: an onset
that holds no more energy than this train's median impact tail from its level on and no more
of it above 1 kHz is not a wake-up). Tuned on seeds 11+5, seed 77 held out:
  X 11+5: false cuts 9/398 -> 1/398 (axles cut 6 -> 2; cuts without the overlap flag 8 -> 0,
     with an axle inside 4 -> 0; the one left is X31 at 60 m/s, flagged, rejected as too short)
  X 77:   false cuts 3/204 -> 0/204 (axles cut 2 -> 0; without the flag 3 -> 0, with an axle
     inside 2 -> 0)
  Xc (X noise-free) 11+5: false cuts 45 -> 21/398; 77: 24 -> 14/204; all three seeds: without
     the flag 41 -> 7, with an axle inside 8 -> 1 (seed 5 #31, soft pad: the axle's own basin
     stands out of a noise-free floor for 155 ms, no impact tail)
  W (weak short bursts at rest) 11+5 and 77: every cut count unchanged (1 g/0.1 s 23/80 and
     9/40, 1 g/0.2 s 31/80, 10/40, 2 g/0.1 s 53/80, 23/40, 2 g/0.2 s 66/80, 28/40), axles cut 0;
     with 2x the tails' high-band share allowed two of them (11+5) passed for tails
  V, M, D (seeds 11, 5, 77): no cut position or flag changed (burst, no-burst twin and clean
     passage of every recording compared); single seed 11: C 1/200 -> 0/200 (axles cut 1 -> 0),
     A, B, D unchanged.

Burst over the first axles, not flagged (2026-12-12, a clean-clone audit: 0.7 / 0.9 s bursts cut
at 0.47 / 0.545 s, unflagged, mean per-axle displacement error -2.7 -> -6.7 %). Set L = V with
long bursts (0.7 s, 0.9 s, 0.7 s x 5 g, 0.9 s x 5 g, 1.0 s, cycling). Every large check now also
prints "burst reaches the first axle (wakeup_end_s > first axle - 0.05 s), not flagged", "cut
> 50 ms before wakeup_end_s with burst left > 3x floor (25 ms RMS)", and the same two against the
effective end (5 ms RMS of the burst above the floor). Current main (ec929c1), accepted passages:
  seeds 11+5: L reach 68/72, all 68 unflagged; short with left > 3x floor 2 (unflagged 2);
     vs the effective end: reach 9 (unflagged 9), short 3.  V: reach 21 unflagged 21, short 0;
     effective end: 0, 0.  M: reach 43 unflagged 19, short 5 (5); effective 31 (7), short 9.
     D: reach 24 unflagged 24, short 0; effective 0, 0.
  seed 77 (held out): L reach 34/35 unflagged 34, short 0; effective 8 (8), short 4.
     V: reach 5 (5), short 0; effective 0, 1.  M: reach 21 (13), short 3 (3); effective 13 (5), 3.
So the unflagged overlap against wakeup_end_s is the rule for long bursts, but almost all of it
is burst left below the at-rest noise floor: the synthetic burst decays smoothly to zero at
wakeup_end_s and its last ~40 % has a 5 ms RMS under the floor (ad-hoc probe, not in this
script: validation_specs(40, 11) passages 0-11, NoiseParams(wakeup=True, wakeup_duration_s=0.7
and 0.9), burst (recording - no-burst twin) between the cut and the first axle at its loudest
5 ms block 0.46-1.13x the at-rest floor in 23 of 24, 2.8x once). An energy test against the
recording's own floor cannot see that part (it is not louder than the noise). A second ad-hoc
probe, the decaying offset (largest |mean| of 50 ms windows from the cut to 50 ms before the
first axle, over the same statistic in the rest after the last axle), did not separate burst
from twin either (V, L seed 11, passages 0-19: the twins read 1.4-10.7x as well, the approach
of the first wheel and a bias that differs between lead-in and trailing rest; no trailing rest
in 12 of 20).
What does see it (robust-12, screening._decay_reaches_wheel): the burst's own exponential decay
(log-linear fit of its 25 ms excess power over the loud blocks), extrapolated to the approach of
the first wheel after the cut; above 0.3x the floor the passage is flagged (flags only, no cut
moves). Threshold from validation seed 11 (probe), checked on 11+5, seed 77 held out; before ->
after, "reaches the first axle, not flagged" (flagged although it does not):
  11+5: L 68 -> 24 (0 -> 0), V 21 -> 16 (0 -> 0), M 19 -> 18 (0 -> 0), D 24 -> 8 (0 -> 0)
  77:   L 34 -> 10 (0 -> 0), V 5 -> 4 (0 -> 0), M 13 -> 10 (0 -> 0)
  (vs the effective end, L: 9 -> 0 (11+5), 8 -> 0 (77)). "Overlap flag == 'an axle was cut'" now
  counts these new flags as wrong (no axle is cut: the burst is over the axles, not the cut).
bench/check_screening_equal.py (old = main's screening.py), seeds 11,5 and 77: 45 and 20 of
1646 / 572 recordings differ, every one a flag added with the same cut (start_index equal); none
on a no-burst twin, a clean passage or set X. Against the truth (burst end > first axle -
0.05 s) all are right except at 2 kHz (F2000: 7 of 11 false, bursts ending 0.08-0.4 s before
the first axle, where the at-rest cut already ends late; the 2 kHz detector errs to the flag
side before too); F10000: 3 right; default mode (D, late wake-up): 9, all right.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Iterator

import numpy as np

from app.processing import synthetic as syn
from app.processing.screening import G_MPS2, screen


def burst(n: int, fs: float, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Same burst as synthetic.NoiseParams(wakeup=True), added to any slice."""
    clean = np.zeros(n)
    noisy = syn._corrupt(  # private, but it is the model's own burst
        clean,
        np.zeros(0),
        40.0,
        fs,
        syn.NoiseParams(noise_rms_ratio=0.0, wakeup=True),
        rng,
    )
    return noisy[0], float(noisy[1])


# Overlap figures (large_check): the burst reaches the first axle when wakeup_end_s is later than
# this long before it (its approach, screening._APPROACH_S); a cut is short when it ends more
# than _SHORT_S before wakeup_end_s while the burst left after it still has a 25 ms RMS above
# _LEFT_K x the at-rest floor.
_OVERLAP_MARGIN_S = 0.05
_SHORT_S = 0.05
_LEFT_K = 3.0
_LONG_BURSTS = ((0.7, None), (0.9, None), (0.7, 5.0), (0.9, 5.0), (1.0, None))


def _set_specs(kind: str, seed: int) -> list[dict]:
    if kind == "L":
        # long bursts at rest (the clean-clone audit's 0.7 / 0.9 / 1.0 s): the burst usually
        # reaches the first axles; duration and amplitude cycle over _LONG_BURSTS
        out = []
        for i, s in enumerate(syn.validation_specs(40, seed)):
            dur_s, amp_g = _LONG_BURSTS[i % len(_LONG_BURSTS)]
            noise = dataclasses.replace(
                syn.sensor_noise(), wakeup_duration_s=dur_s, wakeup_amplitude_g=amp_g
            )
            out.append(dict(s, noise=noise))
        return out
    if kind == "V":
        return [dict(s, noise=syn.sensor_noise()) for s in syn.validation_specs(40, seed)]
    if kind == "M":
        return syn.mix_specs(40, seed, noise=syn.sensor_noise(), missing_share=0.5)
    from app.commands import demo  # the demo's "ballast" crossing (bench only)

    c = next(x for x in demo.CROSSINGS if x.get("scenario") == "ballast")
    return [
        dict(
            train="freight",
            speed_mps=v,
            track=demo.track_for(c, day, 110),
            noise=syn.sensor_noise(),
            seed=k,
            cars=demo.FREIGHT_WAGONS,
        )
        for day in (10.0, 60.0, 100.0)
        for k in range(1, 8)
        for v in (21.4, 22.6, 23.3, 24.0)
    ]


def _floor(acc: np.ndarray, block: int) -> float:
    nb = acc.size // block
    x = acc[: nb * block] - np.median(acc)
    return float(np.percentile(np.sqrt(np.mean(x.reshape(nb, block) ** 2, axis=1)), 10))


def large_check(kind: str, seeds: list[int]) -> None:
    """Sensor-noise set ``kind`` (V, M or D): detection, cut vs truth, junk, false cuts."""
    n = acc_n = det = 0
    early = junk10 = vres05 = axc = late = flag_ok = fp = fp_axles = fp_n = clean_fp = 0
    reach = reach_unflagged = short = short_unflagged = far_flagged = 0
    reach_eff = reach_eff_unflagged = short_eff = 0
    d_wake: list[float] = []
    d_eff: list[float] = []
    for seed in seeds if kind != "D" else [0]:
        for spec in _set_specs(kind, seed):
            p = syn.simulate_passage(**spec)
            q = syn.simulate_passage(
                **{**spec, "noise": dataclasses.replace(spec["noise"], wakeup=False)}
            )
            fs, acc, ax = p.fs_hz, p.acc_g, p.axle_times_s
            block = round(0.005 * fs)
            rq = screen(q.acc_g, fs)  # the no-burst twin: a cut is a false cut
            fp_n += rq.accepted
            if rq.accepted and "wakeup_transient" in rq.flags:
                fp += 1
                fp_axles += int(np.sum(ax < rq.start_index / fs))
            if kind == "V":
                rc = screen(syn.simulate_passage(**{**spec, "noise": None}).acc_g, fs)
                clean_fp += "wakeup_transient" in rc.flags
            n += 1
            r = screen(acc, fs)
            if not r.accepted:
                continue
            acc_n += 1
            det += "wakeup_transient" in r.flags
            burst = acc - q.acc_g
            floor = _floor(q.acc_g, block)
            nb = burst.size // block
            be = np.sqrt(np.mean(burst[: nb * block].reshape(nb, block) ** 2, axis=1))
            loud = np.flatnonzero(be > floor)
            eff = (loud[-1] + 1) * block / fs if loud.size else 0.0
            cut = r.start_index / fs
            d_wake.append(cut - p.wakeup_end_s)
            d_eff.append(cut - eff)
            early += cut < eff - 0.005
            left = burst[r.start_index : int(p.wakeup_end_s * fs)]
            junk10 += bool(left.size) and float(np.max(np.abs(left))) > 10 * floor
            swing_mps = float(np.max(np.abs(np.cumsum(left)))) * G_MPS2 / fs if left.size else 0.0
            vres05 += swing_mps > 0.05
            cut_axles = int(np.sum(ax < cut))
            axc += cut_axles
            late += int(np.sum((ax < cut) & (ax > max(p.wakeup_end_s, eff))))
            flag_ok += (cut_axles > 0) == ("transient_overlaps_axles" in r.flags)
            flagged = "transient_overlaps_axles" in r.flags
            reaches = p.wakeup_end_s > ax[0] - _OVERLAP_MARGIN_S
            reach += reaches
            reach_unflagged += reaches and not flagged
            far_flagged += flagged and not reaches
            w = max(1, round(0.025 * fs))
            left_rms = (
                float(np.max(np.sqrt(np.convolve(left * left, np.ones(w) / w, mode="valid"))))
                if left.size >= w
                else 0.0
            )
            is_short = cut < p.wakeup_end_s - _SHORT_S and left_rms > _LEFT_K * floor
            short += is_short
            short_unflagged += is_short and not flagged
            # the same against the effective end (the burst's 5 ms RMS above the floor)
            reaches_eff = eff > ax[0] - _OVERLAP_MARGIN_S
            reach_eff += reaches_eff
            reach_eff_unflagged += reaches_eff and not flagged
            short_eff += cut < eff - _SHORT_S
    qw = np.percentile(d_wake, [10, 50, 90])
    qe = np.percentile(d_eff, [10, 50, 90])
    print(f"[{kind}] {n} passages with a burst, {acc_n} accepted: cut {det}/{acc_n}")
    print(
        f"   cut - wakeup_end_s p10/50/90 {qw[0]:+.3f} / {qw[1]:+.3f} / {qw[2]:+.3f} s; cut - "
        f"effective end {qe[0]:+.3f} / {qe[1]:+.3f} / {qe[2]:+.3f} s"
    )
    print(
        f"   too early (cut before the effective end, missed counted): {early}; burst left "
        f"> 10x floor: {junk10}; left velocity swing > 0.05 m/s: {vres05}"
    )
    print(
        f"   too late: axles cut after the burst's end {late} (axles cut {axc}); overlap flag "
        f"== 'an axle was cut': {flag_ok}/{acc_n}"
    )
    print(
        f"   burst reaches the first axle (wakeup_end_s > first axle - "
        f"{_OVERLAP_MARGIN_S:g} s): {reach}, not flagged {reach_unflagged} (flagged although "
        f"it does not: {far_flagged}); cut > "
        f"{1e3 * _SHORT_S:g} ms before wakeup_end_s with burst left > {_LEFT_K:g}x floor "
        f"(25 ms RMS): {short}, not flagged {short_unflagged}"
    )
    print(
        f"   against the effective end: burst reaches the first axle {reach_eff}, not flagged "
        f"{reach_eff_unflagged}; cut > {1e3 * _SHORT_S:g} ms before it {short_eff}"
    )
    print(
        f"   no-burst twins: false cuts {fp}/{fp_n} accepted (axles cut {fp_axles})"
        + (f"; clean: false cuts {clean_fp}/{n}" if kind == "V" else "")
    )


def mid_train_starts(
    seeds: list[int], noise_free: bool = False
) -> Iterator[tuple[str, np.ndarray, float, np.ndarray]]:
    """The X (Xc) recordings: (name, slice acc_g, fs_hz, axle times relative to the slice, s).

    validation_specs with ``sensor_noise()`` less the burst (``noise_free``: no noise at all),
    4 starts drawn uniformly over the train and 2 from 12 ms before to 4 ms after an axle
    passes the sensor; slices shorter than 1.2 s skipped.
    """
    for seed in seeds:
        for i, spec in enumerate(syn.validation_specs(40, seed)):
            noise = None if noise_free else dataclasses.replace(syn.sensor_noise(), wakeup=False)
            p = syn.simulate_passage(noise=noise, **spec)
            fs, acc, ax = p.fs_hz, p.acc_g, p.axle_times_s
            rng = np.random.default_rng([seed, i, 7])
            for k in range(6):
                if k < 4:
                    t0 = rng.uniform(ax[0] - 0.02, ax[-1] - 0.3)
                else:
                    t0 = ax[int(rng.integers(len(ax) - 1))] + rng.uniform(-0.012, 0.004)
                i0 = int(max(t0, 0.0) * fs)
                if acc.size - i0 < 1.2 * fs:
                    continue
                yield f"X{'c' if noise_free else ''}{seed}#{i}.{k}", acc[i0:], fs, ax - i0 / fs


def default_cases(n: int, seed: int) -> Iterator[tuple[str, np.ndarray, float, np.ndarray, float]]:
    """The single-seed mode's recordings, in its random-draw order.

    Yields (case "A"/"B"/"C"/"D", acc_g, fs_hz, axle times relative to the recording (s),
    true burst end (s; A only, else nan)) for every passage of ``validation_specs(n, seed)``
    with the paper noise: A with a burst, B without, then 5 starts inside the train (C), the
    first 2 of them again with a burst (D).
    """
    for i, spec in enumerate(syn.validation_specs(n, seed)):
        rng = np.random.default_rng(10_000 + i)
        p = syn.simulate_passage(noise=syn.NoiseParams(), **spec)
        fs, acc, ax = p.fs_hz, p.acc_g, p.axle_times_s
        b, end_true = burst(acc.size, fs, rng)
        yield "A", acc + b, fs, ax, end_true
        yield "B", acc, fs, ax, float("nan")
        starts = [rng.uniform(ax[0] - 0.05, max(ax[0], ax[-1] - 1.5)) for _ in range(3)]
        starts += [ax[int(rng.integers(len(ax) - 2))] - 0.004 for _ in range(2)]
        for k, t0 in enumerate(starts):
            i0 = int(max(t0, 0.0) * fs)
            sl, rel = acc[i0:], ax - i0 / fs
            yield "C", sl, fs, rel, float("nan")
            if k < 2:
                b, _ = burst(sl.size, fs, rng)
                yield "D", sl + b, fs, rel, float("nan")


def mid_train_check(seeds: list[int], noise_free: bool = False) -> None:
    """X: no burst, the recording starts anywhere inside the train (sensor noise): false cuts.

    validation_specs with ``sensor_noise()`` less the burst (``noise_free``: no noise at all,
    set Xc), 4 starts drawn uniformly over the train and 2 from 12 ms before to 4 ms after an
    axle passes the sensor (the impact on the crossing comes up to ~15 ms before or after that,
    so these often start on an impact's tail), slices shorter than 1.2 s skipped.
    """
    n = fp = fp_axles = fp_rest = fp_silent = 0
    for _name, sl, fs, rel in mid_train_starts(seeds, noise_free):
        r = screen(sl, fs)
        n += 1
        if "wakeup_transient" in r.flags:
            fp += 1
            cut_axles = int(np.sum((rel >= 0) & (rel < r.start_index / fs)))
            fp_axles += cut_axles
            unflagged = "transient_overlaps_axles" not in r.flags
            fp_rest += unflagged
            fp_silent += unflagged and cut_axles > 0
    print(
        f"[X{'c' if noise_free else ''}] {n} mid-train starts without a burst: false cuts "
        f"{fp} (axles cut {fp_axles}; {fp_rest} without the overlap flag, {fp_silent} of them "
        f"with an axle inside)"
    )


def weak_burst_check(seeds: list[int]) -> None:
    """W: starts at rest with a weak short burst (1 or 2 g, 0.1 or 0.2 s; sensor noise): cuts.

    The bursts closest to an impact's tail in energy; none of them may cut an axle.
    """
    for amp_g in (1.0, 2.0):
        for dur_s in (0.1, 0.2):
            noise = dataclasses.replace(
                syn.sensor_noise(), wakeup_amplitude_g=amp_g, wakeup_duration_s=dur_s
            )
            n = cut = axles = 0
            for seed in seeds:
                for spec in syn.validation_specs(40, seed):
                    p = syn.simulate_passage(noise=noise, **spec)
                    r = screen(p.acc_g, p.fs_hz)
                    n += 1
                    cut += "wakeup_transient" in r.flags
                    axles += int(np.sum(p.axle_times_s < r.start_index / p.fs_hz))
            print(f"[W] burst {amp_g:g} g, {dur_s:g} s: cut {cut}/{n} (axles cut {axles})")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--sets", default="", help="V,M,D,L,X,Xc,W: the larger checks instead")
    ap.add_argument("--seeds", default="11,5,77")
    args = ap.parse_args()
    if args.sets:
        seeds = [int(x) for x in args.seeds.split(",")]
        for kind in args.sets.split(","):
            if kind in ("X", "Xc"):
                mid_train_check(seeds, noise_free=kind == "Xc")
            elif kind == "W":
                weak_burst_check(seeds)
            else:
                large_check(kind, seeds)
        return
    a_n = a_det = a_axles_cut = a_flag = 0
    ratios: list[float] = []
    b_n = b_fp = 0
    c_n = c_fp = c_axles = 0
    d_n = d_det = 0
    d_tp = d_fp = d_fn = 0
    for case, acc, fs, rel, end_true in default_cases(args.n, args.seed):
        r = screen(acc, fs)
        cut = "wakeup_transient" in r.flags
        if case == "A":
            a_n += 1
            if cut:
                a_det += 1
                ratios.append(r.transient_end_s / end_true)
                a_axles_cut += int(np.sum(rel < r.transient_end_s))
                a_flag += "transient_overlaps_axles" in r.flags
        elif case == "B":
            b_n += 1
            b_fp += bool(r.flags)
        elif case == "C":
            c_n += 1
            if cut:
                c_fp += 1
                c_axles += int(np.sum((rel >= 0) & (rel < r.transient_end_s)))
        else:
            d_n += 1
            if cut:
                d_det += 1
                truth = bool(np.any((rel >= 0) & (rel < r.transient_end_s)))
                flag = "transient_overlaps_axles" in r.flags
                d_tp += truth and flag
                d_fp += flag and not truth
                d_fn += truth and not flag
    q = np.percentile(ratios, [10, 50, 90]) if ratios else [np.nan] * 3
    print(
        f"A at rest + burst:   detected {a_det}/{a_n}; cut end / burst end p10 {q[0]:.2f} "
        f"median {q[1]:.2f} p90 {q[2]:.2f}; axles cut {a_axles_cut}; overlap flags {a_flag}"
    )
    print(f"B at rest, no burst: false detections {b_fp}/{b_n}")
    print(f"C train on sensor:   false detections {c_fp}/{c_n}; real axles cut {c_axles}")
    print(
        f"D late wake-up:      detected {d_det}/{d_n}; overlap flag vs truth: "
        f"{d_tp} right, {d_fp} false, {d_fn} missed"
    )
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
