"""The virtual board's firmware behaviour, message by message (pure: time is passed in)."""

from __future__ import annotations

import pytest
from sim_helpers import MS, S, armed_board, identified_board, make_board, only_sample, samples

from firmware_protocol.messages import (
    HEARTBEAT_PERIOD_MS,
    PROTOCOL_VERSION,
    BoardHeartbeat,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    FaultCode,
    Hello,
    Identify,
    Session,
    SessionResult,
    Status,
    Sync,
    ValveCmd,
)

# ---- identification and state machine -------------------------------------------------


def test_board_powers_on_in_boot_and_sends_a_boot_heartbeat_at_once() -> None:
    """Like a CANopen boot-up message: the first heartbeat goes out at power-on, in BOOT."""
    board = make_board(start_us=5 * MS)
    out = board.tick(5 * MS)
    assert out == [BoardHeartbeat(BoardState.BOOT, Status.NONE, 0, owner=0)]


def test_heartbeat_every_period_with_an_incrementing_counter() -> None:
    board = make_board()
    period_us = HEARTBEAT_PERIOD_MS * MS
    beats = []
    for t in range(0, 3 * period_us + 1, 10 * MS):
        beats += [m for m in board.tick(t) if isinstance(m, BoardHeartbeat)]
    assert [b.counter for b in beats] == [0, 1, 2, 3]
    assert board.next_deadline_us() == 4 * period_us


def test_hello_is_answered_with_identify_and_leaves_boot() -> None:
    board = make_board(board_id=0x1234, firmware_version="2.3.4", command_timeout_ms=250)
    out = board.handle(Hello(PROTOCOL_VERSION, 99), 0)
    assert out == [
        Identify(PROTOCOL_VERSION, 0x1234, 2, 3, 4, 250),
        Session(SessionResult.ACCEPTED, BoardState.IDLE, 99, owner=99, previous=0),
    ]
    assert board.state == BoardState.IDLE and board.owner == 99


def test_hello_with_another_protocol_version_is_answered_but_not_identified() -> None:
    """The host gets the board's version (to refuse with a clear error); ARM stays refused."""
    board = make_board()
    out = board.handle(Hello(PROTOCOL_VERSION + 1, S), 0)
    assert out == [Identify(PROTOCOL_VERSION, 1, 1, 0, 0, 300)]
    assert board.state == BoardState.BOOT
    ack = board.handle(CommandMsg(Command.ARM, S), 0)
    assert ack == [
        CommandAck(Command.ARM, CommandResult.REFUSED_NOT_IDENTIFIED, BoardState.BOOT, S)
    ]


def test_a_board_configured_with_another_protocol_version_reports_it() -> None:
    board = make_board(protocol_version=PROTOCOL_VERSION + 1)
    (ident,) = board.handle(Hello(PROTOCOL_VERSION, S), 0)
    assert isinstance(ident, Identify) and ident.protocol_version == PROTOCOL_VERSION + 1
    assert board.state == BoardState.BOOT


def test_arm_before_hello_is_refused_not_identified() -> None:
    board = make_board()
    out = board.handle(CommandMsg(Command.ARM, S), 0)
    assert out == [
        CommandAck(Command.ARM, CommandResult.REFUSED_NOT_IDENTIFIED, BoardState.BOOT, S)
    ]
    assert board.valve_volts == 0.0


def test_arm_and_disarm_are_acknowledged_with_the_new_state() -> None:
    board = identified_board()
    assert board.handle(CommandMsg(Command.ARM, S), 0) == [
        CommandAck(Command.ARM, CommandResult.OK, BoardState.ARMED, S)
    ]
    assert board.handle(CommandMsg(Command.DISARM, S), 0) == [
        CommandAck(Command.DISARM, CommandResult.OK, BoardState.IDLE, S)
    ]


def test_the_owners_hello_while_armed_restarts_its_session_unarmed() -> None:
    board = armed_board()
    board.handle(Sync(0, S), 0)
    board.handle(ValveCmd(0, 500, S), 0)
    assert board.valve_volts != 0.0
    out = board.handle(Hello(PROTOCOL_VERSION, S), 1 * MS)
    assert out[1] == Session(SessionResult.RESUMED, BoardState.IDLE, S, owner=S, previous=S)
    assert board.state == BoardState.IDLE
    assert board.valve_volts == 0.0


# ---- valve ----------------------------------------------------------------------------


def test_valve_is_null_when_not_armed_even_with_valid_commands() -> None:
    board = identified_board()
    board.handle(Sync(3, S), 0)
    board.handle(ValveCmd(3, 1000, S), 0)
    assert board.valve_volts == 0.0


def test_valve_follows_a_valid_command_while_armed_in_dac_volts() -> None:
    board = armed_board()
    assert board.valve_volts == 0.0  # ARM starts from null
    board.handle(Sync(3, S), 0)
    board.handle(ValveCmd(3, 1000, S), 0)
    assert board.valve_volts == pytest.approx(1000 * 10.0 / 2047)


def test_valve_command_with_a_stale_seq_is_ignored() -> None:
    board = armed_board()
    board.handle(Sync(4, S), 0)
    board.handle(ValveCmd(3, 1000, S), 0)
    assert board.valve_volts == 0.0
    assert board.stale_cmds == 1


def test_valve_command_beyond_the_dac_range_latches_a_protocol_fault() -> None:
    board = armed_board()
    board.handle(Sync(0, S), 0)
    out = board.handle(ValveCmd(0, 2048, S), 0)  # 12-bit DAC: +-2047
    assert out == [Fault(FaultCode.PROTOCOL, 2048, 0)]
    assert board.state == BoardState.FAULT and board.valve_volts == 0.0


# ---- watchdog -------------------------------------------------------------------------


def test_watchdog_trips_after_the_timeout_without_a_valid_command() -> None:
    board = armed_board(command_timeout_ms=300)
    board.handle(Sync(0, S), 0)
    board.handle(ValveCmd(0, 800, S), 10 * MS)
    assert board.tick(310 * MS) == []  # exactly the timeout: not yet "longer than"
    out = board.tick(310 * MS + 1)
    faults = [m for m in out if isinstance(m, Fault)]
    assert [f.code for f in faults] == [FaultCode.WATCHDOG]
    assert board.state == BoardState.FAULT
    assert board.valve_volts == 0.0
    sample = only_sample(board.handle(Sync(1, S), 320 * MS))
    assert sample.fault == FaultCode.WATCHDOG
    assert Status.FAULT_LATCHED in sample.status and Status.WATCHDOG_TRIPPED in sample.status
    assert Status.ARMED not in sample.status


def test_watchdog_deadline_is_announced_for_the_event_loop() -> None:
    board = armed_board(command_timeout_ms=300)
    board.tick(0)
    assert board.next_deadline_us() == 300 * MS + 1


def test_stale_commands_do_not_feed_the_watchdog() -> None:
    board = armed_board(command_timeout_ms=300)
    for k in range(1, 5):  # every 100 ms a SYNC, every command one seq behind
        board.handle(Sync(k, S), k * 100 * MS)
        board.handle(ValveCmd(k - 1, 100, S), k * 100 * MS + 1)
    assert board.fault == FaultCode.WATCHDOG


def test_watchdog_latches_until_reset_fault_and_arm_is_refused_meanwhile() -> None:
    board = armed_board()
    board.tick(400 * MS)
    assert board.fault == FaultCode.WATCHDOG
    ack = board.handle(CommandMsg(Command.ARM, S), 401 * MS)
    assert ack == [
        CommandAck(Command.ARM, CommandResult.REFUSED_FAULT_LATCHED, BoardState.FAULT, S)
    ]
    board.handle(CommandMsg(Command.DISARM, S), 402 * MS)
    assert board.fault == FaultCode.WATCHDOG  # DISARM does not clear a latch
    out = board.handle(CommandMsg(Command.RESET_FAULT, S), 403 * MS)
    assert out == [
        Fault(FaultCode.NONE, 0, 403 * MS),
        CommandAck(Command.RESET_FAULT, CommandResult.OK, BoardState.IDLE, S),
    ]
    assert board.handle(CommandMsg(Command.ARM, S), 404 * MS)[0].result == CommandResult.OK  # type: ignore[union-attr]


def test_lockstep_watchdog_runs_on_wall_time_not_on_syncs() -> None:
    """Many SYNCs in no wall time do not trip it; a dead host (wall time passing) does."""
    board = armed_board(timing="lockstep")
    for k in range(50):
        board.handle(Sync(k, S), 0)
        board.handle(ValveCmd(k, 10, S), 0)
    assert board.state == BoardState.ARMED
    board.tick(301 * MS)
    assert board.fault == FaultCode.WATCHDOG


def test_cmd_missed_flags_a_period_that_ended_without_a_valid_command() -> None:
    board = armed_board()
    board.handle(Sync(0, S), 0)
    board.handle(ValveCmd(0, 10, S), 1 * MS)
    s1 = only_sample(board.handle(Sync(1, S), 100 * MS))
    assert Status.CMD_MISSED not in s1.status
    s2 = only_sample(board.handle(Sync(2, S), 200 * MS))  # period 1 had no command
    assert Status.CMD_MISSED in s2.status


# ---- sampling -------------------------------------------------------------------------


def test_sample_answers_the_sync_seq_with_the_board_clock_at_the_latch() -> None:
    board = make_board(start_us=1_000)
    sample = only_sample(board.handle(Sync(77, S), 1_000 + 123_456))
    assert sample.seq == 77
    assert sample.board_time_us == 123_456


def test_board_clock_wraps_at_32_bits() -> None:
    board = make_board(start_us=0, timing="realtime")
    sample = only_sample(board.handle(Sync(1, S), 2**32 + 5))
    assert sample.board_time_us == 5


@pytest.mark.parametrize(
    ("y0_mm", "count"),
    [(10.004, 1000), (10.006, 1001), (0.0, 0), (10.0, 1000)],
)
def test_encoder_count_is_the_position_quantised_to_the_resolution(
    y0_mm: float, count: int
) -> None:
    board = make_board(y0_mm=y0_mm, calibration={"encoder_mm_per_count": 0.01})
    assert only_sample(board.handle(Sync(0, S), 0)).encoder_count == count


def test_encoder_zero_count_offsets_the_counter() -> None:
    board = make_board(y0_mm=1.0, calibration={"encoder_zero_count": -500})
    assert only_sample(board.handle(Sync(0, S), 0)).encoder_count == 1000 - 500


def test_pressures_are_adc_counts_of_the_plant_pressure_with_offset() -> None:
    quiet = {"a": {"noise_bar": 0.0}, "b": {"noise_bar": 0.0, "offset_bar": 10.0}}
    board = make_board(transducers=quiet)
    out = board.plant_outputs
    sample = only_sample(board.handle(Sync(0, S), 0))
    assert sample.p_a_raw == board.cal.bar_to_adc(out.p_a_bar)
    assert sample.p_b_raw == board.cal.bar_to_adc(out.p_b_bar + 10.0)


def test_pressure_noise_is_gaussian_with_the_configured_deviation() -> None:
    board = make_board(transducers={"a": {"noise_bar": 2.0}}, timing="lockstep")
    raws = [only_sample(board.handle(Sync(k % 256, S), 0)).p_a_raw for k in range(400)]
    bars = [board.cal.adc_to_bar(r) for r in raws]
    mean = sum(bars) / len(bars)
    sd = (sum((b - mean) ** 2 for b in bars) / (len(bars) - 1)) ** 0.5
    assert 1.6 < sd < 2.4
    assert mean == pytest.approx(board.plant_outputs.p_a_bar, abs=0.5)


def test_adc_saturates_at_zero_without_a_fault() -> None:
    board = make_board(transducers={"a": {"noise_bar": 0.0, "offset_bar": -200.0}})
    sample = only_sample(board.handle(Sync(0, S), 0))
    assert sample.p_a_raw == 0 and sample.fault == FaultCode.NONE


def test_adc_at_full_scale_latches_an_adc_fault_naming_the_channel() -> None:
    board = identified_board(
        transducers={"b": {"noise_bar": 0.0, "offset_bar": 400.0}}, over_pressure_bar=250.0
    )
    out = board.handle(Sync(0, S), 0)
    sample = only_sample(out)
    assert sample.p_b_raw == 4095
    assert sample.fault == FaultCode.ADC
    assert [(m.code, m.info) for m in out if isinstance(m, Fault)] == [(FaultCode.ADC, 1)]
    # The cause persists: RESET_FAULT is refused.
    ack = board.handle(CommandMsg(Command.RESET_FAULT, S), 1)
    assert ack == [
        CommandAck(Command.RESET_FAULT, CommandResult.REFUSED_BAD_STATE, BoardState.FAULT, S)
    ]


def test_over_pressure_latches_and_reset_is_refused_while_it_persists() -> None:
    board = identified_board(over_pressure_bar=5.0, transducers={"a": {"noise_bar": 0.0}})
    assert board.plant_outputs.p_a_bar > 5.0  # the table1 plant rests at half supply
    out = board.handle(Sync(0, S), 0)
    faults = [m for m in out if isinstance(m, Fault)]
    assert [f.code for f in faults] == [FaultCode.OVER_PRESSURE]
    assert board.state == BoardState.FAULT
    ack = board.handle(CommandMsg(Command.RESET_FAULT, S), 1)
    assert ack[0].result == CommandResult.REFUSED_BAD_STATE  # type: ignore[union-attr]


def test_end_limit_closing_while_armed_latches_and_nulls_the_valve() -> None:
    """Drive the table1 plant from near the extended end into its end-limit switch."""
    board = armed_board(y0_mm=195.0)
    stroke = board.plant.stroke_mm
    assert not board.plant_outputs.limit_extended
    fault = None
    for k in range(100):
        out = board.handle(Sync(k, S), k * 100 * MS)
        board.handle(ValveCmd(k, 2047, S), k * 100 * MS + 1)
        found = [m for m in out if isinstance(m, Fault)]
        if found:
            fault = found[0]
            break
    assert fault is not None and fault.code == FaultCode.END_LIMIT and fault.info == 1
    assert board.valve_volts == 0.0
    assert board.plant_outputs.y_mm > stroke - 5.0
    sample = only_sample(board.handle(Sync(200, S), 20_000 * MS))
    assert Status.LIMIT_EXTENDED in sample.status


def test_arming_while_resting_on_an_end_limit_is_allowed_and_does_not_trip() -> None:
    board = armed_board(y0_mm=0.0)
    sample = only_sample(board.handle(Sync(0, S), 0))
    assert Status.LIMIT_RETRACTED in sample.status
    assert board.state == BoardState.ARMED


# ---- timing modes ---------------------------------------------------------------------


def test_realtime_discrete_plant_advances_in_whole_periods_of_wall_time() -> None:
    board = make_board(timing="realtime")
    board.tick(250 * MS)
    assert board.plant_time_us == 200 * MS
    board.tick(300 * MS)
    assert board.plant_time_us == 300 * MS


def test_realtime_plant_moves_between_syncs_with_the_held_command() -> None:
    board = armed_board(timing="realtime", transducers={"a": {"noise_bar": 0}})
    board.handle(Sync(0, S), 0)
    board.handle(ValveCmd(0, 1500, S), 0)
    c1 = only_sample(board.handle(Sync(1, S), 1000 * MS)).encoder_count
    board.handle(ValveCmd(1, 1500, S), 1000 * MS)
    board.tick(1500 * MS)
    c2 = only_sample(board.handle(Sync(2, S), 2000 * MS)).encoder_count
    assert c2 > c1 > 50_000


def test_realtime_continuous_plant_is_advanced_exactly_to_the_event_time() -> None:
    board = make_board(timing="realtime", plant={"name": "hydraulic", "mass": "15kg"})
    board.tick(12_345)
    assert board.plant_time_us == 12_345


def test_lockstep_advances_one_sample_period_per_sync_and_clocks_plant_time() -> None:
    board = make_board(timing="lockstep")
    times = [only_sample(board.handle(Sync(k, S), 0)).board_time_us for k in range(4)]
    assert times == [0, 100_000, 200_000, 300_000]
    assert board.plant_time_us == 300 * MS


def test_lockstep_advances_one_period_per_sync_whatever_its_seq() -> None:
    """A host that skipped deadlines after an overrun (its seq, like its reference, moved on
    by the periods it slept through) or a SYNC lost on the wire: lockstep plant time counts
    SYNCs, not the host's cycles, so a host stall never runs the plant open loop."""
    board = make_board(timing="lockstep")
    seqs = [0, 1, 4, 4, 254, 2]  # +1, +3, repeated, +250, +4 across the wrap
    times = [only_sample(board.handle(Sync(k, S), 0)).board_time_us for k in seqs]
    assert times == [0, 100_000, 200_000, 300_000, 400_000, 500_000]


def test_lockstep_plant_waits_while_the_host_reconnects() -> None:
    """HELLO starts a new session: its first SYNC does not advance the plant, whatever its seq
    (the seq numbers of two sessions say nothing about the time between them)."""
    board = make_board(timing="lockstep")
    for k in range(3):
        board.handle(Sync(k, S), 0)
    assert board.plant_time_us == 200 * MS
    board.handle(Hello(PROTOCOL_VERSION, S), 0)
    assert only_sample(board.handle(Sync(77, S), 0)).board_time_us == 200_000
    assert only_sample(board.handle(Sync(78, S), 0)).board_time_us == 300_000


def _lockstep_run(seed: int, plant: str, wall_jitter: bool) -> list[tuple[int, ...]]:
    board = armed_board(timing="lockstep", rng_seed=seed, plant={"name": plant, "mass": "15kg"})
    rows: list[tuple[int, ...]] = []
    for k in range(60):
        now = k * (37 if wall_jitter else 100) * MS // 10
        s = only_sample(board.handle(Sync(k % 256, S), now))
        rows.append((s.seq, s.encoder_count, s.p_a_raw, s.p_b_raw, s.board_time_us, s.status))
        board.handle(ValveCmd(k % 256, 600 if (k // 20) % 2 == 0 else -600, S), now)
    return rows


@pytest.mark.parametrize("plant", ["table1", "hydraulic"])
def test_lockstep_is_deterministic_for_identical_command_sequences(plant: str) -> None:
    """Same commands and seed -> bit-identical samples, however fast the host runs."""
    first = _lockstep_run(3, plant, wall_jitter=False)
    again = _lockstep_run(3, plant, wall_jitter=True)
    assert first == again
    assert len({row[1] for row in first}) > 10  # it really moved
    other_seed = _lockstep_run(4, plant, wall_jitter=False)
    assert [r[2:4] for r in other_seed] != [r[2:4] for r in first]  # the noise is seeded


def test_samples_helper_sees_no_sample_without_sync() -> None:
    board = identified_board()
    assert samples(board.tick(10 * MS)) == []


def test_cmd_missed_is_only_reported_while_armed() -> None:
    board = armed_board()
    board.handle(Sync(0, S), 0)
    assert Status.CMD_MISSED in only_sample(board.handle(Sync(1, S), 100 * MS)).status
    board.handle(CommandMsg(Command.DISARM, S), 150 * MS)
    (beat,) = [m for m in board.tick(500 * MS) if isinstance(m, BoardHeartbeat)]
    assert Status.CMD_MISSED not in beat.status


def test_realtime_discrete_plant_steps_half_a_period_after_the_sync() -> None:
    """The step grid follows the host's SYNC phase: a command sent just after SYNC k drives
    the step that SYNC k+1 sees, even when power-on was just before a period boundary."""
    board = armed_board(timing="realtime", start_us=0)
    y0 = board.plant_outputs.y_mm
    board.handle(Sync(0, S), 99_500)  # an unaligned grid would step at 100 ms, before the command
    board.handle(ValveCmd(0, 2000, S), 100_500)
    board.tick(149_000)
    assert board.plant_outputs.y_mm == y0  # not stepped yet
    moved = only_sample(board.handle(Sync(1, S), 199_500))
    assert moved.encoder_count > board.cal.mm_to_counts(y0)
