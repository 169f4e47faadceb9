"""Specification of the nominal model derived from the `hydraulic` plant (linearise.py).

K and τ are checked against the nonlinear plant's own simulated responses, the ZOH against
eq. 1-2 of the derivation, and the valve-referred friction against closed forms.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path

import pytest

from sim_target.plants.hydraulic import HydraulicParams, HydraulicPlant, HydraulicState
from sim_target.plants.linearise import (
    DEFAULT_W_OP_VOLTS,
    friction_in_volts,
    linearise,
    report,
    steady_state,
    zoh,
)

REPO = Path(__file__).resolve().parents[3]
H = 1.0e-4


def frictionless(p: HydraulicParams) -> HydraulicParams:
    return replace(
        p,
        static_friction_extend_n=0.0,
        static_friction_retract_n=0.0,
        coulomb_friction_extend_n=0.0,
        coulomb_friction_retract_n=0.0,
        viscous_friction_extend_n_s_per_m=0.0,
        viscous_friction_retract_n_s_per_m=0.0,
    )


def settled(plant: HydraulicPlant, w_volts: float, y0_mm: float) -> HydraulicState:
    s = plant.initial_state(y0_mm)
    for _ in range(4):
        s = plant.step(s, w_volts, 0.1)
    return s


def test_zoh_is_the_exact_discretisation_of_eq_1() -> None:
    """a1 + a2 = 1 (the integrator), a = e^(−T/τ), b0 + b1 = K·T·(1 − a); the derivation's
    15 kg numbers (τ = 3.12 s, T = 0.1 s) give a = 0.9685."""
    a1, a2, b0, b1 = zoh(70.6, 3.12, 0.1)
    assert a1 + a2 == pytest.approx(1.0, abs=1e-15)
    assert -a2 == pytest.approx(0.9685, abs=1e-4)
    assert b0 + b1 == pytest.approx(70.6 * 0.1 * (1 + a2), rel=1e-12)
    assert b1 / b0 == pytest.approx(0.989, abs=1e-3)  # §1: "b1/b0 required by exact ZOH"
    with pytest.raises(ValueError, match="tau_s"):
        zoh(1.0, 0.0, 0.1)


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_gain_k_is_the_slope_of_the_simulated_steady_velocity(mass: str, sign: float) -> None:
    """K (mm/s per V) equals d v_ss/d w of the nonlinear plant at the operating point, measured
    by simulating ±0.05 V around it (to 1e-3: the curve is slightly concave)."""
    p = HydraulicParams.preset(mass)
    plant = HydraulicPlant(p)
    w = sign * DEFAULT_W_OP_VOLTS
    y0 = 60.0 if sign > 0 else 140.0
    v_hi = settled(plant, w + 0.05, y0).v_m_s
    v_lo = settled(plant, w - 0.05, y0).v_m_s
    lm = linearise(p, w)
    assert lm.K_mm_per_s_per_volt == pytest.approx((v_hi - v_lo) / 0.1 * 1e3, rel=1e-3)
    assert steady_state(p, w).v_m_s == pytest.approx(settled(plant, w, y0).v_m_s, rel=1e-5)


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
def test_tau_is_the_first_moment_of_the_simulated_velocity_step_response(mass: str) -> None:
    """τ = −H'(0)/H(0) is the area between the unit step response of v and its final value:
    ∫(1 − Δv(t)/Δv(∞)) dt. Simulated with a +0.02 V step from the steady operating point."""
    p = HydraulicParams.preset(mass)
    plant = HydraulicPlant(p)
    w = DEFAULT_W_OP_VOLTS
    s = settled(plant, w, 60.0)
    v0 = s.v_m_s
    speeds = []
    for _ in range(1000):  # 0.1 s, > 25 τ
        s = plant.step(s, w + 0.02, H)
        speeds.append(s.v_m_s - v0)
    dv_end = speeds[-1]
    area_s = sum(1.0 - dv / dv_end for dv in speeds) * H
    lm = linearise(p, w)
    assert lm.tau_s == pytest.approx(area_s, rel=0.03)
    # the spool's own lag 2ζ/ω_v dominates: the valve-controlled cylinder is stiff
    spool_lag_s = 2 * p.spool_damping_ratio / (2 * math.pi * p.spool_natural_freq_hz)
    assert spool_lag_s < lm.tau_s < 1.2 * spool_lag_s
    assert (lm.a1, lm.a2, lm.b0, lm.b1) == zoh(lm.K_mm_per_s_per_volt, lm.tau_s, 0.1)


def test_friction_in_volts_without_friction_is_the_valve_overlap() -> None:
    """No friction: v_ss is exactly proportional to the opening (u − o), so the affine model's
    offset f_c± is the overlap o·10 V; the rod breaks away as soon as the spool's overshoot
    (1 + e^(−πζ/sqrt(1−ζ²))) of the step reaches the overlap, so f_s± = o·10 V / overshoot."""
    p = frictionless(HydraulicParams())
    fv = friction_in_volts(p)
    edge_pos = p.overlap_extend_frac * p.rated_input_volts
    edge_neg = p.overlap_retract_frac * p.rated_input_volts
    z = p.spool_damping_ratio
    overshoot = 1.0 + math.exp(-math.pi * z / math.sqrt(1 - z * z))
    assert fv.f_c_pos_volts == pytest.approx(edge_pos, abs=1e-6)
    assert fv.f_c_neg_volts == pytest.approx(edge_neg, abs=1e-6)
    assert fv.f_s_pos_volts == pytest.approx(edge_pos / overshoot, rel=2e-3)
    assert fv.f_s_neg_volts == pytest.approx(edge_neg / overshoot, rel=2e-3)


def test_friction_in_volts_with_friction_brackets_the_break_away() -> None:
    """With seal friction, break-away needs pressure build-up beyond the overlap: f_s± lies
    above the frictionless value, 1 mV less does not move the rod within one sample and 1 mV
    more does."""
    p = HydraulicParams()
    plant = HydraulicPlant(p)
    fv = friction_in_volts(p)
    free = friction_in_volts(frictionless(p))
    assert fv.f_s_pos_volts > free.f_s_pos_volts
    assert fv.f_s_neg_volts > free.f_s_neg_volts
    s0 = plant.initial_state(100.0)
    for sign, fs in ((1.0, fv.f_s_pos_volts), (-1.0, fv.f_s_neg_volts)):
        assert plant.step(s0, sign * (fs - 1e-3), 0.1).x_m == s0.x_m
        assert plant.step(s0, sign * (fs + 1e-3), 0.1).x_m != s0.x_m


def test_plants_md_shows_the_numbers_this_code_computes() -> None:
    """PLANTS.md pastes report() verbatim; regenerate it with
    `python -m sim_target.plants.linearise` when the model or its defaults change."""
    text = (REPO / "sim_target" / "PLANTS.md").read_text(encoding="utf-8")
    assert report() in text


def test_plants_md_documents_every_parameter_with_its_default() -> None:
    """Each HydraulicParams field has a row `| `name` | default | unit | meaning |`."""
    text = (REPO / "sim_target" / "PLANTS.md").read_text(encoding="utf-8")
    for f in fields(HydraulicParams):
        assert f"| `{f.name}` | {f.default!r} |" in text, f.name
