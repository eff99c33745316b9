"""Bit-for-bit check of app/processing/synthetic.py against a saved reference.

    git show main:app/processing/synthetic.py > /tmp/synthetic_old.py
    PYTHONPATH=. python bench/check_synthetic_equal.py --module /tmp/synthetic_old.py \
        --save /tmp/synth_ref.pkl
    PYTHONPATH=. python bench/check_synthetic_equal.py --compare /tmp/synth_ref.pkl

Simulates a fixed corpus and either saves every field of every ``SyntheticPassage``
(``dataclasses.fields``, nested dataclasses flattened: ``layout.axle_positions_m``,
``track.pad`` ...) with ``--save PATH``, or compares against such a file with ``--compare PATH``:
arrays must have the same dtype, shape and bytes (identical to the bit), scalars must be ``==``
(NaN equal to NaN), and an error must have the same type and message. Differences are printed;
the exit status is 1 on any difference. ``--module PATH`` imports the generator from a file
instead of ``app.processing.synthetic`` (the original code, or a deliberately mutated copy).

Corpus (~640 passages, ~2-3 min on one core):

* V: ``validation_specs(40, seed)`` for seeds 11, 2027, 5 with the paper noise, and clean;
* S: ``validation_specs(40, 5)`` with ``sensor_noise()`` (wake-up, clipping, quantisation);
* M: ``mix_specs`` (default, and realistic speeds with wake-up, missing bogies, reversed trains,
  fixed track);
* G: every train of ``TRAINS`` at 20/40/60 m/s on soft/nominal/stiff pads, without voids, with 3
  fully voided sleepers and with 2 voided sleepers on a 1 mm gap, facing and trailing (paper
  noise, a seed per case);
* O: the other options: ``fs_hz`` (2, 5, 10, 25.6, 48 kHz, also with voids), short and long
  lead-in/out, ``first_bogies_missing``, ``cars``, ``load_spread``, ``reverse``, a layout
  object, the crossing geometries, dip and pad overrides, 9 voided sleepers, every noise
  switch (band-limited white, rms sine reference, no pulsation, bias, fixed wake-up, clipping
  or quantisation alone) and the error cases;
* T: the private track model (``_track_model``) of a few tracks;
* C: ``calibration_figures(1)`` without its timing.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import math
import pickle
import sys
import time
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any

import numpy as np

Case = tuple[str, Callable[[], Any]]


def _load(path: str | None) -> ModuleType:
    if path is None:
        return importlib.import_module("app.processing.synthetic")
    spec = importlib.util.spec_from_file_location("synthetic_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["synthetic_under_test"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Every dataclass field (recursively), list/tuple/dict item, array or scalar, by path."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out: dict[str, Any] = {prefix + "__class__": type(value).__name__}
        for f in dataclasses.fields(value):
            out.update(_flatten(getattr(value, f.name), f"{prefix}{f.name}."))
        return out
    if isinstance(value, dict):
        out = {prefix + "__keys__": tuple(value)}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    if isinstance(value, list | tuple):
        out = {prefix + "__len__": (type(value).__name__, len(value))}
        for i, v in enumerate(value):
            out.update(_flatten(v, f"{prefix}{i}."))
        return out
    key = prefix[:-1] if prefix.endswith(".") else prefix
    if isinstance(value, np.ndarray):
        return {key: np.array(value, copy=True)}
    return {key: value}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and a.tobytes() == b.tobytes()
        )
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def _describe(a: Any, b: Any) -> str:
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"ref {a.dtype}{a.shape} / new {b.dtype}{b.shape}"
        if a.dtype.kind in "fc":
            d = np.abs(a - b)
            n_bad = int(np.sum(~((a == b) | (np.isnan(a) & np.isnan(b)))))
            return f"{n_bad}/{a.size} samples differ, max |diff| {np.nanmax(d):.3g}"
        return f"{int(np.sum(a != b))}/{a.size} items differ"
    return f"ref {a!r} / new {b!r}"


def _record(call: Callable[[], Any]) -> dict[str, Any]:
    try:
        return _flatten(call())
    except Exception as exc:  # the error cases must keep their type and message
        return {"__error__": (type(exc).__name__, str(exc))}


def cases(syn: ModuleType) -> Iterator[Case]:
    sim = syn.simulate_passage
    paper, sensor = syn.NoiseParams(), syn.sensor_noise()
    for seed in (11, 2027, 5):
        for i, spec in enumerate(syn.validation_specs(40, seed)):
            yield f"V{seed}#{i} paper", lambda s=spec: sim(noise=paper, **s)
            yield f"V{seed}#{i} clean", lambda s=spec: sim(noise=None, **s)
    for i, spec in enumerate(syn.validation_specs(40, 5)):
        yield f"S5#{i} sensor", lambda s=spec: sim(noise=sensor, **s)
    if hasattr(syn, "mix_specs"):
        mixes = {
            "default": syn.mix_specs(20, 8),
            "realistic": syn.mix_specs(
                30,
                3,
                speed_profile="realistic",
                wakeup_share=0.4,
                missing_share=0.4,
                reverse_share=0.4,
            ),
            "fixed": syn.mix_specs(
                10,
                4,
                trains=["X2", "freight"],
                vary_track=False,
                base_track=syn.TrackParams(voided_sleepers=2, void_gap_mm=1.5),
                noise=sensor,
            ),
        }
        for name, specs in mixes.items():
            for i, spec in enumerate(specs):
                yield f"M{name}#{i}", lambda s=spec: sim(**s)
    voids = ((0, 0.0), (3, 0.0), (2, 1.0))
    k = 0
    for train in sorted(syn.TRAINS):
        for v in (20.0, 40.0, 60.0):
            for pad in ("soft", "nominal", "stiff"):
                for nv, gap in voids:
                    for d in ("facing", "trailing"):
                        track = syn.TrackParams(
                            pad=pad, direction=d, voided_sleepers=nv, void_gap_mm=gap
                        )
                        k += 1
                        yield (
                            f"G {train} {v:g} {pad} {nv}x{gap:g} {d}",
                            lambda t=train, v=v, tr=track, s=k: sim(
                                t, v, track=tr, noise=paper, seed=s
                            ),
                        )
    yield from _option_cases(syn)
    for j, track in enumerate(_model_tracks(syn)):
        yield f"T#{j}", lambda tr=track: syn._track_model(tr)
    yield "C calibration_figures(1)", lambda: _calibration(syn)


def _model_tracks(syn: ModuleType) -> list[Any]:
    tp = syn.TrackParams
    return [
        tp(),
        tp(pad="soft", ballast_stiffness_mn_m2=10.0),
        tp(voided_sleepers=1),
        tp(voided_sleepers=4, void_gap_mm=0.5, direction="trailing"),
        tp(voided_sleepers=3, void_gap_mm=2.0, rail_ei_mnm2=5.0, pad_stiffness_mn_m=300.0),
        tp(voided_sleepers=10),
    ]


def _calibration(syn: ModuleType) -> dict[str, Any]:
    out = syn.calibration_figures(1)
    out["time_s_per_passage"].pop("simulate_s")  # a timing
    return out


def _option_cases(syn: ModuleType) -> Iterator[Case]:
    sim, tp, npar = syn.simulate_passage, syn.TrackParams, syn.NoiseParams
    paper, sensor = npar(), syn.sensor_noise()
    void_gap = tp(voided_sleepers=3, void_gap_mm=1.0)
    for fs in (2000.0, 5000.0, 10000.0, 25600.0, 48000.0):
        yield f"O fs {fs:g}", lambda fs=fs: sim("X2", 44.0, noise=sensor, fs_hz=fs, seed=3)
        yield (
            f"O fs {fs:g} voids gap",
            lambda fs=fs: sim("regional", 30.0, track=void_gap, noise=paper, fs_hz=fs, seed=4),
        )
        yield (
            f"O fs {fs:g} 3 full voids",
            lambda fs=fs: sim("X31", 50.0, track=tp(voided_sleepers=3), fs_hz=fs, seed=5),
        )
    for lead_in, lead_out in ((0.05, 0.05), (0.0, 0.3), (1.5, 2.0), (None, 0.1), (0.2, None)):
        yield (
            f"O lead {lead_in}/{lead_out}",
            lambda a=lead_in, b=lead_out: sim(
                "regional", 40.0, track=void_gap, noise=sensor, lead_in_s=a, lead_out_s=b, seed=6
            ),
        )
    for missing in (1, 2, 5):
        yield (
            f"O first_bogies_missing {missing}",
            lambda m=missing: sim("X2", 38.0, noise=sensor, first_bogies_missing=m, seed=7),
        )
    yield "O missing reverse", lambda: sim("X2", 38.0, first_bogies_missing=1, reverse=True)
    for kind, cars in (("X2", 3), ("X31", 4), ("freight", 3), ("regional", 1), ("X2", None)):
        yield (
            f"O cars {kind} {cars}",
            lambda k=kind, c=cars: sim(k, 45.0, cars=c, noise=paper, seed=8, load_spread=0.05),
        )
    for spread in (0.0, 0.03, 0.2):
        yield (
            f"O load_spread {spread}",
            lambda s=spread: sim("freight", 25.0, noise=paper, load_spread=s, seed=9),
        )
    for kind in ("X2", "freight"):
        yield f"O reverse {kind}", lambda k=kind: sim(k, 35.0, noise=paper, reverse=True, seed=10)
    y25 = syn.make_train("freight_y25", 4)
    yield "O layout freight_y25", lambda: sim(y25, 22.0, noise=sensor, seed=11)
    no_bogie_idx = dataclasses.replace(syn.TRAINS["regional"], bogie_of_axle=None)
    yield (
        "O layout without bogie_of_axle",
        lambda: sim(no_bogie_idx, 30.0, first_bogies_missing=1, load_spread=0.1, seed=12),
    )
    for geo in syn.CROSSING_GEOMETRIES:
        for pad in ("soft", "stiff"):
            yield (
                f"O geometry {geo} {pad}",
                lambda g=geo, p=pad: sim(
                    "X2", 44.44, track=syn.crossing_track(g, pad=p, crossing_seed=3), seed=13
                ),
            )
    tracks = {
        "irregularity 0": tp(irregularity_rms_mm=0.0),
        "dip 7 trailing": tp(crossing_dip_mrad=7.0, direction="trailing"),
        "pad 300 ballast 12": tp(pad_stiffness_mn_m=300.0, ballast_stiffness_mn_m2=12.0),
        "ei 4 factor 1.4": tp(rail_ei_mnm2=4.0, geometry_factor=1.4),
        "9 voids full": tp(voided_sleepers=9),
        "1 void gap 0.3": tp(voided_sleepers=1, void_gap_mm=0.3),
        "4 voids gap 2 trailing": tp(voided_sleepers=4, void_gap_mm=2.0, direction="trailing"),
    }
    for name, track in tracks.items():
        yield f"O track {name}", lambda tr=track: sim("X31", 41.0, track=tr, noise=paper, seed=14)
    noises = {
        "white band 2 kHz": npar(white_band_hz=2000.0),
        "sine rms": npar(sine_reference="rms", sine_ratio=0.3),
        "no sine no pulsation": npar(sine_ratio=0.0, pulsation=1.0),
        "no paper noise, bias": npar(noise_rms_ratio=0.0, bias_g=0.2),
        "bias + wake-up": npar(bias_g=-0.1, wakeup=True),
        "fixed wake-up": npar(wakeup=True, wakeup_duration_s=0.7, wakeup_amplitude_g=9.0),
        "long wake-up": npar(wakeup=True, wakeup_duration_s=50.0),
        "zero wake-up": npar(wakeup=True, wakeup_duration_s=0.0),
        "clip only": npar(clip_g=3.0),
        "quantise only": npar(quantise_bits=10, quantise_range_g=8.0),
        "everything": npar(
            noise_rms_ratio=0.5,
            sine_ratio=0.1,
            pulsation=1.5,
            white_band_hz=3000.0,
            bias_g=0.05,
            wakeup=True,
            clip_g=20.0,
            quantise_bits=12,
            quantise_range_g=20.0,
        ),
    }
    for name, noise in noises.items():
        yield f"O noise {name}", lambda nz=noise: sim("regional", 33.0, noise=nz, seed=15)
    yield (
        "O wake-up, 3 bogies missing",
        lambda: sim(
            "regional", 33.0, noise=sensor, first_bogies_missing=3, lead_in_s=0.01, seed=16
        ),
    )
    for name, kwargs in {
        "speed 0": {"speed_mps": 0.0},
        "speed -1": {"speed_mps": -1.0},
        "all bogies missing": {"speed_mps": 40.0, "first_bogies_missing": 8},
        "negative bogies missing": {"speed_mps": 40.0, "first_bogies_missing": -1},
        "10 voids": {"speed_mps": 40.0, "track": tp(voided_sleepers=10)},
        "unknown train": {"train": "tram", "speed_mps": 40.0},
    }.items():
        yield f"O error {name}", lambda kw=kwargs: sim(**{"train": "regional", **kw})


def main() -> None:
    ap = argparse.ArgumentParser()
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="PATH")
    group.add_argument("--compare", metavar="PATH")
    ap.add_argument("--module", help="generator to test, a .py file (default: the package's)")
    ap.add_argument("--max-print", type=int, default=40, help="differences printed at most")
    args = ap.parse_args()
    syn = _load(args.module)
    t0 = time.perf_counter()
    n = n_diff = printed = 0
    if args.save:
        with open(args.save, "wb") as fh:
            for name, call in cases(syn):
                pickle.dump((name, _record(call)), fh, protocol=pickle.HIGHEST_PROTOCOL)
                n += 1
        print(f"saved {n} cases to {args.save} ({time.perf_counter() - t0:.0f} s)")
        return
    with open(args.compare, "rb") as fh:
        for name, call in cases(syn):
            ref_name, ref = pickle.load(fh)
            new = _record(call)
            n += 1
            bad = [k for k in ref.keys() | new.keys() if k not in ref or k not in new]
            bad += [k for k in ref.keys() & new.keys() if not _same(ref[k], new[k])]
            if ref_name != name or bad:
                n_diff += 1
                if printed < args.max_print:
                    printed += 1
                    print(f"DIFF {name} (reference case {ref_name!r}):")
                    for k in sorted(bad)[:8]:
                        print(f"    {k}: {_describe(ref.get(k), new.get(k))}")
        try:
            pickle.load(fh)
            print("DIFF the reference holds more cases than the corpus")
            n_diff += 1
        except EOFError:
            pass
    print(f"{n} cases compared, {n_diff} with differences ({time.perf_counter() - t0:.0f} s)")
    sys.exit(1 if n_diff else 0)


if __name__ == "__main__":
    main()
