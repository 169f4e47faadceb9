"""Board drivers by link kind (like python-can's interfaces by name).

`make_driver(cfg.link)` gives the BoardDriver for `can`, `serial` or `sim`; every driver speaks
firmware_protocol over a Link and has the same lifecycle (see `base.BoardDriver`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hydrod.config import CanLinkConfig, SerialLinkConfig, SimLinkConfig
from hydrod.drivers.base import BoardDriver, DriverError, HandshakeError, LinkLostError
from hydrod.drivers.can_driver import CanDriver
from hydrod.drivers.serial_driver import PtyDriver, SerialDriver
from hydrod.drivers.sim_driver import BoardProcessError, SimDriver

_REGISTRY: dict[str, Callable[[Any], BoardDriver]] = {
    "can": CanDriver,
    "serial": SerialDriver,
    "sim": SimDriver,
}


def driver_kinds() -> list[str]:
    return sorted(_REGISTRY)


def make_driver(cfg: CanLinkConfig | SerialLinkConfig | SimLinkConfig) -> BoardDriver:
    try:
        factory = _REGISTRY[cfg.kind]
    except KeyError:
        raise ValueError(
            f"link.kind={cfg.kind!r}: no driver; known kinds: {', '.join(driver_kinds())}"
        ) from None
    return factory(cfg)


__all__ = [
    "BoardDriver",
    "BoardProcessError",
    "CanDriver",
    "DriverError",
    "HandshakeError",
    "LinkLostError",
    "PtyDriver",
    "SerialDriver",
    "SimDriver",
    "driver_kinds",
    "make_driver",
]
