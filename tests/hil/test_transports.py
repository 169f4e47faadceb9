"""The board and the daemon as two processes over each transport a user can run here.

Each test starts the virtual board (`hydrod sim` or `python -m sim_target`) and then
`hydrod run --duration 3` against it, and judges by what they emit: the daemon's exit status
and `finished` record, the board's state changes and final status, and the MCAP log.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from harness import Proc, Rig, answered, assert_misses_within_budget, unwrap_u8

DURATION_S = 3.0
PERIOD_S = 0.1
#: The base config starts the rod at 100 mm and the square wave high: r = 120 mm for 10 s.
Y0_MM = 100.0
STEP_MM = 20.0


def assert_clean_closed_loop_run(rig: Rig, board: Proc, daemon: Proc) -> Any:
    """What every transport must give: exit 0 at the duration, every cycle logged (misses,
    if any, within the daemon's budget), the loop closed (the rod follows the step), the
    board left disarmed and null."""
    assert daemon.returncode == 0, daemon.tail()
    (finished,) = daemon.named("finished")
    assert finished["reason"] == "duration"
    assert finished["fault"] is None
    # 3 s at 10 Hz: 30 cycles (±1 for where the duration boundary falls).
    assert abs(finished["cycles"] - DURATION_S / PERIOD_S) <= 1

    run = rig.read_log()
    assert not run.truncated
    cycle = run.samples["cycle"]
    assert run.n_samples == finished["cycles"]
    assert np.array_equal(cycle, np.arange(cycle.size))
    assert np.all(np.diff(unwrap_u8(run.samples["seq"].tolist())) == 1)
    assert_misses_within_budget(run, finished)
    assert np.all(run.samples["fault_code"] == 0)

    # The loop is closed over this link: the reference model (ωn = 4 rad/s, ζ = 1) is at
    # 1 - (1 + 4t)e^(-4t) = 99.9 % of the step after 3 s, so a working loop has the rod well
    # past half of the 20 mm step; with an open or broken loop it would stay at 100 mm.
    ok = answered(run)
    y = run.samples["y_mm"][ok]
    assert abs(y[0] - Y0_MM) < 0.5
    assert y[-1] - Y0_MM > STEP_MM / 2
    assert np.all(np.isfinite(run.samples["w_volts"][ok]))

    # The board saw the arm and the disarm, and stopped with the valve at null.
    states = [e["state"] for e in board.named("state_changed")]
    assert "ARMED" in states and states[-1] == "IDLE"
    assert board.stop() == 0
    (stopped,) = board.named("board_stopped")
    assert stopped["valve_volts"] == 0.0 and stopped["fault"] == "NONE"
    # Every SYNC the daemon logged reached the board.
    assert stopped["syncs"] >= run.n_samples
    return run


def test_udp_multicast_can_bus_between_two_processes(rig: Rig) -> None:
    """python-can udp_multicast on an interface-local ff11:: group: `hydrod sim` and
    `hydrod run` find each other on the bus, the handshake names the board, a 3 s run is clean."""
    cfg = rig.config()
    board = rig.start_board(cfg)
    ready = board.named("board_ready")[0]
    assert ready["transport"] == "can" and ready["interface"] == "udp_multicast"
    assert ready["channel"] == rig.group and ready["channel"].startswith("ff11:")
    daemon = rig.run_daemon(cfg, DURATION_S)
    identified = daemon.named("board_identified")[0]
    assert identified["board_id"] == ready["board_id"]
    assert rig.group in identified["driver"]
    assert_clean_closed_loop_run(rig, board, daemon)


def test_serial_link_over_a_pty_pair(rig: Rig) -> None:
    """A serial cable emulated by two pty pairs bridged by a separate process: the board
    (`python -m sim_target`) opens one device path, the daemon the other; COBS/CRC framing
    survives the trip and the 3 s run is clean with no link errors on the board."""
    cfg = rig.config(transport="serial")
    board = rig.start_board(cfg, via="module")
    ready = board.named("board_ready")[0]
    assert ready["transport"] == "serial"
    assert Path(ready["port"]).name == "board-tty"
    daemon = rig.run_daemon(cfg, DURATION_S)
    assert_clean_closed_loop_run(rig, board, daemon)
    (stopped,) = board.named("board_stopped")
    assert stopped["link_errors"] == 0


def test_two_runs_on_separate_groups_do_not_hear_each_other(rig: Rig, tmp_path: Path) -> None:
    """Two board/daemon pairs at once, each on its own group and port: each daemon logs only
    its own board (the boards start at different positions, so a crossed reply shows as a
    jump), and each board counts exactly its own daemon's SYNCs."""
    cfg_a = rig.config({"sim": {"y0_mm": 100.0, "board_id": 11}}, name="a.yaml")
    socket_a = rig.control_socket
    cfg_b = rig.config({"sim": {"y0_mm": 60.0, "board_id": 22}}, name="b.yaml")
    socket_b = rig.control_socket
    board_a = rig.start_board(cfg_a)
    board_b = rig.start_board(cfg_b)
    daemon_a = rig.start_daemon(cfg_a, DURATION_S, log_dir=tmp_path / "runs-a")
    daemon_b = rig.start_daemon(cfg_b, DURATION_S, log_dir=tmp_path / "runs-b")
    for daemon, board_id in ((daemon_a, 11), (daemon_b, 22)):
        assert daemon.wait(DURATION_S + 60) == 0, daemon.tail()
        assert daemon.named("board_identified")[0]["board_id"] == board_id
    for log_dir, y0_mm in ((tmp_path / "runs-a", 100.0), (tmp_path / "runs-b", 60.0)):
        run = rig.read_log(log_dir)
        y = run.samples["y_mm"][answered(run)]
        assert abs(y[0] - y0_mm) < 0.5
        # Both rods make the same +20 mm step, so they stay 40 mm apart: one reply from the
        # other board would be a jump of ~40 mm between two samples.
        assert np.max(np.abs(np.diff(y))) < 20.0
        assert np.all(np.diff(unwrap_u8(run.samples["seq"].tolist())) == 1)
    for sock, daemon in ((socket_a, daemon_a), (socket_b, daemon_b)):
        status = rig.status(sock)
        assert status["syncs"] == daemon.named("finished")[0]["cycles"]
    board_a.stop()
    board_b.stop()
