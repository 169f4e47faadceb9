"""Shared builders for the sim_target tests (a module, not a conftest, so imports are explicit)."""

from __future__ import annotations

from typing import Any

from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    BoardMessage,
    Command,
    CommandMsg,
    Hello,
    Sample,
)
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port
from sim_target.board import VirtualBoard
from sim_target.config import SimConfig, parse_sim_config
from sim_target.process import build_plant

MS = 1000  # µs per ms
#: The test host's session (the one identified_board's HELLO opens).
S = 0x0042


def make_config(**overrides: Any) -> SimConfig:
    data: dict[str, Any] = {
        "transport": {"kind": "can", "interface": "udp_multicast", "channel": "ff11::1:9"},
        "plant": {"name": "table1", "mass": "15kg"},
        "y0_mm": 50.0,
        "rng_seed": 7,
    }
    data.update(overrides)
    return parse_sim_config(data)


def make_board(start_us: int = 0, **overrides: Any) -> VirtualBoard:
    cfg = make_config(**overrides)
    return VirtualBoard(cfg, build_plant(cfg), start_us=start_us)


def identified_board(start_us: int = 0, **overrides: Any) -> VirtualBoard:
    board = make_board(start_us=start_us, **overrides)
    board.tick(start_us)  # the boot-up heartbeat
    board.handle(Hello(PROTOCOL_VERSION, S), start_us)
    return board


def armed_board(start_us: int = 0, **overrides: Any) -> VirtualBoard:
    board = identified_board(start_us=start_us, **overrides)
    board.handle(CommandMsg(Command.ARM, S), start_us)
    return board


def samples(msgs: list[BoardMessage]) -> list[Sample]:
    return [m for m in msgs if isinstance(m, Sample)]


def only_sample(msgs: list[BoardMessage]) -> Sample:
    found = samples(msgs)
    assert len(found) == 1, msgs
    return found[0]


def udp_endpoint() -> tuple[str, int]:
    """A fresh udp_multicast (group, port) for one test.

    The group alone does not isolate tests: python-can binds its socket to the wildcard
    address, and Linux delivers every joined group's datagrams to every socket bound to that
    port (IPV6_MULTICAST_ALL). A distinct port does.
    """
    import random

    rnd = random.SystemRandom()
    return private_multicast_group(rnd), private_udp_port(rnd)


def udp_transport(group: str, port: int, node_id: int = 1) -> dict[str, Any]:
    return {
        "kind": "can",
        "interface": "udp_multicast",
        "channel": group,
        "node_id": node_id,
        "bus_kwargs": {"port": port},
    }
