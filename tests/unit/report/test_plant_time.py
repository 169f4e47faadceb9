"""`hydrod report` measures time in plant time: (cycle − first cycle) × period_s.

A lockstep run with ``time_scale`` 5 (what `hydrod demo` does) passes 0.1 s of plant time per
20 ms of wall time. Its time axis, its time windows (3 s of motion after each step, the second
half of the run, plateau lengths) and the acceleration in F = p_A·A_A − p_B·A_B − m·a must be
the plant's; only the loop's own timing (lateness etc.) stays on the wall clock.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hydrod.logs import RunLogger, read_run
from hydrod.logs.read import RunData
from hydrod.logs.schemas import tuple_logger
from hydrod.report import summarize
from hydrod.report.figures import fig_displacement, fig_error, fig_friction
from hydrod.report.friction import compare_friction
from hydrod.report.summary import time_axis

T0_NS = 1_765_000_000_000_000_000
PERIOD_S = 0.1
HALF_PERIOD_S = 10.0
AREA_A, AREA_B, MASS, N_PER_V = 1256.6, 942.5, 15.0, 100.0
FIELDS = [
    "cycle",
    "t_mono_ns",
    "r_mm",
    "x_mm",
    "y_mm",
    "e_mm",
    "p_a_bar",
    "p_b_bar",
    "sigma_volts",
    "w_volts",
    "theta_0",
    "lateness_us",
    "missed",
]
N_CYCLES = 400
SKIPPED = {50, 51}  # cycles never logged: the plant still advanced two periods


def since_step_s(cycle: int) -> float:
    return (cycle * PERIOD_S) % HALF_PERIOD_S


def plant_rows() -> list[dict[str, float]]:
    """A square-wave run in plant time: e decays from 1.05 mm (τ 0.5 s) to 0.05 mm after
    each step; pressures built so that friction from them is exactly 100 N/V × σ when a is
    taken in plant time."""
    rows: list[dict[str, float]] = []
    x = 0.0
    cycles = [k for k in range(N_CYCLES) if k not in SKIPPED]
    for k in cycles:
        t = k * PERIOD_S
        r = 10.0 if int(t // HALF_PERIOD_S) % 2 == 0 else -10.0
        x += (r - x) * (1 - math.exp(-PERIOD_S / 1.0))
        e = 0.05 + math.exp(-since_step_s(k) / 0.5)
        rows.append(
            {
                "cycle": k,
                "r_mm": r,
                "x_mm": x,
                "y_mm": x + e,
                "e_mm": e,
                "sigma_volts": 0.3 if r > 0 else -0.2,
                "w_volts": 0.5 * e,
                "theta_0": 1.0 + 0.001 * k,
                "lateness_us": 20.0 + k % 50,
                "missed": 0,
            }
        )
    t_s = np.array(cycles, dtype=float) * PERIOD_S
    y_m = np.array([row["y_mm"] for row in rows]) / 1000.0
    acc = np.gradient(np.gradient(y_m, t_s), t_s)
    for row, a in zip(rows, acc, strict=True):
        row["p_b_bar"] = 20.0
        row["p_a_bar"] = ((N_PER_V * row["sigma_volts"] + MASS * a) / 0.1 + 20.0 * AREA_B) / AREA_A
    return rows


def log_run(tmp: Path, time_scale: float, config_has_period: bool = True) -> RunData:
    """Log plant_rows() as a loop running ``time_scale`` times faster than real time would:
    monotonic and log times advance period_s / time_scale per cycle."""
    config: dict[str, object] = {
        "time_scale": time_scale,
        "rig": {
            "piston_area_a_mm2": AREA_A,
            "piston_area_b_mm2": AREA_B,
            "mass_kg": MASS,
            "friction_force_n_per_volt": N_PER_V,
        },
    }
    if config_has_period:
        config["period_s"] = PERIOD_S
    wall_period_ns = round(PERIOD_S / time_scale * 1e9)
    logger = RunLogger(
        tmp, **tuple_logger(FIELDS), metadata={"config": {"json": json.dumps(config)}}
    )
    for row in plant_rows():
        k = int(row["cycle"])
        values = {**row, "t_mono_ns": 10**12 + k * wall_period_ns}
        logger.log_sample(T0_NS + k * wall_period_ns, [values[f] for f in FIELDS])
    logger.close()
    return read_run(logger.paths[0])


def test_time_axis_is_cycle_times_period_not_the_wall_clock(tmp_path: Path) -> None:
    """At 5x the samples are 20 ms apart on the wall clock, yet t = cycle × 0.1 s, gaps
    (skipped cycles) included; the axis label says it is plant time and the speed-up."""
    run = log_run(tmp_path, time_scale=5.0)
    axis = time_axis(run)
    assert axis.basis == "cycle"
    np.testing.assert_allclose(axis.t_s, run.samples["cycle"] * PERIOD_S, rtol=0, atol=1e-12)
    assert "plant time" in axis.label and "5× real time" in axis.label
    assert time_axis(log_run(tmp_path / "rt", time_scale=1.0)).label == "time [s]"


def test_summary_windows_are_in_plant_time(tmp_path: Path) -> None:
    """The time-scaled run's figures of merit are those of the same run in real time: the
    3 s motion windows, the rest samples and the second half all come out in plant time, and
    only the wall duration differs (by the factor 5)."""
    fast = summarize(log_run(tmp_path / "fast", time_scale=5.0))
    real = summarize(log_run(tmp_path / "real", time_scale=1.0))
    assert fast["duration_s"] == pytest.approx((N_CYCLES - 1) * PERIOD_S)
    assert fast["wall_duration_s"] == pytest.approx((N_CYCLES - 1) * PERIOD_S / 5.0)
    assert fast["time_scale"] == 5.0 and fast["time_basis"] == "cycle"
    rows = plant_rows()
    e = np.array([row["e_mm"] for row in rows])
    moving = np.array([since_step_s(int(row["cycle"])) < 3.0 - 1e-9 for row in rows])
    assert fast["rms_error_motion_mm"] == pytest.approx(float(np.sqrt(np.mean(e[moving] ** 2))))
    assert fast["rms_error_rest_mm"] == pytest.approx(float(np.sqrt(np.mean(e[~moving] ** 2))))
    assert fast["rms_error_rest_mm"] == pytest.approx(0.05, abs=0.005)
    late = np.array([row["cycle"] * PERIOD_S >= (N_CYCLES - 1) * PERIOD_S / 2 for row in rows])
    assert fast["rms_error_second_half_mm"] == pytest.approx(float(np.sqrt(np.mean(e[late] ** 2))))
    for key in (
        "rms_error_mm",
        "rms_error_second_half_mm",
        "steady_state_error_mm",
        "rms_error_motion_mm",
        "rms_error_rest_mm",
        "lateness_p99_us",
        "duration_s",
    ):
        assert fast[key] == pytest.approx(real[key]), key


def test_friction_acceleration_is_taken_in_plant_time(tmp_path: Path) -> None:
    """F from the pressures equals σ × 100 N/V only if a = d²y/dt² is in plant time; on the
    wall clock of a 5x run m·a would be 25 times too large."""
    cmp = compare_friction(log_run(tmp_path, time_scale=5.0))
    assert cmp.measured_n is not None and cmp.estimated_n is not None
    np.testing.assert_allclose(cmp.measured_n, cmp.estimated_n, atol=1e-6)


def test_without_period_in_the_config_monotonic_time_is_scaled_up(tmp_path: Path) -> None:
    """A log whose config lacks period_s falls back to monotonic time × time_scale."""
    axis = time_axis(log_run(tmp_path, time_scale=5.0, config_has_period=False))
    assert axis.basis == "monotonic"
    assert axis.t_s[-1] == pytest.approx((N_CYCLES - 1) * PERIOD_S)


def test_figures_draw_against_plant_time(tmp_path: Path) -> None:
    """Fig. 9, 10 and 12 span the run's 39.9 s of plant time, labelled as plant time."""
    run = log_run(tmp_path, time_scale=5.0)
    for fig in (fig_displacement(run), fig_error(run), fig_friction(run, compare_friction(run))):
        ax = fig.axes[0]
        xs = np.concatenate(
            [line.get_xdata() for line in ax.get_lines() if np.size(line.get_xdata()) > 2]
        )
        assert float(np.max(xs)) == pytest.approx((N_CYCLES - 1) * PERIOD_S)
        assert any("plant time" in a.get_xlabel() for a in fig.axes)
