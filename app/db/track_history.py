"""What earlier passages of a crossing say about its track: the basin stiffness beta.

beta (1/m) is a property of the track's support, not of the train, and is the shape parameter
that carries most of the reconstruction error under noise (docs/reconstruction.md, "Basin
shape under noise"). The worker pools the betas of the crossing's recent passages into a
prior for the next one (:func:`app.processing.basin.pool_beta`); this module reads them.
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Passage
from app.db.models import PassageResult as ResultRow

DEFAULT_WINDOW_DAYS = 14.0
DEFAULT_LIMIT = 50


def _positive(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    value = float(value)
    return value if math.isfinite(value) and value > 0 else None


def earlier_betas(
    session: Session,
    crossing_id: int,
    recorded_at: dt.datetime,
    *,
    window_days: float = DEFAULT_WINDOW_DAYS,
    limit: int = DEFAULT_LIMIT,
) -> list[tuple[float, float]]:
    """Own beta and its std, (1/m, 1/m), of the crossing's earlier passages, newest first.

    Reads the current results with status ``"ok"`` of the passages of ``crossing_id``
    recorded strictly before ``recorded_at`` and at most ``window_days`` before it (the
    newest ``limit`` of them, by ``recorded_at`` then id), and returns from each result's
    ``params`` the passage's own beta (``basin_beta_own_per_m``, i.e. before any prior, so a
    prior is never counted twice; ``basin_beta_per_m`` for results stored before that key
    existed, which had no prior) and ``basin_beta_std_per_m``. Results without a finite
    positive pair (the ``paper`` method, no noise PSD, results older than these keys) are
    skipped, so fewer than ``limit`` pairs may come back.

    One indexed query (``ix_passages_crossing_id_recorded_at``); the JSON is read in Python
    so the same code serves SQLite and PostgreSQL.
    """
    if limit <= 0:
        return []
    since = recorded_at - dt.timedelta(days=window_days)
    rows = session.execute(
        select(ResultRow.params)
        .join(Passage, Passage.id == ResultRow.passage_id)
        .where(
            Passage.crossing_id == crossing_id,
            Passage.recorded_at < recorded_at,
            Passage.recorded_at >= since,
            ResultRow.is_current,
            ResultRow.status == "ok",
        )
        .order_by(Passage.recorded_at.desc(), Passage.id.desc())
        .limit(limit)
    ).scalars()
    out: list[tuple[float, float]] = []
    for params in rows:
        if not isinstance(params, dict):
            continue
        own = params.get("basin_beta_own_per_m")
        if own is None:
            own = params.get("basin_beta_per_m")
        beta, std = _positive(own), _positive(params.get("basin_beta_std_per_m"))
        if beta is not None and std is not None:
            out.append((beta, std))
    return out
