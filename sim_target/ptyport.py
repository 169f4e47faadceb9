"""The master end of a pty as the pyserial-like port `SerialLink` needs.

For tests and benches that make a pty pair with os.openpty(): the board (or hydrod) opens the
slave by its path like any serial device, and this process talks on the master fd.
"""

from __future__ import annotations

import fcntl
import os
import select
import sys
import termios


class PtyMasterPort:
    """read / write / in_waiting / timeout / close on a pty master file descriptor."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.timeout: float | None = None
        self._closed = False

    def fileno(self) -> int:
        """The descriptor (SerialLink reads and writes it directly)."""
        if self._closed:
            raise OSError("pty master port is closed")
        return self.fd

    def read(self, size: int = 1) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        return os.read(self.fd, size) if ready else b""

    @property
    def in_waiting(self) -> int:
        buf = fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0")
        return int.from_bytes(buf, sys.byteorder)

    def write(self, data: bytes, /) -> int:
        return os.write(self.fd, data)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            os.close(self.fd)
