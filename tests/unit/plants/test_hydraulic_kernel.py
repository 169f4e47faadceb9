"""The numba kernel of the `hydraulic` plant computes what its pure-Python twin computes.

`hydraulic_kernel.advance` is `_advance_py` compiled by numba (nopython, no fastmath); every
other spec of the plant runs the compiled one. Here both run from the same states with the same
inputs, through every branch of the model (spool saturation, stick and break-away, Stribeck
sliding both ways, both end stops, cavitation, leakage, pressure-loaded seals, both masses),
and must agree bit for bit.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim_target.plants import hydraulic_kernel as k
from sim_target.plants.hydraulic import HydraulicParams

#: (command V, periods, substeps of 0.1 ms per period): rest, creep through stick-slip, both
#: ways, bang-bang reversals in 1 ms periods, a spool driven past full travel, into the
#: extended stop and through the stroke into the other one
SCHEDULE = (
    (0.0, 2, 500),
    (1.03, 6, 500),
    (4.0, 3, 500),
    (-4.0, 3, 500),
    (10.0, 60, 10),
    (-10.0, 60, 10),
    (10.0, 60, 10),
    (-10.0, 60, 10),
    (10.0, 14, 500),
    (12.0, 2, 500),
    (-10.0, 28, 500),
    (-0.5, 3, 500),
    (-12.0, 3, 500),
    (3.0, 4, 500),
)
#: then, from a rod coasting at 2 m/s with the valve closed at 1 bar, substep by substep: the
#: expanding chamber cavitates (the valve's pressures never get there)
COAST = (0.1, 2.0, 1.0e5, 1.0e5, 0.0, 0.0)
H_S = 1.0e-4

CASES = {
    "15kg": HydraulicParams(),
    "1.5kg, leakage, pressure-loaded seals": replace(
        HydraulicParams(),
        mass_kg=1.5,
        piston_leakage_l_min_per_bar=0.01,
        coulomb_friction_pressure_n_per_bar=1.0,
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_kernel_equals_the_python_twin_bit_for_bit(name: str) -> None:
    p = CASES[name]
    prm = p.kernel_vector()
    pa, pb = p.rest_pressures_pa()
    state = np.array([0.15, 0.0, pa, pb, 0.0, 0.0])
    seen = {
        "stuck under drive": False,
        "extended stop": False,
        "retracted stop": False,
        "cavitation": False,
        "spool at full travel": False,
    }
    floor = prm[k.P_PFLOOR]
    for w, periods, n_sub in (*SCHEDULE, (None, 100, 1)):
        if w is None:
            w, state = 0.0, np.array(COAST)
        for _ in range(periods):
            py = k._advance_py(state, w, n_sub, H_S, prm)
            nb = k.advance(state, w, n_sub, H_S, prm)
            if not np.array_equal(py, nb):
                rel = np.max(np.abs(py - nb) / np.maximum(np.abs(py), 1e-300))
                pytest.fail(
                    f"w={w}: compiled {nb.tolist()} != python {py.tolist()} "
                    f"(max relative difference {rel:.3g})"
                )
            state = nb
            seen["stuck under drive"] |= w != 0.0 and state[k.S_V_M_S] == 0.0
            seen["extended stop"] |= state[k.S_X_M] == prm[k.P_STROKE]
            seen["retracted stop"] |= state[k.S_X_M] == 0.0
            seen["cavitation"] |= min(state[k.S_PA_PA], state[k.S_PB_PA]) == floor
            seen["spool at full travel"] |= abs(state[k.S_SPOOL]) == 1.0
    assert all(seen.values()), seen
