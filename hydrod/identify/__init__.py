"""`hydrod identify`: know the plant before adapting to it (paper Fig. 8 and Table 1).

Experiments (hydrod.identify.experiments) run against an `IdentTarget` through a `Session`
that enforces the daemon's safety limits; `identify` (runner) sequences them and returns an
`IdentificationResult`, which `fragment_text` turns into a config fragment for `hydrod run`.
"""

from __future__ import annotations

from typing import Any

from hydrod.identify.runner import IdentificationResult, IdentOptions, identify
from hydrod.identify.session import (
    IdentificationError,
    PistonAreas,
    SafetyLimits,
    SafetyTripError,
    Session,
)
from hydrod.identify.target import IdentTarget, Measurement, PlantTarget, TargetError


def areas_from_plant(plant: Any) -> PistonAreas | None:
    """The areas the port pressures act on, from a sim_target plant's parameters.

    `hydraulic`: piston (cap side) and annulus (rod side) areas. `table1`: its pressures are
    synthesised from the load force over one piston area, so both areas are that one.
    """
    params = getattr(plant, "params", None)
    if params is None:
        return None
    if hasattr(params, "area_a_m2") and hasattr(params, "area_b_m2"):
        return PistonAreas(params.area_a_m2 * 1e6, params.area_b_m2 * 1e6)
    if hasattr(params, "piston_area_mm2"):
        return PistonAreas(params.piston_area_mm2, params.piston_area_mm2)
    return None


__all__ = [
    "IdentOptions",
    "IdentTarget",
    "IdentificationError",
    "IdentificationResult",
    "Measurement",
    "PistonAreas",
    "PlantTarget",
    "SafetyLimits",
    "SafetyTripError",
    "Session",
    "TargetError",
    "areas_from_plant",
    "identify",
]
