"""``crossmon identify FILE... --references DIR``: train type and speed only (paper section 5)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

NAME = "identify"
HELP = "Identify train type and speed of passage files against labelled reference passages."


def _classes(spec: list[str] | None) -> dict[str, str] | None:
    """``["X2/X31=X2,X31", "freight=freight"]`` -> ``{"X2": "X2/X31", ...}``."""
    if spec is None:
        return None
    out: dict[str, str] = {}
    for item in spec:
        name, sep, members = item.partition("=")
        if not sep or not name.strip() or not members.strip():
            raise ValueError(f"--class expects CLASS=TYPE[,TYPE...], got {item!r}")
        for m in members.split(","):
            if m.strip():
                out[m.strip()] = name.strip()
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="passage files to identify")
    parser.add_argument(
        "--references",
        required=True,
        metavar="DIR",
        help="directory of labelled passage files (train_type and speed_mps metadata)",
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument(
        "--fs-hz", type=float, default=None, help="sampling rate for files that do not state it, Hz"
    )
    parser.add_argument(
        "--class",
        dest="classes",
        action="append",
        metavar="CLASS=TYPE,TYPE",
        help="group train types into a class identified together (repeatable; default "
        "X2/X31=X2,X31 as in the paper)",
    )
    parser.add_argument(
        "--separate-subtypes",
        choices=("auto", "yes", "no"),
        default="auto",
        help="tell subtypes of a class apart at --subtype-threshold: auto decides from the "
        "references (leave-one-out), default auto",
    )
    parser.add_argument(
        "--subtype-rule",
        choices=("similarity", "wheelbase"),
        default="similarity",
        help="separate subtypes by --subtype-threshold (paper, default) or by the only member "
        "whose wheelbase matches the wheel impacts",
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=0.80,
        help="similarity that identifies a class (default 0.80)",
    )
    parser.add_argument(
        "--subtype-threshold",
        type=float,
        default=0.95,
        help="similarity that separates subtypes (default 0.95)",
    )
    parser.add_argument(
        "--speed-range",
        type=float,
        nargs=3,
        default=(20.0, 60.0, 0.1),
        metavar=("MIN", "MAX", "STEP"),
        help="speed grid, m/s (default 20 60 0.1)",
    )
    parser.add_argument(
        "--no-transient-cut",
        action="store_true",
        help="do not cut the wake-up transient found by screening",
    )


def run(args: argparse.Namespace) -> int:
    from app.processing import identification as ident
    from app.processing.passage_file import PassageFileError, read_passage

    try:
        classes = _classes(args.classes)
    except ValueError as err:
        print(f"crossmon identify: {err}", file=sys.stderr)
        return 2
    lo, hi, step = args.speed_range
    params = ident.IdentificationParams(
        speed_min_mps=lo,
        speed_max_mps=hi,
        speed_step_mps=step,
        type_threshold=args.threshold,
        subtype_threshold=args.subtype_threshold,
        subtype_rule=args.subtype_rule,
    )
    sep = {"auto": None, "yes": True, "no": False}[args.separate_subtypes]
    try:
        refs = ident.load_reference_dir(
            args.references,
            classes=classes,
            params=params,
            fs_hz=args.fs_hz,
            separate_subtypes=sep,
            cut_transients=not args.no_transient_cut,
        )
    except ident.ReferenceError as err:
        print(f"crossmon identify: references: {err}", file=sys.stderr)
        return 2

    results: list[dict[str, Any]] = []
    status = 0
    for name in args.files:
        entry: dict[str, Any] = {"file": name}
        try:
            rec = read_passage(Path(name).read_bytes(), fs_hz=args.fs_hz)
            start = 0 if args.no_transient_cut else ident.transient_cut_index(rec.acc_g, rec.fs_hz)
            res = ident.identify(rec.acc_g[start:], rec.fs_hz, refs)
        except (OSError, PassageFileError, ValueError) as err:
            entry["error"] = str(err)
            status = 1
        else:
            entry.update(res.to_json())
            entry["transient_cut_s"] = round(start / rec.fs_hz, 4)
            if entry.get("offset_s") is not None:
                entry["offset_s"] = round(entry["offset_s"] + start / rec.fs_hz, 4)
        results.append(entry)

    if args.json:
        out = {"reference_set": refs.summary(), "passages": results}
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return status
    s = refs.summary()
    counts = ", ".join(f"{t}: {len(v)}" for t, v in s["types"].items())
    print(f"references {s['version'][:12]} ({counts})")
    for n, why in s["skipped"]:
        print(f"  skipped {n}: {why}")
    for e in results:
        if "error" in e:
            print(f"{e['file']}: error: {e['error']}")
            continue
        sims = " ".join(f"{t}={v:.3f}" for t, v in e["similarities"].items())
        if e["train_type"] is None:
            print(
                f"{e['file']}: not identified (best {e['best_type']} {e['similarity']:.3f}; {sims})"
            )
        else:
            sub = f" [{e['train_subtype']}]" if e["train_subtype"] else ""
            print(
                f"{e['file']}: {e['train_type']}{sub} at {e['speed_mps']:.2f} m/s "
                f"(similarity {e['similarity']:.3f}; {sims})"
            )
    return status
