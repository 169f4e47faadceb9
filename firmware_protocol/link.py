"""A message-level link to the peer, the same for both ends (canopen-style mirror).

A Link with role="host" sends host messages and decodes board messages (hydrod's driver); with
role="board" it is the mirror (sim_target's virtual board). Bad frames from the peer are
counted and skipped, never raised; transport failures raise LinkError.

Like python-can's `BusABC.recv`, `Link.recv` is a template: the deadline loop is written once
here, and a transport only provides `_recv_internal` (wait at most so long, return the first
message completed, or None).
"""

from __future__ import annotations

import io
import os
import select
import time
from abc import ABC, abstractmethod
from collections import Counter, deque
from types import TracebackType
from typing import Final, Literal, Protocol

import can

from .can_codec import CanDecoder, encode_can
from .errors import DatagramError, DecodeError, EncodeError, LinkError, ProtocolError
from .messages import BOARD_MESSAGES, HOST_MESSAGES, Message
from .serial_codec import MAX_KEPT_ERRORS, StreamDecoder, encode_serial

Role = Literal["host", "board"]
_TRANSPORT_ERRORS: Final = (can.CanError, OSError)
#: One os.read takes everything already waiting (a SAMPLE frame is 21 bytes).
_READ_CHUNK: Final = 4096


class Link(ABC):
    """One end of the board link: send this end's messages, receive the peer's."""

    role: Role

    def __init__(self, role: Role) -> None:
        if role not in ("host", "board"):
            raise ValueError(f"role={role!r}: must be 'host' or 'board'")
        self.role = role
        self.peer: Role = "board" if role == "host" else "host"
        self._sendable: tuple[type, ...] = HOST_MESSAGES if role == "host" else BOARD_MESSAGES
        #: Bad frames from the peer since the link was opened (the kept ones: take_errors()).
        self.error_count = 0
        #: the same, by kind (the exception's class name: CrcError, FramingError, DecodeError,
        #: SequenceError, DatagramError, ...), for a caller that warns per kind
        self.error_counts: Counter[str] = Counter()
        self._errors: deque[ProtocolError] = deque(maxlen=MAX_KEPT_ERRORS)
        self._closed = False

    def send(self, msg: Message) -> None:
        """Send `msg`. EncodeError: bad field or a peer's message; LinkError: transport failed."""
        if type(msg) not in self._sendable:
            raise EncodeError(
                f"{type(msg).__name__} is not a {self.role} message: this {self.role} end "
                f"can only send {', '.join(t.__name__ for t in self._sendable)}"
            )
        if self._closed:
            raise LinkError(f"{type(self).__name__} is closed: cannot send {type(msg).__name__}")
        self._send(msg)

    @abstractmethod
    def _send(self, msg: Message) -> None:
        """Encode and transmit an already direction-checked message."""

    def recv(self, timeout_s: float | None) -> Message | None:
        """The next message from the peer; None once `timeout_s` has passed (None: wait forever).

        With `timeout_s` 0 (or a deadline already past) the transport is still polled once.
        """
        self._check_open()
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._recv_internal(wait)
            if msg is not None:
                return msg
            # wait == 0 means the deadline had passed before this (non-blocking) poll.
            if wait == 0.0 or (deadline is not None and time.monotonic() >= deadline):
                return None

    @abstractmethod
    def _recv_internal(self, timeout_s: float | None) -> Message | None:
        """Wait at most `timeout_s` (None: forever) for the transport; the first peer message
        that what arrived completes, or None (nothing arrived, or nothing complete yet).
        Transport failures raise LinkError; bad frames are `_record`ed."""

    def take_overheard(self) -> list[Message | DecodeError]:
        """Frames of this end's own direction sent by another node since the last call (only a
        monitoring CanLink hears any: see CanLink), decoded or, if malformed, the error."""
        return []

    def pending(self) -> bool:
        """Whether received data is waiting to be read (False when the transport cannot tell).

        `recv(0)` returns None for a frame that completes no peer message (a bad, overheard,
        filtered or own frame) even when more are queued behind it: a caller that must read
        everything already received loops while this is True."""
        return False

    @abstractmethod
    def close(self) -> None:
        """Release the transport; idempotent."""

    def take_errors(self) -> list[ProtocolError]:
        """Decode errors seen since the last call (the newest MAX_KEPT_ERRORS)."""
        errors = list(self._errors)
        self._errors.clear()
        return errors

    def _record(self, error: ProtocolError) -> None:
        self.error_count += 1
        self.error_counts[type(error).__name__] += 1
        self._errors.append(error)

    def _check_open(self) -> None:
        if self._closed:
            raise LinkError(f"{type(self).__name__} is closed")

    def __enter__(self) -> Link:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class CanLink(Link):
    """A Link over a python-can bus. The caller creates the bus; close() shuts it down.

    Pass `link.can_filters()` as the bus's filters to keep other nodes' traffic out of the
    process; the link ignores it anyway. With `monitor=True` the link also decodes the frames
    of its own direction for its node that other nodes send (a second host commanding the same
    board): `take_overheard()`. Frames the interface echoes back (python-can `is_rx` False)
    are this end's own and never overheard. On a `GroupBoundBus` (udp_multicast) the bus's
    dropped datagrams are counted among the link's errors as DatagramError.
    """

    def __init__(self, bus: can.BusABC, node_id: int, role: Role, monitor: bool = False) -> None:
        super().__init__(role)
        self._decoder = CanDecoder(node_id, accept=self.peer)
        self._monitor = CanDecoder(node_id, accept=self.role) if monitor else None
        self._overheard: deque[Message | DecodeError] = deque(maxlen=MAX_KEPT_ERRORS)
        self.node_id = node_id
        self._bus = bus
        self._fd: int | None = None  # the bus's descriptor for pending() (-1: none)
        if hasattr(bus, "on_bad_datagram"):
            bus.on_bad_datagram = self._bad_datagram

    def _bad_datagram(self, text: str) -> None:
        self._record(DatagramError(text))

    def can_filters(self) -> list[dict[str, int | bool]]:
        filters = self._decoder.can_filters()
        if self._monitor is not None:
            filters += self._monitor.can_filters()
        return filters

    def _send(self, msg: Message) -> None:
        frames = encode_can(msg, self.node_id)
        try:
            for frame in frames:
                self._bus.send(frame)
        except _TRANSPORT_ERRORS as exc:
            raise LinkError(f"CAN send of {type(msg).__name__} failed: {exc}") from exc

    def _recv_internal(self, timeout_s: float | None) -> Message | None:
        try:
            frame = self._bus.recv(timeout_s)
        except _TRANSPORT_ERRORS as exc:
            raise LinkError(f"CAN receive failed: {exc}") from exc
        if frame is None:
            return None
        try:
            msg = self._decoder.feed(frame)
        except DecodeError as exc:
            self._record(exc)
            return None
        if msg is None and self._monitor is not None and frame.is_rx:
            try:
                heard = self._monitor.feed(frame)
            except DecodeError as exc:
                self._record(exc)
                self._overheard.append(exc)
            else:
                if heard is not None:
                    self._overheard.append(heard)
        return msg

    def take_overheard(self) -> list[Message | DecodeError]:
        out = list(self._overheard)
        self._overheard.clear()
        return out

    def pending(self) -> bool:
        if self._fd is None:
            try:
                self._fd = int(self._bus.fileno())
            except (NotImplementedError, *_TRANSPORT_ERRORS):
                self._fd = -1  # this interface has no descriptor: it cannot tell
        if self._fd < 0:
            return False
        try:
            ready, _, _ = select.select([self._fd], [], [], 0)
        except (OSError, ValueError):  # closed under us: the next recv reports it
            return False
        return bool(ready)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._bus.shutdown()


class SerialPort(Protocol):
    """What SerialLink needs of a pyserial-like port.

    A port that also has ``fileno()`` (pyserial's POSIX ``Serial``, hydrod's pty port) is read
    and written on that descriptor directly; others go through ``read``/``write``.
    """

    timeout: float | None

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def close(self) -> None: ...


class SerialLink(Link):
    """A Link over a pyserial-like byte port (serial.Serial, serial_for_url, a pty)."""

    def __init__(self, port: SerialPort, role: Role) -> None:
        super().__init__(role)
        self._port = port
        self._decoder = StreamDecoder(accept=self.peer)
        self._ready: deque[Message] = deque()
        self._seen_errors = 0
        self._use_fd = True  # until the port turns out to have no fileno()

    def _send(self, msg: Message) -> None:
        frame = encode_serial(msg)
        try:
            fd = self._fileno()
            if fd is None:
                self._port.write(frame)
                return
            # One write(2): pyserial's write adds a select() per call and the loop's hot path
            # is cold on a shared machine, where every extra syscall costs tens of µs.
            try:
                n = os.write(fd, frame)
            except BlockingIOError:  # a non-blocking fd with a full buffer (pyserial's)
                n = 0
            if n < len(frame):
                self._port.write(frame[n:])  # the port's own (waiting) write for the rest
        except _TRANSPORT_ERRORS as exc:
            raise LinkError(f"serial send of {type(msg).__name__} failed: {exc}") from exc

    def _fileno(self) -> int | None:
        """The port's descriptor, or None for a port without one (then read()/write())."""
        if not self._use_fd:
            return None
        fileno = getattr(self._port, "fileno", None)
        if fileno is None:
            self._use_fd = False
            return None
        try:
            fd = fileno()
        except io.UnsupportedOperation:  # e.g. pyserial's loop:// (before other OSErrors)
            self._use_fd = False
            return None
        # Asked every call (a dict lookup): a port closed under the link raises here
        # (pyserial: PortNotOpenError) instead of reading a descriptor number reused elsewhere.
        return int(fd)

    def _read_fd(self, fd: int, wait_s: float | None) -> bytes:
        # select() (µs timeout, unlike poll's ms) and one read of all that is waiting.
        ready, _, _ = select.select([fd], [], [], wait_s)
        if not ready:
            return b""
        try:
            data = os.read(fd, _READ_CHUNK)
        except BlockingIOError:  # a spurious wake-up on a non-blocking fd
            return b""
        if not data:
            raise OSError("the port reports data but reads none (device disconnected?)")
        return data

    def _read(self, wait_s: float | None) -> bytes:
        try:
            fd = self._fileno()
            if fd is not None:
                return self._read_fd(fd, wait_s)
            # pyserial's read(n) waits for all n bytes, so block for one byte only and then
            # take whatever else is already waiting.
            self._port.timeout = wait_s
            first = self._port.read(1)
            if not first:
                return b""
            waiting = int(getattr(self._port, "in_waiting", 0))
            return first + self._port.read(waiting) if waiting > 0 else first
        except _TRANSPORT_ERRORS as exc:
            raise LinkError(f"serial receive failed: {exc}") from exc

    def _recv_internal(self, timeout_s: float | None) -> Message | None:
        if self._ready:
            return self._ready.popleft()
        data = self._read(timeout_s)
        if data:
            self._ready.extend(self._decoder.feed(data))
            self._collect_errors()
            if self._ready:
                return self._ready.popleft()
        return None

    def pending(self) -> bool:
        if self._ready:
            return True
        try:
            fd = self._fileno()
            if fd is not None:
                ready, _, _ = select.select([fd], [], [], 0)
                return bool(ready)
            return int(getattr(self._port, "in_waiting", 0)) > 0
        except (*_TRANSPORT_ERRORS, ValueError):  # the next recv reports a dead port
            return False

    def _collect_errors(self) -> None:
        new = self._decoder.error_count - self._seen_errors
        if new:
            self._seen_errors = self._decoder.error_count
            kept = self._decoder.take_errors()
            self.error_count += new
            self.error_counts.update(type(e).__name__ for e in kept)
            if new > len(kept):  # more than the decoder kept: their kind is unknown
                self.error_counts["DecodeError"] += new - len(kept)
            self._errors.extend(kept)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._port.close()
