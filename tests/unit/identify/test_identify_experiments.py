"""Specification of the single experiments on the table1 plant (exact valve-referred friction)."""

from __future__ import annotations

import pytest
from ident_builders import LIMITS, table1_target

from hydrod.identify import PistonAreas, Session
from hydrod.identify.experiments import (
    DirModel,
    MotionModel,
    VelocityController,
    breakaway,
    constant_velocity,
    excite,
    fine_breakaway,
    move_to,
    settle,
)
from sim_target.plants.table1 import Table1Plant

# Table 1, 15 kg, and the table1 plant's default friction (volts)
A, B0, B1 = 0.9685, 0.2174, 0.0049
FS_POS, FS_NEG, FC_POS, FC_NEG = 1.0, 0.6, 0.5, 0.3


def started(mass: str = "15kg", y0_mm: float = 100.0) -> Session:
    target = table1_target(mass, y0_mm)
    plant = target.plant
    assert isinstance(plant, Table1Plant)
    area = plant.params.piston_area_mm2
    session = Session(target, LIMITS, PistonAreas(area, area))
    session.start()
    return session


def true_model() -> MotionModel:
    return MotionModel(DirModel(A, B0, B1, FS_POS, FC_POS), DirModel(A, B0, B1, FS_NEG, FC_NEG))


@pytest.mark.parametrize("direction, true_volts", [(1, FS_POS), (-1, FS_NEG)])
def test_breakaway_finds_the_dead_zone_edge_within_one_ramp_step(
    direction: int, true_volts: float
) -> None:
    """The ramp stops at first motion; the result is within one ramp step of f_s±."""
    session = started()
    ramp = 0.005
    result = breakaway(session, direction, ramp, start_volts=0.8 * true_volts)
    assert abs(result.volts - true_volts) <= ramp
    assert result.direction == direction
    # The table1 plant's friction holds the drive at 100 N per V: the held force at break-away.
    assert result.force_n == pytest.approx(100.0 * true_volts, abs=8.0)
    # It stopped again and barely moved.
    assert abs(session.last.y_mm - 100.0) < 1.0


def test_fine_breakaway_refines_a_coarse_ramp() -> None:
    """Coarse ramp from 0 V, then a fine one from 80 % of it: within the fine step."""
    session = started("1.5kg")
    result = fine_breakaway(session, 1, 0.05, 0.005)
    assert result.ramp_volts_per_sample == 0.005
    assert abs(result.volts - FS_POS) <= 0.01


def test_settle_refuses_a_rod_that_never_stops() -> None:
    """With the valve null a moving rod must stop; otherwise settle says so."""
    from hydrod.identify.session import IdentificationError

    session = started(y0_mm=100.0)
    for _ in range(5):
        session.step(1.5)
    assert session.d_mm > 0.3  # 15 kg at speed: it coasts for several periods
    with pytest.raises(IdentificationError, match="did not come to rest"):
        settle(session, still_samples=1, max_samples=2)


def test_move_to_places_the_rod_within_tolerance() -> None:
    """The model-based velocity loop brings the rod to rest near the target."""
    session = started()
    ctl = VelocityController(true_model(), moving_mm=0.011, w_max_volts=10.0)
    move_to(session, ctl, 40.0, v_max_mm_s=30.0)
    assert session.last.y_mm == pytest.approx(40.0, abs=1.5)
    assert abs(session.d_mm) < 0.5 * session.q_mm


def test_excitation_keeps_the_mass_moving_inside_the_stroke() -> None:
    """Relay + PRBS legs: both directions covered, never near the soft limits."""
    session = started()
    rec = excite(session, 100.0, 60.0, FS_POS, FS_NEG, legs=6)
    assert rec.legs == 6
    assert len(rec.y_mm) == len(rec.w_volts) + 1
    assert max(rec.y_mm) > 160.0 and min(rec.y_mm) < 40.0
    assert LIMITS.position_min_mm < min(rec.y_mm) and max(rec.y_mm) < LIMITS.position_max_mm
    assert not all(rec.in_leg)  # the reversals were braked


@pytest.mark.parametrize("direction", [1, -1])
def test_constant_velocity_point_lies_on_the_plant_steady_state(direction: int) -> None:
    """At a constant command the steady speed is K·(|w| − f_c), K = (b0+b1)/(T(1−a))."""
    session = started()
    ctl = VelocityController(true_model(), moving_mm=0.011, w_max_volts=10.0)
    start, end = (13.0, 187.0) if direction > 0 else (187.0, 13.0)
    point = constant_velocity(session, ctl, direction, 25.0, start, end)
    K = (B0 + B1) / (0.1 * (1 - A))
    fc = FC_POS if direction > 0 else FC_NEG
    assert abs(point.v_mm_s) == pytest.approx(K * (abs(point.w_volts) - fc), rel=0.01)
    assert point.v_mm_s * direction == pytest.approx(25.0, rel=0.05)
    assert point.steady(0.1, session.q_mm)
    assert point.window_samples >= 20
