"""The alert hook's cost is bounded by the network, and the bounded silence check is exact."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import event, select

from app.db import monitoring as q
from app.db.alerts_hook import network_clock, on_result_stored
from app.db.models import Crossing
from tests.web.helpers import T0, add_results


def _statements(engine, fn) -> int:
    n = [0]

    def count(*_a: object) -> None:
        n[0] += 1

    event.listen(engine, "before_cursor_execute", count)
    try:
        fn()
    finally:
        event.remove(engine, "before_cursor_execute", count)
    return n[0]


def test_silence_check_skips_fresh_crossings_and_still_finds_silent_ones(
    engine, session_factory
) -> None:
    def evaluate(pid: int) -> None:
        with session_factory() as s, s.begin():
            on_result_stored(s, pid)

    # The first evaluation of a crossing alone in the network.
    solo = _statements(engine, lambda: evaluate(add_results(session_factory, "SOLO", 3)[-1]))
    # 12 crossings evaluated once at T0 + 9 h (fresh: silent "ok", last seen then).
    codes = [f"X-{k:02d}" for k in range(12)]
    last_ids = {}
    for code in codes:
        last_ids[code] = add_results(session_factory, code, 10, start=T0)[-1]
        with session_factory() as s, s.begin():
            on_result_stored(s, last_ids[code])
    # A busy crossing goes on 10 h later: every other crossing is still fresh (< 24 h).
    busy = add_results(session_factory, "BUSY", 3, start=T0 + dt.timedelta(hours=19))
    few = _statements(engine, lambda: evaluate(busy[-1]))
    # The same work as alone: no query per fresh crossing (was two each).
    assert few <= solo + 1
    # 40 h later the others have been quiet for 47 h: each is checked and found silent.
    late = add_results(session_factory, "LATE", 1, start=T0 + dt.timedelta(hours=56))
    many = _statements(engine, lambda: evaluate(late[-1]))
    assert many >= few + 2 * len(codes)  # at least one read and one write per silent crossing
    with session_factory() as s:
        states = {(r.crossing_id, r.kind): r.level for r in q.rule_states(s)}
        ids = dict(s.execute(select(Crossing.code, Crossing.id)).all())
    assert all(states[(ids[c], "silent")] == "warning" for c in [*codes, "BUSY", "SOLO"])
    assert states[(ids["LATE"], "silent")] == "ok"
    # Once silent they are re-checked every time (a silent level is never skipped).
    again = add_results(session_factory, "AGAIN", 1, start=T0 + dt.timedelta(hours=57))
    assert _statements(engine, lambda: evaluate(again[-1])) >= few + len(codes)


def test_network_clock_is_the_newest_passage_by_index_seeks(engine, session_factory) -> None:
    add_results(session_factory, "A-1", 5, start=T0)
    add_results(session_factory, "B-1", 3, start=T0 + dt.timedelta(days=2))
    add_results(session_factory, "C-1", 4, start=T0 + dt.timedelta(days=1))
    newest = T0 + dt.timedelta(days=2, hours=2)
    seen: list[tuple[str, object]] = []

    def record(_conn, _cur, statement, parameters, *_a) -> None:
        seen.append((statement, parameters))

    with session_factory() as s, s.begin():
        s.add(Crossing(code="EMPTY", design="EV-60E"))  # a crossing without passages
        s.flush()
        assert q.network_max_recorded_at(s) == newest
        event.listen(engine, "before_cursor_execute", record)
        try:
            assert network_clock(s) == newest
        finally:
            event.remove(engine, "before_cursor_execute", record)
        if engine.dialect.name == "sqlite":  # one seek per crossing, not a scan of passages
            ((sql, params),) = seen
            plan = " ".join(
                str(r[-1])
                for r in s.connection().exec_driver_sql(f"EXPLAIN QUERY PLAN {sql}", params)
            )
            assert "SEARCH passages USING COVERING INDEX" in plan and "crossing_id=?" in plan, plan


def test_projection_from_cached_days_equals_the_full_window(
    engine, session_factory, monkeypatch
) -> None:
    from app.db import alerts_hook as hook
    from app.db.results import store_result  # noqa: F401  (the worker's write path)
    from app.monitoring.forecast import project_limit

    # A crossing in warning, 4 passages a day for 70 days, rising towards the 3 mm limit.
    add_results(
        session_factory,
        "W-1",
        280,
        disp_fn=lambda i: 2.3 + 0.002 * i + 0.05 * ((i * 7) % 5 - 2),
        every=dt.timedelta(hours=6),
    )
    cfg = hook.DEFAULT_CONFIG
    real = q.trend_rows

    def full(s, cid, now):  # the former computation: every passage of the window
        rows = real(
            s, cid, now - dt.timedelta(days=cfg.trend_window_days), now + dt.timedelta(seconds=1),
            indicators=("max_disp_mm",),
        )  # fmt: skip
        return project_limit(
            rows["recorded_at"], rows["max_disp_mm"].to_numpy(float), cfg.limit_mm,
            now=__import__("pandas").Timestamp(now), window_days=cfg.trend_window_days,
        )  # fmt: skip

    hook._DAY_CACHE.clear()
    rows_read: list[int] = []

    def counting(*a, **kw):
        out = real(*a, **kw)
        rows_read.append(len(out))
        return out

    monkeypatch.setattr(hook.q, "trend_rows", counting)
    with session_factory() as s:
        cid = s.scalar(select(Crossing.id).where(Crossing.code == "W-1"))
    for k, now in enumerate(T0 + dt.timedelta(days=65, hours=h) for h in (0, 5, 6, 30, 31)):
        if k == 3:  # reprocess an old day: its stored value changes, the cache must notice
            from app.db.models import PassageResult

            with session_factory() as s, s.begin():
                r = s.scalar(select(PassageResult).where(PassageResult.passage_id == 100))
                r.max_disp_mm = 2.95
        rows_read.clear()
        with session_factory() as s:
            got = hook.displacement_projection(s, cid, cfg, now)
            want = full(s, cid, now)
        assert got == want, (k, got, want)
        if k == 0:  # cold: the whole window (60 days, 4 a day)
            assert sum(rows_read) >= 230, rows_read
        else:  # warm: the partial first day, the newest days, a reprocessed day; no more
            assert len(rows_read) <= 3 and sum(rows_read) <= 16, rows_read
