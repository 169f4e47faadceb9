"""The operator socket: a Unix stream socket serving the JSON-lines protocol, in threads of its
own that never touch the driver.

One thread accepts; each connection gets a thread (at most `MAX_CLIENTS`) that reads request
lines, checks the peer's credentials (hydrod.service.access: SO_PEERCRED, never anything the
client says), answers read-only commands from the status snapshot the loop publishes (no
lock: the loop replaces one immutable object), validates the rest as far as it can without
the loop (an experiment and its overrides, a reference, a reloaded config: the slow parts,
kept out of the loop's thread) and hands it to the loop's queue, then waits for the loop's
answer (`service.answer_timeout_s`). A refused permission is answered at once and logged by
the loop as a `permission_denied` event with the uid.

The socket file is created with `service.socket_mode` (0660) and `service.socket_group`; a
stale socket of a dead hydrod is replaced, a live one (another hydrod answering) is an error.
These threads run with ordinary scheduling (never at the loop's real-time priority).
"""

from __future__ import annotations

import contextlib
import grp
import os
import queue
import socket
import stat
import threading
import time
from pathlib import Path
from typing import Any

import structlog

from hydrod.lifecycle import Command
from hydrod.runtime import below_the_loop
from hydrod.service import protocol
from hydrod.service.access import Peer, Role, authorise, peer_of
from hydrod.service.engine import Note, ServiceEngine, Submitted
from hydrod.service.experiments import ExperimentError, definitions

MAX_CLIENTS = 16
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


class ControlServer:
    """The socket's threads (module docstring)."""

    def __init__(
        self, path: Path, engine: ServiceEngine, *, mode: int = 0o660, group: str | None = None
    ) -> None:
        self.path = path
        self.engine = engine
        self.log = structlog.get_logger("hydrod")
        self._sock = bind_socket(path, mode, group)
        self._stop = threading.Event()
        self._clients: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._accept = threading.Thread(
            target=self._accept_loop, name="hydrod-ctl-accept", daemon=True
        )
        self.served = 0

    def start(self) -> None:
        self._accept.start()

    def close(self) -> None:
        """Stop accepting, close every connection, remove the socket file."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()
        with self._lock:
            for c in list(self._clients):
                with contextlib.suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
        self._accept.join(timeout=5)
        with contextlib.suppress(OSError):
            self.path.unlink()

    # -- threads ----------------------------------------------------------------------------

    def _accept_loop(self) -> None:
        below_the_loop()
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            with self._lock:
                busy = len(self._clients) >= MAX_CLIENTS
                if not busy:
                    self._clients.add(conn)
            if busy:
                with contextlib.suppress(OSError):
                    conn.sendall(
                        protocol.encode(
                            protocol.refusal(
                                self.engine.snapshot.state, f"busy: {MAX_CLIENTS} clients connected"
                            )
                        )
                    )
                conn.close()
                continue
            threading.Thread(
                target=self._serve, args=(conn,), name="hydrod-ctl-client", daemon=True
            ).start()

    def _serve(self, conn: socket.socket) -> None:
        below_the_loop()
        try:
            peer = peer_of(conn)
            buf = b""
            while not self._stop.is_set():
                chunk = conn.recv(4096)
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    if line.strip():
                        self._answer(conn, peer, line)
                if len(buf) > protocol.MAX_LINE_BYTES:
                    conn.sendall(
                        protocol.encode(
                            protocol.refusal(
                                self.engine.snapshot.state,
                                f"bad request: a line longer than {protocol.MAX_LINE_BYTES} bytes",
                            )
                        )
                    )
                    return
        except OSError:
            return  # the client went away
        finally:
            with self._lock:
                self._clients.discard(conn)
            conn.close()

    # -- one request ------------------------------------------------------------------------

    def _answer(self, conn: socket.socket, peer: Peer, line: bytes) -> None:
        engine = self.engine
        try:
            req = protocol.parse_request(line)
        except protocol.BadRequestError as exc:
            conn.sendall(
                protocol.encode(protocol.refusal(engine.snapshot.state, f"bad request: {exc}"))
            )
            return
        svc = engine.cfg.service
        needed = Role.VIEWER if req.command.read_only else Role.OPERATOR
        denied = authorise(peer, needed, svc.viewers, svc.operators)
        if denied is not None:
            engine.requests.put(
                Note(
                    "permission_denied",
                    {"uid": peer.uid, "user": peer.user, "pid": peer.pid, "cmd": req.command.value},
                )
            )
            self.log.warning(
                "permission_denied",
                uid=peer.uid,
                user=peer.user,
                pid=peer.pid,
                cmd=req.command.value,
            )
            conn.sendall(protocol.encode(protocol.refusal(engine.snapshot.state, denied, req.id)))
            return
        self.served += 1
        if req.command is Command.WATCH:
            self._watch(conn, req)
            return
        conn.sendall(protocol.encode(self._reply(req, peer)))

    def _reply(self, req: protocol.Request, peer: Peer) -> dict[str, Any]:
        engine = self.engine
        if req.command is Command.STATUS:
            snap = engine.snapshot
            return protocol.success(snap.state, snap.line(), req.id, status=snap.as_dict())
        if req.command is Command.EXPERIMENTS:
            return protocol.success(
                engine.snapshot.state, "experiments", req.id, experiments=experiment_list(engine)
            )
        try:
            prepared = engine.prepare(req)
        except ExperimentError as exc:
            if req.command is Command.RELOAD:
                engine.notifier.ready()
            return protocol.refusal(
                engine.snapshot.state, "refused: " + "; ".join(exc.errors), req.id
            )
        answer: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        engine.requests.put(Submitted(req, peer, answer, prepared))
        timeout = engine.cfg.service.answer_timeout_s
        try:
            return answer.get(timeout=timeout)
        except queue.Empty:
            return protocol.refusal(
                engine.snapshot.state,
                f"no answer from the control loop within {timeout:g} s "
                "(it may still apply the command: check status)",
                req.id,
            )

    def _watch(self, conn: socket.socket, req: protocol.Request) -> None:
        """Status answers every interval until the client closes (or the service stops)."""
        while not self._stop.is_set():
            snap = self.engine.snapshot
            conn.sendall(
                protocol.encode(
                    protocol.success(snap.state, snap.line(), req.id, status=snap.as_dict())
                )
            )
            if self._stop.wait(req.interval_s):
                return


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
