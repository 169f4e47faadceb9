"""Direct one-step-ahead MRAC with adaptive static/Coulomb friction compensation.

Lee & Park's controller (Ohkawa-type compensation) as derived and corrected in
docs/mrac-derivation.md ("derivation §n" below), in its *increment form* (§5):

    control regressor   φ(k)   = [x(k+1) - y(k), y(k) - y(k-1), w(k-1), χ(k), χ(k-1)]
    θ*                         = [1/b0, a2/b0, -b1/b0, friction terms]

which builds the integrator (a1 + a2 = 1) in: a constant friction offset cannot turn into a
position-proportional term. Friction columns per mode (derivation §5 table; the redundant
s1(k-1) column of the paper's 12-vector is dropped, βf_c+ folded into the current s, s1 terms):

    mode     χ(k) (current)      χ(k-1) (delayed)   length
    none     -                   -                  3
    static   s, p*               s, p*              7
    coulomb  s1, q*              s1, q*             7
    both     s, p*, s1, q*       s, p*, q*          10

Per sample (derivation §6): read y(k); s(k), q(k) from the measured increment; update θ̂ with
the *shifted* regressor φ̄(k-1) = [y(k)-y(k-1), y(k-1)-y(k-2), w(k-2), χ(k-1), χ(k-2)] and the
target w(k-1) (input error ε = w(k-1) - θ̂ᵀφ̄); then u(k) from the linear and delayed part;
p(k) = [u(k) < 0] (sign of the *desired* force); σ(k) = θ̂_curᵀχ(k); w(k) = sat(u + σ), and the
*applied* w(k) is what is stored and fed back (saturation-aware regressor).

Update: θ̂ += a·Γφ̄·ε_dz / (c + φ̄ᵀΓφ̄), with the adaptation dead zone ε_dz = ε - ε0·sign ε
(only when |ε| > ε0), Γ = diag(1/b̂0(0)² on the two y-increments, 1 elsewhere) so that the
y-entries count in volts, and then projection onto a convex set containing θ*:
α̂0 in [lo, hi]·α̂0(0) (away from 0, sign of b0), a2/b0 between 0 and -hi·α̂0(0), |β̂| <= β_max,
current s, s1 coefficients in [0, F_max], p*, q* coefficients in [-2F_max, 0] with
θ̂_s + θ̂_p* <= 0 and θ̂_s1 + θ̂_q* <= 0 (f_s-, f_c- >= 0; for "both" this is exact up to βf_c+,
which Table 1's friction satisfies by a wide margin), delayed friction terms in [-2F_max, 2F_max].
Every set is a box or a half-plane, so each projection is orthogonal in the Γ⁻¹ metric and
‖θ̂ - θ*‖ never grows.

Standstill (derivation §8): when s(k-1) = s(k) = 1 the mass did not move, φ̄'s increments are
zero and (F) may not hold (w was inside the band): only the friction coefficients are updated
(the linear entries of φ̄ are masked), which still pushes f̂_s up from below without letting
α̂ drift like an integrator.

Deviations from the derivation, and why:
* The first two samples after a reset do not adapt: φ̄(k-1) needs y(k-2) and w(k-2) from a real
  past, not from the at-rest initial fill.
* The "velocity zero" threshold is |Δy_m| <= v_zero·T (adaptation.velocity_zero_counts quanta), the
  derivation's n_q·q with n_q·q = v_zero·T (with the rest guard half a quantum lower, see
  below), decided on whole encoder counts: |n| <= N with the increment n in counts and the
  integer threshold N = floor(v_zero·T/q + 1e-9) (the 1e-9 quanta absorb the rounding of
  v_zero·T/q itself, e.g. 0.1·0.1/0.001).
* Whole counts, relative to the reset position. The law only ever uses differences of
  positions, so it works in coordinates relative to the y it was reset at (the origin), with y
  rounded to whole quanta, y_rel = q·round((y - origin)/q) (the board's y is counts·q, so this
  only removes the float representation error of the absolute position), and r_rel = r -
  origin. Then the same run anywhere on the stroke is the same arithmetic, bit for bit, when
  the reference's levels are exact in binary (as the paper's square wave is). Before, in
  absolute mm, an increment of exactly N counts read as 0.00999999999999801 or
  0.0100000000000051 depending on where the rod was, so the same Fig. 10 run started at 0 mm
  instead of 50 mm took other "velocity zero" decisions (15 kg coulomb: second-half RMS 0.0518
  vs 0.0507 mm; 1.5 kg none 0.0199 vs 0.0218 mm), and even with the decision on counts the
  float rounding of the absolute positions, amplified by the adaptation, moved the commands of
  a 50 mm vs 100 mm run apart by up to 1.5e-9 V in 120 s. Telemetry reports r and x absolute.
* Hunting at rest: the rest guard (`rest_guard`, on by default; off is the paper's scheme,
  bit for bit). Derivation §8 names the mechanism: with σ switching on sign(u), w sits at a
  break-away edge whenever u ≈ 0. Measured on the table1 plant (15 kg, 40 % off, 120 s) the
  paper's scheme flips σ's sign on 98 of the 588 settled plateau samples (w jumps between about
  +f̂_s+ and -f̂_s- at 5 Hz: spool chatter on a real rig), 180-250 with 1 µm of noise. Two causes:
  (a) on target u is quantisation noise around 0; (b) off target by a count or two, u's
  carry-over terms θ̂2·w(k-1) + θ̂_del·χ(k-1) (a model of b1·m(k-1); truly 0 while the mass is
  held in the band, but the model says w(k-1) - f̂(k-1)) depend on p(k-1), and while θ̂ is still
  off they swing u by tens of mV: p(k) = not p(k-1), a period-2 limit cycle. The guard:
  1. Rest hold, "nothing to break away for": at rest (s(k) = 1) with x(k+1) and r(k) both within
     `rest_guard.hold_counts[0]` quanta of y(k) (default 1) no static compensation is applied
     (σ = 0, w = u, which the band holds). It ends at once when r moves, or when |x(k+1) - y(k)|
     exceeds `rest_guard.hold_counts[1]` quanta (default 2) on two samples in a row (one noisy
     reading does not kick the valve). Entering needs r as well as x: otherwise the tail of the
     reference model would carry x on after the hold began and leave a steady error.
  2. The break-away direction at rest follows the position demand α̂0·(x(k+1) - y(k)), not u
     (cause b), with a hysteresis: it changes only when |α̂0·(x(k+1) - y(k))| exceeds
     `rest_guard.break_away_hysteresis_volts` (default ε0, the adaptation dead zone: a demand
     smaller than quantisation's worst-case effect on ε carries no direction). Starting from
     rest on a real demand the direction is sign(u)'s, as in the derivation (same sign); only the
     near-zero cases differ, where u's extra terms are the model error of (b).
  3. "At rest" is |Δy_m| <= v_zero·T - q/2 (|n| <= N - 1 in counts): an increment of exactly
     the threshold may be a mass
     moving just above the plant's static band; calling it at rest puts w at a break-away edge
     while the mass moves (a 0.1-0.2 mm kick with θ̂ = θ*). Calling it moving only
     under-compensates by f_s - f_c for one sample.
  The estimator's regressor uses the indicators actually applied (χ(k) with the static columns
  0 while holding; telemetry ind_s / ind_p_star stay the measured s, p·s, and `rest_hold` says
  which samples held), so the input error stays exactly ε(k) = α̂0(k-1)·e(k) (a spec checks it
  on every sample). A held sample that stayed at rest is not adapted on: w was in the band and
  (F) says nothing there (its ε is within the dead zone anyway, as the hold window is about
  ε0/α̂0). Cost, measured with bench/fig10.py: 15 kg MRAC-both rms_second_half 0.0166 ->
  0.0209 mm (0.086x the PID's, 0.095x none's since "velocity zero" is decided on
  counts; targets 0.1x, 0.15x), steady state 0.75 -> 0.83
  counts: the paper's hunting happened to excite the friction adaptation a little more.
"""

from __future__ import annotations

import math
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


def _flag(description: str) -> float:
    return logged("integer", "", description + " (0/1)")  # type: ignore[no-any-return]


@dataclass(slots=True)
class MracTelemetry(Telemetry):
    """The MRAC's last step: the estimator's input error, θ̂, the friction estimates read off
    θ̂ and the indicators (derivation §5-§8)."""

    epsilon_volts: float = logged("number", "V", "estimator input error epsilon", decimals=9)
    theta: tuple[float, ...] = logged(
        "number", "", "parameter estimate theta-hat", decimals=9, expand=True
    )
    f_s_pos_volts: float = logged("number", "V", "static friction estimate, extending", decimals=9)
    f_s_neg_volts: float = logged("number", "V", "static friction estimate, retracting", decimals=9)
    f_c_pos_volts: float = logged("number", "V", "Coulomb friction estimate, extending", decimals=9)
    f_c_neg_volts: float = logged(
        "number", "V", "Coulomb friction estimate, retracting", decimals=9
    )
    ind_s: float = _flag("s: velocity zero")
    ind_s1: float = _flag("s1 = 1 - s: moving")
    ind_p: float = _flag("p: break-away direction negative")
    ind_q: float = _flag("q: velocity negative")
    ind_p_star: float = _flag("p* = p s")
    ind_q_star: float = _flag("q* = q s1")
    adapted: float = _flag("theta-hat moved this step")
    rest_hold: float = _flag("the rest hold withheld static compensation")


_CUR_COLUMNS: dict[str, tuple[str, ...]] = {
    "none": (),
    "static": ("s", "p_star"),
    "coulomb": ("s1", "q_star"),
    "both": ("s", "p_star", "s1", "q_star"),
}
_DEL_COLUMNS: dict[str, tuple[str, ...]] = {
    "none": (),
    "static": ("s", "p_star"),
    "coulomb": ("s1", "q_star"),
    "both": ("s", "p_star", "q_star"),
}
#: position of each indicator in the stored tuple (s, p*, s1, q*)
_IND = {"s": 0, "p_star": 1, "s1": 2, "q_star": 3}
N_LIN = 3  # α0 (x(k+1)-y(k)), α1 (Δy), α2 (w(k-1))


def friction_theta(
    cur: tuple[str, ...],
    dl: tuple[str, ...],
    beta: float,
    f_s_pos: float,
    f_s_neg: float,
    f_c_pos: float,
    f_c_neg: float,
) -> tuple[list[float], list[float]]:
    """θ* of the friction columns: the expansion of f(k) + β·f(k-1) (derivation §3, §5).

    f(k) = f_s+ s - F_s p* + f_c+ s1 - F_c q*, restricted to the columns present. When the
    delayed s1 column is absent but the current s and s1 are present, s1(k-1) = 1 - s(k-1) and
    1 = s(k) + s1(k) fold β·f_c+ into the current s, s1 and delayed s coefficients.
    """
    coef = {
        "s": f_s_pos,
        "p_star": -(f_s_pos + f_s_neg),
        "s1": f_c_pos,
        "q_star": -(f_c_pos + f_c_neg),
    }
    cur_v = {n: coef[n] for n in cur}
    present = set(cur)
    del_v = {n: beta * coef[n] for n in present}
    if "s1" in present and "s1" not in dl:
        folded = del_v.pop("s1")
        if not {"s", "s1"} <= present or "s" not in dl:
            raise ValueError("cannot fold the delayed s1 column without s(k), s1(k), s(k-1)")
        del_v["s"] -= folded
        cur_v["s"] += folded
        cur_v["s1"] += folded
    missing = set(dl) - set(del_v)
    if missing:
        raise ValueError(f"delayed columns {sorted(missing)} have no current counterpart")
    return [cur_v[n] for n in cur], [del_v[n] for n in dl]


class MracController(Controller):
    """The MRAC of the module docstring for mode "none" | "static" | "coulomb" | "both"."""

    telemetry_type: ClassVar[type[Telemetry]] = MracTelemetry

    # rest-guard state (set in reset, updated by _rest_hold and step)
    _hold: bool
    _hold_r: float
    _hold_out: int

    def __init__(self, params: ControllerParams) -> None:
        if params.mode == "pid":
            raise ControlConfigError("mode", params.mode, "MracController needs an MRAC mode")
        self.params = params
        self.mode = params.mode
        cur, dl = self._columns(params.mode)
        self.cur_columns = cur
        self.del_columns = dl
        self._cur_idx = tuple(_IND[n] for n in cur)
        self._del_idx = tuple(_IND[n] for n in dl)
        self.n_params = N_LIN + len(cur) + len(dl)
        self._cur0 = N_LIN
        self._del0 = N_LIN + len(cur)

        b0_init = params.nominal.b0 * (1.0 + params.initial_relative_error)
        self._init_theta(params, b0_init)
        self._init_estimator(params, b0_init)
        self._init_rest_guard(params)
        self._wmax = params.w_max_volts
        self._ref = ReferenceModelState(params.reference, 0.0)

        self._initialised = False
        self._last: tuple[float, ...] = (NAN,) * 15
        self.reset(0.0)
        self._initialised = False

    # ------------------------------------------------------------------ set-up
    def _init_theta(self, params: ControllerParams, b0_init: float) -> None:
        """θ̂(0) from the nominal model started `initial_relative_error` off (derivation §7:
        b0, b1 (1 + e) too large, the friction (1 - e) too small), or `initial_theta`; the
        projection bounds, which are relative to α̂0(0)."""
        nom = params.nominal
        err = params.initial_relative_error
        b1_init = nom.b1 * (1.0 + err)
        beta_init = b1_init / b0_init
        fr = params.friction.scaled(1.0 - err)
        cur_f, del_f = friction_theta(
            self.cur_columns,
            self.del_columns,
            beta_init,
            fr.f_s_pos_volts,
            fr.f_s_neg_volts,
            fr.f_c_pos_volts,
            fr.f_c_neg_volts,
        )
        theta0 = [1.0 / b0_init, nom.a2 / b0_init, -beta_init, *cur_f, *del_f]
        if params.initial_theta is not None:
            if len(params.initial_theta) != self.n_params:
                raise ControlConfigError(
                    "initial_theta",
                    params.initial_theta,
                    f"mode {self.mode!r} has {self.n_params} parameters, got "
                    f"{len(params.initial_theta)}",
                )
            theta0 = [float(v) for v in params.initial_theta]
        alpha0_init = 1.0 / b0_init
        ad = params.adaptation
        lo, hi = ad.alpha0_bounds
        bounds = sorted((lo * alpha0_init, hi * alpha0_init))
        self._alpha0_lo, self._alpha0_hi = bounds[0], bounds[1]
        a1_bounds = sorted((0.0, -hi * alpha0_init))  # a2/b0 = -a/b0 with 0 < a < 1
        self._alpha1_lo, self._alpha1_hi = a1_bounds[0], a1_bounds[1]
        self._beta_max = ad.beta_max
        self._fmax = ad.friction_max_volts
        self.theta = theta0
        self._project(self.theta)
        self.theta_initial = tuple(self.theta)

    def _init_estimator(self, params: ControllerParams, b0_init: float) -> None:
        """The projection update's Γ, dead zone and gains, and "velocity zero" in counts."""
        nom = params.nominal
        ad = params.adaptation
        g_y = (1.0 / (b0_init * b0_init)) if ad.gamma_scaling else 1.0
        self._gamma = [g_y, g_y] + [1.0] * (self.n_params - 2)
        if ad.epsilon0_volts is None:
            # ½·q·Σ|α̂_i(0)| of the paper form (α0, α1, α2 = 1, -a1, -a2 over b0): the worst
            # case effect of encoder quantisation on ε.
            self.epsilon0_volts = (
                0.5 * params.encoder_quantum_mm * (1.0 + abs(nom.a1) + abs(nom.a2)) / abs(b0_init)
            )
        else:
            self.epsilon0_volts = ad.epsilon0_volts
        self._c = ad.c
        self._a = ad.gain_a
        self._adapt = ad.adapt
        # "Velocity zero" on whole counts (docstring): |round(Δy/q)| <= N, never on the float
        # difference of two absolute positions, whose rounding depends on where the rod is.
        q_mm = params.encoder_quantum_mm
        zero_counts = params.v_zero_mm_s * params.sample_period_s / q_mm
        # Rest guard (docstring, "Hunting at rest"); only modes with static compensation.
        self._guard = params.rest_guard.enabled and "s" in self.cur_columns
        if self._guard:
            # An increment of exactly the threshold can come from a mass moving just above it;
            # calling that "at rest" puts the valve at a break-away edge while the mass moves
            # (a kick of f_s; the safe side is "moving"). Half a quantum below the threshold.
            zero_counts -= 0.5
        self._zero_counts = math.floor(zero_counts + 1e-9)
        self._q = q_mm
        self._inv_q = 1.0 / q_mm

    def _init_rest_guard(self, params: ControllerParams) -> None:
        """The rest hold's windows and the break-away hysteresis (docstring, "Hunting")."""
        q_mm = params.encoder_quantum_mm
        self._hold_on = self._guard and params.rest_guard.hold_counts is not None
        enter, leave = params.rest_guard.hold_counts or (0.0, 0.0)
        # Half a quantum of slack: the windows are compared with whole quanta of y.
        self._hold_enter_mm = (enter + 0.5) * q_mm
        self._hold_leave_mm = (leave + 0.5) * q_mm
        self._q_half = 0.5 * q_mm
        hysteresis = params.rest_guard.break_away_hysteresis_volts
        self.break_away_hysteresis_volts = self.epsilon0_volts if hysteresis is None else hysteresis

    # ------------------------------------------------------------------ hooks (see tests)
    def _columns(self, mode: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return _CUR_COLUMNS[mode], _DEL_COLUMNS[mode]

    def _estimator_increment(self, y_mm: float, x_mm: float) -> float:
        """The newest entry of φ̄(k-1): the *measured* y(k) - y(k-1) (the d = 1 index shift)."""
        return y_mm - self._y1

    def _break_away_sign(self, u_volts: float, dy_mm: float) -> float:
        """p(k) = 1 if the *desired* force u(k) is negative (not the velocity's sign)."""
        return 1.0 if u_volts < 0.0 else 0.0

    def _motion_sign(self, dy_mm: float) -> float:
        """q(k) = 1 if the measured velocity is negative."""
        return 1.0 if dy_mm < 0.0 else 0.0

    def _stored_command(self, w_applied: float, w_unsaturated: float) -> float:
        """What is fed back as w(k-1): the applied, saturated command."""
        return w_applied

    def _rest_hold(self, r_mm: float, y_mm: float, x_next_mm: float) -> bool:
        """Whether this at-rest sample is on target (no static compensation; docstring).

        Entered when both the reference model's next value x(k+1) and the target r(k) are
        within `enter` quanta of y(k); kept while r(k) stays put and |x(k+1) - y(k)| is within
        `leave` quanta, or beyond it for a single sample only (one noisy reading does not kick
        the valve to break-away).
        """
        if not self._hold_on:
            return False
        demand = x_next_mm - y_mm
        if self._hold:
            if not -self._q_half <= r_mm - self._hold_r <= self._q_half:
                return False  # a new target: leave at once
            limit = self._hold_leave_mm
            if -limit <= demand <= limit:
                self._hold_out = 0
                return True
            self._hold_out += 1
            return self._hold_out < 2
        limit = self._hold_enter_mm
        off = r_mm - y_mm
        if -limit <= demand <= limit and -limit <= off <= limit:
            self._hold_r = r_mm
            self._hold_out = 0
            return True
        return False

    def _clip_alpha0(self, alpha0: float) -> float:
        if alpha0 < self._alpha0_lo:
            return self._alpha0_lo
        if alpha0 > self._alpha0_hi:
            return self._alpha0_hi
        return alpha0

    # ------------------------------------------------------------------ projection
    def _project(self, th: list[float]) -> None:
        th[0] = self._clip_alpha0(th[0])
        th[1] = min(max(th[1], self._alpha1_lo), self._alpha1_hi)
        bm = self._beta_max
        th[2] = min(max(th[2], -bm), bm)
        fmax = self._fmax
        pos: dict[str, int] = {}
        for j, name in enumerate(self.cur_columns):
            i = self._cur0 + j
            pos[name] = i
            if name in ("s", "s1"):
                th[i] = min(max(th[i], 0.0), fmax)
            else:
                th[i] = min(max(th[i], -2.0 * fmax), 0.0)
        for a_name, b_name in (("s", "p_star"), ("s1", "q_star")):
            if a_name in pos and b_name in pos:
                ia = pos[a_name]
                ib = pos[b_name]
                excess = th[ia] + th[ib]
                if excess > 0.0:  # orthogonal projection onto the half-plane θa + θb <= 0
                    th[ia] -= 0.5 * excess
                    th[ib] -= 0.5 * excess
        for j in range(len(self.del_columns)):
            i = self._del0 + j
            th[i] = min(max(th[i], -2.0 * fmax), 2.0 * fmax)

    def in_projection_set(self, theta: tuple[float, ...] | list[float], tol: float = 1e-12) -> bool:
        """Whether θ lies in the projection set (for checks and tests)."""
        th = list(theta)
        self._project(th)
        return all(abs(a - b) <= tol * max(1.0, abs(a)) for a, b in zip(th, theta, strict=True))

    # ------------------------------------------------------------------ interface
    def reset(self, y_mm: float) -> None:
        # Positions are kept relative to where the controller was reset (docstring, "Whole
        # counts"): the origin is this y; the reference model, y(k-1), y(k-2) start at 0.
        self._origin = y_mm
        self._ref.reset(0.0)
        self._y1 = 0.0  # y(k-1), relative to the origin
        self._y2 = 0.0  # y(k-2)
        self._w1 = 0.0  # w(k-1)
        self._w2 = 0.0  # w(k-2)
        self._ind1: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # χ(k-1): at rest
        self._ind2: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # χ(k-2)
        self._rest1 = 1.0  # s(k-1) as measured (χ(k-1) holds the applied s, 0 while holding)
        self._p1 = 0.0  # p(k-1), the break-away direction kept by the hysteresis
        self._hold = False  # whether sample k-1 was in the rest hold
        self._hold_r = 0.0  # the target r the hold was entered on (relative)
        self._hold_out = 0  # consecutive held samples with the demand beyond `leave`
        self._since_reset = 0
        self._initialised = True

    def step(self, r_mm: float, y_mm: float) -> float:
        require_finite(r_mm, y_mm)
        if not self._initialised:
            self.reset(y_mm)
        th = self.theta
        # Relative to the origin, y in whole counts: the same run anywhere on the stroke is
        # the same arithmetic, bit for bit (docstring, "Whole counts").
        origin = self._origin
        y_mm = self._q * round((y_mm - origin) * self._inv_q)
        r_abs = r_mm
        r_mm = r_abs - origin
        x_k, x_next = self._ref.advance(r_mm)
        dy = y_mm - self._y1
        n_dy = round(dy * self._inv_q)  # the increment in whole encoder counts (exact here)
        s = 1.0 if -self._zero_counts <= n_dy <= self._zero_counts else 0.0
        s1 = 1.0 - s
        q = self._motion_sign(dy)
        q_star = q * s1

        # 3. estimator with the shifted regressor φ̄(k-1) and target w(k-1)
        eps, adapted = self._adapt_step(y_mm, x_k, s)

        # 4. control: u from the linear and delayed part, then p, σ, w
        ind1 = self._ind1
        u = th[0] * (x_next - y_mm) + th[1] * dy + th[2] * self._w1
        d0 = self._del0
        for j, i in enumerate(self._del_idx):
            u += th[d0 + j] * ind1[i]
        hold, p = self._direction(r_mm, y_mm, x_next, dy, u, s)
        # The indicators actually applied: they are the regressor's χ(k) as well, so the
        # estimator's input error stays ε = α̂0·e exactly (no static column while holding).
        s_applied = 0.0 if hold else s
        ind = (s_applied, p * s_applied, s1, q_star)
        sigma = 0.0
        c0 = self._cur0
        for j, i in enumerate(self._cur_idx):
            sigma += th[c0 + j] * ind[i]
        w_unsat = u + sigma
        w = saturate(w_unsat, self._wmax)

        # 5. store the applied command and the history
        self._y2 = self._y1
        self._y1 = y_mm
        self._w2 = self._w1
        self._w1 = self._stored_command(w, w_unsat)
        self._ind2 = self._ind1
        self._ind1 = ind
        self._rest1 = s
        self._p1 = p
        self._hold = hold
        self._since_reset += 1
        self._last = (
            r_abs,
            x_k + origin,
            x_k - y_mm,
            u,
            sigma,
            w,
            eps,
            s,
            s1,
            p,
            q,
            p * s,
            q_star,
            adapted,
            1.0 if hold else 0.0,
        )
        return w

    def _adapt_step(self, y_mm: float, x_k: float, s: float) -> tuple[float, float]:
        """The projection update of θ̂ on φ̄(k-1) with target w(k-1) (derivation §6):
        (ε, whether θ̂ moved); ε is NaN when it is not computed (adaptation off, or the first
        two samples after a reset)."""
        if not (self._adapt and self._since_reset >= 2):
            return NAN, 0.0
        th = self.theta
        ind1 = self._ind1
        ind2 = self._ind2
        phi = [self._estimator_increment(y_mm, x_k), self._y1 - self._y2, self._w2]
        phi += [ind1[i] for i in self._cur_idx]
        phi += [ind2[i] for i in self._del_idx]
        eps = self._w1 - sum(t * p for t, p in zip(th, phi, strict=True))
        eps0 = self.epsilon0_volts
        if not (eps > eps0 or eps < -eps0) or (self._hold and s == 1.0):
            # (a held sample that stayed at rest had w in the band: (F) says nothing)
            return eps, 0.0
        if s == 1.0 and self._rest1 == 1.0:  # standstill: adapt friction terms only
            phi[0] = phi[1] = phi[2] = 0.0
        gamma = self._gamma
        gphi = [g * p for g, p in zip(gamma, phi, strict=True)]
        denom = self._c + sum(g * p for g, p in zip(gphi, phi, strict=True))
        e_dz = eps - eps0 if eps > 0.0 else eps + eps0
        gain = self._a * e_dz / denom
        for i, gp in enumerate(gphi):
            th[i] += gain * gp
        self._project(th)
        return eps, 1.0

    def _direction(
        self, r_mm: float, y_mm: float, x_next: float, dy: float, u: float, s: float
    ) -> tuple[bool, float]:
        """(whether the rest hold withholds static compensation, the break-away direction
        p(k)) (docstring, "Hunting at rest")."""
        if not (s == 1.0 and self._guard):
            return False, self._break_away_sign(u, dy)
        hold = self._rest_hold(r_mm, y_mm, x_next)
        # The break-away direction at rest follows the position demand α̂0·(x(k+1) - y(k))
        # alone: u's carry-over terms (θ̂2·w(k-1) + θ̂_del·χ(k-1), a model of b1·m(k-1), which
        # is 0 while the mass is held in the band) depend on p(k-1) and can flip p every
        # sample (docstring).
        u_dir = self.theta[0] * (x_next - y_mm)
        h = self.break_away_hysteresis_volts
        # no clear demand (or holding): keep the break-away direction
        keep = hold or -h <= u_dir <= h
        return hold, self._p1 if keep else self._break_away_sign(u_dir, dy)

    def friction_estimates(self) -> tuple[float, float, float, float]:
        """(f̂_s+, f̂_s-, f̂_c+, f̂_c-) in V read off θ̂ (derivation §5); NaN where not modelled.

        Nothing here divides by α̂0: the friction terms are volts already.
        """
        th = self.theta
        cur = dict(zip(self.cur_columns, th[self._cur0 : self._del0], strict=True))
        beta = -th[2]
        f_sp = f_sn = f_cp = f_cn = NAN
        if self.mode == "both":
            f_cp = cur["s1"] / (1.0 + beta)
            f_sp = cur["s"] - beta * f_cp
            f_sn = -cur["p_star"] - f_sp
            f_cn = -cur["q_star"] - f_cp
        elif self.mode == "static":
            f_sp = cur["s"]
            f_sn = -cur["p_star"] - f_sp
        elif self.mode == "coulomb":
            f_cp = cur["s1"]
            f_cn = -cur["q_star"] - f_cp
        return f_sp, f_sn, f_cp, f_cn

    def telemetry_sizes(self) -> dict[str, int]:
        return {"theta": self.n_params}

    def telemetry(self) -> MracTelemetry:
        r, x, e, u, sigma, w, eps, s, s1, p, q, ps, qs, adapted, hold = self._last
        f_sp, f_sn, f_cp, f_cn = self.friction_estimates()
        return MracTelemetry(
            r,
            x,
            e,
            u,
            sigma,
            w,
            eps,
            tuple(self.theta),
            f_sp,
            f_sn,
            f_cp,
            f_cn,
            s,
            s1,
            p,
            q,
            ps,
            qs,
            adapted,
            hold,
        )


def theta_star(
    params: ControllerParams,
    a1: float,
    a2: float,
    b0: float,
    b1: float,
    f_s_pos: float,
    f_s_neg: float,
    f_c_pos: float,
    f_c_neg: float,
) -> tuple[float, ...]:
    """The true parameter vector θ* of `params.mode` for a plant (a1, a2, b0, b1) + friction."""
    if params.mode == "pid":
        raise ControlConfigError("mode", params.mode, "θ* exists for the MRAC modes only")
    if not math.isclose(a1 + a2, 1.0, abs_tol=1e-6):
        raise ControlConfigError("a1+a2", a1 + a2, "the increment form needs a1 + a2 = 1")
    cur, dl = _CUR_COLUMNS[params.mode], _DEL_COLUMNS[params.mode]
    beta = b1 / b0
    cur_f, del_f = friction_theta(cur, dl, beta, f_s_pos, f_s_neg, f_c_pos, f_c_neg)
    return (1.0 / b0, a2 / b0, -beta, *cur_f, *del_f)
