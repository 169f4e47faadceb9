"""Specification: the MRAC's decisions do not hang on float rounding of the absolute position.

"Velocity zero" is decided on whole encoder counts (an increment of exactly the threshold is
the same decision wherever the rod is), and the same run shifted along the stroke is the same
run: the controller works relative to where it was reset (hydrod/control/mrac.py, "Whole
counts"). Issue 15.4: offset 0 vs 50 mm gave 0.0515 vs 0.0507 mm (15 kg coulomb).
"""

from __future__ import annotations

import pytest
from control_sim import AMPLITUDE_MM, QUANTUM_MM, params, plant

from hydrod.control import make_controller
from hydrod.control.mrac import MracController
from hydrod.control.params import RestGuard
from hydrod.control.reference import Square
from hydrod.paper.experiments import Trace, simulate

#: positions along the stroke; at each, float(count·q) differences round differently
POSITIONS_MM = [round(10.0 + 7.123 * i, 3) for i in range(25)]


def dy_is_rest(mode: str, counts: int, y0_mm: float, **kw: object) -> bool:
    """The indicator s after one increment of `counts` encoder counts from rest at y0."""
    c = MracController(params(mode, **kw))
    c.reset(y0_mm)
    c.step(y0_mm, y0_mm)
    c.step(y0_mm, y0_mm + counts * QUANTUM_MM)
    tel = c.telemetry_values()
    return tel["ind_s"] == 1.0


@pytest.mark.parametrize("y0_mm", POSITIONS_MM)
def test_an_increment_of_exactly_the_threshold_is_velocity_zero_everywhere(y0_mm: float) -> None:
    """velocity_zero_counts = 10 (v_zero 0.1 mm/s at T = 0.1 s): |Δcount| <= 10 is at rest in
    modes none/coulomb, <= 9 with the rest guard (half a quantum below, static/both)."""
    for mode in ("none", "coulomb"):
        assert dy_is_rest(mode, 10, y0_mm) and dy_is_rest(mode, -10, y0_mm), mode
        assert not dy_is_rest(mode, 11, y0_mm) and not dy_is_rest(mode, -11, y0_mm), mode
    for mode in ("static", "both"):
        assert dy_is_rest(mode, 9, y0_mm) and dy_is_rest(mode, -9, y0_mm), mode
        assert not dy_is_rest(mode, 10, y0_mm) and not dy_is_rest(mode, -10, y0_mm), mode
    # rest guard off: the plain threshold again
    assert dy_is_rest("both", 10, y0_mm, rest_guard=RestGuard(enabled=False))


def square_run(mode: str, mass: str, y0_mm: float) -> Trace:
    """The Fig. 10 run (120 s, 40 % off) with the square wave starting at y0."""
    reference = Square(AMPLITUDE_MM[mass], 20.0, offset_mm=y0_mm)
    return simulate(
        plant(mass),
        make_controller(params(mode, mass)),
        reference,
        1200,
        y0_mm,
        quantum_mm=QUANTUM_MM,
    )


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
@pytest.mark.parametrize("mode", ["none", "static", "coulomb", "both"])
def test_the_same_run_offset_along_the_stroke_gives_the_same_commands(mode: str, mass: str) -> None:
    """50 mm vs 100 mm: no command differs by more than 1e-9 V (before: up to 1.3 V at 1.5 kg
    coulomb from the decision, 1.5e-9 V at 1.5 kg none from absolute-position rounding)."""
    a = square_run(mode, mass, 50.0)
    b = square_run(mode, mass, 100.0)
    assert max(abs(wa - wb) for wa, wb in zip(a.w_volts, b.w_volts, strict=True)) <= 1e-9
    # the decisions are the same too: the errors agree to far below a count
    assert max(abs(ea - eb) for ea, eb in zip(a.e_mm, b.e_mm, strict=True)) <= 1e-9


def test_telemetry_reports_absolute_positions() -> None:
    """Relative arithmetic inside; r and x in the telemetry are the absolute values."""
    c = MracController(params("both"))
    c.reset(120.0)
    c.step(121.0, 120.0)
    c.step(121.0, 120.004)
    tel = c.telemetry_values()
    assert tel["r_mm"] == 121.0
    assert 120.0 < tel["x_mm"] < 121.0
    assert tel["e_mm"] == pytest.approx(tel["x_mm"] - 120.004, abs=1e-12)
