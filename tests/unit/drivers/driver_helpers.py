"""A real udp_multicast bus in one process for the driver specs: hydrod's CanDriver, the
virtual board (sim_target's SimCore on a board-role CanLink, in a thread) and a third node
(python-can's stock bus) that a test uses to put foreign frames on the bus."""

from __future__ import annotations

import queue
import random
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import can

from firmware_protocol import CanLink, Hello, Message, encode_can
from firmware_protocol.udp_multicast import GroupBoundBus
from hydrod.drivers.base import BoardDriver, BusEvent
from hydrod.drivers.can_driver import CanDriver
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port
from sim_target.config import parse_sim_config
from sim_target.core import SimCore
from sim_target.process import build_plant


def now_us() -> int:
    return time.monotonic_ns() // 1000


def endpoint() -> tuple[str, int]:
    rng = random.SystemRandom()
    return private_multicast_group(rng), private_udp_port(rng)


def can_settings(group: str, port: int, handshake_timeout_s: float = 2.0) -> Any:
    """What CanDriver reads of a CanLinkConfig (no hydrod.config needed)."""
    return SimpleNamespace(
        kind="can",
        interface="udp_multicast",
        channel=group,
        bitrate=None,
        node_id=1,
        bus_kwargs={"port": port},
        handshake_timeout_s=handshake_timeout_s,
    )


def host_driver(group: str, port: int, handshake_timeout_s: float = 2.0) -> CanDriver:
    driver = CanDriver(can_settings(group, port, handshake_timeout_s))
    driver.connect()
    return driver


@dataclass
class BoardThread:
    """The virtual board on its own bus, served by a thread (the process's loop, shrunk)."""

    group: str
    port: int
    overrides: dict[str, Any] = field(default_factory=dict)
    #: drop this many HELLOs before answering (a lost frame)
    drop_hellos: int = 0

    def __post_init__(self) -> None:
        data: dict[str, Any] = {
            "transport": {
                "kind": "can",
                "interface": "udp_multicast",
                "channel": self.group,
                "node_id": 1,
                "bus_kwargs": {"port": self.port},
            },
            "plant": {"name": "table1", "mass": "15kg"},
            "y0_mm": 50.0,
            # These specs look at the board between commands, on a loaded machine: the command
            # watchdog must not be what they see.
            "command_timeout_ms": 5000,
            **self.overrides,
        }
        cfg = parse_sim_config(data)
        self.core = SimCore(cfg, build_plant(cfg), start_us=now_us())
        self.link = CanLink(GroupBoundBus(channel=self.group, port=self.port, fd=False), 1, "board")
        self.hellos: list[Hello] = []
        self._jobs: queue.Queue[Callable[[SimCore], None]] = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="board", daemon=True)
        self._thread.start()

    def do(self, job: Callable[[SimCore], None]) -> None:
        """Run `job(core)` on the board's thread, and wait for it."""
        done = threading.Event()

        def wrapped(core: SimCore) -> None:
            job(core)
            done.set()

        self._jobs.put(wrapped)
        assert done.wait(2.0), "board thread did not run the job"

    def _flush(self) -> None:
        for out in self.core.due(now_us()):
            self.link.send(out.msg)

    def _run(self) -> None:
        while not self._stop.is_set():
            while not self._jobs.empty():
                self._jobs.get()(self.core)
                self._flush()
            t = now_us()
            if t >= self.core.next_deadline_us():
                self.core.tick(t)
            self._flush()
            msg = self.link.recv(0.005)
            if msg is None:
                continue
            if isinstance(msg, Hello):
                self.hellos.append(msg)
                if self.drop_hellos:
                    self.drop_hellos -= 1
                    continue
            self.core.handle(msg, now_us())  # type: ignore[arg-type]
            self._flush()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.link.close()


@contextmanager
def bus(**board: Any) -> Iterator[tuple[str, int, BoardThread, can.BusABC]]:
    """A private bus with the virtual board on it, and a third node's raw bus."""
    group, port = endpoint()
    thread = BoardThread(group, port, **board)
    third = can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)
    try:
        yield group, port, thread, third
    finally:
        third.shutdown()
        thread.close()


def send_raw(third: can.BusABC, msg: Message, node_id: int = 1) -> None:
    for fr in encode_can(msg, node_id):
        third.send(fr)


def datagram_to_group(data: bytes, group: str, port: int) -> None:
    """A datagram to the bus's group that is not a python-can frame (any program could)."""
    import socket

    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.sendto(data, (group, port))


def listen(driver: BoardDriver, wait_s: float = 0.3) -> list[BusEvent]:
    """Let the driver receive for `wait_s` (as a cycle's read does) and take its reports."""
    driver.read(seq=250, timeout_s=wait_s)  # a seq nobody answers: it only listens
    return driver.take_bus_events()


def without_heartbeats(events: list[BusEvent]) -> list[BusEvent]:
    from hydrod.drivers.base import BoardHeartbeatSeen

    return [e for e in events if not isinstance(e, BoardHeartbeatSeen)]
