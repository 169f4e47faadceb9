"""The board driver interface: one lifecycle for every transport.

connect -> handshake -> arm -> (sync, read, command)* -> disarm -> close. Transport and decode
problems never escape as python-can or pyserial exceptions: a dead transport is `LinkLostError`
(the loop goes to the safe state and may reconnect), a refused handshake is `HandshakeError`
or firmware_protocol's VersionMismatchError. Bad frames are counted, not raised.
"""

from __future__ import annotations

import contextlib
import os
import time
from abc import ABC, abstractmethod
from collections import deque
from typing import ClassVar

from firmware_protocol.errors import EncodeError, LinkError, ProtocolError
from firmware_protocol.link import Link
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    SEQ_MODULO,
    BoardHeartbeat,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    Hello,
    HostHeartbeat,
    HostState,
    Identify,
    Message,
    Sample,
    Sync,
    ValveCmd,
)
from firmware_protocol.version import check_version


class DriverError(Exception):
    """Base of the driver's errors."""


class LinkLostError(DriverError):
    """The transport failed or could not be opened; the valve state is unknown: go safe."""


class HandshakeError(DriverError):
    """The board did not identify, or refused a command (the message says which and why)."""


class BoardDriver(ABC):
    """A board behind a firmware_protocol Link; subclasses only know how to open the Link."""

    #: the `link.kind` this driver serves (registry key)
    kind: ClassVar[str]

    def __init__(self, handshake_timeout_s: float = 2.0) -> None:
        self.handshake_timeout_s = handshake_timeout_s
        self._link: Link | None = None
        self.identify: Identify | None = None
        #: FAULT frames (with a code other than NONE) received since the last take_faults()
        self._faults: deque[Fault] = deque(maxlen=64)
        self.last_heartbeat: BoardHeartbeat | None = None
        self.late_samples = 0  # SAMPLEs for an earlier SYNC that arrived after their cycle
        self._hb_counter = 0
        self.sent_commands: deque[ValveCmd] = deque(maxlen=4)

    # ---- what a transport provides -----------------------------------------------

    @abstractmethod
    def _open_link(self) -> Link:
        """Open the transport and return a host-role Link; raise LinkLostError if it cannot."""

    def describe(self) -> str:
        return self.kind

    def start(self) -> None:  # noqa: B027 - optional hook, most transports need nothing
        """Bring up whatever is behind the link (the virtual board process for `sim`)."""

    def shutdown(self) -> None:
        """Close the link and stop what `start` started."""
        self.close()

    # ---- lifecycle ----------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._link is not None

    @property
    def link(self) -> Link:
        if self._link is None:
            raise LinkLostError("not connected")
        return self._link

    @property
    def error_count(self) -> int:
        return self._link.error_count if self._link is not None else 0

    def connect(self) -> None:
        self.close()
        self._link = self._open_link()

    def close(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            # Closing a dead link may fail in transport-specific ways; it is closed either way.
            with contextlib.suppress(ProtocolError, OSError, Exception):
                link.close()

    def _send(self, msg: Message) -> None:
        try:
            self.link.send(msg)
        except LinkError as exc:
            raise LinkLostError(str(exc)) from exc

    def _recv(self, timeout_s: float) -> Message | None:
        try:
            msg = self.link.recv(timeout_s)
        except LinkError as exc:
            raise LinkLostError(str(exc)) from exc
        if isinstance(msg, Fault):
            if msg.code != 0:
                self._faults.append(msg)
            return None
        if isinstance(msg, BoardHeartbeat):
            self.last_heartbeat = msg
            return None
        return msg

    def _await(self, kind: type, timeout_s: float, what: str) -> Message:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self._recv(left)
            if msg is not None and isinstance(msg, kind):
                return msg
        raise HandshakeError(f"no {kind.__name__} from the board within {timeout_s:g} s ({what})")

    def handshake(self) -> Identify:
        """HELLO -> IDENTIFY; refuses another protocol version (VersionMismatchError)."""
        self._send(Hello(protocol_version=PROTOCOL_VERSION, host_id=os.getpid() & 0xFFFF))
        ident = self._await(Identify, self.handshake_timeout_s, "answer to HELLO")
        assert isinstance(ident, Identify)
        check_version(ident.protocol_version)
        self.identify = ident
        return ident

    def _command(self, command: Command, timeout_s: float | None = None) -> CommandAck:
        self._send(CommandMsg(command=command))
        wait_s = self.handshake_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + wait_s
        while True:
            ack = self._await(CommandAck, max(deadline - time.monotonic(), 1e-3),
                              f"ack of {command.name}")
            assert isinstance(ack, CommandAck)
            if ack.command == command:
                return ack

    def arm(self) -> None:
        ack = self._command(Command.ARM)
        if ack.result != CommandResult.OK or ack.state != BoardState.ARMED:
            raise HandshakeError(
                f"board refused ARM: {ack.result.name} (board state {ack.state.name})"
            )

    def reset_fault(self) -> CommandAck:
        return self._command(Command.RESET_FAULT)

    def disarm(self, ack_timeout_s: float | None = None) -> bool:
        """Best effort (the loop calls it on every way out); True when the board acknowledged
        within `ack_timeout_s` (default: handshake_timeout_s)."""
        try:
            ack = self._command(Command.DISARM, ack_timeout_s)
        except (DriverError, EncodeError):
            return False
        return ack.result == CommandResult.OK

    # ---- the cycle ------------------------------------------------------------------

    def sync(self, seq: int) -> None:
        self._send(Sync(seq=seq))

    def read(self, seq: int, timeout_s: float) -> Sample | None:
        """The SAMPLE answering SYNC `seq`, or None after `timeout_s`.

        A late SAMPLE of an earlier SYNC (up to half the 8-bit sequence space behind) is counted
        and dropped, its cycle was already counted as missed; a SAMPLE ahead of `seq` is
        returned, so the caller sees the sequence error.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            msg = self._recv(max(left, 0.0))
            if isinstance(msg, Sample):
                if msg.seq == seq:
                    return msg
                if 0 < (seq - msg.seq) % SEQ_MODULO < SEQ_MODULO // 2:
                    # Behind the current SYNC: a late reply whose cycle was already counted
                    # as missed. Ahead of it (never sent) is returned: a sequence error.
                    self.late_samples += 1
                    continue
                return msg
            if msg is None and left <= 0:
                return None

    def command(self, seq: int, dac_counts: int) -> None:
        cmd = ValveCmd(seq=seq, dac_counts=dac_counts)
        self._send(cmd)
        self.sent_commands.append(cmd)

    def heartbeat(self, state: HostState) -> None:
        self._hb_counter = (self._hb_counter + 1) & 0xFF
        self._send(HostHeartbeat(state=state, counter=self._hb_counter))

    def take_faults(self) -> list[Fault]:
        out = list(self._faults)
        self._faults.clear()
        return out
