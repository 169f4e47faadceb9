"""The board on a serial port (pyserial), and a pyserial-like port over a pty master fd.

The port is opened exclusively (pyserial's flock), so a second hydrod on the same port is
refused at once with a message saying so, before it can send anything.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import struct
import termios
from typing import Protocol

import serial

from firmware_protocol.link import Link, SerialLink
from hydrod.drivers.base import SIM_HINT, BoardDriver, LinkLostError


class SerialPortSettings(Protocol):
    """What SerialDriver reads of its config (hydrod.config.SerialLinkConfig has all of it)."""

    @property
    def port(self) -> str: ...
    @property
    def baudrate(self) -> int: ...
    @property
    def handshake_timeout_s(self) -> float: ...


def cannot_open_text(port: str, baudrate: int, exc: BaseException) -> str:
    """Why a serial port did not open and what to check (missing, busy, no permission)."""
    head = f"cannot open serial port {port} @ {baudrate} ({exc})"
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code in (errno.EAGAIN, errno.EBUSY) or "exclusively lock" in text:
        return (
            f"{head}. The port is busy: another program has it open (a second hydrod, a "
            f"terminal program, ModemManager). Check with: fuser -v {port}. {SIM_HINT}"
        )
    if code == errno.ENOENT or "No such file" in text:
        return (
            f"{head}. The port does not exist: is the USB-serial adapter plugged in, and is "
            f"`link.port` its name? List the ports with: python -m serial.tools.list_ports -v "
            f"(stable names: ls -l /dev/serial/by-id/). {SIM_HINT}"
        )
    if code == errno.EACCES or "ermission denied" in text:
        return (
            f"{head}. Permission denied: add the user to the port's group (usually dialout: "
            f"sudo usermod -aG dialout $USER, then log in again). Check with: ls -l {port}."
        )
    return f"{head}. Check `link.port` and `link.baudrate` against the board. {SIM_HINT}"


class SerialDriver(BoardDriver):
    kind = "serial"

    def __init__(self, cfg: SerialPortSettings) -> None:
        super().__init__(cfg.handshake_timeout_s)
        self.cfg = cfg

    def describe(self) -> str:
        return f"serial {self.cfg.port} @ {self.cfg.baudrate}"

    def no_answer_hint(self) -> str:
        return (
            f"is the board powered and connected to {self.cfg.port}, at {self.cfg.baudrate} "
            "baud (`link.baudrate`), with TX and RX not swapped?"
        )

    def _open_link(self) -> Link:
        try:
            port = serial.Serial(self.cfg.port, self.cfg.baudrate, timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkLostError(cannot_open_text(self.cfg.port, self.cfg.baudrate, exc)) from exc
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

    def no_answer_hint(self) -> str:
        return "the virtual board on the other end of the pty did not answer (see its log)"

    def _open_link(self) -> Link:
        if self._master_fd < 0:
            raise LinkLostError("the pty was closed")
        # Reconnecting reuses the fd: a dup, so that closing one link keeps the pty.
        try:
            fd = os.dup(self._master_fd)
        except OSError as exc:
            raise LinkLostError(f"pty unusable: {exc}") from exc
        return SerialLink(FdPort(fd), role="host")

    def close_pty(self) -> None:
        self.close()
        if self._master_fd >= 0:
            os.close(self._master_fd)
            self._master_fd = -1
