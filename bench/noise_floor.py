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

With ``--history K`` a fourth row is the deployment case the shape error points to: beta (the
support stiffness, a property of the track) pooled from K earlier passages of other trains at
random speeds (20-60 m/s, their own noise) over the SAME track (``basin.pool_beta`` of their
``params``), given to the passage's fit as a prior (``basin_beta_prior``). Not an oracle: it
uses only other recordings. K passages per validation passage are simulated, so it is slow.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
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


def history_prior(
    spec: dict, k: int, noise: syn.NoiseParams, key: tuple[int, int]
) -> tuple[float, float]:
    """Beta prior pooled from ``k`` other passages over the track of ``spec`` (see docstring)."""
    rng = np.random.default_rng([*key, 123])
    betas, stds = [], []
    for _ in range(k):
        q = syn.simulate_passage(
            str(rng.choice(sorted(syn.TRAINS))),
            float(rng.uniform(20.0, 60.0)),
            track=spec["track"],
            noise=noise,
            seed=int(rng.integers(0, 2**31 - 1)),
            load_spread=0.03,
        )
        r = rec.reconstruct_displacement(q.acc_g, q.fs_hz, q.speed_mps)
        betas.append(r.params.get("basin_beta_per_m", np.nan))
        stds.append(r.params.get("basin_beta_std_per_m", np.nan))
    return pool_beta(np.asarray(betas), np.asarray(stds))


def summary(errs: list[float]) -> str:
    a = np.abs(np.asarray(errs)) * 100
    med, p90, mean = np.median(a), np.percentile(a, 90), 100 * np.mean(errs)
    return f"{med:7.2f} {p90:7.2f} {mean:+8.2f} {a.size:4d}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="11,5")
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--history", type=int, default=0, help="K earlier passages (row 4)")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"{'set':26s} {'row':34s} {'median%':>7s} {'p90%':>7s} {'mean±%':>8s} {'n':>4s}")
    for noise_name, noise in NOISES.items():
        default, oracle, bound, history = [], [], [], []
        for seed in seeds:
            specs = syn.validation_specs(args.n, seed)
            for i, p in enumerate(syn.iter_validation_set(args.n, seed=seed, noise=noise)):
                r = rec.reconstruct_displacement(p.acc_g, p.fs_hz, p.speed_mps)
                default.append(p.mean_axle_max_error(r.disp_mm))
                with basin_fit_from(p.acc_clean_g):
                    r = rec.reconstruct_displacement(p.acc_g, p.fs_hz, p.speed_mps)
                oracle.append(p.mean_axle_max_error(r.disp_mm))
                bound.append(scale_bound(p))
                if args.history:
                    prior = history_prior(specs[i], args.history, noise, (seed, i))
                    r = rec.reconstruct_displacement(
                        p.acc_g, p.fs_hz, p.speed_mps, basin_beta_prior=prior
                    )
                    history.append(p.mean_axle_max_error(r.disp_mm))
        label = f"{noise_name}, seeds {args.seeds}"
        print(f"{label:26s} {'1 default':34s} {summary(default)}")
        print(f"{'':26s} {'2 basin fit from the clean twin':34s} {summary(oracle)}")
        b = 100 * np.asarray(bound)
        print(
            f"{'':26s} {'3 scale bound (std), median/p90':34s} {np.nanmedian(b):7.2f} "
            f"{np.nanpercentile(b, 90):7.2f}   (efficient estimator: median |error| "
            f"~{0.674 * np.nanmedian(b):.2f} %)"
        )
        if history:
            row = f"4 beta pooled from {args.history} passages"
            print(f"{'':26s} {row:34s} {summary(history)}")


if __name__ == "__main__":
    main()
