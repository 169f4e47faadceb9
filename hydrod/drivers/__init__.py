"""Board drivers by link kind, registered by name and imported lazily (python-can's pattern).

`make_driver(cfg.link)` gives the BoardDriver for `cfg.link.kind`; every driver speaks
firmware_protocol over a Link and has the same lifecycle and detection API (`base.BoardDriver`).
A kind's module is imported only when a driver of that kind is made, so a rig running
`link.kind: can` never imports pyserial or sim_target, and importing this package imports
neither (nor hydrod.config). `register_driver` adds a kind without editing this file.
"""

from __future__ import annotations

import importlib
from typing import Any

from hydrod.drivers.base import (
    BoardDriver,
    BoardHeartbeatSeen,
    BoardRebooted,
    BusEvent,
    DriverError,
    DuplicateSample,
    ForeignCommand,
    ForeignReply,
    HandshakeError,
    LinkLostError,
    SessionLost,
    SessionRefusedError,
)

#: link.kind -> "module:Class" of its driver (imported on first use)
_REGISTRY: dict[str, str] = {
    "can": "hydrod.drivers.can_driver:CanDriver",
    "serial": "hydrod.drivers.serial_driver:SerialDriver",
    "sim": "hydrod.drivers.sim_driver:SimDriver",
}
#: names this package re-exports from the driver modules, lazily (PEP 562)
_LAZY: dict[str, str] = {
    "CanDriver": "hydrod.drivers.can_driver",
    "SerialDriver": "hydrod.drivers.serial_driver",
    "PtyDriver": "hydrod.drivers.serial_driver",
    "SimDriver": "hydrod.drivers.sim_driver",
    "BoardProcessError": "hydrod.drivers.sim_driver",
}


def register_driver(kind: str, target: str) -> None:
    """Serve `link.kind: kind` with the BoardDriver subclass at `target` ("module:Class")."""
    if target.count(":") != 1:
        raise ValueError(f"target={target!r}: expected 'module:Class'")
    _REGISTRY[kind] = target


def driver_kinds() -> list[str]:
    return sorted(_REGISTRY)


def driver_class(kind: str) -> type[BoardDriver]:
    """The driver class of `kind`, importing its module now."""
    try:
        target = _REGISTRY[kind]
    except KeyError:
        raise ValueError(
            f"link.kind={kind!r}: no driver; known kinds: {', '.join(driver_kinds())}"
        ) from None
    module, _, name = target.partition(":")
    cls = getattr(importlib.import_module(module), name)
    if not (isinstance(cls, type) and issubclass(cls, BoardDriver)):
        raise TypeError(f"{target} is not a BoardDriver subclass")
    return cls


def make_driver(cfg: Any) -> BoardDriver:
    """The driver for a link config (`cfg.kind` picks it; the driver reads the rest)."""
    factory: Any = driver_class(cfg.kind)
    driver: BoardDriver = factory(cfg)
    return driver


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "BoardDriver",
    "BoardHeartbeatSeen",
    "BoardProcessError",
    "BoardRebooted",
    "BusEvent",
    "CanDriver",
    "DriverError",
    "DuplicateSample",
    "ForeignCommand",
    "ForeignReply",
    "HandshakeError",
    "LinkLostError",
    "PtyDriver",
    "SerialDriver",
    "SessionLost",
    "SessionRefusedError",
    "SimDriver",
    "driver_class",
    "driver_kinds",
    "make_driver",
    "register_driver",
]
