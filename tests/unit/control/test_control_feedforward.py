"""Specification of the PID's feedforward (hydrod/control/feedforward.py): LinuxCNC pid's FF1
and FF2 on the reference model output over the period the command acts on, and a fixed
friction term in the direction of the demanded motion."""

from __future__ import annotations

import pytest

from hydrod.control import ControlConfigError, ControllerParams, PidGains, make_controller
from hydrod.control.feedforward import PidFeedforward
from hydrod.control.pid import PidController, PidFeedforwardController
from hydrod.control.reference import Ramp, Trapezoid

T = 0.1


def ff_only(**ff: float) -> PidController:
    """Feedforward alone (all PID gains 0), no saturation in the way."""
    c = make_controller(
        ControllerParams(
            mode="pid",
            w_max_volts=1000.0,
            pid=PidGains(0.0, 0.0, 0.0, 0.2),
            feedforward=PidFeedforward(**ff),
        )
    )
    assert isinstance(c, PidFeedforwardController)
    return c


def x_and_w(
    c: PidController, refs: list[float], y_mm: float = 0.0
) -> tuple[list[float], list[float], list[dict[str, float]]]:
    c.reset(y_mm)
    xs, ws, tels = [], [], []
    for r in refs:
        ws.append(c.step(r, y_mm))
        tel = c.telemetry_values()
        xs.append(tel["x_mm"])
        tels.append(tel)
    return xs, ws, tels


def test_without_feedforward_the_pid_and_its_telemetry_are_the_plain_pid() -> None:
    plain = make_controller(ControllerParams(mode="pid"))
    assert type(plain) is PidController and PidFeedforward().active is False
    assert "pid_ff_volts" not in plain.telemetry_fields
    assert "pid_ff_volts" in ff_only(ff1_v_s_per_mm=0.1).telemetry_fields
    # each class keeps to its kind: no feedforward silently dropped or invented
    with pytest.raises(ControlConfigError, match="feedforward"):
        PidController(ControllerParams(mode="pid", feedforward=PidFeedforward(ff1_v_s_per_mm=0.1)))
    with pytest.raises(ControlConfigError, match="feedforward"):
        PidFeedforwardController(ControllerParams(mode="pid"))


def test_ff1_is_the_demanded_velocity_over_the_next_period() -> None:
    """w(k) = FF1·(x(k+1) - x(k))/T; x(k+1) is the next sample's x."""
    c = ff_only(ff1_v_s_per_mm=0.05)
    xs, ws, tels = x_and_w(c, [10.0] * 30)
    for k in range(len(xs) - 1):
        assert ws[k] == pytest.approx(0.05 * (xs[k + 1] - xs[k]) / T, rel=1e-12, abs=1e-15)
        assert tels[k]["pid_ff_volts"] == ws[k] and tels[k]["sigma_volts"] == 0.0
    assert max(ws) > 0.0


def test_ff2_is_the_demanded_acceleration() -> None:
    """w(k) = FF2·(x(k+1) - 2x(k) + x(k-1))/T², with x(-1) = x(0) at rest."""
    c = ff_only(ff2_v_s2_per_mm=0.01)
    xs, ws, _ = x_and_w(c, [10.0] * 30)
    for k in range(1, len(xs) - 1):
        accel = (xs[k + 1] - 2.0 * xs[k] + xs[k - 1]) / T**2
        assert ws[k] == pytest.approx(0.01 * accel, rel=1e-9, abs=1e-12)
    assert min(ws) < 0.0 < max(ws)  # accelerate, then brake


def test_friction_term_follows_the_direction_of_the_demand() -> None:
    """+f_pos while x rises faster than the threshold, -f_neg while it falls, 0 at rest (the
    trapezoid's holds, once x has settled) and for a demand slower than the threshold."""
    c = ff_only(friction_pos_volts=0.9, friction_neg_volts=0.7, direction_threshold_mm_s=0.05)
    tz = Trapezoid(5.0, ramp_s=2.0, hold_s=8.0)
    _, ws, tels = x_and_w(c, tz.samples(200))
    assert ws[5] == 0.9 and ws[105] == -0.7  # on the ramps
    assert ws[95] == 0.0 and ws[195] == 0.0  # settled on the holds
    assert all(
        t["pid_ff_volts"] == 0.0 and t["sigma_volts"] == w for t, w in zip(tels, ws, strict=True)
    )
    slow = ff_only(friction_pos_volts=0.9, direction_threshold_mm_s=0.05)
    _, ws, _ = x_and_w(slow, Ramp(0.0, 0.04).samples(200))
    assert set(ws) == {0.0}


def test_bad_feedforward_is_refused_naming_the_parameter() -> None:
    with pytest.raises(ControlConfigError, match=r"feedforward\.ff1_v_s_per_mm"):
        PidFeedforward(ff1_v_s_per_mm=-1.0)
    with pytest.raises(ControlConfigError, match=r"feedforward\.friction_neg_volts"):
        PidFeedforward(friction_neg_volts=float("nan"))
