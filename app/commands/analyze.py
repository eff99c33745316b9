"""``crossmon analyze FILE...``: displacement, axles and indicators of passage files.

One JSON object per input file and line with ``--json``, a readable summary otherwise.
A file that cannot be read gives one line on stderr naming it (and, with ``--json``, a line
with ``status`` "rejected", ``reject_reason`` "file refused: ..." and its ``error_code``); an
output that cannot be written gives one line on stderr naming it; the other files are still
analysed and the exit status is 1. A passage rejected by screening is a result, not an error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

NAME = "analyze"
HELP = "Analyse passage files: sleeper displacement, axles, bogies and indicators."

# Keys every JSON line starts with (issue 2 point 9, issue 4 point 4); the rest follow.
JSON_KEYS = (
    "file",
    "status",
    "reject_reason",
    "fs_hz",
    "duration_s",
    "peak_acc_g",
    "speed_mps",
    "speed_source",
    "speed_uncertainty_mps",
    "train_type",
    "train_subtype",
    "similarity",
    "cutoff_hz",
    "axles",
    "bogies",
    "max_disp_mm",
    "mean_axle_max_disp_mm",
    "last_bogie_max_disp_mm",
    "band_rms_mm",
    "long_wave_energy_share",
    "quasi_static_max_disp_mm",
    "flags",
    "algorithm_version",
)


def _positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _beta_prior(text: str) -> tuple[float, float]:
    """argparse type: ``MEAN,STD`` of the basin beta, 1/m, both finite and > 0."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected MEAN,STD (two numbers), got {text!r}")
    try:
        mean, std = (_positive(x.strip()) for x in parts)
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"MEAN,STD {text!r}: {err}") from None
    return mean, std


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="passage files (any format)")
    parser.add_argument(
        "--fs-hz",
        type=_positive,
        default=None,
        metavar="HZ",
        help="sample rate when the file does not say, Hz",
    )
    parser.add_argument(
        "--speed-mps",
        type=_positive,
        default=None,
        metavar="V",
        help="known train speed, m/s (else identified or estimated)",
    )
    parser.add_argument(
        "--references",
        metavar="DIR",
        default=None,
        help="directory of labelled passage files (train_type, speed_mps) for identification",
    )
    parser.add_argument(
        "--beta-prior",
        type=_beta_prior,
        default=None,
        metavar="MEAN,STD",
        help="basin stiffness beta known from earlier passages, 1/m (e.g. 0.9,0.05); "
        "recorded in params.basin_beta_prior",
    )
    parser.add_argument(
        "--max-duration-s",
        type=_positive,
        default=None,
        metavar="S",
        help="longest recording accepted, s (default 120)",
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per file and line")
    parser.add_argument(
        "--displacement-out",
        metavar="PATH",
        default=None,
        help="CSV t_s,disp_mm (a file for one input, a directory for several)",
    )
    parser.add_argument(
        "--plot",
        metavar="PATH",
        default=None,
        help="self-contained plotly HTML (a file for one input, a directory for several)",
    )


def _err(msg: str) -> None:
    """One line on stderr (newlines in messages folded)."""
    print(f"crossmon analyze: {' '.join(str(msg).split())}", file=sys.stderr)


def _json_line(file: str, result: Any) -> str:
    data = result.to_json()
    data["file"] = file
    ordered = {k: data.get(k) for k in JSON_KEYS}
    ordered.update({k: v for k, v in data.items() if k not in ordered})
    return json.dumps(ordered, allow_nan=False)


def _unreadable_json_line(file: str, err: Any) -> str:
    """The JSON line of a file that could not be read: every key, the reason and its code."""
    from app.processing.pipeline import ALGORITHM_VERSION

    data: dict[str, Any] = {k: None for k in JSON_KEYS}
    data.update(
        file=file,
        status="rejected",
        reject_reason=f"file refused: {' '.join(str(err).split())}",
        error_code=getattr(err, "code", "unreadable"),
        axles=[],
        bogies=[],
        flags=["file_refused"],
        algorithm_version=ALGORITHM_VERSION,
    )
    return json.dumps(data, allow_nan=False)


def _fmt(x: float | None, spec: str, unit: str = "") -> str:
    return "-" if x is None else f"{x:{spec}}{unit}"


def summary(file: str, r: Any) -> str:
    """Readable multi-line summary of one result."""
    head = f"{file}: {r.status}  {r.duration_s:.2f} s at {r.fs_hz:g} Hz  peak {r.peak_acc_g:.1f} g"
    if r.status != "ok":
        lines = [head, f"  rejected: {r.reject_reason}"]
    else:
        unc = "" if r.speed_uncertainty_mps is None else f" ± {r.speed_uncertainty_mps:.2f}"
        train = r.train_type or "-"
        if r.train_subtype:
            train += f" ({r.train_subtype})"
        if r.similarity is not None:
            train += f", similarity {r.similarity:.2f}"
        band = r.params.get("band_wavelengths_m", [0.1, 1.0])
        share = r.long_wave_energy_share
        share_pct = None if share is None else 100 * share
        lines = [
            head,
            f"  speed {r.speed_mps:.2f}{unc} m/s ({r.speed_source})   train {train}   "
            f"cut-off {_fmt(r.cutoff_hz, '.3f', ' Hz')}",
            f"  {len(r.axles)} axles, {len(r.bogies)} bogies   max {_fmt(r.max_disp_mm, '.3f')} mm"
            f"   mean axle max {_fmt(r.mean_axle_max_disp_mm, '.3f')} mm"
            f"   last bogie {_fmt(r.last_bogie_max_disp_mm, '.3f')} mm",
            f"  band RMS ({band[0]:g}-{band[1]:g} m) {_fmt(r.band_rms_mm, '.4f')} mm"
            f"   energy > {r.params.get('long_wave_m', 0.5):g} m "
            f"{_fmt(share_pct, '.1f')} %"
            f"   quasi-static max {_fmt(r.quasi_static_max_disp_mm, '.3f')} mm",
        ]
    if r.flags:
        lines.append(f"  flags: {', '.join(r.flags)}")
    lines.append(f"  algorithm {r.algorithm_version}")
    return "\n".join(lines)


def _out_paths(base: str | None, files: list[str], suffix: str) -> dict[str, Path]:
    """Output path per input: ``base`` itself for one input, ``base/<name><suffix>`` for several."""
    if base is None:
        return {}
    if len(files) == 1:
        return {files[0]: Path(base)}
    root = Path(base)
    root.mkdir(parents=True, exist_ok=True)
    used: set[str] = set()
    out: dict[str, Path] = {}
    for f in files:
        name = Path(f).name + suffix
        k = 2
        while name in used:  # same file name from two directories
            name = f"{Path(f).name}-{k}{suffix}"
            k += 1
        used.add(name)
        out[f] = root / name
    return out


def write_displacement_csv(path: Path, result: Any) -> None:
    """CSV ``t_s,disp_mm`` (t from the first recorded sample, after the transient cut)."""
    import numpy as np

    disp = result.displacement_mm
    t0 = result.duration_s - disp.size / result.fs_hz
    t = t0 + np.arange(disp.size) / result.fs_hz
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8", newline="") as fh:
        fh.write("t_s,disp_mm\n")
        np.savetxt(fh, np.column_stack([t, disp]), fmt=("%.6f", "%.6f"), delimiter=",")


def run(args: argparse.Namespace) -> int:
    from app.processing.passage_file import PassageFileError, read_passage
    from app.processing.pipeline import ProcessingParams, analyse_passage

    params = ProcessingParams()
    if args.max_duration_s is not None:
        params = dataclasses.replace(params, max_duration_s=args.max_duration_s)
    status = 0
    references = None
    if args.references:
        try:
            from app.processing import identification
        except ImportError:
            _err(f"{args.references}: train identification is not available in this build")
            return 2
        try:
            references = identification.load_reference_dir(args.references, fs_hz=args.fs_hz)
        except (identification.ReferenceError, OSError) as err:
            _err(f"{args.references}: no usable references: {err}")
            return 2
        for name, why in getattr(references, "skipped", []):
            _err(f"{args.references}: {name}: skipped ({why})")

    try:
        disp_paths = _out_paths(args.displacement_out, args.files, ".disp.csv")
        plot_paths = _out_paths(args.plot, args.files, ".html")
    except OSError as err:
        _err(f"{err.filename}: cannot create the output directory: {err.strerror or err}")
        return 2
    for file in args.files:
        try:
            # the file's bytes are not kept through the analysis (a 120 s .npz is 19 MB)
            rec = read_passage(
                Path(file).read_bytes(), fs_hz=args.fs_hz, max_duration_s=params.max_duration_s
            )
        except (OSError, PassageFileError) as err:
            why = f"cannot read: {err.strerror or err}" if isinstance(err, OSError) else err
            _err(f"{file}: {why}")
            if args.json:
                print(_unreadable_json_line(file, why), flush=True)
            status = 1
            continue
        result = analyse_passage(
            rec,
            speed_mps=args.speed_mps,
            references=references,
            params=params,
            beta_prior=args.beta_prior,
        )
        if args.json:
            print(_json_line(file, result), flush=True)
        else:
            print(summary(file, result), flush=True)
        try:
            _write_outputs(file, result, rec.acc_g, disp_paths.get(file), plot_paths.get(file))
        except OSError as err:
            _err(f"{file}: cannot write {err.filename or ''}: {err.strerror or err}")
            status = 1
    return status


def _write_outputs(
    file: str, result: Any, acc_g: Any, disp_path: Path | None, plot_path: Path | None
) -> None:
    """The displacement CSV and the plot of one result, where asked for (OSError if a path
    cannot be written)."""
    if disp_path is not None:
        if result.displacement_mm is None:
            _err(f"{file}: rejected ({result.reject_reason}): no displacement written")
        else:
            write_displacement_csv(disp_path, result)
    if plot_path is not None:
        from app.web.passage_figure import build_passage_figure, write_passage_html

        fig = build_passage_figure(result, acc_g, title=None)
        fig.update_layout(title_text=f"{Path(file).name}: {fig.layout.title.text}")
        plot_path.parent.mkdir(parents=True, exist_ok=True)
        write_passage_html(fig, plot_path)
