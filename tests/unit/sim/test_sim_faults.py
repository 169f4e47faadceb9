"""Every fault injection, observed at the message level (and on the wire for corruptions)."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import ValidationError
from sim_helpers import MS, S, make_config

from firmware_protocol import CanDecoder, StreamDecoder
from firmware_protocol.errors import CrcError, DecodeError
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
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
    Sample,
    Status,
    Sync,
    ValveCmd,
)
from sim_target.core import SimCore, parse_fault
from sim_target.faults import Outgoing
from sim_target.process import build_plant
from sim_target.wire import can_frames, serial_bytes


def make_core(serial: bool = False, **overrides: Any) -> SimCore:
    cfg = make_config(**overrides)
    core = SimCore(cfg, build_plant(cfg), start_us=0, serial=serial)
    core.tick(0)
    core.handle(Hello(PROTOCOL_VERSION, S), 0)
    core.due(0)
    return core


def inject(core: SimCore, now_us: int, **spec: Any) -> None:
    core.inject(parse_fault(spec), now_us)


def sync_round(core: SimCore, seq: int, now_us: int) -> list[Outgoing]:
    core.handle(Sync(seq, S), now_us)
    return core.due(now_us)


def sample_seqs(outs: list[Outgoing]) -> list[int]:
    return [o.msg.seq for o in outs if isinstance(o.msg, Sample)]


def msgs(outs: list[Outgoing]) -> list[BoardMessage]:
    return [o.msg for o in outs]


# ---- link faults ------------------------------------------------------------------------


def test_drop_replies_drops_exactly_the_next_n_samples() -> None:
    core = make_core()
    inject(core, 0, kind="drop_replies", count=2)
    seen = [s for k in range(5) for s in sample_seqs(sync_round(core, k, k * 100 * MS))]
    assert seen == [2, 3, 4]


def test_drop_replies_keeps_heartbeats_and_acks() -> None:
    core = make_core()
    inject(core, 0, kind="drop_replies", count=10)
    core.handle(CommandMsg(Command.ARM, S), 1)
    core.tick(600 * MS)
    out = msgs(core.due(600 * MS))
    assert any(isinstance(m, CommandAck) for m in out)
    assert any(isinstance(m, BoardHeartbeat) for m in out)


def test_delay_replies_holds_a_sample_for_the_delay_and_keeps_order() -> None:
    core = make_core()
    inject(core, 0, kind="delay_replies", delay_ms=40, count=1)
    assert sync_round(core, 0, 10 * MS) == []
    core.handle(CommandMsg(Command.ARM, S), 20 * MS)
    assert core.due(20 * MS) == []  # nothing overtakes the delayed reply
    assert core.next_deadline_us() == 50 * MS
    out = core.due(50 * MS)
    assert [type(o.msg) for o in out] == [Sample, CommandAck]
    assert sample_seqs(sync_round(core, 1, 100 * MS)) == [1]  # only one reply was delayed


def test_corrupt_replies_marks_the_next_sample_for_the_transport() -> None:
    can_core = make_core()
    inject(can_core, 0, kind="corrupt_replies", count=1, can_mode="seq_mismatch")
    (bad,) = sync_round(can_core, 0, 0)
    assert bad.corrupt == "can_seq_mismatch"
    assert sync_round(can_core, 1, 100 * MS)[0].corrupt == "none"
    serial_core = make_core(serial=True)
    inject(serial_core, 0, kind="corrupt_replies")
    assert sync_round(serial_core, 0, 0)[0].corrupt == "serial_crc"


def _sample() -> Sample:
    return Sample(5, -123456, 1000, 2000, 987654, Status.ARMED, FaultCode.NONE)


def test_corrupted_can_dlc_is_rejected_by_the_hosts_decoder() -> None:
    frames = can_frames(Outgoing(0, _sample(), "can_dlc"), node_id=4)
    decoder = CanDecoder(4, accept="board")
    with pytest.raises(DecodeError, match="DLC"):
        decoder.feed(frames[0])
    assert decoder.feed(frames[1]) is None  # the orphaned half never makes a sample


def test_corrupted_can_halves_never_combine() -> None:
    decoder = CanDecoder(4, accept="board")

    def feed_all(frames: list[Any]) -> list[Any]:
        results: list[Any] = []
        for frame in frames:
            try:
                results.append(decoder.feed(frame))
            except DecodeError as exc:  # the host is told the orphaned half was dropped
                results.append(type(exc).__name__)
        return results

    bad = can_frames(Outgoing(0, _sample(), "can_seq_mismatch"), node_id=4)
    assert [f.data[0] for f in bad] == [5, 6]
    assert Sample not in map(type, feed_all(bad))
    # A good sample afterwards still decodes (the orphan is reported, not combined).
    good = feed_all(can_frames(Outgoing(0, _sample(), "none"), node_id=4))
    assert good[-1] == _sample()


def test_corrupted_serial_frame_fails_the_crc_and_the_next_frame_decodes() -> None:
    decoder = StreamDecoder(accept="board")
    data = serial_bytes(Outgoing(0, _sample(), "serial_crc")) + serial_bytes(
        Outgoing(0, _sample(), "none")
    )
    assert decoder.feed(data) == [_sample()]
    errors = decoder.take_errors()
    assert len(errors) == 1 and isinstance(errors[0], CrcError)


def test_silence_for_a_duration_sends_nothing_then_resumes() -> None:
    core = make_core()
    inject(core, 0, kind="silence", duration_ms=250)
    out = [o for k in range(3) for o in sync_round(core, k, k * 100 * MS)]
    core.tick(200 * MS)
    assert core.due(200 * MS) == [] and out == []
    assert core.shaper.silenced >= 3
    assert core.next_deadline_us() <= 250 * MS
    assert sample_seqs(sync_round(core, 3, 300 * MS)) == [3]


def test_silence_until_resume() -> None:
    core = make_core()
    inject(core, 0, kind="silence")
    assert sync_round(core, 0, 5 * MS) == []
    core.tick(10_000 * MS)
    assert core.due(10_000 * MS) == []
    inject(core, 10_001 * MS, kind="resume")
    assert sample_seqs(sync_round(core, 1, 10_002 * MS)) == [1]


def test_a_silent_board_still_trips_its_watchdog_and_reports_it_when_heard_again() -> None:
    core = make_core()
    core.handle(CommandMsg(Command.ARM, S), 0)
    core.due(0)
    inject(core, 0, kind="silence")
    core.tick(400 * MS)
    assert core.board.fault == FaultCode.WATCHDOG and core.board.valve_volts == 0.0
    inject(core, 500 * MS, kind="resume")
    sample = sync_round(core, 0, 600 * MS)[0].msg
    assert isinstance(sample, Sample) and sample.fault == FaultCode.WATCHDOG


# ---- board faults -----------------------------------------------------------------------


def _raws(core: SimCore, n: int, start: int = 0) -> list[tuple[int, int]]:
    out = []
    for k in range(start, start + n):
        for o in sync_round(core, k, k * 100 * MS):
            if isinstance(o.msg, Sample):
                out.append((o.msg.p_a_raw, o.msg.p_b_raw))
    return out


def test_stuck_pressure_freezes_one_channel_while_the_other_keeps_its_noise() -> None:
    core = make_core(transducers={"a": {"noise_bar": 2.0}, "b": {"noise_bar": 2.0}})
    before = _raws(core, 3)
    inject(core, 300 * MS, kind="pressure", channel="a", mode="stuck")
    during = _raws(core, 10, start=3)
    assert len({a for a, _ in during}) == 1
    assert during[0][0] == before[-1][0]  # stuck at the last reading
    assert len({b for _, b in during}) > 1
    assert core.board.fault == FaultCode.NONE  # a stuck sensor is not detectable by the board


def test_stuck_pressure_at_a_given_raw_value_for_a_duration() -> None:
    core = make_core()
    inject(core, 0, kind="pressure", channel="b", mode="stuck", raw=1234, duration_ms=250)
    raws = _raws(core, 5)
    assert [b for _, b in raws[:3]] == [1234, 1234, 1234]
    assert raws[3][1] != 1234


def test_out_of_range_pressure_reads_full_scale_and_latches_an_adc_fault() -> None:
    core = make_core()
    inject(core, 0, kind="pressure", channel="a", mode="out_of_range")
    out = sync_round(core, 0, 0)
    sample = out[0].msg
    assert isinstance(sample, Sample) and sample.p_a_raw == 4095 and sample.fault == FaultCode.ADC
    assert [(o.msg.code, o.msg.info) for o in out if isinstance(o.msg, Fault)] == [
        (FaultCode.ADC, 0)
    ]
    # The fault persists until the sensor is back.
    core.handle(CommandMsg(Command.RESET_FAULT, S), 1)
    ack = core.due(1)[-1].msg
    assert isinstance(ack, CommandAck) and ack.result == CommandResult.REFUSED_BAD_STATE
    inject(core, 2, kind="clear")
    sync_round(core, 1, 100 * MS)
    core.handle(CommandMsg(Command.RESET_FAULT, S), 101 * MS)
    assert msgs(core.due(101 * MS)) == [
        Fault(FaultCode.NONE, 0, 101 * MS),
        CommandAck(Command.RESET_FAULT, CommandResult.OK, BoardState.IDLE, S),
    ]


def test_out_of_range_pressure_beyond_the_adc_span_is_sent_as_is() -> None:
    core = make_core()
    inject(core, 0, kind="pressure", channel="b", mode="out_of_range", raw=0xFFFF)
    sample = sync_round(core, 0, 0)[0].msg
    assert isinstance(sample, Sample) and sample.p_b_raw == 0xFFFF


def test_encoder_glitch_jumps_the_count_and_the_jump_stays() -> None:
    core = make_core()
    c0 = next(o.msg.encoder_count for o in sync_round(core, 0, 0) if isinstance(o.msg, Sample))
    inject(core, 1, kind="encoder_glitch", counts=-2500)
    counts = [
        o.msg.encoder_count
        for k in (1, 2)
        for o in sync_round(core, k, k * 100 * MS)
        if isinstance(o.msg, Sample)
    ]
    assert counts == [c0 - 2500, c0 - 2500]  # the plant is at rest: only the glitch moved


def test_board_reset_forgets_arm_latches_board_reset_and_needs_hello_again() -> None:
    core = make_core()
    core.handle(CommandMsg(Command.ARM, S), 0)
    core.handle(Sync(0, S), 0)
    core.handle(ValveCmd(0, 100, S), 0)
    core.due(0)
    assert core.board.valve_volts != 0.0
    inject(core, 200 * MS, kind="board_reset")
    core.tick(200 * MS)
    out = msgs(core.due(200 * MS))
    assert out == [
        Fault(FaultCode.BOARD_RESET, 0, 0),  # the board clock restarted
        BoardHeartbeat(BoardState.BOOT, Status.FAULT_LATCHED, 0, owner=0),  # no owner
    ]
    assert core.board.valve_volts == 0.0
    core.handle(CommandMsg(Command.ARM, S), 201 * MS)
    assert msgs(core.due(201 * MS)) == [
        CommandAck(Command.ARM, CommandResult.REFUSED_NOT_IDENTIFIED, BoardState.BOOT, S)
    ]
    core.handle(Hello(PROTOCOL_VERSION, S), 202 * MS)
    core.handle(CommandMsg(Command.ARM, S), 202 * MS)
    assert msgs(core.due(202 * MS))[-1] == CommandAck(
        Command.ARM, CommandResult.REFUSED_FAULT_LATCHED, BoardState.FAULT, S
    )
    core.handle(CommandMsg(Command.RESET_FAULT, S), 203 * MS)
    core.handle(CommandMsg(Command.ARM, S), 203 * MS)
    assert msgs(core.due(203 * MS))[-1] == CommandAck(
        Command.ARM, CommandResult.OK, BoardState.ARMED, S
    )


# ---- schedule ---------------------------------------------------------------------------


def test_scheduled_fault_after_n_syncs_fires_before_that_sync() -> None:
    core = make_core(faults=[{"after_syncs": 3, "fault": {"kind": "drop_replies", "count": 1}}])
    seen = [s for k in range(5) for s in sample_seqs(sync_round(core, k, k * 100 * MS))]
    assert seen == [0, 1, 3, 4]


def test_scheduled_fault_at_a_time_fires_on_the_tick_at_that_time() -> None:
    core = make_core(faults=[{"at_s": 0.25, "fault": {"kind": "encoder_glitch", "counts": 7}}])
    assert core.next_deadline_us() <= 250 * MS
    c0 = sample_seqs(sync_round(core, 0, 100 * MS))
    core.tick(250 * MS)
    core.due(250 * MS)
    assert c0 == [0]
    assert core.board.fault == FaultCode.NONE
    out = sync_round(core, 1, 300 * MS)
    counts = [o.msg.encoder_count for o in out if isinstance(o.msg, Sample)]
    assert counts == [core.board.cal.mm_to_counts(50.0) + 7]


def test_lockstep_time_schedule_runs_on_plant_time() -> None:
    core = make_core(
        timing="lockstep", faults=[{"at_s": 0.3, "fault": {"kind": "drop_replies", "count": 1}}]
    )
    seen = [s for k in range(6) for s in sample_seqs(sync_round(core, k, 0))]
    # plant time 0.3 s is reached at the 4th SYNC; the fault fires at the 5th's handling.
    assert seen == [0, 1, 2, 3, 5]


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ({"kind": "drop_replies", "count": 0}, "count"),
        ({"kind": "delay_replies"}, "delay_ms"),
        ({"kind": "pressure", "channel": "c", "mode": "stuck"}, "channel"),
        ({"kind": "encoder_glitch", "counts": 0}, "encoder_glitch"),
        ({"kind": "explode"}, "kind"),
        ({"kind": "silence", "duration": 5}, "duration"),
    ],
)
def test_bad_fault_specs_are_refused_naming_the_field(spec: dict[str, Any], field: str) -> None:
    with pytest.raises(ValidationError) as info:
        parse_fault(spec)
    assert field in str(info.value)


def test_detected_encoder_glitch_latches_an_encoder_fault() -> None:
    core = make_core()
    core.handle(CommandMsg(Command.ARM, S), 0)
    core.due(0)
    inject(core, 10, kind="encoder_glitch", counts=40, detected=True)
    assert msgs(core.due(10)) == [Fault(FaultCode.ENCODER, 1, 10)]
    assert core.board.state == BoardState.FAULT and core.board.valve_volts == 0.0


def test_dac_failure_latches_a_dac_fault_with_the_failed_count_and_nulls_the_valve() -> None:
    core = make_core()
    core.handle(CommandMsg(Command.ARM, S), 0)
    core.handle(Sync(0, S), 0)
    core.handle(ValveCmd(0, -300, S), 0)
    core.due(0)
    inject(core, 10, kind="dac_failure")
    assert msgs(core.due(10)) == [Fault(FaultCode.DAC, -300 & 0xFFFF, 10)]
    assert core.board.valve_volts == 0.0


def test_board_reset_discards_replies_still_waiting_in_the_transmit_queue() -> None:
    core = make_core()
    inject(core, 0, kind="delay_replies", delay_ms=100)
    assert sync_round(core, 0, 0) == []
    inject(core, 10 * MS, kind="board_reset")
    core.tick(200 * MS)
    out = msgs(core.due(200 * MS))
    assert not any(isinstance(m, Sample) for m in out)
    assert isinstance(out[0], Fault) and out[0].code == FaultCode.BOARD_RESET
