"""The whole virtual board without I/O: the board firmware, the link faults and the config's
fault schedule, driven by messages and time passed in. `sim_target.process` is only the I/O
around it, so everything that decides what goes on the wire is testable without a bus.
"""

from __future__ import annotations

from typing import Any

from pydantic import TypeAdapter

from firmware_protocol.messages import HostMessage, Sync
from sim_target.board import VirtualBoard
from sim_target.config import SimConfig
from sim_target.faults import (
    BOARD_FAULTS,
    LINK_FAULTS,
    BoardReset,
    FaultSpec,
    Outgoing,
    ReplyShaper,
    ScheduledFault,
)
from sim_target.plants.base import Plant

_FAULT_ADAPTER: TypeAdapter[Any] = TypeAdapter(FaultSpec)


def parse_fault(data: Any) -> Any:
    """Validate a fault spec mapping (pydantic ValidationError names the bad field)."""
    return _FAULT_ADAPTER.validate_python(data)


class SimCore:
    def __init__(
        self, config: SimConfig, plant: Plant[Any], start_us: int = 0, serial: bool = False
    ) -> None:
        self.config = config
        self.board = VirtualBoard(config, plant, start_us=start_us)
        self.shaper = ReplyShaper()
        self._serial = serial
        self._start_us = start_us
        self._lockstep = config.timing == "lockstep"
        self._by_time: list[ScheduledFault] = sorted(
            (f for f in config.faults if f.at_s is not None), key=lambda f: f.at_s or 0.0
        )
        self._by_sync: list[ScheduledFault] = sorted(
            (f for f in config.faults if f.after_syncs is not None),
            key=lambda f: f.after_syncs or 0,
        )
        self.fired: list[tuple[int, Any]] = []  # (now_us, fault) for logging

    def _elapsed_s(self, now_us: int) -> float:
        # Lockstep schedules run on plant time, so a lockstep run is reproducible.
        us = self.board.plant_time_us if self._lockstep else now_us - self._start_us
        return us / 1e6

    def inject(self, fault: Any, now_us: int) -> None:
        """Apply a fault now (from the schedule or the control channel)."""
        self.fired.append((now_us, fault))
        if isinstance(fault, LINK_FAULTS):
            self.shaper.inject(fault, now_us)
        if isinstance(fault, BoardReset):
            self.shaper.discard_pending()  # a reset clears the transmit FIFO
        if isinstance(fault, BOARD_FAULTS):
            out = self.board.inject(fault, now_us)
            self.shaper.shape(out, now_us, self._serial)

    def _fire_due_time_faults(self, now_us: int) -> None:
        while self._by_time and (self._by_time[0].at_s or 0.0) <= self._elapsed_s(now_us):
            self.inject(self._by_time.pop(0).fault, now_us)

    def handle(self, msg: HostMessage, now_us: int) -> None:
        self._fire_due_time_faults(now_us)
        if isinstance(msg, Sync):
            upcoming = self.board.syncs + 1
            while self._by_sync and (self._by_sync[0].after_syncs or 0) <= upcoming:
                self.inject(self._by_sync.pop(0).fault, now_us)
        self.shaper.shape(self.board.handle(msg, now_us), now_us, self._serial)

    def tick(self, now_us: int) -> None:
        self._fire_due_time_faults(now_us)
        self.shaper.shape(self.board.tick(now_us), now_us, self._serial)

    def due(self, now_us: int) -> list[Outgoing]:
        return self.shaper.due(now_us)

    def next_deadline_us(self) -> int:
        t = self.board.next_deadline_us()
        shaped = self.shaper.next_deadline_us()
        if shaped is not None:
            t = min(t, shaped)
        if self._by_time and not self._lockstep:
            t = min(t, self._start_us + round((self._by_time[0].at_s or 0.0) * 1e6))
        return t
