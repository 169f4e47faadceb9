"""Specification of the `hydraulic` plant against closed-form cases.

Each test derives its expected value from the model equations in sim_target/PLANTS.md
(orifice law, force balance, trapped-oil springs, Karnopp stick logic), not from the code.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sim_target.plants import plant_class
from sim_target.plants.hydraulic import HydraulicParams, HydraulicPlant, HydraulicState

BAR = 1.0e5
H = 1.0e-4  # one kernel substep: step(H) == exactly one substep


def frictionless(p: HydraulicParams) -> HydraulicParams:
    return replace(
        p,
        static_friction_extend_n=0.0,
        static_friction_retract_n=0.0,
        coulomb_friction_extend_n=0.0,
        coulomb_friction_retract_n=0.0,
        viscous_friction_extend_n_s_per_m=0.0,
        viscous_friction_retract_n_s_per_m=0.0,
    )


def run(plant: HydraulicPlant, s: HydraulicState, w: float, seconds: float) -> HydraulicState:
    for _ in range(round(seconds / 0.1)):
        s = plant.step(s, w, 0.1)
    return s


def trajectory(
    plant: HydraulicPlant, s: HydraulicState, w: float, n: int
) -> tuple[HydraulicState, np.ndarray]:
    """n single substeps; rows [x, v, p_A, p_B]."""
    rows = np.empty((n, 4))
    for i in range(n):
        s = plant.step(s, w, H)
        rows[i] = (s.x_m, s.v_m_s, s.p_a_pa, s.p_b_pa)
    return s, rows


# ---- registration and configuration ------------------------------------------------------


def test_registered_under_its_config_name() -> None:
    """Configs say `plant: hydraulic`; the registry returns this class."""
    assert plant_class("hydraulic") is HydraulicPlant


def test_mass_presets_and_overrides_from_a_config_mapping() -> None:
    """{"mass": preset} picks the paper's load; other keys override single parameters."""
    assert HydraulicPlant.from_config({"mass": "15kg"}).params.mass_kg == 15.0
    plant = HydraulicPlant.from_config({"mass": "1.5kg", "supply_pressure_bar": 100})
    assert plant.params.mass_kg == 1.5
    assert plant.params.supply_pressure_bar == 100.0
    assert HydraulicPlant.from_config({"mass_kg": 7.5}).params.mass_kg == 7.5
    assert HydraulicParams.preset("15kg") == HydraulicParams()


@pytest.mark.parametrize(
    ("mapping", "exc", "fragment"),
    [
        ({"mass": "20kg"}, ValueError, "'20kg'"),
        ({"mass": 15}, TypeError, "'mass'"),
        ({"bore_mn": 40}, ValueError, "'bore_mn'"),
        ({"mass": "15kg", "mass_kg": 3}, ValueError, "not both"),
        ({"rod_mm": 50}, ValueError, "rod_mm"),
        ({"supply_pressure_bar": -1}, ValueError, "supply_pressure_bar"),
        ({"stroke_mm": "200"}, TypeError, "'stroke_mm'"),
        ({"overlap_extend_frac": 1.0}, ValueError, "overlap_extend_frac"),
        ({"coulomb_friction_extend_n": 500}, ValueError, "coulomb_friction_extend_n"),
        ({"integration_step_s": 1e-3}, ValueError, "integration_step_s"),
        ({"bulk_modulus_bar": float("nan")}, ValueError, "bulk_modulus_bar"),
    ],
)
def test_bad_config_is_refused_naming_the_key(
    mapping: dict[str, object], exc: type[Exception], fragment: str
) -> None:
    """Unknown keys, wrong types and out-of-range values each get an error naming the key."""
    with pytest.raises(exc, match=fragment):
        HydraulicPlant.from_config(mapping)


def test_bad_step_arguments_are_refused() -> None:
    plant = HydraulicPlant()
    s = plant.initial_state(100.0)
    with pytest.raises(ValueError, match="w_volts"):
        plant.step(s, float("nan"), 0.1)
    with pytest.raises(ValueError, match="dt_s"):
        plant.step(s, 0.0, -0.1)
    with pytest.raises(ValueError, match="y0_mm"):
        plant.initial_state(201.0)


# ---- rest equilibrium --------------------------------------------------------------------


@pytest.mark.parametrize("y0_mm", [0.0, 37.5, 100.0, 200.0])
def test_rest_state_is_a_force_equilibrium_that_holds_bit_exactly(y0_mm: float) -> None:
    """At rest the net piston force is zero: p_A·A_A = p_B·A_B (gauge; atmosphere on the rod).

    The pressures are those of unloaded steady extension, (p_s − p_A)·α² = p_B − p_t with
    α = A_B/A_A (equal orifices on P->A and B->T). With the spool centred, every metering
    edge is inside the overlap and nothing moves: the state stays bit-identical for 10 s.
    """
    plant = HydraulicPlant()
    p = plant.params
    s0 = plant.initial_state(y0_mm)
    alpha = p.area_b_m2 / p.area_a_m2
    ps, pt = p.supply_pressure_bar * BAR, p.tank_pressure_bar * BAR
    assert s0.p_a_pa * p.area_a_m2 == pytest.approx(s0.p_b_pa * p.area_b_m2, rel=1e-14)
    assert (ps - s0.p_a_pa) * alpha**2 == pytest.approx(s0.p_b_pa - pt, rel=1e-14)
    # (the clock and the step count move on; the physical state does not)
    assert run(plant, s0, 0.0, 10.0).as_array().tolist() == s0.as_array().tolist()
    # inside the overlap the valve passes nothing either; 0.95 of it because the spool
    # (ζ = 0.7) overshoots its step by e^(−πζ/sqrt(1−ζ²)) = 4.6 %
    for w in (0.95 * p.overlap_extend_frac, -0.95 * p.overlap_retract_frac):
        s = run(plant, s0, w * p.rated_input_volts, 10.0)
        assert (s.x_m, s.v_m_s, s.p_a_pa, s.p_b_pa) == (s0.x_m, 0.0, s0.p_a_pa, s0.p_b_pa)


def test_with_piston_leakage_the_rest_state_is_equal_zero_gauge_pressures() -> None:
    """A leaking piston seal equalises trapped pressures, so rest needs p_A = p_B and zero
    force: both 0 bar gauge, which holds bit-exactly; the leak does flow once loaded."""
    plant = HydraulicPlant.from_config({"piston_leakage_l_min_per_bar": 0.01})
    s0 = plant.initial_state(100.0)
    assert (s0.p_a_pa, s0.p_b_pa) == (0.0, 0.0)
    assert run(plant, s0, 0.0, 5.0).as_array().tolist() == s0.as_array().tolist()
    stuck = replace(s0, p_a_pa=0.5 * BAR)  # 63 N: under static friction, so only oil leaks
    after = plant.step(stuck, 0.0, 0.1)
    assert after.x_m == s0.x_m
    assert after.p_b_pa > 0.0 and after.p_a_pa < 0.5 * BAR


# ---- steady velocity ---------------------------------------------------------------------


@pytest.mark.parametrize("mass", ["15kg", "1.5kg"])
@pytest.mark.parametrize("w_volts", [3.0, 6.0, -3.0, -6.0])
def test_steady_velocity_for_a_constant_opening_matches_the_orifice_force_balance(
    mass: str, w_volts: float
) -> None:
    """Constant input: the rod reaches the closed-form velocity of the orifice law.

    Extending, opening k = k_v·(u − o₊)/(1 − o₊), u = w/10 V:
      A_A·v = k·sqrt(p_s − p_A),  A_B·v = k·sqrt(p_B − p_t),  p_A·A_A − p_B·A_B = F_c + b·v
      => c·v² + b·v − (A_A·p_s − A_B·p_t − F_c) = 0,  c = (A_A³ + A_B³)/k²
    Retracting (speed s): c·s² + b·s − (A_B·p_s − A_A·p_t − F_c) = 0.
    The Stribeck term is exp(−(v/8 mm/s)²) < 1e-9 at these speeds, the laminar transition
    (0.2 bar) changes the flow by < 1e-5: tolerance 1e-5.
    """
    p = HydraulicParams.preset(mass)
    plant = HydraulicPlant(p)
    aa, ab = p.area_a_m2, p.area_b_m2
    ps, pt = p.supply_pressure_bar * BAR, p.tank_pressure_bar * BAR
    u = w_volts / p.rated_input_volts
    c_num = aa**3 + ab**3
    if w_volts > 0:
        o = p.overlap_extend_frac
        k = p.flow_coeff_m3_s_per_sqrt_pa * (u - o) / (1 - o)
        b, f0 = p.viscous_friction_extend_n_s_per_m, aa * ps - ab * pt - p.coulomb_friction_extend_n
        sign, y0 = 1.0, 20.0
    else:
        o = p.overlap_retract_frac
        k = p.flow_coeff_m3_s_per_sqrt_pa * (-u - o) / (1 - o)
        b, f0 = (
            p.viscous_friction_retract_n_s_per_m,
            ab * ps - aa * pt - p.coulomb_friction_retract_n,
        )
        sign, y0 = -1.0, 180.0
    c = c_num / k**2
    speed = (-b + math.sqrt(b * b + 4 * c * f0)) / (2 * c)
    s = run(plant, plant.initial_state(y0), w_volts, 0.5 if abs(w_volts) < 5 else 0.3)
    assert 0.0 < s.x_m < p.stroke_mm * 1e-3
    assert s.v_m_s == pytest.approx(sign * speed, rel=1e-5)
    if w_volts > 0:
        assert s.p_a_pa == pytest.approx(ps - (aa * speed / k) ** 2, rel=1e-5)
        assert s.p_b_pa == pytest.approx(pt + (ab * speed / k) ** 2, rel=1e-5)
    else:
        assert s.p_a_pa == pytest.approx(pt + (aa * speed / k) ** 2, rel=1e-5)
        assert s.p_b_pa == pytest.approx(ps - (ab * speed / k) ** 2, rel=1e-5)


# ---- static friction and stick-slip ------------------------------------------------------


def stuck_with_force(plant: HydraulicPlant, y_mm: float, force_n: float) -> HydraulicState:
    """Rod at rest at y_mm, valve closed, chamber pressures giving net force `force_n`."""
    p = plant.params
    _, pb = p.rest_pressures_pa()
    pa = (force_n + pb * p.area_b_m2) / p.area_a_m2
    return HydraulicState(y_mm * 1e-3, 0.0, pa, pb, 0.0, 0.0)


@pytest.mark.parametrize("y_mm", [100.0, 5.0, 195.0])
@pytest.mark.parametrize("extending", [True, False])
def test_break_away_happens_exactly_at_the_static_friction_force(
    y_mm: float, extending: bool
) -> None:
    """A stuck rod stays stuck forever just below F_s(x) and moves just above it.

    F_s(x) = F_s·(1 + r·(e^(−x/L) + e^(−(stroke−x)/L))) rises towards the ends (Fig. 8a), so
    the threshold at 5 mm is larger than at mid-stroke. ±1e-9 relative around the threshold.
    """
    plant = HydraulicPlant()
    fs = plant.params.static_friction_n(y_mm, extending)
    sign = 1.0 if extending else -1.0
    below = stuck_with_force(plant, y_mm, sign * fs * (1 - 1e-9))
    assert run(plant, below, 0.0, 5.0).as_array().tolist() == below.as_array().tolist()
    above = stuck_with_force(plant, y_mm, sign * fs * (1 + 1e-9))
    moved = plant.step(above, 0.0, H)
    assert moved.v_m_s * sign > 0.0
    assert plant.params.static_friction_n(5.0, extending) > 1.5 * plant.params.static_friction_n(
        100.0, extending
    )


def test_slow_drive_shows_true_stick_slip_without_chatter_through_zero() -> None:
    """Just beyond the overlap the rod alternates between really stuck (v == 0.0 exactly) and
    slipping, always forwards: velocity never changes sign from one substep to the next."""
    plant = HydraulicPlant()
    _, rows = trajectory(plant, plant.initial_state(100.0), 1.03, 20000)
    v = rows[:, 1]
    stuck = v == 0.0
    assert stuck.sum() > 500  # really stops, many substeps at exactly zero
    assert np.sum(np.diff(stuck.astype(int)) == -1) > 50  # and breaks away again, repeatedly
    assert np.all(v >= 0.0)  # never a backward twitch
    assert rows[-1, 0] > 0.1 + 1e-4  # net forward progress


def test_friction_stops_the_rod_through_zero_without_chatter() -> None:
    """Coasting with the valve closed, the rod rings on the oil springs a few times (each
    half-cycle costs friction work), then stops for good: the velocity reverses a handful of
    times, never flips sign substep after substep, and ends exactly 0.0."""
    plant = HydraulicPlant()
    s0 = replace(plant.initial_state(100.0), v_m_s=0.05)
    s, rows = trajectory(plant, s0, 0.0, 20000)
    v = rows[:, 1]
    signs = np.sign(v[v != 0.0])
    reversals = int(np.sum(signs[:-1] != signs[1:]))
    assert reversals <= 10
    flips = (v[:-2] * v[1:-1] < 0.0) & (v[1:-1] * v[2:] < 0.0)
    assert not np.any(flips)  # no +,−,+ chatter
    assert s.v_m_s == 0.0
    assert np.all(v[-5000:] == 0.0)


# ---- energy ------------------------------------------------------------------------------


def oil_work_j(p0_pa: float, v0_m3: float, v_m3: float, beta_pa: float) -> float:
    """Work done by trapped oil expanding from V0 to V, with p(V) = p0 − β·ln(V/V0)."""
    return p0_pa * (v_m3 - v0_m3) - beta_pa * (v_m3 * math.log(v_m3 / v0_m3) - v_m3 + v0_m3)


def closed_valve_energy_j(
    p: HydraulicParams, s0: HydraulicState, x: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """Kinetic energy plus the potential of both trapped oil columns (closed valve)."""
    beta = p.bulk_modulus_bar * BAR
    stroke = p.stroke_mm * 1e-3
    va0 = p.dead_volume_a_cm3 * 1e-6 + p.area_a_m2 * s0.x_m
    vb0 = p.dead_volume_b_cm3 * 1e-6 + p.area_b_m2 * (stroke - s0.x_m)
    va = p.dead_volume_a_cm3 * 1e-6 + p.area_a_m2 * x
    vb = p.dead_volume_b_cm3 * 1e-6 + p.area_b_m2 * (stroke - x)
    kinetic = 0.5 * p.mass_kg * v * v
    work_a = s0.p_a_pa * (va - va0) - beta * (va * np.log(va / va0) - va + va0)
    work_b = s0.p_b_pa * (vb - vb0) - beta * (vb * np.log(vb / vb0) - vb + vb0)
    return np.asarray(kinetic - work_a - work_b)


@pytest.mark.parametrize("mass", ["1.5kg", "15kg"])
def test_integrator_creates_no_energy_in_the_free_oil_spring_oscillation(mass: str) -> None:
    """Valve closed, no friction: the mass rings on the two trapped oil columns,
    p(V) = p0 − β·ln(V/V0). Energy (kinetic + oil potential, closed form in x) keeps its
    envelope over 2 s (hundreds of periods); symplectic Euler's bounded error is O(ω·h)."""
    from sim_target.plants.linearise import hydraulic_natural_freq_hz

    p = frictionless(HydraulicParams.preset(mass))
    plant = HydraulicPlant(p)
    s0 = replace(plant.initial_state(100.0), v_m_s=0.2)
    _, rows = trajectory(plant, s0, 0.0, 20000)
    e = closed_valve_energy_j(p, s0, rows[:, 0], rows[:, 1])
    e0 = 0.5 * p.mass_kg * 0.2**2
    omega_h = 2 * math.pi * hydraulic_natural_freq_hz(p) * H
    assert e[-2000:].max() <= e[:2000].max() * (1 + 1e-6)
    assert e.max() <= e0 * (1 + omega_h)
    # viscous friction alone makes it decay
    damped = HydraulicPlant(
        replace(
            p, viscous_friction_extend_n_s_per_m=300.0, viscous_friction_retract_n_s_per_m=300.0
        )
    )
    _, rows = trajectory(damped, s0, 0.0, 20000)
    e = closed_valve_energy_j(p, s0, rows[:, 0], rows[:, 1])
    assert e[-2000:].max() < 0.05 * e[:2000].max()


@pytest.mark.parametrize("restitution", [1.0, 0.3])
def test_bouncing_on_an_end_stop_creates_no_energy(restitution: float) -> None:
    """Soft oil (big dead volumes, low β), no friction: the rod bounces between the rigid
    stop and the oil spring. With restitution 1 the energy envelope stays put over ~50
    impacts; with 0.3 each impact keeps ≤ 0.3² of the kinetic energy, so it only falls."""
    p = replace(
        frictionless(HydraulicParams.preset("1.5kg")),
        bulk_modulus_bar=100.0,
        dead_volume_a_cm3=2000.0,
        dead_volume_b_cm3=2000.0,
        end_stop_restitution=restitution,
    )
    plant = HydraulicPlant(p)
    s0 = replace(plant.initial_state(0.5), v_m_s=-0.3)
    _, rows = trajectory(plant, s0, 0.0, 20000)
    x, v = rows[:, 0], rows[:, 1]
    assert 0.0 <= x.min() < 1e-5  # it reaches the stop and never passes it
    impacts = (v[:-1] < 0.0) & (v[1:] > 0.0) & (x[1:] < 1e-4)
    assert impacts.sum() >= 5
    e = closed_valve_energy_j(p, s0, rows[:, 0], rows[:, 1])
    if restitution == 1.0:
        assert e.max() <= e[0] * 1.05
        assert e[-2000:].max() <= e[:2000].max() * (1 + 1e-3)
    else:
        assert e[-2000:].max() < 0.1 * e[0]
        assert np.all(np.diff(e) <= 1e-3 * e[0])  # never a jump up


@pytest.mark.parametrize("w_volts", [10.0, -10.0])
def test_end_stops_hold_against_full_supply(w_volts: float) -> None:
    """Driven into an end at full opening, the rod rests exactly on the stop (rigid stops),
    v == 0.0, the driven chamber at supply pressure and the limit switch on."""
    plant = HydraulicPlant(HydraulicParams.preset("1.5kg"))
    p = plant.params
    s = run(plant, plant.initial_state(100.0), w_volts, 3.0)
    out = plant.outputs(s)
    assert s.v_m_s == 0.0
    if w_volts > 0:
        assert out.y_mm == p.stroke_mm
        assert out.limit_extended and not out.limit_retracted
        assert out.p_a_bar == pytest.approx(p.supply_pressure_bar, abs=1e-6)
    else:
        assert out.y_mm == 0.0
        assert out.limit_retracted and not out.limit_extended
        assert out.p_b_bar == pytest.approx(p.supply_pressure_bar, abs=1e-6)


def test_pressures_never_go_below_the_cavitation_floor() -> None:
    """Full ±10 V bang-bang on the light mass (hard decelerations): absolute pressure stays
    ≥ the cavitation floor (> 0 bar abs) in every substep."""
    plant = HydraulicPlant(HydraulicParams.preset("1.5kg"))
    p = plant.params
    s = plant.initial_state(100.0)
    lowest = math.inf
    for k in range(8):
        s, rows = trajectory(plant, s, 10.0 if k % 2 == 0 else -10.0, 3000)
        lowest = min(lowest, rows[:, 2].min(), rows[:, 3].min())
    floor_pa = (p.cavitation_floor_bar_abs - p.atmospheric_pressure_bar) * BAR
    assert lowest >= floor_pa
    assert lowest + p.atmospheric_pressure_bar * BAR > 0.0


# ---- numerics ----------------------------------------------------------------------------


def test_any_dt_is_split_into_equal_substeps_no_longer_than_the_step() -> None:
    plant = HydraulicPlant()
    assert plant.substeps(0.1) == 1000
    assert plant.substeps(1e-3) == 10
    assert plant.substeps(0.01234) == 124
    assert plant.substeps(1e-6) == 1
    s = plant.initial_state(100.0)
    assert plant.step(s, 4.0, 0.0) == s
    one = plant.step(s, 4.0, 0.1)
    many = s
    for _ in range(100):
        many = plant.step(many, 4.0, 1e-3)
    assert one.x_m == pytest.approx(many.x_m, rel=1e-9)
    assert one.p_a_pa == pytest.approx(many.p_a_pa, rel=1e-9)


@pytest.mark.parametrize("w_volts", [10.0, -10.0, 3.0])
def test_long_holds_never_leave_subnormal_numbers_in_the_state(w_volts: float) -> None:
    """Held against a stop, a chamber drains towards tank and the spool settles: those decays
    are snapped before they reach subnormal floats (which x86 computes ~100x slower)."""
    plant = HydraulicPlant()
    s = run(plant, plant.initial_state(100.0), w_volts, 10.0)
    for value in (s.x_m, s.v_m_s, s.p_a_pa, s.p_b_pa, s.spool_frac, s.spool_rate_per_s):
        assert value == 0.0 or abs(value) >= 1e-100, s


def test_same_inputs_give_bit_identical_states() -> None:
    """Determinism: the same input sequence (odd dts included) gives identical states."""
    plant_a, plant_b = HydraulicPlant(), HydraulicPlant.from_config({"mass": "15kg"})

    def go(plant: HydraulicPlant) -> list[HydraulicState]:
        s, out = plant.initial_state(50.0), []
        for k in range(200):
            s = plant.step(s, 5.0 * math.sin(0.1 * k) + 0.7, 0.1 + 1e-4 * (k % 7))
            out.append(s)
        return out

    assert go(plant_a) == go(plant_b)


def test_outputs_report_gauge_bar_mm_and_limit_switches() -> None:
    plant = HydraulicPlant()
    s = HydraulicState(0.0005, 0.01, 12.5 * BAR, 3.0 * BAR, 0.0, 0.0)
    out = plant.outputs(s)
    assert (out.y_mm, out.v_mm_s, out.p_a_bar, out.p_b_bar) == pytest.approx((0.5, 10.0, 12.5, 3.0))
    assert out.limit_retracted and not out.limit_extended
    mid = plant.outputs(plant.initial_state(100.0))
    assert not (mid.limit_retracted or mid.limit_extended)
    assert plant.outputs(plant.initial_state(199.5)).limit_extended
