"""Equality check for speed-only changes of the reconstruction. Prints figures.

    python bench/check_equal.py --save /tmp/ref.npz      # with the code before the change
    python bench/check_equal.py --compare /tmp/ref.npz   # with the changed code

Cases (one result each: cut-off, objective, displacement): the timing benchmark's 8 passages
(5 s, seed 99, paper noise) for the default (plain and with the impacts given), the two-stage
scan, the paper method (exhaustive and two-stage) and ``fft_path="padded"``; the validation
set ``iter_validation_set(40, 11)`` (paper noise) full length and cut to 5 s; 12 clean
passages (seed 11) full length and cut to 5 s. Prints the number of identical cut-offs and the
largest |difference| of the displacement, mm (speed-only changes: all cut-offs identical and
<= 1e-9 mm).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from reconstruction import five_second

from app.processing import synthetic as syn
from app.processing.impacts import find_wheel_impacts
from app.processing.reconstruction import reconstruct_displacement


def cases() -> dict[str, tuple[np.ndarray, float, float, dict]]:
    """name -> (acc_g, fs_hz, speed_mps, keyword arguments)."""
    out: dict[str, tuple[np.ndarray, float, float, dict]] = {}
    specs = syn.validation_specs(8, seed=99)
    for i, s in enumerate(specs):
        p = syn.simulate_passage(noise=syn.NoiseParams(), **s)
        a = five_second(p)
        imp = find_wheel_impacts(a, p.fs_hz)
        for tag, kw in (
            ("default", {}),
            ("impacts_given", {"axle_times_s": imp}),
            ("padded", {"fft_path": "padded"}),
            ("two_stage", {"cutoff_search": "two_stage"}),
            ("paper", {"method": "paper"}),
            ("paper_two_stage", {"method": "paper", "cutoff_search": "two_stage"}),
        ):
            out[f"bench{i}/{tag}"] = (a, p.fs_hz, p.speed_mps, kw)
    for set_tag, n, noise in (("noisy", 40, True), ("clean", 12, False)):
        for i, p in enumerate(syn.iter_validation_set(n, seed=11, noise=noise)):
            out[f"{set_tag}{i}/full"] = (p.acc_g, p.fs_hz, p.speed_mps, {})
            out[f"{set_tag}{i}/5s"] = (five_second(p), p.fs_hz, p.speed_mps, {})
    return out


def run() -> dict[str, np.ndarray]:
    res: dict[str, np.ndarray] = {}
    for name, (a, fs, v, kw) in cases().items():
        r = reconstruct_displacement(a, fs, v, **kw)
        res[f"{name}|cut"] = np.array([r.cutoff_hz, r.objective])
        res[f"{name}|disp"] = r.disp_mm
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--compare", type=Path)
    args = ap.parse_args()
    res = run()
    if args.save:
        np.savez_compressed(args.save, **res)
        print(f"saved {len(res) // 2} cases to {args.save}")
        return
    ref = np.load(args.compare)
    names = sorted({k.split("|")[0] for k in res})
    same_cut = 0
    worst, worst_name, worst_obj = 0.0, "", 0.0
    groups: dict[str, float] = {}
    for nm in names:
        c, c0 = res[f"{nm}|cut"], ref[f"{nm}|cut"]
        same_cut += int(c[0] == c0[0])
        if c[0] != c0[0]:
            print(f"CUT-OFF DIFFERS: {nm}: {c0[0]} -> {c[0]} Hz")
        d = float(np.max(np.abs(res[f"{nm}|disp"] - ref[f"{nm}|disp"])))
        obj = abs(c[1] - c0[1]) / max(abs(c0[1]), 1e-300)
        worst_obj = max(worst_obj, obj)
        grp = nm.split("/")[1] if nm.startswith("bench") else f"{nm[:5]}/{nm.split('/')[1]}"
        groups[grp] = max(groups.get(grp, 0.0), d)
        if d > worst:
            worst, worst_name = d, nm
    print(f"cut-offs identical: {same_cut} of {len(names)}")
    print(f"largest |disp difference|: {worst:.3g} mm ({worst_name})")
    print(f"largest relative objective difference: {worst_obj:.3g}")
    for grp, d in sorted(groups.items()):
        print(f"  {grp:22s} max |diff| {d:.3g} mm")
    ok = same_cut == len(names) and worst <= 1e-9
    print("EQUAL to 1e-9 mm" if ok else "NOT EQUAL")


if __name__ == "__main__":
    main()
