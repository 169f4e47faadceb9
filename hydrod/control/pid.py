"""The baseline a rig engineer would use instead: a discrete PID on e = x - y.

Parallel form, acting on the error to the same reference model output x the MRAC tracks (so
both are judged against the same x):

    u(k) = kp·e(k) + I(k) + D(k) + ff(k) + σ(k)
    D(k) = tf/(tf+T)·D(k-1) + kd/(tf+T)·(e(k) - e(k-1))       (backward-Euler filtered derivative)
    I(k+1) = I(k) + ki·T·e(k)     only if that does not deepen saturation (conditional integration)
    w(k) = sat(u(k))

with the optional feedforward ff (velocity and acceleration of x, LinuxCNC's FF1 / FF2) and
σ (a fixed friction term), hydrod.control.feedforward: `PidFeedforwardController`, whose
telemetry adds `pid_ff_volts` (σ is `sigma_volts`); without it ff = σ = 0, the plain PID.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from hydrod.control.base import (
    NAN,
    Controller,
    ReferenceModelState,
    Telemetry,
    require_finite,
    saturate,
)
from hydrod.control.params import ControlConfigError, ControllerParams
from hydrod.record import logged


@dataclass(slots=True)
class PidTelemetry(Telemetry):
    """The PID's last step: its three terms and whether it integrated (sigma is 0)."""

    pid_p_volts: float = logged("number", "V", "proportional term")
    pid_i_volts: float = logged("number", "V", "integral term used this step")
    pid_d_volts: float = logged("number", "V", "filtered derivative term")
    integrating: float = logged("integer", "", "the integrator moved this step (0/1)")


@dataclass(slots=True)
class PidFfTelemetry(PidTelemetry):
    """The PID with feedforward: also the FF1/FF2 part (the friction term is sigma)."""

    pid_ff_volts: float = logged("number", "V", "velocity and acceleration feedforward")


class PidController(Controller):
    """Discrete PID with filtered derivative and conditional-integration anti-windup."""

    telemetry_type: ClassVar[type[Telemetry]] = PidTelemetry

    def __init__(self, params: ControllerParams) -> None:
        if params.mode != "pid":
            raise ControlConfigError("mode", params.mode, "PidController needs mode 'pid'")
        g = params.pid
        T = params.sample_period_s
        self._kp = g.kp_v_per_mm
        self._ki_t = g.ki_v_per_mm_s * T
        self._d_pole = g.tf_s / (g.tf_s + T)
        self._d_gain = g.kd_v_s_per_mm / (g.tf_s + T)
        self._wmax = params.w_max_volts
        ff = params.feedforward
        self._ff_on = ff.active
        if self._ff_on != (self.telemetry_type is PidFfTelemetry):
            raise ControlConfigError(
                "feedforward",
                ff,
                "a PID with feedforward is a PidFeedforwardController and "
                "one without a PidController (make_controller picks)",
            )
        self._ff1 = ff.ff1_v_s_per_mm / T
        self._ff2 = ff.ff2_v_s2_per_mm / (T * T)
        self._f_pos = ff.friction_pos_volts
        self._f_neg = ff.friction_neg_volts
        self._dx_dir = ff.direction_threshold_mm_s * T
        self._ref = ReferenceModelState(params.reference, 0.0)
        self._initialised = False
        self._integral = 0.0
        self._last = PidTelemetry(*(NAN,) * 10)
        self.reset(0.0)
        self._initialised = False

    def reset(self, y_mm: float) -> None:
        """Also clears the integrator: after a hold, the PID has nothing worth keeping."""
        self._ref.reset(y_mm)
        self._x_prev = y_mm  # x(k-1), for the acceleration feedforward
        self._e_prev = 0.0
        self._d = 0.0
        self._integral = 0.0
        self._initialised = True

    def step(self, r_mm: float, y_mm: float) -> float:
        require_finite(r_mm, y_mm)
        if not self._initialised:
            self.reset(y_mm)
        x_k, x_next = self._ref.advance(r_mm)
        e = x_k - y_mm
        self._d = self._d_pole * self._d + self._d_gain * (e - self._e_prev)
        p_term = self._kp * e
        u = p_term + self._integral + self._d
        ff = sigma = 0.0
        if self._ff_on:
            dx = x_next - x_k
            ff = self._ff1 * dx + self._ff2 * (x_next - 2.0 * x_k + self._x_prev)
            if dx > self._dx_dir:
                sigma = self._f_pos
            elif dx < -self._dx_dir:
                sigma = -self._f_neg
            u += ff + sigma
            self._x_prev = x_k
        wmax = self._wmax
        w = saturate(u, wmax)
        i_used = self._integral
        # Conditional integration: integrate unless saturated and the error pushes further out.
        integrating = not ((u > wmax and e > 0.0) or (u < -wmax and e < 0.0))
        if integrating:
            self._integral += self._ki_t * e
        self._e_prev = e
        if self._ff_on:
            self._last = PidFfTelemetry(
                r_mm, x_k, e, u, sigma, w, p_term, i_used, self._d, 1.0 if integrating else 0.0, ff
            )
        else:
            self._last = PidTelemetry(
                r_mm, x_k, e, u, 0.0, w, p_term, i_used, self._d, 1.0 if integrating else 0.0
            )
        return w

    def telemetry(self) -> PidTelemetry:
        return self._last


class PidFeedforwardController(PidController):
    """The PID with feedforward (hydrod.control.feedforward); make_controller picks it when
    `params.feedforward` is active."""

    telemetry_type: ClassVar[type[Telemetry]] = PidFfTelemetry
