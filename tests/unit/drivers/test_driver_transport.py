"""Driver transport edges: errors that say what to do next, a bad datagram that is never a link
loss, error counts the daemon can warn about, and a can-config driver that imports neither
sim_target nor pyserial."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap
import tty
from types import SimpleNamespace

import pytest
from driver_helpers import bus, can_settings, datagram_to_group, host_driver, listen

from hydrod.drivers import LinkLostError
from hydrod.drivers.can_driver import CanDriver, cannot_open_text
from hydrod.drivers.serial_driver import SerialDriver


def socketcan(channel: str = "can0") -> SimpleNamespace:
    return SimpleNamespace(
        kind="can",
        interface="socketcan",
        channel=channel,
        bitrate=500000,
        node_id=1,
        bus_kwargs={},
        handshake_timeout_s=1.0,
    )


def test_a_can_bus_that_cannot_open_names_the_causes_the_check_and_the_sim() -> None:
    """On this machine (no SocketCAN) python-can raises [Errno 97]; where SocketCAN exists but
    the channel does not, another errno: the advice is the same."""
    with pytest.raises(LinkLostError) as info:
        CanDriver(socketcan("can7")).connect()
    text = str(info.value)
    assert "cannot open CAN bus socketcan:can7" in text
    assert "`can7` is missing or down" in text and "`link.interface`" in text
    assert "ip -details link show can7" in text
    assert "hydrod run --config configs/sim-15kg.yaml" in text


def test_errno_97_is_named_as_a_kernel_without_socketcan() -> None:
    exc = OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    text = cannot_open_text(socketcan(), exc)
    assert "[Errno 97] Address family not supported by protocol" in text
    assert "this kernel has no SocketCAN" in text


def serial_settings(port: str) -> SimpleNamespace:
    return SimpleNamespace(kind="serial", port=port, baudrate=115200, handshake_timeout_s=1.0)


def test_a_missing_serial_port_says_how_to_find_the_right_one() -> None:
    with pytest.raises(LinkLostError) as info:
        SerialDriver(serial_settings("/dev/ttyHYDROD-absent")).connect()
    text = str(info.value)
    assert "does not exist" in text and "python -m serial.tools.list_ports" in text
    assert "`link.port`" in text and "configs/sim-15kg.yaml" in text


def test_a_busy_serial_port_is_refused_naming_the_other_program() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    first = SerialDriver(serial_settings(path))
    try:
        first.connect()
        with pytest.raises(LinkLostError) as info:
            SerialDriver(serial_settings(path)).connect()
        text = str(info.value)
        assert "busy" in text and f"fuser -v {path}" in text
    finally:
        first.close()
        os.close(slave)
        os.close(master)


def test_a_datagram_that_is_not_a_frame_is_counted_never_a_link_loss() -> None:
    with bus() as (group, port, _, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            datagram_to_group(b"\x00 not a frame", group, port)
            listen(driver, 0.2)  # no LinkLostError
            driver.sync(0)
            assert driver.read(0, 0.5) is not None
            assert driver.error_counts["DatagramError"] == 1
            (err,) = driver.take_errors()
            assert "not a python-can frame" in str(err)
        finally:
            driver.shutdown()


def test_error_counts_survive_a_reconnect() -> None:
    with bus() as (group, port, _, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            datagram_to_group(b"\x00", group, port)
            listen(driver, 0.2)
            driver.connect()  # a reconnect: a new link
            assert driver.error_count == 1 and driver.error_counts == {"DatagramError": 1}
        finally:
            driver.shutdown()


def test_a_can_driver_imports_neither_sim_target_nor_pyserial() -> None:
    code = textwrap.dedent(
        """
        import sys
        from types import SimpleNamespace
        import hydrod.drivers
        assert not [m for m in sys.modules if m.startswith(("sim_target", "hydrod.config"))]
        driver = hydrod.drivers.make_driver(SimpleNamespace(
            kind="can", interface="udp_multicast", channel="ff11::1:77", bitrate=None,
            node_id=1, bus_kwargs={}, handshake_timeout_s=1.0))
        print(type(driver).__name__)
        loaded = sorted(m for m in sys.modules
                        if m.startswith(("sim_target", "serial", "hydrod.drivers.s")))
        print(loaded)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.split("\n")[:2] == ["CanDriver", "[]"], out.stdout + out.stderr


def test_kinds_are_registered_by_name_and_an_unknown_one_is_named() -> None:
    from hydrod.drivers import driver_class, driver_kinds, make_driver

    assert driver_kinds() == ["can", "serial", "sim"]
    assert driver_class("can") is CanDriver
    with pytest.raises(ValueError, match=r"link\.kind='usb': no driver; known kinds: can, serial"):
        make_driver(SimpleNamespace(kind="usb"))
    assert isinstance(make_driver(can_settings("ff11::1:78", 20001)), CanDriver)


def test_a_kind_can_be_registered_without_editing_the_package() -> None:
    from hydrod import drivers

    saved = dict(drivers._REGISTRY)
    try:
        drivers.register_driver("can-fd-rig", "hydrod.drivers.can_driver:CanDriver")
        assert "can-fd-rig" in drivers.driver_kinds()
        assert drivers.driver_class("can-fd-rig") is CanDriver
        drivers.register_driver("odd", "hydrod.drivers.base:SIM_HINT")
        with pytest.raises(TypeError, match="not a BoardDriver subclass"):
            drivers.driver_class("odd")
        with pytest.raises(ValueError, match="expected 'module:Class'"):
            drivers.register_driver("bad", "hydrod.drivers.can_driver.CanDriver")
    finally:
        drivers._REGISTRY.clear()
        drivers._REGISTRY.update(saved)
