"""Synthetic crossing-panel passages with a known true sleeper displacement.

Physically based, self-consistent test data for the reconstruction, axle, identification and
indicator code (paper sections 3, 4.3 and 6.2; see ``docs/synthetic.md`` for the derivations,
calibration figures and limits).

The true sleeper displacement is built first, in millimetres, positive down:

* **quasi-static** part: a UIC60 rail (Euler-Bernoulli beam, Hermite elements at 0.3 m) on
  discrete sleepers (0.6 m spacing), each sleeper coupled to the rail through the rail pad spring
  and resting on the ballast (Winkler) spring, i.e. pad and ballast in series. The exact
  influence line of the sensor sleeper is evaluated for every axle position; voided sleepers
  (bilinear ballast with a gap) are solved exactly with an active set over the voided sleepers.
* **dynamic** part: one impact per wheel crossing the transition. A P2-type response (wheel plus
  track mass on the track stiffness, ~30-65 Hz, damped) and a P1-type response (~400-700 Hz,
  transmitted through the rail pad: soft pads attenuate it) are damped-oscillator impulse
  responses, built in the frequency domain with a smooth contact pulse. Every wheel also rolls
  over the same random trajectory irregularity of the transition zone (+-1.5 m, wavelengths
  0.1-1.0 m), which drives the P2 oscillator: the crossing-geometry signal of paper 6.2.
  Voided sleepers closing their gap give a small slap (contact changes spread over 1 ms).

The clean acceleration is exactly the spectral second time-derivative of that displacement (one
``rfft``), so a reconstruction can be validated against ``disp_mm`` sample by sample. Noise
(paper section 4.3), bias, a wake-up transient, clipping and quantisation are then added to the
acceleration only, each switchable.
"""

from __future__ import annotations

import gzip
import io
import math
from dataclasses import dataclass, field
from functools import lru_cache
from itertools import combinations
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy import fft as sfft
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import splu

if TYPE_CHECKING:
    from app.processing.passage_file import Recording

G_MPS2 = 9.80665
TONNE_KN = G_MPS2  # 1 t of axle load is 9.80665 kN

PAD_STIFFNESS_MN_M: dict[str, float] = {"soft": 60.0, "nominal": 120.0, "stiff": 1200.0}
"""Vertical rail-pad stiffness per fastening (paper Table 4): EV-60E soft pad, nominal, UIC60
direct fixing."""

# --- calibration constants (see docs/synthetic.md, "Calibration") -------------------------------
_SLEEPER_SPACING_M = 0.6
_NODE_SPACING_M = 0.3  # rail element length: two elements per sleeper bay (paper Table 4)
_MODEL_SLEEPERS = 61  # +-18 m of track; the influence line is < 1e-5 of its peak beyond 12 m
_INFLUENCE_TAPER_M = (12.0, 15.0)  # smooth cut to exactly zero (rest before/after the train)
_SLEEPER_LENGTH_EFF_M = 2.4  # effective ballast-bearing length of the sensor sleeper (calibrated)
_CROSSING_EI_FACTOR = 1.5  # crossing rail 3x EI (Table 4) on one rail of two; calibrated
_CROSSING_HALF_LENGTH_M = 3.0
_TRACK_MASS_KG = 250.0  # rail + sleeper mass per rail taking part in the P2 motion
_P2_TRANSMISSION = 0.15  # share of the P2 force reaching the sensor sleeper as displacement
_P2_DAMPING = 0.3
_P1_DAMPING = 0.2
_P1_PEAK_G_REF = 20.0  # P1 peak sleeper acceleration at 44 m/s, nominal dip, infinitely stiff pad
_P1_PAD_REF_MN_M = 100.0
_P1_PAD_EXPONENT = 1.3
_NOMINAL_DIP_MRAD = {"facing": 4.0, "trailing": 4.6}  # trailing: higher forces (paper 6.2)
_IMPACT_OFFSET_M = {"facing": -0.2, "trailing": 0.5}  # impact point relative to sensor sleeper
_REF_SPEED_MPS = 44.0
_VOID_SLAP_S = 1e-3  # time scale of a voided sleeper closing its gap (sleeper inertia)
_IRREGULARITY_RMS_MM = 0.05  # nominal design: smooth transition zone (tolerances only)
_IRREGULARITY_HALF_M = 1.5
_IRREGULARITY_BAND_M = (0.1, 1.0)
_IRREGULARITY_SLOPE = 3.0  # amplitude spectrum ~ wavelength**slope (long waves dominate)


# ================================================================================================
# Trains
# ================================================================================================


@dataclass(frozen=True)
class TrainLayout:
    """Axle layout and loads of one train.

    Parameters
    ----------
    name : str
        Identifier (e.g. ``"X2"``, ``"X2-5c"``).
    axle_positions_m : np.ndarray
        Distance of each axle behind the first axle, m, shape (n_axles,), increasing, first 0.
    axle_loads_kn : np.ndarray
        Static axle load, kN, shape (n_axles,).
    bogie_centres_m : np.ndarray
        Distance of each bogie centre behind the first axle, m, shape (n_bogies,).
    train_type : str or None
        Label written as ``train_type`` metadata (default: ``name``).
    unsprung_mass_kg : float
        Unsprung mass per wheel, kg (half a wheelset), for the P2 impact.
    bogie_of_axle : np.ndarray or None
        Index of the bogie of each axle, shape (n_axles,).
    """

    name: str
    axle_positions_m: np.ndarray
    axle_loads_kn: np.ndarray
    bogie_centres_m: np.ndarray
    train_type: str | None = None
    unsprung_mass_kg: float = 670.0
    bogie_of_axle: np.ndarray | None = None

    @property
    def label(self) -> str:
        """Train type label (``train_type`` or ``name``)."""
        return self.train_type or self.name

    @property
    def n_axles(self) -> int:
        return int(np.asarray(self.axle_positions_m).size)

    @property
    def length_m(self) -> float:
        """Distance first to last axle, m."""
        return float(np.asarray(self.axle_positions_m)[-1])


def _build_train(
    name: str,
    cars: list[tuple[float, float, float, float]],
    *,
    train_type: str | None = None,
    unsprung_mass_kg: float = 670.0,
) -> TrainLayout:
    """Build a layout from cars ``(length_m, bogie_centre_distance_m, wheelbase_m, axle_t)``.

    Each car has two two-axle bogies placed symmetrically in it (overhang = (length - centre
    distance) / 2), so the gap between neighbouring bogie centres of adjacent cars is the sum of
    the two overhangs.
    """
    axles: list[float] = []
    loads: list[float] = []
    centres: list[float] = []
    bogie_idx: list[int] = []
    front = 0.0  # coupling plane at the front of the current car, m from the train front
    for length, centre_dist, wheelbase, axle_t in cars:
        overhang = (length - centre_dist) / 2.0
        for c in (front + overhang, front + overhang + centre_dist):
            centres.append(c)
            for a in (c - wheelbase / 2.0, c + wheelbase / 2.0):
                axles.append(a)
                loads.append(axle_t * TONNE_KN)
                bogie_idx.append(len(centres) - 1)
        front += length
    first = axles[0]
    return TrainLayout(
        name=name,
        axle_positions_m=np.asarray(axles) - first,
        axle_loads_kn=np.asarray(loads),
        bogie_centres_m=np.asarray(centres) - first,
        train_type=train_type,
        unsprung_mass_kg=unsprung_mass_kg,
        bogie_of_axle=np.asarray(bogie_idx),
    )


def make_train(kind: str, cars: int | None = None) -> TrainLayout:
    """Return one of the built-in train layouts, optionally with another number of cars.

    Parameters
    ----------
    kind : {"X2", "X31", "freight", "freight_y25", "regional"}
        ``"X2"``: X2000, power car + ``cars`` coaches (default 5) + driving trailer, 15.5 t
        axles, 2.9 m wheelbase, 6.7 m between bogie centres of adjacent cars.
        ``"X31"``: X31K (Øresundståg) EMU, ``cars`` cars (default 6 = two 3-car units), 13 t,
        2.7 m wheelbase, 19.0 m bogie centres, 7.3 m between cars.
        ``"freight"``: Rc4-type locomotive (19.5 t, 2.7 m) + ``cars`` bogie wagons (default 10,
        22.5 t, 2.5 m wheelbase; a fixed mix of Sgns/Eanos/Habbins lengths and bogie centres).
        ``"freight_y25"``: same with Y25 wagon bogies (1.8 m wheelbase; outside 2.5-3.0 m, a
        harder case for speed estimation, not in ``TRAINS``).
        ``"regional"``: Regina X50/X52-type 2-car EMU units, ``cars`` cars (default 2),
        16 t, 2.7 m wheelbase, 19.0 m bogie centres, 8.0 m between cars.
    cars : int, optional
        Number of coaches (X2) or cars/wagons (others).
    """
    if kind == "X2":
        n = 5 if cars is None else cars
        layout = [(17.3, 10.6, 2.9, 15.5)] + [(24.4, 17.7, 2.9, 15.5)] * n
        layout += [(24.4, 17.7, 2.9, 15.5)]  # driving trailer (same bogie pattern as a coach)
        return _build_train("X2" if cars is None else f"X2-{n}c", layout, train_type="X2")
    if kind == "X31":
        n = 6 if cars is None else cars
        end = (26.55, 19.0, 2.7, 13.0)
        mid = (25.8, 19.0, 2.7, 13.0)
        layout = []
        for i in range(n):
            pos = i % 3
            layout.append(mid if pos == 1 else end)
        return _build_train("X31" if cars is None else f"X31-{n}c", layout, train_type="X31")
    if kind in ("freight", "freight_y25"):
        n = 10 if cars is None else cars
        wb = 2.5 if kind == "freight" else 1.8
        # a mixed consist (real freight trains are): Sgns container, Eanos open and Habbins
        # covered bogie wagons, in a fixed pseudo-random order so the layout is deterministic
        wagons = {
            "Sgns": (19.64, 14.2, wb, 22.5),
            "Eanos": (15.74, 10.0, wb, 22.5),
            "Habbins": (23.24, 16.4, wb, 22.5),
        }
        order = ["Sgns", "Sgns", "Eanos", "Habbins", "Sgns", "Eanos", "Eanos", "Habbins"]
        layout = [(15.5, 7.7, 2.7, 19.5)] + [wagons[order[i % len(order)]] for i in range(n)]
        name = kind if cars is None else f"{kind}-{n}w"
        return _build_train(name, layout, train_type="freight", unsprung_mass_kg=900.0)
    if kind == "regional":
        n = 2 if cars is None else cars
        layout = [(27.0, 19.0, 2.7, 16.0)] * n
        return _build_train(
            "regional" if cars is None else f"regional-{n}c", layout, train_type="regional"
        )
    raise ValueError(f"unknown train kind {kind!r}")


def reversed_layout(layout: TrainLayout) -> TrainLayout:
    """The same train running the other way round (last axle first)."""
    x = np.asarray(layout.axle_positions_m, dtype=float)
    length = float(x[-1])
    bogies = np.asarray(layout.bogie_centres_m, dtype=float)
    boa = None
    if layout.bogie_of_axle is not None:
        boa = (bogies.size - 1 - np.asarray(layout.bogie_of_axle))[::-1]
    return TrainLayout(
        name=layout.name + "-rev" if not layout.name.endswith("-rev") else layout.name[:-4],
        axle_positions_m=(length - x)[::-1],
        axle_loads_kn=np.asarray(layout.axle_loads_kn)[::-1],
        bogie_centres_m=(length - bogies)[::-1],
        train_type=layout.train_type,
        unsprung_mass_kg=layout.unsprung_mass_kg,
        bogie_of_axle=boa,
    )


TRAINS: dict[str, TrainLayout] = {k: make_train(k) for k in ("X2", "X31", "freight", "regional")}
"""Built-in trains. X2 and X31 have similar layouts (identified together at similarity 0.80,
separated at 0.95); freight and regional differ."""


# ================================================================================================
# Track
# ================================================================================================


@dataclass(frozen=True)
class TrackParams:
    """Crossing-panel track parameters (paper Tables 4 and 5).

    Parameters
    ----------
    ballast_stiffness_mn_m2 : float
        Ballast vertical stiffness per metre of sleeper length, MN/m/m (paper: 10-45, nominal 30).
    pad : {"soft", "nominal", "stiff"}
        Rail pad: 60 (EV-60E), 120 (nominal) or 1200 (UIC60 direct fixing) MN/m.
    direction : {"facing", "trailing"}
        Facing move: impact on the crossing nose; trailing: on the wing rail.
    voided_sleepers : int
        Number of consecutive voided sleepers centred on the sensor sleeper (0-9; an even
        number extends one further in the direction of travel).
    void_gap_mm : float
        Gap between voided sleepers and ballast, mm; 0 means fully voided (no contact at all,
        the paper's 100 mm case).
    crossing_dip_mrad : float or None
        Total kinematic dip angle of the wheel at the transition, mrad; None: nominal crossing
        (4.0 facing, 4.6 trailing).
    geometry_factor : float
        Degradation factor multiplying the dip and the transition-zone irregularity (1.0
        nominal; crossing B of paper 6.2 is the irregularity of A with factor 1.8, see
        :data:`CROSSING_GEOMETRIES`).
    pad_stiffness_mn_m : float or None
        Overrides the stiffness implied by ``pad``.
    rail_ei_mnm2 : float
        Bending stiffness of one rail, MN m² (UIC60: 6.4).
    irregularity_rms_mm : float or None
        RMS of the vertical wheel-trajectory irregularity over the transition zone (wavelengths
        0.1-1.0 m, +-1.5 m around the impact point), mm, before ``geometry_factor``; None: the
        smooth nominal design (0.05 mm); crossing A (good condition) is 0.2 mm.
    crossing_seed : int
        Seed of the irregularity shape: it belongs to the crossing, so every passage over the same
        crossing (same seed) meets the same geometry, whatever the passage seed.
    """

    ballast_stiffness_mn_m2: float = 30.0
    pad: Literal["soft", "nominal", "stiff"] = "nominal"
    direction: Literal["facing", "trailing"] = "facing"
    voided_sleepers: int = 0
    void_gap_mm: float = 0.0
    crossing_dip_mrad: float | None = None
    geometry_factor: float = 1.0
    pad_stiffness_mn_m: float | None = None
    rail_ei_mnm2: float = 6.4
    irregularity_rms_mm: float | None = None
    crossing_seed: int = 0

    @property
    def pad_stiffness(self) -> float:
        """Pad stiffness used, MN/m."""
        if self.pad_stiffness_mn_m is not None:
            return float(self.pad_stiffness_mn_m)
        return PAD_STIFFNESS_MN_M[self.pad]

    @property
    def dip_mrad(self) -> float:
        """Effective dip angle, mrad (nominal for the direction x geometry factor)."""
        base = self.crossing_dip_mrad
        if base is None:
            base = _NOMINAL_DIP_MRAD[self.direction]
        return float(base) * float(self.geometry_factor)


CROSSING_GEOMETRIES: dict[str, dict[str, float]] = {
    "nominal": {},
    "A": {"irregularity_rms_mm": 0.2},
    "B": {"irregularity_rms_mm": 0.2, "geometry_factor": 1.8},
}
"""Crossing geometries of paper section 6.2: the nominal design (smooth), crossing A (good
condition, close to nominal) and crossing B (intermediate wear: band-passed RMS ~78 % above A)."""


def crossing_track(geometry: str = "nominal", **kwargs: object) -> TrackParams:
    """TrackParams for a named crossing geometry (:data:`CROSSING_GEOMETRIES`) plus overrides."""
    params: dict[str, object] = dict(CROSSING_GEOMETRIES[geometry])
    params.update(kwargs)
    return TrackParams(**params)  # type: ignore[arg-type]


@dataclass(frozen=True)
class _TrackModel:
    """Static discrete-support track model, reduced to influence coefficients."""

    node_x_m: np.ndarray  # rail node positions relative to the sensor sleeper, m
    # per active set of voided sleepers in ballast contact: (outputs, dofs) rows of K^-1 and the
    # displacement caused by the gap pre-load, m
    sets: list[tuple[tuple[int, ...], np.ndarray, np.ndarray]]
    voided_idx: tuple[int, ...]  # output index (1..) of each voided sleeper
    gap_m: float
    point_stiffness_n_m: float  # rail point stiffness at the sensor, per rail, N/m


def _track_model(track: TrackParams) -> _TrackModel:
    """Assemble the rail-pad-sleeper-ballast model and the influence rows for every contact set.

    One rail with half of every sleeper (the track is symmetric; each rail carries half an axle
    load). Rail: Euler-Bernoulli Hermite elements of 0.3 m; DOFs per rail node (w, theta); one
    vertical DOF per (rigid) sleeper; pad spring between the rail node above the sleeper and the
    sleeper; ballast spring to ground.
    """
    ns = _MODEL_SLEEPERS
    half = ns // 2
    per_bay = round(_SLEEPER_SPACING_M / _NODE_SPACING_M)
    h = _SLEEPER_SPACING_M / per_bay
    n_nodes = (ns - 1) * per_bay + 1
    node_x = (np.arange(n_nodes) - half * per_bay) * h
    n_rail = 2 * n_nodes
    K = np.zeros((n_rail + ns, n_rail + ns))
    _add_rail_beam(K, node_x, h, track.rail_ei_mnm2 * 1e6)
    kb = track.ballast_stiffness_mn_m2 * 1e6 * _SLEEPER_LENGTH_EFF_M / 2.0  # per rail
    n_void = int(track.voided_sleepers)
    if n_void < 0 or n_void > 9:
        raise ValueError("voided_sleepers must be between 0 and 9")
    # voided sleepers: centred on the sensor; an even count extends in the direction of travel
    void_sleepers = [half + j - (n_void - 1) // 2 for j in range(n_void)]
    _add_pads_and_ballast(K, n_rail, per_bay, track.pad_stiffness * 1e6, kb, void_sleepers)
    gap_m = track.void_gap_mm * 1e-3 if track.void_gap_mm > 0 else math.inf
    out_dofs = [n_rail + half] + [n_rail + s for s in void_sleepers]
    sensor_w = 2 * half * per_bay  # rail displacement DOF above the sensor sleeper
    return _TrackModel(
        node_x_m=node_x,
        sets=_contact_set_rows(K, n_rail, out_dofs, kb, gap_m),
        voided_idx=tuple(range(1, n_void + 1)),
        gap_m=gap_m,
        point_stiffness_n_m=_rail_point_stiffness_n_m(K, n_rail, sensor_w, void_sleepers, kb),
    )


def _add_rail_beam(K: np.ndarray, node_x_m: np.ndarray, h: float, ei_nm2: float) -> None:
    """Add the rail's Euler-Bernoulli Hermite elements of length ``h`` (m) between the nodes
    ``node_x_m`` (m) to ``K`` in place; bending stiffness ``ei_nm2`` (N m²), raised by the
    crossing factor over the crossing."""
    ke = np.array(
        [
            [12.0, 6 * h, -12.0, 6 * h],
            [6 * h, 4 * h * h, -6 * h, 2 * h * h],
            [-12.0, -6 * h, 12.0, -6 * h],
            [6 * h, 2 * h * h, -6 * h, 4 * h * h],
        ]
    )
    for e in range(node_x_m.size - 1):
        xm = 0.5 * (node_x_m[e] + node_x_m[e + 1])
        ei = ei_nm2 * (_CROSSING_EI_FACTOR if abs(xm) <= _CROSSING_HALF_LENGTH_M else 1.0)
        idx = np.arange(2 * e, 2 * e + 4)
        K[np.ix_(idx, idx)] += ei / h**3 * ke


def _add_pads_and_ballast(
    K: np.ndarray,
    n_rail: int,
    per_bay: int,
    kp_n_m: float,
    kb_n_m: float,
    void_sleepers: list[int],
) -> None:
    """Add to ``K`` in place, for every sleeper, the pad spring ``kp_n_m`` (N/m) between it and
    the rail node above it, and its ballast spring ``kb_n_m`` (N/m) unless it is voided."""
    for s in range(K.shape[0] - n_rail):
        wi = 2 * (s * per_bay)
        zi = n_rail + s
        K[wi, wi] += kp_n_m
        K[zi, zi] += kp_n_m
        K[wi, zi] -= kp_n_m
        K[zi, wi] -= kp_n_m
        if s not in void_sleepers:
            K[zi, zi] += kb_n_m


def _contact_set_rows(
    K: np.ndarray, n_rail: int, out_dofs: list[int], kb_n_m: float, gap_m: float
) -> list[tuple[tuple[int, ...], np.ndarray, np.ndarray]]:
    """Influence rows for every set of voided sleepers in ballast contact.

    ``out_dofs``: the sensor sleeper, then the voided sleepers. Each voided sleeper in contact
    gets its ballast spring ``kb_n_m`` (N/m) back, pre-loaded by the gap ``gap_m`` (m); a full
    void (infinite gap) has only the empty set. Returns ``(active, rows (outputs, rail DOFs) of
    K^-1 in m/N, displacement of the outputs caused by the gap pre-load in m)`` per set, the
    all-in-contact set last.
    """
    n_void = len(out_dofs) - 1
    subsets: list[tuple[int, ...]] = [()]
    if math.isfinite(gap_m):
        subsets = [c for r in range(n_void + 1) for c in combinations(range(n_void), r)]
    sets: list[tuple[tuple[int, ...], np.ndarray, np.ndarray]] = []
    for active in subsets:
        Ks = K.copy()
        f_gap = np.zeros(K.shape[0])
        for j in active:
            zi = out_dofs[1 + j]
            Ks[zi, zi] += kb_n_m
            f_gap[zi] += kb_n_m * gap_m  # contact force kb (z - gap): constant part on the RHS
        E = np.zeros((K.shape[0], len(out_dofs)))
        E[out_dofs, np.arange(len(out_dofs))] = 1.0
        rows = _solve(Ks, E).T  # (outputs, ndof): symmetric K, so rows of K^-1
        gap_disp = rows @ f_gap if active else np.zeros(len(out_dofs))
        sets.append((active, rows[:, :n_rail].copy(), gap_disp))
    return sets


def _rail_point_stiffness_n_m(
    K: np.ndarray, n_rail: int, sensor_w: int, void_sleepers: list[int], kb_n_m: float
) -> float:
    """Rail point stiffness at the sensor (DOF ``sensor_w``) with all sleepers in contact, N/m,
    per rail (for the P2 frequency)."""
    K_lin = K.copy()
    for s in void_sleepers:
        K_lin[n_rail + s, n_rail + s] += kb_n_m
    e_w = np.zeros(K.shape[0])
    e_w[sensor_w] = 1.0
    return 1.0 / float(_solve(K_lin, e_w[:, None])[sensor_w, 0])


def _solve(K: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the sparse (banded) track system; a dense LAPACK solve is slower here."""
    return np.asarray(splu(csc_matrix(K)).solve(rhs))


def _influence(model: _TrackModel, rows: np.ndarray, x_m: np.ndarray) -> np.ndarray:
    """Displacement of the model outputs (m) for a unit load (1 N) at rail positions ``x_m``.

    Exact for the beam model: Hermite consistent loads give exact nodal displacements, so the
    influence is ``rows`` contracted with the shape functions of the loaded element.

    Returns array (outputs, len(x_m)).
    """
    x0 = model.node_x_m[0]
    h = model.node_x_m[1] - model.node_x_m[0]
    n_el = model.node_x_m.size - 1
    s = (x_m - x0) / h
    e = np.clip(np.floor(s).astype(np.int64), 0, n_el - 1)
    xi = s - e
    xi2 = xi * xi
    xi3 = xi2 * xi
    n1 = 1 - 3 * xi2 + 2 * xi3
    n2 = h * (xi - 2 * xi2 + xi3)
    n3 = 3 * xi2 - 2 * xi3
    n4 = h * (-xi2 + xi3)
    d = 2 * e
    out = rows[:, d] * n1 + rows[:, d + 1] * n2 + rows[:, d + 2] * n3 + rows[:, d + 3] * n4
    # smooth taper to exactly zero: the sleeper is "at rest" before and after the train
    a, b = _INFLUENCE_TAPER_M
    r = np.clip((np.abs(x_m) - a) / (b - a), 0.0, 1.0)
    taper = 1.0 - r**3 * (10 - 15 * r + 6 * r * r)  # C2 smoothstep
    return out * taper


# ================================================================================================
# Noise
# ================================================================================================


@dataclass(frozen=True)
class NoiseParams:
    """Measurement corruption added to the clean acceleration (paper section 4.3 + sensor).

    Parameters
    ----------
    noise_rms_ratio : float
        RMS of the total noise (white + sine, after pulsation) over the RMS of the clean
        acceleration (paper: 0.2). 0 disables the paper noise.
    sine_ratio : float
        Amplitude of the low-frequency sine (f = 1/(2T), T = signal duration) relative to the
        "initial magnitude" of the white noise (paper: 0.05); 0 disables it.
    sine_reference : {"peak", "rms"}
        Reading of the paper's "magnitude" of the white noise: its peak |value| (default, the
        harder case: ~4.5x the RMS for 10^5 samples) or its RMS.
    pulsation : float
        Noise scaling reached over the axle regions (paper: up to 1.2); 1 disables it.
    white_band_hz : float
        Upper band edge of the white noise, Hz (paper: 0-5000).
    bias_g : float
        Constant sensor offset, g.
    wakeup : bool
        Add a non-physical decaying burst at the start (sensor wake-up).
    wakeup_duration_s, wakeup_amplitude_g : float or None
        Length and peak of the wake-up burst; None draws 0.25-1.15 x the time of the first
        recorded axle (at least 0.4 s; so it sometimes overlaps the first axles) and 2-15 g.
    clip_g : float or None
        Sensor range; samples beyond +-clip_g saturate (e.g. 50).
    quantise_bits : int or None
        ADC resolution over +-``quantise_range_g`` (e.g. 16).
    quantise_range_g : float
        Full-scale range for quantisation, g.
    """

    noise_rms_ratio: float = 0.2
    sine_ratio: float = 0.05
    pulsation: float = 1.2
    white_band_hz: float = 5000.0
    sine_reference: Literal["peak", "rms"] = "peak"
    bias_g: float = 0.0
    wakeup: bool = False
    wakeup_duration_s: float | None = None
    wakeup_amplitude_g: float | None = None
    clip_g: float | None = None
    quantise_bits: int | None = None
    quantise_range_g: float = 50.0

    def __post_init__(self) -> None:
        """Refuse values outside their range with a ValueError that names each of them."""
        problems = [
            f"{name} must be {rule}, got {value!r}"
            for name, value, ok, rule in (
                ("noise_rms_ratio", self.noise_rms_ratio, self.noise_rms_ratio >= 0, ">= 0"),
                ("sine_ratio", self.sine_ratio, self.sine_ratio >= 0, ">= 0"),
                ("pulsation", self.pulsation, self.pulsation > 0, "> 0"),
                ("white_band_hz", self.white_band_hz, self.white_band_hz > 0, "> 0"),
                (
                    "sine_reference",
                    self.sine_reference,
                    self.sine_reference in ("peak", "rms"),
                    "'peak' or 'rms'",
                ),
                ("bias_g", self.bias_g, math.isfinite(self.bias_g), "finite"),
                (
                    "wakeup_duration_s",
                    self.wakeup_duration_s,
                    self.wakeup_duration_s is None or self.wakeup_duration_s >= 0,
                    ">= 0 or None",
                ),
                (
                    "wakeup_amplitude_g",
                    self.wakeup_amplitude_g,
                    self.wakeup_amplitude_g is None or self.wakeup_amplitude_g >= 0,
                    ">= 0 or None",
                ),
                ("clip_g", self.clip_g, self.clip_g is None or self.clip_g > 0, "> 0 or None"),
                (
                    "quantise_bits",
                    self.quantise_bits,
                    self.quantise_bits is None or 2 <= self.quantise_bits <= 32,
                    "2-32 or None",
                ),
                ("quantise_range_g", self.quantise_range_g, self.quantise_range_g > 0, "> 0"),
            )
            if not ok
        ]
        if problems:
            raise ValueError("; ".join(problems))


def paper_noise() -> NoiseParams:
    """The paper's section 4.3 noise model alone (the default of :class:`NoiseParams`)."""
    return NoiseParams()


def sensor_noise() -> NoiseParams:
    """Paper noise plus a field sensor: wake-up transient, 50 g range, 16-bit quantisation."""
    return NoiseParams(wakeup=True, clip_g=50.0, quantise_bits=16)


# ================================================================================================
# Passage
# ================================================================================================


@dataclass(frozen=True)
class SyntheticPassage:
    """One simulated passage.

    Attributes
    ----------
    acc_g : np.ndarray
        Recorded vertical sleeper acceleration (with the corruption of ``noise``), g, positive
        down, float64, shape (n,).
    disp_mm : np.ndarray
        True sleeper displacement, mm, positive down, shape (n,); zero at rest.
    acc_clean_g : np.ndarray
        Acceleration before noise: the exact spectral second derivative of ``disp_mm``, g.
    fs_hz, speed_mps : float
        Sample rate, Hz; train speed, m/s.
    train : str
        Train type label (``TrainLayout.label``).
    layout : TrainLayout
        The full layout (including any bogies missing from the recording).
    axle_times_s : np.ndarray
        Time each recorded axle passes the sensor sleeper, s from the first sample.
    bogie_times_s : np.ndarray
        Time each recorded bogie centre passes the sensor sleeper, s.
    true_axle_max_disp_mm : np.ndarray
        Per recorded axle: max of ``disp_mm`` over the window ``axle time +- w``, with ``w`` half
        the distance to the nearest other axle of the train divided by the speed (capped at
        1.25 m of travel). The reconstruction validation compares ``mean_axle_max_disp_mm``
        against the mean of these.
    track : TrackParams
    noise : NoiseParams or None
    seed : int
    wakeup_end_s : float or None
        End of the wake-up burst, s (None without one).
    disp_quasi_static_mm : np.ndarray
        The quasi-static part of ``disp_mm``, mm (diagnostics).
    p2_frequency_hz, p1_frequency_hz : float
        Natural frequencies of the P2 (wheel + track on the track stiffness) and P1 (contact,
        through the pad) responses, Hz.
    axle_loads_kn : np.ndarray
        Static load of each recorded axle as simulated (after ``load_spread``), kN.
    """

    acc_g: np.ndarray
    disp_mm: np.ndarray
    acc_clean_g: np.ndarray
    fs_hz: float
    speed_mps: float
    train: str
    layout: TrainLayout
    axle_times_s: np.ndarray
    bogie_times_s: np.ndarray
    true_axle_max_disp_mm: np.ndarray
    track: TrackParams
    noise: NoiseParams | None
    seed: int
    first_bogies_missing: int = 0
    wakeup_end_s: float | None = None
    disp_quasi_static_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    p2_frequency_hz: float = float("nan")
    p1_frequency_hz: float = float("nan")
    axle_loads_kn: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def n_samples(self) -> int:
        return int(self.acc_g.size)

    @property
    def duration_s(self) -> float:
        return self.acc_g.size / self.fs_hz

    @property
    def t_s(self) -> np.ndarray:
        """Sample times, s from the first sample."""
        return np.arange(self.acc_g.size) / self.fs_hz

    @property
    def mean_true_axle_max_disp_mm(self) -> float:
        """Mean of ``true_axle_max_disp_mm``, mm."""
        return float(np.mean(self.true_axle_max_disp_mm))

    @property
    def n_axles(self) -> int:
        return int(self.axle_times_s.size)

    def mean_axle_max_error(self, disp_mm: np.ndarray) -> float:
        """Relative error of a reconstruction's mean per-axle maximum against the truth.

        ``disp_mm`` (mm, the same samples as ``acc_g``) is read in the same windows around the
        TRUE axle times as :attr:`true_axle_max_disp_mm` (:func:`.axles.axle_maxima`): the
        validation metric of issue 2 (tests, bench/reconstruction.py, bench/noise_floor.py).
        """
        from app.processing.axles import axle_maxima

        got = float(
            np.nanmean(axle_maxima(disp_mm, self.fs_hz, self.speed_mps, self.axle_times_s)[1])
        )
        true = self.mean_true_axle_max_disp_mm
        return (got - true) / true

    @property
    def true_bogie_max_disp_mm(self) -> np.ndarray:
        """Per recorded bogie: the largest ``true_axle_max_disp_mm`` of its axles, mm."""
        t_b = self.bogie_times_s
        if t_b.size == 0:
            return np.zeros(0)
        which = np.argmin(np.abs(self.axle_times_s[:, None] - t_b[None, :]), axis=1)
        out = np.full(t_b.size, np.nan)
        for b in range(t_b.size):
            sel = self.true_axle_max_disp_mm[which == b]
            if sel.size:
                out[b] = float(sel.max())
        return out

    def as_recording(self, metadata: dict[str, str] | None = None) -> Recording:
        """The recorded acceleration as a :class:`~app.processing.passage_file.Recording`
        (what ``read_passage`` would return for a file of this passage)."""
        from app.processing.passage_file import Recording

        return Recording(
            acc_g=self.acc_g.copy(),
            fs_hz=self.fs_hz,
            format="synthetic",
            metadata={str(k).lower(): str(v) for k, v in (metadata or {}).items()},
        )


def _oscillator_spectrum(
    f_hz: np.ndarray, fn_hz: float, zeta: float, pulse_sigma_s: float
) -> np.ndarray:
    """Displacement spectrum of a damped oscillator given a unit initial velocity (1 m/s) at t=0,
    smoothed by a Gaussian contact pulse of standard deviation ``pulse_sigma_s``.

    Time domain (before smoothing): ``exp(-zeta w t) sin(wd t) / wd`` for t >= 0, in m.
    """
    w = 2 * np.pi * f_hz
    wn = 2 * np.pi * fn_hz
    h = 1.0 / (wn * wn - w * w + 2j * zeta * wn * w)
    return h * np.exp(-0.5 * (w * pulse_sigma_s) ** 2)


def _impact_sums(
    f_hz: np.ndarray, times_s: np.ndarray, amps: np.ndarray, f_max_hz: float | None = None
) -> np.ndarray:
    """Spectra of trains of delta impulses at exact (off-grid) ``times_s``.

    ``amps`` has shape (n_trains, n_times); returns (n_trains, n_freq): for each train
    ``sum_k amps[j, k] exp(-2 pi i f t_k)`` on the uniform grid ``f_hz`` (starting at 0). Bins
    above ``f_max_hz`` are left at zero (every response used is negligible there). The phasors
    are built by a running product (one complex multiply per bin instead of an exp; the phase
    error after 10^6 bins is ~1e-10 rad).
    """
    n_f = f_hz.size if f_max_hz is None else int(np.searchsorted(f_hz, f_max_hz, "right"))
    out = np.zeros((amps.shape[0], f_hz.size), dtype=complex)
    if n_f < 2:
        return out
    df = float(f_hz[1] - f_hz[0])
    e = np.empty(n_f, dtype=complex)
    for k, t in enumerate(times_s):
        e[0] = 1.0
        e[1:] = np.exp(-2j * np.pi * df * t)
        np.cumprod(e, out=e)
        for j in range(amps.shape[0]):
            out[j, :n_f] += amps[j, k] * e
    return out


@lru_cache(maxsize=64)
def _irregularity_profile(crossing_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-RMS vertical irregularity of the wheel trajectory over the transition zone.

    Gaussian random profile with wavelengths 0.1-1.0 m and amplitude spectrum proportional to
    the wavelength (longer waves larger, as in measured rail geometry), Hann-windowed over
    +-1.5 m around the impact point. Returns ``(x_m, r)``, r normalised to RMS 1 over the window.
    """
    dx = 0.005
    x = np.arange(-2.5, 2.5 + dx / 2, dx)
    rng = np.random.default_rng(np.random.SeedSequence([20231, crossing_seed]))
    spec = sfft.rfft(rng.standard_normal(x.size))
    k = sfft.rfftfreq(x.size, dx)  # 1/m
    lo, hi = _IRREGULARITY_BAND_M
    in_band = (k >= 1 / hi) & (k <= 1 / lo)
    amp = np.where(in_band, np.maximum(k, 1e-9) ** -_IRREGULARITY_SLOPE, 0.0)
    r = sfft.irfft(spec * amp, x.size)
    half = _IRREGULARITY_HALF_M
    win = np.where(np.abs(x) < half, 0.5 * (1 + np.cos(np.pi * x / half)), 0.0)
    r = r * win
    inside = np.abs(x) < half
    r /= np.sqrt(np.mean(r[inside] ** 2))
    return x, r


def _impact_parameters(
    track: TrackParams,
    layout: TrainLayout,
    model: _TrackModel,
    v: float,
    f: np.ndarray,
    fs_hz: float,
    receptance_m_n: float,
    p2_wheel: np.ndarray,
    p1_passage: float,
    p1_wheel: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float], np.ndarray, np.ndarray]:
    """Per-wheel amplitudes (unit initial velocity, m/s) and oscillator spectra of P2 and P1.

    Returns ``(amp2, amp1, (f2_hz, f1_hz), spec2, spec1)``.
    """
    dip = track.dip_mrad * 1e-3
    mu = layout.unsprung_mass_kg
    m_tot = mu + _TRACK_MASS_KG
    kt = model.point_stiffness_n_m
    f2 = math.sqrt(kt / m_tot) / (2 * math.pi)
    # P2 (Jenkins): the wheel's vertical velocity changes by 2 alpha v at the dip; the coupled
    # wheel + track mass oscillates on the track stiffness, force = kt z. Only a share of that
    # force reaches the sensor sleeper as displacement (_P2_TRANSMISSION, from paper 6.2:
    # +64 kN contact force gave only +0.09 mm).
    v_imp = 2 * dip * v * math.sqrt(mu / m_tot)
    amp2 = _P2_TRANSMISSION * receptance_m_n * kt * v_imp * p2_wheel
    spec2 = _oscillator_spectrum(f, f2, _P2_DAMPING, 0.1 / v)
    # P1: high-frequency wheel-rail contact response, transmitted through the pad to the
    # sleeper; soft pads isolate it. Scaled to a target peak sleeper acceleration per wheel.
    kp = track.pad_stiffness
    f1 = 450.0 * (kp / 120.0) ** 0.2
    spec1 = _oscillator_spectrum(f, f1, _P1_DAMPING, 2e-4)
    unit1 = fs_hz * sfft.irfft(-((2 * np.pi * f) ** 2) * spec1)
    unit1_peak = float(np.max(np.abs(unit1)))  # m/s^2 per unit amplitude
    pad_factor = (kp / (kp + _P1_PAD_REF_MN_M)) ** _P1_PAD_EXPONENT
    trailing_factor = 1.1 if track.direction == "trailing" else 1.0
    p1_peak_g = (
        _P1_PEAK_G_REF
        * pad_factor
        * trailing_factor
        * (dip / (_NOMINAL_DIP_MRAD["facing"] * 1e-3))
        * (v / _REF_SPEED_MPS)
        * p1_passage
        * p1_wheel
    )
    amp1 = p1_peak_g * G_MPS2 / unit1_peak
    return amp2, amp1, (f2, f1), spec2, spec1


def simulate_passage(
    train: str | TrainLayout,
    speed_mps: float,
    *,
    track: TrackParams | None = None,
    noise: NoiseParams | None = None,
    fs_hz: float = 20000.0,
    seed: int = 0,
    lead_in_s: float | None = None,
    lead_out_s: float | None = None,
    first_bogies_missing: int = 0,
    cars: int | None = None,
    load_spread: float = 0.0,
    reverse: bool = False,
) -> SyntheticPassage:
    """Simulate one train passage over the crossing: true displacement and acceleration.

    Parameters
    ----------
    train : str or TrainLayout
        Key of :data:`TRAINS` (or another :func:`make_train` kind) or a layout.
    speed_mps : float
        Train speed, m/s (> 0).
    track : TrackParams, optional
        Track and crossing parameters (default :class:`TrackParams`).
    noise : NoiseParams or None
        Corruption of the acceleration; None gives the clean acceleration.
    fs_hz : float
        Sample rate, Hz.
    seed : int
        Seed of ``np.random.default_rng``; the result is deterministic for a seed.
    lead_in_s, lead_out_s : float, optional
        Time before the first axle / after the last axle passes the sensor, s
        (default 0.3 s + 12 m of travel: at rest at both ends).
    first_bogies_missing : int
        Bogies already past when the recording starts: the record begins halfway between the
        last missing and the first recorded axle, and only recorded axles are reported.
    cars : int, optional
        Number of cars for a train given by name (see :func:`make_train`).
    load_spread : float
        Relative standard deviation of the load of each vehicle (passengers, cargo), e.g. 0.05;
        0 keeps the nominal loads. Drawn from its own stream, so the rest of the passage is the
        same as with 0 for the same seed.
    reverse : bool
        Run the train the other way round (last vehicle first: an X2 with its driving trailer
        leading, as push-pull trains do on every other run).

    Returns
    -------
    SyntheticPassage
    """
    if track is None:
        track = TrackParams()
    if not speed_mps > 0:
        raise ValueError("speed_mps must be positive")
    if not fs_hz > 0:
        raise ValueError(f"fs_hz must be positive, got {fs_hz!r}")
    layout = _passage_layout(train, cars, reverse)
    rng = np.random.default_rng(seed)
    v = float(speed_mps)
    axle_x = np.asarray(layout.axle_positions_m, dtype=float)
    axle_q_n = _axle_loads_n(layout, seed, load_spread)
    if not 0 <= first_bogies_missing < len(layout.bogie_centres_m):
        raise ValueError("first_bogies_missing must leave at least one bogie")
    lead_in, t_axle, n_full = _axle_timeline(axle_x, v, fs_hz, lead_in_s, lead_out_s)
    model = _track_model(track)
    n_fft, dec = _fft_length(model, v, fs_hz, n_full)
    f = sfft.rfftfreq(n_fft, 1.0 / fs_hz)
    # dynamic amplitudes are drawn here so that the random stream does not depend on voids
    impacts = _wheel_impacts(track, layout, model, v, f, fs_hz, t_axle, axle_q_n, rng)
    # the whole circular buffer is kept: parts of the passage before t = 0 (a short lead-in)
    # wrap to its end, and the derivative below must see them
    qs_m = _quasi_static_disp_m(model, v, fs_hz, f, n_fft, dec, impacts.sums[0])
    disp_circ = qs_m + _dynamic_disp_m(track, layout, model, v, fs_hz, f, n_fft, impacts)
    acc_full = _spectral_acceleration_g(disp_circ, f, n_fft, n_full)
    keep, i_start = _recorded_axles(layout, axle_x, t_axle, first_bogies_missing, fs_hz)
    t0 = i_start / fs_hz
    disp_mm = disp_circ[:n_full][i_start:] * 1e3
    axle_times = t_axle[keep] - t0
    bogie_times = lead_in + np.asarray(layout.bogie_centres_m)[first_bogies_missing:] / v - t0
    axle_max = _true_axle_max_disp_mm(disp_mm, axle_x, keep, axle_times, v, fs_hz)
    acc_clean = acc_full[i_start:]
    acc, wakeup_end = _corrupt(acc_clean, axle_times, v, fs_hz, noise, rng)
    return SyntheticPassage(
        acc_g=acc,
        disp_mm=disp_mm,
        acc_clean_g=acc_clean,
        fs_hz=float(fs_hz),
        speed_mps=v,
        train=layout.label,
        layout=layout,
        axle_times_s=axle_times,
        bogie_times_s=bogie_times,
        true_axle_max_disp_mm=axle_max,
        track=track,
        noise=noise,
        seed=seed,
        first_bogies_missing=first_bogies_missing,
        wakeup_end_s=wakeup_end,
        disp_quasi_static_mm=qs_m[:n_full][i_start:] * 1e3,
        p2_frequency_hz=impacts.p2_hz,
        p1_frequency_hz=impacts.p1_hz,
        axle_loads_kn=axle_q_n[keep] / 1e3,
    )


def _passage_layout(train: str | TrainLayout, cars: int | None, reverse: bool) -> TrainLayout:
    """The layout of ``train`` (a layout, a :data:`TRAINS` key or a :func:`make_train` kind
    with ``cars``), turned round if ``reverse``."""
    layout = train if isinstance(train, TrainLayout) else make_train(train, cars)
    if not isinstance(train, TrainLayout) and cars is None and train in TRAINS:
        layout = TRAINS[train]
    if reverse:
        layout = reversed_layout(layout)
    return layout


def _axle_loads_n(layout: TrainLayout, seed: int, load_spread: float) -> np.ndarray:
    """Static axle loads, N, shape (n_axles,): the layout's, each vehicle's scaled by a factor
    drawn from its own stream ``[seed, 7]`` (relative standard deviation ``load_spread``,
    clipped to 0.5-1.5) when ``load_spread`` > 0."""
    axle_q_n = np.asarray(layout.axle_loads_kn, dtype=float) * 1e3
    if load_spread > 0:
        rng_load = np.random.default_rng([seed, 7])
        if layout.bogie_of_axle is not None:
            vehicle = np.asarray(layout.bogie_of_axle) // 2  # two bogies per vehicle
        else:
            vehicle = np.arange(layout.n_axles)
        factor = np.clip(rng_load.normal(1.0, load_spread, int(vehicle.max()) + 1), 0.5, 1.5)
        axle_q_n = axle_q_n * factor[vehicle]
    return axle_q_n


def _axle_timeline(
    axle_x_m: np.ndarray,
    v: float,
    fs_hz: float,
    lead_in_s: float | None,
    lead_out_s: float | None,
) -> tuple[float, np.ndarray, int]:
    """Full-train timeline: ``(lead_in_s, axle times at the sensor (s), samples)``; the lead-in
    and lead-out default to 0.3 s + 12 m of travel at ``v`` (m/s)."""
    lead_in = 0.3 + 12.0 / v if lead_in_s is None else float(lead_in_s)
    lead_out = 0.3 + 12.0 / v if lead_out_s is None else float(lead_out_s)
    t_axle = lead_in + axle_x_m / v
    n_full = math.ceil((lead_in + axle_x_m[-1] / v + lead_out) * fs_hz)
    return lead_in, t_axle, n_full


def _fft_length(model: _TrackModel, v: float, fs_hz: float, n_full: int) -> tuple[int, int]:
    """Length of the circular FFT buffer (samples) and the decimation factor of the contact-set
    solution: ``(n_fft, dec)``.

    The buffer holds the passage plus the influence line's reach on both sides and 0.2 s.
    """
    m_half = math.ceil(_INFLUENCE_TAPER_M[1] / v * fs_hz) + 1
    # voided sleepers: the contact sets are resolved on a decimated grid (>= 4 kHz; the
    # quasi-static response has no content near its Nyquist), n_fft a multiple of the factor
    dec = max(1, int(fs_hz // 4000.0)) if len(model.sets) > 1 else 1
    n_need = n_full + 2 * m_half + int(0.2 * fs_hz)
    return dec * sfft.next_fast_len(math.ceil(n_need / dec), real=True), dec


@dataclass(frozen=True)
class _WheelImpacts:
    """The impacts of a passage's wheels at the transition (see :func:`_impact_parameters`)."""

    receptance_m_n: float  # sensor sleeper displacement per unit load at the impact point, m/N
    p2_hz: float  # natural frequencies of the P2 and P1 responses, Hz
    p1_hz: float
    spec2: np.ndarray  # P2 and P1 oscillator spectra, per unit initial velocity (1 m/s)
    spec1: np.ndarray
    # impulse-train spectra at the axle times, rows: the load on one rail (N), the P2 and P1
    # amplitudes (m/s) and the P2 factor per wheel
    sums: np.ndarray


def _wheel_impacts(
    track: TrackParams,
    layout: TrainLayout,
    model: _TrackModel,
    v: float,
    f: np.ndarray,
    fs_hz: float,
    t_axle_s: np.ndarray,
    axle_q_n: np.ndarray,
    rng: np.random.Generator,
) -> _WheelImpacts:
    """Draw the impact factors of the wheels (the first draws of ``rng``) and build the
    oscillator spectra and the impulse-train spectra of loads and impacts on the grid ``f``."""
    p2_wheel, p1_passage, p1_wheel = _wheel_impact_factors(rng, t_axle_s.size)
    receptance = _impact_point_receptance_m_n(model, track.direction)
    amp2, amp1, (f2, f1), spec2, spec1 = _impact_parameters(
        track, layout, model, v, f, fs_hz, receptance, p2_wheel, p1_passage, p1_wheel
    )
    # each rail carries half the axle load. 6 kHz: above it the 0.2 ms contact pulse leaves
    # < 1e-12 of the P1 spectrum, and the quasi-static and irregularity responses end below 1 kHz
    sums = _impact_sums(
        f, t_axle_s, np.vstack([axle_q_n / 2.0, amp2, amp1, p2_wheel]), f_max_hz=6000.0
    )
    return _WheelImpacts(receptance, f2, f1, spec2, spec1, sums)


def _wheel_impact_factors(
    rng: np.random.Generator, n_axles: int
) -> tuple[np.ndarray, float, np.ndarray]:
    """Random impact factors (lognormal, median 1): ``(P2 per wheel, P1 of the passage, P1 per
    wheel)``, drawn in this order."""
    p2_wheel = rng.lognormal(0.0, 0.1, n_axles)
    p1_passage = rng.lognormal(0.0, 0.15)  # wheel/rail condition, temperature of the day
    p1_wheel = rng.lognormal(0.0, 0.3, n_axles)  # wheel by wheel
    return p2_wheel, p1_passage, p1_wheel


def _impact_point_receptance_m_n(model: _TrackModel, direction: str) -> float:
    """Displacement of the sensor sleeper for a unit load at the impact point, m/N, with all
    voided sleepers in contact (the linear, smooth case)."""
    lin_rows = model.sets[-1][1]
    return float(_influence(model, lin_rows[:1], np.array([_IMPACT_OFFSET_M[direction]]))[0, 0])


def _circular(values: np.ndarray, n: int) -> np.ndarray:
    """Place samples at times ``-m..m`` (last axis, 2m + 1 values) on a circular buffer of ``n``
    samples: time 0 at index 0, negative times wrapped to the end."""
    m = (values.shape[-1] - 1) // 2
    buf = np.zeros((*values.shape[:-1], n))
    buf[..., : m + 1] = values[..., m:]
    buf[..., -m:] = values[..., :m]
    return buf


def _influence_spectra(
    model: _TrackModel, rows: np.ndarray, v: float, rate_hz: float, n: int
) -> np.ndarray:
    """rfft of the time-scaled influence lines (m/N) at speed ``v`` (m/s), sampled at
    ``rate_hz`` on a circular buffer of ``n`` samples, shape (rows, n // 2 + 1)."""
    m = math.ceil(_INFLUENCE_TAPER_M[1] / v * rate_hz) + 1
    vals = _influence(model, rows, v * np.arange(-m, m + 1) / rate_hz)  # m/N
    return sfft.rfft(_circular(vals, n), axis=1)


def _quasi_static_disp_m(
    model: _TrackModel,
    v: float,
    fs_hz: float,
    f: np.ndarray,
    n_fft: int,
    dec: int,
    load_spec: np.ndarray,
) -> np.ndarray:
    """Quasi-static sensor sleeper displacement, m, on the whole circular buffer (n_fft,).

    Superposition over axles is a convolution of the (time-scaled) influence line with a train
    of impulses at the exact, off-grid axle times (spectrum ``load_spec``, N): done in the
    frequency domain, which is also a band-limited (alias-free) sampling of the exact influence
    line. Voided sleepers add the correction of their contact states.
    """
    lin_set = model.sets[-1]  # all voided sleepers in contact (or no voids): linear, smooth
    qs_m = sfft.irfft(
        _influence_spectra(model, lin_set[1][:1], v, fs_hz, n_fft)[0] * load_spec, n_fft
    )
    qs_m += lin_set[2][0]
    if len(model.sets) > 1:
        qs_m = qs_m + _void_contact_correction_m(model, v, fs_hz, f, n_fft, dec, load_spec)
    return qs_m


def _void_contact_correction_m(
    model: _TrackModel,
    v: float,
    fs_hz: float,
    f: np.ndarray,
    n_fft: int,
    dec: int,
    load_spec: np.ndarray,
) -> np.ndarray:
    """Sensor displacement of the actual contact states minus the all-in-contact one, m (n_fft,).

    Solved on the grid decimated by ``dec``, smoothed over the slap time and brought back to the
    full rate.
    """
    n_low = n_fft // dec
    nf_low = n_low // 2 + 1
    per_set = _contact_set_disp_m(model, v, fs_hz / dec, n_low, load_spec[:nf_low])
    best = _active_contact_set(model, per_set)
    corr = per_set[best, 0, np.arange(n_low)] - per_set[-1, 0]
    # A hard bilinear contact puts a slope kink (an acceleration delta, as large as the sample
    # rate allows) where a gap closes or opens. The sleeper's inertia on the ballast spreads that
    # over about a millisecond: smooth the nonlinear part of the response with a 1 ms Gaussian,
    # which leaves a "slap" of ~1-2 g per closing (the multiple impacts of voided sleepers) and
    # the smooth quasi-static shape untouched. The smoothed correction has nothing left near the
    # decimated Nyquist, so it is brought to the full rate exactly by zero-padding its spectrum.
    corr_spec = sfft.rfft(corr) * np.exp(-0.5 * (2 * np.pi * f[:nf_low] * _VOID_SLAP_S) ** 2)
    full = np.zeros(f.size, dtype=complex)
    full[:nf_low] = corr_spec * dec
    return sfft.irfft(full, n_fft)


def _contact_set_disp_m(
    model: _TrackModel, v: float, rate_hz: float, n: int, load_spec: np.ndarray
) -> np.ndarray:
    """Displacement of every model output (sensor, then voided sleepers) for every contact set,
    m, gap pre-load included, at ``rate_hz``: shape (sets, outputs, n)."""
    rows_all = np.concatenate([rows for _, rows, _ in model.sets], axis=0)  # (R, dofs)
    spec_all = _influence_spectra(model, rows_all, v, rate_hz, n)
    per_out = sfft.irfft(spec_all * load_spec, n, axis=1)
    n_out = 1 + len(model.voided_idx)
    per_set = per_out.reshape(len(model.sets), n_out, n)
    for s_i, (_, _, gap_disp) in enumerate(model.sets):
        per_set[s_i] += gap_disp[:, None]
    return per_set


def _active_contact_set(model: _TrackModel, per_set: np.ndarray) -> np.ndarray:
    """Index of the consistent contact set per sample, shape (n,): each voided sleeper is in
    contact exactly where its displacement >= gap (the set violating that least)."""
    viol = np.zeros((len(model.sets), per_set.shape[2]))
    for s_i, (active, _, _) in enumerate(model.sets):
        for j in range(len(model.voided_idx)):
            z = per_set[s_i, 1 + j] - model.gap_m
            viol[s_i] += np.maximum(-z, 0.0) if j in active else np.maximum(z, 0.0)
    return np.argmin(viol, axis=0)


def _dynamic_disp_m(
    track: TrackParams,
    layout: TrainLayout,
    model: _TrackModel,
    v: float,
    fs_hz: float,
    f: np.ndarray,
    n_fft: int,
    impacts: _WheelImpacts,
) -> np.ndarray:
    """Dynamic sensor sleeper displacement, m, on the circular buffer (n_fft,): the P2 and P1
    impact responses plus the P2 response to the transition-zone irregularity, every wheel at
    its axle time shifted by the impact offset."""
    sums = impacts.sums
    # the impacts use the same exponentials: t_imp = t_axle + offset / v (a phase shift)
    shift = np.exp(-2j * np.pi * f * (_IMPACT_OFFSET_M[track.direction] / v))
    # irfft of a sampled continuous spectrum needs the factor fs (df = fs / n_fft)
    disp_dyn_spec = fs_hz * shift * (impacts.spec2 * sums[1] + impacts.spec1 * sums[2])
    rms_irr = _irregularity_rms_m(track)
    if rms_irr > 0:
        r_resp = _irregularity_response_spectrum(
            track.crossing_seed, rms_irr, layout, model, v, fs_hz, f, n_fft, impacts
        )
        disp_dyn_spec = disp_dyn_spec + r_resp * shift * sums[3]
    return sfft.irfft(disp_dyn_spec, n_fft)


def _irregularity_rms_m(track: TrackParams) -> float:
    """RMS of the transition-zone irregularity, m (after the geometry factor)."""
    return (
        (_IRREGULARITY_RMS_MM if track.irregularity_rms_mm is None else track.irregularity_rms_mm)
        * 1e-3
        * track.geometry_factor
    )


def _irregularity_response_spectrum(
    crossing_seed: int,
    rms_m: float,
    layout: TrainLayout,
    model: _TrackModel,
    v: float,
    fs_hz: float,
    f: np.ndarray,
    n_fft: int,
    impacts: _WheelImpacts,
) -> np.ndarray:
    """Spectrum of the sensor displacement (m, before the factor per wheel and the impact phase)
    of one wheel rolling over the transition-zone irregularity of RMS ``rms_m`` (m).

    The coupled wheel + track mass is driven by -mu r'' (wheel forced along the trajectory
    r(x)), the same P2 oscillator as the impact.
    """
    x_prof, r_prof = _irregularity_profile(crossing_seed)
    m_r = math.ceil(x_prof[-1] / v * fs_hz)
    tau = np.arange(-m_r, m_r + 1) / fs_hz
    r_t = np.interp(v * tau, x_prof, r_prof) * rms_m  # m, wheel at the impact point at 0
    rbuf = _circular(r_t, n_fft)
    w2 = (2 * np.pi * f) ** 2
    # no contact pulse: the profile is band-limited itself
    h2 = _oscillator_spectrum(f, impacts.p2_hz, _P2_DAMPING, 0.0)
    gain = (
        _P2_TRANSMISSION
        * impacts.receptance_m_n
        * model.point_stiffness_n_m
        * (layout.unsprung_mass_kg / (layout.unsprung_mass_kg + _TRACK_MASS_KG))
    )
    r_spec = sfft.rfft(rbuf)
    # the profile holds no wavelength below 0.1 m; drop what linear interpolation adds there
    r_spec[f > v / (0.8 * _IRREGULARITY_BAND_M[0])] = 0.0
    return gain * w2 * h2 * r_spec


def _spectral_acceleration_g(
    disp_m: np.ndarray, f: np.ndarray, n_fft: int, n_out: int
) -> np.ndarray:
    """The exact second time-derivative of the circular displacement ``disp_m`` (m), in g, over
    its first ``n_out`` samples (spectral, same periodic grid)."""
    return sfft.irfft(-((2 * np.pi * f) ** 2) * sfft.rfft(disp_m), n_fft)[:n_out] / G_MPS2


def _recorded_axles(
    layout: TrainLayout,
    axle_x_m: np.ndarray,
    t_axle_s: np.ndarray,
    first_bogies_missing: int,
    fs_hz: float,
) -> tuple[np.ndarray, int]:
    """Axles in the recording (bool mask) and its first sample of the full timeline: halfway
    between the last missing and the first recorded axle (0 without missing bogies)."""
    bogie_of_axle = (
        np.asarray(layout.bogie_of_axle)
        if layout.bogie_of_axle is not None
        else _assign_bogies(axle_x_m, np.asarray(layout.bogie_centres_m))
    )
    keep = bogie_of_axle >= first_bogies_missing
    i_start = 0
    if first_bogies_missing > 0:
        first_kept = int(np.argmax(keep))
        t_cut = 0.5 * (t_axle_s[first_kept - 1] + t_axle_s[first_kept])
        i_start = round(t_cut * fs_hz)
    return keep, i_start


def _true_axle_max_disp_mm(
    disp_mm: np.ndarray,
    axle_x_m: np.ndarray,
    keep: np.ndarray,
    axle_times_s: np.ndarray,
    v: float,
    fs_hz: float,
) -> np.ndarray:
    """Per recorded axle: max of ``disp_mm`` (mm) within +- half the distance to the nearest
    other axle (at most 1.25 m) of travel at ``v`` (m/s) around its time (s); NaN if empty."""
    gaps = np.diff(axle_x_m)
    near = np.minimum(np.r_[np.inf, gaps], np.r_[gaps, np.inf])
    half_w = np.minimum(0.5 * near, 1.25) / v
    axle_max = []
    for tk, wk in zip(axle_times_s, half_w[keep], strict=True):
        a = max(0, math.ceil((tk - wk) * fs_hz))
        b = min(disp_mm.size, math.floor((tk + wk) * fs_hz) + 1)
        axle_max.append(float(np.max(disp_mm[a:b])) if b > a else float("nan"))
    return np.asarray(axle_max)


def _assign_bogies(axle_x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Index of the nearest bogie centre (m) of each axle position (m)."""
    return np.argmin(np.abs(axle_x[:, None] - centres[None, :]), axis=1)


def _corrupt(
    acc_clean: np.ndarray,
    axle_times_s: np.ndarray,
    speed_mps: float,
    fs_hz: float,
    noise: NoiseParams | None,
    rng: np.random.Generator,
) -> tuple[np.ndarray, float | None]:
    """Add the paper's noise, bias, wake-up, clipping and quantisation (in that order)."""
    acc = acc_clean.copy()
    if noise is None:
        return acc, None
    t = np.arange(acc.size) / fs_hz
    if noise.noise_rms_ratio > 0:
        paper = _scaled_paper_noise_g(acc_clean, t, axle_times_s, speed_mps, fs_hz, noise, rng)
        if paper is not None:
            acc += paper
    acc += noise.bias_g
    wakeup_end: float | None = None
    if noise.wakeup:
        burst = _wakeup_burst_g(t, axle_times_s, fs_hz, noise, rng)
        acc[: burst.size] += burst
        wakeup_end = burst.size / fs_hz
    if noise.clip_g is not None:
        acc = np.clip(acc, -noise.clip_g, noise.clip_g)
    if noise.quantise_bits is not None:
        acc = _quantised(acc, noise.quantise_bits, noise.quantise_range_g)
    return acc, wakeup_end


def _scaled_paper_noise_g(
    acc_clean: np.ndarray,
    t_s: np.ndarray,
    axle_times_s: np.ndarray,
    speed_mps: float,
    fs_hz: float,
    noise: NoiseParams,
    rng: np.random.Generator,
) -> np.ndarray | None:
    """The paper's section 4.3 noise (white + sine, pulsed over the axles), g.

    Scaled to ``noise_rms_ratio`` x the RMS of ``acc_clean``; None when the noise is all zero.
    """
    white = _band_limited_white_noise(acc_clean.size, fs_hz, noise.white_band_hz, rng)
    sine = _low_frequency_sine(white, t_s, fs_hz, noise)
    pulse = _axle_pulsation(t_s, axle_times_s, speed_mps, fs_hz, noise.pulsation)
    total = (white + sine) * pulse
    rms_sig = float(np.sqrt(np.mean(acc_clean**2)))
    rms_noise = float(np.sqrt(np.mean(total**2)))
    if rms_noise > 0:
        return total * (noise.noise_rms_ratio * rms_sig / rms_noise)
    return None


def _band_limited_white_noise(
    n: int, fs_hz: float, band_hz: float, rng: np.random.Generator
) -> np.ndarray:
    """Step (1): unit-variance white noise of ``n`` samples, band 0 - ``band_hz`` Hz (a brick
    wall in the frequency domain; untouched when the band reaches the Nyquist frequency)."""
    white = rng.standard_normal(n)
    band = min(band_hz, fs_hz / 2)
    if band < fs_hz / 2:
        spec = sfft.rfft(white)
        spec[sfft.rfftfreq(n, 1 / fs_hz) > band] = 0.0
        white = sfft.irfft(spec, n)
    return white


def _low_frequency_sine(
    white: np.ndarray, t_s: np.ndarray, fs_hz: float, noise: NoiseParams
) -> np.ndarray:
    """Step (2): sine at 1/(2T) Hz (T the signal duration, s), amplitude ``sine_ratio`` x the
    peak (or RMS, see ``sine_reference``) magnitude of the white noise."""
    T = white.size / fs_hz
    ref = (
        float(np.max(np.abs(white)))
        if noise.sine_reference == "peak"
        else float(np.sqrt(np.mean(white**2)))
    )
    return noise.sine_ratio * ref * np.sin(2 * np.pi * t_s / (2 * T))


def _axle_pulsation(
    t_s: np.ndarray, axle_times_s: np.ndarray, speed_mps: float, fs_hz: float, pulsation: float
) -> np.ndarray:
    """Step (3): noise scale per sample, smooth bumps up to ``pulsation`` over +-1 m of travel
    around each axle time (s); all ones when ``pulsation`` is 1 or there is no axle."""
    n = t_s.size
    pulse = np.ones(n)
    if pulsation != 1.0 and axle_times_s.size:
        half = 1.0 / speed_mps
        bump = np.zeros(n)
        for tk in axle_times_s:
            a = max(0, int((tk - half) * fs_hz))
            b = min(n, int((tk + half) * fs_hz) + 1)
            if b > a:
                u = (t_s[a:b] - tk) / half
                bump[a:b] = np.maximum(bump[a:b], 0.5 * (1 + np.cos(np.pi * np.clip(u, -1, 1))))
        pulse = 1.0 + (pulsation - 1.0) * bump
    return pulse


def _wakeup_burst_g(
    t_s: np.ndarray,
    axle_times_s: np.ndarray,
    fs_hz: float,
    noise: NoiseParams,
    rng: np.random.Generator,
) -> np.ndarray:
    """The wake-up burst added to the first samples, g; its length (samples) sets the end.

    Draws, in this order: the duration and the amplitude when not given, then the ring
    frequency and phase, the hiss and the offset.
    """
    dur = (
        noise.wakeup_duration_s
        if noise.wakeup_duration_s is not None
        # relative to the first recorded axle: ~17 % of bursts outlast it, more reach the
        # basin of the first bogie (the sensor woke up late, paper section 2.1)
        else float(rng.uniform(0.25, 1.15))
        # (at least 0.4 s: a recording that starts late, first bogies missing, still has
        # a burst of normal length, over its first axles)
        * max(0.4, float(axle_times_s[0]) if axle_times_s.size else 0.5)
    )
    amp = (
        noise.wakeup_amplitude_g
        if noise.wakeup_amplitude_g is not None
        else float(rng.uniform(2.0, 15.0))
    )
    m = min(t_s.size, int(dur * fs_hz))
    return _wakeup_burst_shape_g(t_s, m, dur, amp, rng)


def _wakeup_burst_shape_g(
    t_s: np.ndarray, m: int, dur_s: float, amp_g: float, rng: np.random.Generator
) -> np.ndarray:
    """Burst over the first ``m`` sample times ``t_s`` (s), ending smoothly at ``dur_s`` (s),
    peak ``amp_g`` (g)."""
    tw = t_s[:m]
    # non-physical: a ringing burst plus a decaying offset (what ruins a double integration)
    f_ring = float(rng.uniform(20.0, 200.0))
    ring = np.sin(2 * np.pi * f_ring * tw + rng.uniform(0, 2 * np.pi))
    hiss = rng.standard_normal(m)
    offset = rng.uniform(-0.4, 0.4)
    env = np.exp(-4.0 * tw / dur_s) * 0.5 * (1 + np.cos(np.pi * tw / dur_s))
    burst = amp_g * env * (0.6 * ring + 0.3 * hiss + offset)
    peak = float(np.max(np.abs(burst))) if m else 0.0
    if peak > 0:
        burst *= amp_g / peak
    return burst


def _quantised(acc_g: np.ndarray, bits: int, range_g: float) -> np.ndarray:
    """ADC quantisation of ``acc_g`` (g) with ``bits`` over +-``range_g`` (g), saturating."""
    step = 2 * range_g / 2**bits
    return np.clip(np.round(acc_g / step) * step, -range_g, range_g - step)


# ================================================================================================
# Validation sets
# ================================================================================================


def validation_specs(n: int, seed: int) -> list[dict]:
    """Draw ``n`` passage specifications (keyword arguments of :func:`simulate_passage`).

    Train types uniformly from :data:`TRAINS`, speed 20-60 m/s, pad soft/nominal/stiff, ballast
    10-45 MN/m/m, facing/trailing, geometry factor 0.8-1.8, transition-zone irregularity
    0-0.3 mm RMS (smooth nominal design to worse than crossing A), voided sleepers in ~20 % of
    passages (1-3 sleepers, full void or a 1-2 mm gap), vehicle loads spread by 3 %. The
    specification seeds are drawn too, so two different ``seed`` values give independent sets.
    """
    rng = np.random.default_rng(seed)
    # parameters added after the first version come from a second stream, so that the draws of
    # the first version (train, speed, pad, ballast, voids, ...) stay the same for a seed
    rng2 = np.random.default_rng([seed, 2])
    names = sorted(TRAINS)
    specs = []
    for _ in range(n):
        voids = int(rng.integers(1, 4)) if rng.random() < 0.2 else 0
        gap = float(rng.choice([0.0, 1.0, 2.0])) if voids else 0.0
        track = TrackParams(
            ballast_stiffness_mn_m2=float(rng.uniform(10.0, 45.0)),
            pad=str(rng.choice(["soft", "nominal", "stiff"])),  # type: ignore[arg-type]
            direction=str(rng.choice(["facing", "trailing"])),  # type: ignore[arg-type]
            voided_sleepers=voids,
            void_gap_mm=gap,
            geometry_factor=float(rng.uniform(0.8, 1.8)),
            irregularity_rms_mm=float(rng2.uniform(0.0, 0.3)),
            crossing_seed=int(rng2.integers(0, 1000)),
        )
        specs.append(
            {
                "train": str(rng.choice(names)),
                "speed_mps": float(rng.uniform(20.0, 60.0)),
                "track": track,
                "seed": int(rng.integers(0, 2**31 - 1)),
                "load_spread": 0.03,
            }
        )
    return specs


_REALISTIC_SPEEDS_MPS = {
    "X2": (33.0, 56.0),  # up to 200 km/h
    "X31": (28.0, 50.0),  # up to 180 km/h
    "regional": (25.0, 50.0),
    "freight": (20.0, 28.0),  # up to 100 km/h
}


def mix_specs(
    n: int,
    seed: int,
    *,
    trains: list[str] | None = None,
    speed_profile: Literal["uniform", "realistic"] = "uniform",
    vary_track: bool = True,
    base_track: TrackParams | None = None,
    noise: NoiseParams | None = None,
    wakeup_share: float = 0.0,
    missing_share: float = 0.0,
    reverse_share: float = 0.0,
) -> list[dict]:
    """Specifications of a traffic mix (identification references and unknown passages).

    Parameters
    ----------
    n, seed : int
        Number of passages; seed of the draw.
    trains : list of str, optional
        Train kinds to draw from uniformly (default all of :data:`TRAINS`).
    speed_profile : {"uniform", "realistic"}
        "uniform": 20-60 m/s for every type; "realistic": per-type line-speed ranges
        (X2 33-56, X31 28-50, regional 25-50, freight 20-28 m/s).
    vary_track : bool
        Draw pad (soft/stiff/nominal), direction, ballast 10-45 and irregularity 0-0.3 mm per
        passage; otherwise use ``base_track`` for all.
    noise : NoiseParams, optional
        Corruption (default the paper noise); ``wakeup_share`` of the passages get a wake-up
        transient on top.
    missing_share : float
        Share of passages whose recording misses the first 1-2 bogies.
    reverse_share : float
        Share of passages with the train running the other way round (driving trailer first).
        Drawn from a second stream: the other draws do not depend on it.
    """
    rng = np.random.default_rng(seed)
    names = list(trains) if trains else sorted(TRAINS)
    base_noise = NoiseParams() if noise is None else noise
    rng2 = np.random.default_rng([seed, 2])
    specs = []
    for _ in range(n):
        train = str(rng.choice(names))
        lo, hi = (20.0, 60.0)
        if speed_profile == "realistic":
            lo, hi = _REALISTIC_SPEEDS_MPS.get(train, (20.0, 60.0))
        speed = float(rng.uniform(lo, hi))
        if vary_track:
            track = TrackParams(
                ballast_stiffness_mn_m2=float(rng.uniform(10.0, 45.0)),
                pad=str(rng.choice(["soft", "nominal", "stiff"])),  # type: ignore[arg-type]
                direction=str(rng.choice(["facing", "trailing"])),  # type: ignore[arg-type]
                irregularity_rms_mm=float(rng.uniform(0.0, 0.3)),
            )
        else:
            track = base_track or TrackParams()
        wake = bool(rng.random() < wakeup_share)
        missing = int(rng.integers(1, 3)) if rng.random() < missing_share else 0
        specs.append(
            {
                "train": train,
                "speed_mps": speed,
                "track": track,
                "noise": NoiseParams(
                    **{**base_noise.__dict__, "wakeup": base_noise.wakeup or wake}
                ),
                "first_bogies_missing": missing,
                "seed": int(rng.integers(0, 2**31 - 1)),
                "load_spread": 0.03,
                "reverse": bool(rng2.random() < reverse_share),
            }
        )
    return specs


def iter_validation_set(n: int, seed: int, noise: bool | NoiseParams = True):
    """Yield the passages of :func:`validation_set` one by one (saves memory)."""
    noise_p = NoiseParams() if noise is True else (noise or None)
    for spec in validation_specs(n, seed):
        yield simulate_passage(noise=noise_p, **spec)


def validation_set(n: int, seed: int, noise: bool | NoiseParams = True) -> list[SyntheticPassage]:
    """A wide validation set of ``n`` passages (see :func:`validation_specs`).

    Parameters
    ----------
    n : int
        Number of passages.
    seed : int
        Use different seeds for tuning and held-out sets.
    noise : bool or NoiseParams
        True: the paper's section 4.3 noise; False: clean acceleration; or explicit params.
    """
    return list(iter_validation_set(n, seed, noise))


# ================================================================================================
# Calibration report
# ================================================================================================


def band_rms_mm(
    passage: SyntheticPassage,
    band_m: tuple[float, float] = (0.1, 1.0),
    half_window_m: float = 4.0,
    bogie: int = -1,
) -> float:
    """RMS of the true displacement band-passed to wavelengths ``band_m`` (paper 6.1/6.2), mm,
    over +-``half_window_m`` around one bogie centre (default the last). 4th-order Butterworth,
    zero phase, band edges converted with the speed (f = v / wavelength)."""
    from scipy import signal

    v, fs = passage.speed_mps, passage.fs_hz
    lo, hi = v / band_m[1], min(v / band_m[0], 0.45 * fs)
    sos = signal.butter(4, [lo, hi], btype="band", fs=fs, output="sos")
    b = signal.sosfiltfilt(sos, passage.disp_mm)
    tc = passage.bogie_times_s[bogie]
    i0 = max(0, int((tc - half_window_m / v) * fs))
    i1 = min(b.size, int((tc + half_window_m / v) * fs))
    return float(np.sqrt(np.mean(b[i0:i1] ** 2)))


def literal_mask_share(passage: SyntheticPassage, loaded_fraction: float = 0.1) -> float:
    """Share of the truly loaded samples (true displacement above ``loaded_fraction`` of its
    maximum) that the paper's literal step-1 mask (quadratic detrend, squared acceleration,
    2 m moving average, < 2 % of its maximum) calls "at rest". A diagnostic of the data, not a
    method: 0 means the literal mask is right, 0.3 means it pins a third of the loaded samples."""
    acc = passage.acc_clean_g
    n = acc.size
    x = np.arange(n, dtype=float)
    a = acc - np.polyval(np.polyfit(x, acc, 2), x)
    m = max(1, round(2.0 / passage.speed_mps * passage.fs_hz))
    env = np.convolve(a * a, np.ones(m) / m, mode="same")
    mask = env < 0.02 * env.max()
    loaded = passage.disp_mm > loaded_fraction * passage.disp_mm.max()
    return float(np.sum(mask & loaded) / max(1, np.sum(loaded)))


def calibration_figures(n_seeds: int = 3) -> dict[str, object]:
    """Measure the figures the generator is calibrated against (docs/synthetic.md).

    X2 at 44.44 m/s (160 km/h, paper 6.2), means over ``n_seeds`` passage seeds. Returns a
    JSON-able dict; ``crossmon simulate --calibration`` prints it.
    """
    import time

    seeds = range(n_seeds)
    v = 44.44
    out: dict[str, object] = {}
    out["max_disp_mm_by_ballast"] = {
        d: {
            str(kb): _mean_max_disp_mm(
                v, TrackParams(ballast_stiffness_mn_m2=kb, direction=d), seeds
            )
            for kb in (10.0, 20.0, 30.0, 45.0)
        }
        for d in ("facing", "trailing")
    }
    out["paper_6_2_max_disp_mm"] = {
        "facing": {"10": 1.65, "30": 0.71},
        "trailing": {"10": 1.58, "30": 0.65},
        "3_voided": 3.0,
    }
    out["max_disp_mm_voids"] = {
        f"{nv}x{'full' if g == 0 else f'{g:g}mm'}": _mean_max_disp_mm(
            v, TrackParams(voided_sleepers=nv, void_gap_mm=g), seeds
        )
        for nv, g in ((1, 0.0), (3, 0.0), (3, 1.0), (3, 2.0))
    }
    out["crossing_geometries_44mps"] = {
        pad: {name: _crossing_geometry_figures(v, pad, name, seeds) for name in CROSSING_GEOMETRIES}
        for pad in ("soft", "nominal", "stiff")
    }
    out["paper_6_2_band_rms_mm"] = {
        "A": {"soft": 0.025, "nominal": 0.028, "stiff": 0.029},
        "B": {"soft": 0.045, "nominal": 0.051, "stiff": 0.048},
    }
    out["peak_acc_random_mix_20_60mps"] = _peak_acc_random_mix(n_seeds)
    t0 = time.perf_counter()
    p = simulate_passage("X2", v, noise=NoiseParams(), seed=0)
    out["time_s_per_passage"] = {
        "duration_s": round(p.duration_s, 2),
        "simulate_s": round(time.perf_counter() - t0, 3),
    }
    return out


def _mean_max_disp_mm(v: float, track: TrackParams, seeds: range) -> float:
    """Mean over the passage ``seeds`` of the maximum true displacement of an X2 at ``v`` (m/s)
    on ``track``, mm, rounded to 0.001 mm."""
    return round(
        float(
            np.mean([simulate_passage("X2", v, track=track, seed=s).disp_mm.max() for s in seeds])
        ),
        3,
    )


def _crossing_geometry_figures(v: float, pad: str, geometry: str, seeds: range) -> dict[str, float]:
    """Band RMS (mm), maximum displacement (mm), peak acceleration (g) and the literal mask's
    loaded share of an X2 at ``v`` (m/s) over a named crossing geometry, means over ``seeds``."""
    ps = [simulate_passage("X2", v, track=crossing_track(geometry, pad=pad), seed=s) for s in seeds]
    return {
        "band_rms_mm": round(float(np.mean([band_rms_mm(p) for p in ps])), 4),
        "max_disp_mm": round(float(np.mean([p.disp_mm.max() for p in ps])), 3),
        "peak_acc_g": round(float(np.mean([np.abs(p.acc_clean_g).max() for p in ps])), 1),
        "literal_mask_loaded_share": round(float(np.mean([literal_mask_share(p) for p in ps])), 3),
    }


def _peak_acc_random_mix(n_seeds: int) -> dict[str, object]:
    """Per pad: percentiles 5/50/95 (g) and the share above 50 g of the peak clean acceleration
    of ``8 n_seeds`` random passages at 10 kHz (train 20-60 m/s, ballast, direction and
    irregularity drawn from one stream, seed 12345, pad after pad)."""
    rng = np.random.default_rng(12345)
    peaks: dict[str, object] = {}
    for pad in ("soft", "nominal", "stiff"):
        pk = []
        for i in range(8 * n_seeds):
            track = TrackParams(
                pad=pad,  # type: ignore[arg-type]
                ballast_stiffness_mn_m2=float(rng.uniform(10, 45)),
                direction=str(rng.choice(["facing", "trailing"])),  # type: ignore[arg-type]
                irregularity_rms_mm=float(rng.uniform(0.0, 0.3)),
            )
            p = simulate_passage(
                str(rng.choice(sorted(TRAINS))),
                float(rng.uniform(20, 60)),
                track=track,
                seed=i,
                fs_hz=10000.0,
            )
            pk.append(float(np.abs(p.acc_clean_g).max()))
        arr = np.asarray(pk)
        peaks[pad] = {
            "p5_p50_p95_g": [round(float(x), 1) for x in np.percentile(arr, [5, 50, 95])],
            "share_above_50g": round(float(np.mean(arr > 50.0)), 3),
        }
    return peaks


# ================================================================================================
# Files
# ================================================================================================


def labelled_metadata(passage: SyntheticPassage) -> dict[str, str]:
    """Metadata for a labelled reference file: ``train_type`` and ``speed_mps``."""
    return {"train_type": passage.train, "speed_mps": f"{passage.speed_mps:.3f}"}


def passage_file_bytes(
    passage: SyntheticPassage,
    fmt: Literal["csv", "tsv", "npy", "npz"] = "csv",
    gz: bool = False,
    metadata: dict[str, str] | None = None,
    unit: Literal["g", "mps2"] = "g",
    time_column: bool = False,
) -> bytes:
    """Serialise the recorded acceleration in one of the passage file formats (docs/CONTRACTS.md).

    CSV/TSV: ``# key: value`` metadata lines (always ``fs_hz`` and ``unit``), then a header row
    (``acc_g`` / ``acc_mps2``, or ``t_s`` plus that), then one sample per row. NPY: the 1-D array
    in g only (the sample rate must be given separately; ``unit="mps2"`` is refused). NPZ:
    ``acc_g`` or ``acc_mps2`` plus ``fs_hz`` (and the metadata as string scalars). ``gz``
    gzip-compresses (deterministic, mtime 0).
    """
    if unit not in ("g", "mps2"):
        raise ValueError("unit must be 'g' or 'mps2'")
    if fmt == "npy" and unit != "g":
        raise ValueError("a .npy passage is in g by definition (docs/CONTRACTS.md)")
    values = passage.acc_g if unit == "g" else passage.acc_g * G_MPS2
    col = "acc_g" if unit == "g" else "acc_mps2"
    meta = {"fs_hz": f"{passage.fs_hz:g}", "unit": unit}
    for k, val in (metadata or {}).items():
        key = str(k).strip().lower()
        if key in meta and str(val) != meta[key]:
            raise ValueError(f"metadata {key}={val!r} contradicts the passage ({meta[key]})")
        meta[key] = str(val)
    if fmt in ("csv", "tsv"):
        sep = "," if fmt == "csv" else "\t"
        lines = [f"# {k}: {val}" for k, val in meta.items()]
        buf = io.StringIO()
        buf.write("\n".join(lines) + "\n")
        if time_column:
            buf.write(f"t_s{sep}{col}\n")
            buf.write(
                _rows([np.arange(values.size) / passage.fs_hz, values], ["%.9f", "%.9g"], sep)
            )
        else:
            buf.write(f"{col}\n")
            buf.write(_rows([values], ["%.9g"], sep))
        data = buf.getvalue().encode("ascii")
    elif fmt == "npy":
        b = io.BytesIO()
        np.save(b, np.asarray(values, dtype=np.float64))
        data = b.getvalue()
    elif fmt == "npz":
        b = io.BytesIO()
        arrays: dict[str, np.ndarray] = {
            col: np.asarray(values, dtype=np.float64),
            "fs_hz": np.asarray(passage.fs_hz),
        }
        for k, val in meta.items():
            if k not in ("fs_hz",) and k not in arrays:
                arrays[k] = np.asarray(val)
        np.savez(b, **arrays)
        data = b.getvalue()
    else:
        raise ValueError(f"unknown format {fmt!r}")
    # level 6: 2.5x faster than the default 9 for < 1 % larger files
    return gzip.compress(data, compresslevel=6, mtime=0) if gz else data


def truth_csv_bytes(passage: SyntheticPassage) -> bytes:
    """The true displacement as CSV ``t_s,disp_mm`` (with ``# fs_hz`` metadata)."""
    buf = io.StringIO()
    buf.write(f"# fs_hz: {passage.fs_hz:g}\n# unit: mm\nt_s,disp_mm\n")
    buf.write(_rows([passage.t_s, passage.disp_mm], ["%.9f", "%.9g"], ","))
    return buf.getvalue().encode("ascii")


def _rows(columns: list[np.ndarray], fmts: list[str], sep: str) -> str:
    """Text rows, one per sample (5x faster than ``np.savetxt``)."""
    row = sep.join(fmts) + "\n"
    flat = np.column_stack(columns).ravel().tolist()
    return (row * columns[0].size) % tuple(flat)


__all__ = [
    "CROSSING_GEOMETRIES",
    "PAD_STIFFNESS_MN_M",
    "TRAINS",
    "NoiseParams",
    "SyntheticPassage",
    "TrackParams",
    "TrainLayout",
    "band_rms_mm",
    "calibration_figures",
    "crossing_track",
    "iter_validation_set",
    "labelled_metadata",
    "literal_mask_share",
    "make_train",
    "mix_specs",
    "paper_noise",
    "passage_file_bytes",
    "reversed_layout",
    "sensor_noise",
    "simulate_passage",
    "truth_csv_bytes",
    "validation_set",
    "validation_specs",
]
