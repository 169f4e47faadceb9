"""The udp_multicast development transport, hardened (firmware_protocol.udp_multicast): bound to
its group, so a unicast datagram cannot reach the bus; a datagram that is not a python-can frame
is counted and dropped (never a link error); a bus never hears its own frames; and it still
talks to python-can's stock bus on the same group and port."""

from __future__ import annotations

import random
import socket
import time
from collections.abc import Iterator

import can
import pytest

from firmware_protocol import BoardHeartbeat, BoardState, CanLink, DatagramError, Status
from firmware_protocol.udp_multicast import GroupBoundBus, _pack, open_bus
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port


@pytest.fixture
def endpoint() -> tuple[str, int]:
    rng = random.Random()
    return private_multicast_group(rng), private_udp_port(rng)


@pytest.fixture
def buses(endpoint: tuple[str, int]) -> Iterator[tuple[GroupBoundBus, GroupBoundBus]]:
    group, port = endpoint
    a = GroupBoundBus(channel=group, port=port, fd=False)
    b = GroupBoundBus(channel=group, port=port, fd=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def frame(ident: int, data: bytes = b"\x01\x02") -> can.Message:
    return can.Message(arbitration_id=ident, data=data, is_extended_id=False)


def recv_all(bus: can.BusABC, wait_s: float = 0.3) -> list[can.Message]:
    out = []
    deadline = time.monotonic() + wait_s
    while (msg := bus.recv(max(0.0, deadline - time.monotonic()))) is not None:
        out.append(msg)
    return out


def unicast(data: bytes, port: int) -> None:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.sendto(data, ("::1", port))


def to_group(data: bytes, group: str, port: int) -> None:
    """A datagram to the group as any program on this host would send it (scope from route)."""
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.sendto(data, (group, port))


def test_frames_cross_between_two_buses_and_never_come_back_to_their_sender(
    buses: tuple[GroupBoundBus, GroupBoundBus],
) -> None:
    a, b = buses
    a.send(frame(0x101))
    a.send(frame(0x101))  # two identical frames: both echoes are this bus's own
    b.send(frame(0x181))
    assert [m.arbitration_id for m in recv_all(b)] == [0x101, 0x101]
    assert [m.arbitration_id for m in recv_all(a)] == [0x181]


def test_it_talks_to_python_cans_stock_bus(endpoint: tuple[str, int]) -> None:
    group, port = endpoint
    ours = GroupBoundBus(channel=group, port=port, fd=False)
    stock = can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)
    try:
        ours.send(frame(0x101, b"\x05"))
        stock.send(frame(0x181, b"\x06"))
        assert [bytes(m.data) for m in recv_all(stock) if m.arbitration_id == 0x101] == [b"\x05"]
        assert [bytes(m.data) for m in recv_all(ours)] == [b"\x06"]
    finally:
        ours.shutdown()
        stock.shutdown()


def test_a_unicast_datagram_to_the_port_cannot_reach_the_bus(endpoint: tuple[str, int]) -> None:
    """The stock bus (bound to every address) takes it as a frame; ours never sees it."""
    group, port = endpoint
    ours = GroupBoundBus(channel=group, port=port, fd=False)
    stock = can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)
    try:
        datagram = _pack(frame(0x101, b"\x07"), 1.0)  # a valid frame, python-can's format
        unicast(datagram, port)
        assert [bytes(m.data) for m in recv_all(stock)] == [b"\x07"]  # it would have got in
        assert recv_all(ours) == []
        assert ours.bad_datagrams == 0
    finally:
        ours.shutdown()
        stock.shutdown()


def test_a_datagram_that_is_not_a_frame_is_counted_and_dropped(
    buses: tuple[GroupBoundBus, GroupBoundBus], endpoint: tuple[str, int]
) -> None:
    a, b = buses
    group, port = endpoint
    to_group(b"not msgpack \xc1\xff", group, port)
    to_group(b"\x93\x01\x02\x03", group, port)  # valid msgpack, not a frame
    a.send(frame(0x181))
    got = recv_all(b)
    assert [m.arbitration_id for m in got] == [0x181]  # recv went on past both
    assert b.bad_datagrams == 2


def test_a_link_counts_bad_datagrams_among_its_errors_and_stays_up(
    endpoint: tuple[str, int],
) -> None:
    group, port = endpoint
    host = CanLink(GroupBoundBus(channel=group, port=port, fd=False), node_id=1, role="host")
    board = CanLink(open_bus("udp_multicast", group, port=port, fd=False), node_id=1, role="board")
    try:
        to_group(b"\x00garbage", group, port)
        beat = BoardHeartbeat(BoardState.IDLE, Status.NONE, 3, owner=0)
        board.send(beat)
        assert host.recv(2.0) == beat  # no LinkError: the garbage was dropped
        assert host.error_count == 1 and host.error_counts["DatagramError"] == 1
        (err,) = host.take_errors()
        assert isinstance(err, DatagramError) and "not a python-can frame" in str(err)
    finally:
        host.close()
        board.close()


def test_python_cans_stock_bus_raises_on_such_a_datagram(endpoint: tuple[str, int]) -> None:
    """Why GroupBoundBus exists: the stock bus's recv raises (hydrod: LINK_LOST)."""
    group, port = endpoint
    stock = can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)
    try:
        to_group(b"\x00garbage", group, port)
        with pytest.raises(can.CanOperationError):
            stock.recv(2.0)
    finally:
        stock.shutdown()
