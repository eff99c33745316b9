"""Equality check for refactors of ``crossmon simulate`` and of the passage and trend figures.

    PYTHONPATH=. python bench/check_cli_figures_equal.py --save /tmp/cmdweb_ref.json     # before
    PYTHONPATH=. python bench/check_cli_figures_equal.py --compare /tmp/cmdweb_ref.json  # after

CLI part: ``app.cli.main(["simulate", ...])`` is run in-process (one case also through
``python -m app.cli`` in a subprocess) for option combinations covering every branch of
``app.commands.simulate.run``: every train type and ``mix``, every format with and without
gzip, unit, time column, labels, extra metadata, truth files, noise on/off and every
corruption switch, geometry and track options, counts with drawn speeds, the spec mixes
(vary-track, wake-up/missing/reverse shares, realistic speeds, per-spec overrides), the
validation set with its manifest, the calibration print, every error exit (run's and
argparse's) and a few uncaught exceptions (recorded by type and message). Each case records
the exit code, stdout, stderr (the temp directory replaced by ``<TMP>``), the parsed
namespace (``_run`` by its qualified name), every directory created and the SHA-256 of every
file written. ``--help`` of ``crossmon simulate`` and of ``crossmon`` are recorded at
``COLUMNS=100``.

Masked: only the ``--calibration`` timing ``time_s_per_passage.simulate_s`` (replaced by 0).
Files are hashed as written: ``np.savez`` members carry the fixed zip date 1980-01-01 (Python's
``ZipInfo`` default) and gzip is written with mtime 0, so no file embeds a wall-clock time.

Figure part: ``build_passage_figure`` on results of ``analyse_passage`` for synthetic
passages (ok, wake-up transient, rejected, low sample rate, with the title given) and on
variants of one result (no at-rest mask, axles, bogies, band signal or band RMS; flat
displacement; no band key in params; transient 0), and ``trend_figure`` on
``trend_frame``/``daily_stats``/``project_limit`` outputs (empty trend, with and without
train types, daily None/empty, limit/warning/reference None and NaN, projections: fitted,
none, not rising, within and beyond 180 days, before the last passage; x_range). Each
records ``fig.to_json()`` and ``figures.to_json(fig)``; nothing is masked (no uid appears).

Exact comparison (string/int equality); exit status 1 on any difference.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ["COLUMNS"] = "100"  # argparse wraps --help at the terminal width

import numpy as np
import pandas as pd

SMALL = ["--cars", "2"]

CLI_CASES: dict[str, list[str]] = {
    # errors of run
    "err_count0": ["--count", "0", "--out-dir", "{tmp}/d"],
    "err_count_out": ["--count", "2", "--out", "{tmp}/a.csv"],
    "err_no_out": [],
    "err_train": ["--train", "TGV", "--out", "{tmp}/a.csv"],
    "err_meta_nosep": ["--meta", "crossing", "--out-dir", "{tmp}/d"],
    "err_meta_nokey": ["--meta", " =x", "--out", "{tmp}/a.csv"],
    "err_validation_out": ["--validation", "--out", "{tmp}/a.csv"],
    # errors of argparse
    "err_pad_choice": ["--pad", "hard", "--out", "{tmp}/a.csv"],
    "err_count_type": ["--count", "two", "--out", "{tmp}/a.csv"],
    "err_unknown_opt": ["--colour", "red", "--out", "{tmp}/a.csv"],
    # exceptions (uncaught: recorded by type and message), before and after the directory
    "exc_seed": ["--seed", "-1", "--out-dir", "{tmp}/d"],
    "exc_speed": [*SMALL, "--speed-mps", "-3", "--out-dir", "{tmp}/d"],
    "exc_npy_mps2": [*SMALL, "--format", "npy", "--unit", "mps2", "--out-dir", "{tmp}/d"],
    "exc_meta_contradicts": [*SMALL, "--labelled", "--meta", "train_type=X31", "--out", "{tmp}/a"],
    "exc_voids": [*SMALL, "--voided-sleepers", "12", "--out-dir", "{tmp}/d"],
    "exc_missing": [*SMALL, "--count", "2", "--missing-bogies", "20", "--out-dir", "{tmp}/d"],
    "exc_validation_missing": [
        "--validation",
        "--count",
        "2",
        "--missing-bogies",
        "30",
        "--out-dir",
        "{tmp}/d",
    ],
    # one passage, formats
    "default_out": ["--out", "{tmp}/a.csv"],
    "csv_small": [*SMALL, "--out", "{tmp}/a.csv"],
    "csv_gz_truth": [*SMALL, "--gzip", "--truth", "--out-dir", "{tmp}/d"],
    "tsv": [*SMALL, "--format", "tsv", "--out-dir", "{tmp}/d", "--truth"],
    "tsv_gz": [*SMALL, "--format", "tsv", "--gzip", "--out-dir", "{tmp}/d"],
    "npy": [*SMALL, "--format", "npy", "--out-dir", "{tmp}/d", "--truth"],
    "npy_gz": [*SMALL, "--format", "npy", "--gzip", "--out-dir", "{tmp}/d", "--truth"],
    "npz": [*SMALL, "--format", "npz", "--out-dir", "{tmp}/d", "--labelled"],
    "npz_gz": [*SMALL, "--format", "npz", "--gzip", "--out", "{tmp}/x.npz.gz", "--truth"],
    "unit_time_labels_meta": [
        *SMALL,
        "--unit",
        "mps2",
        "--time-column",
        "--labelled",
        "--meta",
        "Crossing = HOR-22A",
        "--meta",
        "recorded_at=2017-10-02T08:14:00Z",
        "--meta",
        "empty=",
        "--out",
        "{tmp}/m.csv",
    ],
    "out_and_out_dir": [*SMALL, "--out", "{tmp}/o.csv", "--out-dir", "{tmp}/nested/deep"],
    "truth_odd_name": [*SMALL, "--truth", "--out", "{tmp}/odd.name.gz.csv"],
    # noise switches (noise None only when all are off)
    "no_noise": [*SMALL, "--no-noise", "--out", "{tmp}/a.csv"],
    "no_noise_wakeup": [*SMALL, "--no-noise", "--wakeup", "--out", "{tmp}/a.csv"],
    "no_noise_bias": [*SMALL, "--no-noise", "--bias-g", "0.1", "--out", "{tmp}/a.csv"],
    "no_noise_clip": [*SMALL, "--no-noise", "--clip-g", "5", "--out", "{tmp}/a.csv"],
    "no_noise_quant": [*SMALL, "--no-noise", "--quantise-bits", "12", "--out", "{tmp}/a.csv"],
    "noise_all": [
        *SMALL,
        "--noise-ratio",
        "0.5",
        "--bias-g",
        "-0.2",
        "--wakeup",
        "--clip-g",
        "20",
        "--quantise-bits",
        "16",
        "--out",
        "{tmp}/a.csv",
    ],
    # track and geometry
    "geometry_A": [*SMALL, "--geometry", "A", "--pad", "soft", "--out", "{tmp}/a.csv"],
    "geometry_B_factor": [
        *SMALL,
        "--geometry",
        "B",
        "--geometry-factor",
        "1.4",
        "--irregularity-mm",
        "0.2",
        "--out",
        "{tmp}/a.csv",
    ],
    "track_all": [
        *SMALL,
        "--ballast",
        "12",
        "--pad",
        "stiff",
        "--direction",
        "trailing",
        "--voided-sleepers",
        "2",
        "--void-gap-mm",
        "1.5",
        "--crossing-seed",
        "3",
        "--geometry-factor",
        "0.9",
        "--out",
        "{tmp}/a.csv",
    ],
    "missing_fs_load_reverse": [
        *SMALL,
        "--missing-bogies",
        "1",
        "--fs-hz",
        "10000",
        "--load-spread",
        "0.05",
        "--reverse",
        "--speed-mps",
        "31.234",
        "--seed",
        "9",
        "--out",
        "{tmp}/a.csv",
    ],
    # train types and counts (plain loop)
    "train_X31": ["--train", "X31", *SMALL, "--out", "{tmp}/a.csv"],
    "train_freight": ["--train", "freight", *SMALL, "--out", "{tmp}/a.csv"],
    "train_regional": ["--train", "regional", "--out", "{tmp}/a.csv"],
    "train_freight_y25": ["--train", "freight_y25", *SMALL, "--out", "{tmp}/a.csv"],
    "mix_one": ["--train", "mix", *SMALL, "--seed", "4", "--out", "{tmp}/a.csv"],
    "mix_count": ["--train", "mix", *SMALL, "--count", "4", "--seed", "7", "--out-dir", "{tmp}/d"],
    "count_speed": [*SMALL, "--count", "2", "--speed-mps", "25", "--out-dir", "{tmp}/d"],
    "count_x2_truth_gz": [
        *SMALL,
        "--count",
        "2",
        "--seed",
        "3",
        "--truth",
        "--gzip",
        "--format",
        "npy",
        "--out-dir",
        "{tmp}/d",
    ],
    # spec mixes
    "vary_track": [
        "--train",
        "mix",
        *SMALL,
        "--count",
        "3",
        "--vary-track",
        "--out-dir",
        "{tmp}/d",
    ],
    "wakeup_share_x2": [*SMALL, "--count", "3", "--wakeup-share", "0.6", "--out-dir", "{tmp}/d"],
    "missing_share_no_noise": [
        *SMALL,
        "--count",
        "3",
        "--missing-share",
        "0.7",
        "--no-noise",
        "--seed",
        "2",
        "--out-dir",
        "{tmp}/d",
    ],
    "reverse_share_overrides": [
        "--train",
        "freight",
        *SMALL,
        "--count",
        "3",
        "--reverse-share",
        "0.5",
        "--speed-mps",
        "22.225",
        "--missing-bogies",
        "1",
        "--load-spread",
        "0.02",
        "--reverse",
        "--out-dir",
        "{tmp}/d",
    ],
    "realistic_speeds": [
        "--train",
        "mix",
        *SMALL,
        "--count",
        "4",
        "--speed-profile",
        "realistic",
        "--seed",
        "5",
        "--labelled",
        "--out-dir",
        "{tmp}/d",
    ],
    "realistic_one_out": [*SMALL, "--speed-profile", "realistic", "--out", "{tmp}/a.csv"],
    # validation set
    "validation": ["--validation", "--count", "3", "--seed", "1", "--out-dir", "{tmp}/d"],
    "validation_truth_labels": [
        "--validation",
        "--count",
        "2",
        "--seed",
        "8",
        "--truth",
        "--labelled",
        "--no-noise",
        "--format",
        "npz",
        "--gzip",
        "--out-dir",
        "{tmp}/d",
    ],
    "calibration": ["--calibration"],
}


# ------------------------------------------------------------------------------------ CLI


def _file_digest(path: Path) -> str:
    return _sha(path.read_bytes())


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _tree(root: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        out[rel] = "<dir>" if p.is_dir() else _file_digest(p)
    return out


def _namespace(argv: list[str], tmp: str) -> str:
    from app.cli import build_parser

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            ns = build_parser().parse_args(argv)
    except SystemExit as e:
        return f"SystemExit({e.code}): {err.getvalue()}".replace(tmp, "<TMP>")
    items = {
        k: (f"{v.__module__}.{v.__qualname__}" if callable(v) else repr(v))
        for k, v in sorted(vars(ns).items())
    }
    return json.dumps(items).replace(tmp, "<TMP>")


def _run_main(argv: list[str]) -> tuple[int | str, str, str]:
    from app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except Exception as e:  # the console script would exit 1 with this traceback
            code = f"{type(e).__name__}: {e}"
    return code, out.getvalue(), err.getvalue()


def _mask_calibration(stdout: str) -> str:
    if not stdout.strip():
        return stdout
    d = json.loads(stdout)
    d["time_s_per_passage"]["simulate_s"] = 0
    return json.dumps(d, indent=2)


def cli_records() -> dict[str, Any]:
    """Every CLI case: exit code, stdout, stderr, namespace and written files."""
    rec: dict[str, Any] = {}
    for name, argv in (("help_simulate", ["simulate", "--help"]), ("help_top", ["--help"])):
        code, out, err = _run_main(argv)
        rec[name] = {"code": code, "stdout": out, "stderr": err}
    for name, template in CLI_CASES.items():
        tmp = tempfile.mkdtemp(prefix="cmdweb_bench_")
        try:
            argv = ["simulate", *(a.replace("{tmp}", tmp) for a in template)]
            code, out, err = _run_main(argv)
            if name == "calibration":
                out = _mask_calibration(out)
            rec[f"cli_{name}"] = {
                "code": code,
                "stdout": out.replace(tmp, "<TMP>"),
                "stderr": err.replace(tmp, "<TMP>"),
                "namespace": _namespace(argv, tmp),
                "files": _tree(Path(tmp)),
            }
        finally:
            shutil.rmtree(tmp)
    tmp = tempfile.mkdtemp(prefix="cmdweb_bench_")
    try:
        argv = ["simulate", *SMALL, "--no-noise", "--truth", "--out-dir", f"{tmp}/d"]
        env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH", "."))
        p = subprocess.run(
            [sys.executable, "-m", "app.cli", *argv],
            capture_output=True,
            text=True,
            env=env,
            cwd=tmp,  # -m puts the working directory first: PYTHONPATH must choose the code
        )
        rec["subprocess_csv_truth"] = {
            "code": p.returncode,
            "stdout": p.stdout.replace(tmp, "<TMP>"),
            "stderr": p.stderr.replace(tmp, "<TMP>"),
            "files": _tree(Path(tmp)),
        }
    finally:
        shutil.rmtree(tmp)
    return rec


# -------------------------------------------------------------------------------- figures


@dataclasses.dataclass
class _Samples:
    acc_g: np.ndarray  # g
    fs_hz: float


def _passage_results() -> dict[str, tuple[Any, np.ndarray, str | None]]:
    """(result, acc_g, title) of synthetic passages and of variants of one result."""
    from app.processing import synthetic as syn
    from app.processing.passage_file import Recording
    from app.processing.pipeline import analyse_passage

    def analysed(p: Any, speed: float | None = None) -> tuple[Any, np.ndarray]:
        """(result, acc_g) of anything with ``acc_g`` (g) and ``fs_hz`` (Hz)."""
        rec = Recording(acc_g=np.asarray(p.acc_g, dtype=float), fs_hz=p.fs_hz, format="csv")
        return analyse_passage(rec, speed_mps=speed), rec.acc_g

    ok, acc = analysed(syn.simulate_passage("X2", 44.0, noise=syn.NoiseParams(), seed=1, cars=2))
    wake, acc_w = analysed(
        syn.simulate_passage("regional", 35.0, noise=syn.NoiseParams(wakeup=True), seed=2, cars=2),
        speed=35.0,
    )
    low, acc_l = analysed(
        syn.simulate_passage("freight", 24.0, noise=syn.NoiseParams(), seed=3, cars=1, fs_hz=2000.0)
    )
    rng = np.random.default_rng(0)
    noise_only = rng.normal(0.0, 0.001, 40000)
    rejected, acc_r = analysed(_Samples(noise_only, 20000.0))
    replace = dataclasses.replace
    disp = ok.displacement_mm
    params_no_band = {k: v for k, v in ok.params.items() if k != "band_wavelengths_m"}
    out: dict[str, tuple[Any, np.ndarray, str | None]] = {
        "ok": (ok, acc, None),
        "ok_title": (ok, acc, "Passage 12 · given title"),
        "ok_list_acc": (ok, list(acc[:30000]), None),  # type: ignore[dict-item]
        "wakeup": (wake, acc_w, None),
        "low_fs": (low, acc_l, None),
        "rejected": (rejected, acc_r, None),
        "rejected_title": (rejected, acc_r, "rejected, titled"),
        "no_at_rest": (replace(ok, at_rest=None), acc, None),
        "at_rest_none_true": (replace(ok, at_rest=np.zeros(disp.size, bool)), acc, None),
        "at_rest_all": (replace(ok, at_rest=np.ones(disp.size, bool)), acc, None),
        "no_axles": (replace(ok, axles=[]), acc, None),
        "no_bogies": (replace(ok, bogies=[]), acc, None),
        "no_band": (replace(ok, band_disp_mm=None, band_rms_mm=None), acc, None),
        "flat_disp": (replace(ok, displacement_mm=np.zeros_like(disp)), acc, None),
        "no_band_key": (replace(ok, params=params_no_band), acc, None),
        "transient_zero": (replace(wake, transient_end_s=0.0), acc_w, None),
        "no_disp_ok": (replace(ok, displacement_mm=None), acc, None),
        "bare_ok_title": (
            replace(ok, speed_mps=None, train_type="X2", max_disp_mm=None, cutoff_hz=None),
            acc,
            None,
        ),
    }
    return out


def _trend_inputs() -> dict[str, dict[str, Any]]:
    """Keyword arguments of ``trend_figure`` covering its branches."""
    from app.monitoring.forecast import LimitProjection, project_limit
    from app.monitoring.trends import daily_stats, trend_frame

    rng = np.random.default_rng(3)
    n = 300
    t0 = pd.Timestamp("2024-01-01", tz="UTC")
    at = t0 + pd.to_timedelta(np.sort(rng.uniform(0, 45 * 86400, n)), unit="s")
    values = 1.0 + 0.02 * (at - t0).total_seconds().to_numpy() / 86400 + rng.normal(0, 0.1, n)
    values[::37] = np.nan
    tf = trend_frame(pd.Series(at), values, 25)
    types = np.array(["X2", "X31", "freight", None], dtype=object)[rng.integers(0, 4, tf.shape[0])]
    tf_types = tf.copy()
    tf_types["train_type"] = types
    daily = daily_stats(tf["recorded_at"], tf["value"].to_numpy())
    empty_daily = daily.iloc[:0]
    proj = project_limit(
        tf["recorded_at"], tf["value"].to_numpy(), 3.0, now=tf["recorded_at"].iloc[-1], daily=daily
    )
    last = tf["recorded_at"].max()

    def lp(date: pd.Timestamp | None, slope: float = 0.02, level: float = 1.9) -> LimitProjection:
        return LimitProjection(
            slope_mm_per_day=slope,
            slope_low_mm_per_day=slope / 2,
            slope_high_mm_per_day=slope * 2,
            level_now_mm=level,
            limit_mm=3.0,
            date=date,
            date_earliest=None,
            date_latest=None,
            n_days=30,
            confidence=0.9,
            now=last,
        )

    base = {"title": "Max displacement — HOR-22A", "y_title": "mm", "value_name": "max disp"}
    empty = trend_frame(pd.Series([], dtype="datetime64[ns, UTC]"), np.array([]), 25)
    wide = (t0 - pd.Timedelta(days=5), last + pd.Timedelta(days=10))
    return {
        "empty": {**base, "trend": empty, "window": 25},
        "empty_with_lines": {**base, "trend": empty, "window": 5, "limit": 3.0, "daily": None},
        "plain": {**base, "trend": tf, "window": 25},
        "types_daily": {**base, "trend": tf_types, "window": 10, "daily": daily},
        "daily_empty": {**base, "trend": tf_types, "window": 25, "daily": empty_daily},
        "max_disp": {
            **base,
            "trend": tf_types,
            "window": 25,
            "daily": daily,
            "limit": 3.0,
            "warning": 2.4,
            "projection": proj,
            "limit_name": "limit",
        },
        "band_rms": {
            **base,
            "trend": tf,
            "window": 25,
            "daily": daily,
            "reference": 0.0451,
            "reference_name": "1.5× baseline",
            "limit": 0.0602,
            "limit_name": "2× baseline",
        },
        "nan_lines": {**base, "trend": tf, "window": 25, "limit": float("nan"), "warning": np.inf},
        "reference_only": {**base, "trend": tf, "window": 25, "reference": 1.23456789},
        "proj_none_date": {**base, "trend": tf, "window": 25, "projection": lp(None), "limit": 3.0},
        "proj_within": {
            **base,
            "trend": tf,
            "window": 25,
            "projection": lp(last + pd.Timedelta(days=40)),
        },
        "proj_beyond": {
            **base,
            "trend": tf,
            "window": 25,
            "projection": lp(last + pd.Timedelta(days=400), slope=0.001),
            "limit": 3.0,
        },
        "proj_before": {
            **base,
            "trend": tf,
            "window": 25,
            "projection": lp(last - pd.Timedelta(days=2), level=3.2),
        },
        "x_range": {
            **base,
            "trend": tf_types,
            "window": 25,
            "daily": daily,
            "limit": 3.0,
            "warning": 2.4,
            "x_range": wide,
            "projection": lp(last + pd.Timedelta(days=20)),
        },
        "x_range_short": {
            **base,
            "trend": tf,
            "window": 25,
            "x_range": (t0, t0 + pd.Timedelta(days=3)),
            "projection": lp(last + pd.Timedelta(days=20)),
            "limit": 3.0,
        },
    }


def figure_records() -> dict[str, Any]:
    """``fig.to_json()`` and the dashboard JSON of every figure case."""
    from app.web import figures
    from app.web.passage_figure import build_passage_figure

    rec: dict[str, Any] = {}
    for name, (result, acc_g, title) in _passage_results().items():
        fig = build_passage_figure(result, acc_g, title=title)
        rec[f"passage_{name}"] = {"to_json": fig.to_json(), "dashboard": figures.to_json(fig)}
    for name, kw in _trend_inputs().items():
        fig = figures.trend_figure(**kw)
        rec[f"trend_{name}"] = {"to_json": fig.to_json(), "dashboard": figures.to_json(fig)}
    return rec


# ----------------------------------------------------------------------------------- main


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--compare", type=Path)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rec = {**cli_records(), **figure_records()}
    elapsed = time.perf_counter() - t0
    n_files = sum(len(r.get("files", {})) for r in rec.values())
    import app.commands.simulate

    print(f"code under test: {Path(app.commands.simulate.__file__).parent.parent.parent}")
    print(f"{len(rec)} cases ({n_files} files written) in {elapsed:.1f} s")
    if args.save:
        args.save.write_text(json.dumps(rec, sort_keys=True), encoding="utf-8")
        print(f"saved {args.save}")
        return 0
    ref = json.loads(args.compare.read_text(encoding="utf-8"))
    diffs = 0
    for name in sorted(set(ref) | set(rec)):
        if name not in rec or name not in ref:
            print(f"DIFF {name}: only in {'reference' if name in ref else 'this run'}")
            diffs += 1
            continue
        for field in sorted(set(ref[name]) | set(rec[name])):
            if ref[name].get(field) != rec[name].get(field):
                print(f"DIFF {name}.{field}")
                diffs += 1
    print(f"{len(rec)} cases compared, {diffs} differences")
    print("IDENTICAL" if diffs == 0 else "DIFFERENT")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
