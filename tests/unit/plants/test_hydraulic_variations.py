"""Specification of the `hydraulic` plant's scenario options (sim_target/PLANTS.md): pressure-
loaded seal friction, a load change at a given time, encoder jitter, and the variation options
(friction scale and reversal, supply pressure and valve overlap scales)."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import pytest

from sim_target.plants.hydraulic import HydraulicParams, HydraulicPlant, HydraulicState

BAR = 1.0e5
H = 1.0e-4
FRICTION = (
    "static_friction_extend_n",
    "static_friction_retract_n",
    "coulomb_friction_extend_n",
    "coulomb_friction_retract_n",
    "viscous_friction_extend_n_s_per_m",
    "viscous_friction_retract_n_s_per_m",
)


def physical(s: HydraulicState) -> list[float]:
    return s.as_array().tolist()


def stuck_with_force(p: HydraulicParams, y_mm: float, force_n: float) -> HydraulicState:
    """At rest at y_mm, valve closed, p_B at its rest value and p_A giving the net force."""
    _, pb = p.rest_pressures_pa()
    return HydraulicState(
        y_mm * 1e-3, 0.0, (force_n + pb * p.area_b_m2) / p.area_a_m2, pb, 0.0, 0.0
    )


# ---- pressure-loaded seals ---------------------------------------------------------------


@pytest.mark.parametrize("extending", [True, False])
def test_pressure_loaded_seals_break_away_at_static_plus_f_times_the_pressure_sum(
    extending: bool,
) -> None:
    """F_s(p) = F_s + f·(p_A + p_B): with p_A = (F + p_B·A_B)/A_A the threshold force solves
    F* = (F_s + f·p_B·(1 + A_B/A_A)) / (1 ∓ f/A_A). Stuck at F*(1 - 1e-9), moving at
    F*(1 + 1e-9); the pressure-free threshold F_s is far below (the seals hold ~50 N more)."""
    f_n_per_bar = 1.0
    p = replace(HydraulicParams(), coulomb_friction_pressure_n_per_bar=f_n_per_bar)
    plant = HydraulicPlant(p)
    f = f_n_per_bar / BAR  # N/Pa
    _, pb = p.rest_pressures_pa()
    sign = 1.0 if extending else -1.0
    fs = p.static_friction_n(100.0, extending)
    threshold = (fs + f * pb * (1.0 + p.area_b_m2 / p.area_a_m2)) / (1.0 - sign * f / p.area_a_m2)
    assert threshold > fs + 40.0
    below = stuck_with_force(p, 100.0, sign * threshold * (1 - 1e-9))
    s = below
    for _ in range(50):
        s = plant.step(s, 0.0, 0.1)
    assert physical(s) == physical(below)
    above = stuck_with_force(p, 100.0, sign * threshold * (1 + 1e-9))
    assert plant.step(above, 0.0, H).v_m_s * sign > 0.0


def test_pressure_loaded_seals_raise_the_sliding_friction_by_f_times_the_pressure_sum() -> None:
    """Moving at a steady speed, the friction force is F_c + f·(p_A + p_B) + b·v (beyond the
    Stribeck region): read it off the force balance after the rod has settled."""
    p = replace(HydraulicParams(), coulomb_friction_pressure_n_per_bar=1.0)
    plant = HydraulicPlant(p)
    s = plant.initial_state(40.0)
    for _ in range(20):  # 2 s at +4 V: ~75 mm/s, far beyond v_s = 8 mm/s
        s = plant.step(s, 4.0, 0.1)
    a1 = s
    a2 = plant.step(a1, 4.0, H)
    force = a2.p_a_pa * p.area_a_m2 - a2.p_b_pa * p.area_b_m2
    accel = (a2.v_m_s - a1.v_m_s) / H
    friction = force - p.mass_kg * accel
    expected = (
        p.coulomb_friction_extend_n
        + (a1.p_a_pa + a1.p_b_pa) / BAR
        + p.viscous_friction_extend_n_s_per_m * a1.v_m_s
    )
    assert a1.v_m_s > 0.05
    assert friction == pytest.approx(expected, rel=0.02)


# ---- load change ---------------------------------------------------------------------------


def test_the_mass_steps_at_its_time_and_back() -> None:
    """15 kg, 1.5 kg from 1.0 s to 2.0 s: the run equals a 15 kg plant to 1.0 s, a 1.5 kg plant
    to 2.0 s, 15 kg again, bit for bit, also with steps that straddle the instants (0.3 s)."""
    p = replace(HydraulicParams(), mass_step_at_s=1.0, mass_step_kg=1.5, mass_step_back_at_s=2.0)
    plant = HydraulicPlant(p)
    heavy = HydraulicPlant(HydraulicParams())
    light = HydraulicPlant(replace(HydraulicParams(), mass_kg=1.5))
    assert [plant.mass_kg_at(round(t * 1e9)) for t in (0.0, 0.999, 1.0, 1.999, 2.0, 9.0)] == [
        15.0,
        15.0,
        1.5,
        1.5,
        15.0,
        15.0,
    ]
    s = plant.initial_state(100.0)
    ref = heavy.initial_state(100.0)
    for k in range(10):  # 0.3 s steps: 0.9 -> 1.2 and 1.8 -> 2.1 straddle the instants
        w = 3.0 if k % 2 else -2.0
        s = plant.step(s, w, 0.3)
        t0 = 0.3 * k
        if t0 < 0.95 < t0 + 0.3:
            ref = light.step(heavy.step(ref, w, 0.1), w, 0.2)
        elif t0 < 1.95 < t0 + 0.3:
            ref = heavy.step(light.step(ref, w, 0.2), w, 0.1)
        else:
            ref = (light if 1.0 <= t0 < 2.0 else heavy).step(ref, w, 0.3)
        assert physical(s) == physical(ref), k
    assert s.t_ns == 3_000_000_000 and s.steps == 10


def test_a_bad_load_change_is_refused() -> None:
    with pytest.raises(ValueError, match="mass_step_back_at_s"):
        HydraulicParams(mass_step_at_s=2.0, mass_step_kg=1.5, mass_step_back_at_s=1.0)
    with pytest.raises(ValueError, match="mass_step_kg"):
        HydraulicParams(mass_step_kg=-1.0)


# ---- encoder jitter -----------------------------------------------------------------------


def test_position_noise_is_plus_minus_one_count_equally_likely_and_reproducible() -> None:
    """position_noise_mm = one count: y is off by exactly -q, 0 or +q, each about a third of
    the steps; the same seed gives the same draws, another seed others; velocity, pressures
    and the limit switches are untouched."""
    q = 0.001
    p = replace(HydraulicParams(), position_noise_mm=q, position_noise_seed=7.0)
    plant, clean = HydraulicPlant(p), HydraulicPlant()
    s = plant.initial_state(100.0)
    offsets: list[int] = []
    for _ in range(3000):
        s = plant.step(s, 0.0, 0.001)
        noisy, true = plant.outputs(s), clean.outputs(s)
        offsets.append(round((noisy.y_mm - true.y_mm) / q))
        assert noisy.y_mm - true.y_mm == pytest.approx(offsets[-1] * q, abs=1e-12)
        assert (noisy.v_mm_s, noisy.p_a_bar, noisy.limit_extended) == (
            true.v_mm_s,
            true.p_a_bar,
            true.limit_extended,
        )
    counts = Counter(offsets)
    assert set(counts) == {-1, 0, 1}
    assert all(900 <= n <= 1100 for n in counts.values()), counts
    again = HydraulicPlant(p)
    assert [again.position_noise_mm(k) for k in range(1, 50)] == [
        plant.position_noise_mm(k) for k in range(1, 50)
    ]
    other = HydraulicPlant(replace(p, position_noise_seed=8.0))
    assert [other.position_noise_mm(k) for k in range(1, 50)] != [
        plant.position_noise_mm(k) for k in range(1, 50)
    ]
    with pytest.raises(ValueError, match="position_noise_seed"):
        HydraulicParams(position_noise_seed=1.5)


# ---- variation options ------------------------------------------------------------------


def test_variation_options_map_onto_the_physical_parameters() -> None:
    base = HydraulicParams.from_mapping({"mass": "1.5kg"})
    doubled = HydraulicParams.from_mapping({"mass": "1.5kg", "friction_scale": 2})
    for name in FRICTION:
        assert getattr(doubled, name) == 2.0 * getattr(base, name), name
    rev = HydraulicParams.from_mapping({"mass": "1.5kg", "friction_reversed": 1})
    assert (rev.static_friction_extend_n, rev.static_friction_retract_n) == (110.0, 150.0)
    assert (rev.coulomb_friction_extend_n, rev.coulomb_friction_retract_n) == (60.0, 80.0)
    assert rev.viscous_friction_extend_n_s_per_m == 600.0
    sag = HydraulicParams.from_mapping({"supply_pressure_scale": 0.7, "overlap_scale": 0.5})
    assert sag.supply_pressure_bar == pytest.approx(56.0)
    assert (sag.overlap_extend_frac, sag.overlap_retract_frac) == pytest.approx((0.05, 0.04))
    # overrides first, then the variations (reversal, then the scales)
    both = HydraulicParams.from_mapping(
        {"coulomb_friction_extend_n": 100, "friction_scale": 0.5, "friction_reversed": 1}
    )
    assert both.coulomb_friction_retract_n == 50.0
    assert base.mass_kg == 1.5 and doubled.mass_kg == 1.5


@pytest.mark.parametrize(
    ("mapping", "match"),
    [
        ({"friction_scale": 0}, "friction_scale"),
        ({"friction_reversed": 0.5}, "friction_reversed"),
        ({"friction_reversed": True}, "friction_reversed"),
        ({"overlap_scale": 12}, "overlap"),
        ({"supply_pressure_scale": -1}, "supply_pressure_scale"),
        ({"friction_scales": 2}, "unknown key"),
    ],
)
def test_bad_variation_options_are_refused_naming_the_key(
    mapping: dict[str, object], match: str
) -> None:
    with pytest.raises((ValueError, TypeError), match=match):
        HydraulicPlant.from_config(mapping)
