"""The result of analysing one passage: what the worker stores and the CLI prints.

CONTRACT shared by the processing core, the data layer, the API and the CLI.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

# Spatial grid of the last-bogie signature, metres from the bogie centre (paper section 6).
SIGNATURE_GRID_M = np.round(np.arange(-4.0, 4.0 + 1e-9, 0.05), 2)

SpeedSource = Literal["given", "identified", "estimated"]


@dataclass(frozen=True)
class Axle:
    t_s: float  # time of the axle over the sensor sleeper, s from the first recorded sample
    disp_mm: float  # sleeper displacement maximum under this axle, positive down


@dataclass(frozen=True)
class Bogie:
    t_s: float  # time of the bogie centre
    max_disp_mm: float


@dataclass
class PassageResult:
    """Everything the pipeline knows about one passage. Arrays are not JSON-serialised."""

    status: Literal["ok", "rejected"]
    reject_reason: str | None
    fs_hz: float
    duration_s: float
    peak_acc_g: float
    algorithm_version: str
    params: dict[str, Any]
    flags: list[str] = field(default_factory=list)
    speed_mps: float | None = None
    speed_source: SpeedSource | None = None
    speed_uncertainty_mps: float | None = None
    train_type: str | None = None
    train_subtype: str | None = None
    similarity: float | None = None
    similarities: dict[str, float] = field(default_factory=dict)
    reference_set_version: str | None = None
    cutoff_hz: float | None = None
    axles: list[Axle] = field(default_factory=list)
    bogies: list[Bogie] = field(default_factory=list)
    max_disp_mm: float | None = None
    mean_axle_max_disp_mm: float | None = None
    last_bogie_max_disp_mm: float | None = None
    band_rms_mm: float | None = None
    long_wave_energy_share: float | None = None  # share of energy at wavelengths > 0.5 m
    quasi_static_max_disp_mm: float | None = None  # max of the > 1 m wavelength part
    transient_end_s: float | None = None  # wake-up transient cut before this time
    # Arrays (not in to_json): on the recording's time base after the transient cut.
    last_bogie_signature_mm: np.ndarray | None = None  # on SIGNATURE_GRID_M
    displacement_mm: np.ndarray | None = None
    band_disp_mm: np.ndarray | None = None
    at_rest: np.ndarray | None = None  # bool mask

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict of the scalar fields, axles and bogies (no time series)."""
        out = asdict(self)
        for key in ("last_bogie_signature_mm", "displacement_mm", "band_disp_mm", "at_rest"):
            out.pop(key)
        return out
