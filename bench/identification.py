"""Benchmark of train type and speed identification (issue 4 acceptance, paper section 5).

Run:  python bench/identification.py [--n 240] [--seed 1] [--refs-per-type 3]

Two synthetic crossings (soft EV-60E pads, as Höör; stiff direct fixing, as Stehag), each with
its own reference set: ``--refs-per-type`` labelled passages per train type (X2, X31, freight,
regional) recorded at 28-55 m/s with the paper's noise and sensor wake-up transients. The
unknown mix: ``--n`` passages, train types in equal shares, speed uniform 20-60 m/s, either
crossing, facing or trailing, ballast 15-45 MN/m/m, the paper noise, a wake-up transient in half
of them, 0 / 1 / 2 first bogies missing (60 / 25 / 15 %). Each unknown goes the pipeline's way:
screening's transient cut, then ``identify`` against its crossing's references; the
reference-free ``speed.estimate_speed`` runs on the same cut signal.

Printed: confusion matrix of classes, X2/X31 precision and recall, subtype separation per
crossing, speed error percentiles (identified, and reference-free), similarity distribution per
true class, and the timing of one ~5 s passage against 2 types x 3 references over the 401-speed
grid (batched, single-threaded) beside the plain per-speed loop.
"""

from __future__ import annotations

import os

# Single-threaded figures: pin the BLAS / OpenMP pools before numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from collections import Counter, defaultdict  # noqa: E402

import numpy as np  # noqa: E402

from app.processing import identification as ident  # noqa: E402
from app.processing import synthetic as syn  # noqa: E402

TYPES = ("X2", "X31", "freight", "regional")
CROSSINGS = {"soft": "soft", "stiff": "stiff"}


def _class(t: str | None) -> str:
    if t is None:
        return "none"
    return ident.DEFAULT_CLASSES.get(t, t)


def _cut(p: syn.SyntheticPassage, how: str) -> int:
    if how == "screening":
        return ident.transient_cut_index(p.acc_g, p.fs_hz)
    if how == "oracle":
        return round((p.wakeup_end_s or 0.0) * p.fs_hz)
    return 0


def build_references(pad: str, per_type: int, seed: int, cut: str) -> ident.ReferenceSet:
    rng = np.random.default_rng(seed)
    labelled = []
    for t in TYPES:
        for k, v in enumerate(np.linspace(28.0, 55.0, per_type)):
            v = float(np.round(v + rng.uniform(-2.0, 2.0), 2))
            p = syn.simulate_passage(
                t,
                v,
                track=syn.TrackParams(pad=pad, ballast_stiffness_mn_m2=float(rng.uniform(20, 40))),
                noise=syn.NoiseParams(wakeup=True),
                seed=int(rng.integers(1 << 31)),
            )
            start = _cut(p, cut)
            labelled.append(
                ident.LabelledPassage(p.acc_g[start:], p.fs_hz, p.train, v, source=f"{pad}-{t}-{k}")
            )
    return ident.build_reference_set(labelled, cut_transients=False)


def simulate_mix(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for i in range(n):
        t = TYPES[i % len(TYPES)]
        spec = {
            "train": t,
            "speed_mps": float(np.round(rng.uniform(20.0, 60.0), 2)),
            "pad": str(rng.choice(list(CROSSINGS))),
            "direction": str(rng.choice(["facing", "trailing"])),
            "ballast": float(rng.uniform(15.0, 45.0)),
            "wakeup": bool(rng.random() < 0.5),
            "missing": int(rng.choice([0, 1, 2], p=[0.6, 0.25, 0.15])),
            "seed": int(rng.integers(1 << 31)),
        }
        p = syn.simulate_passage(
            t,
            spec["speed_mps"],
            track=syn.TrackParams(
                pad=spec["pad"],
                direction=spec["direction"],
                ballast_stiffness_mn_m2=spec["ballast"],
            ),
            noise=syn.NoiseParams(wakeup=spec["wakeup"]),
            seed=spec["seed"],
            first_bogies_missing=spec["missing"],
        )
        yield spec, p


def _pct(x, q) -> str:
    x = np.asarray(x, float)
    if x.size == 0:
        return "n/a"
    return " ".join(f"p{qq}={np.percentile(x, qq):.3f}" for qq in q)


def accuracy(args: argparse.Namespace) -> None:
    cut = args.cut
    t0 = time.perf_counter()
    refs = {
        pad: build_references(pad, args.refs_per_type, args.seed + 100 + j, cut)
        for j, pad in enumerate(CROSSINGS)
    }
    print(f"references built in {time.perf_counter() - t0:.1f} s (transient cut: {cut})")
    for pad, r in refs.items():
        counts = Counter(s.train_type for s in r.segments)
        print(
            f"  {pad:5s} crossing: version {r.version[:12]}, {dict(counts)}, "
            f"separable {r.separable}, skipped {len(r.skipped)}"
        )

    try:
        from app.processing import speed as speed_mod
    except ImportError:
        speed_mod = None

    rows = []
    t_ident = []
    durations = []
    wakeups = short_cuts = 0
    t0 = time.perf_counter()
    for spec, p in simulate_mix(args.n, args.seed):
        start = _cut(p, cut)
        a = p.acc_g[start:]
        durations.append(a.size / p.fs_hz)
        if p.wakeup_end_s:
            wakeups += 1
            short_cuts += start < 0.5 * p.wakeup_end_s * p.fs_hz
        r = refs[spec["pad"]]
        t1 = time.perf_counter()
        res = ident.identify(a, p.fs_hz, r)
        t_ident.append(time.perf_counter() - t1)
        est = None
        if speed_mod is not None:
            try:
                est = float(speed_mod.estimate_speed(a, p.fs_hz).speed_mps)
            except (ValueError, FloatingPointError):
                est = None
        rows.append((spec, res, est))
    print(
        f"{len(rows)} unknown passages simulated and identified in "
        f"{time.perf_counter() - t0:.1f} s (identify median {1e3 * np.median(t_ident):.0f} ms,"
        f" 4 types x {args.refs_per_type} references, passages "
        f"{min(durations):.1f}-{max(durations):.1f} s)"
    )
    print(
        f"wake-up transients: {wakeups}; the {cut} cut removed less than half of "
        f"{short_cuts} of them (what identification's onset guard is for)"
    )

    classes = ["X2/X31", "freight", "regional"]
    preds = [*classes, "none"]
    conf = {c: Counter() for c in classes}
    for spec, res, _ in rows:
        conf[_class(spec["train"])][res.train_type or "none"] += 1
    print("\nconfusion matrix (rows: true class, columns: identified class)")
    print(f"{'':10s}" + "".join(f"{c:>10s}" for c in preds))
    for c in classes:
        print(f"{c:10s}" + "".join(f"{conf[c][q]:10d}" for q in preds))
    tp = conf["X2/X31"]["X2/X31"]
    fp = sum(conf[c]["X2/X31"] for c in classes if c != "X2/X31")
    fn = sum(conf["X2/X31"].values()) - tp
    prec = tp / (tp + fp) if tp + fp else float("nan")
    rec = tp / (tp + fn) if tp + fn else float("nan")
    print(f"X2/X31 class: precision {prec:.3f} (target >= 0.97), recall {rec:.3f} (target >= 0.90)")
    for cname in ("freight", "regional"):
        tpc = conf[cname][cname]
        fpc = sum(conf[c][cname] for c in classes if c != cname)
        tot = sum(conf[cname].values())
        print(f"{cname} class: precision {tpc / max(tpc + fpc, 1):.3f}, recall {tpc / tot:.3f}")

    print(
        "\nsubtype separation of true X2/X31 passages (threshold "
        f"{refs['soft'].params.subtype_threshold})"
    )
    for pad in CROSSINGS:
        sub = Counter()
        for spec, res, _ in rows:
            if spec["pad"] == pad and spec["train"] in ("X2", "X31"):
                sub[(spec["train"], res.train_subtype or "none")] += 1
        cells = ", ".join(f"{a}->{b}: {k}" for (a, b), k in sorted(sub.items()))
        print(f"  {pad:5s} crossing (separable={refs[pad].separable.get('X2/X31')}): {cells}")

    wb = Counter()
    tol = refs["soft"].params.wheelbase_tolerance or 0.0
    for spec, res, _ in rows:
        if spec["train"] in ("X2", "X31") and res.train_type == "X2/X31":
            # The rule of IdentificationParams(subtype_rule="wheelbase"), applied afterwards.
            checked = [t for t in ("X2", "X31") if res.wheelbase_mismatch.get(t) is not None]
            ok = [t for t in checked if abs(res.wheelbase_mismatch[t]) <= tol]
            wb[(spec["train"], ok[0] if len(checked) == 2 and len(ok) == 1 else "none")] += 1
    cells = ", ".join(f"{a}->{b}: {k}" for (a, b), k in sorted(wb.items()))
    print(f"  with subtype_rule='wheelbase' (not the default; both crossings): {cells}")

    err_id, err_ok, err_est = [], [], []
    by = defaultdict(list)
    for spec, res, est in rows:
        v = spec["speed_mps"]
        if res.train_type is not None:
            e = abs(res.speed_mps - v) / v
            err_id.append(e)
            if res.train_type == _class(spec["train"]):
                err_ok.append(e)
            by[(spec["missing"], spec["wakeup"])].append(e)
        if est is not None:
            err_est.append(abs(est - v) / v)
    q = (50, 90, 95, 99, 100)
    print("\nspeed error |v - v_true| / v_true, %")
    print(
        f"  identified ({len(err_id)}):            "
        + _pct(100 * np.asarray(err_id), q)
        + "   (target: p50 <= 0.5, p95 <= 2)"
    )
    print(f"  identified, right class ({len(err_ok)}): " + _pct(100 * np.asarray(err_ok), q))
    for key in sorted(by):
        print(
            f"    missing bogies {key[0]}, wake-up {key[1]!s:5s} ({len(by[key])}): "
            + _pct(100 * np.asarray(by[key]), (50, 95, 100))
        )
    if speed_mod is None:
        print("  reference-free: app.processing.speed not importable")
    else:
        n_fail = len(rows) - len(err_est)
        print(
            f"  reference-free estimate_speed ({len(err_est)}, {n_fail} failed): "
            + _pct(100 * np.asarray(err_est), q)
            + "   (target: p50 <= 5)"
        )

    print("\nsimilarity distribution per true class (best similarity to each candidate class)")
    for c in classes:
        print(f"  true {c}:")
        for cand in classes:
            vals = []
            for spec, res, _ in rows:
                if _class(spec["train"]) != c:
                    continue
                vals.append(max(s for t, s in res.similarities.items() if _class(t) == cand))
            print(f"    vs {cand:9s}: " + _pct(vals, (0, 5, 25, 50, 75, 95, 100)))
    print("  true X2 / X31 against the subtype references (both crossings):")
    for t in ("X2", "X31"):
        for cand in ("X2", "X31"):
            for pad in CROSSINGS:
                vals = [
                    res.similarities[cand]
                    for spec, res, _ in rows
                    if spec["train"] == t and spec["pad"] == pad
                ]
                print(f"    {t:4s} vs {cand:4s} {pad:5s}: " + _pct(vals, (5, 50, 95)))


def timing(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed + 7)
    labelled = []
    for t in ("X2", "X31"):
        for k, v in enumerate((32.0, 41.0, 50.0)):
            p = syn.simulate_passage(
                t,
                v,
                track=syn.TrackParams(pad="soft"),
                noise=syn.NoiseParams(),
                seed=int(rng.integers(1 << 31)),
            )
            labelled.append(ident.LabelledPassage(p.acc_g, p.fs_hz, t, v, source=f"{t}-{k}"))
    refs = ident.build_reference_set(labelled, cut_transients=False)
    p = syn.simulate_passage(
        "X2", 42.0, track=syn.TrackParams(pad="soft"), noise=syn.NoiseParams(), seed=99
    )
    grid = refs.params.speed_grid()
    print(
        f"\ntiming: one {p.duration_s:.2f} s passage at {p.fs_hz:.0f} Hz, 2 types x 3 "
        f"references, {grid.size} speeds ({grid[0]}-{grid[-1]} m/s), single-threaded"
    )
    print(
        f"  load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs: wall time is "
        "inflated by other processes; CPU time (process_time, one thread) is the cost"
    )

    def clock(fn, n, clear=False):
        wall, cpu = [], []
        out = None
        for _ in range(n):
            if clear:
                refs._cache.clear()
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        return out, 1e3 * np.median(wall), 1e3 * np.median(cpu)

    def fast():
        return ident.identify(p.acc_g, p.fs_hz, refs)

    res, w_cold, c_cold = clock(fast, 3, clear=True)
    res, w_warm, c_warm = clock(fast, args.repeat)
    print(
        f"  batched identify, reference spectra cached (once per crossing): median "
        f"CPU {c_warm:.1f} ms, wall {w_warm:.1f} ms over {args.repeat} runs "
        "(target <= 150 ms)"
    )
    print(
        f"  batched identify, cold (reference spectra built in the call):    median "
        f"CPU {c_cold:.1f} ms, wall {w_cold:.1f} ms over 3 runs"
    )
    slow, w_loop, c_loop = clock(
        lambda: ident.identify_loop(p.acc_g, p.fs_hz, refs), args.loop_repeat
    )
    print(
        f"  plain per-speed loop (1 kHz, scipy.signal.correlate per speed):  median "
        f"CPU {c_loop:.0f} ms, wall {w_loop:.0f} ms over {args.loop_repeat} runs "
        f"({c_loop / c_warm:.0f}x the batched CPU time)"
    )
    print(
        f"  agreement: batched {res.train_type} {res.speed_mps} m/s "
        f"sims {res.similarities}; loop {slow.train_type} {slow.speed_mps} m/s "
        f"sims {slow.similarities}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=240, help="unknown passages (>= 200 for issue 4)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--refs-per-type", type=int, default=3)
    ap.add_argument(
        "--cut",
        choices=("screening", "oracle", "none"),
        default="screening",
        help="wake-up transient cut: screening (as the pipeline), the synthetic truth, or none",
    )
    ap.add_argument("--repeat", type=int, default=30, help="timing repetitions")
    ap.add_argument("--loop-repeat", type=int, default=3)
    ap.add_argument("--skip-accuracy", action="store_true")
    args = ap.parse_args()
    if not args.skip_accuracy:
        accuracy(args)
    timing(args)


if __name__ == "__main__":
    main()
