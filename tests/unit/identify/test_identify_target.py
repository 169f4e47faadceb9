"""Specification of `PlantTarget`: a sim plant behind the board's measurement chain."""

from __future__ import annotations

import pytest
from ident_builders import T, table1_target

from firmware_protocol.scaling import Calibration
from hydrod.identify import IdentTarget, PlantTarget, TargetError
from hydrod.identify.target import TransducerNoise
from sim_target.plants.table1 import Table1Plant


def test_is_an_ident_target() -> None:
    """PlantTarget satisfies the transport-independent IdentTarget protocol."""
    assert isinstance(table1_target(), IdentTarget)


def test_response_appears_one_sample_after_the_command() -> None:
    """y(k+1) is the response to w(k): the command after sample k moves sample k+1 (d = 1)."""
    target = table1_target()
    first = target.sample()
    target.command(2.0)  # beyond break-away (1.0 V): m = 1.0 V
    second = target.sample()
    # Table 1, 15 kg, from rest: D(1) = b0 (w − f_s+) = 0.2174 mm, quantised to 1 µm.
    assert second.y_mm - first.y_mm == pytest.approx(0.217, abs=1e-9)
    assert second.t_s == pytest.approx(T)


def test_position_is_quantised_to_encoder_counts() -> None:
    """Positions come back as whole encoder counts of the calibration."""
    plant = Table1Plant.from_config({"mass": "15kg"})
    cal = Calibration(encoder_mm_per_count=0.01)
    target = PlantTarget(plant, cal, T, 100.0)
    target.sample()
    target.command(1.3)
    y = target.sample().y_mm
    assert y == pytest.approx(round(y / 0.01) * 0.01, abs=1e-12)
    assert y != 100.0


def test_pressures_are_quantised_to_adc_counts_and_noise_is_seeded() -> None:
    """Pressures are whole ADC counts; the same seed gives the same noisy samples."""
    cal = Calibration()
    step = cal.pressure_full_scale_bar / cal.adc_max

    def run(seed: int) -> list[float]:
        plant = Table1Plant.from_config({"mass": "15kg"})
        target = PlantTarget(plant, cal, T, 100.0, TransducerNoise(0.2, 0.2, 0.0, 0.0, seed))
        out = []
        for _ in range(5):
            out.append(target.sample().p_a_bar)
            target.command(0.0)
        return out

    a = run(1)
    assert a == run(1)
    assert a != run(2)
    for p in a:
        assert p / step == pytest.approx(round(p / step), abs=1e-9)


def test_non_finite_command_is_refused() -> None:
    target = table1_target()
    target.sample()
    with pytest.raises(TargetError, match="not finite"):
        target.command(float("nan"))


def test_rejects_a_bad_period() -> None:
    plant = Table1Plant.from_config({"mass": "15kg"})
    with pytest.raises(ValueError, match="period_s"):
        PlantTarget(plant, Calibration(), 0.0, 100.0)
