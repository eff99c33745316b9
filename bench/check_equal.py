"""Equality check for speed-only changes of the reconstruction. Prints figures.

    python bench/check_equal.py --save /tmp/ref.npz      # with the code before the change
    python bench/check_equal.py --compare /tmp/ref.npz   # with the changed code

Cases (one result each: cut-off, objective, displacement): the timing benchmark's 8 passages
(5 s, seed 99, paper noise) for the default (plain and with the impacts given), the two-stage
scan, the paper method (exhaustive and two-stage) and ``fft_path="padded"``; the validation
set ``iter_validation_set(40, 11)`` (paper noise) full length and cut to 5 s; 12 clean
passages (seed 11) full length and cut to 5 s; and, on the first 3 timing passages and 3
passages with the sensor's wake-up burst (``sensor_noise()``, seed 5), every option branch of
the function: fixed cut-off (both FFT paths, with two-stage), forced convolution path, no
restoration, no pinned baseline, no GLS, basin priors, own basin band, no Wiener-type step, no
impacts (envelope mask), lead-in not zeroed. Plus the error messages of invalid calls. Prints
the number of identical cut-offs and the largest |difference| of the displacement, mm
(speed-only changes: all cut-offs identical and <= 1e-9 mm), and, for refactors, whether the
objective, the at-rest mask and ``params`` (every key but the timing ``search_s``; values and
their types) are identical ("BIT-IDENTICAL").
"""

from __future__ import annotations

import argparse
import json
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
    options: tuple[tuple[str, dict], ...] = (
        ("fixed", {"cutoff_hz": 1.0}),
        ("fixed_padded", {"cutoff_hz": 1.0, "fft_path": "padded"}),
        ("fixed_two_stage", {"cutoff_hz": 0.5, "cutoff_search": "two_stage"}),
        (
            "fixed_two_stage_conv",
            {"cutoff_hz": 0.5, "cutoff_search": "two_stage", "fft_path": "convolution"},
        ),
        ("fixed_paper", {"cutoff_hz": 1.0, "method": "paper"}),
        ("conv", {"fft_path": "convolution"}),
        ("no_restore", {"basin_restore": False}),
        ("no_restore_two_stage", {"basin_restore": False, "cutoff_search": "two_stage"}),
        ("no_pin", {"pin_baseline": False}),
        ("no_gls", {"basin_gls": False}),
        ("priors", {"basin_beta_prior": (1.0, 0.1), "basin_delta_prior": (0.0, 0.2)}),
        ("band", {"basin_band_hz": (4.0, 12.0)}),
        ("no_shrink", {"shrink_fmax_hz": 0.0}),
        ("no_impacts", {"axle_times_s": np.array([])}),
        ("no_lead_in_zeroing", {"zero_loud_lead_in": False}),
    )
    bench = [syn.simulate_passage(noise=syn.NoiseParams(), **s) for s in specs[:3]]
    wake = [
        syn.simulate_passage(noise=syn.sensor_noise(), **s) for s in syn.validation_specs(3, seed=5)
    ]
    passages = [(five_second(p), p) for p in bench] + [(p.acc_g, p) for p in wake]
    for i, (a, p) in enumerate(passages):
        for opt, kw in options:
            out[f"opt{i}/{opt}"] = (a, p.fs_hz, p.speed_mps, kw)
    return out


def invalid_calls() -> dict[str, tuple[np.ndarray, float, float, dict]]:
    """name -> a call that must raise (acc_g, fs_hz, speed_mps, keyword arguments)."""
    p = syn.simulate_passage(noise=syn.NoiseParams(), **syn.validation_specs(1, seed=99)[0])
    a = five_second(p)
    return {
        "short": (a[:7], p.fs_hz, p.speed_mps, {}),
        "two_d": (a.reshape(2, -1), p.fs_hz, p.speed_mps, {}),
        "fs": (a, 0.0, p.speed_mps, {}),
        "speed": (a, p.fs_hz, -1.0, {}),
        "fft_path": (a, p.fs_hz, p.speed_mps, {"fft_path": "fast"}),
        "two_stage_conv": (
            a,
            p.fs_hz,
            p.speed_mps,
            {"fft_path": "convolution", "cutoff_search": "two_stage"},
        ),
        "long_conv": (
            np.concatenate([a, a, a]),
            p.fs_hz,
            p.speed_mps,
            {"fft_path": "convolution", "max_resolution_hz": 1.0},
        ),
        "method": (a, p.fs_hz, p.speed_mps, {"method": "exact"}),
        "search": (a, p.fs_hz, p.speed_mps, {"cutoff_search": "grid"}),
        "cut_above_fmax": (a, p.fs_hz, p.speed_mps, {"cutoff_hz": 9.0}),
        "cut_above_fmax_padded": (
            a,
            p.fs_hz,
            p.speed_mps,
            {"cutoff_hz": 9.0, "fft_path": "padded"},
        ),
    }


def _tagged(v: object) -> object:
    """A JSON-able copy of a params value with every leaf's type name (exact float repr)."""
    if isinstance(v, (list, tuple)):
        return [type(v).__name__, [_tagged(x) for x in v]]
    if isinstance(v, dict):
        return ["dict", {k: _tagged(x) for k, x in v.items()}]
    if isinstance(v, np.ndarray):
        return ["ndarray", str(v.dtype), v.tolist()]
    if isinstance(v, np.generic):
        return [type(v).__name__, v.item()]
    return [type(v).__name__, v]


def params_json(params: dict) -> str:
    """``params`` without the timing ``search_s``, as a canonical JSON string."""
    return json.dumps([[k, _tagged(v)] for k, v in params.items() if k != "search_s"])


def run() -> dict[str, np.ndarray]:
    res: dict[str, np.ndarray] = {}
    for name, (a, fs, v, kw) in cases().items():
        r = reconstruct_displacement(a, fs, v, **kw)
        res[f"{name}|cut"] = np.array([r.cutoff_hz, r.objective])
        res[f"{name}|disp"] = r.disp_mm
        res[f"{name}|rest"] = r.at_rest
        res[f"{name}|params"] = np.array(params_json(r.params) + "|" + r.method)
    for name, (a, fs, v, kw) in invalid_calls().items():
        try:
            reconstruct_displacement(a, fs, v, **kw)
            msg = "no error"
        except Exception as exc:  # the message and its type are what is compared
            msg = f"{type(exc).__name__}: {exc}"
        res[f"invalid/{name}|error"] = np.array(msg)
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
        n_err = sum(k.endswith("|error") for k in res)
        print(
            f"saved {len({k.split('|')[0] for k in res}) - n_err} cases and {n_err} "
            f"invalid calls to {args.save}"
        )
        return
    ref = np.load(args.compare)
    names = sorted({k.split("|")[0] for k in res if not k.endswith("|error")})
    errors = sorted(k for k in res if k.endswith("|error"))
    same_obj = same_rest = same_params = same_disp = 0
    for nm in names:
        same_obj += int(res[f"{nm}|cut"][1] == ref[f"{nm}|cut"][1])
        same_disp += int(np.array_equal(res[f"{nm}|disp"], ref[f"{nm}|disp"]))
        same_rest += int(np.array_equal(res[f"{nm}|rest"], ref[f"{nm}|rest"]))
        ok_p = str(res[f"{nm}|params"]) == str(ref[f"{nm}|params"])
        same_params += int(ok_p)
        if not ok_p:
            print(f"PARAMS DIFFER: {nm}")
    same_err = 0
    for k in errors:
        ok_e = str(res[k]) == str(ref[k])
        same_err += int(ok_e)
        if not ok_e:
            print(f"ERROR DIFFERS: {k}: {ref[k]} -> {res[k]}")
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
        if nm.startswith("bench"):
            grp = nm.split("/")[1]
        elif nm.startswith("opt"):
            grp = f"opt/{nm.split('/')[1]}"
        else:
            grp = f"{nm[:5]}/{nm.split('/')[1]}"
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
    print(f"objectives identical: {same_obj} of {len(names)}")
    print(f"displacements identical (array_equal): {same_disp} of {len(names)}")
    print(f"at-rest masks identical: {same_rest} of {len(names)}")
    print(
        f"params identical (all keys but search_s, values and types): {same_params} of {len(names)}"
    )
    print(f"error messages identical: {same_err} of {len(errors)}")
    n = len(names)
    bit = ok and same_obj == same_disp == same_rest == same_params == n
    print("BIT-IDENTICAL" if bit and same_err == len(errors) else "NOT BIT-IDENTICAL")


if __name__ == "__main__":
    main()
