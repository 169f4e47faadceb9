"""Shared set-up of the control specifications: the table1 plant (sim_target's model, imported)
in closed loop with a controller, the paper's square-wave test, and θ* of that plant."""

from __future__ import annotations

from dataclasses import replace

from hydrod.control import ControllerParams, NominalModel, theta_star
from hydrod.control.mrac import MracController
from hydrod.control.params import PAPER_INITIAL_RELATIVE_ERROR, Adaptation
from hydrod.control.reference import Reference, Square
from hydrod.paper.experiments import Trace, simulate
from sim_target.plants.table1 import Table1Plant

QUANTUM_MM = 0.001
AMPLITUDE_MM = {"15kg": 20.0, "1.5kg": 2.0}
Y0_MM = 50.0


def plant(mass: str = "15kg", **overrides: float) -> Table1Plant:
    return Table1Plant.from_config({"mass": mass, **overrides})


def square(mass: str = "15kg") -> Square:
    return Square(AMPLITUDE_MM[mass], 20.0, offset_mm=Y0_MM)


def params(mode: str = "both", mass: str = "15kg", **kw: object) -> ControllerParams:
    base = ControllerParams(
        mode=mode,
        nominal=NominalModel.table1(mass),  # type: ignore[arg-type]
        initial_relative_error=PAPER_INITIAL_RELATIVE_ERROR,
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def true_theta(mode: str = "both", mass: str = "15kg") -> tuple[float, ...]:
    p = plant(mass).params
    return theta_star(
        params(mode, mass),
        p.a1,
        p.a2,
        p.b0,
        p.b1,
        p.f_s_pos_volts,
        p.f_s_neg_volts,
        p.f_c_pos_volts,
        p.f_c_neg_volts,
    )


def frozen_at_truth(mode: str = "both", mass: str = "15kg", **kw: object) -> ControllerParams:
    """θ̂ = θ* and adaptation off."""
    return params(
        mode, mass, initial_theta=true_theta(mode, mass), adaptation=Adaptation(adapt=False), **kw
    )


def run(
    controller: MracController | object,
    mass: str = "15kg",
    n: int = 1200,
    reference: Reference | None = None,
    noise_mm: float = 0.0,
    seed: int = 0,
    **plant_overrides: float,
) -> Trace:
    return simulate(
        plant(mass, **plant_overrides),
        controller,  # type: ignore[arg-type]
        reference or square(mass),
        n,
        Y0_MM,
        quantum_mm=QUANTUM_MM,
        noise_mm=noise_mm,
        seed=seed,
    )
