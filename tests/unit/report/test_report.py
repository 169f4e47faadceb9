"""Specification of `hydrod report`: figures of merit, friction comparison, figures, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hydrod.cli import main
from hydrod.logs import RunLogger, read_run
from hydrod.logs.schemas import tuple_logger
from hydrod.report import full_summary, make_report, plant_facts
from hydrod.report.friction import compare_friction
from hydrod.report.summary import find_steps, summarize

T0_NS = 1_765_000_000_000_000_000
PERIOD_S = 0.1
AREA_A, AREA_B, MASS = 1256.6, 942.5, 15.0  # mm², mm², kg
N_PER_V = 100.0

MRAC_FIELDS = [
    "cycle",
    "t_mono_ns",
    "r_mm",
    "x_mm",
    "y_mm",
    "e_mm",
    "p_a_bar",
    "p_b_bar",
    "u_volts",
    "sigma_volts",
    "w_volts",
    "theta_0",
    "theta_1",
    "theta_2",
    "lateness_us",
    "sync_to_cmd_us",
    "missed",
]
PID_FIELDS = ["cycle", "t_mono_ns", "r_mm", "y_mm", "e_mm", "w_volts", "lateness_us"]

CONFIG = {
    "period_s": PERIOD_S,
    "rig": {
        "piston_area_a_mm2": AREA_A,
        "piston_area_b_mm2": AREA_B,
        "mass_kg": MASS,
        "friction_force_n_per_volt": N_PER_V,
    },
    "controller": {"nominal": {"a1": 1.9685, "a2": -0.9685, "b0": 0.2174, "b1": 0.0049}},
}


def square_run(n: int = 400, half_period_s: float = 10.0) -> list[dict[str, float]]:
    """A synthetic square-wave run with known error, friction and timing.

    r steps every half period; x follows r with a 1 s time constant; e decays after each step
    to a 0.05 mm plateau error; the pressures are built so that the friction from them is
    exactly 100 N/V times sigma (sigma = 0.3 V moving up, -0.2 V moving down).
    """
    rows = []
    x = 0.0
    for k in range(n):
        t = k * PERIOD_S
        r = 10.0 if int(t // half_period_s) % 2 == 0 else -10.0
        x += (r - x) * (1 - math.exp(-PERIOD_S / 1.0))
        since = t % half_period_s
        e = 0.05 + 1.0 * math.exp(-since / 0.5)
        y = x + e
        sigma = 0.3 if r > 0 else -0.2
        y_m_acc = 0.0  # y is not smooth; a from the data is used, so add m·a back below
        rows.append(
            {
                "cycle": k,
                "t_mono_ns": 10**12 + round(t * 1e9),
                "r_mm": r,
                "x_mm": x,
                "y_mm": y,
                "e_mm": e,
                "u_volts": 0.5 * e,
                "sigma_volts": sigma,
                "w_volts": 0.5 * e + sigma,
                "theta_0": 1.0 + 0.001 * k,
                "theta_1": -0.5,
                "theta_2": 0.2 * math.exp(-t / 10),
                "lateness_us": 20.0 + (k % 100),
                "sync_to_cmd_us": 300.0 + (k % 7),
                "missed": 0,
                "_acc": y_m_acc,
            }
        )
    # Pressures: F_friction + m·a = p_A·A_A − p_B·A_B with p_B fixed.
    t_s = np.arange(n) * PERIOD_S
    y_m = np.array([row["y_mm"] for row in rows]) / 1000.0
    acc = np.gradient(np.gradient(y_m, t_s), t_s)
    for row, a in zip(rows, acc, strict=True):
        force = N_PER_V * row["sigma_volts"] + MASS * a
        p_b = 20.0
        row["p_b_bar"] = p_b
        row["p_a_bar"] = (force / 0.1 + p_b * AREA_B) / AREA_A
        del row["_acc"]
    return rows


def write(
    tmp: Path,
    rows: list[dict[str, float]],
    fields: list[str],
    config: dict[str, object] | None = CONFIG,
    skip: set[int] | None = None,
    events: list[dict[str, object]] | None = None,
) -> Path:
    meta = {"config": {"json": json.dumps(config)}} if config is not None else {}
    logger = RunLogger(tmp, **tuple_logger(fields), metadata=meta)
    for k, row in enumerate(rows):
        if skip and k in skip:
            continue
        logger.log_sample(T0_NS + int(k * PERIOD_S * 1e9), [row[f] for f in fields])
    for ev in events or []:
        logger.log_event(T0_NS, ev)
    logger.close()
    return logger.paths[0]


def test_steps_and_plateaus_are_found_in_a_square_reference() -> None:
    """Every change of r is a step; each complete plateau ends just before the next step."""
    r = np.array([1.0] * 5 + [2.0] * 5 + [1.0] * 5)
    steps = find_steps(r)
    assert steps.step_idx.tolist() == [5, 10]
    assert steps.plateau_ends.tolist() == [4, 9, 14]
    assert find_steps(r[:12]).plateau_ends.tolist() == [4, 9]  # a short last plateau is left out
    assert find_steps(np.linspace(0, 1, 50)).continuous


def test_summary_figures_of_merit_match_the_constructed_run(tmp_path: Path) -> None:
    """The synthetic run's known errors come back: plateau error 0.05 mm, gaps counted."""
    rows = square_run()
    run = read_run(write(tmp_path, rows, MRAC_FIELDS, skip={50, 51}))
    s = summarize(run)
    assert s["cycles"] == 398
    assert s["missing_cycles"] == 2
    e = np.array([row["e_mm"] for k, row in enumerate(rows) if k not in (50, 51)])
    assert s["rms_error_mm"] == pytest.approx(float(np.sqrt(np.mean(e**2))), rel=1e-6)
    assert s["max_abs_error_mm"] == pytest.approx(1.05, abs=1e-6)
    assert s["steady_state_error_mm"] == pytest.approx(0.05, abs=1e-4)
    # Motion: 3 s after each step, where the error has its transient; rest: the plateau.
    assert s["rms_error_motion_mm"] > 3 * s["rms_error_rest_mm"]
    assert s["rms_error_rest_mm"] == pytest.approx(0.05, abs=0.01)
    lat = np.array([row["lateness_us"] for k, row in enumerate(rows) if k not in (50, 51)])
    assert s["lateness_p99_us"] == pytest.approx(float(np.percentile(lat, 99)), abs=1e-3)
    assert s["faults"] == []


def test_friction_from_pressures_matches_the_estimate_in_newtons(tmp_path: Path) -> None:
    """F = p_A·A_A − p_B·A_B − m·a equals σ·(N/V) when the pressures were built that way."""
    run = read_run(write(tmp_path, square_run(), MRAC_FIELDS))
    cmp = compare_friction(run)
    assert cmp.problems == []
    assert cmp.facts.source["area_a_mm2"] == "config rig.piston_area_a_mm2"
    assert cmp.measured_n is not None and cmp.estimated_n is not None
    np.testing.assert_allclose(cmp.measured_n, cmp.estimated_n, atol=1e-6)
    assert cmp.stats()["correlation"] == pytest.approx(1.0, abs=1e-6)


def test_missing_plant_facts_are_reported_not_guessed(tmp_path: Path) -> None:
    """Without areas and mass in the config there is no measured friction, and it says so."""
    run = read_run(write(tmp_path, square_run(100), MRAC_FIELDS, config={"period_s": 0.1}))
    cmp = compare_friction(run)
    assert cmp.measured_n is None
    assert any("config lacks area_a_mm2, area_b_mm2, mass_kg" in p for p in cmp.problems)
    assert any("no N/V factor" in p for p in cmp.problems)
    summary = full_summary(run, cmp)
    assert summary["friction"]["rms_difference_n"] is None


def test_nominal_model_gives_the_documented_newton_per_volt_factor() -> None:
    """Without an explicit factor: m·K/τ from the nominal model (15 kg Table 1)."""
    facts = plant_facts(
        {
            "period_s": 0.1,
            "rig": {"mass_kg": 15.0},
            "controller": {"nominal": {"a1": 1.9685, "a2": -0.9685, "b0": 0.2174, "b1": 0.0049}},
        }
    )
    k_m_s = (0.2174 + 0.0049) / (0.1 * (1 - 0.9685)) / 1000
    tau = -0.1 / math.log(0.9685)
    assert facts.n_per_volt == pytest.approx(15.0 * k_m_s / tau)
    assert facts.source["n_per_volt"] == "nominal model: m·K/τ"


def test_sim_runs_take_areas_and_mass_from_the_virtual_board_plant() -> None:
    """A sim config names its plant; the hydraulic plant's bore/rod give the areas."""
    facts = plant_facts(
        {
            "link": {
                "kind": "sim",
                "board": {
                    "plant": {"name": "hydraulic", "mass": "15kg", "bore_mm": 40.0, "rod_mm": 20.0}
                },
            }
        }
    )
    assert facts.area_a_mm2 == pytest.approx(math.pi / 4 * 40.0**2)
    assert facts.area_b_mm2 == pytest.approx(math.pi / 4 * (40.0**2 - 20.0**2))
    assert facts.mass_kg == 15.0
    t1 = plant_facts(
        {"link": {"kind": "sim", "board": {"plant": {"name": "table1", "mass": "1.5kg"}}}}
    )
    assert t1.mass_kg == 1.5 and t1.n_per_volt == 100.0


def test_pid_run_without_theta_or_sigma_still_reports(tmp_path: Path) -> None:
    """Missing fields (a PID run) are named in the figures, never a crash."""
    rows = square_run(120)
    path = write(tmp_path / "log", rows, PID_FIELDS, config=None)
    report = make_report(path, tmp_path / "fig")
    assert [p.name for p in report.figures] == [
        "fig9_displacement.png",
        "fig10_error.png",
        "fig12_friction.png",
        "timing.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in report.figures)
    assert report.summary["rms_error_mm"] is not None
    assert "sigma_volts not logged: no estimated friction" in report.summary["friction"]["problems"]


def test_report_reads_a_truncated_log(tmp_path: Path) -> None:
    """A crashed log (cut mid-file) still gives a summary, marked truncated."""
    path = write(tmp_path / "log", square_run(), MRAC_FIELDS)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    report = make_report(cut, None)
    assert report.summary["truncated"] is True
    assert 0 < report.summary["cycles"] < 400


def test_cli_json_summary_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`hydrod report RUN --json` prints one JSON object with the required keys."""
    path = write(
        tmp_path / "log",
        square_run(200),
        MRAC_FIELDS,
        events=[{"kind": "fault", "code": "OVER_PRESSURE", "reason": "p_a 260 bar", "cycle": 150}],
    )
    assert main(["report", str(path), "--out", str(tmp_path / "fig"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "cycles",
        "missing_cycles",
        "rms_error_mm",
        "rms_error_second_half_mm",
        "max_abs_error_mm",
        "steady_state_error_mm",
        "rms_error_motion_mm",
        "rms_error_rest_mm",
        "lateness_p99_us",
        "faults",
    ):
        assert key in out, key
    assert out["faults"][0]["code"] == "OVER_PRESSURE"
    assert len(out["figures"]) == 4
    assert main(["report", str(path), "--no-figures"]) == 0
    table = capsys.readouterr().out
    assert "RMS error" in table and "faults" in table and "OVER_PRESSURE" in table


def test_cli_rejects_missing_and_non_mcap_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Bad input: a clear error naming the file, exit status 1."""
    assert main(["report", str(tmp_path / "nope.mcap")]) == 1
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"PK\x03\x04 zip, not mcap")
    assert main(["report", str(junk), "--json"]) == 1
    assert "not an MCAP file" in capsys.readouterr().err


def test_fitted_factor_recovers_the_constructed_newton_per_volt(tmp_path: Path) -> None:
    """The least-squares N/V over moving samples is the factor the pressures were built with."""
    config = {k: v for k, v in CONFIG.items() if k != "rig"}
    config["rig"] = {"piston_area_a_mm2": AREA_A, "piston_area_b_mm2": AREA_B, "mass_kg": MASS}
    cmp = compare_friction(read_run(write(tmp_path, square_run(), MRAC_FIELDS, config=config)))
    assert not cmp.factor_is_explicit  # only the nominal model's m·K/τ is available
    assert cmp.fitted_n_per_volt() == pytest.approx(N_PER_V, rel=1e-9)
    assert cmp.stats()["fitted_n_per_volt"] == pytest.approx(N_PER_V, rel=1e-9)
