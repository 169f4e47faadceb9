"""Builders shared by the identification specs: plants behind the board's measurement chain."""

from __future__ import annotations

from typing import Any

from firmware_protocol.scaling import Calibration
from hydrod.identify import PlantTarget, SafetyLimits, areas_from_plant
from hydrod.identify.target import TransducerNoise
from sim_target.plants.hydraulic import HydraulicPlant
from sim_target.plants.table1 import Table1Plant

T = 0.1
LIMITS = SafetyLimits(
    position_min_mm=5.0, position_max_mm=195.0, max_pressure_bar=210.0, max_valve_volts=10.0
)


def table1_target(
    mass: str = "15kg", y0_mm: float = 100.0, noise_bar: float = 0.0, **overrides: Any
) -> PlantTarget:
    plant = Table1Plant.from_config({"mass": mass, **overrides})
    return PlantTarget(
        plant, Calibration(), T, y0_mm, TransducerNoise(noise_bar, noise_bar, 0.0, 0.0, 7)
    )


def hydraulic_target(
    mass: str = "15kg", y0_mm: float = 100.0, noise_bar: float = 0.2, seed: int = 0
) -> PlantTarget:
    plant = HydraulicPlant.from_config({"mass": mass})
    return PlantTarget(
        plant, Calibration(), T, y0_mm, TransducerNoise(noise_bar, noise_bar, 0.0, 0.0, seed)
    )


__all__ = ["LIMITS", "T", "areas_from_plant", "hydraulic_target", "table1_target"]
