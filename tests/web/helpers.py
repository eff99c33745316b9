"""Insert crossings, passages and current results directly (no pipeline) for web/db tests."""

from __future__ import annotations

import datetime as dt
import hashlib
from collections.abc import Callable, Sequence

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import Crossing, Passage, PassageResult
from app.processing.result import SIGNATURE_GRID_M

T0 = dt.datetime(2024, 1, 1, tzinfo=dt.UTC)


def make_crossing(session: Session, code: str, **kw: object) -> Crossing:
    c = Crossing(
        code=code,
        name=f"crossing {code}",
        design=kw.pop("design", "EV-60E"),
        rail_pad=kw.pop("rail_pad", "soft"),
        direction=kw.pop("direction", "facing"),
        radius_m=kw.pop("radius_m", 1200.0),
        **kw,
    )
    session.add(c)
    session.flush()
    return c


def add_results(
    factory: sessionmaker[Session],
    code: str,
    n: int,
    *,
    disp_fn: Callable[[int], float] = lambda i: 1.0,
    band_fn: Callable[[int], float] = lambda i: 0.03,
    every: dt.timedelta = dt.timedelta(hours=1),
    start: dt.datetime = T0,
    statuses: Sequence[str] | None = None,
    train_types: Sequence[str | None] = ("X2", "X31", "freight", None),
    hook: Callable[[Session, int], None] | None = None,
    crossing_kw: dict | None = None,
) -> list[int]:
    """n passages of one crossing, one every ``every``; status "ok" unless ``statuses``.

    With ``hook`` each passage is stored in its own transaction and the hook is called after
    it, as the worker does.
    """
    from sqlalchemy import select

    ids: list[int] = []
    with factory() as s, s.begin():
        c = s.scalar(select(Crossing).where(Crossing.code == code)) or make_crossing(
            s, code, **(crossing_kw or {})
        )
        cid = c.id
    g = SIGNATURE_GRID_M
    session = factory()
    try:
        if hook is None:
            session.begin()
        for i in range(n):
            if hook is not None:
                session.begin()
            st = statuses[i % len(statuses)] if statuses else "ok"
            p = Passage(
                crossing_id=cid,
                recorded_at=start + i * every,
                sha256=hashlib.sha256(f"{code}-{i}".encode()).hexdigest(),
                size_bytes=1,
                format="csv",
                storage_key=f"k{i}",
                status="done" if st == "ok" else "rejected",
                reject_reason=None if st == "ok" else st,
            )
            session.add(p)
            session.flush()
            d = float(disp_fn(i))
            sig = d * np.exp(-((g - 1.2) ** 2) / 0.5) + d * np.exp(-((g + 1.2) ** 2) / 0.5)
            sig = sig / sig.max() * d
            session.add(
                PassageResult(
                    passage_id=p.id,
                    algorithm_version="test",
                    is_current=True,
                    status="ok" if st == "ok" else "rejected",
                    reject_reason=None if st == "ok" else st,
                    fs_hz=20000.0,
                    duration_s=5.0,
                    peak_acc_g=10.0 + d,
                    speed_mps=30.0 + (i % 5) * 5,
                    train_type=train_types[i % len(train_types)] if st == "ok" else None,
                    max_disp_mm=d if st == "ok" else None,
                    band_rms_mm=float(band_fn(i)) if st == "ok" else None,
                    cutoff_hz=0.8,
                    axle_count=4,
                    bogie_count=2,
                    last_bogie_signature=PassageResult.pack_signature(sig) if st == "ok" else None,
                )
            )
            session.flush()
            ids.append(p.id)
            if hook is not None:
                hook(session, p.id)
                session.commit()
        if hook is None:
            session.commit()
    finally:
        session.close()
    return ids
