"""The board on a CAN bus: a python-can Bus built from the config (any interface).

The link listens to the board's identifiers and to the host identifiers of its node (monitor
mode), so a second host commanding the same board is heard (`ForeignCommand`). udp_multicast
opens firmware_protocol's `GroupBoundBus` (bound to its group; bad datagrams and the bus's own
frames dropped).
"""

from __future__ import annotations

import contextlib
import errno
from typing import TYPE_CHECKING, Any, Protocol

import can

from firmware_protocol.link import CanLink, Link
from firmware_protocol.udp_multicast import open_bus
from hydrod.drivers.base import SIM_HINT, BoardDriver, LinkLostError

if TYPE_CHECKING:
    from collections.abc import Mapping


class CanBusSettings(Protocol):
    """What CanDriver reads of its config (hydrod.config.CanLinkConfig has all of it)."""

    @property
    def interface(self) -> str: ...
    @property
    def channel(self) -> str: ...
    @property
    def bitrate(self) -> int | None: ...
    @property
    def node_id(self) -> int: ...
    @property
    def bus_kwargs(self) -> Mapping[str, Any]: ...
    @property
    def handshake_timeout_s(self) -> float: ...


def cannot_open_text(cfg: CanBusSettings, exc: BaseException) -> str:
    """Why a CAN bus did not open, what to check and how to try without hardware."""
    head = f"cannot open CAN bus {cfg.interface}:{cfg.channel} ({exc})"
    if cfg.interface == "socketcan":
        nosys = isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT
        first = (
            "this kernel has no SocketCAN (AF_CAN is not supported here: common in "
            "containers and VMs)"
            if nosys
            else "no SocketCAN in this kernel"
        )
        return (
            f"{head}. Likely causes: {first}; `{cfg.channel}` is missing or down; or "
            f"`link.interface` names the wrong python-can interface for this adapter (pcan, "
            f"kvaser, ...). Check with: ip -details link show {cfg.channel} (bring it up: ip "
            f"link set {cfg.channel} up type can bitrate {cfg.bitrate or 500000}). {SIM_HINT}"
        )
    if cfg.interface == "udp_multicast":
        return (
            f"{head}. udp_multicast is the development transport: it needs IPv6 multicast on "
            f"this host and an interface-local group (ff11::...) as `link.channel`; check "
            f"with: ip -6 route show table local | grep ff00. {SIM_HINT}"
        )
    return (
        f"{head}. Likely causes: the adapter is not plugged in or its driver/library is not "
        f"installed; `link.interface` ({cfg.interface}) or `link.channel` ({cfg.channel}) "
        f"does not name it; `link.bus_kwargs` does not suit it. Check with: python -m "
        f"can.logger -i {cfg.interface} -c {cfg.channel}. {SIM_HINT}"
    )


class CanDriver(BoardDriver):
    kind = "can"

    def __init__(self, cfg: CanBusSettings) -> None:
        super().__init__(cfg.handshake_timeout_s)
        self.cfg = cfg

    def describe(self) -> str:
        return f"can {self.cfg.interface}:{self.cfg.channel} node {self.cfg.node_id}"

    def no_answer_hint(self) -> str:
        return (
            f"is the board powered, on this bus ({self.cfg.interface}:{self.cfg.channel}) and "
            f"set to node id {self.cfg.node_id} (`link.node_id`)? Is the bit rate the board's? "
            f"(watch the bus with: candump {self.cfg.channel})"
        )

    def _open_link(self) -> Link:
        kwargs: dict[str, Any] = dict(self.cfg.bus_kwargs)
        if self.cfg.bitrate is not None and self.cfg.interface != "udp_multicast":
            kwargs["bitrate"] = self.cfg.bitrate
        try:
            bus = open_bus(self.cfg.interface, self.cfg.channel, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
            raise LinkLostError(cannot_open_text(self.cfg, exc)) from exc
        link = CanLink(bus, self.cfg.node_id, role="host", monitor=True)
        # Filtering is an optimisation: the link ignores other nodes' frames anyway.
        with contextlib.suppress(can.CanError, OSError, NotImplementedError):
            bus.set_filters(link.can_filters())  # type: ignore[arg-type]
        return link
