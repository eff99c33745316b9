"""Alert rules and the alert lifecycle, as pure functions (METHOD.md "Long-term view").

Rules (each gives a level ``ok`` < ``warning`` < ``alarm`` for one crossing):

- ``displacement``: the median of the last 25 valid ``max_disp_mm`` (a robust statistic, never
  one noisy passage) against the crossing's limit (default 3 mm): warning from 80 % of it.
- ``band_rms``: the median of the last 25 valid ``band_rms_mm`` (0.1-1.0 m wavelengths, the
  crossing-geometry indicator, paper section 6.2) against the crossing's *own* baseline (the
  median of its first 200 valid passages within its first 30 days): warning above 1.5x,
  alarm above 2x. The worn crossing of
  the paper's simulation gives +78 %, so 1.5x sits between a good and a worn crossing.
- ``silent``: no passage for ``silent_after_h`` hours (warning: a sensor or telecom problem,
  not a track condition).

Hysteresis: a level is entered when the statistic reaches its threshold and left only when it
falls below ``threshold * (1 - hysteresis_fraction)``, so a statistic hovering at a threshold
does not open and close alerts passage after passage.

Lifecycle: an alert is opened on an upward level transition (edge-triggered), changes level with
the rule while active, and is resolved automatically when the rule returns to ``ok``. A person
can acknowledge (who, when, comment) and resolve it. Because opening is edge-triggered, a human
"resolve" while the condition persists is respected until the level rises again or clears first.
Every change is an event; nothing is deleted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd

Level = Literal["ok", "warning", "alarm"]
AlertKind = Literal["displacement", "band_rms", "silent"]
AlertState = Literal["open", "acknowledged", "resolved"]
KINDS: tuple[str, ...] = ("displacement", "band_rms", "silent")
LEVEL_RANK = {"ok": 0, "warning": 1, "alarm": 2}
ACTIVE_STATES = ("open", "acknowledged")


@dataclass(frozen=True)
class AlertConfig:
    """Thresholds of the rules. ``limit_mm`` and the others may be overridden per crossing."""

    limit_mm: float = 3.0
    warning_fraction: float = 0.8
    window_passages: int = 25
    min_passages: int = 10  # fewer valid passages than this: keep the previous level
    hysteresis_fraction: float = 0.05
    band_rms_factor: float = 1.5
    band_rms_alarm_factor: float = 2.0
    band_baseline_passages: int = 200
    band_baseline_days: float = 30.0
    silent_after_h: float = 24.0
    trend_window_days: float = 60.0

    @property
    def warning_mm(self) -> float:
        return self.limit_mm * self.warning_fraction


@dataclass(frozen=True)
class RuleResult:
    """Outcome of one rule for one crossing at one evaluation."""

    kind: str
    level: Level
    value: float | None
    threshold: float | None  # the threshold of the level reached (or the warning one if ok)
    message: str
    details: dict[str, Any] = field(default_factory=dict)


def robust_statistic(values: Sequence[float] | np.ndarray, window: int = 25) -> tuple[float, int]:
    """Median of the last ``window`` finite values (oldest first); (NaN, 0) when none."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)][-window:]
    if v.size == 0:
        return float("nan"), 0
    return float(np.median(v)), int(v.size)


def level_with_hysteresis(
    value: float | None,
    previous: Level,
    warning_threshold: float,
    alarm_threshold: float,
    hysteresis_fraction: float = 0.05,
) -> Level:
    """Level for ``value`` given the previous level (see module docstring for the rule).

    A missing value (None or NaN) keeps the previous level: no evidence, no change.
    """
    if value is None or not np.isfinite(value):
        return previous
    keep = 1.0 - hysteresis_fraction
    if value >= alarm_threshold or (previous == "alarm" and value >= alarm_threshold * keep):
        return "alarm"
    if value >= warning_threshold or (
        previous in ("warning", "alarm") and value >= warning_threshold * keep
    ):
        return "warning"
    return "ok"


def displacement_rule(
    max_disp_mm: Sequence[float] | np.ndarray,
    previous: Level,
    config: AlertConfig,
    projection: Any = None,
) -> RuleResult:
    """Robust maximum displacement against the limit.

    Parameters
    ----------
    max_disp_mm : per-passage maximum displacement, mm, oldest first (non-finite ignored)
    previous : level of this rule at the previous evaluation
    projection : optional :class:`app.monitoring.forecast.LimitProjection` for the message
    """
    stat, n = robust_statistic(max_disp_mm, config.window_passages)
    value = stat if n >= config.min_passages else None
    level = level_with_hysteresis(
        value, previous, config.warning_mm, config.limit_mm, config.hysteresis_fraction
    )
    threshold = config.limit_mm if level == "alarm" else config.warning_mm
    details: dict[str, Any] = {"n": n, "limit_mm": config.limit_mm, "warning_mm": config.warning_mm}
    if value is None:
        msg = f"only {n} valid passages (need {config.min_passages})"
    else:
        msg = (
            f"median max displacement of last {n} passages {stat:.2f} mm "
            f"(warning {config.warning_mm:.2f} mm, limit {config.limit_mm:.2f} mm)"
        )
    if projection is not None:
        details["slope_mm_per_month"] = projection.slope_mm_per_month
        details["projected_date"] = _iso(projection.date)
        details["projected_earliest"] = _iso(projection.date_earliest)
        details["projected_latest"] = _iso(projection.date_latest)
        if projection.date is not None and level != "alarm":
            lo = _day(projection.date_earliest)
            hi = _day(projection.date_latest) or "open"
            if projection.date <= projection.now:
                # The daily-median trend line is already above the limit while the median of
                # the last passages is not: say so, a "projected" date in the past misleads.
                msg += (
                    f"; the trend of the daily medians passed the limit on "
                    f"{_day(projection.date)} (90 % range {lo} to {hi})"
                )
            else:
                msg += f"; limit projected {_day(projection.date)} (90 % range {lo} to {hi})"
    return RuleResult("displacement", level, value, threshold, msg, details)


def band_baseline(band_rms_mm: Sequence[float] | np.ndarray, n: int, min_count: int = 10) -> float:
    """Median of the first ``n`` finite band-RMS values (oldest first), mm; NaN if too few."""
    v = np.asarray(band_rms_mm, dtype=float)
    v = v[np.isfinite(v)][:n]
    return float(np.median(v)) if v.size >= min_count else float("nan")


def band_rms_rule(
    band_rms_mm: Sequence[float] | np.ndarray,
    baseline_mm: float | None,
    previous: Level,
    config: AlertConfig,
) -> RuleResult:
    """Robust band RMS (last passages) against the crossing's own baseline times a factor."""
    stat, n = robust_statistic(band_rms_mm, config.window_passages)
    have_base = baseline_mm is not None and np.isfinite(baseline_mm) and baseline_mm > 0
    if not have_base or n < config.min_passages:
        return RuleResult(
            "band_rms", previous, None, None, "no baseline yet", {"n": n, "baseline_mm": None}
        )
    ratio = stat / baseline_mm
    level = level_with_hysteresis(
        ratio,
        previous,
        config.band_rms_factor,
        config.band_rms_alarm_factor,
        config.hysteresis_fraction,
    )
    threshold = config.band_rms_alarm_factor if level == "alarm" else config.band_rms_factor
    msg = (
        f"band RMS {stat:.3f} mm = {ratio:.2f}x baseline {baseline_mm:.3f} mm "
        f"(warning {config.band_rms_factor:.2f}x, alarm {config.band_rms_alarm_factor:.2f}x)"
    )
    return RuleResult(
        "band_rms",
        level,
        float(ratio),
        threshold,
        msg,
        {"n": n, "baseline_mm": baseline_mm, "band_rms_mm": stat},
    )


SILENT_TRAFFIC_FACTOR = 9.2  # ln(1e4): a Poisson gap this many mean gaps long has p < 1e-4


def silent_threshold_h(
    recent_times: Sequence[pd.Timestamp] | pd.Series,
    base_h: float,
    factor: float = SILENT_TRAFFIC_FACTOR,
) -> float:
    """Hours of quiet after which a sensor counts as silent, adapted to its own traffic.

    ``max(base_h, factor x mean gap)`` with the mean gap between the given recent passages:
    at 110 trains a day (13 min apart) the base (24 h) rules; on a line with two trains a day a
    24 h gap is ordinary (p = e^-2 per day) and would raise false alerts, so the threshold grows
    to ~110 h. Fewer than 3 passages: ``base_h``.
    """
    t = pd.to_datetime(pd.Series(list(recent_times)), utc=True).sort_values()
    if t.size < 3:
        return float(base_h)
    mean_gap_h = (t.iloc[-1] - t.iloc[0]).total_seconds() / 3600.0 / (t.size - 1)
    return float(max(base_h, factor * mean_gap_h))


def silent_rule(
    last_seen: pd.Timestamp | None, now: pd.Timestamp, previous: Level, config: AlertConfig
) -> RuleResult:
    """Warning when no passage arrived for ``config.silent_after_h`` hours (no hysteresis
    needed: one passage proves the sensor alive). See :func:`silent_threshold_h`."""
    if last_seen is None:
        return RuleResult("silent", previous, None, config.silent_after_h, "no passage yet", {})
    age_h = (pd.Timestamp(now) - pd.Timestamp(last_seen)).total_seconds() / 3600.0
    level: Level = "warning" if age_h >= config.silent_after_h else "ok"
    msg = f"last passage {age_h:.1f} h ago (silent after {config.silent_after_h:g} h)"
    return RuleResult(
        "silent", level, float(age_h), config.silent_after_h, msg, {"last_seen": _iso(last_seen)}
    )


# ---------------------------------------------------------------------------- lifecycle


class LifecycleError(ValueError):
    """An action not allowed in the alert's current state (e.g. acknowledging a resolved one)."""


_TRANSITIONS = {
    ("open", "acknowledge"): "acknowledged",
    ("open", "resolve"): "resolved",
    ("acknowledged", "resolve"): "resolved",
}


def transition(state: AlertState, action: str) -> AlertState:
    """Next lifecycle state; raises :class:`LifecycleError` for a disallowed action."""
    try:
        return _TRANSITIONS[(state, action)]  # type: ignore[return-value]
    except KeyError:
        raise LifecycleError(f"cannot {action} an alert that is {state}") from None


@dataclass(frozen=True)
class ActiveAlert:
    """What the reconciler needs to know about an alert that is open or acknowledged."""

    id: int
    kind: str
    level: Level


@dataclass(frozen=True)
class Action:
    """What to do to the stored alerts after an evaluation.

    ``op``: "open" (new alert), "relevel" (active alert changes level), "update" (same level,
    refresh value/message), "auto_resolve" (rule back to ok).
    """

    op: Literal["open", "relevel", "update", "auto_resolve"]
    result: RuleResult
    alert_id: int | None = None


def reconcile(
    results: Sequence[RuleResult],
    previous_levels: dict[str, Level],
    active: Sequence[ActiveAlert],
) -> list[Action]:
    """Turn rule results into alert actions (edge-triggered opening, see module docstring)."""
    by_kind = {a.kind: a for a in active}
    actions: list[Action] = []
    for r in results:
        prev = previous_levels.get(r.kind, "ok")
        a = by_kind.get(r.kind)
        if a is None:
            if r.level != "ok" and LEVEL_RANK[r.level] > LEVEL_RANK[prev]:
                actions.append(Action("open", r))
        elif r.level == "ok":
            actions.append(Action("auto_resolve", r, a.id))
        elif r.level != a.level:
            actions.append(Action("relevel", r, a.id))
        else:
            actions.append(Action("update", r, a.id))
    return actions


def crossing_status(levels: dict[str, Level]) -> str:
    """Overview status: "alarm" > "silent" > "warning" > "ok".

    A silent sensor on a crossing in alarm stays "alarm": the last known condition is the
    more urgent information.
    """
    track = max((LEVEL_RANK[levels.get(k, "ok")] for k in ("displacement", "band_rms")), default=0)
    if track == 2:
        return "alarm"
    if levels.get("silent", "ok") != "ok":
        return "silent"
    return "warning" if track == 1 else "ok"


def _iso(t: Any) -> str | None:
    return None if t is None else pd.Timestamp(t).isoformat()


def _day(t: Any) -> str | None:
    return None if t is None else pd.Timestamp(t).strftime("%Y-%m-%d")
