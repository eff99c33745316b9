"""Re-analyse one stored passage for display (time series are not stored, indicators are)."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import HTTPException, Request
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Passage, PassageResult


def passage_analysis(request: Request, session: Session, passage_id: int) -> tuple[Any, np.ndarray]:
    """(PassageResult with arrays, full acceleration in g) recomputed from the raw file.

    The stored speed and beta prior are reused so the recomputed curves match the stored
    indicators.
    """
    from app.processing.passage_file import read_passage
    from app.processing.pipeline import analyse_passage, stored_beta_prior

    p = session.get(Passage, passage_id)
    if p is None:
        raise HTTPException(404, f"no passage {passage_id}")
    stored = session.scalar(
        select(PassageResult).where(
            PassageResult.passage_id == p.id, PassageResult.is_current.is_(True)
        )
    )
    speed = stored.speed_mps if stored is not None else None
    prior = stored_beta_prior(stored.params) if stored is not None else None
    key, fs = p.storage_key, p.fs_hz
    session.rollback()  # the analysis takes a moment: hold no transaction meanwhile
    try:
        data = request.app.state.store.get(key)
    except KeyError:
        raise HTTPException(404, "the raw file of this passage is not in the store") from None
    recording = read_passage(data, fs_hz=fs)
    result = analyse_passage(recording, speed_mps=speed, beta_prior=prior)
    return result, np.asarray(recording.acc_g, dtype=float)
