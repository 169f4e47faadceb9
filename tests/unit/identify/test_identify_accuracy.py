"""Accuracy of the whole identification (issue 7): Table 1 and the friction, in-process.

table1 plant: Table 1 at the README's accuracy (the lag pole a = −a2 within 0.002 % at 15 kg
and 0.02 % at 1.5 kg, b0 within 0.2 %; measured 0.0011 %, 0.014 %, 0.17 %, 0.05 %; b1 judged
against b0: |b1_hat − b1| <= 0.05·|b0|) and the four friction values within 5 %. A bound on a1
alone would be no bound on stability: a1 5 % high is a pole at 1.067. hydraulic plant (15 kg,
the sim's default transducer noise of 0.2 bar): the friction parameters within 15 % of the
plant's true values in N, and of the volt equivalents of its linearisation.
"""

from __future__ import annotations

import pytest
from ident_builders import LIMITS, areas_from_plant, hydraulic_target, table1_target

from hydrod.identify import identify
from sim_target.plants.hydraulic import HydraulicPlant
from sim_target.plants.linearise import friction_in_volts
from sim_target.plants.table1 import TABLE1_COEFFICIENTS

FRICTION_VOLTS = {
    "f_s_pos_volts": 1.0,
    "f_s_neg_volts": 0.6,
    "f_c_pos_volts": 0.5,
    "f_c_neg_volts": 0.3,
}


def rel(x: float, true: float) -> float:
    return abs(x - true) / abs(true)


#: relative accuracy of the lag pole a = −a2 the README claims, per mass
POLE_TOLERANCE = {"15kg": 2e-5, "1.5kg": 2e-4}


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
def test_table1_plant_gives_table1_and_its_friction(mass: str) -> None:
    """The least squares recovers Table 1, the break-away and Fig. 8b runs the friction."""
    target = table1_target(mass, noise_bar=0.2)
    result = identify(target, LIMITS, areas_from_plant(target.plant))
    _, a1, a2, b0, b1 = TABLE1_COEFFICIENTS[mass]
    arx = result.arx
    assert rel(arx.a1, a1) <= POLE_TOLERANCE[mass]
    assert rel(arx.a, -a2) <= POLE_TOLERANCE[mass]
    assert (arx.a1, arx.a2) == pytest.approx((1.0 + arx.a, -arx.a))  # the integrator built in
    assert rel(arx.b0, b0) <= 0.002
    assert abs(arx.b1 - b1) <= 0.05 * abs(b0)
    for name, true in FRICTION_VOLTS.items():
        assert rel(getattr(result, name), true) <= 0.05, name
    # The plain regression sees the integrator: a1 + a2 = 1.
    assert arx.a1_free + arx.a2_free == pytest.approx(1.0, abs=1e-3)
    # Break-away measured at mid-stroke and near both ends, both directions.
    assert len(result.breakaways) == 6
    assert {round(b.position_mm, -1) for b in result.breakaways} == {20.0, 100.0, 180.0}


def test_hydraulic_plant_gives_its_friction_within_15_percent() -> None:
    """Static (break-away, mid-stroke and ends), Coulomb in N; f_s±, f_c± in volts."""
    target = hydraulic_target("15kg", noise_bar=0.2, seed=0)
    plant = target.plant
    assert isinstance(plant, HydraulicPlant)
    p = plant.params
    result = identify(target, LIMITS, areas_from_plant(plant))
    for b in result.breakaways:
        true_fs = p.static_friction_n(b.position_mm, extending=b.direction > 0)
        assert b.force_n is not None
        assert rel(b.force_n, true_fs) <= 0.15, (b.position_mm, b.direction, b.force_n, true_fs)
    fits = result.velocity_fits
    assert fits[1].F_c_n is not None and fits[-1].F_c_n is not None
    assert rel(fits[1].F_c_n, p.coulomb_friction_extend_n) <= 0.15
    assert rel(fits[-1].F_c_n, p.coulomb_friction_retract_n) <= 0.15
    volts = friction_in_volts(p)
    for name in FRICTION_VOLTS:
        assert rel(getattr(result, name), getattr(volts, name)) <= 0.15, name
