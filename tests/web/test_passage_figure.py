"""The passage figure shades every at-rest segment of the displacement row."""

from __future__ import annotations

import numpy as np
import pytest

from app.processing.passage_file import Recording
from app.processing.pipeline import analyse_passage
from app.processing.synthetic import simulate_passage
from app.web.passage_figure import _runs, build_passage_figure


@pytest.fixture(scope="module")
def result_and_acc():
    p = simulate_passage("regional", 35.0, cars=2, seed=3)
    rec = Recording(acc_g=p.acc_g, fs_hz=p.fs_hz, format="npy")
    return analyse_passage(rec, speed_mps=p.speed_mps), p.acc_g


def _row2_rects(fig) -> list:
    return [s for s in fig.layout.shapes if s.type == "rect" and s.xref == "x2"]


def test_every_at_rest_segment_is_shaded(result_and_acc) -> None:
    result, acc = result_and_acc
    runs = _runs(result.at_rest)
    assert len(runs) >= 3
    fig = build_passage_figure(result, acc)
    # Before: plotly left the first shape off the still empty row, one segment fewer.
    assert len(_row2_rects(fig)) == len(runs)
    names = [t.name for t in fig.data]
    assert names.count("at rest (baseline)") == 1


def test_a_recording_all_at_rest_is_one_shaded_segment(result_and_acc) -> None:
    result, acc = result_and_acc
    from dataclasses import replace

    quiet = replace(result, at_rest=np.ones_like(result.at_rest))
    assert len(_row2_rects(build_passage_figure(quiet, acc))) == 1
