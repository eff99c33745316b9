"""Equality check for refactors of analyse_passage and find_axles_and_bogies. Prints figures.

    PYTHONPATH=. python bench/check_pipeline_equal.py --save /tmp/pipe_ref.pkl     # before
    PYTHONPATH=. python bench/check_pipeline_equal.py --compare /tmp/pipe_ref.pkl  # after

Recordings: ``iter_validation_set(40, seed)`` with the paper noise for seeds 11 and 2027; 12
clean passages (seed 11); 20 passages of seed 5 with ``sensor_noise()`` (wake-up transients,
clipping at 50 g, 16 bits); two each at 2 and 10 kHz; too weak, clipped, too short and odd
recordings (noise, spike, sine, ramp: no train). Each is analysed with the speed given and not
given (speed estimated), a few with identification references, a beta prior, the paper method,
no transient cut or an invalid given speed, and one with steps patched to fail (reconstruction,
speed estimate, identification) or to give an intra-wheel speed (the speed retries).
``find_axles_and_bogies`` is also called directly on a few results' displacement with impacts
but no strengths and with no impacts (the pipeline always passes both), and on model
displacements with weak secondary bursts, several bursts per wheel, noise impacts in the gaps
and a lone wheel at the start (branches the synthetic recordings do not reach).
Compared exactly: ``to_json()`` (floats with ==, NaN equal to NaN, types too) and the array
fields with ``np.array_equal``; timing keys (``_TIMING_KEYS``) are left out.
Exit status 1 on any difference.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any
from unittest import mock

import numpy as np

from app.processing import identification as ident
from app.processing import impacts, pipeline, speed
from app.processing import synthetic as syn
from app.processing.axles import find_axles_and_bogies
from app.processing.passage_file import Recording
from app.processing.pipeline import ProcessingParams, analyse_passage

# Wall-clock / CPU-time keys that may appear in params (reconstruction's "search_s").
_TIMING_KEYS = {"search_s"}
_ARRAYS = ("last_bogie_signature_mm", "displacement_mm", "band_disp_mm", "at_rest")


def _recording(acc_g: np.ndarray, fs_hz: float) -> Recording:
    return Recording(acc_g=np.asarray(acc_g, dtype=float), fs_hz=fs_hz, format="npy")


def recordings() -> Iterator[tuple[str, np.ndarray, float, float | None]]:
    """(name, acc_g, fs_hz, true speed m/s or None) of the corpus."""
    for seed in (11, 2027):
        for i, p in enumerate(syn.iter_validation_set(40, seed, noise=syn.paper_noise())):
            yield f"V{seed}#{i}", p.acc_g, p.fs_hz, p.speed_mps
    for i, p in enumerate(syn.iter_validation_set(12, 11, noise=False)):
        yield f"clean11#{i}", p.acc_g, p.fs_hz, p.speed_mps
    for i, spec in enumerate(syn.validation_specs(20, 5)):
        p = syn.simulate_passage(noise=syn.sensor_noise(), **spec)
        yield f"sensor5#{i}", p.acc_g, p.fs_hz, p.speed_mps
    for fs in (2000.0, 10000.0):
        for i, spec in enumerate(syn.validation_specs(2, 11)):
            p = syn.simulate_passage(noise=syn.paper_noise(), fs_hz=fs, **spec)
            yield f"F{fs:g}#{i}", p.acc_g, p.fs_hz, p.speed_mps
    for i, p in enumerate(syn.iter_validation_set(3, 7, noise=syn.paper_noise())):
        yield f"weak#{i}", 0.02 * p.acc_g, p.fs_hz, p.speed_mps
        yield f"clipped#{i}", np.clip(8.0 * p.acc_g, -50.0, 50.0), p.fs_hz, p.speed_mps
    short = syn.NoiseParams(wakeup=True, wakeup_duration_s=0.5, wakeup_amplitude_g=15.0)
    p = syn.simulate_passage("regional", 30.0, noise=short, seed=5, lead_in_s=0.6)
    yield "short_after_cut", p.acc_g[: int(1.3 * p.fs_hz)], p.fs_hz, p.speed_mps
    rng = np.random.default_rng(1)
    fs, n = 20000.0, 60000
    yield "odd_noise", 5.0 * rng.standard_normal(n), fs, None
    yield "odd_spike", np.r_[np.zeros(n // 2), [20.0], np.zeros(n // 2)], fs, None
    yield "odd_sine", 3.0 * np.sin(2 * np.pi * 50.0 * np.arange(n) / fs), fs, None
    yield "odd_ramp", np.linspace(-5.0, 5.0, n), fs, None


def _references() -> ident.ReferenceSet:
    specs = [("X2", 33.0, 1), ("X2", 47.0, 2), ("X31", 36.0, 3), ("freight", 30.0, 5)]
    labelled = []
    for train, v, seed in specs:
        p = syn.simulate_passage(train, v, noise=syn.paper_noise(), seed=seed)
        labelled.append(ident.LabelledPassage(p.acc_g, p.fs_hz, p.train, v, source=f"r{seed}"))
    return ident.build_reference_set(labelled, cut_transients=False)


def _extra_runs(name: str, v: float | None, refs: Any) -> Iterator[tuple[str, dict[str, Any]]]:
    """Keyword arguments of analyse_passage beyond "speed given" and "speed not given"."""
    if name in ("V11#0", "V11#1", "V11#5", "clean11#2"):
        yield "refs", {"references": refs}
        yield "refs+given", {"references": refs, "speed_mps": v}
    if name in ("V11#2", "V2027#3", "sensor5#1"):
        yield "prior", {"speed_mps": v, "beta_prior": (3.0, 0.5)}
        yield "paper", {"speed_mps": v, "params": ProcessingParams(method="paper")}
    if name.startswith("sensor5#") and name[-1] in "02":
        yield "no_cut", {"speed_mps": v, "params": ProcessingParams(cut_transient=False)}
    if name in ("V11#3", "odd_ramp"):
        yield "given_nan", {"speed_mps": float("nan")}
        yield "given_neg", {"speed_mps": -1.0}


def _summary(r: Any) -> dict[str, Any]:
    out = r.to_json()
    out["params"] = {k: v for k, v in out["params"].items() if k not in _TIMING_KEYS}
    for key in _ARRAYS:
        out[key] = getattr(r, key)
    return out


def _axle_runs(disp_mm: np.ndarray, acc_g: np.ndarray, fs: float, v: float) -> dict[str, Any]:
    """find_axles_and_bogies without strengths and without impacts (not used by the pipeline)."""
    a = acc_g[acc_g.size - disp_mm.size :]
    times = impacts.find_bursts(a, fs).wheel_times_s
    out = {}
    for tag, kw in (("no_strength", {"impact_times_s": times}), ("no_impacts", {})):
        out[tag] = dataclasses.asdict(find_axles_and_bogies(disp_mm, fs, v, **kw))
    return out


def _raise(*_a: Any, **_k: Any) -> Any:
    raise ValueError("forced  failure\n for the check")


def _failure_runs(acc: np.ndarray, fs: float, v: float) -> Iterator[tuple[str, Any]]:
    """Rejections and flags of failing steps, forced by patching them (as the tests do)."""
    rec = _recording(acc, fs)
    patches = (
        ("reconstruction_fails", pipeline.reconstruction, "reconstruct_displacement", _raise),
        ("estimate_fails", pipeline.speed, "estimate_speed", _raise),
        ("estimate_none", pipeline.speed, "estimate_speed", lambda *_a, **_k: None),
        ("identify_fails", pipeline, "_identify", _raise),
        ("estimate_fast", pipeline.speed, "estimate_speed", _fast),
    )
    for tag, owner, attr, fake in patches:
        refs = object() if attr == "_identify" else None
        with mock.patch.object(owner, attr, fake):
            yield f"{tag}/given", analyse_passage(rec, speed_mps=v, references=refs)
            yield f"{tag}/none", analyse_passage(rec, references=refs)
    # An estimate outside the retry range whose main-impact retry fails too: the retry on
    # plausible intervals.
    no_main = mock.patch.object(pipeline, "_speed_from_main_impacts", lambda *_a: None)
    with mock.patch.object(pipeline.speed, "estimate_speed", _fast), no_main:
        yield "estimate_fast_no_main/none", analyse_passage(rec)


def _fast(*_a: Any, **_k: Any) -> speed.SpeedEstimate:
    """An intra-wheel estimate (a secondary burst interval taken for a wheelbase)."""
    return speed.SpeedEstimate(speed_mps=140.0, uncertainty_mps=9.0, method="forced", n_pairs=3)


def _beam_passage(
    axle_pos_m: np.ndarray, v: float, char_len_m: float, fs: float = 20000.0
) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (mm) under axles at ``axle_pos_m`` (beam on elastic foundation), axle times."""
    axle_t = 1.0 + axle_pos_m / v
    t = np.arange(int((axle_t[-1] + 1.0) * fs)) / fs
    disp = np.zeros_like(t)
    for ta in axle_t:
        bx = np.abs(t - ta) * v / char_len_m
        disp += 1.2 * np.exp(-bx) * (np.cos(bx) + np.sin(bx))
    return disp, axle_t


def synthetic_axle_cases() -> Iterator[tuple[str, dict[str, Any]]]:
    """find_axles_and_bogies on model displacements: weak secondary bursts, several bursts per
    wheel (the lag comb), a lone strong wheel at the start, noise impacts in the gaps."""
    fs = 20000.0
    centres = np.array([0.0, 17.7, 24.4, 42.1, 48.8, 66.5])
    for v, wb in ((30.0, 2.5), (40.0, 2.9), (22.0, 1.8)):
        pos = np.sort(np.concatenate([centres - wb / 2, centres + wb / 2]))
        disp, t = _beam_passage(pos, v, 1.3, fs)
        first = t[0::2]
        weak = np.concatenate([t, first - 1.4 / v])
        weak_st = np.concatenate([np.full(t.size, 2.0), np.full(first.size, 0.5)])
        several = np.concatenate([t - 1.0 / v, t + 0.1 / v, t + 1.0 / v])
        several_st = np.concatenate([np.full(t.size, 1.0), np.full(t.size, 1.1), np.ones(t.size)])
        gaps = np.concatenate([t, [0.3, t[3] + 6.0 / v]])
        start = int((t[0] + 0.3 / v) * fs)
        cut, wheels = disp[start:].copy(), t[1:] - start / fs
        cut[: int((wheels[0] + 1.5 / v) * fs)] = 0.0
        runs = {
            "weak": (disp, weak, weak_st),
            "several": (disp, several, several_st),
            "several_no_strength": (disp, several, None),
            "gap_noise": (disp, gaps, np.ones(gaps.size)),
            "gap_noise_no_strength": (disp, gaps, None),
            "lone_at_start": (cut, wheels, np.ones(wheels.size)),
            "lone_at_start_no_strength": (cut, wheels, None),
            "no_impacts": (disp, np.empty(0), None),
        }
        for tag, (d, imp, st) in runs.items():
            det = find_axles_and_bogies(d, fs, v, impact_times_s=imp, impact_strength=st)
            yield f"beam{v:g}/{tag}", dataclasses.asdict(det)


def run() -> dict[str, Any]:
    refs = _references()
    res: dict[str, Any] = dict(synthetic_axle_cases())
    for k, (name, acc, fs, v) in enumerate(recordings()):
        runs = [("given", {"speed_mps": v}), ("none", {}), *_extra_runs(name, v, refs)]
        for tag, kw in runs:
            if tag == "given" and v is None:
                continue
            r = analyse_passage(_recording(acc, fs), **kw)
            res[f"{name}/{tag}"] = _summary(r)
            if tag == "given" and r.status == "ok" and k % 4 == 0:
                axl = _axle_runs(r.displacement_mm, acc, fs, v)
                res.update({f"{name}/axles_{t}": d for t, d in axl.items()})
        if name == "V11#4":
            res.update({f"{name}/{t}": _summary(r) for t, r in _failure_runs(acc, fs, v)})
    return res


def same(a: Any, b: Any) -> bool:
    """Exact equality: same types, floats with == (NaN equal to NaN), arrays bit for bit."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        nan_ok = a.dtype.kind in "fc"
        return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=nan_ok)
    if isinstance(a, float | np.floating):
        return a == b or (np.isnan(a) and np.isnan(b))
    if dataclasses.is_dataclass(a):
        return same(dataclasses.asdict(a), dataclasses.asdict(b))
    return a == b


def main() -> None:
    ap = argparse.ArgumentParser()
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="PATH")
    group.add_argument("--compare", metavar="PATH")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = run()
    n_ok = sum(1 for d in res.values() if d.get("status") == "ok")
    print(f"{len(res)} cases ({n_ok} ok) in {time.perf_counter() - t0:.0f} s")
    reasons = Counter(str(d.get("reject_reason"))[:40] for d in res.values() if "status" in d)
    print("reject reasons:", dict(reasons))
    sources = Counter(str(d.get("speed_source")) for d in res.values() if "status" in d)
    print("speed sources:", dict(sources))
    if args.save:
        with open(args.save, "wb") as fh:
            pickle.dump(res, fh)
        print(f"saved to {args.save}")
        return
    with open(args.compare, "rb") as fh:
        ref = pickle.load(fh)
    diff = 0
    for name in sorted(ref.keys() | res.keys()):
        if name not in ref or name not in res:
            diff += 1
            print(f"DIFF {name}: only in {'new' if name in res else 'reference'}")
            continue
        old, new = ref[name], res[name]
        bad = sorted(k for k in old.keys() | new.keys() if k not in old or k not in new)
        bad += sorted(k for k in old.keys() & new.keys() if not same(old[k], new[k]))
        if bad:
            diff += 1
            print(f"DIFF {name}: {bad}")
    print(f"compared {len(ref.keys() | res.keys())} cases, {diff} differences")
    sys.exit(1 if diff else 0)


if __name__ == "__main__":
    main()
