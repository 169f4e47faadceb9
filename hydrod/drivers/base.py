"""The board driver interface: one lifecycle for every transport.

    connect -> handshake -> arm -> (sync, read, command)* -> disarm -> release/shutdown

Transport and decode problems never escape as python-can or pyserial exceptions: a dead
transport is `LinkLostError` (the loop goes to the safe state and may reconnect), a refused
handshake is `HandshakeError` (`SessionRefusedError` when another host owns the board) or
firmware_protocol's VersionMismatchError. Bad frames are counted (`error_count`,
`error_counts`, `take_errors()`), not raised. Every error message says what to check next.

Session (PROTOCOL.md §9.1). Each driver has its own random 15-bit `session` id, sent in every
frame. `handshake()` repeats HELLO every HELLO_RETRY_MS until IDENTIFY and SESSION arrive (or
`handshake_timeout_s`): a board owned by another live host refuses it (SessionRefusedError,
naming the owner's session and the board's state; the board is not disarmed);
`handshake(force=True)` takes the board over (the owner's board is disarmed under it;
`session_answer.result` then says TAKEN_OVER_FORCED, for the daemon to log). `shutdown()`
sends RELEASE, so the next host need not wait for this session to time out.

Detection (the daemon's cycle core decides what each report means; the driver only reports).
While the driver receives (in `sync`, which first reads everything already received, in `read`,
and in every other wait for the board), it classifies what it hears and queues `BusEvent`s;
`take_bus_events()` returns them oldest first:

* `ForeignCommand(message, detail, kind, count)`: a host frame for this board that this
  driver did not send (CAN only: a CanLink in monitor mode hears the host-direction
  identifiers of its node; the transport never delivers this driver's own frames, see
  firmware_protocol.udp_multicast): another session's VALVE_CMD / SYNC / COMMAND / HELLO /
  HOST_HEARTBEAT, or one with this driver's session that it did not send (the detail says
  whether it differs from what was sent for that seq, or is an exact copy: a replay). `kind`
  says what the board does with it (PROTOCOL.md §9, §9.1), for the daemon's policy:
  "malformed" (`message` None, e.g. a protocol version 1 host: the board drops it; `count`
  consecutive ones are one report, the link counts each among its DecodeErrors), "hello" (a
  HELLO of another session without the force flag, which the board refuses while this
  session lives, or with session 0, a version query: neither changes anything on the board),
  "displaced" (a frame of the session this driver's take-over displaced,
  `session_answer.previous`: the board refuses it, not the owner's; also those heard during
  the handshake, before the board's answer named that session), else "command".
* `ForeignReply(message, detail)`: a COMMAND_ACK or SESSION answering another session (its
  COMMAND or HELLO); on a serial line it is the only trace of a second host.
* `DuplicateSample(seq, detail)`: a second SAMPLE for a SYNC whose SAMPLE was already
  returned by `read` (a second responder: another board with this node id, or a replay), or a
  SAMPLE for SYNC `seq` that was already waiting when that SYNC was about to be sent (`sync`
  reads everything received before it sends: the board answers only a SYNC it received, so
  that one is another node's). It is not counted as late. A second SAMPLE is seen while
  waiting for a later frame, at the latest in the next cycle's `sync`.
* `BoardHeartbeatSeen(state, status, counter, owner_session)`: every BOARD_HEARTBEAT
  (`last_heartbeat` keeps the latest).
* `BoardRebooted(reason, detail)`: once per loss of the board's state while the session was
  established: reason "boot" (a heartbeat in BOOT), "counter" (a heartbeat counter that is
  not the previous + 1: the board restarted, or heartbeats were lost) or "session" (a
  handshake found that the board no longer knew this session: it restarted while the link
  was down). The session counts as not established until the next handshake.
* `SessionLost(owner_session, detail)`: the board is owned by another session now (a heartbeat
  names another owner, or another host's SESSION shows it took this one over), or by none.
  The session counts as not established until the next handshake.
"""

from __future__ import annotations

import contextlib
import secrets
import time
from abc import ABC, abstractmethod
from collections import Counter, deque
from dataclasses import dataclass
from typing import ClassVar, Final, Literal

from firmware_protocol.errors import DecodeError, EncodeError, LinkError, ProtocolError
from firmware_protocol.link import Link
from firmware_protocol.messages import (
    HELLO_RETRY_MS,
    PROTOCOL_VERSION,
    SEQ_MODULO,
    SESSION_MAX,
    SESSION_MIN,
    SESSION_TIMEOUT_MS,
    BoardHeartbeat,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    Hello,
    HostHeartbeat,
    HostMessage,
    HostState,
    Identify,
    Message,
    Sample,
    Session,
    SessionResult,
    Status,
    Sync,
    ValveCmd,
)
from firmware_protocol.version import check_version

#: How long shutdown() waits for the ack of RELEASE (the board may already be gone).
RELEASE_ACK_TIMEOUT_S: Final = 0.2
#: Bus events kept between two take_bus_events() calls (older ones are dropped and counted).
MAX_BUS_EVENTS: Final = 256
#: How many recent VALVE_CMDs / SYNCs / returned SAMPLE seqs the detection remembers.
_RECENT: Final = 8
#: At most this many frames are read before a SYNC (a flood must not hold the cycle back; what
#: is left is read by `read`, as before).
DRAIN_MAX_FRAMES: Final = 512
#: What to try without a board (README's quickstart config).
SIM_HINT: Final = (
    "To try hydrod without hardware, run it against the virtual board: "
    "hydrod run --config configs/sim-15kg.yaml"
)


class DriverError(Exception):
    """Base of the driver's errors."""


class LinkLostError(DriverError):
    """The transport failed or could not be opened; the valve state is unknown: go safe."""


class HandshakeError(DriverError):
    """The board did not identify, or refused a command (the message says which and why)."""


class SessionRefusedError(HandshakeError):
    """Another host's live session owns the board: HELLO was refused, the board untouched."""

    def __init__(self, message: str, owner_session: int, state: BoardState) -> None:
        super().__init__(message)
        self.owner_session = owner_session
        self.state = state


# ---- what the driver reports (take_bus_events) -------------------------------------------


#: What the board does with a foreign host frame (see the module docstring).
ForeignKind = Literal["command", "malformed", "hello", "displaced"]


@dataclass(frozen=True, slots=True)
class ForeignCommand:
    """A host frame for this board that this driver did not send (None: a malformed one)."""

    message: HostMessage | None
    detail: str
    kind: ForeignKind = "command"
    count: int = 1  # consecutive malformed frames reported as one


@dataclass(frozen=True, slots=True)
class ForeignReply:
    """A COMMAND_ACK or SESSION the board sent in answer to another session."""

    message: CommandAck | Session
    detail: str


@dataclass(frozen=True, slots=True)
class DuplicateSample:
    """A second SAMPLE for SYNC `seq`, after its first was returned."""

    seq: int
    detail: str


@dataclass(frozen=True, slots=True)
class BoardHeartbeatSeen:
    """A BOARD_HEARTBEAT as received."""

    state: BoardState
    status: Status
    counter: int
    owner_session: int


@dataclass(frozen=True, slots=True)
class BoardRebooted:
    """The board lost its state under the session (see the module docstring for `reason`)."""

    reason: Literal["boot", "counter", "session"]
    detail: str


@dataclass(frozen=True, slots=True)
class SessionLost:
    """The board is owned by `owner_session` (0: none), not by this driver's session."""

    owner_session: int
    detail: str


BusEvent = (
    ForeignCommand
    | ForeignReply
    | DuplicateSample
    | BoardHeartbeatSeen
    | BoardRebooted
    | SessionLost
)


def new_session_id() -> int:
    """A random session id, 1..SESSION_MAX (two hosts practically never draw the same)."""
    return SESSION_MIN + secrets.randbelow(SESSION_MAX - SESSION_MIN + 1)


def session_text(session: int) -> str:
    return f"session {session:#06x}" if session else "no session"


class BoardDriver(ABC):
    """A board behind a firmware_protocol Link; subclasses only know how to open the Link."""

    #: the `link.kind` this driver serves (registry key)
    kind: ClassVar[str]

    def __init__(self, handshake_timeout_s: float = 2.0) -> None:
        self.handshake_timeout_s = handshake_timeout_s
        self._link: Link | None = None
        self.identify: Identify | None = None
        #: this host's session id (random per driver; set it before handshake() to choose)
        self.session = new_session_id()
        #: the board's SESSION answer to the last successful handshake
        self.session_answer: Session | None = None
        #: FAULT frames (with a code other than NONE) received since the last take_faults()
        self._faults: deque[Fault] = deque(maxlen=64)
        #: the latest BOARD_HEARTBEAT (state, status, counter, owner)
        self.last_heartbeat: BoardHeartbeat | None = None
        self.late_samples = 0  # SAMPLEs for an earlier SYNC that arrived after their cycle
        self._hb_counter = 0
        self.sent_commands: deque[ValveCmd] = deque(maxlen=4)
        self._events: deque[BusEvent] = deque(maxlen=MAX_BUS_EVENTS)
        #: bus events dropped because take_bus_events() was not called often enough
        self.bus_events_dropped = 0
        self._established = False  # the board accepted this session and has not lost it
        self._was_established = False  # ... at some time: a later ACCEPTED means it forgot us
        self._prev_hb_counter: int | None = None  # within the current link
        # seqs whose SAMPLE was received: returned by read(), or counted late (a cycle that went
        # without it); a second SAMPLE for one of them is a second responder either way
        self._returned: deque[int] = deque(maxlen=_RECENT)
        self._sent_syncs: deque[int] = deque(maxlen=_RECENT)
        self._sent_dac: dict[int, int] = {}  # seq -> the last dac_counts sent for it
        #: the session this driver's take-over displaced (0: none): its frames are refused
        self._displaced = 0
        #: the first SAMPLE for the coming SYNC that was waiting before it was sent (foreign)
        self._early: Sample | None = None
        self._error_counts_closed: Counter[str] = Counter()  # of links closed before

    # ---- what a transport provides -----------------------------------------------

    @abstractmethod
    def _open_link(self) -> Link:
        """Open the transport and return a host-role Link; raise LinkLostError (its message
        naming the likely causes and the command that checks) if it cannot."""

    def describe(self) -> str:
        return self.kind

    def no_answer_hint(self) -> str:
        """What to check when the board does not answer HELLO on this transport."""
        return (
            "check that the board is powered and running its firmware, on this link, and "
            "that no other program holds the link"
        )

    def start(self) -> None:  # noqa: B027 - optional hook, most transports need nothing
        """Bring up whatever is behind the link (the virtual board process for `sim`)."""

    def shutdown(self) -> None:
        """Release the session (best effort), close the link and stop what `start` started."""
        self.release()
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
    def established(self) -> bool:
        """The board accepted this driver's session and no report since says it lost it."""
        return self._established

    @property
    def error_count(self) -> int:
        """Bad frames received since the driver was made (all links, reconnects included)."""
        return sum(self.error_counts.values())

    @property
    def error_counts(self) -> Counter[str]:
        """Bad frames by kind (CrcError, FramingError, DecodeError, SequenceError,
        DatagramError, ...) since the driver was made: for throttled warnings per kind."""
        counts = Counter(self._error_counts_closed)
        if self._link is not None:
            counts.update(self._link.error_counts)
        return counts

    def take_errors(self) -> list[ProtocolError]:
        """The bad frames' errors since the last call (the newest 64)."""
        return self._link.take_errors() if self._link is not None else []

    def connect(self) -> None:
        self.close()
        self._link = self._open_link()
        self._prev_hb_counter = None  # heartbeats missed while disconnected are no gap

    def close(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            self._error_counts_closed.update(link.error_counts)
            # Closing a dead link may fail in transport-specific ways; it is closed either way.
            with contextlib.suppress(ProtocolError, OSError, Exception):
                link.close()

    def _send(self, msg: Message) -> None:
        try:
            self.link.send(msg)
        except LinkError as exc:
            raise LinkLostError(str(exc)) from exc

    def _recv(self, timeout_s: float) -> Message | None:
        """The next board message for this driver; everything else is classified here."""
        link = self.link
        try:
            msg = link.recv(timeout_s)
        except LinkError as exc:
            raise LinkLostError(str(exc)) from exc
        for heard in link.take_overheard():
            self._overheard(heard)
        if msg is None:
            return None
        if isinstance(msg, Sample):
            if msg.seq in self._returned:
                self._event(
                    DuplicateSample(
                        msg.seq,
                        (
                            f"a second SAMPLE for SYNC seq {msg.seq}, after the first was used "
                            "(another "
                            f"board with this node id, or a replay): encoder {msg.encoder_count}"
                        ),
                    )
                )
                return None
            return msg
        if isinstance(msg, Fault):
            if msg.code != 0:
                self._faults.append(msg)
            return None
        if isinstance(msg, BoardHeartbeat):
            self._on_heartbeat(msg)
            return None
        if isinstance(msg, CommandAck) and msg.session != self.session:
            self._event(
                ForeignReply(
                    msg,
                    (
                        f"COMMAND_ACK of {msg.command.name} ({msg.result.name}) for "
                        f"{session_text(msg.session)}, not ours ({session_text(self.session)}): "
                        "another "
                        "host sent the board a command"
                    ),
                )
            )
            return None
        if isinstance(msg, Session) and msg.session != self.session:
            self._on_foreign_session(msg)
            return None
        return msg

    def _event(self, event: BusEvent) -> None:
        if len(self._events) == self._events.maxlen:
            self.bus_events_dropped += 1
        self._events.append(event)

    def take_bus_events(self) -> list[BusEvent]:
        """What the driver heard since the last call, oldest first (see the module docstring)."""
        out = list(self._events)
        self._events.clear()
        return out

    # ---- classification -------------------------------------------------------------

    def _on_heartbeat(self, hb: BoardHeartbeat) -> None:
        prev, self._prev_hb_counter = self._prev_hb_counter, hb.counter
        self.last_heartbeat = hb
        self._event(BoardHeartbeatSeen(hb.state, hb.status, hb.counter, hb.owner))
        if not self._established:
            return
        if hb.state == BoardState.BOOT:
            self._lost(
                BoardRebooted(
                    "boot",
                    (
                        f"the board sent a heartbeat in BOOT (counter {hb.counter}): it restarted "
                        "and "
                        "forgot this session, its arm state and its valve command"
                    ),
                )
            )
        elif prev is not None and hb.counter != (prev + 1) % 256:
            self._lost(
                BoardRebooted(
                    "counter",
                    (
                        f"the board's heartbeat counter went from {prev} to {hb.counter}, not "
                        f"{(prev + 1) % 256}: the board restarted (or heartbeats were lost)"
                    ),
                )
            )
        elif hb.owner != self.session:
            self._lost(
                SessionLost(
                    hb.owner,
                    (
                        f"the board's heartbeat names {session_text(hb.owner)} as its owner, not "
                        "ours "
                        f"({session_text(self.session)}): the board is no longer ours"
                    ),
                )
            )

    def _on_foreign_session(self, msg: Session) -> None:
        took_ours = msg.previous == self.session and msg.owner != self.session
        if took_ours and self._established:
            how = (
                "by force"
                if msg.result == SessionResult.TAKEN_OVER_FORCED
                else "after our session timed out"
            )
            self._lost(
                SessionLost(
                    msg.owner,
                    (
                        f"{session_text(msg.owner)} took the board over from us {how} "
                        f"({msg.result.name}); the board was disarmed"
                    ),
                )
            )
            return
        self._event(
            ForeignReply(
                msg,
                (
                    f"SESSION {msg.result.name} for {session_text(msg.session)} (owner now "
                    f"{session_text(msg.owner)}): another host sent HELLO to this board"
                ),
            )
        )

    def _lost(self, event: BoardRebooted | SessionLost) -> None:
        # Reported once: the next handshake's ACCEPTED is then expected, not a second report.
        self._established = self._was_established = False
        self._event(event)

    def _overheard(self, heard: Message | DecodeError) -> None:
        if isinstance(heard, DecodeError):
            last = self._events[-1] if self._events else None
            n = (
                last.count + 1
                if isinstance(last, ForeignCommand) and last.kind == "malformed"
                else 1
            )
            report = ForeignCommand(
                None,
                (
                    f"{n} malformed host frame{'s' if n > 1 else ''} for this board, not sent by "
                    f"us (the board drops them), the last: {heard} (bus noise, or a host of "
                    "another protocol version?)"
                ),
                "malformed",
                n,
            )
            if n > 1:  # one report per run of them: a flood must not crowd out the rest
                self._events[-1] = report
            else:
                self._event(report)
            return
        if not isinstance(heard, HostMessage):  # pragma: no cover - the link hears host frames
            return
        name = type(heard).__name__
        if heard.session != self.session:
            self._event(self._foreign_session(heard, name))
            return
        self._event(
            ForeignCommand(
                heard,
                f"{name} with our {session_text(self.session)} that "
                f"we did not send: {self._compare(heard)}",
            )
        )

    def _foreign_session(self, heard: HostMessage, name: str) -> ForeignCommand:
        """A frame of another session, by what the board does with it (PROTOCOL.md §9.1)."""
        theirs = session_text(heard.session)
        if isinstance(heard, Hello) and heard.session == 0:
            return ForeignCommand(
                heard,
                f"{name} a version query (HELLO with session 0), which "
                "changes nothing on the board",
                "hello",
            )
        if isinstance(heard, Hello) and heard.force:
            return ForeignCommand(
                heard,
                (
                    f"{name} with the force flag from {theirs}: another host is taking the board "
                    f"over from ours ({session_text(self.session)})"
                ),
            )
        if self._displaced and heard.session == self._displaced:
            return ForeignCommand(
                heard,
                (
                    f"{name} from {theirs}, the session our take-over displaced: the board refuses "
                    "it (not the owner); that host has not noticed yet"
                ),
                "displaced",
            )
        if isinstance(heard, Hello):
            return ForeignCommand(
                heard,
                (
                    f"{name} without the force flag from {theirs}: another host asks for the "
                    "board; "
                    f"the board refuses it while our {session_text(self.session)} lives, and "
                    "changes nothing"
                ),
                "hello",
            )
        return ForeignCommand(
            heard,
            (
                f"{name} from {theirs}, not ours ({session_text(self.session)}): another host is "
                "commanding this board"
            ),
        )

    def _compare(self, heard: HostMessage) -> str:
        if isinstance(heard, ValveCmd):
            sent = self._sent_dac.get(heard.seq)
            if sent is None:
                return f"we sent no VALVE_CMD for seq {heard.seq} (dac {heard.dac_counts:+d})"
            if sent != heard.dac_counts:
                return (
                    f"dac {heard.dac_counts:+d} for seq {heard.seq}, we sent {sent:+d}: a "
                    "forged command"
                )
            return f"an exact copy of ours for seq {heard.seq} (a replay)"
        if isinstance(heard, Sync):
            if heard.seq in self._sent_syncs:
                return f"an exact copy of our SYNC seq {heard.seq} (a replay)"
            return f"we sent no SYNC seq {heard.seq}"
        return "our transport never delivers our own frames, so another node sent it"

    # ---- handshake and commands -------------------------------------------------------

    def handshake(self, force: bool = False) -> Identify:
        """HELLO (repeated every HELLO_RETRY_MS) -> IDENTIFY and SESSION.

        Raises VersionMismatchError for a board of another protocol version (naming both),
        SessionRefusedError when another live session owns the board (nothing changed on the
        board), HandshakeError when nothing answers within handshake_timeout_s. `force` takes
        the board over from a live owner (see `session_answer`).
        """
        hello = Hello(protocol_version=PROTOCOL_VERSION, session=self.session, force=force)
        retry_s = HELLO_RETRY_MS / 1000
        start = time.monotonic()
        deadline = start + self.handshake_timeout_s
        ident: Identify | None = None
        sent = 0
        self._returned.clear()  # a new session: seqs may repeat
        self._displaced = 0  # until this handshake's answer names one
        while (now := time.monotonic()) < deadline or sent == 0:
            self._send(hello)
            sent += 1
            until = min(now + retry_s, deadline)
            while (left := until - time.monotonic()) > 0:
                msg = self._recv(left)
                if isinstance(msg, Identify):
                    check_version(msg.protocol_version)  # VersionMismatchError names both
                    ident = msg
                elif isinstance(msg, Session) and ident is not None:
                    return self._accept(ident, msg)
        waited = f"within {self.handshake_timeout_s:g} s ({sent} HELLO sent, every {retry_s:g} s)"
        if ident is not None:
            raise HandshakeError(
                f"the board on {self.describe()} answered HELLO with IDENTIFY (board "
                f"{ident.board_id}, protocol v{ident.protocol_version}) but sent no SESSION "
                f"{waited}: its firmware does not follow PROTOCOL.md §9.1"
            )
        raise HandshakeError(
            f"no answer to HELLO from the board on {self.describe()} {waited}: "
            f"{self.no_answer_hint()}. {SIM_HINT}"
        )

    def _accept(self, ident: Identify, answer: Session) -> Identify:
        if answer.result == SessionResult.REFUSED_IN_USE:
            raise SessionRefusedError(
                f"board {ident.board_id} on {self.describe()} is in use by host "
                f"{session_text(answer.owner)} (board state {answer.state.name}), whose frames "
                f"are still arriving: HELLO refused, the board and its run left untouched. Stop "
                f"that host first (its session expires {SESSION_TIMEOUT_MS} ms after its last "
                "frame), or take the board over by force, which disarms it under that host",
                owner_session=answer.owner,
                state=answer.state,
            )
        forgot_us = self._was_established and answer.result == SessionResult.ACCEPTED
        self.identify = ident
        self.session_answer = answer
        took = answer.result in (SessionResult.TAKEN_OVER_FORCED, SessionResult.TAKEN_OVER_TIMEOUT)
        self._displaced = answer.previous if took and answer.previous != self.session else 0
        if self._displaced:
            # What that session sent while we waited for the answer was the owner's then, and
            # is refused from now on: the same report as what it sends later.
            queued = list(self._events)
            self._events.clear()
            self._events.extend(
                ForeignCommand(
                    e.message,
                    e.detail + " (before the board's answer: the session our take-over displaced)",
                    "displaced",
                )
                if isinstance(e, ForeignCommand)
                and e.message is not None
                and e.message.session == self._displaced
                and e.kind == "command"
                and not (isinstance(e.message, Hello) and e.message.force)
                else e
                for e in queued
            )
        self._established = self._was_established = True
        if forgot_us:
            self._event(
                BoardRebooted(
                    "session",
                    (
                        f"the board no longer knew our {session_text(self.session)} at this "
                        "handshake "
                        "(ACCEPTED, not RESUMED): it restarted while the link was down"
                    ),
                )
            )
        return ident

    def _command(self, command: Command, timeout_s: float | None = None) -> CommandAck:
        self._send(CommandMsg(command=command, session=self.session))
        wait_s = self.handshake_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + wait_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self._recv(left)
            # Acks of other sessions never get here (_recv reports them).
            if isinstance(msg, CommandAck) and msg.command == command:
                return msg
        raise HandshakeError(
            f"no COMMAND_ACK of {command.name} from the board on {self.describe()} within "
            f"{wait_s:g} s"
        )

    def arm(self) -> None:
        ack = self._command(Command.ARM)
        if ack.result != CommandResult.OK or ack.state != BoardState.ARMED:
            why = ""
            if ack.result == CommandResult.REFUSED_NOT_OWNER:
                hb = self.last_heartbeat
                owner = session_text(hb.owner) if hb is not None else "another session"
                why = f": this host's {session_text(self.session)} does not own it ({owner} does)"
            raise HandshakeError(
                f"board refused ARM: {ack.result.name} (board state {ack.state.name}){why}"
            )
        # What was heard of the board before the ack describes it before this ARM (links keep
        # the board's order): its heartbeats, a restart or a session lost that the handshake
        # just dealt with must not be judged as its state now. A foreign command stays news.
        kept = [e for e in self._events if isinstance(e, ForeignCommand)]
        self._events.clear()
        self._events.extend(kept)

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

    def release(self, ack_timeout_s: float = RELEASE_ACK_TIMEOUT_S) -> bool:
        """End the session (RELEASE: valve null, the board is free for another host); best
        effort, only if the session is established. True when the board acknowledged."""
        if not self._established or self._link is None:
            return False
        self._established = self._was_established = False
        try:
            ack = self._command(Command.RELEASE, ack_timeout_s)
        except (DriverError, EncodeError):
            return False
        return ack.result == CommandResult.OK

    # ---- the cycle ------------------------------------------------------------------

    def sync(self, seq: int) -> None:
        """SYNC `seq`, after reading what was already received (`_read_before_sync`)."""
        self._read_before_sync(seq)
        # A SYNC asks for a new answer: a SAMPLE received for this seq one wrap of the 8-bit
        # space ago (sooner after skipped deadlines) is no reason to call the next a duplicate.
        while seq in self._returned:
            self._returned.remove(seq)
        self._send(Sync(seq=seq, session=self.session))
        self._sent_syncs.append(seq)

    def _read_before_sync(self, seq: int) -> None:
        """Read everything received before SYNC `seq` is sent, classified as always. A SAMPLE
        for `seq` among it cannot be the board's answer (the board answers only a SYNC it
        received): it is reported (DuplicateSample) and kept for `read`, which returns it as
        the cycle's measurement, so the cycle's record shows what was received and the daemon
        faults on the report in that very cycle, before any control. A SAMPLE behind `seq` is
        late (or a duplicate), as in `read`."""
        self._early = None
        link = self.link
        for _ in range(DRAIN_MAX_FRAMES):
            msg = self._recv(0.0)
            if isinstance(msg, Sample):
                if msg.seq == seq:
                    self._event(
                        DuplicateSample(
                            seq,
                            (
                                f"a SAMPLE for SYNC seq {seq} was on the bus before that SYNC was "
                                "sent: "
                                f"not the board's answer (a forgery or another responder): encoder "
                                f"{msg.encoder_count}, board time {msg.board_time_us} us"
                            ),
                        )
                    )
                    if self._early is None:
                        self._early = msg
                elif not self._count_if_late(msg, seq) and self._early is None:
                    self._early = msg  # ahead of a SYNC never sent: read's sequence error
            elif msg is None and not link.pending():
                return

    def _count_if_late(self, msg: Sample, seq: int) -> bool:
        """A SAMPLE behind SYNC `seq` (up to half the 8-bit space): a late reply whose cycle
        was already counted as missed; counted, and remembered so that a copy of it is a
        duplicate."""
        if not 0 < (seq - msg.seq) % SEQ_MODULO < SEQ_MODULO // 2:
            return False
        self.late_samples += 1
        self._returned.append(msg.seq)
        return True

    def read(self, seq: int, timeout_s: float) -> Sample | None:
        """The SAMPLE answering SYNC `seq`, or None after `timeout_s`.

        A late SAMPLE of an earlier SYNC (up to half the 8-bit sequence space behind) whose
        cycle went without one is counted (`late_samples`) and dropped; a second SAMPLE for a
        SYNC already answered is reported (DuplicateSample); a SAMPLE ahead of `seq` is
        returned, so the caller sees the sequence error. A SAMPLE that `sync` found waiting
        (reported) is returned at once.
        """
        early, self._early = self._early, None
        if early is not None:
            if early.seq == seq:
                self._returned.append(seq)
            return early
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            msg = self._recv(max(left, 0.0))
            if isinstance(msg, Sample):
                if msg.seq == seq:
                    self._returned.append(seq)
                    return msg
                if self._count_if_late(msg, seq):
                    continue
                return msg  # ahead of `seq` (a SYNC never sent): the caller's sequence error
            if msg is None and left <= 0:
                return None

    def command(self, seq: int, dac_counts: int) -> None:
        """VALVE_CMD for SYNC `seq`. One value per seq: a second, different one latches
        CONFLICTING_COMMANDER on the board, except a null (0), which is always accepted."""
        cmd = ValveCmd(seq=seq, dac_counts=dac_counts, session=self.session)
        self._send(cmd)
        self.sent_commands.append(cmd)
        self._sent_dac[seq] = dac_counts
        if len(self._sent_dac) > _RECENT:
            del self._sent_dac[next(iter(self._sent_dac))]

    def heartbeat(self, state: HostState) -> None:
        """HOST_HEARTBEAT (every HEARTBEAT_PERIOD_MS: it keeps the session alive)."""
        self._hb_counter = (self._hb_counter + 1) & 0xFF
        self._send(HostHeartbeat(state=state, counter=self._hb_counter, session=self.session))

    def take_faults(self) -> list[Fault]:
        out = list(self._faults)
        self._faults.clear()
        return out
