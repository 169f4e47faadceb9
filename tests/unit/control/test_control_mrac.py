"""Specification of the MRAC: structure, initialisation, telemetry, and tracking with θ̂ = θ*."""

from __future__ import annotations

import math

import pytest
from control_sim import QUANTUM_MM, frozen_at_truth, params, run, true_theta

from hydrod.control import MracController, make_controller
from hydrod.control.params import Adaptation
from hydrod.paper.experiments import rms


@pytest.mark.parametrize(
    ("mode", "length"), [("none", 3), ("static", 7), ("coulomb", 7), ("both", 10)]
)
def test_parameter_vector_lengths_follow_the_increment_form_without_redundant_column(
    mode: str, length: int
) -> None:
    """3 linear parameters (α0, a2/b0, -b1/b0) plus the friction columns of derivation §5."""
    c = MracController(params(mode))
    assert c.n_params == length
    assert len(c.theta) == length
    assert sum(f.startswith("theta_") for f in c.telemetry_fields) == length


def test_theta_star_for_15kg_matches_the_derivation() -> None:
    """The derivation's 15 kg θ* for "both", in increment form (α1 + α2 of the paper form
    becomes a2/b0; the paper-form entries are α0 = 4.5998, α2 = 4.4549, α3 = -0.0225)."""
    expected = [4.5998, -4.4549, -0.0225, 1.0113, -1.6, 0.5113, -0.8, 0.0113, -0.0361, -0.0180]
    assert true_theta("both") == pytest.approx(expected, abs=1e-4)


def test_initial_estimates_start_40_percent_off() -> None:
    """b0, b1 1.4x too large (α̂0(0) = α0*/1.4, same β); friction at 0.6x the measured values."""
    c = MracController(params("both"))
    star = true_theta("both")
    assert c.theta[0] == pytest.approx(star[0] / 1.4)
    assert c.theta[2] == pytest.approx(star[2])
    f_sp, f_sn, f_cp, f_cn = c.friction_estimates()
    assert (f_sp, f_sn, f_cp, f_cn) == pytest.approx((0.6, 0.36, 0.3, 0.18))


@pytest.mark.parametrize("mode", ["static", "coulomb", "both"])
def test_friction_read_off_at_theta_star_gives_the_true_friction(mode: str) -> None:
    """f̂ read off θ* are the plant's f_s± / f_c± (NaN for the kind the mode does not model)."""
    c = MracController(frozen_at_truth(mode))
    expected = {
        "static": (1.0, 0.6, math.nan, math.nan),
        "coulomb": (math.nan, math.nan, 0.5, 0.3),
        "both": (1.0, 0.6, 0.5, 0.3),
    }[mode]
    assert c.friction_estimates() == pytest.approx(expected, nan_ok=True)


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
def test_with_theta_star_frozen_the_table1_plant_tracks_the_reference_model(mass: str) -> None:
    """θ̂ = θ*, no adaptation: y(k+1) = x(k+1) whenever the plant is outside the dead band, so
    the RMS tracking error over the 120 s square-wave test is at the encoder quantum level
    (the derivation's reference simulation: 1.2 µm for a 1 µm quantum)."""
    trace = run(make_controller(frozen_at_truth("both", mass)), mass=mass)
    e = trace.e_mm
    assert rms(e) <= 1.5 * QUANTUM_MM
    assert max(abs(v) for v in e) <= 10 * QUANTUM_MM
    assert set(trace.column("adapted")) == {0.0}


def test_telemetry_names_are_the_agreed_flat_names_and_values_match_them() -> None:
    """The MCAP schema: fixed names (y is the loop's measurement, not repeated); one float per
    name, bools as 0/1, NaN where n/a."""
    c = MracController(params("both"))
    assert c.telemetry_fields == (
        "r_mm",
        "x_mm",
        "e_mm",
        "u_volts",
        "sigma_volts",
        "w_volts",
        "epsilon_volts",
        *(f"theta_{i}" for i in range(10)),
        "f_s_pos_volts",
        "f_s_neg_volts",
        "f_c_pos_volts",
        "f_c_neg_volts",
        "ind_s",
        "ind_s1",
        "ind_p",
        "ind_q",
        "ind_p_star",
        "ind_q_star",
        "adapted",
        "rest_hold",
    )
    trace = run(c, n=300)
    for row in trace.telemetry:
        assert len(row) == len(c.telemetry_fields)
        assert all(isinstance(v, float) for v in row)
    tel = dict(zip(c.telemetry_fields, trace.telemetry[150], strict=True))
    assert tel["e_mm"] == pytest.approx(tel["x_mm"] - trace.y_meas_mm[150])
    assert tel["w_volts"] == pytest.approx(tel["u_volts"] + tel["sigma_volts"])
    assert tel["ind_s"] + tel["ind_s1"] == 1.0
    assert tel["ind_p_star"] == tel["ind_p"] * tel["ind_s"]
    assert tel["ind_q_star"] == tel["ind_q"] * tel["ind_s1"]
    # modes without a friction kind report NaN estimates:
    none = MracController(params("none"))
    run(none, n=5)
    tel_none = none.telemetry_values()
    assert all(math.isnan(tel_none[f"f_{k}_volts"]) for k in ("s_pos", "s_neg", "c_pos", "c_neg"))


def test_same_inputs_give_bit_identical_outputs() -> None:
    """Pure and deterministic: two controllers fed the same samples agree exactly."""
    a = run(MracController(params("both")), n=600)
    b = run(MracController(params("both")), n=600)
    assert a.telemetry == b.telemetry


def test_reset_restarts_the_dynamics_but_keeps_what_was_learnt() -> None:
    """After a fault/hold, reset(y) re-initialises the reference model and the history at y,
    keeps θ̂, and does not adapt on the first two samples (no valid φ̄ yet)."""
    c = MracController(params("both"))
    run(c, n=400)
    learnt = list(c.theta)
    c.reset(61.0)
    assert c.theta == learnt
    c.step(61.0, 61.0)
    tel = c.telemetry_values()
    assert tel["x_mm"] == 61.0 and tel["e_mm"] == 0.0 and tel["adapted"] == 0.0
    assert math.isnan(tel["epsilon_volts"])
    assert c.theta == learnt


def test_first_step_without_reset_starts_at_rest_at_the_measurement() -> None:
    """A never-reset controller takes the first measurement as its resting position."""
    c = MracController(params("both"))
    c.step(30.0, 30.0)
    assert c.telemetry_values()["x_mm"] == 30.0


def test_applied_command_never_exceeds_the_valve_range() -> None:
    """|w| <= w_max, and a 2 V limit is respected while the loop still works."""
    c = MracController(params("both", w_max_volts=2.0))
    trace = run(c, n=600)
    assert max(abs(w) for w in trace.w_volts) <= 2.0
    assert max(abs(w) for w in trace.w_volts) == 2.0  # the limit was actually reached


def test_adaptation_dead_zone_defaults_to_the_quantisation_effect_on_epsilon() -> None:
    """ε0 = ½·q·Σ|α̂_i(0)|: 0.006 V for 15 kg and 0.055 V for 1.5 kg (derivation §8)."""
    assert MracController(params("both", "15kg")).epsilon0_volts == pytest.approx(0.0065, abs=5e-4)
    assert MracController(params("both", "1.5kg")).epsilon0_volts == pytest.approx(0.055, abs=2e-3)
    fixed = Adaptation(epsilon0_volts=0.02)
    assert MracController(params("both", adaptation=fixed)).epsilon0_volts == 0.02


def test_standstill_adapts_only_the_friction_terms() -> None:
    """Held inside the dead band (no motion for two samples), the linear part stays frozen while
    the static friction estimate creeps up towards break-away."""
    c = MracController(params("both"))
    c.reset(50.0)
    theta_before = None
    for k in range(60):
        c.step(50.05, 50.0)  # a tiny request the (under-compensated) valve cannot break free
        if k == 3:
            theta_before = list(c.theta)
    assert theta_before is not None
    assert c.theta[:3] == theta_before[:3]
    assert c.theta[3] > theta_before[3]  # the current s coefficient (≈ f̂_s+) grew


@pytest.mark.parametrize("mode", ["pid", "both"])
def test_non_finite_inputs_are_refused_before_they_reach_the_parameters(mode: str) -> None:
    """A NaN measurement raises a ValueError naming it; θ̂ is untouched."""
    c = make_controller(params(mode))
    c.step(50.0, 50.0)
    before = list(getattr(c, "theta", []))
    with pytest.raises(ValueError, match="y_mm=nan"):
        c.step(50.0, math.nan)
    with pytest.raises(ValueError, match="r_mm=inf"):
        c.step(math.inf, 50.0)
    assert list(getattr(c, "theta", [])) == before
