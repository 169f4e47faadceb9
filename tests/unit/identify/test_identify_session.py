"""Specification of `Session`: every experiment runs inside the daemon's safety limits."""

from __future__ import annotations

import pytest
from ident_builders import LIMITS, table1_target

from hydrod.identify import PistonAreas, SafetyLimits, SafetyTripError, Session
from hydrod.identify.session import IdentificationError


def test_commands_are_clamped_to_the_maximum_valve_command() -> None:
    """A command beyond max_valve_volts is applied at the limit."""
    limits = SafetyLimits(5.0, 195.0, 210.0, max_valve_volts=2.0)
    session = Session(table1_target(), limits)
    session.start()
    session.step(7.5)
    assert session.w_last_volts == 2.0
    assert session.trace.w_volts == [2.0]


def test_leaving_the_soft_limits_trips_and_nulls_the_valve() -> None:
    """Past a soft limit the session nulls the valve and raises SafetyTripError."""
    limits = SafetyLimits(5.0, 101.0, 210.0, 10.0)
    target = table1_target()
    session = Session(target, limits)
    session.start()
    with pytest.raises(SafetyTripError, match="soft limits"):
        for _ in range(100):
            session.step(3.0)
    assert session.w_last_volts == 0.0
    assert target._w_volts == 0.0  # the plant's DAC holds null


def test_over_pressure_trips() -> None:
    """A port pressure above max_pressure_bar is a trip (table1 synthesises ~35 bar)."""
    limits = SafetyLimits(5.0, 195.0, max_pressure_bar=20.0, max_valve_volts=10.0)
    session = Session(table1_target(), limits)
    with pytest.raises(SafetyTripError, match="pressure"):
        session.start()


def test_non_finite_command_is_an_error_not_a_command() -> None:
    session = Session(table1_target(), LIMITS)
    session.start()
    with pytest.raises(IdentificationError, match="non-finite"):
        session.step(float("inf"))


def test_force_from_the_port_pressures() -> None:
    """F = p_A·A_A − p_B·A_B, with bar and mm² giving N."""
    areas = PistonAreas(a_mm2=1000.0, b_mm2=500.0)
    assert areas.force_n(10.0, 10.0) == pytest.approx(500.0)


def test_limits_validate_their_order() -> None:
    with pytest.raises(ValueError, match="position_min_mm"):
        SafetyLimits(100.0, 50.0, 210.0, 10.0)
