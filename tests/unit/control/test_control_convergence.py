"""Specification: the adaptive parameters settle, and stay bounded over 10,000 s with noise."""

from __future__ import annotations

import math

import pytest
from control_sim import params, run

from hydrod.control.mrac import MracController
from hydrod.paper.experiments import rms

FRICTION_NAMES = ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")
TRUE_FRICTION = (1.0, 0.6, 0.5, 0.3)


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
def test_parameters_settle_within_240_s(mass: str) -> None:
    """Started 40 % off, after 12 square-wave periods the net change over the last period
    (20 s) is < 5 % for α̂0 and a2/b0 and < 0.1 V for every friction estimate (10 % of f_s+)."""
    c = MracController(params("both", mass))
    trace = run(c, mass=mass, n=2400)
    back = 200
    for i in (0, 1):
        col = trace.column(f"theta_{i}")
        assert abs(col[-1] - col[-1 - back]) < 0.05 * abs(col[-1])
    for name in FRICTION_NAMES:
        col = trace.column(name)
        assert abs(col[-1] - col[-1 - back]) < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
def test_bounded_over_10000_s_with_measurement_noise(mass: str) -> None:
    """10,000 s (100,000 samples) with 1 µm RMS Gaussian noise on top of the 1 µm encoder: θ̂
    stays in its projection set at every sample, nothing is NaN, |w| <= w_max, the tracking
    error stays small and the friction estimates stay positive and below twice the truth.
    (Noise beyond the adaptation dead zone does bias them: with this seed f̂_s- ends ~40 % low.)"""
    c = MracController(params("both", mass))
    trace = run(c, mass=mass, n=100_000, noise_mm=0.001, seed=7)
    n_theta = c.n_params
    first_theta = c.telemetry_fields.index("theta_0")
    for k, row in enumerate(trace.telemetry):
        if k >= 2:
            assert not any(math.isnan(v) for v in row)
        assert c.in_projection_set(row[first_theta : first_theta + n_theta], tol=1e-9)
    assert max(abs(w) for w in trace.w_volts) <= c.params.w_max_volts
    e = trace.e_mm
    amplitude = {"15kg": 20.0, "1.5kg": 2.0}[mass]
    assert max(abs(v) for v in e[50_000:]) < 0.05 * amplitude
    assert rms(e[-10_000:]) < 0.005 * amplitude
    for est, true in zip(c.friction_estimates(), TRUE_FRICTION, strict=True):
        assert 0.0 < est < 2.0 * true
