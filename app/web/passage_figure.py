"""Plotly figure of one analysed passage: acceleration, displacement, band-passed displacement.

Used by ``crossmon analyze --plot`` and by the dashboard's passage page. Long recordings are
reduced to a min/max envelope per pixel-sized bucket, so impacts and axle peaks stay visible
while a 120 s / 20 kHz passage still renders quickly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from app.processing.result import PassageResult

MAX_POINTS = 6000  # per trace, after min/max decimation
ACC_COLOUR = "#4c72b0"
DISP_COLOUR = "#222222"
BAND_COLOUR = "#c44e52"
AT_REST_COLOUR = "rgba(85, 168, 104, 0.18)"
TRANSIENT_COLOUR = "rgba(150, 150, 150, 0.25)"


def minmax_decimate(
    t_s: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Keep the minimum and maximum of each bucket (in time order) so peaks survive.

    Parameters
    ----------
    t_s, y : ndarray, shape (n,)
        Time (s) and values.
    max_points : int
        Upper bound of the returned length.

    Returns
    -------
    t_s, y : ndarray
        At most ``max_points`` samples of the original signal.
    """
    n = y.size
    if n <= max_points:
        return t_s, y
    buckets = max_points // 2
    size = int(np.ceil(n / buckets))
    pad = buckets * size - n
    yy = np.concatenate([y, np.full(pad, y[-1])]).reshape(buckets, size)
    base = np.arange(buckets) * size
    i_min = base + np.argmin(yy, axis=1)
    i_max = base + np.argmax(yy, axis=1)
    idx = np.sort(np.concatenate([i_min, i_max]))
    idx = np.minimum(idx, n - 1)
    return t_s[idx], y[idx]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Start and end (exclusive) indices of the True runs of ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[0::2], edges[1::2], strict=True))


def build_passage_figure(
    result: PassageResult, acc_g: np.ndarray, *, title: str | None = None
) -> go.Figure:
    """Figure of one passage (three rows sharing the time axis).

    Parameters
    ----------
    result : PassageResult
        Output of ``analyse_passage`` (with its arrays; a rejected passage shows the
        acceleration only).
    acc_g : ndarray, shape (n,)
        The full recorded acceleration, g (positive down), before the transient cut.
    title : str or None
        Figure title; defaults to status, speed and axle count.

    Returns
    -------
    plotly.graph_objects.Figure
    """
    fs = result.fs_hz
    acc_g = np.asarray(acc_g, dtype=float)
    t_acc = np.arange(acc_g.size) / fs
    disp = result.displacement_mm
    fig = _three_row_subplots(result)
    _add_acceleration_row(fig, result, t_acc, acc_g)
    if disp is not None:
        t0 = result.duration_s - disp.size / fs  # arrays start after the transient cut
        t_disp = t0 + np.arange(disp.size) / fs
        if result.at_rest is not None:
            _add_at_rest_segments(fig, result.at_rest, t_disp)
        _add_displacement_row(fig, result, t_disp, disp)
        if result.band_disp_mm is not None:
            _add_band_row(fig, t_disp, result.band_disp_mm)
    _style_passage_figure(fig, result, title)
    return fig


def _three_row_subplots(result: PassageResult) -> go.Figure:
    """Empty figure of acceleration, displacement and band-passed rows on one time axis."""
    return make_subplots(
        rows=3,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.09,
        subplot_titles=(
            "Sleeper acceleration",
            "Sleeper displacement (relative to at rest)",
            _band_title(result),
        ),
    )


def _add_decimated_line(
    fig: go.Figure,
    t_s: np.ndarray,
    values: np.ndarray,
    name: str,
    colour: str,
    width: float,
    *,
    row: int,
) -> None:
    """One signal over time (s) as a min-max decimated line in ``row``."""
    t, y = minmax_decimate(t_s, values)
    fig.add_trace(
        go.Scatter(x=t, y=y, mode="lines", name=name, line={"color": colour, "width": width}),
        row=row,
        col=1,
    )


def _add_acceleration_row(
    fig: go.Figure, result: PassageResult, t_acc_s: np.ndarray, acc_g: np.ndarray
) -> None:
    """Row 1: the recorded acceleration (g, decimated) over time (s) and the wake-up
    transient cut before ``result.transient_end_s`` (s) shaded."""
    _add_decimated_line(fig, t_acc_s, acc_g, "acceleration", ACC_COLOUR, 1, row=1)
    if result.transient_end_s:
        fig.add_vrect(
            x0=0,
            x1=result.transient_end_s,
            fillcolor=TRANSIENT_COLOUR,
            line_width=0,
            row=1,
            col=1,
            annotation_text="wake-up transient (cut)",
            annotation_position="top left",
            annotation_font_size=10,
        )


def _add_at_rest_segments(fig: go.Figure, at_rest: np.ndarray, t_disp_s: np.ndarray) -> None:
    """Row 2: the at-rest (baseline) segments of the boolean mask shaded over time (s), with
    one legend entry for all of them."""
    runs = _runs(at_rest)
    if len(runs):
        # The legend entry goes in first: plotly leaves shapes off a subplot without traces,
        # which dropped the first segment.
        fig.add_trace(
            go.Scatter(
                x=[None],
                y=[None],
                mode="markers",
                name="at rest (baseline)",
                marker={"symbol": "square", "size": 12, "color": AT_REST_COLOUR},
            ),
            row=2,
            col=1,
        )
    for a, b in runs:
        fig.add_vrect(
            x0=t_disp_s[a],
            x1=t_disp_s[b - 1],
            fillcolor=AT_REST_COLOUR,
            line_width=0,
            layer="below",
            row=2,
            col=1,
        )


def _add_displacement_row(
    fig: go.Figure, result: PassageResult, t_disp_s: np.ndarray, disp_mm: np.ndarray
) -> None:
    """Row 2: the sleeper displacement (mm, decimated) over time (s), the axle peaks and the
    bogie centres."""
    _add_decimated_line(fig, t_disp_s, disp_mm, "displacement", DISP_COLOUR, 1.2, row=2)
    if result.axles:
        _add_axle_markers(fig, result)
    if result.bogies:
        _add_bogie_centres(fig, result, disp_mm)


def _add_axle_markers(fig: go.Figure, result: PassageResult) -> None:
    """Row 2: one open circle per axle at its time (s) and displacement (mm)."""
    fig.add_trace(
        go.Scatter(
            x=[a.t_s for a in result.axles],
            y=[a.disp_mm for a in result.axles],
            mode="markers",
            name=f"axles ({len(result.axles)})",
            marker={
                "symbol": "circle-open",
                "size": 9,
                "color": BAND_COLOUR,
                "line": {"width": 2},
            },
            hovertemplate="axle %{x:.3f} s<br>%{y:.2f} mm<extra></extra>",
        ),
        row=2,
        col=1,
    )


def _add_bogie_centres(fig: go.Figure, result: PassageResult, disp_mm: np.ndarray) -> None:
    """Row 2: the bogie centres (s) as ticks above the displacement curve (mm), each with its
    maximum displacement (mm) in the hover text."""
    # Bogie centres as ticks above the curve (the axis is reversed: min is the top),
    # so they do not sit on the axle circles.
    top = float(np.min(disp_mm)) - 0.06 * float(np.ptp(disp_mm) or 1.0)
    fig.add_trace(
        go.Scatter(
            x=[b.t_s for b in result.bogies],
            y=[top] * len(result.bogies),
            mode="markers",
            name=f"bogie centres ({len(result.bogies)})",
            marker={"symbol": "triangle-down", "size": 9, "color": "#8172b2"},
            customdata=[b.max_disp_mm for b in result.bogies],
            hovertemplate="bogie centre %{x:.3f} s<br>max %{customdata:.2f} mm<extra></extra>",
        ),
        row=2,
        col=1,
    )


def _add_band_row(fig: go.Figure, t_disp_s: np.ndarray, band_disp_mm: np.ndarray) -> None:
    """Row 3: the band-passed displacement (mm, decimated) over time (s)."""
    _add_decimated_line(
        fig, t_disp_s, band_disp_mm, "band-passed displacement", BAND_COLOUR, 1, row=3
    )


def _style_passage_figure(fig: go.Figure, result: PassageResult, title: str | None) -> None:
    """Axis titles with units (displacement downwards), the title and the legend below."""
    # Positive is DOWN for both quantities: plot displacement downwards, as the track moves.
    fig.update_yaxes(title_text="acceleration (g, + down)", row=1, col=1)
    fig.update_yaxes(title_text="displacement (mm, + down)", autorange="reversed", row=2, col=1)
    fig.update_yaxes(title_text="band-passed (mm)", row=3, col=1)
    fig.update_xaxes(title_text="time from first sample (s)", row=3, col=1)
    fig.update_layout(
        title={"text": title or _default_title(result), "x": 0.01, "xanchor": "left"},
        height=860,
        margin={"l": 80, "r": 30, "t": 70, "b": 110},
        template="plotly_white",
        # Legend under the time axis: the title and subplot titles keep the top free.
        legend={"orientation": "h", "yanchor": "top", "y": -0.09, "x": 0, "xanchor": "left"},
        hovermode="closest",
    )


def _band_title(result: PassageResult) -> str:
    band = result.params.get("band_wavelengths_m", [0.1, 1.0])
    txt = f"Band-passed displacement ({band[0]:g}-{band[1]:g} m wavelength)"
    if result.band_rms_mm is not None:
        txt += f", RMS over last bogie {result.band_rms_mm:.3f} mm"
    return txt


def _default_title(result: PassageResult) -> str:
    if result.status != "ok":
        return f"Rejected: {result.reject_reason}"
    return passage_title(result, len(result.axles), len(result.bogies))


def passage_title(indicators: Any, n_axles: int, n_bogies: int, lead: str | None = None) -> str:
    """One-line figure title from anything with ``speed_mps``, ``speed_source``,
    ``train_type``, ``max_disp_mm`` and ``cutoff_hz`` (a fresh or a stored result)."""
    parts = [lead] if lead else []
    if indicators.speed_mps is not None:
        parts.append(f"{indicators.speed_mps:.1f} m/s ({indicators.speed_source})")
    if indicators.train_type:
        parts.append(indicators.train_type)
    parts.append(f"{n_axles} axles, {n_bogies} bogies")
    if indicators.max_disp_mm is not None:
        parts.append(f"max {indicators.max_disp_mm:.2f} mm")
    if indicators.cutoff_hz is not None:
        parts.append(f"cut-off {indicators.cutoff_hz:.2f} Hz")
    return " · ".join(parts)


def write_passage_html(fig: go.Figure, path: str | Path) -> None:
    """Write a self-contained HTML file (plotly.js embedded: opens offline)."""
    fig.write_html(str(path), include_plotlyjs=True, full_html=True)
