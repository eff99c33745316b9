"""Train type and speed identification against reference passages (paper section 5).

A reference set holds labelled passages of one crossing (train type, speed in m/s, the sleeper
acceleration). Identification follows the paper, section 5 and Eqs. (12)-(14):

1. every signal is low-pass filtered at 20 Hz (zero-phase Butterworth) and resampled to 1 kHz;
2. the first and last bogie of every reference are dropped (symmetry between facing and
   trailing moves, and no sensor wake-up transient in the reference);
3. several references of one type are stacked end to end, each RMS-normalised;
4. each reference is time-scaled to every speed of a grid (20-60 m/s in 0.1 m/s steps by
   default): a reference recorded at ``v0`` passes at speed ``v`` in ``v0 / v`` of the time;
5. the references are cross-correlated with the RMS-normalised unknown passage, normalised so a
   signal correlated with itself gives exactly 1 (Eq. 13), and the best speed is taken (Eq. 14);
6. a class (X2 and X31 together) is identified when the similarity is at least 0.80, and its
   subtypes are told apart at 0.95 where the crossing allows it (soft rail pads, Höör).

The normalisation is local: at every lag the product sum is divided by the norm of the
reference and by the norm of the part of the unknown under the reference
(``sum r u / (|r| |u_window|)``, a Cauchy-Schwarz bound of 1). So a perfect match with one of
the stacked references gives 1, the unknown's own first and last bogies and anything outside
the window do not dilute it, and the seams between stacked references never contribute.
"Stacking" is therefore evaluated as one batch of references whose best member wins.
Additions to the paper, each a parameter of :class:`IdentificationParams` (docs/identification.md
has the reasons and figures): a running-median detrend, a coverage floor (a short reference
fitting one part of a longer train is penalised by what it leaves unexplained), an onset guard
against wake-up remains, and a wheelbase check on the wheel impacts (X2 and X31 are near
speed-scaled copies; the check rejects a match at the scaled, wrong speed).

Speed of the batched correlation (the whole speed grid in a handful of transforms):
the filtered signals have no content above ~25 Hz, so the correlation itself is evaluated at
``fs_hz / corr_decimation`` (100 Hz): each reference is gathered at every grid speed directly on
that rate (linear interpolation of the 1 kHz reference), the 2-D array of scaled references is
transformed with one batched ``rfft`` per reference (cached in the reference set, as the set is
fixed for a crossing), multiplied by one ``rfft`` of the unknown, and brought back with one
batched ``irfft`` (lags every 10 ms), the peak value refined by parabolic interpolation at every
local maximum. The few grid speeds next to each type's optimum are then re-evaluated exactly at
1 kHz. :func:`identify_loop` is the plain per-speed loop at 1 kHz, kept as the executable
specification the batched path is tested against.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy import fft as sp_fft
from scipy import signal
from scipy.ndimage import uniform_filter1d

from app.processing.train_classes import DEFAULT_CLASSES


@dataclass(frozen=True)
class IdentificationParams:
    """Parameters of the identification (paper section 5 defaults).

    Attributes
    ----------
    fs_hz : float
        Processing rate after resampling, Hz (paper: 1 kHz).
    lowpass_hz : float
        Low-pass corner, Hz (paper: 20 Hz). Zero-phase Butterworth of ``filter_order``.
    highpass_hz : float or None
        Optional linear high-pass corner, Hz (not in the paper; default off, see
        ``detrend_window_s``).
    detrend_window_s : float or None
        Running-median trend removed after the low-pass, s (not in the paper). A slow drift
        (the paper's own noise model has a sine at 1 / (2 T), 0.1 Hz for a 5 s record)
        survives a 20 Hz low-pass and would weigh in the energy normalisation; the bogie
        pattern oscillates about zero several times a second. ``None`` keeps the paper's
        low-pass only.
    filter_order : int
        Butterworth order (applied forwards and backwards).
    speed_min_mps, speed_max_mps, speed_step_mps : float
        Speed grid, m/s (paper: 20-60 m/s in 0.1 m/s steps, 401 speeds).
    type_threshold : float
        Similarity from which a class is identified (paper Eq. 14: 0.80).
    subtype_threshold : float
        Similarity from which a subtype is separated where the crossing allows it (paper: 0.95).
    corr_decimation : int
        The batched correlation runs at ``fs_hz / corr_decimation`` (10 gives 100 Hz, four
        times the 25 Hz the filtered signals reach; see the module notes).
    coverage_tolerance : float
        A reference explains a share ``kappa`` of its own passage's energy (all but the dropped
        first and last bogie). The unknown's energy under the reference is floored at
        ``coverage_tolerance * kappa`` of its total, so a short reference matching one part of
        a longer train (a 2-car unit inside an X2) is penalised by the unexplained energy.
    impact_highpass_hz : float
        Wheel impacts used to locate the bogies of a reference are taken above this, Hz.
    bogie_window_m : float
        Length of travel over which the impact energy is smoothed to merge the axles of one
        bogie when locating bogies in a reference, m.
    min_bogie_spacing_m : float
        Smallest distance between two bogie centres, m.
    bogie_rel_height : float
        A bogie's smoothed energy must reach this share of the largest one.
    refine_speed : bool
        Parabolic interpolation of the best speed between grid points.
    wheelbase_tolerance : float or None
        Wheelbase check (not in the paper): a candidate type at its best speed ``v`` predicts
        the time between the two wheel impacts of a bogie, ``wheelbase / v``, with the
        wheelbase measured on the type's references. Candidates whose prediction misses the
        unknown's median within-bogie impact interval by more than this relative amount are
        not identified. It resolves the near speed-scaled layouts (an X2 reference matches an
        X31 at 0.93 times its speed, but its wheelbase then predicts 15 % too long an interval).
        ``None`` disables it.
    wheelbase_range_m : (float, float)
        Axle spacings counted as within one bogie, m.
    subtype_rule : {"similarity", "wheelbase"}
        ``"similarity"`` (paper): a subtype is separated when exactly one member reaches
        ``subtype_threshold`` and the set is separable. ``"wheelbase"`` (not in the paper):
        when exactly one member of the identified class passes the wheelbase check (all
        members checked), whatever the similarity level and the set's separability.
    onset_guard : bool
        Treat as missing the start of the unknown while its 50 ms energy is four times above
        anything in the rest of the record (95th percentile): the remains of a wake-up
        transient that screening did not cut (see :func:`_onset_guard`).
    """

    fs_hz: float = 1000.0
    lowpass_hz: float = 20.0
    highpass_hz: float | None = None
    detrend_window_s: float | None = 1.0
    filter_order: int = 4
    speed_min_mps: float = 20.0
    speed_max_mps: float = 60.0
    speed_step_mps: float = 0.1
    type_threshold: float = 0.80
    subtype_threshold: float = 0.95
    corr_decimation: int = 10
    coverage_tolerance: float = 0.85
    impact_highpass_hz: float = 100.0
    bogie_window_m: float = 3.0
    min_bogie_spacing_m: float = 4.5
    bogie_rel_height: float = 0.02
    refine_speed: bool = True
    onset_guard: bool = True
    subtype_rule: str = "similarity"
    wheelbase_tolerance: float | None = 0.05
    wheelbase_range_m: tuple[float, float] = (1.4, 3.6)

    def speed_grid(self) -> np.ndarray:
        """The speed grid, m/s, shape (n_speeds,)."""
        n = round((self.speed_max_mps - self.speed_min_mps) / self.speed_step_mps) + 1
        return np.round(self.speed_min_mps + self.speed_step_mps * np.arange(n), 6)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULT_PARAMS = IdentificationParams()


@dataclass(frozen=True)
class LabelledPassage:
    """One known passage used as a reference.

    Attributes
    ----------
    acc_g : ndarray, shape (n,)
        Vertical sleeper acceleration, g, positive down.
    fs_hz : float
        Sampling rate, Hz.
    train_type : str
        Train type label as recorded (e.g. ``"X2"``), grouped by this label.
    speed_mps : float
        Train speed, m/s.
    source : str or None
        Where it came from (file name, passage id), for the report only.
    train_class : str or None
        Class the type belongs to (``"X2/X31"``); overrides the set's class mapping.
    """

    acc_g: np.ndarray
    fs_hz: float
    train_type: str
    speed_mps: float
    source: str | None = None
    train_class: str | None = None


@dataclass(frozen=True)
class ReferenceSegment:
    """One prepared reference: filtered, at ``params.fs_hz``, first/last bogie dropped.

    Attributes
    ----------
    train_type : str
    speed_mps : float
    acc : ndarray
        Trimmed, low-passed signal at the processing rate, RMS-normalised (dimensionless).
    start_s, end_s : float
        Kept part of the original recording, s from its first sample.
    n_bogies : int
        Bogies found in the reference (two of them dropped).
    energy_fraction : float
        Share of the filtered passage's energy inside the kept part (``kappa``).
    wheelbase_m : float or None
        Median within-bogie axle spacing from the reference's wheel impacts, m.
    source : str or None
    """

    train_type: str
    speed_mps: float
    acc: np.ndarray
    start_s: float
    end_s: float
    n_bogies: int
    energy_fraction: float = 1.0
    wheelbase_m: float | None = None
    source: str | None = None


class ReferenceError(ValueError):
    """A labelled passage that cannot serve as a reference (too few bogies, bad label)."""


@dataclass
class ReferenceSet:
    """The reference passages of one crossing, grouped by train type, with a content version.

    Attributes
    ----------
    segments : tuple of ReferenceSegment
    classes : dict
        Train type -> class name for every type in the set.
    separable : dict
        Class name -> whether its subtypes are told apart at ``subtype_threshold`` (decided
        when the set is built, see :func:`build_reference_set`).
    params : IdentificationParams
    version : str
        sha256 hex of the content (params, labels, classes, the prepared signals).
    skipped : list of (source, reason)
        Inputs that were not usable as references (not part of the version).
    """

    segments: tuple[ReferenceSegment, ...]
    classes: dict[str, str]
    separable: dict[str, bool]
    params: IdentificationParams = DEFAULT_PARAMS
    version: str = ""
    skipped: list[tuple[str, str]] = field(default_factory=list)
    _cache: dict[Any, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        computed = _content_version(self.segments, self.classes, self.separable, self.params)
        if self.version and self.version != computed:
            raise ValueError("reference set version does not match its content")
        self.version = computed

    @property
    def train_types(self) -> list[str]:
        """Train types with at least one reference, sorted."""
        return sorted({s.train_type for s in self.segments})

    def class_of(self, train_type: str) -> str:
        return self.classes.get(train_type, train_type)

    def members(self, class_name: str) -> list[str]:
        return sorted(t for t in self.train_types if self.class_of(t) == class_name)

    def summary(self) -> dict[str, Any]:
        """JSON-ready description: version, references per type, classes, separability."""
        per_type: dict[str, list[dict[str, Any]]] = {}
        for s in self.segments:
            per_type.setdefault(s.train_type, []).append(
                {
                    "speed_mps": s.speed_mps,
                    "source": s.source,
                    "duration_s": round(s.acc.size / self.params.fs_hz, 3),
                    "n_bogies": s.n_bogies,
                }
            )
        return {
            "version": self.version,
            "types": per_type,
            "classes": dict(self.classes),
            "separable": dict(self.separable),
            "skipped": [list(x) for x in self.skipped],
        }

    def to_bytes(self) -> bytes:
        """Serialise to ``.npz`` bytes (what the service stores); see :meth:`from_bytes`."""
        meta = {
            "version": self.version,
            "params": self.params.as_dict(),
            "classes": self.classes,
            "separable": self.separable,
            "segments": [{k: v for k, v in asdict(s).items() if k != "acc"} for s in self.segments],
        }
        buf = io.BytesIO()
        arrays = {f"seg{i}": s.acc for i, s in enumerate(self.segments)}
        np.savez_compressed(buf, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> ReferenceSet:
        """Inverse of :meth:`to_bytes`; raises ``ValueError`` if the content does not match
        its recorded version."""
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            segs = tuple(
                ReferenceSegment(acc=np.asarray(z[f"seg{i}"], float), **m)
                for i, m in enumerate(meta["segments"])
            )
        return cls(
            segments=segs,
            classes=dict(meta["classes"]),
            separable={k: bool(v) for k, v in meta["separable"].items()},
            params=IdentificationParams(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in meta["params"].items()}
            ),
            version=meta["version"],
        )


@dataclass(frozen=True)
class Identification:
    """Result of identifying one passage.

    Attributes
    ----------
    train_type : str or None
        Identified class (``"X2/X31"``, ``"freight"``), ``None`` when nothing reaches
        ``type_threshold`` (the caller then falls back to the reference-free speed).
    train_subtype : str or None
        Separated subtype (``"X2"`` or ``"X31"``) when the class is separable at this crossing
        and exactly one member reaches ``subtype_threshold``.
    similarity : float
        Similarity of ``best_type`` (also when nothing is identified).
    similarities : dict
        Best similarity per candidate train type (as labelled), each at its own best speed.
    speed_mps : float or None
        Speed of the identified class's best match, m/s; ``None`` when not identified.
    reference_set_version : str
    best_type : str or None
        Train type (label) with the highest similarity among those passing the wheelbase check
        (among all when none passes), whether or not it reaches the threshold.
    candidate_speeds_mps : dict
        Best speed per candidate train type, m/s.
    offset_s : float or None
        Time in the unknown passage where the best reference's kept part starts, s.
    wheelbase_mismatch : dict
        Per candidate type: relative miss of the within-bogie impact interval its best speed
        predicts (see ``IdentificationParams.wheelbase_tolerance``); ``None`` where it cannot
        be checked. Types beyond the tolerance are not identified.
    """

    train_type: str | None
    train_subtype: str | None
    similarity: float
    similarities: dict[str, float]
    speed_mps: float | None
    reference_set_version: str
    best_type: str | None = None
    candidate_speeds_mps: dict[str, float] = field(default_factory=dict)
    offset_s: float | None = None
    wheelbase_mismatch: dict[str, float | None] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------- preprocessing


@lru_cache(maxsize=32)
def _sos(fs_hz: float, low_hz: float, high_hz: float | None, order: int) -> np.ndarray:
    if high_hz:
        return signal.butter(order, [high_hz, low_hz], btype="bandpass", fs=fs_hz, output="sos")
    return signal.butter(order, low_hz, btype="lowpass", fs=fs_hz, output="sos")


def _zero_phase_gain(f_hz: np.ndarray, params: IdentificationParams) -> np.ndarray:
    """|H(f)|^2 of the forward-backward Butterworth filter (the zero-phase response)."""
    g = 1.0 / (1.0 + (np.abs(f_hz) / params.lowpass_hz) ** (2 * params.filter_order))
    if params.highpass_hz:
        with np.errstate(divide="ignore"):
            g = g / (
                1.0
                + (params.highpass_hz / np.maximum(np.abs(f_hz), 1e-12))
                ** (2 * params.filter_order)
            )
    return g


def _refilter_gain(f_hz: np.ndarray, scale: np.ndarray, params: IdentificationParams) -> np.ndarray:
    """Gain that turns a reference filtered at its own speed into one filtered at speed v.

    A reference scaled by ``s = v / v0`` carries the filter response moved to ``s f``; the
    unknown at speed v carries it at ``f``. The ratio ``H(f) / H(f / s)`` (capped at 1: what
    the reference's filter removed is gone) makes the two comparable; it is exactly 1 at
    ``s = 1``, so a passage against its own reference gives similarity 1.

    Returns shape ``(scale.size, f_hz.size)``.
    """
    target = _zero_phase_gain(f_hz, params)[None, :]
    own = _zero_phase_gain(f_hz[None, :] / scale[:, None], params)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(own > 0, target / own, 0.0)
    return np.minimum(g, 1.0)


def preprocess(
    acc_g: np.ndarray, fs_hz: float, params: IdentificationParams = DEFAULT_PARAMS
) -> np.ndarray:
    """Low-pass at ``params.lowpass_hz`` and resample to ``params.fs_hz`` (paper section 5).

    Parameters
    ----------
    acc_g : ndarray, shape (n,)
        Sleeper acceleration, g.
    fs_hz : float
        Its sampling rate, Hz.

    Returns
    -------
    ndarray, shape (m,)
        Filtered signal at ``params.fs_hz`` (g), linear trend removed. When ``fs_hz`` is an integer
        multiple of the target rate a polyphase decimation is used, otherwise the low-passed
        signal is interpolated onto the target grid (it is band-limited far below both rates).
    """
    x = np.asarray(acc_g, dtype=float).ravel()
    if x.size < 4 or not np.all(np.isfinite(x)):
        raise ValueError("acceleration must be finite with at least 4 samples")
    x = x - np.median(x)
    target = params.fs_hz
    ratio = fs_hz / target
    if abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1:
        k = round(ratio)
        if k > 1:
            # Polyphase anti-alias FIR and decimation in one step; the 20 Hz filter follows at
            # the low rate where it is cheap and numerically comfortable.
            x = signal.resample_poly(x, 1, k)
        sos = _sos(target, params.lowpass_hz, params.highpass_hz, params.filter_order)
        y = signal.sosfiltfilt(sos, x, padlen=_padlen(x.size, target, params))
    else:
        y_hi = signal.sosfiltfilt(
            _sos(fs_hz, params.lowpass_hz, params.highpass_hz, params.filter_order),
            x,
            padlen=_padlen(x.size, fs_hz, params),
        )
        t_out = np.arange(math.floor((x.size - 1) * target / fs_hz) + 1) / target
        y = np.interp(t_out, np.arange(x.size) / fs_hz, y_hi)
    if params.detrend_window_s:
        y = y - _running_median_trend(y, target, params.detrend_window_s)
    return y


def _running_median_trend(y: np.ndarray, fs_hz: float, window_s: float) -> np.ndarray:
    """Slow trend of a low-passed signal: running median over ``window_s``, no ringing.

    Computed at 1/10 of the rate (the trend is far slower) and interpolated back. A linear
    high-pass would do the same to a drift but spreads a wake-up burst's remains over a second
    each way; the median follows the burst's slow offset and leaves the train alone (its
    acceleration oscillates about zero several times per second).
    """
    from scipy.ndimage import median_filter

    step = 10
    coarse = y[::step]
    w = max(3, round(window_s * fs_hz / step) | 1)
    trend = median_filter(coarse, size=w, mode="nearest")
    return np.interp(np.arange(y.size), np.arange(coarse.size) * step, trend)


def _padlen(n: int, fs_hz: float, params: IdentificationParams) -> int:
    corner = params.highpass_hz or params.lowpass_hz
    return int(min(n - 1, 3.0 * fs_hz / corner))


def _rms_normalise(x: np.ndarray) -> np.ndarray:
    rms = float(np.sqrt(np.mean(x * x))) if x.size else 0.0
    if not rms > 0:
        raise ReferenceError("signal has zero energy")
    return x / rms


# --------------------------------------------------------------------------- references


def find_bogie_centres(
    acc_g: np.ndarray,
    fs_hz: float,
    speed_mps: float,
    params: IdentificationParams = DEFAULT_PARAMS,
) -> np.ndarray:
    """Bogie centres of a passage from its wheel impacts, s from the first sample (increasing).

    Every wheel crossing the transition gives a broadband impact; the energy above
    ``impact_highpass_hz`` is smoothed by a triangle of ``2 * bogie_window_m`` of travel (the
    two impacts of a bogie, 1.8-3 m apart, merge into one hump) and the humps at least
    ``min_bogie_spacing_m`` apart, above ``bogie_rel_height`` of the largest and ten times the
    noise floor, are the bogies. The low-frequency band is not used: with stiff pads its noise
    in the lead-in reaches half the bogie level (synthetic validation), the impacts stand
    10-100 times above theirs. Only the first and the last hump are used (to drop those
    bogies), so merged bogies of coupled cars in the middle do not matter.
    """
    a = np.asarray(acc_g, dtype=float)
    hp_hz = min(params.impact_highpass_hz, 0.4 * fs_hz)
    sos = signal.butter(4, hp_hz, btype="highpass", fs=fs_hz, output="sos")
    hp = signal.sosfiltfilt(sos, a - np.mean(a))
    win = max(1, round(params.bogie_window_m / speed_mps * fs_hz))
    env = uniform_filter1d(uniform_filter1d(hp * hp, win, mode="constant"), win, mode="constant")
    floor = float(np.percentile(env, 10))
    dist = max(1, round(params.min_bogie_spacing_m / speed_mps * fs_hz))
    height = max(params.bogie_rel_height * float(env.max()), 10.0 * floor)
    peaks, _ = signal.find_peaks(env, height=height, distance=dist)
    return peaks / fs_hz


def impact_times(acc_g: np.ndarray, fs_hz: float) -> np.ndarray:
    """Wheel impact times, s (:func:`app.processing.impacts.find_wheel_impacts`)."""
    from app.processing.impacts import find_wheel_impacts

    return np.asarray(find_wheel_impacts(np.asarray(acc_g, float), float(fs_hz)), float)


def _wheelbase_m(
    times_s: np.ndarray, speed_mps: float, params: IdentificationParams
) -> float | None:
    """Median spacing of consecutive impacts that fall in ``wheelbase_range_m`` at a speed."""
    if times_s.size < 2:
        return None
    d = np.diff(times_s) * speed_mps
    lo, hi = params.wheelbase_range_m
    d = d[(d >= lo) & (d <= hi)]
    return float(np.median(d)) if d.size >= 2 else None


def prepare_reference(
    passage: LabelledPassage, params: IdentificationParams = DEFAULT_PARAMS
) -> ReferenceSegment:
    """Filter, resample, drop the first and last bogie and RMS-normalise one reference."""
    if not (np.isfinite(passage.speed_mps) and passage.speed_mps > 0):
        raise ReferenceError(f"bad speed {passage.speed_mps!r} m/s")
    if not passage.train_type:
        raise ReferenceError("missing train type")
    x = preprocess(passage.acc_g, passage.fs_hz, params)
    fs = params.fs_hz
    centres_s = find_bogie_centres(passage.acc_g, passage.fs_hz, passage.speed_mps, params)
    if centres_s.size < 3:
        raise ReferenceError(f"only {centres_s.size} bogies found; need at least 3")
    peaks = np.round(centres_s * fs).astype(int)
    start = int((peaks[0] + peaks[1]) // 2)
    end = min(int((peaks[-2] + peaks[-1]) // 2), x.size)
    if params.onset_guard:
        # Wake-up remains screening did not cut: not part of the passage's energy, and never
        # inside the kept part.
        guard = _onset_guard(x, fs)
        if guard:
            x = x.copy()
            x[:guard] = 0.0
            start = max(start, guard)
    if end - start < 2:
        raise ReferenceError("nothing left between the first and last bogie")
    kept = x[start:end]
    kappa = float(np.sum(kept * kept) / np.sum(x * x))
    seg = _rms_normalise(kept)
    return ReferenceSegment(
        train_type=str(passage.train_type),
        speed_mps=float(passage.speed_mps),
        acc=seg,
        start_s=start / fs,
        end_s=end / fs,
        n_bogies=int(peaks.size),
        energy_fraction=kappa,
        wheelbase_m=_wheelbase_m(
            impact_times(passage.acc_g, passage.fs_hz), passage.speed_mps, params
        ),
        source=passage.source,
    )


def _content_version(
    segments: Iterable[ReferenceSegment],
    classes: Mapping[str, str],
    separable: Mapping[str, bool],
    params: IdentificationParams,
) -> str:
    h = hashlib.sha256()
    head = {
        "params": params.as_dict(),
        "classes": dict(sorted(classes.items())),
        "separable": dict(sorted(separable.items())),
    }
    h.update(json.dumps(head, sort_keys=True).encode())
    for s in segments:
        h.update(
            json.dumps(
                [
                    s.train_type,
                    round(s.speed_mps, 6),
                    round(s.energy_fraction, 9),
                    None if s.wheelbase_m is None else round(s.wheelbase_m, 6),
                ]
            ).encode()
        )
        h.update(np.ascontiguousarray(s.acc, dtype="<f8").tobytes())
    return h.hexdigest()


def build_reference_set(
    labelled: Iterable[LabelledPassage],
    *,
    classes: Mapping[str, str] | None = None,
    params: IdentificationParams = DEFAULT_PARAMS,
    separate_subtypes: bool | Mapping[str, bool] | None = None,
    strict: bool = False,
    cut_transients: bool = True,
) -> ReferenceSet:
    """Build the reference set of one crossing from labelled passages.

    Parameters
    ----------
    labelled : iterable of LabelledPassage
        References; several per type are stacked (order kept).
    classes : mapping, optional
        Train type -> class. Defaults to :data:`DEFAULT_CLASSES` (X2 and X31 -> "X2/X31");
        a passage's own ``train_class`` overrides it.
    separate_subtypes : bool or mapping class -> bool, optional
        Whether the subtypes of a class are told apart at ``subtype_threshold``. ``None``
        (default) decides from the references themselves, leave-one-out: a class is separable
        when it has at least two references of each subtype and every reference matches
        another of its own subtype at >= ``subtype_threshold`` and every other subtype below
        it (the paper: possible at Höör's soft pads, not at Stehag's direct fixing).
    strict : bool
        Raise :class:`ReferenceError` on an unusable reference instead of skipping it.
    cut_transients : bool
        Cut each reference's wake-up transient (:func:`transient_cut_index`) first.
    """
    class_map = dict(DEFAULT_CLASSES if classes is None else classes)
    segments: list[ReferenceSegment] = []
    skipped: list[tuple[str, str]] = []
    for i, p in enumerate(labelled):
        try:
            start = transient_cut_index(p.acc_g, p.fs_hz) if cut_transients else 0
            if start:
                p = replace(p, acc_g=np.asarray(p.acc_g)[start:])
            seg = prepare_reference(p, params)
            if start:  # report the kept part on the original recording's time base
                seg = replace(
                    seg, start_s=seg.start_s + start / p.fs_hz, end_s=seg.end_s + start / p.fs_hz
                )
        except (ReferenceError, ValueError) as err:
            if strict:
                raise ReferenceError(f"{p.source or f'reference {i}'}: {err}") from err
            skipped.append((p.source or f"reference {i}", str(err)))
            continue
        if p.train_class:
            class_map[p.train_type] = p.train_class
        segments.append(seg)
    if not segments:
        raise ReferenceError("no usable reference passages")
    types = sorted({s.train_type for s in segments})
    used_classes = {t: class_map.get(t, t) for t in types}
    multi = sorted(
        {c for c in used_classes.values() if sum(1 for t in types if used_classes[t] == c) > 1}
    )
    separable: dict[str, bool]
    if isinstance(separate_subtypes, bool):
        separable = dict.fromkeys(multi, separate_subtypes)
    elif separate_subtypes is not None:
        separable = {c: bool(separate_subtypes.get(c, False)) for c in multi}
    else:
        provisional = ReferenceSet(
            tuple(segments), used_classes, dict.fromkeys(multi, False), params
        )
        separable = {c: _subtypes_separable(provisional, c) for c in multi}
    return ReferenceSet(tuple(segments), used_classes, separable, params, skipped=skipped)


def _subtypes_separable(refs: ReferenceSet, class_name: str) -> bool:
    """Leave-one-out check that the subtypes of ``class_name`` separate at the threshold."""
    thr = refs.params.subtype_threshold
    members = refs.members(class_name)
    idx = [i for i, s in enumerate(refs.segments) if s.train_type in members]
    counts = {m: sum(1 for i in idx if refs.segments[i].train_type == m) for m in members}
    if min(counts.values()) < 2:
        return False
    for i in idx:
        seg = refs.segments[i]
        # The kept part of the reference is the unknown here; its neighbours are zero padded so
        # the references of other lengths can slide fully over it.
        scores = _segment_scores(seg.acc, refs, exclude=i)
        own = max(
            scores[j][0] for j in idx if j != i and refs.segments[j].train_type == seg.train_type
        )
        other = max(scores[j][0] for j in idx if refs.segments[j].train_type != seg.train_type)
        if not (own >= thr > other):
            return False
    return True


LABEL_KEYS = ("train_type", "speed_mps")


def transient_cut_index(acc_g: np.ndarray, fs_hz: float) -> int:
    """First sample after a sensor wake-up transient, from :func:`screening.screen` (0 if none).

    The wake-up burst is a non-physical, mostly low-frequency artefact several g strong; in a
    reference it would dominate the 20 Hz signal and the bogie search, so references and the
    CLI's unknowns are cut the way the pipeline cuts them.
    """
    from app.processing import screening

    return int(screening.screen(np.asarray(acc_g, float), float(fs_hz)).start_index)


def load_reference_dir(
    path: str | Path,
    *,
    classes: Mapping[str, str] | None = None,
    params: IdentificationParams = DEFAULT_PARAMS,
    fs_hz: float | None = None,
    separate_subtypes: bool | Mapping[str, bool] | None = None,
    cut_transients: bool = True,
) -> ReferenceSet:
    """Read every labelled passage file in a directory (not recursive) into a reference set.

    Every regular, non-hidden file is parsed with
    :func:`app.processing.passage_file.read_passage`; files with both ``train_type`` and
    ``speed_mps`` metadata are references (an optional ``train_class`` line assigns a class),
    the others are listed in ``skipped`` with the reason. Raises :class:`ReferenceError` when no
    usable reference remains.
    """
    from app.processing.passage_file import PassageFileError, read_passage

    root = Path(path)
    if not root.is_dir():
        raise ReferenceError(f"{root}: not a directory")
    labelled: list[LabelledPassage] = []
    skipped: list[tuple[str, str]] = []
    for f in sorted(root.iterdir()):
        if f.name.startswith(".") or not f.is_file():
            continue
        try:
            rec = read_passage(f.read_bytes(), fs_hz=fs_hz)
        except PassageFileError as err:
            skipped.append((f.name, f"unreadable: {err}"))
            continue
        meta = {k.lower(): v for k, v in rec.metadata.items()}
        missing = [k for k in LABEL_KEYS if not str(meta.get(k, "")).strip()]
        if missing:
            skipped.append((f.name, f"not labelled (no {', '.join(missing)})"))
            continue
        try:
            speed = float(meta["speed_mps"])
        except ValueError:
            skipped.append((f.name, f"bad speed_mps {meta['speed_mps']!r}"))
            continue
        labelled.append(
            LabelledPassage(
                acc_g=rec.acc_g,
                fs_hz=rec.fs_hz,
                train_type=str(meta["train_type"]).strip(),
                speed_mps=speed,
                source=f.name,
                train_class=(str(meta["train_class"]).strip() or None)
                if "train_class" in meta
                else None,
            )
        )
    try:
        refs = build_reference_set(
            labelled,
            classes=classes,
            params=params,
            separate_subtypes=separate_subtypes,
            cut_transients=cut_transients,
        )
    except ReferenceError as err:
        detail = "; ".join(f"{n}: {r}" for n, r in skipped[:5])
        raise ReferenceError(f"{root}: {err}" + (f" ({detail})" if detail else "")) from err
    refs.skipped[:0] = skipped
    return refs


# --------------------------------------------------------------------------- correlation


def _corr_plan(refs: ReferenceSet, n_unknown: int) -> dict[str, Any]:
    """Scaled reference spectra for unknowns up to a length bucket; cached in the set."""
    p = refs.params
    d = p.corr_decimation
    fs_c = p.fs_hz / d
    speeds = p.speed_grid()
    max_len = max(int(_scaled_lengths(s, speeds, d).max()) for s in refs.segments)
    # Bucket the unknown length (2.56 s at 100 Hz) so similar passages share one plan.
    bucket = 256 * max(1, math.ceil(n_unknown / 256))
    key = ("plan", bucket)
    plan = refs._cache.get(key)
    if plan is not None:
        return plan
    # The unknown sits at offset max_len - 1 in the transform buffer, so output column j is
    # the lag j - (max_len - 1) and every lag from "reference ends at the unknown's first
    # sample" to "starts at its last" is one contiguous, wrap-free slice.
    m = sp_fft.next_fast_len(bucket + 2 * max_len, real=True)
    f = sp_fft.rfftfreq(m, 1.0 / fs_c)
    segs = []
    for s in refs.segments:
        rows, lengths = _scaled_rows(s, speeds, d, p)
        spec = sp_fft.rfft(rows.astype(np.float32), n=m, axis=1, workers=1)
        # The unknown at speed v went through the 20 Hz filter; a reference compressed from a
        # lower speed has content above it that the unknown cannot have: filter it again.
        spec *= _refilter_gain(f, speeds / s.speed_mps, p).astype(np.float32)
        w = np.full(spec.shape[1], 2.0, dtype=np.float32)
        w[0] = 1.0
        if m % 2 == 0:
            w[-1] = 1.0
        norms = np.sqrt((spec.real * spec.real + spec.imag * spec.imag) @ w / m)
        np.conj(spec, out=spec)
        segs.append(
            {
                "conj": spec,
                "inv_norm": (1.0 / norms).astype(np.float32)[:, None],
                "lengths": lengths,
                "kappa": s.energy_fraction,
            }
        )
    plan = {
        "m": m,
        "offset": max_len - 1,
        "max_len": max_len,
        "fs_c": fs_c,
        "speeds": speeds,
        "segs": segs,
    }
    refs._cache[key] = plan
    return plan


def _scaled_lengths(seg: ReferenceSegment, speeds: np.ndarray, d: int) -> np.ndarray:
    # Sample n of the reference at speed v sits at n * d * v / v0 samples of the 1 kHz original.
    step = d * speeds / seg.speed_mps
    return (np.floor((seg.acc.size - 1) / step) + 1).astype(int)


def _scaled_rows(
    seg: ReferenceSegment, speeds: np.ndarray, d: int, params: IdentificationParams
) -> tuple[np.ndarray, np.ndarray]:
    """The reference time-scaled to every speed, sampled at ``fs_hz / d``; zero padded rows.

    Compressing a reference by ``s = v / v0 > 1`` moves its content up by ``s``; only what lands
    below the 20 Hz corner matters (it is filtered again), so for large ``s`` the reference is
    first low-passed at ``lowpass_hz / s_band``: nothing folds back into the band at the
    reduced correlation rate.
    """
    lengths = _scaled_lengths(seg, speeds, d)
    n = np.arange(lengths.max())
    scale = speeds / seg.speed_mps
    last = seg.acc.size - 1
    rows = np.zeros((speeds.size, n.size))
    band = np.floor(np.log(np.maximum(scale, 1.0)) / np.log(1.5)).astype(int)
    for b in np.unique(band):
        (sel,) = np.nonzero(band == b)  # contiguous rows: scale is monotonic in speed
        r = seg.acc
        if b > 0:
            cut = params.lowpass_hz / 1.5**b
            r = signal.sosfiltfilt(_sos(params.fs_hz, cut, None, params.filter_order), r)
        dr = np.diff(r)
        for i in sel:
            pos = n[: lengths[i]] * (d * scale[i])
            i0 = np.minimum(pos.astype(int), last - 1)
            rows[i, : lengths[i]] = r[i0] + dr[i0] * (pos - i0)
    return rows, lengths


def _coverage_ratio(u: np.ndarray, fs_hz: float) -> float:
    """Share of the unknown's energy that counts towards the coverage floor (<= 1).

    The local energy (0.25 s moving mean of ``u**2``) is capped at twice its 95th percentile
    over the record after its first second (a third, for short records), so the remains of
    a sensor wake-up transient that screening cut short (the synthetic bursts decay slowly;
    in the 1-20 Hz band their tail still outweighs a bogie) count like train, not like ten
    trains, against a reference that explains the train.
    """
    w = max(1, round(0.25 * fs_hz))
    e = uniform_filter1d(u * u, w, mode="constant")
    skip = int(min(fs_hz, u.size / 3))
    body = e[skip:] if e.size - skip > w else e
    cap = 2.0 * float(np.percentile(body, 95))
    total = float(np.sum(e))
    return float(np.sum(np.minimum(e, cap)) / total) if total > 0 else 1.0


def _onset_guard(u: np.ndarray, fs_hz: float) -> int:
    """Number of leading samples of a 20 Hz signal that look like wake-up remains.

    A sensor wake-up burst starts at the first sample and, in the 20 Hz band, dwarfs a bogie.
    If the first 50 ms hold a 50 ms energy above four times the 95th percentile of the 50 ms
    energy over the rest of the record (after its first second, a third for short records),
    everything up to the last such sample in that first part (+25 ms) is treated as missing,
    like a screening cut. A record that starts inside a train (missing first bogies) starts at
    train level and is left alone.
    """
    w = max(1, round(0.05 * fs_hz))
    e = uniform_filter1d(u * u, w, mode="constant")
    skip = int(min(fs_hz, u.size / 3))
    if e.size - skip <= w:
        return 0
    cap = 4.0 * float(np.percentile(e[skip:], 95))
    if not e[:w].max() > cap:
        return 0
    above = np.nonzero(e[:skip] > cap)[0]
    return int(min(u.size, above[-1] + w // 2 + 1))


def _segment_scores(
    u: np.ndarray, refs: ReferenceSet, exclude: int | None = None, coverage: float = 1.0
) -> list[tuple[float, int, float, np.ndarray]]:
    """Similarity of every reference segment with the unknown ``u`` (processing rate).

    Returns, per segment, ``(best similarity, best speed index, offset of the reference start
    in u in seconds, best similarity per speed, best offset per speed in seconds)``.
    """
    p = refs.params
    d = p.corr_decimation
    uc = np.ascontiguousarray(u[::d])  # exact: u has no content above ~25 Hz << fs_c / 2
    n = uc.size
    plan = _corr_plan(refs, n)
    m, off, max_len, fs_c = plan["m"], plan["offset"], plan["max_len"], plan["fs_c"]
    buf = np.zeros(m, dtype=np.float32)
    buf[off : off + n] = uc
    uspec = sp_fft.rfft(buf, workers=1)
    csum = np.concatenate(([0.0], np.cumsum(uc.astype(float) ** 2)))
    total = csum[-1] * coverage
    # Columns of the inverse transform that hold lags -(max_len - 1) .. n - 1.
    lags = np.arange(n + max_len - 1) - off
    # Cumulative energy of u at any index, clipped to [0, n]: window energy = C[lag + L] - C[lag].
    cext = csum[np.clip(np.arange(-off, n + max_len + 1), 0, n)].astype(np.float32)
    c_lo = cext[lags + off]
    out: list[tuple[float, int, float, np.ndarray, np.ndarray]] = []
    rows = np.arange(plan["speeds"].size)
    for k, sp in enumerate(plan["segs"]):
        if k == exclude:
            out.append((-np.inf, 0, 0.0, np.full(rows.size, -np.inf), np.zeros(rows.size)))
            continue
        c = sp_fft.irfft(sp["conj"] * uspec[None, :], n=m, axis=1, workers=1)
        c = c[:, : lags.size]
        energy = cext[(lags + off)[None, :] + sp["lengths"][:, None]]
        energy -= c_lo[None, :]
        # Coverage floor (see IdentificationParams.coverage_tolerance); also keeps 0/0 away.
        floor = max(max(p.coverage_tolerance * sp["kappa"], 1e-3) * total, 1e-30)
        np.maximum(energy, np.float32(floor), out=energy)
        np.sqrt(energy, out=energy)
        sim = c
        sim /= energy
        sim *= sp["inv_norm"]
        # Parabolic peak value at every local maximum before choosing the lag: the 100 Hz
        # lag grid samples a 15-20 Hz oscillation, so a raw sample can rank a side peak
        # (one car length off) above the true peak that falls between two samples.
        ym, y0, yp = sim[:, :-2], sim[:, 1:-1], sim[:, 2:]
        num = ym - yp
        den = ym + yp - 2.0 * y0
        ismax = (y0 >= ym) & (y0 >= yp) & (den < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            refined = np.where(ismax, y0 - 0.125 * num * num / den, y0)
        jj = np.argmax(refined, axis=1)
        peak = np.minimum(refined[rows, jj].astype(float), 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.where(ismax[rows, jj], 0.5 * num[rows, jj] / den[rows, jj], 0.0)
        j = jj + 1
        best = int(np.argmax(peak))
        offsets = (lags[j] + delta) / fs_c
        out.append((float(peak[best]), best, float(offsets[best]), peak, offsets))
    return out


def _scaled_reference(seg: ReferenceSegment, v: float, p: IdentificationParams) -> np.ndarray:
    """The reference at speed ``v`` on the processing rate, filtered as the unknown would be."""
    t0 = np.arange(seg.acc.size) / p.fs_hz
    n = int(np.floor(t0[-1] * seg.speed_mps / v * p.fs_hz)) + 1
    r = np.interp(np.arange(n) / p.fs_hz * v / seg.speed_mps, t0, seg.acc)
    # Re-filter (see _refilter_gain) on a zero-padded copy: no circular wrap into the window.
    big = sp_fft.next_fast_len(3 * n, real=True)
    f = sp_fft.rfftfreq(big, 1 / p.fs_hz)
    gain = _refilter_gain(f, np.array([v / seg.speed_mps]), p)[0]
    padded = np.zeros(big)
    padded[n : 2 * n] = r
    return sp_fft.irfft(sp_fft.rfft(padded) * gain, n=big)[n : 2 * n]


def _exact_similarity(
    u: np.ndarray,
    csum: np.ndarray,
    r: np.ndarray,
    kappa: float,
    lags: np.ndarray,
    p: IdentificationParams,
    coverage: float = 1.0,
) -> np.ndarray:
    """Similarity of reference ``r`` placed at each of ``lags`` (samples) of ``u``, 1 kHz."""
    n, L = u.size, r.size
    padded = np.concatenate((np.zeros(L), u, np.zeros(L)))
    lags = np.clip(lags, -L + 1, n - 1)
    windows = np.lib.stride_tricks.sliding_window_view(padded, L)[lags + L]
    c = windows @ r
    lo = np.clip(lags, 0, n)
    hi = np.clip(lags + L, 0, n)
    floor = max(p.coverage_tolerance * kappa, 1e-3) * csum[-1] * coverage
    e = np.maximum(csum[hi] - csum[lo], floor)
    return c / (np.sqrt(e) * np.linalg.norm(r))


def _refine_exact(
    u: np.ndarray,
    csum: np.ndarray,
    seg: ReferenceSegment,
    speeds: np.ndarray,
    coarse: tuple[float, int, float, np.ndarray, np.ndarray],
    p: IdentificationParams,
    coverage: float = 1.0,
    half_width: int = 2,
) -> tuple[float, float, float]:
    """Exact similarity at the processing rate around the batched optimum.

    The batch searches the whole grid at 100 Hz; the few speeds next to its best (``+-
    half_width`` grid steps) are re-evaluated at 1 kHz over +-15 ms of lag around the batched
    best lag, so the reported similarity and speed do not depend on the reduced rate.
    Returns ``(similarity, speed_mps, offset_s)``.
    """
    _, i, _, _, offsets = coarse
    idx = np.arange(max(0, i - half_width), min(speeds.size, i + half_width + 1))
    vals = np.empty(idx.size)
    offs = np.empty(idx.size)
    for k, ii in enumerate(idx):
        r = _scaled_reference(seg, float(speeds[ii]), p)
        centre = round(offsets[ii] * p.fs_hz)
        lags = np.arange(centre - 15, centre + 16)
        sim = _exact_similarity(u, csum, r, seg.energy_fraction, lags, p, coverage)
        j = int(np.argmax(sim))
        vals[k], offs[k] = sim[j], lags[j] / p.fs_hz
    b = int(np.argmax(vals))
    v = float(speeds[idx[b]])
    if p.refine_speed and 0 < b < idx.size - 1:
        v = _refine(speeds[idx], vals, b)
    return float(min(vals[b], 1.0)), v, float(offs[b])


def _refine(speeds: np.ndarray, curve: np.ndarray, i: int) -> float:
    if 0 < i < speeds.size - 1:
        ym, y0, yp = curve[i - 1], curve[i], curve[i + 1]
        den = ym - 2 * y0 + yp
        if np.isfinite(den) and den < 0:
            delta = float(np.clip(0.5 * (ym - yp) / den, -0.5, 0.5))
            return float(speeds[i] + delta * (speeds[1] - speeds[0]))
    return float(speeds[i])


def _decide(
    refs: ReferenceSet,
    per_type: dict[str, tuple[float, float, float]],
    impacts_s: np.ndarray | None = None,
) -> Identification:
    """Thresholds, classes and the wheelbase check from the best (similarity, speed, offset)
    of every type."""
    p = refs.params
    sims = {t: round(v[0], 4) for t, v in per_type.items()}
    speeds = {t: round(v[1], 3) for t, v in per_type.items()}
    mismatch: dict[str, float | None] = {}
    for t, (_, v, _) in per_type.items():
        wb_ref = _type_wheelbase(refs, t)
        wb_u = None if impacts_s is None else _wheelbase_m(impacts_s, v, p)
        mismatch[t] = None if wb_ref is None or wb_u is None else round(wb_u / wb_ref - 1.0, 4)
    tol = p.wheelbase_tolerance

    def consistent(t: str) -> bool:
        m = mismatch[t]
        return tol is None or m is None or abs(m) <= tol

    pool = [t for t in per_type if consistent(t)] or list(per_type)
    best_type = max(pool, key=lambda t: per_type[t][0])
    best_sim, best_speed, best_off = per_type[best_type]
    if best_sim < p.type_threshold or not consistent(best_type):
        return Identification(
            None,
            None,
            round(best_sim, 4),
            sims,
            None,
            refs.version,
            best_type,
            speeds,
            None,
            mismatch,
        )
    cls = refs.class_of(best_type)
    members = refs.members(cls)
    subtype = None
    if len(members) > 1 and p.subtype_rule == "wheelbase":
        checked = [t for t in members if mismatch.get(t) is not None]
        passing = [t for t in checked if consistent(t)]
        if len(checked) == len(members) and len(passing) == 1:
            subtype = passing[0]
    elif len(members) > 1 and refs.separable.get(cls, False):
        above = [t for t in members if per_type[t][0] >= p.subtype_threshold and consistent(t)]
        if len(above) == 1:
            subtype = above[0]
    return Identification(
        cls,
        subtype,
        round(best_sim, 4),
        sims,
        round(best_speed, 3),
        refs.version,
        best_type,
        speeds,
        round(best_off, 4),
        mismatch,
    )


def _type_wheelbase(refs: ReferenceSet, train_type: str) -> float | None:
    vals = [
        s.wheelbase_m
        for s in refs.segments
        if s.train_type == train_type and s.wheelbase_m is not None
    ]
    return float(np.median(vals)) if vals else None


def identify(acc_g: np.ndarray, fs_hz: float, references: ReferenceSet) -> Identification:
    """Identify the train type and speed of one passage (paper section 5, Eqs. 12-14).

    Parameters
    ----------
    acc_g : ndarray, shape (n,)
        Sleeper acceleration of the unknown passage, g (after any wake-up transient cut, if the
        caller has one; the local normalisation tolerates it anyway).
    fs_hz : float
        Its sampling rate, Hz.
    references : ReferenceSet

    Returns
    -------
    Identification
        ``train_type`` is ``None`` when no type reaches ``type_threshold``; the caller then uses
        the reference-free speed estimate.
    """
    u = preprocess(acc_g, fs_hz, references.params)
    impacts_s = impact_times(acc_g, fs_hz) if references.params.wheelbase_tolerance else None
    return identify_prepared(u, references, impacts_s)


def _prepare_unknown(u: np.ndarray, p: IdentificationParams) -> tuple[np.ndarray, float]:
    """Onset guard, RMS normalisation and the coverage share of a preprocessed unknown."""
    if p.onset_guard:
        cut = _onset_guard(u, p.fs_hz)
        if cut:
            u = u.copy()
            u[:cut] = 0.0
    u = _rms_normalise(u) if np.any(u) else u
    return u, _coverage_ratio(u, p.fs_hz)


def identify_prepared(
    u: np.ndarray, references: ReferenceSet, impacts_s: np.ndarray | None = None
) -> Identification:
    """:func:`identify` for a signal already through :func:`preprocess`.

    ``impacts_s``: wheel impact times of the unknown (s) for the wheelbase check, if any.
    """
    p = references.params
    u, coverage = _prepare_unknown(u, p)
    # Too short to hold a bogie pattern at the correlation rate, or no energy at all (an
    # all-zero record): nothing can match; no NaNs.
    if u.size < 0.5 * p.fs_hz or not np.any(u):
        zeros = dict.fromkeys(references.train_types, 0.0)
        return Identification(None, None, 0.0, zeros, None, references.version, None, {})
    scores = _segment_scores(u, references, coverage=coverage)
    speeds = p.speed_grid()
    csum = np.concatenate(([0.0], np.cumsum(u * u)))
    # Exact re-evaluation of every type's best segment, and of any other segment whose
    # batched score comes within 0.02 of it (the batch is accurate to ~0.01).
    best_coarse: dict[str, float] = {}
    for seg, sc in zip(references.segments, scores, strict=True):
        best_coarse[seg.train_type] = max(best_coarse.get(seg.train_type, -np.inf), sc[0])
    per_type: dict[str, tuple[float, float, float]] = {}
    for seg, sc in zip(references.segments, scores, strict=True):
        if sc[0] < best_coarse[seg.train_type] - 0.02:
            continue
        res = _refine_exact(u, csum, seg, speeds, sc, p, coverage)
        cur = per_type.get(seg.train_type)
        if cur is None or res[0] > cur[0]:
            per_type[seg.train_type] = res
    return _decide(references, per_type, impacts_s)


def similarity_curves(
    acc_g: np.ndarray, fs_hz: float, references: ReferenceSet
) -> dict[str, np.ndarray]:
    """Best similarity per speed for every train type (the paper's Fig. 18 curves).

    Returns a dict with ``"speed_mps"`` (grid) and one array per train type.
    """
    u, coverage = _prepare_unknown(preprocess(acc_g, fs_hz, references.params), references.params)
    scores = _segment_scores(u, references, coverage=coverage)
    out: dict[str, np.ndarray] = {"speed_mps": references.params.speed_grid()}
    for seg, (_, _, _, curve, _) in zip(references.segments, scores, strict=True):
        prev = out.get(seg.train_type)
        out[seg.train_type] = curve.copy() if prev is None else np.maximum(prev, curve)
    return out


def identify_loop(acc_g: np.ndarray, fs_hz: float, references: ReferenceSet) -> Identification:
    """Plain reference implementation: one correlation per reference and speed at 1 kHz.

    Same definition as :func:`identify` (local normalisation, same thresholds) without the
    batching, the reduced correlation rate or the caching; for tests and the benchmark only.
    """
    p = references.params
    u, coverage = _prepare_unknown(preprocess(acc_g, fs_hz, p), p)
    n = u.size
    csum = np.concatenate(([0.0], np.cumsum(u * u)))
    speeds = p.speed_grid()
    per_type: dict[str, tuple[float, float, float]] = {}
    for seg in references.segments:
        best = (-np.inf, 0.0, 0.0)
        curve = np.empty(speeds.size)
        for i, v in enumerate(speeds):
            r = _scaled_reference(seg, float(v), p)
            c = signal.correlate(u, r, mode="full", method="fft")
            lags = np.arange(-r.size + 1, n)
            lo = np.clip(lags, 0, n)
            hi = np.clip(lags + r.size, 0, n)
            e = np.maximum(
                csum[hi] - csum[lo],
                max(p.coverage_tolerance * seg.energy_fraction, 1e-3) * csum[-1] * coverage,
            )
            sim = c / (np.sqrt(e) * np.linalg.norm(r))
            j = int(np.argmax(sim))
            curve[i] = sim[j]
            if sim[j] > best[0]:
                best = (float(sim[j]), float(v), float(lags[j] / p.fs_hz))
        if p.refine_speed:
            i = int(np.argmax(curve))
            best = (best[0], _refine(speeds, curve, i), best[2])
        cur = per_type.get(seg.train_type)
        if cur is None or best[0] > cur[0]:
            per_type[seg.train_type] = best
    impacts_s = impact_times(acc_g, fs_hz) if p.wheelbase_tolerance else None
    return _decide(references, per_type, impacts_s)
