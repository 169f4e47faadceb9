"""Specification of the PID baseline: parallel form on e = x - y, filtered derivative,
conditional-integration anti-windup, saturation."""

from __future__ import annotations

import pytest
from control_sim import run

from hydrod.control import ControllerParams, PidGains
from hydrod.control.pid import PidController
from hydrod.paper.experiments import rms, square_wave_metrics


def pid(
    kp: float = 1.0, ki: float = 0.0, kd: float = 0.0, tf: float = 0.2, w_max: float = 10.0
) -> PidController:
    return PidController(
        ControllerParams(mode="pid", w_max_volts=w_max, pid=PidGains(kp, ki, kd, tf))
    )


def test_proportional_part_acts_on_reference_model_error() -> None:
    """u = kp·(x - y): x(k) starts at the resting position, so the first sample gives 0."""
    c = pid(kp=2.0)
    c.reset(10.0)
    assert c.step(20.0, 10.0) == 0.0  # x(0) = 10: the model has not moved yet
    w = c.step(20.0, 10.0)
    x1 = c.telemetry_values()["x_mm"]
    assert w == pytest.approx(2.0 * (x1 - 10.0))


def test_integral_accumulates_ki_t_e() -> None:
    c = pid(kp=0.0, ki=1.0)
    c.reset(0.0)
    for _ in range(30):
        c.step(1.0, 0.0)
    tel = c.telemetry_values()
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
        values.append(c.telemetry_values())
    assert all(v["w_volts"] == 1.0 for v in values[2:])
    assert values[-1]["pid_i_volts"] == values[10]["pid_i_volts"]
    assert values[-1]["integrating"] == 0.0


#: the gains `hydrod bench fig10` tunes for 15 kg (Nelder–Mead on RMS e over 40 s, three
#: starts; tests/unit/paper/test_paper_fig10.py checks the tuner still finds them)
TUNED_15KG = PidGains(
    kp_v_per_mm=6.478683778530733,
    ki_v_per_mm_s=57.48388698909057,
    kd_v_s_per_mm=0.9608540873688113,
    tf_s=0.04585203372556401,
)
NO_FRICTION = {
    "f_s_pos_volts": 0.0,
    "f_s_neg_volts": 0.0,
    "f_c_pos_volts": 0.0,
    "f_c_neg_volts": 0.0,
}


def test_the_tuned_pid_tracks_the_square_wave_and_friction_leaves_it_off_target_at_rest() -> None:
    """The tuned PID on the Fig. 10 run (table1, 15 kg, 120 s): 0.242 mm second-half RMS, most
    of it the lag of a linear loop in motion (without friction 0.216 mm). What friction adds
    is the error at rest: the integrator has to wind up through the static band at every
    plateau, 0.054 mm RMS at rest and 63 counts off at the end of each (0.0015 mm and 0.8
    counts without friction), the error the MRAC's compensation removes. (The counts left at
    the end of a plateau depend on where the rod sticks: 42 with the gains rounded to five
    digits, hence the band.)"""
    with_friction = square_wave_metrics(run(pid(*_gains(TUNED_15KG))), 100)
    without = square_wave_metrics(run(pid(*_gains(TUNED_15KG)), **NO_FRICTION), 100)
    assert with_friction["rms_second_half_mm"] == pytest.approx(0.2423, rel=0.02)
    assert with_friction["max_abs_mm"] == pytest.approx(1.946, rel=0.02)
    assert without["rms_second_half_mm"] == pytest.approx(0.2156, rel=0.02)
    assert with_friction["rms_rest_mm"] == pytest.approx(0.0535, rel=0.05)
    assert 0.03 <= with_friction["steady_state_mm"] <= 0.1
    assert without["rms_rest_mm"] <= 0.002
    assert without["steady_state_mm"] <= 1.0e-3


def test_detuned_pids_track_worse_than_the_tuned_one() -> None:
    """Half or twice the tuned gains (all four), or the untuned defaults, each give a larger
    second-half RMS: the tuned gains are a minimum, not just a stable loop."""
    tuned = rms(run(pid(*_gains(TUNED_15KG))).e_mm[600:])
    for factor in (0.5, 2.0):
        g = PidGains(*(factor * v for v in _gains(TUNED_15KG)))
        assert rms(run(pid(*_gains(g))).e_mm[600:]) > 1.3 * tuned, factor
    assert rms(run(pid()).e_mm[600:]) > 5.0 * tuned


def _gains(g: PidGains) -> tuple[float, float, float, float]:
    return g.kp_v_per_mm, g.ki_v_per_mm_s, g.kd_v_s_per_mm, g.tf_s
