"""The board's session rules (PROTOCOL.md §9.1): one owner session commands the board; others
are refused while it is alive; a take-over only by HELLO, after the owner's timeout or by force;
two different commands for one period latch CONFLICTING_COMMANDER. Pure: time is passed in."""

from __future__ import annotations

from sim_helpers import MS, S, armed_board, identified_board, make_board, only_sample, samples

from firmware_protocol.messages import (
    HEARTBEAT_PERIOD_MS,
    PROTOCOL_VERSION,
    SESSION_TIMEOUT_MS,
    BoardHeartbeat,
    BoardMessage,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    FaultCode,
    Hello,
    HostHeartbeat,
    HostState,
    Identify,
    Session,
    SessionResult,
    Sync,
    ValveCmd,
)
from sim_target.board import VirtualBoard

OTHER = 0x1234  # a second host's session
TIMEOUT_US = SESSION_TIMEOUT_MS * MS


def commanding(board: VirtualBoard, seq: int, dac: int, t_us: int, session: int = S) -> None:
    board.handle(Sync(seq, session), t_us)
    board.handle(ValveCmd(seq, dac, session), t_us)


def session_of(out: list[BoardMessage]) -> Session:
    (answer,) = [m for m in out if isinstance(m, Session)]
    return answer


def faults(out: list[BoardMessage]) -> list[Fault]:
    return [m for m in out if isinstance(m, Fault)]


# ---- HELLO of a second host ------------------------------------------------------------


def test_a_second_hosts_hello_is_refused_naming_the_owner_without_disarming() -> None:
    board = armed_board()
    commanding(board, 0, 800, 10 * MS)
    volts = board.valve_volts
    assert volts != 0.0
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), 20 * MS)
    assert isinstance(out[0], Identify)  # the version exchange is always answered
    assert session_of(out) == Session(
        SessionResult.REFUSED_IN_USE, BoardState.ARMED, OTHER, owner=S, previous=S
    )
    assert board.state == BoardState.ARMED and board.owner == S
    assert board.valve_volts == volts  # not disarmed, not nulled: the owner's run goes on
    commanding(board, 1, 900, 30 * MS)  # and the owner still commands it
    assert board.valve_volts == board.cal.dac_to_volts(900)


def test_other_sessions_frames_are_refused_while_the_owner_is_alive() -> None:
    board = armed_board()
    commanding(board, 0, 800, 0)
    volts = board.valve_volts
    assert board.handle(Sync(1, OTHER), 1 * MS) == []  # no latch, no SAMPLE
    assert board.handle(ValveCmd(0, -2047, OTHER), 1 * MS) == []
    assert board.valve_volts == volts
    for cmd in (Command.DISARM, Command.ARM, Command.RESET_FAULT, Command.RELEASE):
        assert board.handle(CommandMsg(cmd, OTHER), 2 * MS) == [
            CommandAck(cmd, CommandResult.REFUSED_NOT_OWNER, BoardState.ARMED, OTHER)
        ]
    assert board.state == BoardState.ARMED and board.owner == S
    assert board.valve_volts == volts
    assert board.foreign_frames == 6
    # The owner's period is untouched: its next command for seq 0 is still the valid one.
    board.handle(ValveCmd(0, 800, S), 3 * MS)
    assert board.fault == FaultCode.NONE


def test_a_foreign_valve_cmd_is_not_range_checked_and_latches_nothing() -> None:
    """A frame of another session is ignored entirely: no PROTOCOL fault from it."""
    board = armed_board()
    board.handle(Sync(0, S), 0)
    board.handle(ValveCmd(0, 32767, OTHER), 0)  # far beyond a 12-bit DAC
    assert board.fault == FaultCode.NONE and board.state == BoardState.ARMED


def test_a_foreign_valve_cmd_does_not_feed_the_watchdog() -> None:
    board = armed_board()
    board.handle(Sync(0, S), 0)
    t = 0
    for k in range(40):  # 400 ms of foreign commands, more than the 300 ms timeout
        t = k * 10 * MS
        board.handle(ValveCmd(0, 100, OTHER), t)
    board.tick(t)
    assert board.fault == FaultCode.WATCHDOG


# ---- take-over ---------------------------------------------------------------------------


def test_take_over_after_the_owners_session_timed_out_and_not_before() -> None:
    board = identified_board()  # the owner's last frame: its HELLO at t = 0
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), TIMEOUT_US)
    assert session_of(out).result == SessionResult.REFUSED_IN_USE  # alive up to the timeout
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), TIMEOUT_US + 1)
    assert session_of(out) == Session(
        SessionResult.TAKEN_OVER_TIMEOUT, BoardState.IDLE, OTHER, owner=OTHER, previous=S
    )
    assert board.owner == OTHER
    # The old owner is refused now.
    assert board.handle(CommandMsg(Command.ARM, S), TIMEOUT_US + 2)[0].result == (
        CommandResult.REFUSED_NOT_OWNER
    )


def test_any_frame_of_the_owner_keeps_its_session_alive_others_do_not() -> None:
    board = identified_board()
    period_us = HEARTBEAT_PERIOD_MS * MS
    t = 0
    for k in range(1, 9):  # 4 s of owner heartbeats, and another host's heartbeats in between
        t = k * period_us
        board.handle(HostHeartbeat(HostState.IDLE, k, S), t)
        board.handle(HostHeartbeat(HostState.IDLE, k, OTHER), t + period_us // 2)
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), t + TIMEOUT_US)
    assert session_of(out).result == SessionResult.REFUSED_IN_USE
    # The other host's heartbeats did not keep anyone alive: the owner's stop, it times out.
    board.handle(HostHeartbeat(HostState.IDLE, 99, OTHER), t + TIMEOUT_US + 2)
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), t + TIMEOUT_US + 3)
    assert session_of(out).result == SessionResult.TAKEN_OVER_TIMEOUT


def test_a_forced_take_over_is_reported_and_disarms_the_board() -> None:
    board = armed_board()
    commanding(board, 0, 800, 0)
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER, force=True), 5 * MS)
    assert session_of(out) == Session(
        SessionResult.TAKEN_OVER_FORCED, BoardState.IDLE, OTHER, owner=OTHER, previous=S
    )
    assert board.state == BoardState.IDLE and board.valve_volts == 0.0
    beat = next(m for m in board.tick(10**9) if isinstance(m, BoardHeartbeat))
    assert beat.owner == OTHER
    board.handle(ValveCmd(0, 800, S), 6 * MS)  # the old owner's commands do nothing now
    assert board.valve_volts == 0.0


def test_the_owners_own_hello_resumes_and_force_changes_nothing_for_it() -> None:
    board = identified_board()
    out = board.handle(Hello(PROTOCOL_VERSION, S, force=True), 1 * MS)
    assert session_of(out) == Session(SessionResult.RESUMED, BoardState.IDLE, S, S, S)


def test_a_version_query_hello_changes_nothing() -> None:
    board = armed_board()
    commanding(board, 0, 800, 0)
    out = board.handle(Hello(PROTOCOL_VERSION, 0), 1 * MS)
    assert len(out) == 1 and isinstance(out[0], Identify)
    assert board.state == BoardState.ARMED and board.owner == S and board.valve_volts != 0.0


# ---- no owner ------------------------------------------------------------------------------


def test_release_frees_the_board_for_the_next_host_at_once() -> None:
    board = armed_board()
    commanding(board, 0, 800, 0)
    assert board.handle(CommandMsg(Command.RELEASE, S), 1 * MS) == [
        CommandAck(Command.RELEASE, CommandResult.OK, BoardState.IDLE, S)
    ]
    assert board.owner == 0 and board.valve_volts == 0.0
    # Without an owner nobody can arm or command it ...
    ack = board.handle(CommandMsg(Command.ARM, S), 2 * MS)
    assert ack == [CommandAck(Command.ARM, CommandResult.REFUSED_NOT_OWNER, BoardState.IDLE, S)]
    board.handle(Sync(1, OTHER), 3 * MS)
    board.handle(ValveCmd(1, 800, OTHER), 3 * MS)
    assert board.valve_volts == 0.0 and board.state == BoardState.IDLE
    # ... and the next host gets it at once, no session timeout to wait for.
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), 4 * MS)
    assert session_of(out) == Session(SessionResult.ACCEPTED, BoardState.IDLE, OTHER, OTHER, 0)


def test_sync_of_any_session_is_answered_while_nobody_owns_the_board() -> None:
    board = make_board()
    board.tick(0)
    assert only_sample(board.handle(Sync(7, OTHER), 1 * MS)).seq == 7
    assert only_sample(board.handle(Sync(8, S), 2 * MS)).seq == 8


def test_a_board_reset_forgets_the_owner() -> None:
    from sim_target.faults import BoardReset

    board = identified_board()
    board.inject(BoardReset(kind="board_reset"), 1 * MS)
    assert board.owner == 0 and board.state == BoardState.BOOT
    out = board.handle(Hello(PROTOCOL_VERSION, OTHER), 2 * MS)  # the owner was alive: no matter
    assert session_of(out).result == SessionResult.ACCEPTED


def test_heartbeats_carry_the_owner() -> None:
    board = make_board()
    (boot,) = board.tick(0)
    assert isinstance(boot, BoardHeartbeat) and boot.owner == 0
    board.handle(Hello(PROTOCOL_VERSION, S), 1 * MS)
    beat = next(m for m in board.tick(HEARTBEAT_PERIOD_MS * MS) if isinstance(m, BoardHeartbeat))
    assert beat.owner == S and beat.state == BoardState.IDLE


# ---- one command per period ------------------------------------------------------------


def test_two_different_commands_for_one_seq_latch_conflicting_commander() -> None:
    board = armed_board()
    commanding(board, 4, 800, 0)
    out = board.handle(ValveCmd(4, -2047, S), 1 * MS)  # same session: a forger copying it
    assert faults(out) == [Fault(FaultCode.CONFLICTING_COMMANDER, (-2047) & 0xFFFF, 1000)]
    assert board.state == BoardState.FAULT and board.valve_volts == 0.0
    assert board.fault_info == (-2047) & 0xFFFF


def test_a_repeat_or_a_null_for_the_same_seq_is_no_conflict() -> None:
    board = armed_board()
    commanding(board, 4, 800, 0)
    board.handle(ValveCmd(4, 800, S), 1 * MS)  # a repeat
    assert board.fault == FaultCode.NONE and board.valve_volts == board.cal.dac_to_volts(800)
    board.handle(ValveCmd(4, 0, S), 2 * MS)  # the host nulls the valve in the same period
    assert board.fault == FaultCode.NONE and board.valve_volts == 0.0
    board.handle(ValveCmd(4, 0, S), 3 * MS)
    assert board.fault == FaultCode.NONE
    # After the null, a non-null value for the same seq conflicts with it.
    out = board.handle(ValveCmd(4, 800, S), 4 * MS)
    assert [f.code for f in faults(out)] == [FaultCode.CONFLICTING_COMMANDER]
    assert board.valve_volts == 0.0


def test_each_period_starts_without_a_command() -> None:
    board = armed_board()
    for k in range(5):
        commanding(board, k, 100 * (k + 1), k * 10 * MS)
    assert board.fault == FaultCode.NONE
    assert board.valve_volts == board.cal.dac_to_volts(500)


def test_conflicting_commander_latches_while_idle_too() -> None:
    """Two commanders are wrong in any state (the board just is not armed to feel it)."""
    board = identified_board()
    samples(board.handle(Sync(0, S), 0))
    board.handle(ValveCmd(0, 300, S), 0)
    board.handle(ValveCmd(0, 301, S), 0)
    assert board.state == BoardState.FAULT and board.fault == FaultCode.CONFLICTING_COMMANDER
