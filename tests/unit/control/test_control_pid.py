"""Specification of the PID baseline: parallel form on e = x - y, filtered derivative,
conditional-integration anti-windup, saturation."""

from __future__ import annotations

import pytest
from control_sim import run

from hydrod.control import ControllerParams, PidGains
from hydrod.control.pid import PidController
from hydrod.paper.experiments import rms


def pid(kp: float = 1.0, ki: float = 0.0, kd: float = 0.0, tf: float = 0.2,
        w_max: float = 10.0) -> PidController:
    return PidController(ControllerParams(mode="pid", w_max_volts=w_max,
                                          pid=PidGains(kp, ki, kd, tf)))


def test_proportional_part_acts_on_reference_model_error() -> None:
    """u = kp·(x - y): x(k) starts at the resting position, so the first sample gives 0."""
    c = pid(kp=2.0)
    c.reset(10.0)
    assert c.step(20.0, 10.0) == 0.0  # x(0) = 10: the model has not moved yet
    w = c.step(20.0, 10.0)
    x1 = dict(zip(c.telemetry_fields, c.telemetry(), strict=True))["x_mm"]
    assert w == pytest.approx(2.0 * (x1 - 10.0))


def test_integral_accumulates_ki_t_e() -> None:
    c = pid(kp=0.0, ki=1.0)
    c.reset(0.0)
    for _ in range(30):
        c.step(1.0, 0.0)
    tel = dict(zip(c.telemetry_fields, c.telemetry(), strict=True))
    assert tel["pid_i_volts"] > 0.0
    assert tel["w_volts"] == pytest.approx(tel["pid_i_volts"])


def test_derivative_is_filtered_first_order() -> None:
    """A unit error step gives kd/(tf+T) and then decays by tf/(tf+T) per sample."""
    c = pid(kp=0.0, kd=1.0, tf=0.3)
    c.reset(0.0)
    c.step(0.0, 0.0)
    d1 = c.step(0.0, -1.0)  # e jumps 0 -> 1
    d2 = c.step(0.0, -1.0)
    assert d1 == pytest.approx(1.0 / 0.4)
    assert d2 == pytest.approx(d1 * 0.3 / 0.4)


def test_conditional_integration_stops_windup_while_saturated() -> None:
    """Saturated with the error pushing further out, the integrator holds its value."""
    c = pid(kp=100.0, ki=5.0, w_max=1.0)
    c.reset(0.0)
    values = []
    for _ in range(50):
        c.step(100.0, 0.0)
        values.append(dict(zip(c.telemetry_fields, c.telemetry(), strict=True)))
    assert all(v["w_volts"] == 1.0 for v in values[2:])
    assert values[-1]["pid_i_volts"] == values[10]["pid_i_volts"]
    assert values[-1]["integrating"] == 0.0


def test_a_reasonable_pid_tracks_the_table1_plant_but_not_perfectly() -> None:
    """The baseline works (bounded, sub-mm) yet leaves friction-induced error a MRAC removes."""
    trace = run(pid(kp=1.0, ki=0.3, kd=0.1))
    e = trace.e_mm
    assert rms(e) < 2.0
    assert rms(e[600:]) > 0.01
