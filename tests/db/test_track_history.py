"""earlier_betas / the worker's beta_prior: which earlier results count (SQLite and PostgreSQL)."""

from __future__ import annotations

import datetime as dt
from types import SimpleNamespace

import pytest
from sqlalchemy import select

from app.db.models import Crossing, Passage
from app.db.models import PassageResult as ResultRow
from app.db.track_history import earlier_betas
from app.processing.basin import pool_beta
from worker.jobs import beta_prior

T0 = dt.datetime(2024, 6, 1, 12, tzinfo=dt.UTC)


def _crossing(s, code: str) -> int:
    c = s.scalar(select(Crossing).where(Crossing.code == code))
    if c is None:
        c = Crossing(code=code, design="EV-60E")
        s.add(c)
        s.flush()
    return c.id


def _add(
    factory, code: str, at: dt.datetime, params: dict, *, status: str = "ok", current: bool = True
) -> int:
    """A passage with one stored result carrying ``params`` (no analysis: only params count)."""
    with factory() as s, s.begin():
        cid = _crossing(s, code)
        n = s.scalar(select(Passage.id).order_by(Passage.id.desc()).limit(1)) or 0
        p = Passage(
            crossing_id=cid, recorded_at=at, sha256=f"{n + 1:064x}", size_bytes=1,
            format="npz", storage_key=f"k{n + 1}", status="done",
        )  # fmt: skip
        s.add(p)
        s.flush()
        s.add(
            ResultRow(
                passage_id=p.id,
                algorithm_version="v-test",
                is_current=current,
                status=status,
                fs_hz=20000.0,
                duration_s=3.0,
                peak_acc_g=5.0,
                params=params,
            )
        )
        return p.id


def _beta(own: float, std: float = 0.02) -> dict:
    return {"basin_beta_per_m": own + 0.01, "basin_beta_own_per_m": own,
            "basin_beta_std_per_m": std}  # fmt: skip


def _cid(s, code: str) -> int:
    return s.scalar(select(Crossing.id).where(Crossing.code == code))


def test_only_earlier_ok_current_results_of_the_crossing_in_the_window(session_factory) -> None:
    f = session_factory
    for i in range(3):  # within the window, newest last
        _add(f, "A", T0 - dt.timedelta(days=3 - i), _beta(0.9 + 0.01 * i))
    _add(f, "A", T0 - dt.timedelta(days=15), _beta(1.5))  # outside the 14-day window
    _add(f, "A", T0, _beta(1.4))  # not strictly before
    _add(f, "A", T0 + dt.timedelta(hours=1), _beta(1.3))  # later
    _add(f, "A", T0 - dt.timedelta(days=1), _beta(1.2), status="rejected")
    _add(f, "A", T0 - dt.timedelta(days=1), _beta(1.1), current=False)
    _add(f, "A", T0 - dt.timedelta(hours=5), {"method": "paper"})  # no basin fit: skipped
    _add(f, "A", T0 - dt.timedelta(hours=4), {**_beta(0.8), "basin_beta_std_per_m": None})
    # Stored before basin_beta_own_per_m existed: basin_beta_per_m is the own beta.
    _add(f, "A", T0 - dt.timedelta(hours=2), {"basin_beta_per_m": 0.95,
                                              "basin_beta_std_per_m": 0.03})  # fmt: skip
    _add(f, "B", T0 - dt.timedelta(hours=1), _beta(0.5))  # another crossing
    with f() as s:
        got = earlier_betas(s, _cid(s, "A"), T0)
        assert got == [(0.95, 0.03), (0.92, 0.02), (0.91, 0.02), (0.9, 0.02)]  # newest first
        assert earlier_betas(s, _cid(s, "A"), T0, window_days=2.5) == got[:3]
        # The limit counts result rows (newest first), the skipped ones included.
        assert earlier_betas(s, _cid(s, "A"), T0, limit=2) == got[:1]
        assert earlier_betas(s, _cid(s, "A"), T0, limit=4) == got[:2]
        assert earlier_betas(s, _cid(s, "B"), T0) == [(0.5, 0.02)]


def test_beta_prior_needs_min_passages_and_pools_the_own_betas(session_factory) -> None:
    f = session_factory
    own = [0.88, 0.93, 0.9, 0.97, 0.91, 0.95]
    std = [0.02, 0.03, 0.025, 0.04, 0.02, 0.03]
    for i, (b, sd) in enumerate(zip(own[:5], std[:5], strict=True)):
        _add(f, "A", T0 - dt.timedelta(hours=10 - i), _beta(b, sd))
    settings = SimpleNamespace(beta_prior_min_passages=6, beta_prior_window_days=14.0)
    with f() as s:
        assert beta_prior(s, _cid(s, "A"), T0, settings) is None  # 5 < 6
    _add(f, "A", T0 - dt.timedelta(hours=1), _beta(own[5], std[5]))
    with f() as s:
        prior = beta_prior(s, _cid(s, "A"), T0, settings)
        expected = pool_beta(own[::-1], std[::-1])
        assert prior == pytest.approx(expected, rel=1e-12)
        assert 0.88 < prior[0] < 0.97 and prior[1] > 0
        off = SimpleNamespace(beta_prior_min_passages=0, beta_prior_window_days=14.0)
        assert beta_prior(s, _cid(s, "A"), T0, off) is None


def test_beta_prior_keeps_the_newest_six_when_the_betas_scatter(session_factory) -> None:
    # A voided-like history: 12 own betas that scatter far beyond their 1 % noise, the
    # older six low, the newest six high. The worker's prior pools the newest six only
    # (earlier_betas gives them newest first); a consistent history keeps all twelve.
    f = session_factory
    old = [0.80, 0.84, 0.78, 0.82, 0.81, 0.79]
    new = [0.95, 0.99, 0.97, 1.01, 0.96, 0.98]
    for i, b in enumerate(old + new):  # oldest first
        _add(f, "V", T0 - dt.timedelta(hours=20 - i), _beta(b, 0.01))
        _add(f, "C", T0 - dt.timedelta(hours=20 - i), _beta(0.9 + 0.002 * (i % 3), 0.01))
    settings = SimpleNamespace(beta_prior_min_passages=6, beta_prior_window_days=14.0)
    with f() as s:
        prior = beta_prior(s, _cid(s, "V"), T0, settings)
        assert prior == pytest.approx(pool_beta(new[::-1], [0.01] * 6), rel=1e-12)
        assert 0.95 < prior[0] < 1.01  # the newest state of the track, not the 12-mean
        consistent = beta_prior(s, _cid(s, "C"), T0, settings)
        assert len(earlier_betas(s, _cid(s, "C"), T0)) == 12
        everything = pool_beta([b for b, _ in earlier_betas(s, _cid(s, "C"), T0)], [0.01] * 12)
        assert consistent == pytest.approx(everything, rel=1e-12)
        assert consistent[1] < pool_beta([0.9] * 6, [0.01] * 6)[1]  # 12 fits: tighter than 6
