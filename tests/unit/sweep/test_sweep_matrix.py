"""Specification of the matrix file (hydrod/sweep/matrix.py) and of the shipped control
matrix, bench/scenarios/matrix.yaml (issue 15.1)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
from sweep_tiny import TINY

from hydrod.sweep.matrix import MatrixError, load_matrix, parse_matrix
from sim_target.plants.hydraulic import HydraulicPlant

SHIPPED = Path(__file__).resolve().parents[3] / "bench" / "scenarios" / "matrix.yaml"


def test_the_shipped_matrix_crosses_what_the_issue_asks_for() -> None:
    spec, variants = load_matrix(SHIPPED)
    assert len(variants) >= 48
    assert spec.duration_s == 120.0
    levels = {axis: {v.levels[axis] for v in variants} for axis in spec.axes}
    assert levels["load"] == {"15kg", "1.5kg", "15-1.5-15kg"}
    assert {
        "friction_x0.5",
        "friction_x2",
        "friction_reversed",
        "seal_pressure",
        "supply_85",
        "supply_70",
        "overlap_x0.5",
        "overlap_x2",
    } <= levels["plant"]
    assert levels["reference"] == {"square", "sine", "trapezoid", "step_0.05", "step_0.2", "step_1"}
    baselines = {n for n, c in spec.controllers.items() if c.baseline}
    assert baselines == {"pid", "pid_ff", "pid_ff_friction"}
    assert {"mrac_none", "mrac_static", "mrac_coulomb", "mrac_both"} <= set(spec.controllers)
    for v in variants:  # every variant's plant is buildable, with the encoder jitter on
        plant = HydraulicPlant.from_config(
            {k: val for k, val in v.config["link"]["board"]["plant"].items() if k != "name"}
        )
        assert plant.params.position_noise_mm == 0.001
    step = next(v for v in variants if v.levels["load"] == "15-1.5-15kg")
    assert step.mass == "15kg"  # tuned as the 15 kg load
    assert spec.friction_check is not None
    assert set(spec.friction_check.scenarios) == {"standard", "reversed_asymmetry", "coulomb_x2"}


def test_variants_are_the_crossed_levels_minus_the_exclusions() -> None:
    _, variants = parse_matrix(TINY)
    assert [v.name for v in variants] == [
        "15kg/nominal/square",
        "15kg/nominal/trapezoid",
        "15kg/nominal/too_far",
        "15kg/coulomb_x2/square",
        "15kg/coulomb_x2/trapezoid",
        "15kg/coulomb_x2/too_far",
    ]
    v = variants[3]
    assert v.config["link"]["board"]["plant"] == {
        "name": "table1",
        "mass": "15kg",
        "f_c_pos_volts": 1.0,
        "f_c_neg_volts": 0.6,
    }
    assert v.reference == {"kind": "square", "amplitude_mm": 5.0, "period_s": 10.0}
    assert "reference" not in v.config
    data = copy.deepcopy(TINY)
    data["exclude"] = [{"plant": ["coulomb_x2"], "reference": ["too_far", "square"]}]
    assert len(parse_matrix(data)[1]) == 4


def broken(**changes: Any) -> dict[str, Any]:
    data = copy.deepcopy(TINY)
    data.update(changes)
    return data


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (broken(version=2), "version 2"),
        (broken(exclude=[{"plant": ["nope"]}]), "exclude"),
        (broken(nominal={"15kg": "15kg/nominal/sine"}), "is not a variant"),
        (broken(nominal={}), "nominal"),
        (broken(controllers={}), "controllers"),
        (
            broken(
                axes={"reference": {"bad": {"reference": {"kind": "trapezoid", "ramp_s": 0.25}}}},
                nominal={},
                controllers={"mrac": {"controller": {"mode": "both"}}},
            ),
            "ramp_s",
        ),
        (broken(unknown_key=1), "unknown_key"),
        ([1, 2], "must be a mapping"),
    ],
)
def test_a_bad_matrix_is_refused_naming_the_problem(data: Any, message: str) -> None:
    with pytest.raises(MatrixError, match=message):
        parse_matrix(data, "m.yaml")


def test_a_missing_or_broken_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MatrixError, match="cannot read"):
        load_matrix(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("axes: [", encoding="utf-8")
    with pytest.raises(MatrixError, match="not valid YAML"):
        load_matrix(bad)
