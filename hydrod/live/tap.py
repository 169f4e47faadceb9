"""The daemon's end of the live view: hand records to `hydrod live`, never blocking.

A :class:`LiveTap` holds a non-blocking Unix SOCK_SEQPACKET connection to ``hydrod live``.
:meth:`LiveTap.publish` is one ``send`` with MSG_DONTWAIT: a record that the socket cannot take
at once (nobody listening, the viewer's queue full) is dropped and counted, never waited for.
While disconnected, a (non-blocking) reconnect is tried at most every ``reconnect_s``; each new
connection first carries the channels and their schemas. Called from the logger's writer
thread only (hydrod.logs.mcap_log), never from the control loop.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from hydrod.live import wire


class LiveTap:
    """Publish JSON records to a `hydrod live` listening on ``path``; drop when nobody is."""

    def __init__(
        self, path: Path, *, reconnect_s: float = 1.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.path = Path(path)
        self.reconnect_s = reconnect_s
        self._clock = clock
        self._sock: socket.socket | None = None
        self._next_try = 0.0
        self._channels: list[wire.WireChannel] = []
        self._ids: dict[str, int] = {}
        self.sent = 0
        self.dropped = 0
        self.connects = 0

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def advertise(self, channels: Sequence[tuple[str, str, bytes]]) -> None:
        """The channels (topic, schema name, JSON schema) records will be published on."""
        self._channels = [wire.WireChannel(i + 1, t, n, s) for i, (t, n, s) in enumerate(channels)]
        self._ids = {c.topic: c.id for c in self._channels}
        if self._sock is None:
            self._connect()  # at once: a viewer sees the channels before the first record
        elif not self._send(wire.advertise(self._channels)):
            self._disconnect()

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> bool:
        """Send one record now or drop it (False). Never blocks, never raises."""
        cid = self._ids.get(topic)
        if cid is None or (self._sock is None and not self._connect()):
            self.dropped += 1
            return False
        if self._send(wire.message(cid, log_time_ns, data)):
            self.sent += 1
            return True
        self.dropped += 1
        return False

    def close(self) -> None:
        self._disconnect()

    def _send(self, packet: bytes) -> bool:
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.send(packet, socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL)
            return True
        except BlockingIOError:
            return False  # the viewer is behind: drop, keep the connection
        except OSError:
            self._disconnect()  # it went away (EPIPE, ECONNRESET, ...)
            return False

    def _connect(self) -> bool:
        now = self._clock()
        if now < self._next_try:
            return False
        self._next_try = now + self.reconnect_s
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        sock.setblocking(False)
        try:
            sock.connect(str(self.path))
        except OSError:  # no listener (ENOENT, ECONNREFUSED), backlog full (EAGAIN)
            sock.close()
            return False
        self._sock = sock
        self.connects += 1
        if not self._send(wire.advertise(self._channels)):
            self._disconnect()
            return False
        return True

    def _disconnect(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()
