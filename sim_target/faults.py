"""Fault injection: what can go wrong on a real board, as data, plus the pure reply shaper.

A fault is a pydantic model discriminated by `kind`. Board-internal faults (a stuck or
out-of-range pressure transducer, an encoder glitch, a board reset) are applied by
`VirtualBoard.inject`; link faults (dropped, delayed or corrupted replies, a silent board) are
applied by `ReplyShaper` to what the board sends, so they show on the wire exactly as the
real fault would: a missing frame, a late frame, a frame the host's decoder rejects, nothing.

"Replies" are the SAMPLE frames that answer SYNC (the frames a host waits for); heartbeats,
IDENTIFY, COMMAND_ACK and FAULT frames are not dropped, delayed or corrupted by the reply
faults. A silent board sends nothing at all (its transmitter is dead, as after CAN bus-off)
but keeps running inside: its command watchdog still nulls the valve.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from firmware_protocol.messages import BoardMessage, Sample


class _Fault(BaseModel):
    # The attribute docstrings are the config schema's descriptions.
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class DropReplies(_Fault):
    """The next `count` SAMPLE replies are never sent."""

    kind: Literal["drop_replies"]
    """`drop_replies`"""
    count: int = Field(default=1, ge=1)
    """how many SAMPLE replies are dropped"""


class DelayReplies(_Fault):
    """The next `count` SAMPLE replies are sent `delay_ms` late (order is kept)."""

    kind: Literal["delay_replies"]
    """`delay_replies`"""
    delay_ms: float = Field(gt=0, le=60_000)
    """how late each reply is sent (ms)"""
    count: int = Field(default=1, ge=1)
    """how many SAMPLE replies are delayed"""


class CorruptReplies(_Fault):
    """The next `count` SAMPLE replies are sent corrupted.

    Serial: a bit flipped under the CRC (the host sees a CRC error). CAN: `can_mode` "dlc"
    sends the first frame one byte short (wrong DLC); "seq_mismatch" sends the second frame
    with another sequence number than the first (the host must not combine the halves).
    """

    kind: Literal["corrupt_replies"]
    """`corrupt_replies`"""
    count: int = Field(default=1, ge=1)
    """how many SAMPLE replies are corrupted"""
    can_mode: Literal["dlc", "seq_mismatch"] = "dlc"
    """on CAN: dlc (first frame one byte short) or seq_mismatch (halves of two seqs)"""


class PressureFault(_Fault):
    """A pressure transducer fails: `stuck` freezes its ADC reading (at `raw`, or at the
    reading when the fault starts); `out_of_range` reads `raw` (default: ADC full scale, as a
    transducer driven beyond its span). `duration_ms` None = until a `clear`."""

    kind: Literal["pressure"]
    """`pressure`: a transducer fault"""
    channel: Literal["a", "b"]
    """the transducer: a (cap side) or b (rod side)"""
    mode: Literal["stuck", "out_of_range"]
    """stuck (the reading freezes) or out_of_range (reads `raw`)"""
    raw: int | None = Field(default=None, ge=0, le=0xFFFF)
    """the ADC reading to show; null: the reading at the start (stuck) or full scale"""
    duration_ms: float | None = Field(default=None, gt=0)
    """how long it lasts (ms); null: until a `clear`"""


class EncoderGlitch(_Fault):
    """The encoder counter jumps by `counts` (lost quadrature edges, a noise burst); the jump
    stays in the count, as on a real counter, until the board is reset. Lost edges go
    unnoticed by a counter; `detected` = True emulates a counter that sees the quadrature
    error (both channels changing at once) and latches ENCODER (info 1)."""

    kind: Literal["encoder_glitch"]
    """`encoder_glitch`: the encoder count jumps"""
    counts: int = Field(ge=-(2**31), le=2**31 - 1)
    """the jump (counts, non-zero)"""
    detected: bool = False
    """the counter sees the quadrature error and latches ENCODER"""

    @model_validator(mode="after")
    def _nonzero(self) -> EncoderGlitch:
        if self.counts == 0:
            raise ValueError("counts=0: an encoder glitch must jump by a non-zero count")
        return self


class DacFailure(_Fault):
    """The DAC read-back differs from what was written: the board latches DAC (info = the
    count that failed, as u16) and drives the valve to null."""

    kind: Literal["dac_failure"]
    """`dac_failure`: the DAC read-back differs"""


class BoardReset(_Fault):
    """The board resets (brown-out or firmware watchdog): arm state forgotten, BOOT state,
    FAULT BOARD_RESET latched and sent, board clock restarts, HELLO needed again."""

    kind: Literal["board_reset"]
    """`board_reset`: the board resets"""


class Silence(_Fault):
    """The board stops sending anything, for `duration_ms` or (None) until `resume`."""

    kind: Literal["silence"]
    """`silence`: the board sends nothing"""
    duration_ms: float | None = Field(default=None, gt=0)
    """how long (ms); null: until a `resume`"""


class Resume(_Fault):
    """Ends a `silence`."""

    kind: Literal["resume"]
    """`resume`: ends a silence"""


class Clear(_Fault):
    """Ends every active injection: pressure faults, silence, pending drops/delays/corruptions."""

    kind: Literal["clear"]
    """`clear`: ends every active injection"""


FaultSpec = Annotated[
    DropReplies
    | DelayReplies
    | CorruptReplies
    | PressureFault
    | EncoderGlitch
    | DacFailure
    | BoardReset
    | Silence
    | Resume
    | Clear,
    Field(discriminator="kind"),
]

LINK_FAULTS = (DropReplies, DelayReplies, CorruptReplies, Silence, Resume, Clear)
BOARD_FAULTS = (PressureFault, EncoderGlitch, DacFailure, BoardReset, Clear)


class ScheduledFault(BaseModel):
    """A fault from the config, fired once: `at_s` seconds after start (wall time in realtime
    mode, plant time in lockstep so a lockstep run is reproducible) or at the SYNC number
    `after_syncs` (counted from 1 since the process started; fired just before that SYNC is
    handled)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    at_s: float | None = Field(default=None, ge=0)
    """fire this long after start (s; wall time, plant time in lockstep)"""
    after_syncs: int | None = Field(default=None, ge=1)
    """fire just before this SYNC (counted from 1)"""
    fault: FaultSpec
    """the fault (its `kind` picks one)"""

    @model_validator(mode="after")
    def _one_trigger(self) -> ScheduledFault:
        if (self.at_s is None) == (self.after_syncs is None):
            raise ValueError("give exactly one of at_s or after_syncs")
        return self


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message to put on the link at `due_us` (monotonic µs), possibly corrupted."""

    due_us: int
    msg: BoardMessage
    corrupt: Literal["none", "serial_crc", "can_dlc", "can_seq_mismatch"] = "none"


class ReplyShaper:
    """Applies the link faults to the board's output. Pure: time is passed in."""

    def __init__(self) -> None:
        self._drop = 0
        self._delay_count = 0
        self._delay_us = 0
        self._corrupt = 0
        self._corrupt_mode: Literal["dlc", "seq_mismatch"] = "dlc"
        self._silent = False
        self._silent_until_us: int | None = None
        # Due times are non-decreasing (nothing overtakes), so a FIFO is the whole schedule.
        self._pending: deque[Outgoing] = deque()
        self.dropped = 0
        self.delayed = 0
        self.corrupted = 0
        self.silenced = 0

    @property
    def silent(self) -> bool:
        return self._silent

    def inject(self, fault: _Fault, now_us: int) -> None:
        if isinstance(fault, DropReplies):
            self._drop += fault.count
        elif isinstance(fault, DelayReplies):
            self._delay_count = fault.count
            self._delay_us = round(fault.delay_ms * 1000)
        elif isinstance(fault, CorruptReplies):
            self._corrupt += fault.count
            self._corrupt_mode = fault.can_mode
        elif isinstance(fault, Silence):
            self._silent = True
            self._silent_until_us = (
                None if fault.duration_ms is None else now_us + round(fault.duration_ms * 1000)
            )
        elif isinstance(fault, Resume):
            self._silent = False
            self._silent_until_us = None
        elif isinstance(fault, Clear):
            self._drop = self._delay_count = self._corrupt = 0
            self._silent = False
            self._silent_until_us = None

    def discard_pending(self) -> int:
        """Forget frames waiting to be sent (a reset clears the transmit FIFO)."""
        n = len(self._pending)
        self._pending.clear()
        return n

    def next_deadline_us(self) -> int | None:
        times = [self._pending[0].due_us] if self._pending else []
        if self._silent_until_us is not None:
            times.append(self._silent_until_us)
        return min(times) if times else None

    def shape(self, msgs: list[BoardMessage], now_us: int, serial: bool) -> None:
        """Queue the board's output with the active faults applied."""
        self._expire(now_us)
        for msg in msgs:
            if self._silent:
                self.silenced += 1
                continue
            due = now_us
            corrupt: Literal["none", "serial_crc", "can_dlc", "can_seq_mismatch"] = "none"
            if isinstance(msg, Sample):
                if self._drop:
                    self._drop -= 1
                    self.dropped += 1
                    continue
                if self._corrupt:
                    self._corrupt -= 1
                    self.corrupted += 1
                    if serial:
                        corrupt = "serial_crc"
                    else:
                        corrupt = "can_dlc" if self._corrupt_mode == "dlc" else "can_seq_mismatch"
                if self._delay_count:
                    self._delay_count -= 1
                    self.delayed += 1
                    due = now_us + self._delay_us
            # Frames leave in order: nothing overtakes a delayed reply, as in a FIFO mailbox.
            if self._pending:
                due = max(due, self._pending[-1].due_us)
            self._pending.append(Outgoing(due, msg, corrupt))

    def due(self, now_us: int) -> list[Outgoing]:
        """Pop everything due at `now_us` (in order)."""
        self._expire(now_us)
        out: list[Outgoing] = []
        while self._pending and self._pending[0].due_us <= now_us:
            item = self._pending.popleft()
            if self._silent:
                self.silenced += 1
                continue
            out.append(item)
        return out

    def _expire(self, now_us: int) -> None:
        if self._silent_until_us is not None and now_us >= self._silent_until_us:
            self._silent = False
            self._silent_until_us = None
