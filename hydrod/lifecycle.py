"""The host's lifecycle: its states and the operator commands' state machine (pure).

The states say what hydrod is doing with the board (the board's own states stay the board's).
They are logged in every sample record (`host_state`) and reported to systemd (`STATUS=`).

    CONNECTING --identified--> IDLE --arm--> HOLDING --start--> RUNNING
                                ^  <-disarm--   |  ^  <--stop/hold/end--  |
                                |               |  +----------------------+
                                +--reset-fault-- FAULT <--any fault while HOLDING/RUNNING,
                                                           a board fault while IDLE
    any state --SIGTERM--> STOPPING

`decide` is the whole machine for operator commands: for a command in a situation (the
state, the latched fault, the link, the running experiment, the last position) it answers
with the state that follows and the board command it needs (ARM, DISARM, RESET_FAULT), or
refuses with the reason, e.g. "refused: FAULT latched (SOFT_LIMIT at cycle 1234): reset-fault
first". The transitions that are not commands (the board identified or lost, a fault latched,
an experiment's end) are in `AUTOMATIC`. `TRANSITIONS` is every legal change; the cycle core
checks each change it makes against it.

Decisions:
* `arm` only from IDLE, and not with the rod outside the soft limits (the first sample would
  fault); `start` only from HOLDING: a motion command never arms the board by itself, so
  after any (re)start nothing moves until an operator has armed it.
* A second `arm` / `hold` / `disarm` in the state it leads to is accepted and changes
  nothing (a script may repeat itself); `start` while RUNNING is refused (stop it first).
* `stop` ends the running experiment (to its `then` state, HOLDING by default); `hold` ends
  it holding where the rod is; `disarm` ends it and disarms.
* FAULT refuses every motion command until `reset-fault`, which goes to IDLE (disarmed), not
  back to where it was; `reset-fault` needs the link up (the board must clear its own fault).
* `mode` is accepted in every state but STOPPING (in IDLE/CONNECTING/FAULT it is the mode the
  next `arm` holds with); `reference` only while RUNNING (a hold's reference is its position).
* `reload` is accepted in every state but STOPPING (what it may change is checked apart).
* Read-only commands (`status`, `watch`, `experiments`) are always answered.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum, StrEnum

from firmware_protocol.messages import HostState


class State(IntEnum):
    """What the daemon is doing with the board."""

    CONNECTING = 0  # board not identified: (re)connecting with backoff
    IDLE = 1  # identified, disarmed, valve null
    HOLDING = 2  # armed, regulating the position it had when holding began
    RUNNING = 3  # armed, running an experiment
    FAULT = 4  # valve null, disarmed, a fault latched until an operator resets it
    STOPPING = 5  # on the way out: valve null, disarm

    @property
    def commanding(self) -> bool:
        """Whether the valve follows the controller in this state."""
        return self in (State.HOLDING, State.RUNNING)

    @property
    def heartbeat(self) -> HostState:
        """The state as the host heartbeat reports it to the board (PROTOCOL.md)."""
        return _HEARTBEAT[self]


_HEARTBEAT: dict[State, HostState] = {
    State.CONNECTING: HostState.IDLE,
    State.IDLE: HostState.IDLE,
    State.HOLDING: HostState.RUNNING,
    State.RUNNING: HostState.RUNNING,
    State.FAULT: HostState.FAULT,
    State.STOPPING: HostState.STOPPING,
}


class Command(StrEnum):
    """An operator command (the `cmd` of a request on the service socket)."""

    STATUS = "status"
    WATCH = "watch"
    EXPERIMENTS = "experiments"
    ARM = "arm"
    HOLD = "hold"
    START = "start"
    STOP = "stop"
    DISARM = "disarm"
    RESET_FAULT = "reset-fault"
    MODE = "mode"
    REFERENCE = "reference"
    RELOAD = "reload"

    @property
    def read_only(self) -> bool:
        """Answered from the published status, changes nothing: allowed to viewers."""
        return self in _READ_ONLY


_READ_ONLY = frozenset({Command.STATUS, Command.WATCH, Command.EXPERIMENTS})


class BoardAction(Enum):
    """The board command a transition needs (sent by the loop before the core changes)."""

    NONE = "none"
    ARM = "arm"
    DISARM = "disarm"
    RESET_FAULT = "reset_fault"


#: Every legal state change (the cycle core checks each one it makes).
TRANSITIONS: frozenset[tuple[State, State]] = frozenset(
    {
        (State.CONNECTING, State.IDLE),  # the board identified
        (State.IDLE, State.CONNECTING),  # the link lost while idle
        (State.IDLE, State.HOLDING),  # arm
        (State.HOLDING, State.RUNNING),  # start
        (State.RUNNING, State.HOLDING),  # stop, hold, the experiment's end
        (State.RUNNING, State.IDLE),  # disarm, an experiment ending `then: idle`
        (State.HOLDING, State.IDLE),  # disarm
        (State.HOLDING, State.FAULT),  # a fault
        (State.RUNNING, State.FAULT),
        (State.IDLE, State.FAULT),  # the board reports a latched fault (hydrod serve)
        (State.FAULT, State.IDLE),  # reset-fault
        # `hydrod run` (one-shot): armed and running its default experiment from the first cycle,
        # and re-armed after a reset or reconnect under its own policies.
        (State.IDLE, State.RUNNING),
        (State.FAULT, State.RUNNING),
        *((s, State.STOPPING) for s in State if s is not State.STOPPING),
    }
)


@dataclass(frozen=True, slots=True)
class LatchedFault:
    """The latched fault as the machine names it."""

    reason: str
    cycle: int | None
    detail: str = ""

    def describe(self) -> str:
        at = f" at cycle {self.cycle}" if self.cycle is not None else ""
        return f"{self.reason}{at}"


@dataclass(frozen=True, slots=True)
class Situation:
    """What a decision looks at (a snapshot of the service)."""

    state: State
    fault: LatchedFault | None = None
    link_up: bool = True
    experiment: str | None = None
    y_mm: float | None = None  # the last measured position
    limits_mm: tuple[float, float] | None = None  # the soft limits


@dataclass(frozen=True, slots=True)
class Verdict:
    """The answer to a command: accepted (with the state after it and the board command it
    needs; `noop` when nothing changes) or refused (with `reason`)."""

    accepted: bool
    state: State
    board: BoardAction = BoardAction.NONE
    reason: str = ""
    noop: bool = False

    @property
    def text(self) -> str:
        """The one line an operator reads."""
        if not self.accepted:
            return f"refused: {self.reason}"
        return self.reason or f"ok: {self.state.name}"


def _refuse(s: Situation, reason: str) -> Verdict:
    return Verdict(False, s.state, reason=reason)


def _ok(state: State, board: BoardAction = BoardAction.NONE, note: str = "") -> Verdict:
    return Verdict(True, state, board, note or f"ok: {state.name}")


def _same(s: Situation, note: str) -> Verdict:
    return Verdict(True, s.state, reason=f"ok: {note}", noop=True)


def decide(s: Situation, command: Command) -> Verdict:
    """The state machine of the module docstring for one operator command."""
    if command.read_only:
        return _same(s, s.state.name)
    if s.state is State.STOPPING:
        return _refuse(s, "STOPPING: the service is shutting down")
    if command is Command.RELOAD:
        return _same(s, "reload")  # what it may change is decided by the reload check
    if command is Command.MODE:
        return _same(s, s.state.name)
    if s.state is State.FAULT:
        return _in_fault(s, command)
    if s.state is State.CONNECTING:
        return (
            _refuse(s, "CONNECTING: the board is not identified yet (no link)")
            if command is not Command.RESET_FAULT
            else _refuse(s, "no fault latched")
        )
    if command is Command.RESET_FAULT:
        return _refuse(s, f"no fault latched ({s.state.name})")
    handler = _HANDLERS[command]
    return handler(s)


def _in_fault(s: Situation, command: Command) -> Verdict:
    latched = s.fault.describe() if s.fault is not None else "a fault"
    if command is Command.RESET_FAULT:
        if not s.link_up:
            return _refuse(
                s,
                f"FAULT latched ({latched}): the link is down, the board "
                "cannot clear its fault until it is back (reconnecting)",
            )
        return _ok(State.IDLE, BoardAction.RESET_FAULT, "ok: fault reset, IDLE (disarmed)")
    if command is Command.DISARM:
        return _same(s, "FAULT: already disarmed")
    return _refuse(s, f"FAULT latched ({latched}): reset-fault first")


def _arm(s: Situation) -> Verdict:
    if s.state is State.IDLE:
        if s.y_mm is not None and s.limits_mm is not None:
            lo, hi = s.limits_mm
            if not lo <= s.y_mm <= hi:
                return _refuse(
                    s,
                    f"y = {s.y_mm:.3f} mm is outside the soft limits "
                    f"[{lo:g}, {hi:g}] mm: arming would fault at once",
                )
        return _ok(State.HOLDING, BoardAction.ARM, "ok: armed, HOLDING")
    return _same(s, f"already armed ({s.state.name})")


def _hold(s: Situation) -> Verdict:
    if s.state is State.RUNNING:
        return _ok(State.HOLDING, note=f"ok: experiment {s.experiment} ended, HOLDING")
    if s.state is State.HOLDING:
        return _same(s, "already HOLDING")
    return _refuse(s, f"{s.state.name}: not armed (arm first)")


def _start(s: Situation) -> Verdict:
    if s.state is State.HOLDING:
        return _ok(State.RUNNING)
    if s.state is State.RUNNING:
        return _refuse(s, f"experiment {s.experiment} is RUNNING: stop it first")
    return _refuse(s, f"{s.state.name}: not armed (arm first)")


def _stop(s: Situation) -> Verdict:
    if s.state is State.RUNNING:
        # The experiment's `then` decides HOLDING or IDLE (the caller knows it).
        return _ok(State.HOLDING, note=f"ok: experiment {s.experiment} stopped")
    return _refuse(s, f"no experiment running ({s.state.name})")


def _disarm(s: Situation) -> Verdict:
    if s.state in (State.HOLDING, State.RUNNING):
        return _ok(State.IDLE, BoardAction.DISARM, "ok: disarmed, IDLE")
    return _same(s, f"already disarmed ({s.state.name})")


def _reference(s: Situation) -> Verdict:
    if s.state is State.RUNNING:
        return _same(s, "RUNNING")
    return _refuse(
        s, f"no experiment running ({s.state.name}): a reference belongs to an experiment"
    )


_HANDLERS = {
    Command.ARM: _arm,
    Command.HOLD: _hold,
    Command.START: _start,
    Command.STOP: _stop,
    Command.DISARM: _disarm,
    Command.REFERENCE: _reference,
}


def check_transition(old: State, new: State) -> None:
    """Raise if `old` -> `new` is not a legal change (a programming error, not an input)."""
    if old is not new and (old, new) not in TRANSITIONS:
        raise RuntimeError(f"illegal lifecycle transition {old.name} -> {new.name}")
