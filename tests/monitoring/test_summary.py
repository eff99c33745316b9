"""Table-1 summary from counts."""

import pandas as pd

from app.monitoring.summary import reject_kind, table1_summary


def test_summary_by_hand():
    rows = [
        ("21A", "ok", None, "X2", 5),
        ("21A", "ok", None, "X31", 2),
        ("21A", "ok", None, "freight", 3),
        ("21A", "ok", None, None, 1),
        ("21A", "rejected", "clipped: |a| reached 50 g", None, 4),
        ("21A", "rejected", "too weak: max |a| 0.4 g", None, 1),
        ("21A", "pending", None, None, 2),
        ("32B", "rejected", "other", None, 1),
    ]
    df = pd.DataFrame(rows, columns=["crossing", "status", "reject_reason", "train_type", "n"])
    s = table1_summary(df, crossings=["21A", "22B", "32B"]).set_index("crossing")
    assert s.loc["21A", "recorded"] == 18
    assert s.loc["21A", "processed"] == 16
    assert s.loc["21A", "accepted"] == 11
    assert s.loc["21A", "rejected_clipped"] == 4
    assert s.loc["21A", "rejected_weak"] == 1
    assert s.loc["21A", "identified"] == 10
    assert s.loc["21A", "identified_x2_x31"] == 7
    assert s.loc["21A", "type_freight"] == 3
    assert s.loc["21A", "accepted_share"] == 11 / 16
    assert s.loc["22B", "recorded"] == 0 and pd.isna(s.loc["22B", "accepted_share"])
    assert s.loc["32B", "rejected_other"] == 1
    assert list(s.index) == ["21A", "22B", "32B"]


def test_reject_kind():
    assert reject_kind("clipped: x") == "clipped"
    assert reject_kind("too weak: y") == "weak"
    assert reject_kind(None) == "other"
