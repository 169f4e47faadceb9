"""The control loop against the real virtual board: every fault ends with the valve null.

Each scenario runs the loop (lockstep board, 20 ms wall period) until it ends on its own, then
asks the still-running board for its state: disarmed (IDLE or FAULT) with 0 V at the valve,
and checks the last VALVE_CMD hydrod sent, the latched reason, and the MCAP log.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from daemon_session import Session, session, sim_config

from firmware_protocol.messages import FaultCode
from hydrod.config import HydrodConfig
from hydrod.logs.read import read_run
from hydrod.loop import ControlLoop, LoopResult
from hydrod.safety import FaultReason


def assert_safe(s: Session, result: LoopResult, reason: FaultReason) -> None:
    """Exit 1, the reason latched and logged, last command null, the board disarmed at 0 V."""
    assert result.exit_code == 1, result
    assert result.fault is not None and result.fault.reason == reason, result.fault
    assert s.driver.sent_commands[-1].dac_counts == 0
    status = s.board_status()
    assert status["state"] in ("BOOT", "IDLE", "FAULT"), status  # not ARMED
    assert status["valve_volts"] == 0.0
    s.logger.close()
    run = read_run(s.logger.paths)
    faults = [e for e in run.events if e["kind"] == "fault"]
    assert faults and faults[0]["reason"] == reason.name
    assert any(e["kind"] == "safe_stop" for e in run.events)
    fault_code = run.field("fault_code")
    assert fault_code is not None and fault_code[-1] == int(reason)
    dac = run.field("dac_counts")
    assert dac is not None and dac[-1] == 0


def generous_config(tmp_path: Path) -> HydrodConfig:
    """A generous reply window: a spec about bookkeeping, not the shared machine's speed."""
    return sim_config(
        tmp_path,
        link={
            "kind": "sim",
            "transport": "serial",
            "sample_timeout_s": 0.018,
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1"},
                "y0_mm": 100.0,
                "control_socket": str(tmp_path / "board.sock"),
            },
        },
    )


class StallingClock:
    """The loop's clock, jumping `periods` loop periods ahead once, at its first reading in a
    cycle >= `at_cycle` (>=: a natural skip may pass it): what a descheduled process sees."""

    def __init__(self, loop: ControlLoop, at_cycle: int, periods: float) -> None:
        self.loop, self.at_cycle = loop, at_cycle
        self.jump_ns = round(periods * loop.period_ns)
        self.offset_ns = 0
        self.jump_cycle = -1  # the cycle the jump came in

    def __call__(self) -> int:
        if self.jump_cycle < 0 and self.loop.cycle >= self.at_cycle:
            self.jump_cycle, self.offset_ns = self.loop.cycle, self.jump_ns
        return time.monotonic_ns() + self.offset_ns


def virtual_time_config(tmp_path: Path) -> HydrodConfig:
    """For runs on VirtualTime: the loop's deadlines cost no real time, so the plant period
    itself (time_scale 1) and a 90 ms reply window: only a board that really hangs misses."""
    return sim_config(
        tmp_path,
        time_scale=1.0,
        link={
            "kind": "sim",
            "transport": "serial",
            "sample_timeout_s": 0.09,
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1"},
                "y0_mm": 100.0,
                "control_socket": str(tmp_path / "board.sock"),
            },
        },
    )


class VirtualTime:
    """The loop's clock and sleep on virtual time: a sleep advances it exactly, nothing else
    does, so every deadline is met to the nanosecond whatever the machine's load (the I/O with
    the lockstep board still runs in real time)."""

    def __init__(self) -> None:
        self.now_ns = time.monotonic_ns()

    def clock(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.now_ns += round(seconds * 1e9)


def test_clean_run_logs_every_cycle_without_gaps(tmp_path: Path) -> None:
    """30 periods of a run on time: 30 cycles, each logged with seq = cycle mod 256, nothing
    missed or skipped, the square wave relative to the rod, and the valve null at the end."""
    cfg = virtual_time_config(tmp_path)
    with session(cfg) as s:
        vt = VirtualTime()
        s.loop.clock = vt.clock
        s.loop.ticker.sleep = vt.sleep
        result = s.loop.run(30 * s.cfg.loop_period_s + 0.005)
        assert result.exit_code == 0 and result.reason == "duration"
        assert s.board_status()["valve_volts"] == 0.0  # safe stop at the end, too
        s.logger.close()
        run = read_run(s.logger.paths)
    assert (result.cycles, result.skipped, result.missed) == (30, 0, 0)
    cycle = run.samples["cycle"]
    assert np.array_equal(cycle, np.arange(30))
    assert np.array_equal(run.samples["seq"], cycle % 256)
    assert run.field("missed").sum() == 0  # type: ignore[union-attr]
    y, r = run.field("y_mm"), run.field("r_mm")
    assert y is not None and r is not None
    assert r[0] == pytest.approx(y[0] + 20.0)  # the square wave starts relative to the rod
    assert y[-1] > y[0] + 5.0  # and the rod follows it


def test_a_stall_skips_deadlines_and_the_lockstep_plant_waits_for_it(tmp_path: Path) -> None:
    """A host stall of 17.5 periods in cycle 10 (the loop's clock jumps once, as a descheduled
    process sees it): the loop wakes 16.5 periods late for the next deadline and skips the 16
    it slept through, its cycle count (and so the reference) moving on by them; the lockstep
    board advances its plant one period per SYNC, so board (plant) time counts the SYNCs sent,
    and the plant did not run open loop through the stall."""
    cfg = generous_config(tmp_path)
    with session(cfg) as s:
        s.loop.clock = StallingClock(s.loop, at_cycle=10, periods=17.5)
        result = s.loop.run(40 * s.cfg.loop_period_s + 0.005)
        assert result.exit_code == 0, result
        s.logger.close()
        run = read_run(s.logger.paths)
    assert result.skipped >= 16
    cycle, t_board_us = run.samples["cycle"], run.samples["t_board_us"]
    assert cycle[0] == 0 and np.any(np.diff(cycle) >= 17)  # the stall's gap in the cycle index
    syncs_before = np.arange(len(cycle))  # one SYNC per logged cycle (a missed one too)
    answered = ~np.isnan(t_board_us)  # a missed sample has no board time
    period_us = round(cfg.period_s * 1e6)
    assert np.array_equal(t_board_us[answered], syncs_before[answered] * period_us)


def test_a_stall_past_the_end_of_the_run_ends_it_at_its_duration(tmp_path: Path) -> None:
    """A stall from about cycle 35 of a 40-cycle run to well past its end: the deadlines left
    are counted as skipped, no cycle runs after the end, and the run ends on its duration."""
    cfg = sim_config(tmp_path)
    with session(cfg) as s:
        clock = StallingClock(s.loop, at_cycle=35, periods=20)
        s.loop.clock = clock
        result = s.loop.run(40.5 * s.cfg.loop_period_s)
        s.logger.close()
        run = read_run(s.logger.paths)
    assert result.exit_code == 0 and result.reason == "duration", result
    assert result.cycles == 40  # cycles 0..39: each one run or skipped
    # The jump comes before the deadline of jump_cycle (or, after a natural skip, inside it).
    assert run.samples["cycle"][-1] in (clock.jump_cycle - 1, clock.jump_cycle)
    assert result.skipped >= 39 - clock.jump_cycle


def test_dropped_replies_beyond_the_budget_fault_missed_samples(tmp_path: Path) -> None:
    """5 dropped SAMPLEs in a row with a budget of 3 -> MISSED_SAMPLES, valve null."""
    cfg = sim_config(
        tmp_path, faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 5}}]
    )
    with session(cfg) as s:
        result = s.loop.run(5.0)
        assert_safe(s, result, FaultReason.MISSED_SAMPLES)
        assert result.missed == 3


def test_isolated_missed_sample_is_tolerated_and_logged(tmp_path: Path) -> None:
    """One dropped reply: the cycle is logged with missed=1, NaN measurements and the valve
    null (no measurement, no drive: safety.missed_sample_command's default); no fault."""
    cfg = sim_config(
        tmp_path, faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 1}}]
    )
    with session(cfg) as s:
        result = s.loop.run(25 * s.cfg.loop_period_s)
        assert result.exit_code == 0 and result.missed == 1
        s.logger.close()
        run = read_run(s.logger.paths)
    missed = run.field("missed")
    y = run.field("y_mm")
    assert missed is not None and y is not None
    (idx,) = np.nonzero(missed)
    assert len(idx) == 1 and np.isnan(y[idx[0]])
    assert run.n_samples + result.skipped == result.cycles  # the missed cycle is logged too
    dac = run.field("dac_counts")
    assert dac is not None and dac[idx[0]] == 0 and dac[idx[0] - 1] != 0


def test_late_reply_is_dropped_not_taken_for_the_next_cycle(tmp_path: Path) -> None:
    """A SAMPLE delayed past its cycle is counted late and skipped: the next cycle still gets
    its own SAMPLE (no sequence fault, no off-by-one control)."""
    cfg = sim_config(
        tmp_path,
        faults=[
            {"after_syncs": 10, "fault": {"kind": "delay_replies", "delay_ms": 15, "count": 1}}
        ],
    )
    with session(cfg) as s:
        result = s.loop.run(25 * s.cfg.loop_period_s)
        assert result.exit_code == 0, result
        assert result.missed == 1
        assert s.driver.late_samples == 1


def test_pressure_out_of_range_is_a_board_fault(tmp_path: Path) -> None:
    """A transducer reading full scale: the board latches ADC; hydrod latches BOARD_FAULT."""
    cfg = sim_config(
        tmp_path,
        faults=[
            {
                "after_syncs": 12,
                "fault": {"kind": "pressure", "channel": "a", "mode": "out_of_range"},
            }
        ],
    )
    with session(cfg) as s:
        result = s.loop.run(5.0)
        assert_safe(s, result, FaultReason.BOARD_FAULT)
        assert result.fault is not None and result.fault.board_code == FaultCode.ADC


def test_encoder_glitch_is_a_sensor_fault(tmp_path: Path) -> None:
    """A 60 mm jump in one period (max_speed 250 mm/s allows 25 mm) -> SENSOR_RANGE."""
    cfg = sim_config(
        tmp_path,
        faults=[{"after_syncs": 12, "fault": {"kind": "encoder_glitch", "counts": 60_000}}],
    )
    with session(cfg) as s:
        assert_safe(s, s.loop.run(5.0), FaultReason.SENSOR_RANGE)


def test_leaving_the_soft_limits_faults(tmp_path: Path) -> None:
    """The square wave drives the rod to 120 mm; a 110 mm soft limit stops it."""
    cfg = sim_config(tmp_path, safety={"position_max_mm": 110.0})
    with session(cfg) as s:
        result = s.loop.run(10.0)
        assert_safe(s, result, FaultReason.SOFT_LIMIT)
        assert s.board_status()["y_mm"] < 115.0


def test_board_reset_without_auto_rearm_stops(tmp_path: Path) -> None:
    """A board reset mid-run is a fault (default policy: stop, no automatic re-arm)."""
    cfg = sim_config(tmp_path, faults=[{"after_syncs": 12, "fault": {"kind": "board_reset"}}])
    with session(cfg) as s:
        result = s.loop.run(5.0)
        assert_safe(s, result, FaultReason.BOARD_FAULT)
        assert result.fault is not None and result.fault.board_code == FaultCode.BOARD_RESET


def test_board_reset_with_auto_rearm_handshakes_again_and_resumes(tmp_path: Path) -> None:
    """With reconnect.auto_rearm the daemon says HELLO again, re-arms and keeps controlling."""
    cfg = sim_config(
        tmp_path,
        faults=[{"after_syncs": 12, "fault": {"kind": "board_reset"}}],
        link={
            "kind": "sim",
            "transport": "serial",
            "reconnect": {"auto_rearm": True},
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1"},
                "y0_mm": 100.0,
                "control_socket": str(tmp_path / "board.sock"),
                "faults": [{"after_syncs": 12, "fault": {"kind": "board_reset"}}],
            },
        },
    )
    with session(cfg) as s:
        result = s.loop.run(40 * s.cfg.loop_period_s)
        assert result.exit_code == 0, result
        assert s.board_status()["state"] == "IDLE"  # disarmed by the clean stop
        s.logger.close()
        run = read_run(s.logger.paths)
    kinds = [e["kind"] for e in run.events]
    assert kinds.index("fault") < kinds.index("rearmed")
    rearm = next(e["cycle"] for e in run.events if e["kind"] == "rearmed")
    cycle, r, dac = run.samples["cycle"], run.field("r_mm"), run.field("dac_counts")
    fault_code = run.field("fault_code")
    assert r is not None and dac is not None and fault_code is not None
    after = cycle > rearm
    assert after.sum() >= 10  # control resumed for the rest of the run ...
    assert not np.isnan(r[after]).any() and np.any(dac[after] != 0)  # ... and drives the valve
    assert np.all(fault_code[after] == 0)


def test_hold_policy_waits_for_a_reset_then_resumes(tmp_path: Path) -> None:
    """fault_policy hold: after the fault the loop keeps sampling with the valve null; a reset
    request (SIGUSR1 in the daemon) re-arms it."""
    cfg = sim_config(
        tmp_path,
        safety={"fault_policy": "hold"},
        faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 4}}],
    )
    with session(cfg) as s:
        timer = threading.Timer(1.0, s.loop.request_reset)
        timer.start()
        try:
            result = s.loop.run(2.0)
        finally:
            timer.cancel()
        assert result.exit_code == 0, result
        s.logger.close()
        run = read_run(s.logger.paths)
    kinds = [e["kind"] for e in run.events]
    assert "fault" in kinds and "rearmed" in kinds
    dac = run.field("dac_counts")
    fault_code = run.field("fault_code")
    assert dac is not None and fault_code is not None
    held = fault_code == int(FaultReason.MISSED_SAMPLES)
    assert held.sum() > 5 and np.all(dac[held] == 0)  # valve null all through the hold
    assert fault_code[-1] == 0 and np.any(dac[-10:] != 0)  # controlling again


def test_board_process_killed_is_link_loss(tmp_path: Path) -> None:
    """SIGKILL of the board mid-run: the pty goes dead -> LINK_LOST, exit 1, log readable."""
    cfg = sim_config(tmp_path)
    with session(cfg) as s:
        import os
        import signal

        pid = s.driver.pid  # type: ignore[attr-defined]
        timer = threading.Timer(0.5, os.kill, (pid, signal.SIGKILL))
        timer.start()
        result = s.loop.run(10.0)
        timer.join()
        assert result.exit_code == 1
        assert result.fault is not None
        assert result.fault.reason in (FaultReason.LINK_LOST, FaultReason.MISSED_SAMPLES)
        s.logger.close()
        run = read_run(s.logger.paths)
    assert run.n_samples > 10
    faults = [e for e in run.events if e["kind"] == "fault"]
    assert faults
    # The cycle that found the link dead is logged too: its fault code, the valve null.
    fault_code, dac = run.field("fault_code"), run.field("dac_counts")
    assert fault_code is not None and dac is not None
    assert fault_code[-1] == faults[0]["code"] and dac[-1] == 0


def test_silent_board_on_can_with_auto_rearm_reconnects_and_resumes(tmp_path: Path) -> None:
    """CAN (udp_multicast): the board goes silent for 0.6 s -> MISSED_SAMPLES, valve null;
    with reconnect.auto_rearm the daemon reopens the bus, says HELLO, re-arms and controls."""
    board = {
        "timing": "lockstep",
        "plant": {"name": "table1"},
        "y0_mm": 100.0,
        "control_socket": str(tmp_path / "board.sock"),
        "faults": [{"after_syncs": 10, "fault": {"kind": "silence", "duration_ms": 600}}],
    }
    cfg = sim_config(
        tmp_path,
        link={
            "kind": "sim",
            "transport": "can",
            "handshake_timeout_s": 0.3,
            "reconnect": {"auto_rearm": True, "initial_backoff_s": 0.1},
            "board": board,
        },
    )
    with session(cfg) as s:
        result = s.loop.run(3.0)
        assert result.exit_code == 0, result
        s.logger.close()
        run = read_run(s.logger.paths)
    kinds = [e["kind"] for e in run.events]
    assert kinds.index("fault") < kinds.index("reconnected") < kinds.index("rearmed")
    fault = next(e for e in run.events if e["kind"] == "fault")
    assert fault["reason"] == "MISSED_SAMPLES"
    dac = run.field("dac_counts")
    code = run.field("fault_code")
    assert dac is not None and code is not None
    assert np.all(dac[code != 0] == 0)  # null while the fault was latched
    assert code[-1] == 0 and np.any(dac[-10:] != 0)  # and controlling again at the end


def _run_with_hang_guard(s: Session, duration_s: float, guard_s: float = 60.0) -> LoopResult:
    """s.loop.run(duration_s) in a thread; a run still going after `guard_s` (many times its
    duration) is stopped and the spec fails (this catches a hang, it measures no speed)."""
    out: list[LoopResult] = []
    thread = threading.Thread(target=lambda: out.append(s.loop.run(duration_s)), daemon=True)
    thread.start()
    thread.join(guard_s)
    if thread.is_alive():
        s.loop.request_stop("test guard")
        thread.join(30.0)
        pytest.fail(f"a {duration_s} s run was still going after {guard_s} s")
    return out[0]


def test_duration_ends_the_run_while_reconnecting_to_a_silent_board(tmp_path: Path) -> None:
    """auto_rearm, and the board goes silent for good: the loop faults MISSED_SAMPLES and keeps
    trying to reconnect; the run's duration still ends it (reason 'duration'), valve null."""
    board = {
        "timing": "lockstep",
        "plant": {"name": "table1"},
        "y0_mm": 100.0,
        "control_socket": str(tmp_path / "board.sock"),
        "faults": [{"after_syncs": 10, "fault": {"kind": "silence"}}],
    }
    cfg = sim_config(
        tmp_path,
        link={
            "kind": "sim",
            "transport": "can",
            "handshake_timeout_s": 0.3,
            "reconnect": {"auto_rearm": True, "initial_backoff_s": 0.1},
            "board": board,
        },
    )
    with session(cfg) as s:
        result = _run_with_hang_guard(s, 2.0)
        assert result.reason == "duration", result
        assert result.exit_code == 1  # the fault is still latched at the end
        assert result.fault is not None and result.fault.reason == FaultReason.MISSED_SAMPLES
        assert s.driver.sent_commands[-1].dac_counts == 0
        assert s.board_status()["valve_volts"] == 0.0
        s.logger.close()
        run = read_run(s.logger.paths)
    kinds = [e["kind"] for e in run.events]
    assert "fault" in kinds and "rearmed" not in kinds and kinds[-1] == "finished"


def test_hold_policy_reaching_the_duration_with_a_fault_latched_exits_1(tmp_path: Path) -> None:
    """fault_policy hold and no reset: the run holds with the valve null until its duration;
    a fault still latched at the end is a fault (exit 1), named in the finished event."""
    cfg = sim_config(
        tmp_path,
        safety={"fault_policy": "hold"},
        faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 4}}],
    )
    with session(cfg) as s:
        result = s.loop.run(2.0)
        assert result.exit_code == 1, result
        assert result.reason == "duration"
        assert result.fault is not None and result.fault.reason == FaultReason.MISSED_SAMPLES
        assert s.board_status()["valve_volts"] == 0.0
        s.logger.close()
        run = read_run(s.logger.paths)
    finished = run.events[-1]
    assert finished["kind"] == "finished" and finished["exit_code"] == 1
    assert finished["fault"] == "MISSED_SAMPLES"
    assert finished["fault_code"] == int(FaultReason.MISSED_SAMPLES)


def test_stop_request_while_holding_is_clean_but_names_the_latched_fault(tmp_path: Path) -> None:
    """SIGTERM/SIGINT while holding a fault: a clean stop (exit 0, what systemd expects of a
    stop), and the finished event still carries the fault that was latched."""
    cfg = sim_config(
        tmp_path,
        safety={"fault_policy": "hold"},
        faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 4}}],
    )
    with session(cfg) as s:
        timer = threading.Timer(1.0, s.loop.request_stop, ("SIGTERM",))
        timer.start()
        try:
            result = _run_with_hang_guard(s, 30.0)
        finally:
            timer.cancel()
        assert result.exit_code == 0 and result.reason == "SIGTERM", result
        assert result.fault is not None and result.fault.reason == FaultReason.MISSED_SAMPLES
        s.logger.close()
        run = read_run(s.logger.paths)
    finished = run.events[-1]
    assert finished["kind"] == "finished" and finished["exit_code"] == 0
    assert finished["fault"] == "MISSED_SAMPLES"


def test_clean_run_finishes_without_a_fault(tmp_path: Path) -> None:
    """No fault: the finished event says so (fault None, fault_code 0)."""
    cfg = sim_config(tmp_path)
    with session(cfg) as s:
        assert s.loop.run(10 * s.cfg.loop_period_s).exit_code == 0
        s.logger.close()
        finished = read_run(s.logger.paths).events[-1]
    assert finished["kind"] == "finished"
    assert finished["fault"] is None and finished["fault_code"] == 0


def test_board_killed_on_can_the_loop_does_not_wait_out_disarm_acks(tmp_path: Path) -> None:
    """SIGKILL of the board on CAN is silence: MISSED_SAMPLES, exit 1. The daemon still sends
    the null command and DISARM, but does not wait the handshake timeout for acks from a board
    it knows is silent: with a 60 s handshake_timeout_s the run still ends (the guard is a
    hang detector, far above the bounded wait), the last command null, DISARM unanswered."""
    import os
    import signal

    cfg = sim_config(
        tmp_path,
        transport="can",
        link={"kind": "sim", "transport": "can", "handshake_timeout_s": 60.0},
    )
    with session(cfg) as s:
        pid = s.driver.pid  # type: ignore[attr-defined]
        timer = threading.Timer(0.5, os.kill, (pid, signal.SIGKILL))
        timer.start()
        result = _run_with_hang_guard(s, 10.0, guard_s=30.0)
        timer.join()
        assert result.exit_code == 1, result
        assert result.fault is not None, result
        assert result.fault.reason == FaultReason.MISSED_SAMPLES, result.fault
        assert s.driver.sent_commands[-1].dac_counts == 0
        s.logger.close()
        run = read_run(s.logger.paths)
    fault = next(e for e in run.events if e["kind"] == "fault")
    safe = next(e for e in run.events if e["kind"] == "safe_stop")
    # DISARM sent, never acknowledged
    assert fault["disarmed"] is False and safe["disarmed"] is False, run.events
    assert safe["valve_null_sent"] is True


def test_an_error_before_the_first_cycle_still_ends_with_the_board_disarmed(tmp_path: Path) -> None:
    """Whatever raises inside run() — here a duration too large for a nanosecond deadline —
    the loop's safe stop has already nulled the valve and disarmed the armed board."""
    cfg = sim_config(tmp_path)
    with session(cfg) as s:
        assert s.board_status()["state"] == "ARMED"
        with pytest.raises(OverflowError):
            s.loop.run(math.inf)
        status = s.board_status()
        assert status["state"] in ("IDLE", "FAULT") and status["valve_volts"] == 0.0, status


def test_run_timing_figures_are_kept_in_bounded_memory_and_within_two_percent() -> None:
    """A long run's timing is folded window by window into fixed-size histograms: median and
    p99 within one 2 % bin of the exact values, max and the log call's mean exact, and the
    memory does not grow with the number of cycles."""
    import random

    from hydrod.loop import RunTimingStats, TimingStats

    rng = random.Random(7)
    run, window = RunTimingStats(), TimingStats()
    every: dict[str, list[float]] = {"lateness": [], "s2c": [], "log": []}
    sizes = {name: c.size for name, c in run._counts.items()}
    for _ in range(50):  # 50 windows of 1000 cycles
        for _ in range(1000):
            late, s2c = rng.expovariate(1 / 30.0), rng.lognormvariate(6.5, 0.3)
            log_us = rng.uniform(5, 40)
            window.add(late, math.nan if rng.random() < 0.01 else 500.0, 20.0, s2c)
            window.log_call_us.append(log_us)
            every["lateness"].append(late)
            every["s2c"].append(s2c)
            every["log"].append(log_us)
        run.fold(window)
        window.clear()
    assert {name: c.size for name, c in run._counts.items()} == sizes
    out = run.summary()
    assert out["cycles"] == 50_000
    for key, values in (
        ("lateness", every["lateness"]),
        ("sync_to_cmd", every["s2c"]),
        ("log_call", every["log"]),
    ):
        for stat, q in (("median", 50), ("p99", 99)):
            exact = float(np.percentile(values, q))
            assert out[f"{key}_{stat}_us"] == pytest.approx(exact, rel=0.02), (key, stat)
        assert out[f"{key}_max_us"] == max(values)
    assert out["log_call_mean_us"] == pytest.approx(sum(every["log"]) / 50_000, rel=1e-12)
    assert out["sync_to_sample_median_us"] == pytest.approx(500.0, rel=0.02)  # NaN: no sample


def test_off_a_terminal_the_run_logs_its_progress_every_10_s(tmp_path: Path) -> None:
    """A 25 s run (virtual time): `progress` lines at 10 s and 20 s with the share done, an
    ETA, plant time, cycles, missed samples and the error so far."""
    import structlog

    cfg = virtual_time_config(tmp_path)
    with session(cfg) as s, structlog.testing.capture_logs() as logs:
        vt = VirtualTime()
        s.loop.clock = vt.clock
        s.loop.ticker.sleep = vt.sleep
        s.loop.run(25.0)
    progress = [e for e in logs if e["event"] == "progress"]
    assert [p["elapsed_s"] for p in progress] == pytest.approx([10.0, 20.0], abs=0.11)
    assert [p["plant_time_s"] for p in progress] == pytest.approx([10.0, 20.0], abs=0.11)
    assert [p["percent"] for p in progress] == pytest.approx([40.0, 80.0], abs=0.5)
    assert progress[0]["eta_s"] == pytest.approx(15.0, abs=0.2)
    assert all(p["missed"] == 0 and p["fault"] is None and p["rms_e_mm"] > 0 for p in progress)


def _filling_opener(room: int) -> Any:
    """Log files on a disk that fills after `room` bytes (ENOSPC from then on)."""
    import errno as errno_codes
    import io
    import os

    class Filling(io.RawIOBase):
        def __init__(self, path: Path) -> None:
            self._f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed by close()
            self.room = room

        def writable(self) -> bool:
            return True

        def write(self, b: Any) -> int:
            if self.room <= 0:
                raise OSError(errno_codes.ENOSPC, os.strerror(errno_codes.ENOSPC))
            n = self._f.write(bytes(b)[: self.room]) or 0
            self.room -= n
            return n

        def close(self) -> None:
            self._f.close()
            super().close()

    return Filling


def test_a_run_log_that_fails_is_a_fault_with_the_valve_null(tmp_path: Path) -> None:
    """Disk full mid-run (logging.on_failure: stop, the default): LOG_FAILURE, the board
    disarmed with its valve null, exit 1, and the logger counts what it lost."""
    cfg = sim_config(
        tmp_path,
        logging={
            "directory": str(tmp_path / "runs"),
            "status_line": False,
            "flush_interval_s": 0.2,
        },
    )
    with session(cfg, opener=_filling_opener(5_000)) as s:  # the header fits, a chunk not
        result = s.loop.run(60 * s.cfg.loop_period_s)
        status = s.board_status()
        assert result.exit_code == 1 and result.fault is not None, result
        assert result.fault.reason == FaultReason.LOG_FAILURE
        assert "No space left" in result.fault.detail
        assert status["state"] != "ARMED" and status["valve_volts"] == 0.0
        assert s.logger.lost > 0
        assert result.cycles < 40  # stopped at the failure (~0.2 s), not at the end


def test_with_on_failure_continue_the_run_goes_on_unlogged_and_says_so(tmp_path: Path) -> None:
    import structlog

    cfg = sim_config(
        tmp_path,
        logging={
            "directory": str(tmp_path / "runs"),
            "status_line": False,
            "on_failure": "continue",
            "flush_interval_s": 0.2,
        },
    )
    with session(cfg, opener=_filling_opener(5_000)) as s, structlog.testing.capture_logs() as logs:
        result = s.loop.run(40 * s.cfg.loop_period_s)
    assert result.exit_code == 0 and result.fault is None, result
    warned = [e for e in logs if e["event"] == "running_unlogged"]
    assert warned and warned[0]["lost"] > 0


def test_the_drivers_foreign_frames_reach_the_core_by_what_the_board_does_with_them() -> None:
    """Issue 17: the core faults on foreign_command and only reports the other three."""
    from firmware_protocol import Hello, Sync
    from hydrod.cycle import BusInput
    from hydrod.drivers import ForeignCommand
    from hydrod.loop import bus_input

    assert bus_input(ForeignCommand(Sync(1, 7), "s")) == BusInput("foreign_command", "s")
    assert bus_input(ForeignCommand(None, "m", "malformed", 3)) == BusInput(
        "foreign_malformed", "m"
    )
    assert bus_input(ForeignCommand(Hello(2, 7), "h", "hello")) == BusInput("foreign_hello", "h")
    assert bus_input(ForeignCommand(Sync(1, 7), "d", "displaced")) == BusInput(
        "foreign_displaced", "d"
    )
