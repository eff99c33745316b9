"""Plotly figure builders of the dashboard (trends, signature band, spectrum, sparkline).

Every builder takes plain frames/arrays (from :mod:`app.db.monitoring` and
:mod:`app.monitoring`) and returns a ``plotly.graph_objects.Figure``; the data endpoints send
``fig.to_json()`` and ``static/js/dashboard.js`` draws it with the locally served plotly.js.
Every axis has a title with its unit. Displacement is positive down, as everywhere.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go
import plotly.io as pio

from app.monitoring import spectra
from app.monitoring.bands import SignatureBand
from app.monitoring.forecast import LimitProjection

POINT = "rgba(76, 114, 176, 0.35)"
MA = "#1f3b73"
DAILY = "#dd8452"
LIMIT = "#c0392b"
WARN = "#e6a23c"
BAND = "rgba(76, 114, 176, 0.22)"
EXAMPLES = ("#2a9d8f", "#e76f51", "#6a4c93")
FONT = "system-ui, -apple-system, Segoe UI, Roboto, Helvetica, Arial, sans-serif"


# The plotly_white template as a plain dict, built once: assigning a template to a figure
# deep-copies it (~0.2 s per figure under load, the largest cost of the trend endpoint).
TEMPLATE: dict = pio.templates["plotly_white"].to_plotly_json()


def to_json(fig: go.Figure) -> str:
    """Figure JSON for the browser, with the dashboard's template attached."""
    d = fig.to_plotly_json()
    d["layout"]["template"] = TEMPLATE
    return pio.to_json(d, validate=False)


def _layout(fig: go.Figure, title: str, *, height: int = 440, legend: bool = True) -> go.Figure:
    # The legend goes under the x-axis title: above the plot it collides with the title as
    # soon as it wraps (half-width panels at 1366 px, tablets).
    fig.update_layout(
        title={"text": title, "x": 0.01, "xanchor": "left", "font": {"size": 15}},
        height=height,
        margin={"l": 70, "r": 20, "t": 44, "b": 120 if legend else 55},
        font={"family": FONT, "size": 12},
        showlegend=legend,
        legend={
            "orientation": "h",
            "yanchor": "top",
            "y": -0.2,
            "x": 0,
            "xanchor": "left",
            "font": {"size": 11},
        },
        hovermode="closest",
    )
    return fig


def empty_figure(title: str, message: str, *, x_title: str, y_title: str) -> go.Figure:
    """A figure with axis titles and a centred note (no data yet)."""
    fig = go.Figure()
    fig.add_annotation(
        text=message,
        showarrow=False,
        x=0.5,
        y=0.5,
        xref="paper",
        yref="paper",
        font={"size": 14, "color": "#777"},
    )
    fig.update_xaxes(title_text=x_title, showticklabels=False)
    fig.update_yaxes(title_text=y_title, showticklabels=False)
    return _layout(fig, title, legend=False)


def trend_figure(
    trend: pd.DataFrame,
    *,
    title: str,
    y_title: str,
    value_name: str,
    window: int,
    daily: pd.DataFrame | None = None,
    limit: float | None = None,
    warning: float | None = None,
    limit_name: str = "limit",
    projection: LimitProjection | None = None,
    reference: float | None = None,
    reference_name: str = "",
    x_range: tuple[pd.Timestamp, pd.Timestamp] | None = None,
) -> go.Figure:
    """One point per passage, the moving average over ``window`` passages, daily curve, lines.

    Parameters
    ----------
    trend : DataFrame from :func:`app.monitoring.trends.trend_frame` (``recorded_at``,
        ``value``, ``moving_avg``) plus optionally ``train_type`` (hover text).
    limit, warning : horizontal lines (same unit as the values)
    projection : drawn as a dashed line from now to the projected date
    reference : a horizontal reference line (e.g. the band-RMS baseline x factor)
    """
    if trend.empty:
        return empty_figure(
            title, "no valid passages in this period", x_title="date (UTC)", y_title=y_title
        )
    fig = go.Figure()
    # Dates as epoch milliseconds in float64 numpy arrays on a date axis: plotly sends them as
    # base64 typed arrays (4x smaller JSON, no per-point validation in plotly.py).
    x_ms = _ms(trend["recorded_at"])
    _add_passage_points(fig, trend, x_ms, value_name)
    _add_moving_average(fig, trend, x_ms, window)
    if daily is not None and not daily.empty:
        _add_daily_median(fig, daily)
    x0, x1 = trend["recorded_at"].min(), trend["recorded_at"].max()
    if x_range is not None:
        x0, x1 = x_range
    if projection is not None and projection.date is not None and projection.date > x1:
        x1 = _add_projection(fig, projection, x1)
    for y, name, colour, dash in (
        (limit, limit_name, LIMIT, "solid"),
        (warning, "warning", WARN, "dash"),
        (reference, reference_name, WARN, "dash"),
    ):
        if y is None or not np.isfinite(y):
            continue
        _add_level_line(fig, y, name, colour, dash, x0, x1)
    fig.update_xaxes(title_text="date (UTC)", type="date")
    fig.update_yaxes(title_text=y_title, rangemode="tozero")
    return _layout(fig, title)


def _add_passage_points(
    fig: go.Figure, trend: pd.DataFrame, x_ms: np.ndarray, value_name: str
) -> None:
    """One marker per passage at its time (epoch ms), hover text its train type if known."""
    text = (
        trend["train_type"].fillna("unidentified").to_numpy(dtype=object)
        if "train_type" in trend
        else None
    )
    fig.add_trace(
        go.Scattergl(
            x=x_ms,
            y=trend["value"].to_numpy(float),
            mode="markers",
            name=f"{value_name} (passage)",
            marker={"size": 4, "color": POINT},
            text=text,
            hovertemplate="%{x|%Y-%m-%d %H:%M} UTC<br>%{y:.3f}<br>%{text}<extra></extra>",
        )
    )


def _add_moving_average(fig: go.Figure, trend: pd.DataFrame, x_ms: np.ndarray, window: int) -> None:
    """The moving average over ``window`` passages at the passage times (epoch ms)."""
    fig.add_trace(
        go.Scattergl(
            x=x_ms,
            y=trend["moving_avg"].to_numpy(float),
            mode="lines",
            name=f"moving average ({window} passages)",
            line={"color": MA, "width": 2},
            hovertemplate="%{x|%Y-%m-%d %H:%M}<br>MA %{y:.3f}<extra></extra>",
        )
    )


def _add_daily_median(fig: go.Figure, daily: pd.DataFrame) -> None:
    """The median of each UTC day (:func:`app.monitoring.trends.daily_stats`) at its noon."""
    fig.add_trace(
        go.Scatter(
            x=_ms(daily.index + pd.Timedelta(hours=12)),
            y=daily["median"].to_numpy(float),
            mode="lines",
            name="daily median",
            line={"color": DAILY, "width": 1.5, "dash": "dot"},
            hovertemplate="%{x|%Y-%m-%d}<br>median %{y:.3f}<extra></extra>",
        )
    )


def _add_projection(fig: go.Figure, projection: LimitProjection, x1: pd.Timestamp) -> pd.Timestamp:
    """The dashed Theil–Sen line from now to the limit date (set, and after ``x1``, the end of
    the time axis), at most 180 days past ``x1``, annotated when the date is reached on it.

    Returns
    -------
    Timestamp
        The new end of the time axis (the later of ``x1`` and the line's end).
    """
    x1p = min(projection.date, x1 + pd.Timedelta(days=180))
    y1p = projection.level_now_mm + projection.slope_mm_per_day * (
        (x1p - projection.now).total_seconds() / 86400.0
    )
    fig.add_trace(
        go.Scatter(
            x=[_ms1(projection.now), _ms1(x1p)],
            y=[projection.level_now_mm, y1p],
            mode="lines",
            name="Theil–Sen projection",
            line={"color": LIMIT, "width": 1.5, "dash": "dash"},
        )
    )
    if projection.date <= x1p:
        fig.add_annotation(
            x=_ms1(projection.date),
            y=projection.limit_mm,
            text=(f"limit {projection.date:%Y-%m-%d}"),
            showarrow=True,
            arrowhead=2,
            ax=-40,
            ay=-30,
            font={"size": 11, "color": LIMIT},
        )
    return max(x1, x1p)


def _add_level_line(
    fig: go.Figure,
    y: float,
    name: str,
    colour: str,
    dash: str,
    x0: pd.Timestamp,
    x1: pd.Timestamp,
) -> None:
    """A horizontal line at ``y`` (the values' unit) from ``x0`` to ``x1``, named with it."""
    fig.add_trace(
        go.Scatter(
            x=[_ms1(x0), _ms1(x1)],
            y=[y, y],
            mode="lines",
            name=f"{name} {y:.3g}",
            line={"color": colour, "width": 1.5, "dash": dash},
            hoverinfo="skip",
        )
    )


def _ms(t: pd.Series | pd.DatetimeIndex) -> np.ndarray:
    """UTC timestamps as float64 epoch milliseconds (what a plotly date axis takes)."""
    idx = pd.DatetimeIndex(t)
    if idx.tz is not None:
        idx = idx.tz_convert("UTC").tz_localize(None)
    return idx.asi8.astype(np.float64) / 1e6


def _ms1(t: pd.Timestamp) -> float:
    return float(pd.Timestamp(t).timestamp() * 1000.0)


def band_figure(
    band: SignatureBand,
    examples: list[tuple[str, np.ndarray]],
    *,
    title: str,
    matched: int | None = None,
) -> go.Figure:
    """90 % band (5th-95th percentile) of last-bogie signatures with examples (Figs. 19-22)."""
    if band.count == 0:
        return empty_figure(
            title,
            "no signatures for these filters",
            x_title="position from bogie centre (m)",
            y_title="sleeper displacement (mm, + down)",
        )
    x = band.grid_m
    lo, hi = band.percentiles
    fig = go.Figure()
    fig.add_trace(
        go.Scatter(
            x=x, y=band.high_mm, mode="lines", line={"width": 0}, showlegend=False, hoverinfo="skip"
        )
    )
    fig.add_trace(
        go.Scatter(
            x=x,
            y=band.low_mm,
            mode="lines",
            line={"width": 0},
            fill="tonexty",
            fillcolor=BAND,
            name=f"{hi - lo:g} % band ({lo:g}th–{hi:g}th pct, n={_n(band.count, matched)})",
            hoverinfo="skip",
        )
    )
    fig.add_trace(
        go.Scatter(
            x=x,
            y=band.median_mm,
            mode="lines",
            name="median",
            line={"color": MA, "width": 1.5, "dash": "dot"},
        )
    )
    for (label, sig), colour in zip(examples, EXAMPLES, strict=False):
        fig.add_trace(
            go.Scatter(x=x, y=sig, mode="lines", name=label, line={"color": colour, "width": 1.3})
        )
    fig.update_xaxes(title_text="position from bogie centre (m)", zeroline=True)
    fig.update_yaxes(title_text="sleeper displacement (mm, + down)", autorange="reversed")
    return _layout(fig, title)


def _n(count: int, matched: int | None) -> str:
    if matched is None or matched <= count:
        return f"{count}"
    return f"{count} of {matched}, evenly thinned"


def spectrum_figure(
    examples: list[tuple[str, np.ndarray]], dx_m: float, *, title: str
) -> go.Figure:
    """Single-sided spatial amplitude spectrum of example signatures (Fig. 23)."""
    if not examples:
        return empty_figure(
            title, "no signatures", x_title="wavenumber (1/m)", y_title="amplitude (mm)"
        )
    fig = go.Figure()
    for (label, sig), colour in zip(examples, EXAMPLES, strict=False):
        s = spectra.spatial_spectrum(sig, dx_m)
        fig.add_trace(
            go.Scatter(
                x=s.wavenumber_per_m[1:],
                y=s.amplitude_mm[1:],
                mode="lines",
                name=label,
                line={"color": colour, "width": 1.3},
                hovertemplate=(
                    "k %{x:.2f} 1/m (λ %{customdata:.2f} m)<br>%{y:.4f} mm<extra></extra>"
                ),
                customdata=1.0 / s.wavenumber_per_m[1:],
            )
        )
    # Five decades under the largest amplitude: numerical zeros would stretch a log axis.
    top = max(
        float(np.nanmax(spectra.spatial_spectrum(s, dx_m).amplitude_mm[1:])) for _, s in examples
    )
    lo = top * 1e-5 if top > 0 else 1e-6
    # Wavelength markers as traces (shapes on log axes would need log10 coordinates).
    for k, txt, dash in ((1.0, "1 m", "dot"), (2.0, "0.5 m", "dash")):
        fig.add_trace(
            go.Scatter(
                x=[k, k],
                y=[lo, top * 2],
                mode="lines",
                name=f"λ = {txt}",
                line={"color": "#999", "dash": dash, "width": 1},
                hoverinfo="skip",
            )
        )
    k_max = 1.0 / (2 * dx_m)
    fig.update_xaxes(
        title_text="wavenumber (1/m)",
        type="log",
        range=[-1.0, np.log10(k_max)],  # 0.1 1/m (10 m) to the grid's Nyquist
    )
    fig.update_yaxes(
        title_text="amplitude (mm)",
        type="log",
        exponentformat="power",  # 10⁻⁴ rather than "100µ", which reads as a unit
        range=[np.log10(lo), np.log10(top) + 0.3] if top > 0 else None,
    )
    return _layout(fig, title)


def band_passed_figure(label: str, sig: np.ndarray, grid_m: np.ndarray, *, title: str) -> go.Figure:
    """One signature: raw, 0.1-1.0 m band-passed and > 1 m long-wave parts (Fig. 24)."""
    dx = float(grid_m[1] - grid_m[0])
    band = spectra.band_pass_signature(sig, dx)
    long = spectra.long_wave_signature(sig, dx)
    rms = float(np.sqrt(np.mean(band**2)))
    fig = go.Figure()
    fig.add_trace(
        go.Scatter(
            x=grid_m,
            y=sig,
            mode="lines",
            name=f"raw ({label})",
            line={"color": "#222", "width": 1.5},
        )
    )
    fig.add_trace(
        go.Scatter(
            x=grid_m,
            y=long,
            mode="lines",
            name="> 1 m wavelengths",
            line={"color": MA, "width": 1.3, "dash": "dot"},
        )
    )
    fig.add_trace(
        go.Scatter(
            x=grid_m,
            y=band,
            mode="lines",
            name=f"0.1–1.0 m band (RMS {rms:.3f} mm)",
            line={"color": LIMIT, "width": 1.3, "dash": "dash"},
        )
    )
    fig.update_xaxes(title_text="position from bogie centre (m)")
    fig.update_yaxes(title_text="sleeper displacement (mm, + down)", autorange="reversed")
    return _layout(fig, title)


def sparkline_svg(
    values: np.ndarray, *, width: int = 100, height: int = 28, limit: float | None = None
) -> str:
    """A tiny inline SVG polyline of ``values`` (daily medians), scaled to [0, max(limit, v)]."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return (
            f'<svg class="spark" width="{width}" height="{height}" role="img" '
            f'aria-label="no data"></svg>'
        )
    top = max(float(v.max()), limit or 0.0) * 1.05 or 1.0
    xs = np.linspace(1, width - 1, v.size)
    ys = height - 1 - (v / top) * (height - 2)
    pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
    lim = ""
    if limit:
        yl = height - 1 - (limit / top) * (height - 2)
        lim = f'<line x1="0" x2="{width}" y1="{yl:.1f}" y2="{yl:.1f}" class="spark-limit"/>'
    return (
        f'<svg class="spark" width="{width}" height="{height}" viewBox="0 0 {width} {height}"'
        f' role="img" aria-label="daily median max displacement, last {v.size} days">'
        f'{lim}<polyline points="{pts}" class="spark-line"/></svg>'
    )
