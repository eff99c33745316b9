"""90 % confidence band of last-bogie displacement signatures (paper section 6.1, Figs. 19-22).

At every point of the spatial grid (``app.processing.result.SIGNATURE_GRID_M``, metres from the
bogie centre) the band is the 5th-95th percentile of the signatures of the selected passages.
The paper draws "three selected examples" on top; we choose them reproducibly as the passages
whose signature maximum is closest to the 10th, 50th and 90th percentile of all maxima, so the
examples show a low, a typical and a high passage rather than three random ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SignatureBand:
    """Percentile band on a spatial grid.

    Attributes
    ----------
    grid_m : ndarray, shape (g,)
        Position relative to the bogie centre, m.
    low_mm, median_mm, high_mm : ndarray, shape (g,)
        Lower percentile, median and upper percentile of displacement, mm (positive down);
        NaN where fewer than ``min_count`` signatures have a finite value.
    count : int
        Number of signatures used.
    example_indices : list[int]
        Row indices (into the *input* arrays) of the example signatures.
    percentiles : tuple[float, float]
    """

    grid_m: np.ndarray
    low_mm: np.ndarray
    median_mm: np.ndarray
    high_mm: np.ndarray
    count: int
    example_indices: list[int] = field(default_factory=list)
    percentiles: tuple[float, float] = (5.0, 95.0)


def select_signatures(
    n: int,
    *,
    train_types: Sequence[str | None] | None = None,
    speeds_mps: np.ndarray | None = None,
    include_types: Sequence[str] | None = None,
    speed_range_mps: tuple[float | None, float | None] | None = None,
) -> np.ndarray:
    """Boolean mask of the passages that pass the train-type and speed filters.

    ``include_types`` None keeps every type (including unidentified passages); a speed bound
    of None is open. Passages without a speed fail any speed filter that has a bound.
    """
    mask = np.ones(n, dtype=bool)
    if include_types is not None and train_types is not None:
        wanted = set(include_types)
        mask &= np.array([t in wanted for t in train_types], dtype=bool)
    if speed_range_mps is not None and speeds_mps is not None:
        lo, hi = speed_range_mps
        v = np.asarray(speeds_mps, dtype=float)
        with np.errstate(invalid="ignore"):
            if lo is not None:
                mask &= v >= lo
            if hi is not None:
                mask &= v <= hi
        if lo is not None or hi is not None:
            mask &= np.isfinite(v)
    return mask


def signature_band(
    signatures_mm: np.ndarray,
    grid_m: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    percentiles: tuple[float, float] = (5.0, 95.0),
    n_examples: int = 3,
    min_count: int = 1,
) -> SignatureBand:
    """Pointwise percentile band of signatures.

    Parameters
    ----------
    signatures_mm : ndarray, shape (n, g)
        One signature per row on ``grid_m``, mm; NaN where the recording did not cover a point.
    grid_m : ndarray, shape (g,)
    mask : ndarray of bool, shape (n,), optional
        Rows to use (see :func:`select_signatures`).
    percentiles : (low, high)
        Percentiles in 0..100 (numpy's linear interpolation between order statistics).
    n_examples : int
        Number of example rows to return (0..n).
    min_count : int
        Minimum finite values at a grid point for the band to be defined there.
    """
    S = np.asarray(signatures_mm, dtype=float)
    grid = np.asarray(grid_m, dtype=float)
    if S.ndim != 2 or S.shape[1] != grid.size:
        raise ValueError(f"signatures must have shape (n, {grid.size}), got {S.shape}")
    rows = np.arange(S.shape[0])
    if mask is not None:
        rows = rows[np.asarray(mask, dtype=bool)]
    # A signature with no finite value carries no information.
    rows = rows[np.isfinite(S[rows]).any(axis=1)] if rows.size else rows
    g = grid.size
    nan = np.full(g, np.nan)
    if rows.size == 0:
        return SignatureBand(grid, nan, nan.copy(), nan.copy(), 0, [], percentiles)
    sel = S[rows]
    finite_count = np.isfinite(sel).sum(axis=0)
    ok = finite_count >= max(min_count, 1)
    low, med, high = nan.copy(), nan.copy(), nan.copy()
    if ok.any():
        q = np.nanpercentile(sel[:, ok], [percentiles[0], 50.0, percentiles[1]], axis=0)
        low[ok], med[ok], high[ok] = q
    examples = _examples(sel, rows, n_examples)
    return SignatureBand(grid, low, med, high, int(rows.size), examples, percentiles)


def _examples(sel: np.ndarray, rows: np.ndarray, n_examples: int) -> list[int]:
    if n_examples <= 0:
        return []
    peak = np.nanmax(sel, axis=1)
    if n_examples >= rows.size:
        return [int(r) for r in rows[np.argsort(peak, kind="stable")]]
    targets = (
        np.nanpercentile(peak, np.linspace(10, 90, n_examples))
        if n_examples > 1
        else [np.nanmedian(peak)]
    )
    chosen: list[int] = []
    for t in targets:
        order = np.argsort(np.abs(peak - t), kind="stable")
        for i in order:
            if int(rows[i]) not in chosen:
                chosen.append(int(rows[i]))
                break
    return chosen
