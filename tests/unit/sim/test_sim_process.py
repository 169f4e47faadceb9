"""The virtual board as its own process, driven from this test process as a host would:
over python-can udp_multicast (a unique ff11:: group and port per test) and over a pty pair.

Waits are generous upper bounds for a loaded CI machine, never speed assertions.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
import yaml
from sim_helpers import S, udp_endpoint, udp_transport

from firmware_protocol import CanLink, Link, SerialLink
from firmware_protocol.errors import CrcError
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    BoardHeartbeat,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    FaultCode,
    Hello,
    Identify,
    Message,
    Sample,
    Sync,
    ValveCmd,
)
from firmware_protocol.udp_multicast import open_bus
from sim_target.control import ControlError, query_status, send_fault
from sim_target.ptyport import PtyMasterPort

WAIT_S = 10.0


class BoardProc:
    """A running `python -m sim_target` with its stderr log lines collected."""

    def __init__(self, config_path: Path, argv: list[str] | None = None) -> None:
        cmd = argv or [sys.executable, "-m", "sim_target", "--config", str(config_path)]
        self.proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[dict[str, Any]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.put(line)

    def wait_event(self, event: str, timeout_s: float = WAIT_S) -> dict[str, Any]:
        while True:
            try:
                line = self.lines.get(timeout=timeout_s)
            except queue.Empty:
                raise AssertionError(f"no {event!r} log line; got {self.log}") from None
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                self.log.append({"raw": line})
                continue
            self.log.append(entry)
            if isinstance(entry, dict) and entry.get("event") == event:
                return dict(entry)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        self.proc.send_signal(sig)
        return self.proc.wait(WAIT_S)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(WAIT_S)


def write_config(tmp_path: Path, transport: dict[str, Any], **extra: Any) -> Path:
    cfg = {
        "transport": transport,
        "plant": {"name": "table1", "mass": "15kg"},
        "y0_mm": 20.0,
        "rng_seed": 5,
        "control_socket": str(tmp_path / "ctl.sock"),
        **extra,
    }
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def recv_until(
    link: Link, want: Callable[[Message], bool], timeout_s: float = WAIT_S
) -> list[Message]:
    """Everything received up to and including the first message `want` accepts."""
    got: list[Message] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = link.recv(0.1)
        if msg is None:
            continue
        got.append(msg)
        if want(msg):
            return got
    raise AssertionError(f"nothing wanted arrived; got {got}")


def hello_and_arm(link: Link) -> Identify:
    link.send(Hello(PROTOCOL_VERSION, S))
    got = recv_until(link, lambda m: isinstance(m, Identify))
    ident = got[-1]
    assert isinstance(ident, Identify)
    link.send(CommandMsg(Command.ARM, S))
    ack = recv_until(link, lambda m: isinstance(m, CommandAck))[-1]
    assert ack == CommandAck(Command.ARM, CommandResult.OK, BoardState.ARMED, S)
    return ident


def cycle(link: Link, seq: int, dac: int = 200) -> Sample:
    link.send(Sync(seq, S))
    sample = recv_until(link, lambda m: isinstance(m, Sample) and m.seq == seq)[-1]
    link.send(ValveCmd(seq, dac, S))
    assert isinstance(sample, Sample)
    return sample


# ---- CAN over udp_multicast ---------------------------------------------------------------


@pytest.fixture
def can_board(tmp_path: Path) -> Iterator[tuple[BoardProc, CanLink, Path]]:
    group, port = udp_endpoint()
    cfg = write_config(tmp_path, udp_transport(group, port, node_id=5))
    board = BoardProc(cfg)
    link: CanLink | None = None
    try:
        ready = board.wait_event("board_ready")
        assert ready["channel"] == group and ready["node_id"] == 5
        # The host's bus as hydrod opens it (group-bound: firmware_protocol.udp_multicast).
        link = CanLink(open_bus("udp_multicast", group, port=port), 5, role="host")
        yield board, link, tmp_path / "ctl.sock"
    finally:
        if link is not None:
            link.close()
        board.kill()


def test_board_process_answers_syncs_over_udp_multicast(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    board, link, _ = can_board
    ident = hello_and_arm(link)
    assert ident.protocol_version == PROTOCOL_VERSION and ident.command_timeout_ms == 300
    got = [cycle(link, k) for k in range(5)]
    assert [s.seq for s in got] == [0, 1, 2, 3, 4]
    assert all(s.fault == FaultCode.NONE for s in got)
    times = [s.board_time_us for s in got]
    assert times == sorted(times)
    assert board.stop(signal.SIGTERM) == 0
    stopped = board.wait_event("board_stopped")
    assert stopped["reason"] == "SIGTERM" and stopped["valve_volts"] == 0.0


def test_control_channel_drops_a_reply_and_reports_status(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    _, link, ctl = can_board
    hello_and_arm(link)
    cycle(link, 0)
    send_fault(ctl, {"kind": "drop_replies", "count": 1})
    link.send(Sync(1, S))
    link.send(ValveCmd(1, 0, S))  # the host answers on time even without the sample
    after = cycle(link, 2)
    link.send(Sync(3, S))
    seen = [
        m.seq
        for m in recv_until(link, lambda m: isinstance(m, Sample) and m.seq == 3)
        if isinstance(m, Sample)
    ]
    assert after.seq == 2 and 1 not in seen
    status = query_status(ctl)
    assert status["dropped"] == 1 and status["state"] == "ARMED"


def test_control_channel_refuses_a_bad_fault_naming_the_field(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    _, _, ctl = can_board
    with pytest.raises(ControlError, match="count"):
        send_fault(ctl, {"kind": "drop_replies", "count": -1})


def test_watchdog_trips_in_the_process_when_the_host_stops_commanding(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    _, link, ctl = can_board
    hello_and_arm(link)
    cycle(link, 0)
    got = recv_until(link, lambda m: isinstance(m, Fault))
    fault = got[-1]
    assert isinstance(fault, Fault) and fault.code == FaultCode.WATCHDOG
    link.send(Sync(1, S))
    sample = recv_until(link, lambda m: isinstance(m, Sample))[-1]
    assert isinstance(sample, Sample) and sample.fault == FaultCode.WATCHDOG
    assert query_status(ctl)["valve_volts"] == 0.0


def test_board_reset_announces_boot_and_needs_hello_again(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    _, link, ctl = can_board
    hello_and_arm(link)
    send_fault(ctl, {"kind": "board_reset"})
    got = recv_until(link, lambda m: isinstance(m, BoardHeartbeat) and m.state == BoardState.BOOT)
    faults = [m for m in got if isinstance(m, Fault)]
    assert [f.code for f in faults] == [FaultCode.BOARD_RESET]
    link.send(CommandMsg(Command.ARM, S))
    ack = recv_until(link, lambda m: isinstance(m, CommandAck))[-1]
    assert ack == CommandAck(Command.ARM, CommandResult.REFUSED_NOT_IDENTIFIED, BoardState.BOOT, S)


def test_sigint_stops_the_board_cleanly(can_board: tuple[BoardProc, CanLink, Path]) -> None:
    board, _, ctl = can_board
    assert board.stop(signal.SIGINT) == 0
    assert board.wait_event("board_stopped")["reason"] == "SIGINT"
    assert not ctl.exists()  # the control socket is removed


# ---- serial over a pty ----------------------------------------------------------------------


@pytest.fixture
def pty_board(tmp_path: Path) -> Iterator[tuple[BoardProc, SerialLink, Path]]:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo or line discipline before the board configures the port
    cfg = write_config(tmp_path, {"kind": "serial", "port": os.ttyname(slave), "baud": 115200})
    board = BoardProc(cfg)
    link = SerialLink(PtyMasterPort(master), role="host")
    try:
        assert board.wait_event("board_ready")["transport"] == "serial"
        yield board, link, tmp_path / "ctl.sock"
    finally:
        link.close()
        os.close(slave)
        board.kill()


def test_board_process_answers_syncs_over_a_pty(
    pty_board: tuple[BoardProc, SerialLink, Path],
) -> None:
    board, link, _ = pty_board
    hello_and_arm(link)
    got = [cycle(link, k, dac=-300) for k in range(5)]
    assert [s.seq for s in got] == list(range(5))
    assert board.stop() == 0


def test_corrupted_serial_reply_shows_as_a_crc_error_at_the_host(
    pty_board: tuple[BoardProc, SerialLink, Path],
) -> None:
    _, link, ctl = pty_board
    hello_and_arm(link)
    cycle(link, 0)
    link.take_errors()
    send_fault(ctl, {"kind": "corrupt_replies", "count": 1})
    link.send(Sync(1, S))
    link.send(ValveCmd(1, 0, S))
    after = cycle(link, 2)
    errors = link.take_errors()
    assert after.seq == 2
    assert len(errors) == 1 and isinstance(errors[0], CrcError)


def test_hydrod_sim_runs_the_board_and_refuses_a_bad_config(tmp_path: Path) -> None:
    bad = write_config(tmp_path, {"kind": "serial", "port": "/nonexistent"}, command_timeout_ms=100)
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", "sim", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=WAIT_S * 3,
    )
    assert proc.returncode == 2
    assert "command_timeout_ms" in proc.stderr and "1.5 sample periods" in proc.stderr
    good = write_config(tmp_path, udp_transport(*udp_endpoint()))
    board = BoardProc(good, [sys.executable, "-m", "hydrod", "sim", "--config", str(good)])
    try:
        board.wait_event("board_ready")
        assert board.stop() == 0
    finally:
        board.kill()


def test_delay_silence_and_glitch_through_the_control_channel(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    """Each shows on the bus as the real fault would: a late sample, no frames, a jump."""
    _, link, ctl = can_board
    hello_and_arm(link)
    base = cycle(link, 0, dac=0).encoder_count
    send_fault(ctl, {"kind": "delay_replies", "delay_ms": 150, "count": 1})
    link.send(Sync(1, S))
    link.send(ValveCmd(1, 0, S))
    late = recv_until(link, lambda m: isinstance(m, Sample) and m.seq == 1)[-1]
    assert isinstance(late, Sample)
    assert query_status(ctl)["delayed"] == 1
    send_fault(ctl, {"kind": "silence"})
    link.send(Sync(2, S))
    link.send(ValveCmd(2, 0, S))
    link.send(Sync(3, S))
    link.send(ValveCmd(3, 0, S))
    # The control socket is another channel: resume only once the board has handled both
    # SYNCs (else the resume could overtake a SYNC still queued on the bus).
    end = time.monotonic() + WAIT_S
    while query_status(ctl)["valid_cmds"] < 4 and time.monotonic() < end:
        time.sleep(0.01)
    send_fault(ctl, {"kind": "resume"})
    send_fault(ctl, {"kind": "encoder_glitch", "counts": 321})
    link.send(Sync(4, S))
    got = recv_until(link, lambda m: isinstance(m, Sample) and m.seq == 4)
    after = got[-1]
    assert isinstance(after, Sample)
    seen = [m.seq for m in got if isinstance(m, Sample)]
    assert 2 not in seen and 3 not in seen
    assert query_status(ctl)["silenced"] >= 2
    assert after.encoder_count == base + 321


def _lockstep_samples(tmp_path: Path, group: str, port: int) -> list[tuple[int, ...]]:
    cfg = write_config(
        tmp_path,
        udp_transport(group, port),
        timing="lockstep",
        plant={"name": "hydraulic", "mass": "15kg"},
    )
    board = BoardProc(cfg)
    rows: list[tuple[int, ...]] = []
    try:
        board.wait_event("board_ready")
        bus = can.Bus(interface="udp_multicast", channel=group, port=port)
        link = CanLink(bus, 1, role="host")
        try:
            hello_and_arm(link)
            for k in range(30):
                s = cycle(link, k, dac=900 if k < 15 else -900)
                rows.append((s.seq, s.encoder_count, s.p_a_raw, s.p_b_raw, s.board_time_us))
        finally:
            link.close()
        assert board.stop() == 0
    finally:
        board.kill()
    return rows


def test_lockstep_process_runs_are_bit_identical(tmp_path: Path) -> None:
    """Two board processes, the same command sequence: the same samples, bit for bit."""
    group, port = udp_endpoint()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = _lockstep_samples(tmp_path / "a", group, port)
    second = _lockstep_samples(tmp_path / "b", group, port)
    assert first == second
    assert [r[4] for r in first] == [k * 100_000 for k in range(30)]
    assert len({r[1] for r in first}) > 10


def test_a_serial_port_that_cannot_be_opened_exits_3_naming_it(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, {"kind": "serial", "port": str(tmp_path / "no-such-tty")})
    proc = subprocess.run(
        [sys.executable, "-m", "sim_target", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=WAIT_S * 3,
    )
    assert proc.returncode == 3
    assert "no-such-tty" in proc.stderr and "transport_failed" in proc.stderr


def test_control_cli_injects_reports_and_refuses(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    _, _, ctl = can_board

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "sim_target.control", str(ctl), *args],
            capture_output=True,
            text=True,
            timeout=WAIT_S * 3,
        )

    assert cli("fault", "drop_replies", "count=2").returncode == 0
    assert cli("fault", '{"kind": "silence", "duration_ms": 10}').returncode == 0
    status = cli("status")
    assert status.returncode == 0 and json.loads(status.stdout)["state"] == "BOOT"
    bad = cli("fault", "delay_replies", "delay_ms=-5")
    assert bad.returncode == 1 and "delay_ms" in bad.stderr


def test_the_board_process_drops_bad_datagrams_and_unicasts_and_keeps_running(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    """udp_multicast hardening on the board's side: a datagram that is not a python-can frame
    is counted (status link_errors_by_kind) and dropped; one sent unicast to the port never
    reaches the board (its socket is bound to the group); the board answers as before."""
    import socket

    board, link, ctl = can_board
    ready = next(e for e in board.log if e.get("event") == "board_ready")
    group, port = ready["channel"], ready["bus_kwargs"]["port"]
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.sendto(b"\x00 not a frame", (group, port))
        s.sendto(b"\x00 unicast", ("::1", port))
    hello_and_arm(link)
    assert cycle(link, 0).seq == 0
    status = query_status(ctl)
    # Only the board's own datagram error: the host's bus dropped its copy too, counted there.
    assert status["link_errors_by_kind"] == {"DatagramError": 1}, status
    assert status["state"] == "ARMED"
    assert link.error_counts == {"DatagramError": 1}


def test_a_second_hosts_hello_is_logged_as_a_refusal_and_changes_nothing(
    can_board: tuple[BoardProc, CanLink, Path],
) -> None:
    board, link, ctl = can_board
    hello_and_arm(link)
    cycle(link, 0)
    link.send(Hello(PROTOCOL_VERSION, 0x1234))
    entry = board.wait_event("session")
    while entry["result"] != "REFUSED_IN_USE":
        entry = board.wait_event("session")
    assert entry["level"] == "warning"
    assert (entry["session"], entry["owner"], entry["state"]) == ("0x1234", f"{S:#06x}", "ARMED")
    status = query_status(ctl)
    assert status["state"] == "ARMED" and status["owner_session"] == S
