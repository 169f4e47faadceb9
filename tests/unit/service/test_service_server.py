"""The operator socket's server (hydrod.service.server) with a stand-in for the loop: what a
client sees, request by request, and what the loop's queue receives."""

from __future__ import annotations

import os
import queue
import socket
import stat
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hydrod.config import parse_config
from hydrod.service import protocol
from hydrod.service.client import CtlClient, CtlError, call
from hydrod.service.engine import Note, Snapshot, Submitted
from hydrod.service.server import MAX_CLIENTS, ControlServer, SocketError, bind_socket


class FakeEngine:
    """The engine's server-facing half: the config, the snapshot, the queue."""

    def __init__(self, answer_timeout_s: float = 5.0) -> None:
        self.cfg = parse_config(
            {"link": {"kind": "sim"}, "service": {"answer_timeout_s": answer_timeout_s}}
        )
        self.snapshot = Snapshot("IDLE", 0, 0, "both")
        self.requests: queue.SimpleQueue[Submitted | Note] = queue.SimpleQueue()
        self.notifier = None

    def prepare(self, request: protocol.Request) -> Any:
        return None


class FakeLoop(threading.Thread):
    """Answers every Submitted after `delay_s`, echoing its command."""

    def __init__(self, engine: FakeEngine, delay_s: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.engine, self.delay_s = engine, delay_s
        self.seen: list[str] = []
        self.stop = False

    def run(self) -> None:
        while not self.stop:
            try:
                item = self.engine.requests.get(timeout=0.05)
            except queue.Empty:
                continue
            if isinstance(item, Submitted):
                time.sleep(self.delay_s)
                self.seen.append(item.request.command.value)
                item.answer(
                    protocol.success(
                        "HOLDING", f"did {item.request.command.value}", item.request.id
                    )
                )


@pytest.fixture
def sockdir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="hydrod-srv-") as d:
        yield Path(d)


def serve(sockdir: Path, engine: FakeEngine) -> ControlServer:
    srv = ControlServer(sockdir / "s.sock", engine)  # type: ignore[arg-type]
    srv.start()
    return srv


def test_status_is_answered_from_the_snapshot_and_commands_from_the_loop(sockdir: Path) -> None:
    engine = FakeEngine()
    loop = FakeLoop(engine)
    loop.start()
    srv = serve(sockdir, engine)
    try:
        st = call(srv.path, {"cmd": "status", "id": 3})
        assert st["ok"] and st["state"] == "IDLE" and st["id"] == 3
        assert st["status"]["cycle"] == 0
        engine.snapshot = Snapshot("RUNNING", 42, 0, "pid")  # the loop publishes a new one
        assert call(srv.path, {"cmd": "status"})["status"]["cycle"] == 42
        assert call(srv.path, {"cmd": "arm"})["message"] == "did arm"
        assert call(srv.path, {"cmd": "launch"})["error"].startswith("bad request: unknown cmd")
    finally:
        srv.close()
        loop.stop = True
    assert loop.seen == ["arm"]


def test_pipelined_requests_are_answered_in_order(sockdir: Path) -> None:
    """Three lines sent at once on one connection, the first waiting for the loop: the
    answers come back in request order."""
    engine = FakeEngine()
    loop = FakeLoop(engine, delay_s=0.2)
    loop.start()
    srv = serve(sockdir, engine)
    try:
        with CtlClient(srv.path) as c:
            c._sock.sendall(
                b'{"cmd": "arm", "id": 1}\n{"cmd": "status", "id": 2}\n{"cmd": "disarm", "id": 3}\n'
            )
            ids = [c.receive()["id"] for _ in range(3)]
    finally:
        srv.close()
        loop.stop = True
    assert ids == [1, 2, 3]


def test_a_late_loop_answer_is_replaced_by_a_timeout_refusal(sockdir: Path) -> None:
    engine = FakeEngine(answer_timeout_s=0.2)
    loop = FakeLoop(engine, delay_s=0.6)
    loop.start()
    srv = serve(sockdir, engine)
    try:
        with CtlClient(srv.path) as c:
            answer = c.request({"cmd": "arm"})
            assert not answer["ok"]
            assert answer["error"].startswith("no answer from the control loop within 0.2 s")
            time.sleep(0.6)  # the late answer arrives and is dropped
            assert c.request({"cmd": "status"})["ok"]  # the next answer is the status
    finally:
        srv.close()
        loop.stop = True


def test_watch_streams_the_status_at_its_interval(sockdir: Path) -> None:
    engine = FakeEngine()
    srv = serve(sockdir, engine)
    try:
        with CtlClient(srv.path) as c:
            t0 = time.monotonic()
            stream = c.stream({"cmd": "watch", "interval_s": 0.1})
            got = [next(stream) for _ in range(4)]
            took = time.monotonic() - t0
    finally:
        srv.close()
    assert all(a["ok"] and "status" in a for a in got)
    assert 0.25 <= took <= 2.0, took


def test_a_denied_request_is_answered_and_queued_for_the_log(
    sockdir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What the server does with a refusal of hydrod.service.access (its logic has its own
    specs): the answer, and a permission_denied note with the kernel's uid for the loop."""
    import hydrod.service.server as server_mod

    monkeypatch.setattr(
        server_mod, "authorise", lambda *a, **kw: "permission denied: (as access.authorise says)"
    )
    engine = FakeEngine()
    srv = serve(sockdir, engine)
    try:
        answer = call(srv.path, {"cmd": "arm"})
    finally:
        srv.close()
    assert answer == {
        "ok": False,
        "state": "IDLE",
        "error": "permission denied: (as access.authorise says)",
    }
    note = engine.requests.get_nowait()
    assert isinstance(note, Note) and note.kind == "permission_denied"
    assert note.fields["cmd"] == "arm" and note.fields["uid"] == os.getuid()


def test_an_overlong_line_is_refused_and_the_connection_closed(sockdir: Path) -> None:
    srv = serve(sockdir, FakeEngine())
    try:
        with CtlClient(srv.path) as c:
            c._sock.sendall(b"x" * (protocol.MAX_LINE_BYTES + 10))
            assert "a line longer than" in c.receive()["error"]
            with pytest.raises(CtlError, match="closed the connection"):
                c.receive()
    finally:
        srv.close()


def test_more_clients_than_allowed_are_told_busy(sockdir: Path) -> None:
    srv = serve(sockdir, FakeEngine())
    clients = [CtlClient(srv.path) for _ in range(MAX_CLIENTS)]
    try:
        for c in clients:  # each one registered (answered) before the next
            assert c.request({"cmd": "status"})["ok"]
        with CtlClient(srv.path) as extra:
            assert extra.receive()["error"] == f"busy: {MAX_CLIENTS} clients connected"
    finally:
        for c in clients:
            c.close()
        srv.close()


def test_the_socket_file_has_the_configured_mode_and_a_live_one_is_not_taken(sockdir: Path) -> None:
    path = sockdir / "s.sock"
    sock = bind_socket(path, 0o660, None)
    try:
        assert stat.S_IMODE(path.stat().st_mode) == 0o660
        with pytest.raises(SocketError, match="another process is serving it"):
            bind_socket(path, 0o660, None)
    finally:
        sock.close()
    again = bind_socket(path, 0o600, None)  # a stale socket (nobody listens): replaced
    again.close()
    with pytest.raises(SocketError, match="does not exist"):
        bind_socket(sockdir / "missing" / "s.sock", 0o660, None)
    with pytest.raises(SocketError, match="no such group"):
        bind_socket(sockdir / "g.sock", 0o660, "no-such-group-hydrod")
    plain = sockdir / "file"
    plain.write_text("x")
    with pytest.raises(SocketError, match="not a socket"):
        bind_socket(plain, 0o660, None)


def test_closing_removes_the_socket_and_ends_the_connections(sockdir: Path) -> None:
    srv = serve(sockdir, FakeEngine())
    c = CtlClient(srv.path)
    assert c.request({"cmd": "status"})["ok"]
    srv.close()
    assert not srv.path.exists()
    with pytest.raises(CtlError):
        c.request({"cmd": "status"})
    c.close()
    raw = socket.socket(socket.AF_UNIX)
    with pytest.raises(OSError):
        raw.connect(str(srv.path))
    raw.close()
