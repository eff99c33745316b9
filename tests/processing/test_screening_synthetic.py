"""screen() on the synthetic model's own sensor noise (paper noise + wake-up burst + 50 g clip +
16 bit): the burst is cut before the first axle, the same passage without the burst is not cut.

Each passage is simulated twice with the same draws, with and without the burst
(``NoiseParams.wakeup``), so the truth is the model's: ``wakeup_end_s`` and the axle times. The
larger check (all sets, figures) is ``python bench/screening_wakeup.py --sets V,M,D``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.processing import synthetic as syn
from app.processing.screening import screen

# The first 12 passages of validation seed 11 start at rest; 8 of them (the velocity-gated
# detector's misses) were left uncut before the detector looked at the energy between impacts.
_SPECS = syn.validation_specs(12, 11)


@pytest.mark.parametrize("fs_hz", [20000.0, 2000.0])
def test_sensor_noise_bursts_at_rest_are_cut_and_twins_are_not(fs_hz: float) -> None:
    cut = 0
    accepted = 0
    for spec in _SPECS:
        p = syn.simulate_passage(noise=syn.sensor_noise(), fs_hz=fs_hz, **spec)
        twin = syn.simulate_passage(
            noise=dataclasses.replace(syn.sensor_noise(), wakeup=False), fs_hz=fs_hz, **spec
        )
        r = screen(p.acc_g, fs_hz)
        assert screen(twin.acc_g, fs_hz).flags == []  # no burst, no cut
        if not r.accepted:  # clipped outside the burst
            continue
        accepted += 1
        assert r.start_index / fs_hz < p.axle_times_s[0] - 0.02  # never an axle
        if fs_hz > 10_000.0:
            # (at 2 kHz a peak of the burst's hiss can pass for a wheel strong enough to flag
            # an overlap: the flag errs on the safe side there)
            assert "transient_overlaps_axles" not in r.flags
        if "wakeup_transient" in r.flags:
            cut += 1
            # most of the burst: its envelope has fallen to ~5 % of its peak by half its length
            assert r.transient_end_s >= 0.45 * p.wakeup_end_s
    assert accepted >= 10
    assert cut == accepted


def test_cut_stops_before_the_first_wheel_of_a_late_burst() -> None:
    # A burst as long as the lead-in (wakeup_duration_s = first axle time): cut, no axle with it.
    spec = _SPECS[0]
    p0 = syn.simulate_passage(noise=None, **spec)
    noise = dataclasses.replace(syn.sensor_noise(), wakeup_duration_s=float(p0.axle_times_s[0]))
    p = syn.simulate_passage(noise=noise, **spec)
    r = screen(p.acc_g, p.fs_hz)
    assert "wakeup_transient" in r.flags
    assert np.all(p.axle_times_s > r.start_index / p.fs_hz)
    assert "transient_overlaps_axles" not in r.flags


@pytest.mark.parametrize("duration_s", [0.8, 0.9, 1.0])
def test_long_burst_still_decaying_at_the_first_wheel_is_flagged(duration_s: float) -> None:
    # First axle at 0.61 s: a 0.8-1.0 s burst sinks into the floor and is cut before it (at
    # 0.47-0.555 s), but its decay goes on under the noise over the first axles (the audit's
    # case: left unflagged before).
    spec = _SPECS[9]
    noise = dataclasses.replace(syn.sensor_noise(), wakeup_duration_s=duration_s)
    p = syn.simulate_passage(noise=noise, **spec)
    r = screen(p.acc_g, p.fs_hz)
    assert p.wakeup_end_s > p.axle_times_s[0]
    assert "wakeup_transient" in r.flags
    assert np.all(p.axle_times_s > r.start_index / p.fs_hz)  # no axle is cut ...
    assert "transient_overlaps_axles" in r.flags  # ... but the burst reaches them


def test_short_burst_dead_before_the_first_wheel_is_not_flagged() -> None:
    # The same passage with a burst that has died away long before the first axle.
    spec = _SPECS[9]
    noise = dataclasses.replace(syn.sensor_noise(), wakeup_duration_s=0.3)
    p = syn.simulate_passage(noise=noise, **spec)
    r = screen(p.acc_g, p.fs_hz)
    assert "wakeup_transient" in r.flags
    assert "transient_overlaps_axles" not in r.flags
