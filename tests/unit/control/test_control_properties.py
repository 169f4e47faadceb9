"""Property: for random plants near nominal and random references, θ̂ never leaves its
projection set, w never exceeds saturation, and nothing is ever NaN."""

from __future__ import annotations

import math

from control_sim import Y0_MM, params
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydrod.control.mrac import MracController
from hydrod.control.reference import Reference, Sine, Square
from hydrod.paper.experiments import simulate
from sim_target.plants.table1 import Table1Params, Table1Plant

MODE_NAN_FIELDS = {
    "none": {"f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts"},
    "static": {"f_c_pos_volts", "f_c_neg_volts"},
    "coulomb": {"f_s_pos_volts", "f_s_neg_volts"},
    "both": set(),
}


@st.composite
def perturbed_plants(draw: st.DrawFn) -> tuple[str, Table1Plant]:
    mass = draw(st.sampled_from(["15kg", "1.5kg"]))
    nominal = Table1Params.preset(mass)
    a = -nominal.a2 * draw(st.floats(0.9, 1.02))
    factor = st.floats(0.6, 1.5)
    plant = Table1Plant.from_config(
        {
            "mass": mass,
            "a1": 1.0 + a,
            "a2": -a,
            "b0": nominal.b0 * draw(st.floats(0.7, 1.3)),
            "b1": nominal.b1 * draw(st.floats(0.5, 1.5)),
            "f_s_pos_volts": 1.0 * draw(factor),
            "f_s_neg_volts": 0.6 * draw(factor),
            "f_c_pos_volts": 0.5 * draw(factor),
            "f_c_neg_volts": 0.3 * draw(factor),
        }
    )
    return mass, plant


@st.composite
def references(draw: st.DrawFn) -> Reference:
    amplitude = draw(st.floats(0.5, 30.0))
    period = draw(st.sampled_from([2.0, 6.0, 10.0, 20.0]))
    if draw(st.booleans()):
        return Square(amplitude, period, offset_mm=Y0_MM, start_high=draw(st.booleans()))
    return Sine(amplitude, period, offset_mm=Y0_MM + 30.0, phase_rad=draw(st.floats(0, 6.28)))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    plant=perturbed_plants(),
    reference=references(),
    mode=st.sampled_from(["none", "static", "coulomb", "both"]),
    w_max=st.floats(2.0, 10.0),
    noise=st.floats(0.0, 0.003),
    seed=st.integers(0, 1000),
)
def test_estimates_stay_projected_commands_saturated_and_finite(
    plant: tuple[str, Table1Plant],
    reference: Reference,
    mode: str,
    w_max: float,
    noise: float,
    seed: int,
) -> None:
    mass, table1 = plant
    c = MracController(params(mode, mass, w_max_volts=w_max))
    y0 = Y0_MM + 30.0 if isinstance(reference, Sine) else Y0_MM
    trace = simulate(table1, c, reference, 400, y0, noise_mm=noise, seed=seed)
    fields = c.telemetry_fields
    theta_slice = slice(fields.index("theta_0"), fields.index("theta_0") + c.n_params)
    may_be_nan = MODE_NAN_FIELDS[mode]
    for k, row in enumerate(trace.telemetry):
        assert c.in_projection_set(row[theta_slice], tol=1e-9), f"θ̂ left its set at k={k}"
        for name, value in zip(fields, row, strict=True):
            if name in may_be_nan or (name == "epsilon_volts" and k < 2):
                continue
            assert not math.isnan(value), f"{name} is NaN at k={k}"
            assert math.isfinite(value), f"{name} is not finite at k={k}"
    assert max(abs(w) for w in trace.w_volts) <= w_max
