"""``crossmon simulate``: write synthetic passage files (with optional truth and labels)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from app.processing.synthetic import NoiseParams, SyntheticPassage, TrackParams

NAME = "simulate"
HELP = "Write synthetic crossing-passage acceleration files (known true displacement)."

_EXT = {"csv": ".csv", "tsv": ".tsv", "npy": ".npy", "npz": ".npz"}


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``crossmon simulate`` (in this order: it is the ``--help`` order)."""
    _add_train_options(parser)
    _add_track_options(parser)
    _add_sensor_options(parser)
    _add_file_options(parser)
    _add_output_options(parser)
    _add_passage_set_options(parser)
    _add_metadata_and_mode_options(parser)


def _add_train_options(parser: argparse.ArgumentParser) -> None:
    """Train type, number of vehicles and speed (m/s)."""
    parser.add_argument("--train", default="X2", help="X2, X31, freight, regional or 'mix'")
    parser.add_argument("--cars", type=int, default=None, help="number of cars/coaches/wagons")
    parser.add_argument(
        "--speed-mps",
        type=float,
        default=None,
        help="train speed, m/s (default 44; with --count: drawn 20-60)",
    )


def _add_track_options(parser: argparse.ArgumentParser) -> None:
    """Ballast stiffness (MN/m/m), rail pad, direction, voided sleepers and crossing geometry."""
    parser.add_argument(
        "--ballast",
        type=float,
        default=30.0,
        help="ballast stiffness, MN/m per m of sleeper (10-45)",
    )
    parser.add_argument(
        "--pad",
        choices=["soft", "nominal", "stiff"],
        default="nominal",
        help="rail pad: soft (EV-60E), nominal, stiff (UIC60 direct fixing); default nominal",
    )
    parser.add_argument(
        "--direction",
        choices=["facing", "trailing"],
        default="facing",
        help="facing move (impact on the crossing nose) or trailing (on the wing rail)",
    )
    parser.add_argument(
        "--voided-sleepers",
        type=int,
        default=0,
        help="voided sleepers around the sensor sleeper, 0-9 (default 0)",
    )
    parser.add_argument(
        "--void-gap-mm",
        type=float,
        default=0.0,
        help="gap under voided sleepers, mm (0 = fully voided)",
    )
    parser.add_argument(
        "--geometry-factor",
        type=float,
        default=None,
        help="dip and irregularity degradation factor (default 1, or the --geometry value)",
    )
    parser.add_argument(
        "--geometry",
        choices=["nominal", "A", "B"],
        default="nominal",
        help="crossing geometry of paper 6.2 (A good, B worn)",
    )
    parser.add_argument(
        "--irregularity-mm",
        type=float,
        default=None,
        help="transition-zone irregularity RMS, mm (overrides --geometry)",
    )
    parser.add_argument(
        "--crossing-seed", type=int, default=0, help="shape of the crossing irregularity"
    )


def _add_sensor_options(parser: argparse.ArgumentParser) -> None:
    """Noise, bias (g), wake-up, clipping range (g), quantisation, missing bogies, rate (Hz)."""
    parser.add_argument(
        "--noise",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="paper section 4.3 noise (default on)",
    )
    parser.add_argument(
        "--noise-ratio", type=float, default=0.2, help="noise RMS / signal RMS (paper 0.2)"
    )
    parser.add_argument("--bias-g", type=float, default=0.0, help="constant sensor offset, g")
    parser.add_argument("--wakeup", action="store_true", help="add a wake-up transient")
    parser.add_argument("--clip-g", type=float, default=None, help="sensor range, g (e.g. 50)")
    parser.add_argument("--quantise-bits", type=int, default=None, help="e.g. 16 over +-50 g")
    parser.add_argument(
        "--missing-bogies", type=int, default=0, help="leading bogies missing from the recording"
    )
    parser.add_argument("--fs-hz", type=float, default=20000.0, help="sample rate, Hz (20000)")


def _add_file_options(parser: argparse.ArgumentParser) -> None:
    """File format, compression, unit, time column, labels and the truth file beside."""
    parser.add_argument(
        "--format",
        choices=sorted(_EXT),
        default="csv",
        dest="fmt",
        help="file format (default csv; .npy carries no sample rate: analyse it with --fs-hz)",
    )
    parser.add_argument("--gzip", action="store_true", help="gzip-compress the file")
    parser.add_argument(
        "--unit", choices=["g", "mps2"], default="g", help="acceleration unit (default g)"
    )
    parser.add_argument("--time-column", action="store_true", help="write t_s,acc_g")
    parser.add_argument(
        "--labelled",
        action="store_true",
        help="write train_type and speed_mps metadata (reference passages)",
    )
    parser.add_argument(
        "--truth",
        action="store_true",
        help="also write the true displacement beside (<name>.truth.csv)",
    )


def _add_output_options(parser: argparse.ArgumentParser) -> None:
    """Seed, number of passages and where they go."""
    parser.add_argument("--seed", type=int, default=0, help="random seed, >= 0 (default 0)")
    parser.add_argument("--count", type=int, default=1, help="number of passages")
    parser.add_argument("--out", type=Path, default=None, help="output file (one passage)")
    parser.add_argument("--out-dir", type=Path, default=None, help="output directory")


def _add_passage_set_options(parser: argparse.ArgumentParser) -> None:
    """How a set of passages varies: speeds, track, shares of wake-ups, missing bogies,
    reversed trains, and the load spread (relative)."""
    parser.add_argument(
        "--speed-profile",
        choices=["uniform", "realistic"],
        default="uniform",
        help="with --count: speeds U(20, 60) m/s, or per-type line speeds (freight 20-28 ...)",
    )
    parser.add_argument(
        "--vary-track",
        action="store_true",
        help="with --count: draw pad, direction, ballast and irregularity per passage",
    )
    parser.add_argument(
        "--wakeup-share", type=float, default=0.0, help="share of passages with a wake-up"
    )
    parser.add_argument(
        "--missing-share",
        type=float,
        default=0.0,
        help="share of passages missing their first 1-2 bogies",
    )
    parser.add_argument(
        "--reverse", action="store_true", help="train runs the other way round (last car first)"
    )
    parser.add_argument(
        "--reverse-share",
        type=float,
        default=0.0,
        help="with --count: share of passages running the other way round",
    )
    parser.add_argument(
        "--load-spread",
        type=float,
        default=0.0,
        help="relative spread of each vehicle's load (e.g. 0.05); mixes use 0.03",
    )


def _add_metadata_and_mode_options(parser: argparse.ArgumentParser) -> None:
    """Extra metadata lines, the validation set and the calibration print."""
    parser.add_argument(
        "--meta",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra metadata line (e.g. crossing=HOR-22A, recorded_at=2017-10-02T08:14:00Z)",
    )
    parser.add_argument(
        "--validation",
        action="store_true",
        help="with --count/--out-dir: write the validation set validation_specs(count, seed) "
        "and a manifest.jsonl with the truth of every file",
    )
    parser.add_argument(
        "--calibration",
        action="store_true",
        help="print the measured calibration figures (JSON) instead of writing files",
    )


class _UsageError(Exception):
    """A wrong combination of options: printed after ``crossmon simulate:``, exit status 2."""


def run(args: argparse.Namespace) -> int:
    """Simulate ``--count`` passages and write them."""
    import numpy as np

    from app.processing import synthetic as syn

    if args.calibration:
        print(json.dumps(syn.calibration_figures(), indent=2))
        return 0
    try:
        _check_outputs(args)
        if args.seed < 0:
            raise _UsageError(f"--seed must be >= 0, got {args.seed}")
        rng = np.random.default_rng(args.seed)
        _check_train(args.train)
        noise = _noise_params(args)
        track = _crossing_track(args)
        if args.out_dir is not None:
            args.out_dir.mkdir(parents=True, exist_ok=True)
        extra_meta = _extra_metadata(args.meta)
        jobs = _passage_jobs(args, noise, track, rng)
        # A value the simulator refuses (speed, voids, sample rate ...) raises ValueError on
        # the first passage, before its file is written: a usage error, not a traceback.
        _write_passages(args, jobs, extra_meta)
    except (_UsageError, ValueError) as e:
        print(f"crossmon simulate: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0


def _check_outputs(args: argparse.Namespace) -> None:
    """Raise :class:`_UsageError` unless the count and the output file/directory fit."""
    if args.count < 1:
        raise _UsageError("--count must be >= 1")
    if args.count > 1 and args.out is not None:
        raise _UsageError("use --out-dir with --count > 1")
    if args.out is None and args.out_dir is None:
        raise _UsageError("give --out FILE or --out-dir DIR")


def _check_train(train: str) -> None:
    """Raise :class:`_UsageError` unless ``train`` is a simulated train type or ``mix``."""
    from app.processing import synthetic as syn

    if train != "mix" and train not in syn.TRAINS and train != "freight_y25":
        known = ", ".join([*sorted(syn.TRAINS), "freight_y25", "mix"])
        raise _UsageError(f"unknown train {train!r}; one of {known}")


def _noise_params(args: argparse.Namespace) -> NoiseParams | None:
    """The sensor corruption asked for (noise RMS ratio, bias g, wake-up, clip g, bits), or
    None when every switch is off (clean acceleration)."""
    from app.processing import synthetic as syn

    if args.noise or args.wakeup or args.bias_g or args.clip_g or args.quantise_bits:
        return syn.NoiseParams(
            noise_rms_ratio=args.noise_ratio if args.noise else 0.0,
            bias_g=args.bias_g,
            wakeup=args.wakeup,
            clip_g=args.clip_g,
            quantise_bits=args.quantise_bits,
        )
    return None


def _crossing_track(args: argparse.Namespace) -> TrackParams:
    """The track of the options: ballast (MN/m/m), pad, direction, voids (gap mm) and the
    named crossing geometry with its degradation factor and irregularity RMS (mm) overridden."""
    from app.processing import synthetic as syn

    geometry = dict(syn.CROSSING_GEOMETRIES[args.geometry])
    if args.geometry_factor is not None:
        geometry["geometry_factor"] = args.geometry_factor
    if args.irregularity_mm is not None:
        geometry["irregularity_rms_mm"] = args.irregularity_mm
    return syn.crossing_track(
        "nominal",
        ballast_stiffness_mn_m2=args.ballast,
        pad=args.pad,
        direction=args.direction,
        voided_sleepers=args.voided_sleepers,
        void_gap_mm=args.void_gap_mm,
        crossing_seed=args.crossing_seed,
        **geometry,
    )


def _extra_metadata(items: list[str]) -> dict[str, str]:
    """The ``--meta KEY=VALUE`` lines as a dict (keys stripped and lower-cased)."""
    extra_meta: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise _UsageError(f"--meta wants KEY=VALUE, got {item!r}")
        extra_meta[key.strip().lower()] = value.strip()
    return extra_meta


def _passage_jobs(
    args: argparse.Namespace,
    noise: NoiseParams | None,
    track: TrackParams,
    rng: np.random.Generator,
) -> list[dict]:
    """Keyword arguments of ``simulate_passage`` for every passage: the validation set, a
    drawn mix of specifications, or ``--count`` passages of the given train and track."""
    mixed = args.vary_track or args.wakeup_share or args.missing_share or args.reverse_share
    if args.validation:
        if args.out_dir is None:
            raise _UsageError("--validation needs --out-dir")
        return _validation_jobs(args, noise)
    if mixed or args.speed_profile != "uniform":
        return _mixed_jobs(args, noise, track)
    return _plain_jobs(args, noise, track, rng)


def _validation_jobs(args: argparse.Namespace, noise: NoiseParams | None) -> list[dict]:
    """The validation set ``validation_specs(count, seed)``, every passage with ``noise``."""
    from app.processing import synthetic as syn

    jobs: list[dict] = []
    for spec in syn.validation_specs(args.count, args.seed):
        spec["noise"] = noise
        jobs.append(spec)
    return jobs


def _mixed_jobs(
    args: argparse.Namespace, noise: NoiseParams | None, track: TrackParams
) -> list[dict]:
    """``mix_specs`` drawn around ``track``, with the speed (m/s, rounded to 0.01), missing
    bogies, load spread and reversal of the options imposed on every passage."""
    from app.processing import synthetic as syn

    specs = syn.mix_specs(
        args.count,
        args.seed,
        trains=None if args.train == "mix" else [args.train],
        speed_profile=args.speed_profile,
        vary_track=args.vary_track,
        base_track=track,
        noise=noise if noise is not None else syn.NoiseParams(noise_rms_ratio=0.0),
        wakeup_share=args.wakeup_share,
        missing_share=args.missing_share,
        reverse_share=args.reverse_share,
    )
    jobs: list[dict] = []
    for spec in specs:
        if args.speed_mps is not None:
            spec["speed_mps"] = args.speed_mps
        if args.missing_bogies:
            spec["first_bogies_missing"] = args.missing_bogies
        spec["speed_mps"] = round(spec["speed_mps"], 2)
        if args.load_spread:
            spec["load_spread"] = args.load_spread
        if args.reverse:
            spec["reverse"] = True
        jobs.append(spec)
    return jobs


def _plain_jobs(
    args: argparse.Namespace,
    noise: NoiseParams | None,
    track: TrackParams,
    rng: np.random.Generator,
) -> list[dict]:
    """``--count`` passages on one track, seeds ``seed, seed + 1, ...``; with ``mix`` the train
    is drawn per passage, and without ``--speed-mps`` the speed is 44 m/s for one passage or
    drawn U(20, 60) m/s (rounded to 0.01) for several."""
    import numpy as np

    from app.processing import synthetic as syn

    kinds = sorted(syn.TRAINS)
    jobs: list[dict] = []
    for i in range(args.count):
        train = str(rng.choice(kinds)) if args.train == "mix" else args.train
        if args.speed_mps is not None:
            speed = args.speed_mps
        elif args.count > 1:
            speed = float(np.round(rng.uniform(20.0, 60.0), 2))
        else:
            speed = 44.0
        jobs.append(
            {
                "train": train,
                "speed_mps": speed,
                "track": track,
                "noise": noise,
                "first_bogies_missing": args.missing_bogies,
                "seed": args.seed + i,
                "load_spread": args.load_spread,
                "reverse": args.reverse,
            }
        )
    return jobs


def _write_passages(args: argparse.Namespace, jobs: list[dict], extra_meta: dict[str, str]) -> None:
    """Simulate and write every job (and the validation manifest), one stdout line each."""
    manifest = None
    if args.validation:
        manifest = (args.out_dir / "manifest.jsonl").open("w", encoding="utf-8")
    for job in jobs:
        path, passage = _write_passage(args, job, extra_meta)
        if manifest is not None:
            manifest.write(json.dumps(_truth_record(path.name, passage)) + "\n")
        print(
            f"{path}\t{passage.train}\t{job['speed_mps']:.2f} m/s\t{passage.n_axles} axles\t"
            f"max {passage.disp_mm.max():.3f} mm"
        )
    if manifest is not None:
        manifest.close()
    if args.fmt == "npy":
        print(
            f"crossmon simulate: note: a .npy file carries no sample rate; analyse it with "
            f"--fs-hz {args.fs_hz:g}",
            file=sys.stderr,
        )


def _write_passage(
    args: argparse.Namespace, job: dict, extra_meta: dict[str, str]
) -> tuple[Path, SyntheticPassage]:
    """Simulate one job and write its passage file (and its truth CSV with ``--truth``)."""
    from app.processing import synthetic as syn

    train, speed, seed = job["train"], job["speed_mps"], job["seed"]
    passage = syn.simulate_passage(fs_hz=args.fs_hz, cars=args.cars, **job)
    meta = dict(extra_meta)
    if args.labelled:
        meta.update(syn.labelled_metadata(passage))
    data = syn.passage_file_bytes(
        passage,
        fmt=args.fmt,
        gz=args.gzip,
        metadata=meta or None,
        unit=args.unit,
        time_column=args.time_column,
    )
    path = (
        args.out if args.out is not None else args.out_dir / _passage_name(args, train, speed, seed)
    )
    path.write_bytes(data)
    if args.truth:
        path.with_name(_truth_name(path.name, args.fmt)).write_bytes(syn.truth_csv_bytes(passage))
    return path, passage


def _passage_name(args: argparse.Namespace, train: str, speed_mps: float, seed: int) -> str:
    """File name in ``--out-dir``: train, speed (m/s, 0.01) and seed, format suffix, .gz."""
    return f"{train}_{speed_mps:.2f}mps_s{seed}{_EXT[args.fmt]}" + (".gz" if args.gzip else "")


def _truth_name(name: str, fmt: str) -> str:
    """``<stem>.truth.csv`` beside a passage file: ``.gz`` then the format suffix removed."""
    stem = name
    for suffix in (".gz", _EXT[fmt]):
        stem = stem.removesuffix(suffix)
    return stem + ".truth.csv"


def _truth_record(name: str, passage: object) -> dict:
    """One manifest line: the file, its parameters and its true values."""
    import dataclasses

    from app.processing import synthetic as syn

    assert isinstance(passage, syn.SyntheticPassage)
    return {
        "file": name,
        "train_type": passage.train,
        "speed_mps": passage.speed_mps,
        "fs_hz": passage.fs_hz,
        "seed": passage.seed,
        "track": dataclasses.asdict(passage.track),
        "noise": dataclasses.asdict(passage.noise) if passage.noise is not None else None,
        "n_axles": passage.n_axles,
        "axle_times_s": [round(float(t), 6) for t in passage.axle_times_s],
        "bogie_times_s": [round(float(t), 6) for t in passage.bogie_times_s],
        "true_axle_max_disp_mm": [round(float(d), 6) for d in passage.true_axle_max_disp_mm],
        "mean_true_axle_max_disp_mm": round(passage.mean_true_axle_max_disp_mm, 6),
        "true_max_disp_mm": round(float(passage.disp_mm.max()), 6),
        "true_band_rms_mm": round(syn.band_rms_mm(passage), 6),
        "wakeup_end_s": passage.wakeup_end_s,
    }
