"""The lifecycle state machine (hydrod.lifecycle.decide): every command in every state."""

from __future__ import annotations

import pytest

from hydrod.lifecycle import (
    TRANSITIONS,
    BoardAction,
    Command,
    LatchedFault,
    Situation,
    State,
    check_transition,
    decide,
)

FAULT = LatchedFault("SOFT_LIMIT", 1234, "y = 196.2 mm outside the soft limits")


def situation(state: State, **kw: object) -> Situation:
    if state is State.FAULT:
        kw.setdefault("fault", FAULT)
    if state is State.RUNNING:
        kw.setdefault("experiment", "sweep")
    return Situation(state, **kw)  # type: ignore[arg-type]


# (state, command) -> (accepted, state after, board action, noop)
TABLE = {
    (State.IDLE, Command.ARM): (True, State.HOLDING, BoardAction.ARM, False),
    (State.IDLE, Command.HOLD): (False, State.IDLE, BoardAction.NONE, False),
    (State.IDLE, Command.START): (False, State.IDLE, BoardAction.NONE, False),
    (State.IDLE, Command.STOP): (False, State.IDLE, BoardAction.NONE, False),
    (State.IDLE, Command.DISARM): (True, State.IDLE, BoardAction.NONE, True),
    (State.IDLE, Command.RESET_FAULT): (False, State.IDLE, BoardAction.NONE, False),
    (State.IDLE, Command.REFERENCE): (False, State.IDLE, BoardAction.NONE, False),
    (State.HOLDING, Command.ARM): (True, State.HOLDING, BoardAction.NONE, True),
    (State.HOLDING, Command.HOLD): (True, State.HOLDING, BoardAction.NONE, True),
    (State.HOLDING, Command.START): (True, State.RUNNING, BoardAction.NONE, False),
    (State.HOLDING, Command.STOP): (False, State.HOLDING, BoardAction.NONE, False),
    (State.HOLDING, Command.DISARM): (True, State.IDLE, BoardAction.DISARM, False),
    (State.HOLDING, Command.RESET_FAULT): (False, State.HOLDING, BoardAction.NONE, False),
    (State.HOLDING, Command.REFERENCE): (False, State.HOLDING, BoardAction.NONE, False),
    (State.RUNNING, Command.ARM): (True, State.RUNNING, BoardAction.NONE, True),
    (State.RUNNING, Command.HOLD): (True, State.HOLDING, BoardAction.NONE, False),
    (State.RUNNING, Command.START): (False, State.RUNNING, BoardAction.NONE, False),
    (State.RUNNING, Command.STOP): (True, State.HOLDING, BoardAction.NONE, False),
    (State.RUNNING, Command.DISARM): (True, State.IDLE, BoardAction.DISARM, False),
    (State.RUNNING, Command.RESET_FAULT): (False, State.RUNNING, BoardAction.NONE, False),
    (State.RUNNING, Command.REFERENCE): (True, State.RUNNING, BoardAction.NONE, True),
    (State.FAULT, Command.ARM): (False, State.FAULT, BoardAction.NONE, False),
    (State.FAULT, Command.HOLD): (False, State.FAULT, BoardAction.NONE, False),
    (State.FAULT, Command.START): (False, State.FAULT, BoardAction.NONE, False),
    (State.FAULT, Command.STOP): (False, State.FAULT, BoardAction.NONE, False),
    (State.FAULT, Command.DISARM): (True, State.FAULT, BoardAction.NONE, True),
    (State.FAULT, Command.RESET_FAULT): (True, State.IDLE, BoardAction.RESET_FAULT, False),
    (State.FAULT, Command.REFERENCE): (False, State.FAULT, BoardAction.NONE, False),
}


@pytest.mark.parametrize(("state", "command"), sorted(TABLE, key=lambda k: (k[0], k[1].value)))
def test_each_command_in_each_state(state: State, command: Command) -> None:
    accepted, after, board, noop = TABLE[(state, command)]
    v = decide(situation(state), command)
    assert (v.accepted, v.state, v.board, v.noop) == (accepted, after, board, noop), v
    if not accepted:
        assert v.text.startswith("refused: ") and len(v.text) > len("refused: ") + 5
    if accepted and not noop:
        assert (state, after) in TRANSITIONS


@pytest.mark.parametrize("command", [Command.ARM, Command.HOLD, Command.START])
def test_a_latched_fault_refuses_motion_naming_reason_and_cycle(command: Command) -> None:
    v = decide(situation(State.FAULT), command)
    assert v.text == "refused: FAULT latched (SOFT_LIMIT at cycle 1234): reset-fault first"


def test_reset_fault_needs_the_link() -> None:
    v = decide(situation(State.FAULT, link_up=False), Command.RESET_FAULT)
    assert not v.accepted and "link is down" in v.reason


def test_arm_is_refused_outside_the_soft_limits() -> None:
    v = decide(Situation(State.IDLE, y_mm=196.5, limits_mm=(5.0, 195.0)), Command.ARM)
    assert not v.accepted
    assert v.text == (
        "refused: y = 196.500 mm is outside the soft limits [5, 195] mm: arming would fault at once"
    )
    assert decide(Situation(State.IDLE, y_mm=100.0, limits_mm=(5.0, 195.0)), Command.ARM).accepted


def test_start_while_running_names_the_running_experiment() -> None:
    v = decide(situation(State.RUNNING), Command.START)
    assert v.text == "refused: experiment sweep is RUNNING: stop it first"


@pytest.mark.parametrize("state", list(State))
def test_read_only_commands_are_always_answered_and_change_nothing(state: State) -> None:
    for command in (Command.STATUS, Command.WATCH, Command.EXPERIMENTS):
        v = decide(situation(state), command)
        assert v.accepted and v.noop and v.state is state


@pytest.mark.parametrize("state", [s for s in State if s is not State.STOPPING])
def test_mode_and_reload_are_accepted_in_every_state_but_stopping(state: State) -> None:
    for command in (Command.MODE, Command.RELOAD):
        v = decide(situation(state), command)
        assert v.accepted and v.board is BoardAction.NONE


def test_stopping_refuses_every_command_but_the_read_only_ones() -> None:
    for command in Command:
        v = decide(situation(State.STOPPING), command)
        assert v.accepted == command.read_only, command


def test_connecting_refuses_motion_until_the_board_is_identified() -> None:
    for command in (Command.ARM, Command.START, Command.HOLD, Command.STOP):
        v = decide(situation(State.CONNECTING), command)
        assert not v.accepted and "CONNECTING" in v.reason


def test_nothing_arms_but_arm() -> None:
    """After any (re)start the service is IDLE: only `arm` leads to a commanding state, and
    only `arm` sends ARM."""
    for state in State:
        for command in Command:
            v = decide(situation(state), command)
            if v.accepted and v.state.commanding and not state.commanding:
                assert command is Command.ARM, (state, command)
            if v.board is BoardAction.ARM:
                assert command is Command.ARM


def test_illegal_transitions_are_programming_errors() -> None:
    check_transition(State.IDLE, State.HOLDING)
    check_transition(State.FAULT, State.FAULT)
    with pytest.raises(RuntimeError, match="FAULT -> HOLDING"):
        check_transition(State.FAULT, State.HOLDING)
    with pytest.raises(RuntimeError, match="CONNECTING -> RUNNING"):
        check_transition(State.CONNECTING, State.RUNNING)
    assert all((s, State.STOPPING) in TRANSITIONS for s in State if s is not State.STOPPING)
