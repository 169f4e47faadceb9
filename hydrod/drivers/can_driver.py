"""The board on a CAN bus: a python-can Bus built from the config (any interface)."""

from __future__ import annotations

import contextlib
from typing import Any

import can

from firmware_protocol.link import CanLink, Link
from hydrod.config import CanLinkConfig
from hydrod.drivers.base import BoardDriver, LinkLostError


class CanDriver(BoardDriver):
    kind = "can"

    def __init__(self, cfg: CanLinkConfig) -> None:
        super().__init__(cfg.handshake_timeout_s)
        self.cfg = cfg

    def describe(self) -> str:
        return f"can {self.cfg.interface}:{self.cfg.channel} node {self.cfg.node_id}"

    def _open_link(self) -> Link:
        kwargs: dict[str, Any] = dict(self.cfg.bus_kwargs)
        if self.cfg.bitrate is not None and self.cfg.interface != "udp_multicast":
            kwargs["bitrate"] = self.cfg.bitrate
        try:
            bus = can.Bus(interface=self.cfg.interface, channel=self.cfg.channel, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise LinkLostError(f"cannot open CAN bus {self.describe()}: {exc}") from exc
        link = CanLink(bus, self.cfg.node_id, role="host")
        # Filtering is an optimisation: the link ignores other nodes' frames anyway.
        with contextlib.suppress(can.CanError, OSError, NotImplementedError):
            bus.set_filters(link.can_filters())  # type: ignore[arg-type]
        return link
