"""The live view: a tap in the daemon (never blocks) and `hydrod live`, the Foxglove server.

The daemon's logger feeds a :class:`LiveTap` from its writer thread (every ``live.period_s``,
never from the control loop); the tap sends each record over a Unix SOCK_SEQPACKET socket to
``hydrod live`` (:mod:`hydrod.live.server`), a separate process that serves the Foxglove
WebSocket protocol with the Foxglove SDK. The wire between the two is :mod:`hydrod.live.wire`.
"""

from hydrod.live.config import LiveConfig
from hydrod.live.tap import LiveTap

__all__ = ["LiveConfig", "LiveTap"]
