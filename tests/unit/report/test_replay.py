"""Specification of hydrod.report.replay (a simpler replay than hydrod.replay, which backs the
`hydrod replay` command): bit-for-bit re-run of the controller on a logged run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hydrod.config import parse_config
from hydrod.daemon import build_control
from hydrod.logs import RunLogger, read_run
from hydrod.loop import sample_fields
from hydrod.report.replay import replay

T0_NS = 1_765_000_000_000_000_000
CONFIG = {"link": {"kind": "sim"}, "period_s": 0.1,
          "reference": {"kind": "square", "amplitude_mm": 10.0, "period_s": 10.0}}


def closed_loop_log(tmp: Path, n: int = 240, *, missed_at: int | None = None,
                    corrupt: tuple[int, str] | None = None, with_config: bool = True) -> Path:
    """Run the configured controller against an integrating plant and log like the loop.

    The plant moves 0.2 mm per volt per sample, read through a 0.001 mm encoder. At
    ``missed_at`` the sample is lost (NaN telemetry, missed = 1). ``corrupt`` = (cycle, field):
    that logged value is moved by one ulp, as a non-deterministic controller would.
    """
    cfg = parse_config(CONFIG)
    controller = build_control(cfg).controller
    cal = cfg.calibration.to_calibration()
    fields = sample_fields(controller)
    tel_names = controller.telemetry_fields
    lim = cfg.safety.max_valve_volts
    meta = {"config": {"json": json.dumps(cfg.model_dump(mode="json"))}} if with_config else {}
    logger = RunLogger(tmp, sample_fields=fields, metadata=meta)
    position_mm = 100.0
    controller.reset(round(position_mm / 0.001) * 0.001)
    for k in range(n):
        count = round(position_mm / 0.001)
        y = cal.counts_to_mm(count)
        r = 100.0 + (10.0 if (k // 50) % 2 == 0 else 0.0)
        row: dict[str, float | int] = {name: math.nan for name in fields}
        row.update(cycle=k, seq=k & 0xFF, t_mono_ns=10**12 + k * 100_000_000, fault_code=0,
                   missed=0)
        if k == missed_at:
            row["missed"] = 1
            row["dac_counts"] = 0
        else:
            w = controller.step(r, y)
            row.update(dict(zip(tel_names, controller.telemetry(), strict=True)))
            row["y_mm"] = y
            row["encoder_count"] = count
            w_applied = min(max(w, -lim), lim)
            row["dac_counts"] = cal.volts_to_dac(w_applied)
            position_mm += 0.2 * w_applied
        if corrupt is not None and corrupt[0] == k:
            row[corrupt[1]] = float(np.nextafter(row[corrupt[1]], math.inf))
        logger.log_sample(T0_NS + k * 100_000_000, [row[f] for f in fields])
    logger.close()
    return logger.paths[0]


def test_a_deterministic_run_replays_exactly(tmp_path: Path) -> None:
    """Every logged controller quantity and the DAC command come back bit for bit."""
    result = replay(read_run(closed_loop_log(tmp_path)))
    assert result.mismatch is None
    assert result.exact and result.cycles_compared == 240
    assert "w_volts" in result.quantities and "dac_counts" in result.quantities
    assert result.resets == 1


def test_a_missed_sample_is_skipped_without_resetting_the_controller(tmp_path: Path) -> None:
    """As in the loop: a lost sample holds the controller; replay stays exact across it."""
    result = replay(read_run(closed_loop_log(tmp_path, missed_at=120)))
    assert result.exact, result.mismatch and result.mismatch.describe()
    assert result.skipped_missed == 1 and result.resets == 1


def test_one_ulp_difference_names_the_first_cycle_and_quantity(tmp_path: Path) -> None:
    """A single bit changed in theta_2 at cycle 77 is found and named."""
    result = replay(read_run(closed_loop_log(tmp_path, corrupt=(77, "theta_2"))))
    assert not result.exact
    assert result.mismatch is not None
    assert (result.mismatch.cycle, result.mismatch.quantity) == (77, "theta_2")
