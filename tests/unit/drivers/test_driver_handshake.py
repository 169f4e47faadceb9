"""The driver's handshake (PROTOCOL.md §9.1): HELLO repeated every HELLO_RETRY_MS, a board in
use refused with a message naming its owner (and left alone), a forced or timed-out take-over,
RELEASE at shutdown, and a board of protocol version 1 refused naming both versions."""

from __future__ import annotations

import time

import pytest
from driver_helpers import bus, host_driver, listen, without_heartbeats

from firmware_protocol import (
    HELLO_RETRY_MS,
    SESSION_TIMEOUT_MS,
    BoardState,
    HostState,
    SessionResult,
    VersionMismatchError,
)
from hydrod.drivers import (
    ForeignCommand,
    ForeignReply,
    HandshakeError,
    SessionRefusedError,
)


def test_the_first_hello_lost_the_retry_gets_the_board() -> None:
    with bus(drop_hellos=1) as (group, port, board, _):
        driver = host_driver(group, port)
        try:
            start = time.monotonic()
            ident = driver.handshake()
            elapsed = time.monotonic() - start
            assert ident.board_id == 1
            assert len(board.hellos) == 2 and board.hellos[0] == board.hellos[1]
            assert elapsed >= 0.9 * HELLO_RETRY_MS / 1000  # the retry, not a burst
            assert driver.session_answer is not None
            assert driver.session_answer.result == SessionResult.ACCEPTED
        finally:
            driver.shutdown()


def test_a_board_that_never_answers_is_a_handshake_error_that_says_what_to_check() -> None:
    with bus(drop_hellos=1000) as (group, port, board, _):
        driver = host_driver(group, port, handshake_timeout_s=1.2)
        try:
            with pytest.raises(HandshakeError) as info:
                driver.handshake()
            text = str(info.value)
            deadline = time.monotonic() + 1.0  # the board's thread records the last one
            while len(board.hellos) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert len(board.hellos) == 3  # at 0, 0.5 and 1.0 s
            assert "no answer to HELLO" in text and "3 HELLO sent, every 0.5 s" in text
            assert "node id 1 (`link.node_id`)" in text
            assert "configs/sim-15kg.yaml" in text
        finally:
            driver.shutdown()


def test_a_second_host_is_refused_naming_the_owner_and_the_board_is_left_running() -> None:
    with bus() as (group, port, board, _):
        owner = host_driver(group, port)
        second = host_driver(group, port)
        try:
            owner.handshake()
            owner.arm()
            owner.sync(0)
            assert owner.read(0, 0.5) is not None
            owner.command(0, 300)
            time.sleep(0.05)
            volts = board.core.board.valve_volts
            assert volts != 0.0
            with pytest.raises(SessionRefusedError) as info:
                second.handshake()
            err = info.value
            assert isinstance(err, HandshakeError)
            assert (err.owner_session, err.state) == (owner.session, BoardState.ARMED)
            assert f"session {owner.session:#06x}" in str(err) and "ARMED" in str(err)
            assert not second.established
            # Nothing changed for the owner: still armed, its command still applied ...
            assert board.core.board.state == BoardState.ARMED
            assert board.core.board.valve_volts == volts
            owner.sync(1)
            assert owner.read(1, 0.5) is not None
            owner.command(1, 300)
            # ... and it heard the attempt: the HELLO and the board's refusal.
            kinds = {type(e) for e in without_heartbeats(owner.take_bus_events())}
            assert kinds == {ForeignCommand, ForeignReply}
            second.shutdown()  # a refused host has no session to release
            assert board.core.board.owner == owner.session
        finally:
            owner.disarm()
            owner.shutdown()
            second.shutdown()


def test_shutdown_releases_the_board_for_the_next_host_at_once() -> None:
    with bus() as (group, port, board, _):
        first = host_driver(group, port)
        first.handshake()
        first.shutdown()
        time.sleep(0.05)
        assert board.core.board.owner == 0
        second = host_driver(group, port)
        try:
            second.handshake()
            assert second.session_answer is not None
            assert second.session_answer.result == SessionResult.ACCEPTED
        finally:
            second.shutdown()


def test_a_dead_hosts_board_is_taken_over_after_its_session_timed_out() -> None:
    with bus() as (group, port, _, _third):
        dead = host_driver(group, port)
        dead.handshake()
        dead.heartbeat(HostState.IDLE)
        dead.close()  # killed: no RELEASE, no more frames
        second = host_driver(group, port)
        try:
            with pytest.raises(SessionRefusedError):
                second.handshake()
            time.sleep(SESSION_TIMEOUT_MS / 1000)
            second.handshake()
            answer = second.session_answer
            assert answer is not None and answer.result == SessionResult.TAKEN_OVER_TIMEOUT
            assert answer.previous == dead.session
        finally:
            second.shutdown()


def test_a_live_owner_keeps_the_board_while_it_sends_heartbeats() -> None:
    with bus() as (group, port, _, _third):
        owner = host_driver(group, port)
        second = host_driver(group, port)
        try:
            owner.handshake()
            deadline = time.monotonic() + SESSION_TIMEOUT_MS / 1000 + 0.5
            while time.monotonic() < deadline:
                owner.heartbeat(HostState.IDLE)
                listen(owner, 0.25)
            with pytest.raises(SessionRefusedError):
                second.handshake()
        finally:
            second.shutdown()
            owner.shutdown()


def test_a_version_1_board_is_refused_naming_both_versions() -> None:
    with bus(overrides={"protocol_version": 1}) as (group, port, board, _):
        driver = host_driver(group, port)
        try:
            with pytest.raises(VersionMismatchError) as info:
                driver.handshake()
            assert (info.value.local, info.value.remote) == (2, 1)
            assert "v2" in str(info.value) and "v1" in str(info.value)
            assert board.core.board.state == BoardState.BOOT and board.core.board.owner == 0
        finally:
            driver.shutdown()
