"""`hydrod live`: the live view's server, a process apart from the control daemon.

It listens on a Unix SOCK_SEQPACKET socket for the daemon's tap (hydrod.live.tap) and
re-publishes every record on a Foxglove WebSocket server (the Foxglove SDK): Foxglove or
Lichtblick connect to ``ws://host:port`` and see the run's channels live, with the same
topics and schemas as its MCAP log. Channels outlive a daemon's connection (a restarted
daemon carries on on the same channels); a channel whose schema changes is re-advertised.

Decisions: the Unix socket is created 0660 (the daemon's group connects), in a directory the
unit provides; a stale socket file (nobody listening) is replaced, a live one is refused; a
packet that is not a frame of hydrod.live.wire is counted and dropped, never fatal.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import stat
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydrod.live import wire


class LiveServerError(RuntimeError):
    """The server cannot start (socket path or port unusable); the message says why."""


@dataclass
class LiveStats:
    connections: int = 0
    messages: int = 0
    bad_packets: int = 0
    channels: int = 0
    unknown_channel: int = 0
    by_topic: dict[str, int] = field(default_factory=dict)


def _listen(path: Path) -> socket.socket:
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise LiveServerError(f"{path}: exists and is not a socket; refusing to replace it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink()  # stale: nobody listens on it
        else:
            raise LiveServerError(f"{path}: another hydrod live is listening there")
        finally:
            probe.close()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
    try:
        sock.bind(str(path))
        os.chmod(path, 0o660)
        sock.listen(4)
    except OSError as exc:
        sock.close()
        raise LiveServerError(f"{path}: cannot listen: {exc.strerror or exc}") from None
    sock.setblocking(False)
    return sock


class LiveServer:
    """The Unix socket for the daemon plus the Foxglove WebSocket server for the viewers."""

    def __init__(self, socket_path: Path, host: str, port: int, *, name: str = "hydrod") -> None:
        import foxglove

        self._foxglove = foxglove
        self.socket_path = Path(socket_path)
        self._context = foxglove.Context()
        self._listener = _listen(self.socket_path)
        try:
            self._ws = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except Exception as exc:  # the SDK raises its own error types for bind failures
            self._close_listener()
            raise LiveServerError(f"cannot serve on {host}:{port}: {exc}") from None
        self.host = host
        self.port: int = self._ws.port
        self.stats = LiveStats()
        self._channels: dict[str, tuple[bytes, Any]] = {}  # topic -> (schema, SDK channel)
        # per connection: channel id -> SDK channel
        self._routes: dict[socket.socket, dict[int, tuple[str, Any]]] = {}
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def serve(self) -> None:
        """Relay until stop() (or a signal handler calling it); then close everything."""
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        try:
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.2):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    if sock is self._listener:
                        self._accept(sel)
                    else:
                        self._receive(sel, sock)
        finally:
            for sock in list(self._routes):
                sel.unregister(sock)
                sock.close()
            self._routes.clear()
            sel.close()
            self.close()

    def close(self) -> None:
        for _, channel in self._channels.values():
            with contextlib.suppress(Exception):
                channel.close()
        self._channels.clear()
        with contextlib.suppress(Exception):
            self._ws.stop()
        self._close_listener()

    def _close_listener(self) -> None:
        with contextlib.suppress(OSError):
            self._listener.close()
        with contextlib.suppress(OSError):
            self.socket_path.unlink()

    def _accept(self, sel: selectors.BaseSelector) -> None:
        try:
            conn, _ = self._listener.accept()
        except BlockingIOError:
            return
        conn.setblocking(False)
        self._routes[conn] = {}
        self.stats.connections += 1
        sel.register(conn, selectors.EVENT_READ)

    def _receive(self, sel: selectors.BaseSelector, conn: socket.socket) -> None:
        for _ in range(256):  # bounded per wake-up: the other connections get their turn
            try:
                packet = conn.recv(wire.MAX_PACKET)
            except BlockingIOError:
                return
            except OSError:
                packet = b""
            if not packet:  # the daemon went away; its channels stay for the viewers
                sel.unregister(conn)
                conn.close()
                del self._routes[conn]
                return
            try:
                channels, msg = wire.parse(packet)
            except wire.WireError:
                self.stats.bad_packets += 1
                continue
            if channels is not None:
                self._advertised(conn, channels)
            elif msg is not None:
                self._relay(conn, *msg)

    def _advertised(self, conn: socket.socket, channels: list[wire.WireChannel]) -> None:
        routes: dict[int, tuple[str, Any]] = {}
        for c in channels:
            known = self._channels.get(c.topic)
            if known is None or known[0] != c.schema:
                if known is not None:
                    known[1].close()
                schema = self._foxglove.Schema(
                    name=c.schema_name, encoding="jsonschema", data=c.schema
                )
                channel = self._foxglove.Channel(
                    c.topic, schema=schema, message_encoding="json", context=self._context
                )
                known = self._channels[c.topic] = (c.schema, channel)
                self.stats.channels = len(self._channels)
            routes[c.id] = (c.topic, known[1])
        self._routes[conn] = routes

    def _relay(self, conn: socket.socket, cid: int, log_time_ns: int, data: bytes) -> None:
        route = self._routes.get(conn, {}).get(cid)
        if route is None:
            self.stats.unknown_channel += 1
            return
        topic, channel = route
        channel.log(data, log_time=log_time_ns)
        self.stats.messages += 1
        self.stats.by_topic[topic] = self.stats.by_topic.get(topic, 0) + 1
