"""Time-domain displacement integration methods the paper compares against (section 4.1, 4.3).

For the benchmark only (bench/reconstruction.py); never used by the pipeline.

- Trifunac & Lee (1990): high-pass the acceleration, integrate, high-pass the velocity,
  integrate, high-pass the displacement. Causal Butterworth filters (their non-linear phase is
  what the paper blames for distorted bogie signatures).
- Converse & Brady (1992), BAP: zero padding at both ends, least-squares linear detrend of the
  velocity after the first integration, acausal (zero-phase, sosfiltfilt) Butterworth filters.
- Chiu (1997): BAP plus a least-squares linear detrend of the acceleration first.

All integrate with the 1/3 Simpson rule (``scipy.integrate.cumulative_simpson``). Filter order
4, 6 or 8 and cut-off 0.8 Hz as in the paper's Fig. 15/16. Like the paper's comparison, they
have no at-rest baseline correction.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import integrate, signal

from app.processing.reconstruction import G0_MPS2

Peer = Literal["trifunac", "converse", "chiu"]
PEERS: tuple[Peer, ...] = ("trifunac", "converse", "chiu")


def _simpson(x: np.ndarray, dt: float) -> np.ndarray:
    return integrate.cumulative_simpson(x, dx=dt, initial=0.0)


def _detrend_linear(x: np.ndarray) -> np.ndarray:
    return signal.detrend(x, type="linear")


def peer_displacement(
    acc_g: np.ndarray,
    fs_hz: float,
    method: Peer,
    *,
    order: int = 6,
    cutoff_hz: float = 0.8,
    pad_s: float = 2.0,
) -> np.ndarray:
    """Displacement by one of the time-domain peer methods.

    Parameters
    ----------
    acc_g : ndarray, shape (T,)
        Acceleration, g, positive down.
    fs_hz : float
        Sampling rate, Hz.
    method : {"trifunac", "converse", "chiu"}
        Peer method.
    order : int
        Butterworth high-pass order (paper: 4, 6, 8).
    cutoff_hz : float
        High-pass cut-off, Hz (paper: 0.8).
    pad_s : float
        Zero padding at each end for BAP / Chiu, s.

    Returns
    -------
    ndarray, shape (T,)
        Displacement, mm, positive down.
    """
    a = np.asarray(acc_g, dtype=np.float64) * (G0_MPS2 * 1000.0)  # mm/s^2
    dt = 1.0 / fs_hz
    sos = signal.butter(order, cutoff_hz / (fs_hz / 2.0), btype="highpass", output="sos")
    if method == "trifunac":

        def hp(x: np.ndarray) -> np.ndarray:
            return signal.sosfilt(sos, x)

        v = _simpson(hp(a - a[0]), dt)
        d = _simpson(hp(v), dt)
        return hp(d)
    if method in ("converse", "chiu"):
        if method == "chiu":
            a = _detrend_linear(a)
        npad = round(pad_s * fs_hz)
        ap = np.concatenate([np.zeros(npad), a - a.mean(), np.zeros(npad)])

        def hp0(x: np.ndarray) -> np.ndarray:
            return signal.sosfiltfilt(sos, x)

        v = _detrend_linear(_simpson(hp0(ap), dt))
        d = _simpson(hp0(v), dt)
        return hp0(d)[npad : npad + a.size]
    raise ValueError(f"unknown peer method {method!r}")
