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
