"""What the driver reports from the bus (hydrod/drivers/base.py): foreign host frames, a second
SAMPLE for one SYNC, board heartbeats and reboots, a lost session. Over a real udp_multicast
bus in this process: hydrod's CanDriver, the virtual board and a third node."""

from __future__ import annotations

import itertools
import time

from driver_helpers import bus, host_driver, listen, send_raw, without_heartbeats

from firmware_protocol import (
    BoardHeartbeat,
    BoardState,
    Command,
    CommandAck,
    CommandResult,
    Hello,
    Sample,
    SessionResult,
    Status,
    Sync,
    ValveCmd,
)
from hydrod.drivers import (
    BoardHeartbeatSeen,
    BoardRebooted,
    DuplicateSample,
    ForeignCommand,
    ForeignReply,
    SessionLost,
)
from sim_target.faults import BoardReset

OTHER = 0x1234


def run_cycles(driver: object, first: int, n: int, dac: int = 0) -> list[Sample]:
    from hydrod.drivers.base import BoardDriver

    assert isinstance(driver, BoardDriver)
    got = []
    for seq in range(first, first + n):
        driver.sync(seq)
        sample = driver.read(seq, 0.5)
        assert sample is not None and sample.seq == seq
        got.append(sample)
        driver.command(seq, dac)
    return got


def test_our_own_traffic_is_never_reported_as_foreign() -> None:
    with bus() as (group, port, _, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            driver.arm()
            run_cycles(driver, 0, 20, dac=50)
            driver.heartbeat(__import__("firmware_protocol").HostState.RUNNING)
            events = without_heartbeats(listen(driver))
            assert events == []
            assert driver.late_samples == 0
        finally:
            driver.shutdown()


def test_another_sessions_command_is_reported_and_not_obeyed() -> None:
    with bus() as (group, port, board, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            driver.arm()
            run_cycles(driver, 0, 2, dac=50)
            send_raw(third, ValveCmd(1, 2047, OTHER))
            events = without_heartbeats(listen(driver))
            (event,) = events
            assert isinstance(event, ForeignCommand)
            assert event.message == ValveCmd(1, 2047, OTHER)
            assert "session 0x1234" in event.detail and "another host" in event.detail
            assert board.core.board.valve_volts == board.core.board.cal.dac_to_volts(50)
            assert board.core.board.foreign_frames == 1
        finally:
            driver.shutdown()


def test_a_command_with_our_session_that_we_did_not_send_is_reported_with_what_we_sent() -> None:
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            run_cycles(driver, 0, 2, dac=-12)
            me = driver.session
            send_raw(third, ValveCmd(1, 2047, me))  # forged: another value for seq 1
            send_raw(third, ValveCmd(1, -12, me))  # a replay of ours
            send_raw(third, Sync(9, me))  # a SYNC we never sent
            details = [
                e.detail
                for e in without_heartbeats(listen(driver))
                if isinstance(e, ForeignCommand)
            ]
            assert len(details) == 3, details
            assert "+2047 for seq 1, we sent -12" in details[0]
            assert "exact copy" in details[1]
            assert "we sent no SYNC seq 9" in details[2]
        finally:
            driver.shutdown()


def test_a_malformed_host_frame_for_our_board_is_reported() -> None:
    """A protocol version 1 host's VALVE_CMD (3 bytes) is garbage to a v2 board, but it shows
    a second commander: reported with message None."""
    import can

    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            third.send(
                can.Message(arbitration_id=0x201, data=b"\x01\xff\x07", is_extended_id=False)
            )
            (event,) = without_heartbeats(listen(driver))
            assert isinstance(event, ForeignCommand) and event.message is None
            assert "malformed" in event.detail
        finally:
            driver.shutdown()


def test_a_second_sample_for_one_sync_is_reported_not_counted_late() -> None:
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            (sample,) = run_cycles(driver, 0, 1)
            send_raw(
                third, Sample(0, sample.encoder_count + 999, 1, 2, 3, Status.NONE, sample.fault)
            )
            driver.sync(1)
            assert driver.read(1, 0.5) is not None  # the real answer to the next SYNC
            events = without_heartbeats(driver.take_bus_events())
            assert [type(e) for e in events] == [DuplicateSample]
            assert events[0].seq == 0  # type: ignore[union-attr]
            assert driver.late_samples == 0
        finally:
            driver.shutdown()


def test_a_seq_synced_again_after_a_wrap_is_a_new_answer_not_a_duplicate() -> None:
    """Skipped deadlines make the 8-bit seq come round again within a few cycles (seen under
    load in identify: ..., 250, 100, 172, ..., 231, 250): SYNC 250 asks anew."""
    with bus() as (group, port, _, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            for seq in (250, 100, 172, 250):
                driver.sync(seq)
                sample = driver.read(seq, 0.5)
                assert sample is not None and sample.seq == seq
            assert without_heartbeats(driver.take_bus_events()) == []
        finally:
            driver.shutdown()


def test_a_second_copy_of_a_late_sample_is_a_duplicate() -> None:
    """Two SAMPLEs for one SYNC are two responders even when the cycle went without them (a
    loaded host missed it, the board's and a copy then both arrive late)."""
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            run_cycles(driver, 0, 1)
            late = Sample(
                5, 0, 1, 2, 3, Status.NONE, __import__("firmware_protocol").FaultCode.NONE
            )
            send_raw(third, late)
            send_raw(third, late)
            driver.sync(6)
            assert driver.read(6, 0.5) is not None
            events = without_heartbeats(driver.take_bus_events())
            assert [type(e) for e in events] == [DuplicateSample]
            assert events[0].seq == 5  # type: ignore[union-attr]
            assert driver.late_samples == 1
        finally:
            driver.shutdown()


def test_a_late_sample_of_a_missed_cycle_is_still_late_not_a_duplicate() -> None:
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            run_cycles(driver, 0, 1)
            send_raw(
                third,
                Sample(5, 0, 1, 2, 3, Status.NONE, __import__("firmware_protocol").FaultCode.NONE),
            )  # seq 5 never answered before
            driver.sync(6)
            assert driver.read(6, 0.5) is not None
            assert driver.late_samples == 1
            assert without_heartbeats(driver.take_bus_events()) == []
        finally:
            driver.shutdown()


def test_every_board_heartbeat_is_reported_with_state_counter_and_owner() -> None:
    with bus() as (group, port, _, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            before = driver.take_bus_events()  # heard before the HELLO: BOOT, nobody's
            assert all(
                (e.state, e.owner_session) == (BoardState.BOOT, 0)
                for e in before
                if isinstance(e, BoardHeartbeatSeen)
            )
            events = [e for e in listen(driver, 1.2) if isinstance(e, BoardHeartbeatSeen)]
            assert len(events) >= 2
            assert all(
                e.owner_session == driver.session and e.state == BoardState.IDLE for e in events
            )
            steps = [b.counter - a.counter for a, b in itertools.pairwise(events)]
            assert steps == [1] * (len(events) - 1)
            assert driver.last_heartbeat is not None
            assert driver.last_heartbeat.counter == events[-1].counter
        finally:
            driver.shutdown()


def test_a_board_reset_is_reported_once_and_a_new_handshake_is_clean() -> None:
    with bus() as (group, port, board, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            driver.arm()
            board.do(
                lambda core: core.inject(
                    BoardReset(kind="board_reset"), time.monotonic_ns() // 1000
                )
            )
            events = without_heartbeats(listen(driver, 0.3))
            assert [type(e) for e in events] == [BoardRebooted]
            assert events[0].reason == "boot"  # type: ignore[union-attr]
            assert not driver.established
            assert [f.code.name for f in driver.take_faults()] == ["BOARD_RESET"]
            driver.handshake()  # the re-arm path: no second report of the same reset
            assert driver.session_answer is not None
            assert driver.session_answer.result == SessionResult.ACCEPTED
            assert without_heartbeats(listen(driver, 0.6)) == []
        finally:
            driver.shutdown()


def test_a_heartbeat_counter_discontinuity_is_reported_as_a_reboot() -> None:
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            listen(driver, 0.6)  # at least one real heartbeat: the counter is known
            last = driver.last_heartbeat
            assert last is not None
            send_raw(
                third,
                BoardHeartbeat(
                    BoardState.IDLE, Status.NONE, (last.counter + 40) % 256, driver.session
                ),
            )
            events = without_heartbeats(listen(driver, 0.1))
            assert [(type(e), getattr(e, "reason", None)) for e in events] == [
                (BoardRebooted, "counter")
            ]
        finally:
            driver.shutdown()


def test_a_forced_take_over_is_reported_to_the_owner_and_to_the_taker() -> None:
    with bus() as (group, port, board, _third):
        owner = host_driver(group, port)
        taker = host_driver(group, port)
        try:
            owner.handshake()
            owner.arm()
            taker.handshake(force=True)
            assert taker.session_answer is not None
            assert taker.session_answer.result == SessionResult.TAKEN_OVER_FORCED
            assert taker.session_answer.previous == owner.session
            events = without_heartbeats(listen(owner, 0.3))
            kinds = [type(e) for e in events]
            assert ForeignCommand in kinds  # the taker's HELLO
            lost = [e for e in events if isinstance(e, SessionLost)]
            assert len(lost) == 1 and lost[0].owner_session == taker.session
            assert "by force" in lost[0].detail
            assert not owner.established
            assert board.core.board.state == BoardState.IDLE
        finally:
            taker.shutdown()
            owner.shutdown()


def test_an_answer_to_another_sessions_command_is_reported() -> None:
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            send_raw(third, CommandAck(Command.ARM, CommandResult.OK, BoardState.ARMED, OTHER))
            (event,) = without_heartbeats(listen(driver))
            assert isinstance(event, ForeignReply)
            assert "session 0x1234" in event.detail
        finally:
            driver.shutdown()


def test_a_version_query_is_reported_as_harmless() -> None:
    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            send_raw(third, Hello(2, 0))
            (event,) = [e for e in listen(driver) if isinstance(e, ForeignCommand)]
            assert "version query" in event.detail
        finally:
            driver.shutdown()


def _settle(wait_s: float = 0.05) -> None:
    """Let frames a third node sent reach the driver's socket (not read: that is the test)."""
    time.sleep(wait_s)


def test_a_sample_waiting_before_its_sync_is_reported_and_is_the_cycles_foreign_sample() -> None:
    """Issue 17, gap 1: a SAMPLE for the coming seq on the bus before its SYNC is not the
    board's answer. `sync` reads it first, even behind frames that complete nothing (another
    node's, our own loop-back): DuplicateSample in this very cycle, and `read` returns that
    SAMPLE (the record shows what was received; the daemon faults on the report before any
    control). The board's real answer is a second SAMPLE, reported at the next cycle."""
    import can

    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            (real,) = run_cycles(driver, 0, 1)
            forged = Sample(
                1,
                real.encoder_count + 777,
                1,
                2,
                real.board_time_us + 100_000,
                Status.NONE,
                real.fault,
            )
            for i in range(5):  # frames of other nodes ahead of it: recv(0) gives None for them
                third.send(
                    can.Message(arbitration_id=0x184 + i, data=b"\x00", is_extended_id=False)
                )
            send_raw(third, forged)
            _settle()
            driver.sync(1)
            got = driver.read(1, 0.5)
            assert got == forged
            dups = [e for e in driver.take_bus_events() if isinstance(e, DuplicateSample)]
            assert len(dups) == 1 and dups[0].seq == 1
            assert "before that SYNC was sent" in dups[0].detail
            driver.command(1, 0)
            driver.sync(2)
            assert driver.read(2, 0.5) is not None
            later = [e for e in driver.take_bus_events() if isinstance(e, DuplicateSample)]
            assert [e.seq for e in later] == [1]  # the board's own answer to SYNC 1
            assert driver.late_samples == 0
        finally:
            driver.shutdown()


def test_without_a_foreign_sample_the_read_before_sync_reports_nothing() -> None:
    with bus() as (group, port, _, _third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            driver.arm()
            run_cycles(driver, 0, 30, dac=20)
            assert not any(isinstance(e, DuplicateSample) for e in driver.take_bus_events())
            assert driver.late_samples == 0
        finally:
            driver.shutdown()


def test_malformed_host_frames_in_a_row_are_one_counted_report() -> None:
    """Issue 17, gap 2: each is counted among the link's DecodeErrors (the journal's throttled
    link_errors warning, the timing channel's link_errors); a run of them is one report of
    kind "malformed" with their count, so a flood does not crowd the event queue."""
    import can

    with bus() as (group, port, _, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            before = driver.error_counts["DecodeError"]
            for _ in range(20):
                third.send(
                    can.Message(arbitration_id=0x201, data=b"\x01\xff\x07", is_extended_id=False)
                )
            _settle()
            events = [
                e for e in without_heartbeats(listen(driver)) if isinstance(e, ForeignCommand)
            ]
            assert events and all(e.kind == "malformed" and e.message is None for e in events)
            assert len(events) <= 2  # one, or two around a board heartbeat
            assert sum(e.count for e in events) == 20
            assert all(f"{e.count} malformed host frame" in e.detail for e in events)
            assert driver.error_counts["DecodeError"] - before == 20
        finally:
            driver.shutdown()


def test_another_hosts_hello_is_kind_hello_unless_forced() -> None:
    """Issue 17, gap 3: a HELLO of another session without the force flag (the board refuses
    it while we live) and a version query change nothing on the board; a forced HELLO and any
    other frame of another session stay "command"."""
    with bus() as (group, port, board, third):
        driver = host_driver(group, port)
        try:
            driver.handshake()
            driver.arm()
            run_cycles(driver, 0, 2, dac=30)
            send_raw(third, Hello(2, OTHER))
            send_raw(third, Hello(2, 0))
            send_raw(third, Sync(3, OTHER))
            events = [
                e for e in without_heartbeats(listen(driver)) if isinstance(e, ForeignCommand)
            ]
            assert [e.kind for e in events] == ["hello", "hello", "command"], events
            assert "session 0x1234" in events[0].detail and "refuses" in events[0].detail
            assert board.core.board.state == BoardState.ARMED  # the refusal changed nothing
            send_raw(third, Hello(2, OTHER, force=True))
            forced = [
                e for e in without_heartbeats(listen(driver)) if isinstance(e, ForeignCommand)
            ]
            assert [e.kind for e in forced] == ["command"] and "force" in forced[0].detail
        finally:
            driver.shutdown()


def test_the_taker_reports_the_displaced_sessions_frames_as_displaced() -> None:
    """Issue 17, gap 4: after a forced take-over the displaced owner's frames (heard while the
    taker waited for the board's answer, and after it) are refused by the board: kind
    "displaced" for the taker; a third session's frames are still "command"."""
    with bus() as (group, port, board, third):
        owner = host_driver(group, port)
        taker = host_driver(group, port)
        try:
            owner.handshake()
            owner.arm()
            run_cycles(owner, 0, 3, dac=40)  # heard by the taker before its HELLO
            taker.handshake(force=True)
            assert taker.session_answer is not None
            assert taker.session_answer.previous == owner.session
            taker.arm()
            owner.sync(3)
            owner.command(3, 40)
            owner.disarm(0.2)  # refused: not the owner
            send_raw(third, ValveCmd(4, 5, OTHER))
            events = [e for e in without_heartbeats(listen(taker)) if isinstance(e, ForeignCommand)]
            ours = [
                e for e in events if e.message is not None and e.message.session == owner.session
            ]
            # its HELLO (heard as the taker connected) was a refused-or-accepted ask: "hello"
            assert ours and all(
                e.kind == ("hello" if isinstance(e.message, Hello) else "displaced") for e in ours
            ), ours
            assert any("before the board's answer" in e.detail for e in ours)
            assert any(isinstance(e.message, Sync) and e.message.seq == 3 for e in ours)
            assert [e.kind for e in events if e not in ours] == ["command"]
            assert board.core.board.state == BoardState.ARMED  # the taker's, untouched
            assert board.core.board.valve_volts == 0.0  # nothing the displaced one sent applied
        finally:
            taker.shutdown()
            owner.shutdown()
