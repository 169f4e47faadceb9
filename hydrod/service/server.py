"""The operator socket: a Unix stream socket serving the JSON-lines protocol, in a thread of
its own that never touches the driver.

One thread serves every connection (a selector over the listening socket, the clients and a
wake-up pipe; at most `MAX_CLIENTS` at a time, no thread per connection): it reads request
lines, checks the peer's credentials (hydrod.service.access: SO_PEERCRED, never anything the
client says), answers read-only commands from the status snapshot the loop publishes (no
lock: the loop replaces one immutable object; its encoded answer is cached per snapshot),
validates the rest as far as it can without the loop (an experiment and its overrides, a
reference, a reloaded config: the slow parts, kept out of the loop's thread) and hands it to
the loop's queue. The loop's answer comes back through a queue and one byte on the wake-up
pipe (one write, never blocking the loop); a connection's later requests wait behind a
pending one, in order; an answer later than `service.answer_timeout_s` is replaced by a
refusal that says so. A refused permission is answered at once and logged by the loop as a
`permission_denied` event with the uid. `watch` streams status answers at its interval.

The socket file is created with `service.socket_mode` (0660) and `service.socket_group`; a
stale socket of a dead hydrod is replaced, a live one (another hydrod answering) is an error.
The thread runs one real-time priority below the loop, on its CPU (runtime.below_the_loop, as
the MCAP writer does): it takes the GIL, and at an ordinary priority any process could preempt
it while it holds it, with the loop waiting.
"""

from __future__ import annotations

import contextlib
import grp
import os
import queue
import selectors
import socket
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from hydrod.lifecycle import Command
from hydrod.priority import below_the_loop
from hydrod.service import protocol
from hydrod.service.access import Peer, Role, authorise, peer_of
from hydrod.service.engine import Note, ServiceEngine, Snapshot, Submitted
from hydrod.service.experiments import ExperimentError, definitions

MAX_CLIENTS = 16
#: A client that does not take an answer within this is dropped (a stalled `watch`).
SEND_TIMEOUT_S = 0.5
#: AF_UNIX paths are at most 107 bytes (sun_path is 108 with the NUL).
MAX_PATH_BYTES = 107


class SocketError(RuntimeError):
    """The operator socket cannot be set up (the message names the path and why)."""


def _gid(group: str) -> int:
    if group.isdigit():
        return int(group)
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise SocketError(f"service.socket_group {group!r}: no such group") from None


def bind_socket(path: Path, mode: int, group: str | None) -> socket.socket:
    """A listening Unix socket at `path` with `mode` and `group` (SocketError says why not)."""
    text = os.fsencode(path)
    if len(text) > MAX_PATH_BYTES:
        raise SocketError(
            f"service.socket {path}: {len(text)} bytes, longer than the "
            f"{MAX_PATH_BYTES} a Unix socket path may have"
        )
    if not path.parent.is_dir():
        raise SocketError(
            f"service.socket {path}: directory {path.parent} does not exist "
            "(systemd's RuntimeDirectory=hydrod creates /run/hydrod; or pass "
            "--socket PATH)"
        )
    with contextlib.suppress(FileNotFoundError):
        st = path.lstat()
        if not stat.S_ISSOCK(st.st_mode):
            raise SocketError(f"service.socket {path}: exists and is not a socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.settimeout(1.0)
            probe.connect(str(path))
        except OSError:
            path.unlink()  # a dead hydrod's socket
        else:
            raise SocketError(
                f"service.socket {path}: another process is serving it "
                "(a hydrod serve is running already)"
            )
        finally:
            probe.close()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    try:
        sock.bind(str(path))
        # Before listen(): no client can connect while the permissions are still wider.
        os.chmod(path, mode)
        if group is not None:
            os.chown(path, -1, _gid(group))
        sock.listen(MAX_CLIENTS)
    except OSError as exc:
        sock.close()
        with contextlib.suppress(OSError):
            path.unlink()
        raise SocketError(f"service.socket {path}: {exc.strerror or exc}") from None
    except SocketError:
        sock.close()
        with contextlib.suppress(OSError):
            path.unlink()
        raise
    return sock


@dataclass(eq=False)
class _Client:
    """One connection's state in the server thread."""

    sock: socket.socket
    peer: Peer
    inbuf: bytes = b""
    #: the token and deadline of the request waiting for the loop's answer
    waiting: tuple[int, float, Any] | None = None
    watch: protocol.Request | None = None
    next_watch: float = 0.0


class ControlServer:
    """The socket's thread (module docstring)."""

    def __init__(
        self, path: Path, engine: ServiceEngine, *, mode: int = 0o660, group: str | None = None
    ) -> None:
        self.path = path
        self.engine = engine
        self.log = structlog.get_logger("hydrod")
        self._sock = bind_socket(path, mode, group)
        self._sock.setblocking(False)
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._outbox: queue.SimpleQueue[tuple[_Client, int, dict[str, Any]]] = queue.SimpleQueue()
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._sock, selectors.EVENT_READ, None)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._clients: dict[int, _Client] = {}
        self._stop = False
        self._token = 0
        self._cached: tuple[Snapshot, dict[str, Any]] | None = None
        self._thread = threading.Thread(target=self._run, name="hydrod-ctl", daemon=True)
        self.served = 0

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        """Stop serving, close every connection, remove the socket file."""
        self._stop = True
        self._wake()
        self._thread.join(timeout=5)
        for c in list(self._clients.values()):
            self._drop(c)
        self._sel.close()
        self._sock.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            self.path.unlink()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):  # a full pipe is awake already
            os.write(self._wake_w, b"x")

    # -- the thread -------------------------------------------------------------------------

    def _run(self) -> None:
        below_the_loop()
        while not self._stop:
            events = self._sel.select(self._timeout())
            for key, _ in events:
                if key.fileobj is self._sock:
                    self._accept()
                elif key.fileobj == self._wake_r:
                    with contextlib.suppress(OSError):
                        os.read(self._wake_r, 4096)
                    self._deliver()
                else:
                    self._readable(key.data)
            self._timers()

    def _timeout(self) -> float:
        due = [c.next_watch for c in self._clients.values() if c.watch is not None]
        due += [c.waiting[1] for c in self._clients.values() if c.waiting is not None]
        if not due:
            return 1.0
        return max(0.0, min(due) - time.monotonic())

    def _accept(self) -> None:
        try:
            conn, _ = self._sock.accept()
        except OSError:
            return
        if len(self._clients) >= MAX_CLIENTS:
            with contextlib.suppress(OSError):
                conn.sendall(self._refuse(f"busy: {MAX_CLIENTS} clients connected"))
            conn.close()
            return
        try:
            peer = peer_of(conn)
        except OSError:
            conn.close()
            return
        conn.settimeout(SEND_TIMEOUT_S)  # sends only: reads happen when readable
        client = _Client(conn, peer)
        self._clients[conn.fileno()] = client
        self._sel.register(conn, selectors.EVENT_READ, client)

    def _drop(self, c: _Client) -> None:
        self._clients.pop(c.sock.fileno(), None)
        with contextlib.suppress(KeyError, ValueError, OSError):
            self._sel.unregister(c.sock)
        c.sock.close()

    def _send(self, c: _Client, data: bytes) -> bool:
        try:
            c.sock.sendall(data)
        except OSError:  # gone, or not reading (a stalled watch): let it go
            self._drop(c)
            return False
        return True

    def _readable(self, c: _Client) -> None:
        try:
            chunk = c.sock.recv(65536)
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(c)
            return
        c.inbuf += chunk
        if b"\n" not in c.inbuf and len(c.inbuf) > protocol.MAX_LINE_BYTES:
            self._send(
                c, self._refuse(f"bad request: a line longer than {protocol.MAX_LINE_BYTES} bytes")
            )
            self._drop(c)
            return
        self._work(c)

    def _work(self, c: _Client) -> None:
        """The connection's complete lines, in order, until one waits for the loop."""
        while c.waiting is None and c.watch is None and b"\n" in c.inbuf:
            line, c.inbuf = c.inbuf.split(b"\n", 1)
            if line.strip() and not self._line(c, line):
                return

    def _deliver(self) -> None:
        while True:
            try:
                c, token, answer = self._outbox.get_nowait()
            except queue.Empty:
                return
            if c.waiting is None or c.waiting[0] != token or c.sock.fileno() < 0:
                continue  # answered by a timeout already, or gone
            c.waiting = None
            if self._send(c, protocol.encode(answer)):
                self._work(c)

    def _timers(self) -> None:
        now = time.monotonic()
        for c in list(self._clients.values()):
            if c.waiting is not None and now >= c.waiting[1]:
                timeout = self.engine.cfg.service.answer_timeout_s
                rid = c.waiting[2]
                c.waiting = None
                if self._send(
                    c,
                    protocol.encode(
                        protocol.refusal(
                            self.engine.snapshot.state,
                            f"no answer from the control loop within {timeout:g} s (it may still "
                            "apply the command: check status)",
                            rid,
                        )
                    ),
                ):
                    self._work(c)
            elif c.watch is not None and now >= c.next_watch:
                c.next_watch = now + c.watch.interval_s
                self._send(c, self._status(c.watch.id))

    # -- one request ------------------------------------------------------------------------

    def _refuse(self, error: str, rid: Any = None) -> bytes:
        return protocol.encode(protocol.refusal(self.engine.snapshot.state, error, rid))

    def _line(self, c: _Client, line: bytes) -> bool:
        """Handle one request line; False if the connection is gone."""
        engine = self.engine
        try:
            req = protocol.parse_request(line)
        except protocol.BadRequestError as exc:
            return self._send(c, self._refuse(f"bad request: {exc}"))
        svc = engine.cfg.service
        needed = Role.VIEWER if req.command.read_only else Role.OPERATOR
        denied = authorise(c.peer, needed, svc.viewers, svc.operators)
        if denied is not None:
            peer = c.peer
            fields = {"uid": peer.uid, "user": peer.user, "pid": peer.pid, "cmd": req.command.value}
            engine.requests.put(Note("permission_denied", fields))
            self.log.warning("permission_denied", **fields)
            return self._send(c, self._refuse(denied, req.id))
        self.served += 1
        if req.command is Command.STATUS:
            return self._send(c, self._status(req.id))
        if req.command is Command.WATCH:
            c.watch, c.next_watch = req, time.monotonic()
            return True
        if req.command is Command.EXPERIMENTS:
            return self._send(
                c,
                protocol.encode(
                    protocol.success(
                        engine.snapshot.state,
                        "experiments",
                        req.id,
                        experiments=experiment_list(engine),
                    )
                ),
            )
        return self._submit(c, req)

    def _status(self, rid: Any) -> bytes:
        snap = self.engine.snapshot
        cached = self._cached
        if cached is None or cached[0] is not snap:
            answer = protocol.success(snap.state, snap.line(), None, status=snap.as_dict())
            self._cached = cached = (snap, answer)
        answer = cached[1] if rid is None else {**cached[1], "id": rid}
        return protocol.encode(answer)

    def _submit(self, c: _Client, req: protocol.Request) -> bool:
        engine = self.engine
        try:
            prepared = engine.prepare(req)
        except ExperimentError as exc:
            if req.command is Command.RELOAD:
                engine.notifier.ready()
            return self._send(c, self._refuse("refused: " + "; ".join(exc.errors), req.id))
        self._token += 1
        token = self._token

        def reply(answer: dict[str, Any]) -> None:  # in the loop's thread: never blocks
            self._outbox.put((c, token, answer))
            self._wake()

        c.waiting = (token, time.monotonic() + engine.cfg.service.answer_timeout_s, req.id)
        engine.requests.put(Submitted(req, c.peer, reply, prepared))
        return True


def experiment_list(engine: ServiceEngine) -> dict[str, Any]:
    """The experiments of the running config, as `hydrod ctl experiments` lists them."""
    out: dict[str, Any] = {}
    for name, exp in definitions(engine.cfg).items():
        ref = exp.reference
        out[name] = {
            "description": exp.description,
            "reference": None if ref is None else ref.model_dump(mode="json"),
            "mode": exp.mode or engine.cfg.controller.mode,
            "duration_s": exp.duration_s,
            "estimates": exp.estimates
            if isinstance(exp.estimates, str)
            else exp.estimates.model_dump(mode="json"),
            "then": exp.then,
        }
    return out
