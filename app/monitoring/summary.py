"""Live version of the paper's Table 1: passages recorded, passing screening, identified.

The input is a long table of counts so that the database can do the grouping (one
``GROUP BY`` over 100 000 passages is far cheaper than shipping them) and this module only
shapes it; a per-passage table with ``n = 1`` on every row works the same.
"""

from __future__ import annotations

import pandas as pd

PASSENGER_TYPES = ("X2", "X31")  # identified together in the paper (Table 1, last row)

SUMMARY_COLUMNS = [
    "crossing",
    "recorded",
    "processed",
    "accepted",
    "rejected_clipped",
    "rejected_weak",
    "rejected_other",
    "identified",
    "identified_x2_x31",
    "accepted_share",
]


def reject_kind(reason: str | None) -> str:
    """Classify a screening reason: "clipped", "weak" or "other" (see app.processing.screening)."""
    r = (reason or "").lower()
    if r.startswith("clipped"):
        return "clipped"
    if r.startswith("too weak") or r.startswith("weak"):
        return "weak"
    return "other"


def table1_summary(counts: pd.DataFrame, crossings: list[str] | None = None) -> pd.DataFrame:
    """Per-crossing Table-1 summary.

    Parameters
    ----------
    counts : DataFrame
        Columns ``crossing``, ``status`` ("ok" = passed screening and analysed, "rejected" =
        screened out, anything else = not processed yet), ``reject_reason`` (str or None),
        ``train_type`` (str or None) and ``n`` (number of passages with that combination).
    crossings : list of str, optional
        Crossings to report (in this order) even when they have no passages.

    Returns
    -------
    DataFrame with :data:`SUMMARY_COLUMNS` plus one ``type_<T>`` column per identified train
    type, one row per crossing. ``accepted_share`` is accepted / processed (NaN if none).
    """
    df = counts.copy()
    if df.empty:
        df = pd.DataFrame(columns=["crossing", "status", "reject_reason", "train_type", "n"])
    df["n"] = df["n"].astype(int)
    ok = df["status"] == "ok"
    rej = df["status"] == "rejected"
    kind = df["reject_reason"].map(reject_kind)
    typed = ok & df["train_type"].notna()
    names = list(crossings) if crossings is not None else []
    names += [c for c in pd.unique(df["crossing"]) if c not in names]

    def per(mask: pd.Series) -> pd.Series:
        return df[mask].groupby("crossing")["n"].sum().reindex(names, fill_value=0)

    out = pd.DataFrame(index=pd.Index(names, name="crossing"))
    out["recorded"] = per(pd.Series(True, index=df.index))
    out["processed"] = per(ok | rej)
    out["accepted"] = per(ok)
    out["rejected_clipped"] = per(rej & (kind == "clipped"))
    out["rejected_weak"] = per(rej & (kind == "weak"))
    out["rejected_other"] = per(rej & (kind == "other"))
    out["identified"] = per(typed)
    out["identified_x2_x31"] = per(typed & df["train_type"].isin(PASSENGER_TYPES))
    out["accepted_share"] = out["accepted"] / out["processed"].where(out["processed"] > 0)
    for t in sorted(df.loc[typed, "train_type"].unique()):
        out[f"type_{t}"] = per(typed & (df["train_type"] == t))
    return out.reset_index()
