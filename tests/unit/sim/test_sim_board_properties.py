"""Invariants of the virtual board under arbitrary host traffic and faults (hypothesis)."""

from __future__ import annotations

from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sim_helpers import S, make_config

from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    BoardState,
    Command,
    CommandMsg,
    FaultCode,
    Hello,
    HostHeartbeat,
    HostState,
    Sample,
    Status,
    Sync,
    ValveCmd,
)
from sim_target.core import SimCore, parse_fault
from sim_target.process import build_plant

# Few seq values, so VALVE_CMDs often match the last SYNC and really drive the valve.
seqs = st.integers(0, 2)
host_msgs = st.one_of(
    st.builds(Sync, seqs),
    st.builds(ValveCmd, seqs, st.integers(-2100, 2100)),
    st.builds(CommandMsg, st.sampled_from(list(Command))),
    st.builds(Hello, st.sampled_from([PROTOCOL_VERSION, PROTOCOL_VERSION + 1]), st.integers(0, 9)),
    st.builds(HostHeartbeat, st.sampled_from(list(HostState)), st.integers(0, 255)),
)
faults = st.sampled_from(
    [
        {"kind": "drop_replies", "count": 2},
        {"kind": "delay_replies", "delay_ms": 30},
        {"kind": "corrupt_replies"},
        {"kind": "pressure", "channel": "a", "mode": "out_of_range"},
        {"kind": "pressure", "channel": "b", "mode": "stuck"},
        {"kind": "encoder_glitch", "counts": 99},
        {"kind": "encoder_glitch", "counts": -5, "detected": True},
        {"kind": "dac_failure"},
        {"kind": "board_reset"},
        {"kind": "silence", "duration_ms": 50},
        {"kind": "resume"},
        {"kind": "clear"},
    ]
)
#: ("cycle", dac): a well-behaved host period, SYNC then the VALVE_CMD answering it
cycles = st.tuples(st.just("cycle"), st.integers(-2047, 2047))
rearm = st.just(("rearm", 0))  # HELLO, RESET_FAULT, ARM: back to ARMED whenever possible
events = st.lists(
    st.tuples(
        st.integers(0, 150_000),
        st.one_of(cycles, cycles, cycles, rearm, host_msgs, faults, st.just("tick")),
    ),
    max_size=80,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=events, lockstep=st.booleans())
def test_valve_is_null_unless_armed_and_status_matches_state(
    events: list[tuple[int, Any]], lockstep: bool
) -> None:
    cfg = make_config(timing="lockstep" if lockstep else "realtime")
    core = SimCore(cfg, build_plant(cfg), start_us=0)
    board = core.board
    now = 0
    k = 0
    for dt, ev in events:
        now += dt
        if ev == "tick":
            core.tick(now)
        elif isinstance(ev, dict):
            core.inject(parse_fault(ev), now)
        elif isinstance(ev, tuple) and ev[0] == "cycle":
            k = (k + 1) % 256
            core.handle(Sync(k, S), now)
            core.handle(ValveCmd(k, ev[1], S), now)
        elif isinstance(ev, tuple):
            core.handle(Hello(PROTOCOL_VERSION, S), now)
            core.handle(CommandMsg(Command.RESET_FAULT, S), now)
            core.handle(CommandMsg(Command.ARM, S), now)
        else:
            core.handle(ev, now)
        for out in core.due(now):
            msg = out.msg
            if isinstance(msg, Sample):
                if Status.ARMED in msg.status:  # never armed with a fault latched
                    assert msg.fault == FaultCode.NONE
                assert (Status.FAULT_LATCHED in msg.status) == (msg.fault != FaultCode.NONE)
                assert (Status.WATCHDOG_TRIPPED in msg.status) == (msg.fault == FaultCode.WATCHDOG)
        if board.state != BoardState.ARMED:
            assert board.valve_volts == 0.0
        if board.fault != FaultCode.NONE:
            assert board.state in (BoardState.FAULT, BoardState.BOOT)
        assert abs(board.valve_volts) <= 10.0
