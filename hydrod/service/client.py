"""The client side of the operator socket (`hydrod ctl`, the tests, the benchmarks)."""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hydrod.service.config import DEFAULT_SOCKET

#: `hydrod ctl` finds the socket here unless --socket says otherwise.
SOCKET_ENV = "HYDROD_SOCKET"


class CtlError(RuntimeError):
    """The service cannot be reached, or answered something that is not the protocol."""


def default_socket() -> Path:
    return Path(os.environ.get(SOCKET_ENV) or DEFAULT_SOCKET)


class CtlClient:
    """One connection to `hydrod serve`; requests in turn, each answered by one line."""

    def __init__(self, path: str | Path, timeout_s: float = 10.0) -> None:
        self.path = Path(path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(str(self.path))
        except OSError as exc:
            self._sock.close()
            raise CtlError(
                f"cannot connect to {self.path}: {exc.strerror or exc} (is "
                "`hydrod serve` running? `--socket PATH` or $HYDROD_SOCKET "
                "name another socket)"
            ) from None
        self._buf = b""

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> CtlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send(self, request: dict[str, Any]) -> None:
        try:
            self._sock.sendall((json.dumps(request) + "\n").encode())
        except OSError as exc:
            raise CtlError(f"{self.path}: {exc.strerror or exc}") from None

    def receive(self) -> dict[str, Any]:
        while b"\n" not in self._buf:
            try:
                chunk = self._sock.recv(65536)
            except OSError as exc:
                raise CtlError(f"{self.path}: {exc.strerror or exc}") from None
            if not chunk:
                raise CtlError(f"{self.path}: the service closed the connection")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            answer = json.loads(line)
        except ValueError:
            raise CtlError(f"{self.path}: not a protocol answer: {line[:80]!r}") from None
        if not isinstance(answer, dict) or "ok" not in answer:
            raise CtlError(f"{self.path}: not a protocol answer: {line[:80]!r}")
        return answer

    def request(self, request: dict[str, Any]) -> dict[str, Any]:
        self.send(request)
        return self.receive()

    def stream(self, request: dict[str, Any]) -> Iterator[dict[str, Any]]:
        """`watch`: answers until the connection ends."""
        self.send(request)
        while True:
            yield self.receive()


def call(path: str | Path, request: dict[str, Any], timeout_s: float = 10.0) -> dict[str, Any]:
    """One request on a fresh connection (as `hydrod ctl` makes it)."""
    with CtlClient(path, timeout_s) as c:
        return c.request(request)
