"""Direct one-step-ahead MRAC with adaptive static/Coulomb friction compensation.

Lee & Park's controller (Ohkawa-type compensation) as corrected in
../shared/design/mrac-derivation.md, in the recommended *increment form* (§5):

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
* The "velocity zero" threshold is |Δy_m| <= v_zero·T (from the config in mm/s), compared on the
  measured position, as the derivation's n_q·q with n_q·q = v_zero·T.
"""

from __future__ import annotations

import math

from hydrod.control.base import NAN, Controller, ReferenceModelState
from hydrod.control.params import ControlConfigError, ControllerParams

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


def friction_theta(cur: tuple[str, ...], dl: tuple[str, ...], beta: float, f_s_pos: float,
                   f_s_neg: float, f_c_pos: float, f_c_neg: float) -> tuple[list[float],
                                                                            list[float]]:
    """θ* of the friction columns: the expansion of f(k) + β·f(k-1) (derivation §3, §5).

    f(k) = f_s+ s - F_s p* + f_c+ s1 - F_c q*, restricted to the columns present. When the
    delayed s1 column is absent but the current s and s1 are present, s1(k-1) = 1 - s(k-1) and
    1 = s(k) + s1(k) fold β·f_c+ into the current s, s1 and delayed s coefficients.
    """
    coef = {"s": f_s_pos, "p_star": -(f_s_pos + f_s_neg), "s1": f_c_pos,
            "q_star": -(f_c_pos + f_c_neg)}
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

        nom = params.nominal
        err = params.initial_relative_error
        b0_init = nom.b0 * (1.0 + err)  # derivation §7: b0, b1 both 1.4x too large
        b1_init = nom.b1 * (1.0 + err)
        beta_init = b1_init / b0_init
        fr = params.nominal_friction.scaled(1.0 - err)  # friction at 0.6x the measured values
        cur_f, del_f = friction_theta(cur, dl, beta_init, fr.f_s_pos, fr.f_s_neg, fr.f_c_pos,
                                      fr.f_c_neg)
        theta0 = [1.0 / b0_init, nom.a2 / b0_init, -beta_init, *cur_f, *del_f]
        if params.initial_theta is not None:
            if len(params.initial_theta) != self.n_params:
                raise ControlConfigError(
                    "initial_theta", params.initial_theta,
                    f"mode {self.mode!r} has {self.n_params} parameters, got "
                    f"{len(params.initial_theta)}")
            theta0 = [float(v) for v in params.initial_theta]
        alpha0_init = 1.0 / b0_init
        lo, hi = params.alpha0_bounds
        bounds = sorted((lo * alpha0_init, hi * alpha0_init))
        self._alpha0_lo, self._alpha0_hi = bounds[0], bounds[1]
        a1_bounds = sorted((0.0, -hi * alpha0_init))  # a2/b0 = -a/b0 with 0 < a < 1
        self._alpha1_lo, self._alpha1_hi = a1_bounds[0], a1_bounds[1]
        self._beta_max = params.beta_max
        self._fmax = params.friction_max_volts

        self.theta = theta0
        self._project(self.theta)
        self.theta_initial = tuple(self.theta)

        g_y = (1.0 / (b0_init * b0_init)) if params.gamma_scaling else 1.0
        self._gamma = [g_y, g_y] + [1.0] * (self.n_params - 2)
        if params.epsilon0_volts is None:
            # ½·q·Σ|α̂_i(0)| of the paper form (α0, α1, α2 = 1, -a1, -a2 over b0): the worst
            # case effect of encoder quantisation on ε.
            self.epsilon0_volts = (0.5 * params.encoder_quantum_mm
                                   * (1.0 + abs(nom.a1) + abs(nom.a2)) / abs(b0_init))
        else:
            self.epsilon0_volts = params.epsilon0_volts
        self._c = params.c
        self._a = params.gain_a
        self._adapt = params.adapt
        self._dy_zero = params.v_zero_mm_s * params.sample_period_s
        self._wmax = params.w_max_volts
        self._ref = ReferenceModelState(params.reference, 0.0)

        names = ["r_mm", "x_mm", "y_mm", "e_mm", "u_volts", "sigma_volts", "w_volts",
                 "epsilon_volts"]
        names += [f"theta_{i}" for i in range(self.n_params)]
        names += ["f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts",
                  "ind_s", "ind_s1", "ind_p", "ind_q", "ind_p_star", "ind_q_star", "adapted"]
        self.telemetry_fields = tuple(names)
        self._initialised = False
        self._last: tuple[float, ...] = (NAN,) * 8 + (NAN,) * 7
        self.reset(0.0)
        self._initialised = False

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

    def in_projection_set(self, theta: tuple[float, ...] | list[float], tol: float = 1e-12
                          ) -> bool:
        """Whether θ lies in the projection set (for checks and tests)."""
        th = list(theta)
        self._project(th)
        return all(abs(a - b) <= tol * max(1.0, abs(a)) for a, b in zip(th, theta, strict=True))

    # ------------------------------------------------------------------ interface
    def reset(self, y_mm: float) -> None:
        self._ref.reset(y_mm)
        self._y1 = y_mm  # y(k-1)
        self._y2 = y_mm  # y(k-2)
        self._w1 = 0.0  # w(k-1)
        self._w2 = 0.0  # w(k-2)
        self._ind1: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # χ(k-1): at rest
        self._ind2: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # χ(k-2)
        self._since_reset = 0
        self._initialised = True

    def step(self, r_mm: float, y_mm: float) -> float:
        if not (math.isfinite(y_mm) and math.isfinite(r_mm)):
            raise ValueError(f"r_mm={r_mm!r}, y_mm={y_mm!r}: reference and measurement must be "
                             "finite (a NaN would poison the adapted parameters)")
        if not self._initialised:
            self.reset(y_mm)
        th = self.theta
        x_k, x_next = self._ref.advance(r_mm)
        dy = y_mm - self._y1
        s = 1.0 if -self._dy_zero <= dy <= self._dy_zero else 0.0
        s1 = 1.0 - s
        q = self._motion_sign(dy)
        q_star = q * s1

        # 3. estimator with the shifted regressor φ̄(k-1) and target w(k-1)
        eps = NAN
        adapted = 0.0
        if self._adapt and self._since_reset >= 2:
            ind1 = self._ind1
            ind2 = self._ind2
            phi = [self._estimator_increment(y_mm, x_k), self._y1 - self._y2, self._w2]
            phi += [ind1[i] for i in self._cur_idx]
            phi += [ind2[i] for i in self._del_idx]
            eps = self._w1 - sum(t * p for t, p in zip(th, phi, strict=True))
            eps0 = self.epsilon0_volts
            if eps > eps0 or eps < -eps0:
                if s == 1.0 and ind1[0] == 1.0:  # standstill: adapt friction terms only
                    phi[0] = phi[1] = phi[2] = 0.0
                gamma = self._gamma
                gphi = [g * p for g, p in zip(gamma, phi, strict=True)]
                denom = self._c + sum(g * p for g, p in zip(gphi, phi, strict=True))
                e_dz = eps - eps0 if eps > 0.0 else eps + eps0
                gain = self._a * e_dz / denom
                for i, gp in enumerate(gphi):
                    th[i] += gain * gp
                self._project(th)
                adapted = 1.0

        # 4. control: u from the linear and delayed part, then p, σ, w
        ind1 = self._ind1
        u = th[0] * (x_next - y_mm) + th[1] * dy + th[2] * self._w1
        d0 = self._del0
        for j, i in enumerate(self._del_idx):
            u += th[d0 + j] * ind1[i]
        p = self._break_away_sign(u, dy)
        ind = (s, p * s, s1, q_star)
        sigma = 0.0
        c0 = self._cur0
        for j, i in enumerate(self._cur_idx):
            sigma += th[c0 + j] * ind[i]
        w_unsat = u + sigma
        wmax = self._wmax
        w = wmax if w_unsat > wmax else (-wmax if w_unsat < -wmax else w_unsat)

        # 5. store the applied command and the history
        self._y2 = self._y1
        self._y1 = y_mm
        self._w2 = self._w1
        self._w1 = self._stored_command(w, w_unsat)
        self._ind2 = self._ind1
        self._ind1 = ind
        self._since_reset += 1
        self._last = (r_mm, x_k, y_mm, x_k - y_mm, u, sigma, w, eps,
                      s, s1, p, q, p * s, q_star, adapted)
        return w

    def friction_estimates(self) -> tuple[float, float, float, float]:
        """(f̂_s+, f̂_s-, f̂_c+, f̂_c-) in V read off θ̂ (derivation §5); NaN where not modelled.

        Nothing here divides by α̂0: the friction terms are volts already.
        """
        th = self.theta
        cur = dict(zip(self.cur_columns, th[self._cur0:self._del0], strict=True))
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

    def telemetry(self) -> tuple[float, ...]:
        last = self._last
        return (*last[:8], *(float(t) for t in self.theta), *self.friction_estimates(),
                *last[8:])


def theta_star(params: ControllerParams, a1: float, a2: float, b0: float, b1: float,
               f_s_pos: float, f_s_neg: float, f_c_pos: float, f_c_neg: float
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
