"""Specification of a run's figures of merit (hydrod/sweep/metrics.py) on made-up traces."""

from __future__ import annotations

import math

import pytest

from hydrod.sweep.metrics import compute_metrics, holds_of

Q = 0.001
T = 0.1


def trace(r: list[float], y: list[float], w: list[float] | None = None) -> dict[str, list[float]]:
    e = [a - b for a, b in zip(r, y, strict=True)]
    return {"r_mm": r, "y_mm": y, "e_mm": e, "w_volts": w or [0.0] * len(r)}


def test_holds_are_stretches_of_constant_reference_of_at_least_two_seconds() -> None:
    r = [0.0] * 30 + [1.0] * 19 + [2.0] * 20 + [float(k) for k in range(10)]
    assert holds_of(r, T) == [(0, 29), (49, 68)]


def test_steady_state_and_settling_per_hold() -> None:
    """Hold 1: 5 counts off until sample 12, then 1 count: settles at 1.2 s, 1 count left.
    Hold 2: 3 counts off at its end: unsettled (beyond 2 counts), 3 counts left."""
    r = [10.0] * 30 + [20.0] * 30
    y = [10.0 - 5 * Q] * 12 + [10.0 - Q] * 18 + [20.0 - 3 * Q] * 30
    m = compute_metrics(trace(r, y), T, Q, 10.0, 60)
    assert m.holds == 2 and m.holds_within_1_count == 1
    assert m.steady_state_max_counts == 3.0 and m.steady_state_mean_counts == 2.0
    assert m.settle_median_s == pytest.approx(1.2) and m.unsettled_holds == 1
    assert m.rms_e_second_half_mm == pytest.approx(3 * Q)
    assert m.max_abs_e_mm == pytest.approx(5 * Q) and not m.diverged


def test_saturation_and_persistent_saturation_in_the_second_half_is_divergence() -> None:
    r = [0.0] * 100
    w_short = [10.0 if 60 <= k < 70 else 0.0 for k in range(100)]
    w_long = [10.0 if 60 <= k < 85 else -3.0 for k in range(100)]
    short = compute_metrics(trace(r, r, w_short), T, Q, 10.0, 100)
    long = compute_metrics(trace(r, r, w_long), T, Q, 10.0, 100)
    assert short.saturation_count == 10 and not short.diverged
    assert long.longest_saturation_second_half_s == pytest.approx(2.5)
    assert long.diverged and "saturated" in long.divergence


def test_theta_growth_nan_a_fault_and_a_short_run_are_divergence() -> None:
    r = [0.0] * 40
    grown = compute_metrics(
        trace(r, r), T, Q, 10.0, 40, theta_half=(1.0, -2.0), theta_end=(1.0, -5.0)
    )
    assert grown.theta_growth == 2.5 and "theta growth" in grown.divergence
    steady = compute_metrics(
        trace(r, r), T, Q, 10.0, 40, theta_half=(1.0, -2.0), theta_end=(1.1, -2.1)
    )
    assert not steady.diverged
    nan = compute_metrics(trace(r, [0.0] * 39 + [math.nan]), T, Q, 10.0, 40)
    assert "non-finite" in nan.divergence
    faulted = compute_metrics(trace(r[:20], r[:20]), T, Q, 10.0, 40, fault="SOFT_LIMIT: y")
    assert faulted.diverged and faulted.cycles == 20 and "SOFT_LIMIT" in faulted.divergence
