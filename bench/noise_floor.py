"""Where the reconstruction error under noise comes from (issue 2 diagnostics). Prints figures.

    python bench/noise_floor.py                 # seeds 11 and 5, 40 passages each, paper + white
    python bench/noise_floor.py --seeds 2027 --n 20

For every passage of ``synthetic.validation_set`` (the noisy recording and its noise-free twin):

1. the default reconstruction (error of the mean per-axle maximum, as bench/reconstruction.py);
2. the same, with the low-band basin model (``basin.fit_basins``: beta, delta and the per-axle
   amplitudes) fitted to the NOISE-FREE twin's spectrum instead of the noisy one, everything
   else (cut-off search, Wiener-type estimate above f_p, baseline) on the noisy recording. The
   gap between 1 and 2 is what the noise costs through the basin fit; 2 is what the noise
   costs everywhere else;
3. the Cramer-Rao bound of the basin SCALE alone (shape known) from white acceleration noise
   of the measured at-rest level, counting the non-basin (dynamic) residual power of the
   noise-free twin as noise too: the best relative standard error any unbiased estimator of
   the overall basin amplitude can reach on that passage.

Row 2 is an oracle (it needs the truth); it exists only to locate the error, never as a
method. It replaces ``reconstruction.fit_basins`` for the duration of one call.

With ``--history K`` (a list: ``--history 6,15,40``) the deployment case the shape error
points to: beta (the support stiffness, a property of the track) pooled from K earlier
passages of other trains at random speeds (20-60 m/s, their own noise) over the SAME track
(``basin.pool_beta`` of their own fits' ``params``), given to the passage's fit as a prior
(``basin_beta_prior``), row 4. Not an oracle: it uses only other recordings. The K passages
are the first K of one simulated history per validation passage (the lists nest), simulated
once for both noises; ``--cache DIR`` keeps their fits on disk (keyed by a hash of
app/processing, so a code change starts afresh) and ``--workers`` runs passages in parallel.
The history rows come with oracle rows for the other shape parameter, delta (the impact-to-
axle offset): D delta from the clean twin (beta fitted), B beta from the clean twin, BD both,
and 5 pooled beta + clean-twin delta (what a perfect delta prior could add to row 4).
``--classes`` repeats every row per train type, voids and direction; ``--dump FILE`` writes
every passage's errors, fits and priors as JSON.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import dataclasses  # noqa: E402
import hashlib  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402
from unittest import mock  # noqa: E402

import numpy as np  # noqa: E402
from scipy.ndimage import uniform_filter1d  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.processing import basin  # noqa: E402
from app.processing import reconstruction as rec  # noqa: E402
from app.processing import synthetic as syn  # noqa: E402
from app.processing.at_rest import axle_at_rest_mask  # noqa: E402
from app.processing.basin import pool_beta  # noqa: E402
from app.processing.impacts import find_wheel_impacts  # noqa: E402

NOISES = {
    "paper": syn.NoiseParams(),
    "white": syn.NoiseParams(sine_ratio=0.0, pulsation=1.0),
}


@contextmanager
def basin_fit_from(acc_clean_g: np.ndarray):
    """Within the block, reconstruct_displacement fits the basins to this record's spectrum."""
    real_fit = rec.fit_basins

    def fit(spec, n_fft, fs_hz, speed_mps, axle_times_s, **kw):  # type: ignore[no-untyped-def]
        clean = rec.displacement_spectrum(acc_clean_g, fs_hz, n_fft)
        return real_fit(clean, n_fft, fs_hz, speed_mps, axle_times_s, **kw)

    with mock.patch.object(rec, "fit_basins", fit):
        yield


def scale_bound(p: syn.SyntheticPassage) -> float:
    """Cramer-Rao bound of the relative basin scale (shape known), see the module docstring."""
    n, fs, v = p.acc_g.size, p.fs_hz, p.speed_mps
    n_fft = rec.fft_length(n, fs)
    t = find_wheel_impacts(p.acc_g, fs)
    if t.size == 0:
        return float("nan")
    scale = max(1.0, v / 40.0)
    clean = rec.displacement_spectrum(p.acc_clean_g, fs, n_fft)
    fit = basin.fit_basins(clean, n_fft, fs, v, t, band_hz=(3.0 * scale, 15.0 * scale))
    k = np.arange(1, int(200.0 * n_fft / fs))
    om = 2.0 * np.pi * fs / n_fft * k
    model = basin.basin_spectrum(fit, k, n_fft, fs, v, t)
    psd = rec._rest_noise_psd(p.acc_g, fs, axle_at_rest_mask(n, fs, v, t))
    noise = n * fs * 0.5 * psd / om**4
    size = max(1, round(n_fft / fs))  # 1 Hz
    dynamic = uniform_filter1d(np.abs(clean[k] - model) ** 2, size=size, mode="nearest")
    # complex bins, real parameter; N / T zero-padded bins per independent one
    info = 2.0 * np.sum(np.abs(model) ** 2 / (noise + dynamic)) / (n_fft / n)
    return float(1.0 / np.sqrt(info))


HIST_FIELDS = ("beta_own_per_m", "beta_std_per_m", "delta_own_m", "delta_std_m", "speed_mps")


def _code_tag() -> str:
    """Hash of the code a cached history fit depends on (a change invalidates the cache):
    app/processing, except the pooling (applied to the cached fits, never part of them)."""
    root = Path(__file__).resolve().parents[1] / "app" / "processing"
    pooling = [inspect.getsource(f) for f in (basin.pool_beta, basin._pool_moments)]
    h = hashlib.sha1()
    for name in sorted(root.glob("*.py")):
        text = name.read_text()
        if name.name == "basin.py":
            for src in pooling:
                text = text.replace(src, "")
        h.update(text.encode())
    return h.hexdigest()[:12]


def _history_draws(spec: dict, k: int, key: tuple[int, int]) -> list[dict]:
    """The ``k`` earlier passages over the track of ``spec``: other trains, 20-60 m/s, their own
    noise seeds; the first k of a longer draw are the same passages (subsets nest)."""
    rng = np.random.default_rng([*key, 123])
    out = []
    for _ in range(k):
        out.append(
            {
                "train": str(rng.choice(sorted(syn.TRAINS))),
                "speed_mps": float(rng.uniform(20.0, 60.0)),
                "track": spec["track"],
                "seed": int(rng.integers(0, 2**31 - 1)),
                "load_spread": 0.03,
            }
        )
    return out


def _simulate_all_noises(draw: dict) -> dict[str, syn.SyntheticPassage]:
    """One clean simulation, corrupted with every noise of NOISES: bitwise the passages
    ``simulate_passage(noise=..., **draw)`` gives (the noise stream continues the random
    stream where the clean simulation left it), at the cost of one simulation."""
    captured = {}
    real = syn._corrupt

    def capture(acc_clean, axle_times_s, speed_mps, fs_hz, noise, rng):  # type: ignore[no-untyped-def]
        captured.update(args=(acc_clean, axle_times_s, speed_mps, fs_hz), rng=copy.deepcopy(rng))
        return real(acc_clean, axle_times_s, speed_mps, fs_hz, noise, rng)

    with mock.patch.object(syn, "_corrupt", capture):
        q = syn.simulate_passage(noise=None, **draw)
    out = {}
    for name, noise in NOISES.items():
        acc, _ = real(*captured["args"], noise, copy.deepcopy(captured["rng"]))
        out[name] = dataclasses.replace(q, acc_g=acc, noise=noise)
    return out


def history_fits(spec: dict, k: int, key: tuple[int, int], cache: Path | None) -> dict:
    """Own (no prior) basin fits of the ``k`` earlier passages of :func:`_history_draws`, per
    noise: {noise name: array (k, len(HIST_FIELDS))}. Cached per (seed, passage) under
    ``cache`` (tagged with the code hash); a longer history extends a cached shorter one."""
    path = None
    done: dict[str, np.ndarray] = {name: np.zeros((0, len(HIST_FIELDS))) for name in NOISES}
    if cache is not None:
        path = cache / f"{_code_tag()}_{key[0]}_{key[1]}.npz"
        if path.exists():
            with np.load(path) as z:
                done = {name: z[name] for name in NOISES}
    have = min(v.shape[0] for v in done.values())
    if have < k:
        rows: dict[str, list] = {name: list(done[name][:have]) for name in NOISES}
        for draw in _history_draws(spec, k, key)[have:]:
            for name, q in _simulate_all_noises(draw).items():
                r = rec.reconstruct_displacement(q.acc_g, q.fs_hz, q.speed_mps)
                rows[name].append(
                    [r.params.get(f"basin_{f}", np.nan) for f in HIST_FIELDS[:4]] + [q.speed_mps]
                )
        done = {
            name: np.asarray(v, dtype=float).reshape(-1, len(HIST_FIELDS))
            for name, v in rows.items()
        }
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **done)
            tmp.replace(path)
    return {name: v[:k] for name, v in done.items()}


def _fill(job: tuple) -> tuple:
    seed, i, spec, k, cache = job
    return (seed, i), history_fits(spec, k, (seed, i), cache)


def evaluate(job: tuple) -> dict:
    """Every row for one validation passage under one noise: {row: signed error} + classes."""
    _seed, _i, spec, noise_name, ks, hist = job
    noise = NOISES[noise_name]
    p = syn.simulate_passage(noise=noise, **spec)
    out: dict = {
        "train": p.train.split()[0] if p.train else spec["train"],
        "voided": bool(spec["track"].voided_sleepers),
        "gap": float(spec["track"].void_gap_mm) if spec["track"].voided_sleepers else -1.0,
        "direction": spec["track"].direction,
        "err": {},
    }
    err = out["err"]

    def run(**kw):  # type: ignore[no-untyped-def]
        return rec.reconstruct_displacement(p.acc_g, p.fs_hz, p.speed_mps, **kw)

    r = run()
    err["1 default"] = p.mean_axle_max_error(r.disp_mm)
    own_beta, own_delta = r.params.get("basin_beta_own_per_m"), r.params.get("basin_delta_own_m")
    with basin_fit_from(p.acc_clean_g):
        r = run()
    err["2 basin fit from the clean twin"] = p.mean_axle_max_error(r.disp_mm)
    clean_beta, clean_delta = r.params.get("basin_beta_per_m"), r.params.get("basin_delta_m")
    out.update(
        own_beta=own_beta, own_delta=own_delta, clean_beta=clean_beta, clean_delta=clean_delta
    )
    out["bound"] = scale_bound(p)
    if hist is None:
        return out
    h = hist[noise_name]
    if h.shape[0]:
        # the oracle delta alone / with the oracle beta (locates what delta carries)
        r = run(basin_delta_prior=(clean_delta, 0.0))
        err["D delta from the clean twin"] = p.mean_axle_max_error(r.disp_mm)
        r = run(basin_beta_prior=(clean_beta, 0.0))
        err["B beta from the clean twin"] = p.mean_axle_max_error(r.disp_mm)
        r = run(basin_beta_prior=(clean_beta, 0.0), basin_delta_prior=(clean_delta, 0.0))
        err["BD beta + delta from the clean twin"] = p.mean_axle_max_error(r.disp_mm)
    out["priors"] = {}
    for k in ks:
        bp = pool_beta(h[:k, 0], h[:k, 1])
        out["priors"][k] = {"beta": bp}
        r = run(basin_beta_prior=bp)
        err[f"4 beta pooled, K={k}"] = p.mean_axle_max_error(r.disp_mm)
        r = run(basin_beta_prior=bp, basin_delta_prior=(clean_delta, 0.0))
        err[f"5 beta pooled K={k} + clean delta"] = p.mean_axle_max_error(r.disp_mm)
    return out


def summary(errs: list[float]) -> str:
    a = np.abs(np.asarray(errs)) * 100
    med, p90, mean = np.median(a), np.percentile(a, 90), 100 * np.mean(errs)
    return f"{med:7.2f} {p90:7.2f} {mean:+8.2f} {a.size:4d}"


def _classes(res: list[dict]) -> dict[str, list[int]]:
    cls: dict[str, list[int]] = {}
    for j, o in enumerate(res):
        cls.setdefault(o["train"], []).append(j)
        cls.setdefault("voided" if o["voided"] else "not voided", []).append(j)
        if o["voided"]:
            cls.setdefault("voided, gap 1-2 mm" if o["gap"] > 0 else "voided, full", []).append(j)
        cls.setdefault(o["direction"], []).append(j)
    return dict(sorted(cls.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="11,5")
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument(
        "--history", default="0", help="K earlier passages (rows 4-6), e.g. 6 or 6,15,40"
    )
    ap.add_argument("--cache", default="", help="directory for the history fits (reused)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--classes", action="store_true", help="per-class rows (train, voids, ...)")
    ap.add_argument("--dump", default="", help="write every passage's figures to this JSON")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    ks = [int(k) for k in args.history.split(",") if int(k) > 0]
    cache = Path(args.cache) if args.cache else None
    specs = {seed: syn.validation_specs(args.n, seed) for seed in seeds}
    pool = multiprocessing.Pool(args.workers) if args.workers > 1 else None
    mapper = pool.imap if pool is not None else map
    hists: dict = {}
    if ks:
        jobs = [(seed, i, sp, max(ks), cache) for seed in seeds for i, sp in enumerate(specs[seed])]
        hists = dict(mapper(_fill, jobs))
    dump = {}
    print(f"{'set':26s} {'row':40s} {'median%':>7s} {'p90%':>7s} {'mean±%':>8s} {'n':>4s}")
    for noise_name in NOISES:
        jobs = [
            (seed, i, sp, noise_name, ks, hists.get((seed, i)))
            for seed in seeds
            for i, sp in enumerate(specs[seed])
        ]
        res = list(mapper(evaluate, jobs))
        dump[noise_name] = res
        label = f"{noise_name}, seeds {args.seeds}"
        rows = list(res[0]["err"])
        for row in rows:
            print(f"{label:26s} {row:40s} {summary([o['err'][row] for o in res])}")
            label = ""
            if row.startswith("2 "):
                b = 100 * np.asarray([o["bound"] for o in res])
                print(
                    f"{'':26s} {'3 scale bound (std), median/p90':40s} {np.nanmedian(b):7.2f} "
                    f"{np.nanpercentile(b, 90):7.2f}   (efficient estimator: median |error| "
                    f"~{0.674 * np.nanmedian(b):.2f} %)"
                )
        if args.classes:
            for cname, idx in _classes(res).items():
                for row in rows:
                    print(f"  {cname:24s} {row:40s} {summary([res[j]['err'][row] for j in idx])}")
    if pool is not None:
        pool.close()
    if args.dump:
        Path(args.dump).write_text(json.dumps(dump, default=_json_default))


def _json_default(x):  # type: ignore[no-untyped-def]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


if __name__ == "__main__":
    main()
