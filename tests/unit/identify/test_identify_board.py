"""`hydrod identify` over the real board path: the daemon's driver, a virtual board process.

The board runs in lockstep (its plant advances one period per SYNC) over a pty, so the whole
identification takes seconds; it is the same driver, protocol and safety checks as on a rig.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from hydrod.cli import main
from hydrod.commands.identify import limits_from_config, plant_target
from hydrod.config import load_config
from hydrod.identify import IdentOptions, identify
from hydrod.identify.board_target import BoardFaultError, BoardTarget
from hydrod.identify.target import TargetError
from sim_target.plants.table1 import TABLE1_COEFFICIENTS

pytestmark = pytest.mark.slow


def board_config(tmp_path: Path, **board: Any) -> Path:
    data = {
        "link": {
            "kind": "sim",
            "transport": "serial",
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1", "mass": "15kg"},
                "y0_mm": 100.0,
                **board,
            },
        },
        "period_s": 0.1,
        "time_scale": 1000,
        "safety": {"position_min_mm": 5.0, "position_max_mm": 195.0},
    }
    path = tmp_path / "board.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_identification_over_the_virtual_board_recovers_table1(tmp_path: Path) -> None:
    """Driver + protocol + board process: Table 1 at the README's accuracy (the lag pole
    a = −a2 within 0.002 %, b0 within 0.2 %; measured 0.0011 % and 0.17 %, as in-process),
    friction within 5 %."""
    cfg = load_config(board_config(tmp_path))
    target = BoardTarget(cfg)
    target.open()
    try:
        result = identify(
            target, limits_from_config(cfg), plant_target(cfg)[1], IdentOptions(velocity_repeats=1)
        )
    finally:
        target.close()
    assert target.missed == 0
    _, a1, a2, b0, b1 = TABLE1_COEFFICIENTS["15kg"]
    arx = result.arx
    assert abs(arx.a - (-a2)) <= 2e-5 * abs(a2)
    assert (arx.a1, arx.a2) == pytest.approx((1.0 + arx.a, -arx.a))
    assert abs(arx.a1 - a1) <= 2e-5 * abs(a1)
    assert abs(arx.b0 - b0) <= 0.002 * abs(b0)
    assert abs(arx.b1 - b1) <= 0.05 * abs(b0)
    for got, true in (
        (result.f_s_pos_volts, 1.0),
        (result.f_s_neg_volts, 0.6),
        (result.f_c_pos_volts, 0.5),
        (result.f_c_neg_volts, 0.3),
    ):
        assert abs(got - true) <= 0.05 * true


def test_a_board_fault_stops_the_identification_with_the_valve_null(tmp_path: Path) -> None:
    """A pressure transducer failing mid-run: BoardFaultError, board disarmed and stopped."""
    path = board_config(
        tmp_path,
        faults=[
            {
                "after_syncs": 60,
                "fault": {"kind": "pressure", "channel": "a", "mode": "out_of_range"},
            }
        ],
    )
    cfg = load_config(path)
    target = BoardTarget(cfg)
    target.open()
    try:
        with pytest.raises(BoardFaultError):
            identify(target, limits_from_config(cfg), None, IdentOptions(velocity_repeats=1))
        assert target.core.latched is not None
        last = target.driver.sent_commands[-1]
        assert last.dac_counts == 0
    finally:
        target.close()
    assert not target.driver.connected


def test_cli_board_path_exit_status_on_a_fault(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = board_config(
        tmp_path,
        faults=[
            {
                "after_syncs": 40,
                "fault": {"kind": "pressure", "channel": "b", "mode": "out_of_range"},
            }
        ],
    )
    assert main(["identify", "--config", str(path)]) == 1
    assert "failed" in capsys.readouterr().err


def test_a_board_of_another_protocol_version_is_refused_and_its_process_stopped(
    tmp_path: Path,
) -> None:
    """A virtual board speaking protocol v1: open() raises TargetError naming the mismatch
    (which `hydrod identify` reports with exit 3, not a traceback), and the board process that
    open() started is stopped again."""
    cfg = load_config(board_config(tmp_path, protocol_version=1))
    target = BoardTarget(cfg)
    try:
        with pytest.raises(TargetError, match="protocol version mismatch"):
            target.open()
        assert not target.driver.connected
        assert target.driver.pid is None  # type: ignore[attr-defined]
    finally:
        target.close()
