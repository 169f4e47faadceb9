"""A third-party client on the bus: python-can's own recorder sees what the MCAP log says.

`python -m can.logger` (python-can's CLI, nothing of hydrod's) records the udp_multicast channel
while `hydrod sim` and `hydrod run` talk on it. The recording is read back with python-can's
LogReader and decoded with firmware_protocol/hydrod_board.dbc through cantools, i.e. the way a
rig engineer with a bus analyser and the DBC file would see the traffic. It must give exactly
the SYNC / SAMPLE / VALVE_CMD sequence the daemon's MCAP log holds, field for field in raw
units (seq, encoder counts, raw pressures, status, board time, DAC counts).
"""

from __future__ import annotations

import signal
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from harness import REPO, Rig, answered, assert_misses_within_budget

DBC = REPO / "firmware_protocol" / "hydrod_board.dbc"
DURATION_S = 3.0


def decode_recording(path: Path, db: Any) -> list[tuple[str, dict[str, Any]]]:
    """(message name, decoded raw signals) for every frame in the recording, in order."""
    out = []
    for frame in can.LogReader(str(path)):
        try:
            msg = db.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            pytest.fail(f"frame id 0x{frame.arbitration_id:x} is not in {DBC.name}")
        out.append(
            (
                msg.name,
                db.decode_message(
                    frame.arbitration_id, bytes(frame.data), decode_choices=False, scaling=False
                ),
            )
        )
    return out


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_can_logger_recording_decoded_with_the_dbc_matches_the_mcap_log(
    rig: Rig, suffix: str
) -> None:
    """Recorded with `python -m can.logger -i udp_multicast -c <group>` (.log, .asc and .blf),
    decoded with the DBC: one SYNC per logged cycle with the same seq; SAMPLE_A and SAMPLE_B
    per answered SYNC carrying the logged encoder count, raw pressures, status and board time; one
    VALVE_CMD per SYNC with the logged DAC counts; after the last cycle the valve null and
    DISARM; ARM before the first SYNC."""
    cfg = rig.config()
    recording = rig.workdir / f"bus{suffix}"
    assert rig.group is not None and rig.group.startswith("ff11:")
    logger = rig.spawn(
        "can.logger",
        [
            sys.executable,
            "-m",
            "can.logger",
            "-i",
            "udp_multicast",
            "-c",
            rig.group,
            "--bus-kwargs",
            f"port={rig.udp_port}",
            "-f",
            str(recording),
        ],
    )
    logger.wait_for_stdout("Can Logger (Started", timeout_s=30)
    board = rig.start_board(cfg)
    daemon = rig.run_daemon(cfg, DURATION_S)
    assert daemon.returncode == 0, daemon.tail()
    board.stop()
    logger.signal(signal.SIGINT)  # the logger's own way to stop: it closes the file cleanly
    assert logger.wait(20) == 0, logger.stdout + logger.stderr

    run = rig.read_log()
    s = run.samples
    frames = decode_recording(recording, cantools.database.load_file(str(DBC)))
    names = [n for n, _ in frames]

    syncs = [f["seq"] for n, f in frames if n == "SYNC"]
    assert syncs == s["seq"].tolist()

    halves: dict[str, dict[int, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for n, f in frames:
        if n in ("SAMPLE_A", "SAMPLE_B"):
            halves[n][f["seq"]].append(f)
    cmds = [f for n, f in frames if n == "VALVE_CMD"]
    cycle_cmds = cmds[: run.n_samples]
    # seq is a u8 and a run of 30 cycles does not wrap: one frame of each kind per seq.
    assert run.n_samples < 256
    ok = answered(run)
    assert_misses_within_budget(run, daemon.named("finished")[0])
    for k in range(run.n_samples):
        seq = int(s["seq"][k])
        assert (cycle_cmds[k]["seq"], cycle_cmds[k]["dac_counts"]) == (seq, s["dac_counts"][k])
        if not ok[k]:
            continue  # the daemon gave up on this SAMPLE (late or lost): nothing to compare
        (a,) = halves["SAMPLE_A"][seq]
        (b,) = halves["SAMPLE_B"][seq]
        assert (a["encoder_count"], a["p_a_raw"], a["status"]) == (
            s["encoder_count"][k],
            s["p_a_raw"][k],
            s["status"][k],
        ), k
        assert (b["p_b_raw"], b["board_time_us"]) == (s["p_b_raw"][k], s["t_board_us"][k]), k
        assert b["fault"] == 0
    # The run moved the valve (this is not a run of zeros) and the rod (encoder counts).
    assert np.any(s["dac_counts"] != 0) and np.ptp(s["encoder_count"][ok]) > 1000

    # Order on the wire: ARM before the first SYNC, and the stop: valve null, then DISARM.
    commands = [(i, f["command"]) for i, (n, f) in enumerate(frames) if n == "COMMAND"]
    arm_at = next(i for i, c in commands if c == 1)
    assert arm_at < names.index("SYNC")
    disarm_at = next(i for i, c in commands if c == 2 and i > arm_at)
    last_sync = len(names) - 1 - names[::-1].index("SYNC")
    assert disarm_at > last_sync
    null_cmds = [
        i
        for i, (n, f) in enumerate(frames)
        if n == "VALVE_CMD" and f["dac_counts"] == 0 and last_sync < i < disarm_at
    ]
    assert null_cmds, "no valve-null command between the last SYNC and DISARM"
    # The recorder saw the handshake too: HELLO answered by IDENTIFY with the board's id.
    ident = next(f for n, f in frames if n == "IDENTIFY")
    assert ident["board_id"] == board.named("board_ready")[0]["board_id"]
    assert names.index("HELLO") < names.index("IDENTIFY") < arm_at
