"""Read one train passage from bytes: format detection, validation, clear errors.

CONTRACT (to be implemented by the parsing work; the types below are what the rest of the
system relies on).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEFAULT_MAX_DURATION_S = 120.0
G_MPS2 = 9.80665


class PassageFileError(ValueError):
    """A passage file that cannot be accepted.

    ``code`` is a stable machine-readable slug (e.g. ``"empty"``, ``"nan"``, ``"missing_fs"``,
    ``"too_short"``); ``str(err)`` is a sentence a gateway integrator understands.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class Recording:
    """One passage: vertical sleeper acceleration in g (positive down) sampled at ``fs_hz``."""

    acc_g: np.ndarray
    fs_hz: float
    format: str  # "csv", "tsv", "npy", "npz" (+ ".gz" when compressed)
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return self.acc_g.size / self.fs_hz
