"""SocketCAN: the board and the daemon on vcan0, as on a rig PC with `can0`.

Marked `vcan`: tests/conftest.py skips these where vcan0 is missing; .ci/run runs them inside
CI's VM (docs/vcan.md), where Python is 15-40x slower than here. So: the table1 plant (cheap), a
short real-time run (3 s of 10 Hz), start-up timeouts of minutes, and one board/daemon pair
per test. While they run, this test process is a third node on the bus (python-can socketcan,
like `candump`) and checks the traffic against the MCAP log.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import can
import numpy as np
import pytest
from harness import Rig, answered, assert_misses_within_budget, unwrap_u8

from firmware_protocol import CanDecoder
from firmware_protocol.errors import ProtocolError
from firmware_protocol.messages import CommandMsg, Sample, Sync, ValveCmd

pytestmark = pytest.mark.vcan

DURATION_S = 3.0
START_TIMEOUT_S = 240.0  # python start-up and the first imports over 9p in the VM
NODE_ID = 5  # not the default 1, so a frame of another run on vcan0 cannot be taken for ours


class Listener:
    """A passive node on vcan0 that decodes every frame for `NODE_ID` with firmware_protocol."""

    def __init__(self) -> None:
        self.bus = can.Bus(interface="socketcan", channel="vcan0")
        self.host = CanDecoder(NODE_ID, accept="host")
        self.board = CanDecoder(NODE_ID, accept="board")
        self.messages: list[Any] = []
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self.bus.recv(0.1)
            if frame is None:
                continue
            for dec in (self.host, self.board):
                try:
                    msg = dec.feed(frame)
                except ProtocolError as exc:  # a bad frame is a finding, not noise
                    self.errors.append(str(exc))
                    continue
                if msg is not None:
                    self.messages.append(msg)
                    break

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.shutdown()


def test_socketcan_vcan0_run_between_two_processes(rig: Rig) -> None:
    """`hydrod sim` and `hydrod run` on socketcan vcan0 (node 5): exit 0 after 3 s, every cycle
    logged without a gap in cycle or SYNC seq (misses within budget); a third node on the bus
    saw one SYNC per logged cycle with the same seq, the samples the log holds, one VALVE_CMD
    per cycle with the logged DAC counts, ARM before the first SYNC and DISARM after the last;
    the rod followed the 20 mm step (more than half of it within 3 s: the reference model is
    at 99.9 %)."""
    node = {"node_id": NODE_ID}
    cfg = rig.config({"link": node, "sim": {"transport": node}}, transport="vcan")
    listener = Listener()
    try:
        board = rig.start_board(cfg, timeout_s=START_TIMEOUT_S)
        ready = board.named("board_ready")[0]
        assert (ready["interface"], ready["channel"], ready["node_id"]) == (
            "socketcan",
            "vcan0",
            NODE_ID,
        )
        daemon = rig.run_daemon(cfg, DURATION_S, timeout_s=DURATION_S + START_TIMEOUT_S)
        assert daemon.returncode == 0, daemon.tail()
        time.sleep(0.5)  # let the last frames reach the listener
    finally:
        listener.close()
    (finished,) = daemon.named("finished")
    assert finished["reason"] == "duration" and finished["fault"] is None

    run = rig.read_log()
    s = run.samples
    n = run.n_samples
    assert n == finished["cycles"] and abs(n - DURATION_S / 0.1) <= 1
    assert np.array_equal(s["cycle"], np.arange(n))
    assert np.all(np.diff(unwrap_u8(s["seq"].tolist())) == 1)
    assert np.all(s["fault_code"] == 0)
    # Python in the VM is 15-40x slower: a reply may miss the 50 ms sample timeout now and
    # then; the daemon logs the cycle as missed and copes, within its budget.
    ok = answered(run)
    assert_misses_within_budget(run, finished, max_fraction=0.1)

    assert listener.errors == []
    msgs = listener.messages
    syncs = [m.seq for m in msgs if isinstance(m, Sync)]
    assert syncs == s["seq"].tolist()
    samples = {m.seq: m for m in msgs if isinstance(m, Sample)}
    cmds = [m for m in msgs if isinstance(m, ValveCmd)]
    for k in range(n):
        assert (cmds[k].seq, cmds[k].dac_counts) == (s["seq"][k], s["dac_counts"][k])
        if not ok[k]:
            continue
        smp = samples[int(s["seq"][k])]
        assert (smp.encoder_count, smp.p_a_raw, smp.p_b_raw) == (
            s["encoder_count"][k],
            s["p_a_raw"][k],
            s["p_b_raw"][k],
        )
    commands = [(i, m.command.name) for i, m in enumerate(msgs) if isinstance(m, CommandMsg)]
    first_sync = next(i for i, m in enumerate(msgs) if isinstance(m, Sync))
    last_sync = max(i for i, m in enumerate(msgs) if isinstance(m, Sync))
    assert any(c == "ARM" and i < first_sync for i, c in commands)
    assert any(c == "DISARM" and i > last_sync for i, c in commands)

    y = s["y_mm"][ok]
    assert y[-1] - y[0] > 10.0
    assert board.stop() == 0
    (stopped,) = board.named("board_stopped")
    assert stopped["valve_volts"] == 0.0 and stopped["syncs"] >= n
