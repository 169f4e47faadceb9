"""Specification of the `table1` plant: the paper's Table 1 discrete model with valve-referred
static friction (dead zone, eq. 3) and Coulomb friction (opposing disturbance while moving)."""

from __future__ import annotations

import math

import pytest

from sim_target.plants import plant_class
from sim_target.plants.table1 import (
    Table1ConfigError,
    Table1Params,
    Table1Plant,
    Table1State,
)

T = 0.1


def plant_15kg(**overrides: float) -> Table1Plant:
    return Table1Plant.from_config({"mass": "15kg", **overrides})


def run(plant: Table1Plant, state: Table1State, w: float, n: int) -> Table1State:
    for _ in range(n):
        state = plant.step(state, w, T)
    return state


def test_registered_under_its_config_name() -> None:
    """Configs name the plant `table1`; the registry hands back this class."""
    assert plant_class("table1") is Table1Plant


def test_presets_carry_table1_coefficients_and_default_friction() -> None:
    """The presets are Table 1 as printed, with the derivation's friction in volts."""
    p15 = Table1Params.preset("15kg")
    assert (p15.a1, p15.a2, p15.b0, p15.b1) == (1.9685, -0.9685, 0.2174, 0.0049)
    p1 = Table1Params.preset("1.5kg")
    assert (p1.a1, p1.a2, p1.b0, p1.b1) == (1.7261, -0.7261, 0.0222, 0.0045)
    assert (p15.f_s_pos_volts, p15.f_s_neg_volts, p15.f_c_pos_volts, p15.f_c_neg_volts) == (
        1.0,
        0.6,
        0.5,
        0.3,
    )
    assert p15.sample_period_s == T
    assert p15.tau_s == pytest.approx(3.12, abs=0.01)  # derivation §1


def test_inside_the_static_band_the_mass_does_not_move() -> None:
    """At rest, any command strictly inside (-f_s-, f_s+) is absorbed by static friction."""
    plant = plant_15kg()
    for w in (0.99, 0.5, 0.0, -0.3, -0.59):
        state = run(plant, plant.initial_state(50.0), w, 50)
        assert state.y_mm == 50.0
        assert plant.outputs(state).v_mm_s == 0.0


def test_break_away_follows_the_asymmetric_dead_zone() -> None:
    """Just outside the band the first step is b0·(w - f_s+) (extending) or b0·(w + f_s-)."""
    plant = plant_15kg()
    s = plant.step(plant.initial_state(50.0), 1.5, T)
    assert s.y_mm - 50.0 == pytest.approx(0.2174 * (1.5 - 1.0))
    s = plant.step(plant.initial_state(50.0), -1.5, T)
    assert s.y_mm - 50.0 == pytest.approx(0.2174 * (-1.5 + 0.6))


def test_while_moving_coulomb_friction_opposes_the_velocity() -> None:
    """Moving, m = w - f_c+ (extending) or w + f_c- (retracting): the steady speed is
    (b0 + b1)·m / (1 - a) per sample."""
    plant = plant_15kg(stroke_mm=1e6)  # long enough never to reach a stop
    gain = (0.2174 + 0.0049) / (1 - 0.9685)
    s = run(plant, plant.initial_state(20.0), 1.5, 800)
    assert s.d_mm == pytest.approx(gain * (1.5 - 0.5), rel=1e-6)
    s = run(plant, plant.initial_state(5e5), -1.5, 800)
    assert s.d_mm == pytest.approx(gain * (-1.5 + 0.3), rel=1e-6)


def test_a_moving_mass_sticks_instead_of_being_pushed_backwards_by_friction() -> None:
    """With the command dropped into the band, Coulomb friction decelerates the mass; it stops
    (and stays stopped) rather than reversing."""
    plant = plant_15kg()
    s = run(plant, plant.initial_state(20.0), 2.0, 30)
    assert s.d_mm > 0.5
    y_before = s.y_mm
    trace = []
    for _ in range(300):
        s = plant.step(s, 0.2, T)
        trace.append(s.d_mm)
    assert all(d >= 0.0 for d in trace), "friction must never reverse the motion"
    assert s.d_mm == 0.0
    y_stop = s.y_mm
    assert y_stop > y_before
    s = run(plant, s, 0.2, 50)
    assert s.y_mm == y_stop


def test_commands_saturate_at_the_valve_range() -> None:
    """|w| is limited to w_max: 50 V and 10 V give the same motion."""
    plant = plant_15kg()
    a = run(plant, plant.initial_state(10.0), 50.0, 5)
    b = run(plant, plant.initial_state(10.0), 10.0, 5)
    assert a == b


def test_end_stops_clamp_the_position() -> None:
    """Driving into a stop clamps y to the stroke and shows full supply pressure."""
    plant = plant_15kg()
    s = run(plant, plant.initial_state(190.0), 10.0, 100)
    out = plant.outputs(s)
    assert out.y_mm == plant.stroke_mm
    assert out.limit_extended and not out.limit_retracted
    assert out.p_a_bar == pytest.approx(70.0) and out.p_b_bar == pytest.approx(0.0)


def test_pressures_are_consistent_with_the_load() -> None:
    """At rest with no drive both ports sit at half supply; pushing (held by friction) raises
    p_A and lowers p_B by the friction-force pressure; pressures stay in [0, p_s]."""
    plant = plant_15kg()
    rest = plant.outputs(plant.initial_state(50.0))
    assert rest.p_a_bar == pytest.approx(35.0) and rest.p_b_bar == pytest.approx(35.0)
    held = plant.outputs(plant.step(plant.initial_state(50.0), 0.8, T))
    dp_expected = 0.8 * 100.0 / 1256.6 * 10.0
    assert held.p_a_bar - held.p_b_bar == pytest.approx(dp_expected)
    s = plant.initial_state(50.0)
    for k in range(300):
        s = plant.step(s, 8.0 * math.sin(0.05 * k), T)
        out = plant.outputs(s)
        assert 0.0 <= out.p_b_bar <= 70.0 and 0.0 <= out.p_a_bar <= 70.0


def test_multi_sample_step_equals_repeated_single_steps() -> None:
    """step(dt = n·T) is n samples with w held (float rounding of dt tolerated)."""
    plant = plant_15kg()
    s0 = plant.step(plant.initial_state(30.0), 3.0, T)
    assert plant.step(s0, -2.0, 0.30000000000000004) == run(plant, s0, -2.0, 3)


@pytest.mark.parametrize("dt_s", [0.05, 0.15, 0.0, -0.1])
def test_dt_that_is_not_a_whole_multiple_of_t_is_refused(dt_s: float) -> None:
    """The model is discrete; other dt values raise a ValueError that names dt_s."""
    plant = plant_15kg()
    with pytest.raises(ValueError, match="dt_s"):
        plant.step(plant.initial_state(30.0), 1.0, dt_s)


def test_stepping_is_deterministic() -> None:
    """The same commands from the same state give bit-identical trajectories."""
    plant = Table1Plant.from_config({"mass": "1.5kg"})

    def trajectory() -> list[Table1State]:
        s = plant.initial_state(100.0)
        out = []
        for k in range(500):
            s = plant.step(s, 3.0 * math.sin(0.07 * k) + 0.5 * math.cos(0.31 * k), T)
            out.append(s)
        return out

    assert trajectory() == trajectory()


def test_from_config_applies_overrides() -> None:
    """Any Table1Params field can be overridden by name on top of a mass preset."""
    plant = Table1Plant.from_config({"mass": "1.5kg", "f_c_pos_volts": 0.7, "stroke_mm": 150})
    assert plant.params.f_c_pos_volts == 0.7
    assert plant.params.b0 == 0.0222
    assert plant.stroke_mm == 150.0


@pytest.mark.parametrize(
    ("config", "named"),
    [
        ({"mass": "20kg"}, "mass"),
        ({"mass": "15kg", "coulomb": 1.0}, "coulomb"),
        ({"mass": "15kg", "f_s_pos_volts": -1.0}, "f_s_pos_volts"),
        ({"mass": "15kg", "f_s_pos_volts": "big"}, "f_s_pos_volts"),
        ({"mass": "15kg", "a2": -0.5}, "a2"),
        ({"mass": "15kg", "b1": 0.3}, "b1"),
        ({"mass": "15kg", "sample_period_s": 0.0}, "sample_period_s"),
    ],
)
def test_bad_config_is_refused_naming_the_key(config: dict[str, object], named: str) -> None:
    """Unknown keys, unknown presets and invalid values raise Table1ConfigError naming the key."""
    with pytest.raises(Table1ConfigError, match=named):
        Table1Plant.from_config(config)


def test_initial_position_outside_the_stroke_is_refused() -> None:
    plant = plant_15kg()
    with pytest.raises(ValueError, match="y0_mm"):
        plant.initial_state(250.0)
