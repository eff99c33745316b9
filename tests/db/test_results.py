"""Versioned, idempotent result storage on SQLite and PostgreSQL."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from app.db import queue
from app.db.models import Passage
from app.db.models import PassageResult as ResultRow
from app.db.results import current_result, store_result
from app.processing.result import SIGNATURE_GRID_M, Axle, Bogie, PassageResult


def make_result(version: str = "1.0.0", max_disp_mm: float = 1.5, **kw) -> PassageResult:
    base = dict(
        status="ok",
        reject_reason=None,
        fs_hz=20000.0,
        duration_s=6.0,
        peak_acc_g=12.5,
        algorithm_version=version,
        params={"cutoff": {"min_hz": 2.0}, "method": "robust"},
        flags=["wakeup_transient"],
        speed_mps=44.0,
        speed_source="identified",
        speed_uncertainty_mps=0.8,
        train_type="X2",
        train_subtype="X2-6",
        similarity=0.93,
        similarities={"X2": 0.93, "freight": 0.41},
        reference_set_version="refs-1",
        cutoff_hz=3.1,
        axles=[Axle(0.5, 1.2), Axle(0.55, 1.4)],
        bogies=[Bogie(0.525, 1.4)],
        max_disp_mm=max_disp_mm,
        mean_axle_max_disp_mm=1.3,
        last_bogie_max_disp_mm=1.4,
        band_rms_mm=0.2,
        long_wave_energy_share=0.7,
        quasi_static_max_disp_mm=1.1,
        transient_end_s=0.05,
        last_bogie_signature_mm=np.sin(SIGNATURE_GRID_M),
    )
    base.update(kw)
    return PassageResult(**base)


def _count(session_factory) -> int:
    with session_factory() as s:
        return s.scalar(select(func.count()).select_from(ResultRow))


def test_store_roundtrip_every_field(session_factory, passage_factory):
    pid = passage_factory(1)[0]
    res = make_result()
    with session_factory() as s, s.begin():
        store_result(s, pid, res, job_id=7)
    with session_factory() as s:
        row = current_result(s, pid)
        for name in (
            "peak_acc_g",
            "speed_mps",
            "train_type",
            "cutoff_hz",
            "max_disp_mm",
            "band_rms_mm",
            "long_wave_energy_share",
            "quasi_static_max_disp_mm",
        ):
            assert getattr(row, name) == getattr(res, name), name
        assert row.flags == ["wakeup_transient"] and row.params == res.params
        assert row.axles == [{"t_s": 0.5, "disp_mm": 1.2}, {"t_s": 0.55, "disp_mm": 1.4}]
        assert row.axle_count == 2 and row.bogie_count == 1 and row.job_id == 7
        sig = row.last_bogie_signature_mm
        assert sig.shape == SIGNATURE_GRID_M.shape
        np.testing.assert_allclose(sig, np.sin(SIGNATURE_GRID_M), atol=1e-6)  # float32
        assert len(row.last_bogie_signature) == 4 * SIGNATURE_GRID_M.size
        p = s.get(Passage, pid)
        assert (p.status, p.algorithm_version, p.fs_hz) == ("done", "1.0.0", 20000.0)


def test_rerun_same_version_replaces(session_factory, passage_factory):
    pid = passage_factory(1)[0]
    for disp in (1.5, 2.5):
        with session_factory() as s, s.begin():
            store_result(s, pid, make_result(max_disp_mm=disp))
    assert _count(session_factory) == 1
    with session_factory() as s:
        assert current_result(s, pid).max_disp_mm == 2.5


def test_new_version_keeps_old_and_swaps_current(session_factory, passage_factory):
    pid = passage_factory(1)[0]
    with session_factory() as s, s.begin():
        store_result(s, pid, make_result("1.0.0", max_disp_mm=1.0))
    with session_factory() as s, s.begin():
        store_result(s, pid, make_result("2.0.0", max_disp_mm=2.0))
        # Inside the swap transaction exactly one row is current.
        n_current = s.scalar(
            select(func.count()).where(ResultRow.passage_id == pid, ResultRow.is_current)
        )
        assert n_current == 1
    with session_factory() as s:
        rows = s.scalars(select(ResultRow).order_by(ResultRow.algorithm_version)).all()
        assert [(r.algorithm_version, r.is_current) for r in rows] == [
            ("1.0.0", False),
            ("2.0.0", True),
        ]
        assert s.get(Passage, pid).algorithm_version == "2.0.0"


def test_rejected_result_and_non_finite_values(session_factory, passage_factory):
    pid = passage_factory(1)[0]
    res = make_result(
        status="rejected",
        reject_reason="clipped: 50 g",
        max_disp_mm=math.nan,
        axles=[],
        bogies=[],
        last_bogie_signature_mm=None,
        similarities={"X2": math.inf},
    )
    with session_factory() as s, s.begin():
        store_result(s, pid, res)
    with session_factory() as s:
        row = current_result(s, pid)
        assert row.max_disp_mm is None and row.similarities == {"X2": None}
        assert row.last_bogie_signature_mm is None and row.axle_count == 0
        p = s.get(Passage, pid)
        assert (p.status, p.reject_reason) == ("rejected", "clipped: 50 g")


def test_only_one_current_result_per_passage(session_factory, passage_factory):
    pid = passage_factory(1)[0]
    with session_factory() as s, s.begin():
        store_result(s, pid, make_result("1.0.0"))
    with session_factory() as s, pytest.raises(IntegrityError), s.begin():
        s.add(
            ResultRow(
                passage_id=pid,
                algorithm_version="9",
                is_current=True,
                status="ok",
                fs_hz=1.0,
                duration_s=1.0,
                peak_acc_g=1.0,
            )
        )
        s.flush()


def test_lost_lease_stores_nothing(engine, session_factory, passage_factory):
    import datetime as dt

    from sqlalchemy import update

    from app.db.models import Job

    pid = passage_factory(1)[0]
    job = queue.claim(engine, "w1", lease_s=30)
    with engine.begin() as conn:
        conn.execute(
            update(Job).values(lease_expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1))
        )
    with pytest.raises(queue.LeaseLostError), session_factory() as s, s.begin():
        queue.complete(s, job)
        store_result(s, pid, make_result())
    assert _count(session_factory) == 0
