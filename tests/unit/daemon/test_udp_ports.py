"""Private udp_multicast buses: one helper draws their ports, below the kernel's ephemeral range.

python-can's stock udp_multicast bus binds ("", port) and Linux delivers a group's datagrams to
every socket on that port, so each private bus needs its own port (hydrod's own sockets bind
the group, a stock bus beside them does not); one in the ephemeral range could be taken at any
moment by a socket the OS numbered itself. `hydrod run` (kind sim, transport
can) and the HIL harness draw from the same function.
"""

from __future__ import annotations

import importlib.util
import random
import sys
from pathlib import Path

from hydrod.drivers import udp_ports
from hydrod.drivers.udp_ports import ephemeral_port_floor, private_multicast_group, private_udp_port


def test_ports_are_drawn_below_this_machines_ephemeral_range() -> None:
    """Whatever the draw, 20000 <= port < the first port of ip_local_port_range."""
    floor = ephemeral_port_floor()
    rng = random.Random(7)
    ports = {private_udp_port(rng) for _ in range(2000)}
    assert min(ports) >= udp_ports.LOWEST_PORT and max(ports) < floor
    assert len(ports) > 1000  # spread over the range, not a fixed port


def test_the_floor_is_read_from_the_kernel_setting(tmp_path: Path) -> None:
    """A host whose ephemeral range starts at 40000 gets ports below 40000, one where it starts
    at 32768 below 32768; an unreadable setting falls back to Linux's default, 32768."""
    for text, floor in (("40000\t60999\n", 40000), ("32768 60999", 32768)):
        path = tmp_path / "range"
        path.write_text(text)
        assert ephemeral_port_floor(path) == floor
        rng = random.Random(1)
        assert all(private_udp_port(rng, path) < floor for _ in range(500))
    assert ephemeral_port_floor(tmp_path / "absent") == 32768


def test_groups_are_interface_local() -> None:
    """ff11::1:xxxx, never a group that leaves the host."""
    rng = random.Random(3)
    for _ in range(200):
        group = private_multicast_group(rng)
        assert group.startswith("ff11::1:") and 0x1000 <= int(group.rsplit(":", 1)[1], 16) <= 0xFFFF


def test_a_sim_run_gets_a_private_group_and_port_from_this_helper() -> None:
    """`link: {kind: sim, transport: can}`: the board process and the driver meet on an
    ff11::1:xxxx group and a port below the ephemeral range, fresh for each run."""
    from hydrod.config import SimLinkConfig
    from hydrod.drivers.sim_driver import SimDriver

    cfg = SimLinkConfig.model_validate(
        {
            "kind": "sim",
            "transport": "can",
            "board": {"plant": {"name": "table1", "mass": "15kg"}, "y0_mm": 50.0},
        }
    )
    buses = []
    for _ in range(2):
        driver = SimDriver(cfg)
        try:
            driver.start()
            driver.connect()
            driver.handshake()
            inner = driver._inner
            assert inner is not None
            bus = inner.cfg  # type: ignore[attr-defined]
            buses.append((bus.channel, bus.bus_kwargs["port"]))
        finally:
            driver.shutdown()
    floor = ephemeral_port_floor()
    for group, port in buses:
        assert group.startswith("ff11::1:")
        assert udp_ports.LOWEST_PORT <= port < floor
    assert buses[0] != buses[1]


def test_the_hil_harness_draws_from_this_helper() -> None:
    """tests/hil/harness.py gives each udp_multicast test bus a port from the same function."""
    hil = Path(__file__).resolve().parents[2] / "hil"
    spec = importlib.util.spec_from_file_location("hil_harness", hil / "harness.py")
    assert spec is not None and spec.loader is not None
    harness = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = harness  # its dataclasses look their module up there
    try:
        spec.loader.exec_module(harness)
    finally:
        del sys.modules[spec.name]
    assert harness.new_udp_port is private_udp_port
