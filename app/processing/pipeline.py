"""One passage from acceleration to indicators: ``analyse_passage``.

Steps (paper sections 2-6, METHOD.md): screen (clipped / too weak / wake-up transient) ->
cut the transient -> speed (given > identified against references > estimated from the
recording) -> displacement reconstruction -> wheel impacts -> axles and bogies -> indicators.

A passage that screening (or a data-dependent processing failure) rules out comes back with
``status="rejected"`` and the reason; it never raises. Every result carries
``ALGORITHM_VERSION`` and the parameters used, so stored results can be recomputed and compared.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from app.processing import impacts, reconstruction, screening, speed
from app.processing.axles import AxleDetection, drop_weak_bursts, find_axles_and_bogies
from app.processing.indicators import Indicators, compute_indicators
from app.processing.passage_file import Recording
from app.processing.result import Axle, Bogie, PassageResult, SpeedSource

# Bump the suffix on ANY change that alters results (stored results are keyed by it).
# robust-12: a wake-up burst at rest whose own decay, extrapolated to the first wheel's
# approach, is still above 0.3x the floor is flagged transient_overlaps_axles (flags only,
# no cut moves; screening.py).
# robust-11: mid-train wake-up bursts found by their sustained energy, a start on the ringing
# tail of an impact is not taken for a wake-up (screening.py), a cut into the train
# never ends inside an impact; faster search (same results to 2e-12 mm); the worker's beta
# prior pools only the 6 newest fits when the crossing's betas scatter (voided sleepers).
# robust-10: wake-up detector between wheel impacts (screening.py); robust-9: at-rest noise
# floor, loud lead-in zeroed, displacement_uncertain flag.
ALGORITHM_VERSION = "crossmon-0.1.0+robust-12"


@dataclass(frozen=True)
class ProcessingParams:
    """Every tunable of the pipeline; stored with each result via :meth:`as_dict`.

    Attributes
    ----------
    sensor_range_g, min_peak_g : float
        Screening: clipped at the sensor range, too weak below ``min_peak_g`` (g).
    max_duration_s : float
        Longest accepted recording, s (used by the file reader).
    cut_transient : bool
        Cut the wake-up transient found by screening before anything else.
    method : str
        Reconstruction method, ``"robust"`` (default) or ``"paper"`` (literal reference).
    band_wavelengths_m : (float, float)
        Dynamic band, shortest and longest wavelength, m (paper: 0.1-1.0 m).
    long_wave_m : float
        Energy share is computed for wavelengths above this, m (paper: 0.5 m).
    quasi_static_m : float
        Quasi-static part: wavelengths above this, m (paper: 1 m).
    signature_grid_m : (float, float, float)
        Start, stop (inclusive) and step of the last-bogie signature grid, m.
    wheelbase_range_m : (float, float)
        Plausible axle spacing inside one bogie, m.
    impact_merge_m, min_load_fraction, axle_window_m : float
        Axle detection, see :func:`app.processing.axles.find_axles_and_bogies`.
    disp_limit_mm : float
        Flag ``"max_disp_above_limit"`` above this per-passage maximum, mm (maintenance: 3 mm).
    speed_range_mps : (float, float)
        Plausible train speeds; outside it the passage is flagged ``"speed_implausible"``.
    speed_retry_range_mps : (float, float)
        Usual speeds at a crossing (the paper: 80-180 km/h; identification grid 20-60 m/s):
        an estimate outside is retried on the main impacts only (weak secondary bursts
        dropped) and replaced if the retry falls inside (flag ``"speed_from_main_impacts"``).
    speed_restart_mps : float
        Speed assumed for the first weak-burst pass of that retry, m/s (slowest typical).
    max_speed_rel_uncertainty : float
        Flag ``"speed_uncertain"`` when uncertainty / speed exceeds this.
    identified_speed_rel_uncertainty : float
        Nominal relative uncertainty recorded for an identified speed (identification gives
        none; 0.5 % is the acceptance target of identification, issue 4).
    void_burst_reach_m, void_min_bursts : float, int
        Flag ``"void_contact_bursts"`` (a voided sleeper closing and reopening its gap, i.e. a
        hanging sleeper) when at least ``void_min_bursts`` low-frequency bursts that are not
        wheel impacts (:func:`app.processing.impacts.find_bursts`) lie within
        ``void_burst_reach_m`` of a wheel impact.
    max_disp_rel_uncertainty : float
        Flag ``"displacement_uncertain"`` when the reconstruction's estimated relative
        uncertainty of the restored basins (``params["disp_rel_uncertainty"]``: the noise
        propagated through the basin fit combined with the model misfit; robust method only)
        exceeds this. A noise-level indicator, not a trust score (docs/reconstruction.md);
        the passage and its indicators are kept.
    """

    sensor_range_g: float = 50.0
    min_peak_g: float = 1.0
    max_duration_s: float = 120.0
    cut_transient: bool = True
    method: str = "robust"
    band_wavelengths_m: tuple[float, float] = (0.1, 1.0)
    long_wave_m: float = 0.5
    quasi_static_m: float = 1.0
    signature_grid_m: tuple[float, float, float] = (-4.0, 4.0, 0.05)
    wheelbase_range_m: tuple[float, float] = (1.4, 3.4)
    impact_merge_m: float = 1.2
    min_load_fraction: float = 0.15
    axle_window_m: float = 1.25
    disp_limit_mm: float = 3.0
    speed_range_mps: tuple[float, float] = (10.0, 90.0)
    speed_retry_range_mps: tuple[float, float] = (15.0, 65.0)
    speed_restart_mps: float = 20.0
    max_speed_rel_uncertainty: float = 0.05
    identified_speed_rel_uncertainty: float = 0.005
    void_burst_reach_m: float = 4.0
    void_min_bursts: int = 2
    max_disp_rel_uncertainty: float = 0.10

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def grid_m(self) -> np.ndarray:
        """The signature grid, m, rounded to the step's decimals like ``SIGNATURE_GRID_M``."""
        start, stop, step = self.signature_grid_m
        return np.round(np.arange(start, stop + 1e-9, step), 6)


def _identify(acc_g: np.ndarray, fs_hz: float, references: Any) -> Any:
    """Hook for train identification (issue 4): ``identification.identify``.

    Imported at call time so the core works before and without the identification module.
    """
    identification = importlib.import_module("app.processing.identification")
    return identification.identify(acc_g, fs_hz, references)


def _speed_from_main_impacts(
    impact_times_s: np.ndarray, strength: np.ndarray, p: ProcessingParams
) -> Any:
    """Reference-free speed from the impacts left after dropping weak secondary bursts.

    The weak-burst radius is a distance, so it needs a speed: start at the slowest plausible
    speed (widest radius in time) and iterate once on the result.
    """
    v = p.speed_restart_mps
    est = None
    for _ in range(2):
        kept = drop_weak_bursts(impact_times_s, strength, v)
        if kept.size < 2:
            return None
        est = speed.speed_from_impacts(kept)
        v = float(est.speed_mps)
        if not np.isfinite(v) or v <= 0:
            return None
    return est


def _void_contact(
    void_times_s: np.ndarray, wheel_times_s: np.ndarray, speed_mps: float, p: ProcessingParams
) -> bool:
    """True if enough void-contact bursts lie near the wheels (a hanging sleeper)."""
    if void_times_s.size < p.void_min_bursts or wheel_times_s.size == 0:
        return False
    dist_m = np.abs(void_times_s[:, None] - wheel_times_s[None, :]).min(axis=1) * speed_mps
    return int(np.sum(dist_m <= p.void_burst_reach_m)) >= p.void_min_bursts


def _rejected(
    recording: Recording,
    params: ProcessingParams,
    reason: str,
    *,
    peak_acc_g: float,
    flags: list[str],
    transient_end_s: float | None = None,
) -> PassageResult:
    """The ``status="rejected"`` result with ``reason`` and the flags raised so far."""
    return PassageResult(
        status="rejected",
        reject_reason=reason,
        fs_hz=float(recording.fs_hz),
        duration_s=float(recording.acc_g.size / recording.fs_hz),
        peak_acc_g=float(peak_acc_g),
        algorithm_version=ALGORITHM_VERSION,
        params=params.as_dict(),
        flags=flags,
        transient_end_s=transient_end_s,
    )


def analyse_passage(
    recording: Recording,
    *,
    speed_mps: float | None = None,
    references: Any = None,
    params: ProcessingParams | None = None,
    beta_prior: tuple[float, float] | None = None,
) -> PassageResult:
    """Analyse one passage: screening, speed, displacement, axles, bogies, indicators.

    Parameters
    ----------
    recording : Recording
        Acceleration in g (positive down) and sample rate.
    speed_mps : float or None
        Known train speed, m/s (``speed_source="given"``). Otherwise identified against
        ``references`` when they match, else estimated from the recording.
    references : identification.ReferenceSet or None
        Reference passages of this crossing for train type and speed (paper section 5).
    params : ProcessingParams or None
        Defaults to ``ProcessingParams()``.
    beta_prior : (float, float) or None
        (mean, std) of the basin stiffness parameter beta, 1/m, known from earlier passages
        over the same crossing (:func:`app.processing.basin.pool_beta` of their own betas),
        passed to the reconstruction (robust method). None (default): this passage alone,
        and the result is exactly the one without this argument. With a prior the result
        depends on it as well as on ``ALGORITHM_VERSION`` and ``params``: it is recorded in
        the result's ``params["basin_beta_prior"]`` (``[mean, std]``), next to the
        passage's own ``basin_beta_own_per_m``, its std ``basin_beta_std_per_m`` and the
        combined ``basin_beta_per_m`` (these basin keys are present whenever the basin fit ran).

    Returns
    -------
    PassageResult
        ``status="ok"`` with indicators, or ``"rejected"`` with ``reject_reason``. Times
        (``axles``, ``bogies``) are seconds from the first recorded sample; the arrays
        (``displacement_mm``, ``band_disp_mm``, ``at_rest``) start after the transient cut,
        i.e. at ``duration_s - displacement_mm.size / fs_hz``.
    """
    p = params or ProcessingParams()
    acc = np.asarray(recording.acc_g, dtype=float)
    fs = float(recording.fs_hz)
    scr = screening.screen(acc, fs, sensor_range_g=p.sensor_range_g, min_peak_g=p.min_peak_g)
    flags = list(scr.flags)
    # A step that rules the passage out raises: the passage then comes back rejected, the
    # flags raised so far kept.
    try:
        a, t0_s = _analysed_samples(acc, fs, scr, p)
        # Impacts once: they mark the axles for the robust at-rest mask and for axles.py. Bursts
        # of a voided sleeper closing its gap are set apart (their energy is below 300 Hz).
        bursts = impacts.find_bursts(a, fs)
        impact_times = np.asarray(bursts.wheel_times_s, dtype=float)
        spd = _passage_speed(
            a, fs, speed_mps, references, impact_times, bursts.wheel_strength_g, p, flags
        )
        if _void_contact(bursts.void_times_s, impact_times, spd.speed_mps, p):
            flags.append("void_contact_bursts")
        rec = _reconstruct(a, fs, spd.speed_mps, impact_times, p, beta_prior, flags)
    except _RejectionError as rejection:
        return _rejected(
            recording,
            p,
            rejection.reason,
            peak_acc_g=scr.peak_acc_g,
            flags=flags,
            transient_end_s=scr.transient_end_s,
        )
    disp = np.asarray(rec.disp_mm, dtype=float)
    det = _axles_and_bogies(disp, fs, spd.speed_mps, impact_times, bursts.wheel_strength_g, p)
    ind = _passage_indicators(a, disp, fs, spd.speed_mps, det, p)
    flags += det.flags + ind.flags
    if ind.max_disp_mm is not None and ind.max_disp_mm > p.disp_limit_mm:
        flags.append("max_disp_above_limit")
    return _ok_result(
        fs_hz=fs,
        duration_s=float(acc.size / fs),
        p=p,
        flags=flags,
        spd=spd,
        rec=rec,
        det=det,
        ind=ind,
        t0_s=t0_s,
        transient_end_s=scr.transient_end_s,
        disp_mm=disp,
    )


class _RejectionError(Exception):
    """A step of :func:`analyse_passage` ruled the passage out (``reason``: the reject reason).

    Raised by the steps, turned into the ``status="rejected"`` result by ``analyse_passage``:
    a passage never raises out of the pipeline for its data.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _analysed_samples(
    acc_g: np.ndarray, fs_hz: float, scr: screening.Screening, p: ProcessingParams
) -> tuple[np.ndarray, float]:
    """The acceleration analysed (g) and its start (s from the first sample).

    Screening's verdict, then the wake-up transient cut. Raises :class:`_RejectionError` when
    screening rejects the recording or too little is left after the cut.
    """
    if not scr.accepted:
        raise _RejectionError(scr.reason or "rejected by screening")
    start = int(scr.start_index) if p.cut_transient else 0
    a = acc_g[start:]
    if a.size < fs_hz:  # the reconstruction needs at-rest gaps; 1 s is the file minimum too
        raise _RejectionError(
            f"too short after the wake-up transient cut: {a.size / fs_hz:.2f} s left"
        )
    return a, start / fs_hz


@dataclass(frozen=True)
class _PassageSpeed:
    """The train speed used for the passage and where it comes from.

    Attributes
    ----------
    speed_mps : float
        Speed, m/s.
    source : SpeedSource
        ``"given"``, ``"identified"`` or ``"estimated"``.
    uncertainty_mps : float or None
        Uncertainty, m/s (None for a given speed).
    identification : Any
        The identification result (train type, similarities), or None without references or
        when identification failed.
    """

    speed_mps: float
    source: SpeedSource
    uncertainty_mps: float | None
    identification: Any


def _passage_speed(
    a: np.ndarray,
    fs_hz: float,
    speed_mps: float | None,
    references: Any,
    impact_times_s: np.ndarray,
    impact_strength: np.ndarray,
    p: ProcessingParams,
    flags: list[str],
) -> _PassageSpeed:
    """Speed: given > identified against the references > estimated from the recording.

    Appends the speed flags to ``flags``. Raises :class:`_RejectionError` when the speed has
    to be estimated and cannot be.
    """
    speed_mps = _valid_given_speed(speed_mps, flags)
    ident = _identification(a, fs_hz, references, flags)
    uncertainty: float | None = None
    source: SpeedSource
    if speed_mps is not None:
        v, source = float(speed_mps), "given"
    elif ident is not None and ident.train_type is not None and ident.speed_mps is not None:
        v, source = float(ident.speed_mps), "identified"
        uncertainty = p.identified_speed_rel_uncertainty * v
    else:
        est = _estimated_speed(a, fs_hz, impact_times_s, impact_strength, p, flags)
        v, source = float(est.speed_mps), "estimated"
        uncertainty = float(est.uncertainty_mps)
        flags.append(f"speed_method:{est.method}")
    if not p.speed_range_mps[0] <= v <= p.speed_range_mps[1]:
        flags.append("speed_implausible")
    if uncertainty is not None and uncertainty > p.max_speed_rel_uncertainty * v:
        flags.append("speed_uncertain")
    return _PassageSpeed(v, source, uncertainty, ident)


def _valid_given_speed(speed_mps: float | None, flags: list[str]) -> float | None:
    """The given speed, m/s, or None; a given speed that is no speed is ignored and flagged."""
    if speed_mps is not None and not (np.isfinite(speed_mps) and speed_mps > 0):
        flags.append(f"given_speed_invalid: {speed_mps!r}")
        return None
    return speed_mps


def _identification(a: np.ndarray, fs_hz: float, references: Any, flags: list[str]) -> Any:
    """Train identification against ``references`` (None without them or when it fails)."""
    if references is None:
        return None
    try:
        return _identify(a, fs_hz, references)
    except (ValueError, FloatingPointError) as err:
        # Identification is an aid: without it the passage is still analysed.
        flags.append(f"identification_failed: {' '.join(str(err).split())}")
        return None


def _estimated_speed(
    a: np.ndarray,
    fs_hz: float,
    impact_times_s: np.ndarray,
    impact_strength: np.ndarray,
    p: ProcessingParams,
    flags: list[str],
) -> speed.SpeedEstimate:
    """Reference-free speed estimate, retried when outside the usual speeds at a crossing.

    Raises :class:`_RejectionError` (``"speed unknown: ..."``) without a positive estimate.
    """
    try:
        est = speed.estimate_speed(a, fs_hz, impact_times_s=impact_times_s)
    except (ValueError, FloatingPointError) as err:
        est, why = None, str(err)
    else:
        why = "no estimate"
    if est is None or not np.isfinite(est.speed_mps) or est.speed_mps <= 0:
        raise _RejectionError(f"speed unknown: {why}")
    lo, hi = p.speed_retry_range_mps
    if not lo <= est.speed_mps <= hi and impact_times_s.size >= 4:
        est = _retried_speed(est, impact_times_s, impact_strength, p, flags)
    return est


def _retried_speed(
    est: speed.SpeedEstimate,
    impact_times_s: np.ndarray,
    impact_strength: np.ndarray,
    p: ProcessingParams,
    flags: list[str],
) -> speed.SpeedEstimate:
    """Retry of an estimate outside ``p.speed_retry_range_mps``: main impacts, then intervals.

    Secondary bursts (a wheel hitting wing rail and nose, a void closing) make the shortest
    recurring impact interval intra-wheel: speeds of 100-180 m/s. Retry on the main impacts
    only; if still outside, on the intervals a plausible speed can give (wheelbases). The
    first retry inside the range replaces ``est`` and is flagged.
    """
    lo, hi = p.speed_retry_range_mps
    alt = _speed_from_main_impacts(impact_times_s, impact_strength, p)
    if alt is not None and lo <= alt.speed_mps <= hi:
        flags.append("speed_from_main_impacts")
        return alt
    alt = speed.speed_from_impacts(impact_times_s, max_speed_mps=hi)
    if alt.method != "fallback_default" and lo <= alt.speed_mps <= hi:
        flags.append("speed_from_plausible_intervals")
        return alt
    return est


def _reconstruct(
    a: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    impact_times_s: np.ndarray,
    p: ProcessingParams,
    beta_prior: tuple[float, float] | None,
    flags: list[str],
) -> reconstruction.Reconstruction:
    """Sleeper displacement reconstruction with the pipeline's parameters, and its flags.

    Raises :class:`_RejectionError` (``"processing failed: ..."``) when it fails on the data.
    """
    try:
        rec = reconstruction.reconstruct_displacement(
            a,
            fs_hz,
            speed_mps,
            method=p.method,
            axle_times_s=impact_times_s,
            uncertain_above=p.max_disp_rel_uncertainty,
            basin_beta_prior=beta_prior,
        )
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as err:
        raise _RejectionError(f"processing failed: {err}") from err
    if rec.params.get("uncertain"):
        flags.append("displacement_uncertain")
    if rec.params.get("lead_in_zeroed_s", 0.0) > 0.0:
        # Wake-up remains the screening left before the first axle, zeroed by the
        # reconstruction (its at-rest lead-in was many times louder than the noise floor).
        flags.append("lead_in_zeroed")
    return rec


def _axles_and_bogies(
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    impact_times_s: np.ndarray,
    impact_strength: np.ndarray,
    p: ProcessingParams,
) -> AxleDetection:
    """Axles and bogies from the wheel impacts and the displacement (mm), pipeline parameters."""
    return find_axles_and_bogies(
        disp_mm,
        fs_hz,
        speed_mps,
        impact_times_s=impact_times_s,
        impact_strength=impact_strength,
        wheelbase_range_m=p.wheelbase_range_m,
        merge_m=p.impact_merge_m,
        min_load_fraction=p.min_load_fraction,
        axle_window_m=p.axle_window_m,
    )


def _passage_indicators(
    a: np.ndarray,
    disp_mm: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    det: AxleDetection,
    p: ProcessingParams,
) -> Indicators:
    """The passage's indicators (acceleration in g, displacement in mm), pipeline parameters."""
    return compute_indicators(
        a,
        disp_mm,
        fs_hz,
        speed_mps,
        det,
        band_wavelengths_m=p.band_wavelengths_m,
        long_wave_m=p.long_wave_m,
        quasi_static_m=p.quasi_static_m,
        grid_m=p.grid_m(),
    )


def _ok_result(
    *,
    fs_hz: float,
    duration_s: float,
    p: ProcessingParams,
    flags: list[str],
    spd: _PassageSpeed,
    rec: reconstruction.Reconstruction,
    det: AxleDetection,
    ind: Indicators,
    t0_s: float,
    transient_end_s: float | None,
    disp_mm: np.ndarray,
) -> PassageResult:
    """The ``status="ok"`` result; axle and bogie times shifted by ``t0_s`` (the cut, s) onto
    the recording's time base."""
    ident = spd.identification
    return PassageResult(
        status="ok",
        reject_reason=None,
        fs_hz=fs_hz,
        duration_s=duration_s,
        peak_acc_g=ind.peak_acc_g,
        algorithm_version=ALGORITHM_VERSION,
        params={**p.as_dict(), **_basin_params(rec.params)},
        flags=flags,
        speed_mps=spd.speed_mps,
        speed_source=spd.source,
        speed_uncertainty_mps=spd.uncertainty_mps,
        train_type=getattr(ident, "train_type", None),
        train_subtype=getattr(ident, "train_subtype", None),
        similarity=_opt_float(getattr(ident, "similarity", None)),
        similarities={k: float(s) for k, s in (getattr(ident, "similarities", None) or {}).items()},
        reference_set_version=getattr(ident, "reference_set_version", None),
        cutoff_hz=_opt_float(rec.cutoff_hz),
        axles=[
            Axle(t_s=t0_s + float(t), disp_mm=float(d))
            for t, d in zip(det.axle_times_s, det.axle_disp_mm, strict=True)
        ],
        bogies=[
            Bogie(t_s=t0_s + float(t), max_disp_mm=float(d))
            for t, d in zip(det.bogie_times_s, det.bogie_max_disp_mm, strict=True)
        ],
        max_disp_mm=ind.max_disp_mm,
        mean_axle_max_disp_mm=ind.mean_axle_max_disp_mm,
        last_bogie_max_disp_mm=ind.last_bogie_max_disp_mm,
        band_rms_mm=ind.band_rms_mm,
        long_wave_energy_share=ind.long_wave_energy_share,
        quasi_static_max_disp_mm=ind.quasi_static_max_disp_mm,
        transient_end_s=transient_end_s,
        last_bogie_signature_mm=ind.last_bogie_signature_mm,
        displacement_mm=disp_mm,
        band_disp_mm=ind.band_disp_mm,
        at_rest=None if rec.at_rest is None else np.asarray(rec.at_rest, dtype=bool),
    )


_BASIN_KEYS = (
    "basin_beta_per_m",
    "basin_beta_std_per_m",
    "basin_beta_own_per_m",
    "basin_beta_prior",
)


def _basin_params(rec_params: dict[str, Any]) -> dict[str, Any]:
    """The reconstruction's beta bookkeeping, stored with the result (why: the worker pools
    the own betas of earlier passages of a crossing into the next one's prior, and a result
    computed with a prior must say which). NaN becomes None (JSON)."""
    out: dict[str, Any] = {}
    for key in _BASIN_KEYS:
        if key in rec_params:
            val = rec_params[key]
            out[key] = [float(x) for x in val] if isinstance(val, list) else _opt_float(val)
    return out


def _opt_float(x: Any) -> float | None:
    """``float(x)`` or ``None`` for missing / non-finite values (JSON has no NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def stored_beta_prior(params: dict[str, Any] | None) -> tuple[float, float] | None:
    """The beta prior a stored result was computed with (``params["basin_beta_prior"]``), or
    None: what a recomputation from the raw file must pass to ``analyse_passage`` to give the
    same displacement as the stored indicators."""
    val = (params or {}).get("basin_beta_prior")
    if not isinstance(val, list | tuple) or len(val) != 2:
        return None
    mean, std = (_opt_float(v) for v in val)
    if mean is None or std is None or mean <= 0 or std <= 0:
        return None
    return mean, std
