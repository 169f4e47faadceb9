"""Suite-wide fixtures and the vcan marker's skip logic."""

from __future__ import annotations

import socket

import pytest


def vcan0_available() -> bool:
    """True where a SocketCAN vcan0 exists (a rig PC, or CI's VM: docs/vcan.md)."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False
    try:
        with socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
    except OSError:
        return False
    return True


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if vcan0_available():
        return
    skip = pytest.mark.skip(
        reason="needs SocketCAN vcan0 (this kernel has none; docs/vcan.md says how to create "
        "one and run `.venv/bin/python -m pytest -m vcan tests/hil`)"
    )
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
