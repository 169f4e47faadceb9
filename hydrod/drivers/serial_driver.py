"""The board on a serial port (pyserial), and a pyserial-like port over a pty master fd."""

from __future__ import annotations

import fcntl
import os
import select
import struct
import termios

import serial

from firmware_protocol.link import Link, SerialLink
from hydrod.config import SerialLinkConfig
from hydrod.drivers.base import BoardDriver, LinkLostError


class SerialDriver(BoardDriver):
    kind = "serial"

    def __init__(self, cfg: SerialLinkConfig) -> None:
        super().__init__(cfg.handshake_timeout_s)
        self.cfg = cfg

    def describe(self) -> str:
        return f"serial {self.cfg.port} @ {self.cfg.baudrate}"

    def _open_link(self) -> Link:
        try:
            port = serial.Serial(self.cfg.port, self.cfg.baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkLostError(f"cannot open {self.describe()}: {exc}") from exc
        return SerialLink(port, role="host")


class FdPort:
    """The byte-port subset SerialLink needs, over a file descriptor (a pty master).

    pyserial opens device paths only; the master side of a pty pair `hydrod run` creates for
    the virtual board has no path, so it is read with select() like pyserial does.
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.timeout: float | None = None

    def fileno(self) -> int:
        """The descriptor (SerialLink reads and writes it directly: fewer syscalls)."""
        if self.fd < 0:
            raise OSError("pty port is closed")
        return self.fd

    @property
    def in_waiting(self) -> int:
        buf = fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0")
        return int(struct.unpack("i", buf)[0])

    def read(self, size: int = 1) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        if not ready:
            return b""
        data = os.read(self.fd, size)  # EIO once the other end is closed: link lost
        if not data:
            raise OSError("pty closed by the board process")
        return data

    def write(self, data: bytes, /) -> int | None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        return len(data)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class PtyDriver(BoardDriver):
    """A SerialLink over a pty master fd (the board process holds the slave)."""

    kind = "pty"

    def __init__(self, master_fd: int, handshake_timeout_s: float) -> None:
        super().__init__(handshake_timeout_s)
        self._master_fd = master_fd

    def describe(self) -> str:
        return f"pty master fd {self._master_fd}"

    def _open_link(self) -> Link:
        if self._master_fd < 0:
            raise LinkLostError("the pty was closed")
        # Reconnecting reuses the fd: a dup, so that closing one link keeps the pty.
        try:
            fd = os.dup(self._master_fd)
        except OSError as exc:
            raise LinkLostError(f"pty unusable: {exc}") from exc
        return SerialLink(FdPort(fd), role="host")

    def release(self) -> None:
        self.close()
        if self._master_fd >= 0:
            os.close(self._master_fd)
            self._master_fd = -1
