"""Specification of the least-squares fits behind Table 1 and Fig. 8b."""

from __future__ import annotations

import numpy as np
import pytest

from hydrod.identify.experiments import prbs
from hydrod.identify.fit import FitError, fit_arx_friction, fit_line, moving_rows


def simulate_arx(
    a: float, b0: float, b1: float, fc_pos: float, fc_neg: float, w: list[float]
) -> list[float]:
    """The moving-regime model itself: D(k+1) = a D(k) + b0 m(k) + b1 m(k−1), m = w − f(D)."""
    y = [100.0, 100.0]
    d = 0.0
    m_prev = 0.0
    for wk in w[1:]:
        f = fc_pos if d > 0 else (-fc_neg if d < 0 else 0.0)
        m = wk - f
        d = a * d + b0 * m + b1 * m_prev
        m_prev = m
        y.append(y[-1] + d)
    return y


def legs_command(n_legs: int, leg: int, level: float, dither: float) -> list[float]:
    bits = prbs(n_legs * leg)
    w = []
    for i in range(n_legs * leg):
        sign = 1 if (i // leg) % 2 == 0 else -1
        w.append(sign * level + dither * bits[i])
    return w


def test_recovers_the_model_and_coulomb_friction_exactly_from_moving_data() -> None:
    """On data from the model itself the fit is exact, per direction and in the mean."""
    a, b0, b1 = 0.9685, 0.2174, 0.0049
    w = legs_command(8, 40, 1.5, 0.4)
    y = simulate_arx(a, b0, b1, 0.5, 0.3, w)
    fit = fit_arx_friction(y, w[: len(y) - 1], threshold_mm=0.011)
    for d in (fit.pos, fit.neg):
        assert d.a == pytest.approx(a, abs=1e-9)
        assert d.b0 == pytest.approx(b0, abs=1e-9)
        assert d.b1 == pytest.approx(b1, abs=1e-9)
    assert fit.f_c_pos_volts == pytest.approx(0.5, abs=1e-9)
    assert fit.f_c_neg_volts == pytest.approx(0.3, abs=1e-9)
    assert fit.a1 + fit.a2 == pytest.approx(1.0)
    assert fit.a1_free + fit.a2_free == pytest.approx(1.0, abs=1e-6)
    assert fit.residual_rms_mm < 1e-9


def test_rows_exclude_standstill_and_reversals() -> None:
    """Only rows moving the same way in k−1 and k, and moving in k+1, are used."""
    # D(j) = y(j) − y(j−1): 0, 0, +1, +1, +1, 0, −1, −1, −1
    y = [0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 3.0, 2.0, 1.0, 0.0]
    assert moving_rows(y, threshold_mm=0.5) == [4, 8]  # row k uses D(k−1), D(k), D(k+1)
    # A reversal without a standstill in between: D = +1, +1, −1, −1, −1
    y_rev = [0.0, 1.0, 2.0, 1.0, 0.0, -1.0]
    assert moving_rows(y_rev, threshold_mm=0.5) == [2, 4]  # not k=3: D(2) > 0 > D(3)


def test_a_record_without_motion_in_both_directions_is_refused() -> None:
    """The fit needs moving samples both ways; the error says what is missing."""
    w = [1.5] * 100
    y = simulate_arx(0.9, 0.2, 0.01, 0.5, 0.3, w)
    with pytest.raises(FitError, match="retracting"):
        fit_arx_friction(y, w[: len(y) - 1], threshold_mm=0.011)


def test_length_mismatch_is_refused() -> None:
    with pytest.raises(FitError, match="len"):
        fit_arx_friction([0.0, 1.0, 2.0], [1.0, 1.0, 1.0], 0.01)


def test_line_fit() -> None:
    x = list(np.linspace(0, 10, 11))
    line = fit_line(x, [2.0 * v + 3.0 for v in x])
    assert (line.slope, line.intercept) == pytest.approx((2.0, 3.0))
    with pytest.raises(FitError, match="distinct"):
        fit_line([1.0, 1.0], [2.0, 3.0])
