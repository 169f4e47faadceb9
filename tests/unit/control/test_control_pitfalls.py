"""Regression tests for every pitfall of the derivation (§3-§8).

Each pitfall has a *check* that the correct controller passes, and a test-local subclass that
builds the wrong variant, for which the same check must fail: the check really detects it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from control_sim import QUANTUM_MM, frozen_at_truth, params, run, true_theta

from hydrod.control.mrac import MracController
from hydrod.control.params import Adaptation, RestGuard
from hydrod.paper.experiments import Trace, rms

# ------------------------------------------------------------------ wrong variants


class BreakAwayFromVelocity(MracController):
    """Wrong: p(k) from the sign of the velocity instead of the desired force u(k)."""

    def _break_away_sign(self, u_volts: float, dy_mm: float) -> float:
        return 1.0 if dy_mm < 0.0 else 0.0


class MotionSignInverted(MracController):
    """Wrong: q(k) = 1 for positive velocity (Coulomb compensation in the wrong direction)."""

    def _motion_sign(self, dy_mm: float) -> float:
        return 1.0 if dy_mm > 0.0 else 0.0


class ControlRegressorInEstimator(MracController):
    """Wrong: no d = 1 index shift; the estimator uses φ(k-1) with x(k) in place of y(k)."""

    def _estimator_increment(self, y_mm: float, x_mm: float) -> float:
        return x_mm - self._y1


class UnsaturatedFeedback(MracController):
    """Wrong: the unsaturated u + σ is stored as w(k-1) instead of the applied command."""

    def _stored_command(self, w_applied: float, w_unsaturated: float) -> float:
        return w_unsaturated


class RedundantColumn(MracController):
    """Wrong: the paper's apparent 12-vector keeps s1(k-1) (11 entries in increment form);
    friction read off the paper way (f̂_s+ = θ_s, f̂_c+ = θ_s1)."""

    def _columns(self, mode: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return ("s", "p_star", "s1", "q_star"), ("s", "p_star", "s1", "q_star")

    def friction_estimates(self) -> tuple[float, float, float, float]:
        th = self.theta
        return th[3], -th[4] - th[3], th[5], -th[6] - th[5]


class FrictionDividedByAlpha0(MracController):
    """Wrong: friction read off as θ̂/α̂0, as if friction entered through b0 like the output."""

    def friction_estimates(self) -> tuple[float, float, float, float]:
        a0 = self.theta[0]
        return tuple(f / a0 for f in super().friction_estimates())  # type: ignore[return-value]


class NoAlpha0Projection(MracController):
    """Wrong: α̂0 is not kept in [lo, hi]·α̂0(0) (it may cross zero, where e = .../α̂0 blows up)."""

    def _clip_alpha0(self, alpha0: float) -> float:
        return alpha0


# ------------------------------------------------------------------ checks


def check_frozen_truth_tracks(cls: type[MracController]) -> None:
    """With θ̂ = θ*, the tracking error stays at the encoder quantum level."""
    trace = run(cls(frozen_at_truth("both")))
    assert rms(trace.e_mm) <= 1.5 * QUANTUM_MM


def check_adaptation_moves_and_tracks(cls: type[MracController]) -> None:
    """Starting 40 % off, the parameters move and the second-half RMS error is small."""
    c = cls(params("both"))
    trace = run(c)
    moved = max(abs(a - b) for a, b in zip(c.theta, c.theta_initial, strict=True))
    assert moved > 0.1
    assert rms(trace.e_mm[600:]) <= 0.03


def check_bounded_under_saturation(cls: type[MracController]) -> None:
    """With the valve limited to 5 V the loop stays bounded and tracks (RMS well under 1 mm)."""
    trace = run(cls(params("both", w_max_volts=5.0)))
    assert rms(trace.e_mm) <= 0.5


def shifted_regressors(c: MracController, trace: Trace) -> np.ndarray:
    """The φ̄(k-1) rows the estimator saw, rebuilt from the logged samples."""
    y = np.array(trace.y_meas_mm)
    w = np.array(trace.w_volts)
    ind = {n: np.array(trace.column(f"ind_{n}")) for n in ("s", "p_star", "s1", "q_star")}
    rows = []
    for k in range(2, len(y)):
        row = [y[k] - y[k - 1], y[k - 1] - y[k - 2], w[k - 2]]
        row += [ind[n][k - 1] for n in c.cur_columns]
        row += [ind[n][k - 2] for n in c.del_columns]
        rows.append(row)
    return np.array(rows)


def check_parameters_identifiable(cls: type[MracController]) -> None:
    """The regressors of a square-wave run span every parameter direction (full-rank Gram)."""
    c = cls(params("both"))
    phi = shifted_regressors(c, run(c, n=1200))
    assert np.linalg.matrix_rank(phi.T @ phi) == c.n_params


def check_friction_estimates_converge(cls: type[MracController]) -> None:
    """After 600 s every friction estimate is within 25 % of the true value."""
    c = cls(params("both"))
    run(c, n=6000)
    for est, true in zip(c.friction_estimates(), (1.0, 0.6, 0.5, 0.3), strict=True):
        assert abs(est - true) <= 0.25 * true


def check_friction_read_off(cls: type[MracController]) -> None:
    """At θ* the read-off gives the true friction, whatever α̂0 is (volts need no scaling)."""
    star = list(true_theta("both"))
    for alpha0_factor in (1.0, 0.5, 2.0):
        th = star.copy()
        th[0] *= alpha0_factor
        c = cls(
            params(
                "both", initial_theta=tuple(th), adaptation=Adaptation(alpha0_bounds=(0.1, 10.0))
            )
        )
        assert c.friction_estimates() == pytest.approx((1.0, 0.6, 0.5, 0.3))


def check_alpha0_kept_away_from_zero(cls: type[MracController]) -> None:
    """Even started with the wrong sign, α̂0 is in [lo, hi]·α̂0(0) at every sample."""
    base = MracController(params("both"))
    th = list(base.theta_initial)
    th[0] = -th[0]
    c = cls(params("both", initial_theta=tuple(th)))
    alpha0 = c.theta[0]
    trace = run(c, n=300)
    alpha0_trace = [alpha0, *trace.column("theta_0")]
    lo = base.params.adaptation.alpha0_bounds[0] * base.theta_initial[0]
    assert min(alpha0_trace) >= lo - 1e-12


# ------------------------------------------------------------------ the tests


def test_indicator_p_uses_the_sign_of_the_desired_force() -> None:
    """§4: p(k) picks the break-away direction from sign(u); from the velocity's sign it never
    compensates f_s- when starting from rest (velocity 0 -> p = 0)."""
    check_frozen_truth_tracks(MracController)
    check_adaptation_moves_and_tracks(MracController)
    with pytest.raises(AssertionError):
        check_frozen_truth_tracks(BreakAwayFromVelocity)
    with pytest.raises(AssertionError):
        check_adaptation_moves_and_tracks(BreakAwayFromVelocity)


def test_indicator_q_is_one_for_negative_velocity() -> None:
    """§3: q(k) = 1 for v < 0; inverted, Coulomb compensation pushes the wrong way."""
    with pytest.raises(AssertionError):
        check_frozen_truth_tracks(MotionSignInverted)
    with pytest.raises(AssertionError):
        check_adaptation_moves_and_tracks(MotionSignInverted)


def test_estimator_uses_the_shifted_regressor_with_measured_y() -> None:
    """§6: with x(k) in place of y(k) the input error is identically 0 and θ̂ never moves."""
    with pytest.raises(AssertionError):
        check_adaptation_moves_and_tracks(ControlRegressorInEstimator)
    c = ControlRegressorInEstimator(params("both"))
    trace = run(c, n=300)
    eps = [v for v in trace.column("epsilon_volts") if v == v]
    assert max(abs(v) for v in eps) < 1e-9
    assert tuple(c.theta) == c.theta_initial


def test_the_applied_saturated_command_is_fed_back() -> None:
    """§8: storing the unsaturated value as w(k-1) makes the loop diverge at |w| <= 5 V."""
    check_bounded_under_saturation(MracController)
    with pytest.raises(AssertionError):
        check_bounded_under_saturation(UnsaturatedFeedback)


def test_no_redundant_friction_column() -> None:
    """§5: s + s1 = 1 makes s(k), s1(k), s(k-1), s1(k-1) dependent. With the redundant column
    one direction is unidentifiable: the Gram matrix is singular, θ̂ never moves along the null
    direction (its component stays at the 40 %-off initial value) and the friction read-off
    stays biased. (The exact null direction is shown in the paper's scheme, rest_guard=False,
    where every applied row has s + s1 = 1; the rest hold's all-zero rows make it only weakly
    visible, and those rows are not adapted on.)"""
    check_parameters_identifiable(MracController)
    with pytest.raises(AssertionError):
        check_parameters_identifiable(RedundantColumn)

    wrong = RedundantColumn(params("both", rest_guard=RestGuard(enabled=False)))
    trace = run(wrong, n=1200)
    null = [
        row_s + row_s1 - row_ds - row_ds1
        for row_s, row_s1, row_ds, row_ds1 in zip(
            trace.column("theta_3"),
            trace.column("theta_5"),
            trace.column("theta_7"),
            trace.column("theta_9"),
            strict=True,
        )
    ]
    th0 = wrong.theta_initial
    assert max(null) - min(null) < 1e-12
    assert null[0] == pytest.approx(th0[3] + th0[5] - th0[7] - th0[9])


@pytest.mark.slow
def test_friction_estimates_converge_without_the_redundant_column() -> None:
    """The identifiable 10-parameter form gets every friction value within 25 % in 600 s;
    the 11-parameter form keeps f̂_c+ biased by its unmovable direction."""
    check_friction_estimates_converge(MracController)
    wrong = RedundantColumn(params("both"))
    run(wrong, n=6000)
    right = MracController(params("both"))
    run(right, n=6000)
    assert abs(right.friction_estimates()[2] - 0.5) < abs(wrong.friction_estimates()[2] - 0.5)


def test_friction_is_read_off_without_dividing_by_alpha0() -> None:
    """§5: the friction parameters are volts already; dividing by α̂0 gives wrong values."""
    check_friction_read_off(MracController)
    with pytest.raises(AssertionError):
        check_friction_read_off(FrictionDividedByAlpha0)


def test_alpha0_stays_bounded_away_from_zero_with_the_right_sign() -> None:
    """§6: e(k+1) = (Δθ̂ᵀφ̄ - η)/α̂0 needs α̂0 away from 0; the projection enforces it even from
    a wrong-signed start, and without it the first period tracks far worse."""
    check_alpha0_kept_away_from_zero(MracController)
    with pytest.raises(AssertionError):
        check_alpha0_kept_away_from_zero(NoAlpha0Projection)
    base = MracController(params("both"))
    th = list(base.theta_initial)
    th[0] = -th[0]
    p = params("both", initial_theta=tuple(th))
    good = rms(run(MracController(p), n=300).e_mm)
    bad = rms(run(NoAlpha0Projection(p), n=300).e_mm)
    assert bad > 1.5 * good


def test_velocity_zero_threshold_comes_from_the_config() -> None:
    """§8: s(k) = [|Δy_m| <= v_zero·T]; a threshold 5x too large costs tracking accuracy."""
    right = rms(run(MracController(params("both")), n=1200).e_mm[600:])
    five_times = Adaptation(velocity_zero_counts=50)
    too_large = rms(run(MracController(params("both", adaptation=five_times)), n=1200).e_mm[600:])
    assert too_large > 2.0 * right


def test_wrong_variants_are_really_different_controllers() -> None:
    """Sanity of the harness: the subclasses change behaviour, the base checks are not vacuous."""
    p = params("both")
    ref = run(MracController(p), n=200).w_volts
    for cls in (BreakAwayFromVelocity, MotionSignInverted, ControlRegressorInEstimator):
        assert run(cls(p), n=200).w_volts != ref
    p5 = replace(p, w_max_volts=5.0)
    assert run(UnsaturatedFeedback(p5), n=200).w_volts != run(MracController(p5), n=200).w_volts
