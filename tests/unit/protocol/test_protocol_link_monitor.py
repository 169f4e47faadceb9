"""Link.recv is one template over `_recv_internal` (python-can's BusABC pattern), and a host
CanLink in monitor mode hears other hosts' frames for its board, never its own."""

from __future__ import annotations

import random
import time
from collections.abc import Iterator

import can
import pytest

from firmware_protocol import (
    CanLink,
    DecodeError,
    Link,
    LinkError,
    Message,
    Sync,
    ValveCmd,
    encode_can,
)
from firmware_protocol.udp_multicast import GroupBoundBus
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port


class ScriptedLink(Link):
    """A Link whose transport is a script: what each `_recv_internal` call returns."""

    def __init__(self, script: list[Message | None]) -> None:
        super().__init__("host")
        self.script = script
        self.waits: list[float | None] = []

    def _send(self, msg: Message) -> None:  # pragma: no cover - not used
        raise AssertionError

    def _recv_internal(self, timeout_s: float | None) -> Message | None:
        self.waits.append(timeout_s)
        if self.script:
            return self.script.pop(0)
        if timeout_s:
            time.sleep(min(timeout_s, 0.01))
        return None

    def close(self) -> None:
        self._closed = True


def test_recv_loops_over_nothing_complete_until_a_message() -> None:
    """None from the transport (a SAMPLE half, a bad frame) is not the end of the wait."""
    link = ScriptedLink([None, None, Sync(1, 5)])
    assert link.recv(1.0) == Sync(1, 5)
    assert len(link.waits) == 3 and all(w is not None and 0 < w <= 1.0 for w in link.waits)
    assert link.waits == sorted(link.waits, reverse=True)  # each wait is what is left


def test_recv_returns_none_at_the_deadline_and_not_before() -> None:
    link = ScriptedLink([])
    start = time.monotonic()
    assert link.recv(0.05) is None
    assert time.monotonic() - start >= 0.05


def test_a_zero_timeout_polls_exactly_once() -> None:
    link = ScriptedLink([])
    assert link.recv(0.0) is None
    assert link.waits == [0.0]


def test_recv_on_a_closed_link_raises() -> None:
    link = ScriptedLink([Sync(1, 5)])
    link.close()
    with pytest.raises(LinkError):
        link.recv(0.0)


@pytest.fixture
def bus_trio() -> Iterator[tuple[CanLink, CanLink, can.BusABC]]:
    """Our host (monitoring) and the board on group-bound buses, plus a third node's bus."""
    rng = random.Random()
    group, port = private_multicast_group(rng), private_udp_port(rng)
    host = CanLink(GroupBoundBus(channel=group, port=port, fd=False), 1, "host", monitor=True)
    board = CanLink(GroupBoundBus(channel=group, port=port, fd=False), 1, "board")
    third = can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)
    yield host, board, third
    host.close()
    board.close()
    third.shutdown()


def settle(link: Link, wait_s: float = 0.3) -> list[Message]:
    got = []
    deadline = time.monotonic() + wait_s
    while (msg := link.recv(max(0.0, deadline - time.monotonic()))) is not None:
        got.append(msg)
    return got


def test_a_monitoring_host_hears_another_nodes_host_frames_but_not_its_own(
    bus_trio: tuple[CanLink, CanLink, can.BusABC],
) -> None:
    host, board, third = bus_trio
    host.send(Sync(3, 5))
    host.send(ValveCmd(3, 100, 5))
    for fr in encode_can(ValveCmd(3, 2047, 9), 1):  # a third node commanding node 1
        third.send(fr)
    for fr in encode_can(ValveCmd(3, 2047, 9), 2):  # ... and node 2 (not our board)
        third.send(fr)
    assert settle(host) == []  # host frames are never returned by recv
    assert host.take_overheard() == [ValveCmd(3, 2047, 9)]
    assert host.take_overheard() == []
    assert settle(board) == [Sync(3, 5), ValveCmd(3, 100, 5), ValveCmd(3, 2047, 9)]


def test_a_malformed_foreign_host_frame_is_overheard_as_its_error(
    bus_trio: tuple[CanLink, CanLink, can.BusABC],
) -> None:
    """A protocol version 1 VALVE_CMD (3 bytes) for our board: heard, and counted as bad."""
    host, _, third = bus_trio
    third.send(can.Message(arbitration_id=0x201, data=b"\x03\xff\x07", is_extended_id=False))
    settle(host)
    (heard,) = host.take_overheard()
    assert isinstance(heard, DecodeError) and "expected 5" in str(heard)
    assert host.error_count == 1


def test_frames_the_interface_echoes_back_are_never_overheard() -> None:
    """python-can marks a transmission echoed to its sender with is_rx False."""
    bus = can.Bus(interface="virtual", channel=f"echo-{random.random()}", receive_own_messages=True)
    link = CanLink(bus, 1, "host", monitor=True)
    try:
        link.send(Sync(1, 5))
        assert link.recv(0.2) is None
        assert link.take_overheard() == []
    finally:
        link.close()


def test_without_monitor_a_host_link_filters_only_board_frames() -> None:
    bus = can.Bus(interface="virtual", channel=f"f-{random.random()}")
    try:
        plain, monitoring = CanLink(bus, 1, "host"), CanLink(bus, 1, "host", monitor=True)
        ids = {f["can_id"] for f in plain.can_filters()}
        assert 0x181 in ids and 0x201 not in ids
        heard = {f["can_id"] for f in monitoring.can_filters()}
        assert {0x101, 0x201, 0x301, 0x601, 0x781} <= heard
    finally:
        bus.shutdown()
