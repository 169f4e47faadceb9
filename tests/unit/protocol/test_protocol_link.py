"""Specification of Link: the same message-level API at both ends, over CAN (python-can
udp_multicast, two buses in this process) and over serial (an os.openpty pair)."""

from __future__ import annotations

import os
import random
import select
import time
from collections.abc import Iterator

import can
import pytest
import serial

from firmware_protocol import (
    BoardHeartbeat,
    BoardState,
    CanLink,
    DecodeError,
    EncodeError,
    FaultCode,
    Link,
    LinkError,
    Sample,
    SerialLink,
    Status,
    Sync,
    ValveCmd,
    encode_serial,
)
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port


def sample(seq: int) -> Sample:
    return Sample(
        seq=seq,
        encoder_count=-seq,
        p_a_raw=100 + seq,
        p_b_raw=200,
        board_time_us=seq * 1000,
        status=Status.ARMED,
        fault=FaultCode.NONE,
    )


def udp_bus(group: str, port: int) -> can.BusABC:
    return can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)


@pytest.fixture
def can_pair() -> Iterator[tuple[CanLink, CanLink, can.BusABC]]:
    """Host and board links on their own interface-local group and port, plus a raw bus."""
    rng = random.Random()  # a fresh group and port per test: concurrent runs must not meet
    group, port = private_multicast_group(rng), private_udp_port(rng)
    host = CanLink(udp_bus(group, port), node_id=3, role="host")
    board = CanLink(udp_bus(group, port), node_id=3, role="board")
    raw = udp_bus(group, port)
    yield host, board, raw
    for link in (host, board):
        link.close()
    raw.shutdown()


class PtyMasterPort:
    """The master side of a pty as a SerialPort (read/write/timeout/close on the real fd)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.timeout: float | None = None

    def read(self, size: int = 1) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        return os.read(self.fd, size) if ready else b""

    def write(self, data: bytes, /) -> int:
        return os.write(self.fd, data)

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def serial_pair() -> Iterator[tuple[SerialLink, SerialLink, PtyMasterPort]]:
    """Host on the pty's slave through pyserial, board on its master fd."""
    master_fd, slave_fd = os.openpty()
    port = serial.Serial(os.ttyname(slave_fd), baudrate=115200)
    os.close(slave_fd)  # pyserial opened its own descriptor
    master = PtyMasterPort(master_fd)
    host = SerialLink(port, role="host")
    board = SerialLink(master, role="board")
    yield host, board, master
    host.close()
    board.close()


def pair(request: pytest.FixtureRequest, kind: str) -> tuple[Link, Link]:
    host, board, _ = request.getfixturevalue(f"{kind}_pair")
    return host, board


@pytest.mark.parametrize("kind", ["can", "serial"])
def test_host_and_board_exchange_every_hot_path_message(
    request: pytest.FixtureRequest, kind: str
) -> None:
    host, board = pair(request, kind)
    host.send(Sync(seq=9, session=5))
    assert board.recv(timeout_s=2.0) == Sync(seq=9, session=5)
    board.send(sample(9))
    assert host.recv(timeout_s=2.0) == sample(9)
    host.send(ValveCmd(seq=9, dac_counts=-1500, session=5))
    assert board.recv(timeout_s=2.0) == ValveCmd(seq=9, dac_counts=-1500, session=5)
    assert host.error_count == board.error_count == 0


@pytest.mark.parametrize("kind", ["can", "serial"])
def test_recv_returns_none_once_the_timeout_has_passed(
    request: pytest.FixtureRequest, kind: str
) -> None:
    """Nothing sent: None, and not before the deadline (the loop relies on the wait)."""
    host, _ = pair(request, kind)
    for timeout_s in (0.0, 0.03):
        start = time.monotonic()
        assert host.recv(timeout_s=timeout_s) is None
        assert time.monotonic() - start >= timeout_s


@pytest.mark.parametrize("kind", ["can", "serial"])
def test_a_host_waiting_for_one_seq_reads_past_older_samples(
    request: pytest.FixtureRequest, kind: str
) -> None:
    host, board = pair(request, kind)
    for seq in (1, 2, 3):
        board.send(sample(seq))
    board.send(BoardHeartbeat(state=BoardState.ARMED, status=Status.ARMED, counter=1, owner=5))
    got = []
    while (msg := host.recv(timeout_s=2.0)) is not None and msg != sample(3):
        got.append(msg)
    assert msg == sample(3)
    assert got == [sample(1), sample(2)]
    assert isinstance(host.recv(timeout_s=2.0), BoardHeartbeat)


@pytest.mark.parametrize("kind", ["can", "serial"])
def test_each_end_refuses_to_send_the_peers_messages(
    request: pytest.FixtureRequest, kind: str
) -> None:
    host, board = pair(request, kind)
    with pytest.raises(EncodeError, match="Sample is not a host message"):
        host.send(sample(1))
    with pytest.raises(EncodeError, match="Sync is not a board message"):
        board.send(Sync(seq=1, session=5))
    with pytest.raises(EncodeError, match=r"ValveCmd\.dac_counts=40000"):
        host.send(ValveCmd(seq=1, dac_counts=40000, session=5))


def test_can_bad_frames_are_counted_and_skipped(
    can_pair: tuple[CanLink, CanLink, can.BusABC],
) -> None:
    host, board, raw = can_pair
    raw.send(can.Message(arbitration_id=0x183, data=b"\x01\x02", is_extended_id=False))  # DLC
    raw.send(can.Message(arbitration_id=0x184, data=b"\x01\x02", is_extended_id=False))  # node 4
    board.send(sample(5))
    assert host.recv(timeout_s=2.0) == sample(5)
    assert host.error_count == 1
    (err,) = host.take_errors()
    assert isinstance(err, DecodeError) and "SAMPLE_A" in str(err)
    assert host.take_errors() == []


def test_serial_garbage_is_counted_and_skipped(
    serial_pair: tuple[SerialLink, SerialLink, PtyMasterPort],
) -> None:
    host, _, master = serial_pair
    frame = encode_serial(sample(7))
    broken = bytearray(frame)
    broken[3] ^= 0xFF
    master.write(b"\x17\x42garbage" + bytes(broken) + frame)
    assert host.recv(timeout_s=2.0) == sample(7)
    assert host.error_count == 2  # the garbage run and the frame with the flipped byte
    assert len(host.take_errors()) == 2


def test_can_transport_failure_is_a_link_error(
    can_pair: tuple[CanLink, CanLink, can.BusABC],
) -> None:
    host, _, _ = can_pair
    host._bus.shutdown()  # the socket goes away under the link
    with pytest.raises(LinkError, match="CAN send of Sync failed"):
        host.send(Sync(seq=1, session=5))


def test_serial_transport_failure_is_a_link_error(
    serial_pair: tuple[SerialLink, SerialLink, PtyMasterPort],
) -> None:
    host, _, _ = serial_pair
    host._port.close()  # the USB adapter was unplugged
    with pytest.raises(LinkError, match="serial receive failed"):
        host.recv(timeout_s=0.01)
    with pytest.raises(LinkError, match="serial send of Sync failed"):
        host.send(Sync(seq=1, session=5))


@pytest.mark.parametrize("kind", ["can", "serial"])
def test_a_closed_link_refuses_io(request: pytest.FixtureRequest, kind: str) -> None:
    host, _ = pair(request, kind)
    host.close()
    host.close()  # idempotent
    with pytest.raises(LinkError, match="closed"):
        host.recv(timeout_s=0.0)
    with pytest.raises(LinkError, match="closed"):
        host.send(Sync(seq=1, session=5))


def test_role_must_be_host_or_board() -> None:
    master_fd, slave_fd = os.openpty()
    os.close(slave_fd)
    with pytest.raises(ValueError, match="role"):
        SerialLink(PtyMasterPort(master_fd), role="pc")  # type: ignore[arg-type]
    os.close(master_fd)


def _wait_pending(link: Link, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not link.pending():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


def test_can_pending_sees_a_message_queued_behind_a_frame_that_completes_nothing(
    can_pair: tuple[CanLink, CanLink, can.BusABC],
) -> None:
    """recv(0) gives None for another node's frame even with a SAMPLE behind it: a caller that
    must read everything already received (hydrod's driver before a SYNC) loops on pending()."""
    host, board, raw = can_pair
    assert not host.pending()
    raw.send(can.Message(arbitration_id=0x184, data=b"\x01\x02", is_extended_id=False))  # node 4
    board.send(sample(5))
    assert _wait_pending(host)
    time.sleep(0.05)  # both datagrams in the socket
    got = []
    for _ in range(10):
        msg = host.recv(0.0)
        if msg is not None:
            got.append(msg)
        elif not host.pending():
            break
    assert got == [sample(5)]
    assert not host.pending()


def test_serial_pending_is_true_while_a_frame_waits(
    serial_pair: tuple[SerialLink, SerialLink, PtyMasterPort],
) -> None:
    host, board, _ = serial_pair
    assert not host.pending()
    board.send(sample(1))
    board.send(sample(2))
    assert _wait_pending(host)
    assert host.recv(2.0) == sample(1)
    assert host.pending()  # the second frame: read with the first, or still in the port
    assert host.recv(2.0) == sample(2)
    assert not host.pending()
