"""Specification of the reference trajectories r(k): pure functions of the sample index."""

from __future__ import annotations

import math

import pytest

from hydrod.control import ControlConfigError
from hydrod.control.reference import Constant, FromSamples, Ramp, Sine, Square, Step, Trapezoid


def test_square_wave_is_the_papers_test_signal() -> None:
    """20 mm, period 20 s at T = 0.1 s: 100 samples high, 100 low, starting high."""
    sq = Square(20.0, 20.0, offset_mm=50.0)
    r = sq.samples(400)
    assert r[:100] == [70.0] * 100 and r[100:200] == [50.0] * 100 and r[200] == 70.0
    assert Square(2.0, 20.0, start_high=False).samples(101)[0::100] == [0.0, 2.0]


def test_square_wave_half_period_must_be_whole_samples() -> None:
    with pytest.raises(ControlConfigError, match="period_s"):
        Square(1.0, 0.25)


def test_step_switches_at_the_sample_of_its_time() -> None:
    st = Step(0.0, 5.0, at_s=0.3)
    assert st.samples(5) == [0.0, 0.0, 0.0, 5.0, 5.0]


def test_sine_and_ramp_follow_their_formulas() -> None:
    s = Sine(2.0, 4.0, offset_mm=10.0)
    assert s(10) == pytest.approx(10.0 + 2.0 * math.sin(2 * math.pi * 1.0 / 4.0))
    ramp = Ramp(5.0, 2.0, end_mm=6.0)
    assert ramp.samples(8) == pytest.approx([5.0, 5.2, 5.4, 5.6, 5.8, 6.0, 6.0, 6.0])
    with pytest.raises(ControlConfigError, match="end_mm"):
        Ramp(5.0, 2.0, end_mm=1.0)


def test_sample_list_holds_its_last_value() -> None:
    fs = FromSamples([1.0, 2.0, 3.0])
    assert fs.samples(5) == [1.0, 2.0, 3.0, 3.0, 3.0]
    with pytest.raises(ControlConfigError, match="values_mm"):
        FromSamples([])
    with pytest.raises(ControlConfigError, match=r"values_mm\[1\]"):
        FromSamples([1.0, float("inf")])


def test_constant_and_negative_index() -> None:
    c = Constant(12.5)
    assert c(0) == c(1000) == 12.5
    with pytest.raises(ValueError, match="k=-1"):
        c(-1)


def test_references_are_immutable_values() -> None:
    sq = Square(20.0, 20.0)
    with pytest.raises(AttributeError):
        sq.amplitude_mm = 3.0  # type: ignore[misc]
    assert Square(20.0, 20.0) == sq


def test_trapezoid_ramps_holds_and_returns() -> None:
    """2 s ramps, 8 s holds at T = 0.1 s: up 1 mm per sample for 20 samples, 80 at the top,
    down, 80 at the bottom; period 20 s."""
    tz = Trapezoid(20.0, ramp_s=2.0, hold_s=8.0, offset_mm=50.0)
    r = tz.samples(401)
    assert r[0] == 50.0 and r[1] == pytest.approx(51.0) and r[10] == pytest.approx(60.0)
    assert r[20:100] == [70.0] * 80
    assert r[110] == pytest.approx(60.0)
    assert r[120:200] == [50.0] * 80 and r[200] == 50.0 and r[400] == 50.0
    with pytest.raises(ControlConfigError, match="ramp_s"):
        Trapezoid(1.0, ramp_s=0.25, hold_s=8.0)
    with pytest.raises(ControlConfigError, match="hold_s"):
        Trapezoid(1.0, ramp_s=2.0, hold_s=0.0)
