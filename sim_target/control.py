"""The run-time control channel of the virtual board: a Unix datagram socket taking JSON.

Requests (one JSON object per datagram), each answered with one JSON object:

    {"fault": {"kind": "drop_replies", "count": 3}}   -> {"ok": true}
    {"status": true}                                  -> {"ok": true, "status": {...}}

A bad request is answered with {"ok": false, "error": "<field>: <reason>"}. Clients bind an
abstract-namespace address (Linux) so the server can answer without a file to clean up.

CLI:  python -m sim_target.control PATH fault KIND [key=value ...]
      python -m sim_target.control PATH fault '{"kind": "silence", "duration_ms": 500}'
      python -m sim_target.control PATH status
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

_MAX_DATAGRAM = 65536


class ControlError(RuntimeError):
    """The board refused a control request, or did not answer."""


class ControlServer:
    """The board's end: non-blocking, polled by the process's event loop."""

    def __init__(self, path: str) -> None:
        self.path = path
        p = Path(path)
        if p.exists() or p.is_symlink():
            if not p.is_socket():
                raise ControlError(f"control_socket={path!r}: exists and is not a socket")
            p.unlink()  # a stale socket from a killed run
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(path)
        self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno()

    def poll(self, handler: Callable[[dict[str, Any]], dict[str, Any]]) -> int:
        """Serve every waiting request with `handler`; returns how many were served."""
        served = 0
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except BlockingIOError:
                return served
            served += 1
            try:
                request = json.loads(data)
                if not isinstance(request, dict):
                    raise ValueError("request must be a JSON object")
                reply = handler(request)
            except (ValueError, TypeError) as exc:
                reply = {"ok": False, "error": str(exc)}
            if addr:
                # The client may have gone away; the request was applied anyway.
                with contextlib.suppress(OSError):
                    self._sock.sendto(json.dumps(reply).encode(), addr)

    def close(self) -> None:
        self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)


def request(path: str | Path, payload: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
    """Send one request and wait for the answer; ControlError if refused or unanswered."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(f"\0sim_target-control-{os.getpid()}-{id(sock)}-{os.urandom(4).hex()}")
        sock.settimeout(timeout_s)
        try:
            sock.sendto(json.dumps(payload).encode(), str(path))
            data = sock.recv(_MAX_DATAGRAM)
        except TimeoutError:
            raise ControlError(
                f"no answer from the board's control socket {path} within {timeout_s:g} s"
            ) from None
        except OSError as exc:
            raise ControlError(f"control socket {path}: {exc.strerror or exc}") from None
    finally:
        sock.close()
    reply = json.loads(data)
    if not isinstance(reply, dict) or not reply.get("ok"):
        err = reply.get("error") if isinstance(reply, dict) else reply
        raise ControlError(f"the board refused {payload!r}: {err}")
    return reply


def send_fault(path: str | Path, fault: dict[str, Any], timeout_s: float = 2.0) -> None:
    """Inject `fault` (a sim_target.faults spec as a mapping, e.g. {"kind": "board_reset"})."""
    request(path, {"fault": fault}, timeout_s)


def query_status(path: str | Path, timeout_s: float = 2.0) -> dict[str, Any]:
    """The board's state, fault and counters (see sim_target.process)."""
    status = request(path, {"status": True}, timeout_s)["status"]
    assert isinstance(status, dict)
    return status


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m sim_target.control", description="Drive a running virtual board."
    )
    parser.add_argument("path", help="the board's control_socket path")
    sub = parser.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fault", help="inject a fault")
    f.add_argument("kind", help="fault kind (e.g. drop_replies) or a JSON object")
    f.add_argument("params", nargs="*", help="key=value (values parsed as JSON if they can be)")
    sub.add_parser("status", help="print the board's status as JSON")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "status":
            print(json.dumps(query_status(args.path), indent=2))
            return 0
        if args.kind.lstrip().startswith("{"):
            spec = json.loads(args.kind)
        else:
            spec = {"kind": args.kind}
            for item in args.params:
                key, sep, value = item.partition("=")
                if not sep:
                    parser.error(f"parameter {item!r}: expected key=value")
                spec[key] = _parse_value(value)
        send_fault(args.path, spec)
    except (ControlError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
