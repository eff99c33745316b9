"""The demo's traffic plan and scenarios (pure; the full demo is run by hand, see docs)."""

import datetime as dt

import numpy as np

from app.cli import build_parser
from app.commands import demo

END = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)


def test_plan_size_order_mix_and_night():
    p = demo.plan(110, 2.0, end=END, seed=1)
    assert abs(len(p) - 8 * 110 * 2) < 4 * np.sqrt(8 * 110 * 2)  # Poisson
    t = [x.recorded_at for x in p]
    assert t == sorted(t) and t[-1] < END and t[0] >= END - dt.timedelta(days=110)
    assert {x.crossing for x in p} == {c["code"] for c in demo.CROSSINGS}
    share = {k: sum(x.train == k for x in p) / len(p) for k in demo.TRAFFIC}
    for k, v in demo.TRAFFIC.items():
        assert abs(share[k] - v) < 0.05
    hours = np.array([x.recorded_at.hour for x in p])
    assert (hours < 5).mean() < 0.10 < ((hours >= 6) & (hours < 9)).mean()
    assert all(20.0 <= x.speed_mps <= 60.0 for x in p)
    silent = [x for x in p if x.crossing == "HOR-21B"]
    assert max(x.recorded_at for x in silent) < END - dt.timedelta(hours=150)


def test_scenarios_degrade_only_their_crossing():
    by = {c["code"]: c for c in demo.CROSSINGS}
    t0 = demo.track_for(by["HOR-22A"], 0.0, 110)
    t1 = demo.track_for(by["HOR-22A"], 110.0, 110)
    assert t1.ballast_stiffness_mn_m2 < t0.ballast_stiffness_mn_m2 and t1.voided_sleepers == 3
    g0 = demo.track_for(by["STE-21A"], 10.0, 110)
    g1 = demo.track_for(by["STE-21A"], 110.0, 110)
    assert g0.geometry_factor == 1.0 and g1.geometry_factor > 2.0
    n = demo.track_for(by["HOR-21A"], 110.0, 110)
    assert n.ballast_stiffness_mn_m2 == 30.0 and n.geometry_factor == 1.0
    assert sum(c["pad"] == "soft" for c in demo.CROSSINGS) == 4
    assert sum(c.get("radius_m") == 760.0 for c in demo.CROSSINGS) == 2


def test_cli_knows_the_demo():
    args = build_parser().parse_args(["demo", "--days", "3", "--no-serve"])
    assert args.days == 3 and args.no_serve and args.per_day == 2.0
