"""Real-time set-up, sd_notify and the per-cycle safety checks (pure parts)."""

from __future__ import annotations

import math
import os
import socket
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from firmware_protocol.messages import FaultCode, Sample, Status
from firmware_protocol.scaling import Calibration
from hydrod import runtime
from hydrod.config import SafetyConfig, SchedulingConfig
from hydrod.runtime import Notifier, apply_scheduling, hold_cpu_dma_latency
from hydrod.safety import FaultReason, SafetyMonitor

CAL = Calibration()


def sample(
    seq: int = 5,
    count: int = 100_000,
    p_a: int = 500,
    p_b: int = 500,
    status: Status = Status.ARMED,
    fault: FaultCode = FaultCode.NONE,
) -> Sample:
    return Sample(seq, count, p_a, p_b, 0, status, fault)


def monitor(**kw: object) -> SafetyMonitor:
    return SafetyMonitor(SafetyConfig(**kw), CAL, 0.1)  # type: ignore[arg-type]


def check(
    m: SafetyMonitor,
    s: Sample,
    cycle: int = 5,
    *,
    v_mm_s: float = 0.0,
    commanding: bool = False,
    board_us: int | None = None,
) -> FaultReason | None:
    """The monitor's verdict on `s` as the SAMPLE of `cycle`, latched by a board whose clock
    says cycle·T (unless `board_us` says otherwise)."""
    s = replace(s, board_time_us=cycle * 100_000 if board_us is None else board_us)
    f = m.check_sample(
        cycle,
        s,
        CAL.counts_to_mm(s.encoder_count),
        CAL.adc_to_bar(s.p_a_raw),
        CAL.adc_to_bar(s.p_b_raw),
        v_mm_s,
        commanding,
    )
    return f.reason if f else None


def test_a_board_that_reports_itself_disarmed_while_commanded_is_a_board_state_fault() -> None:
    """While hydrod commands, every SAMPLE must say ARMED: a board disarmed by another node
    (or reset) no longer applies the command, and the controller would wind up."""
    assert check(monitor(), sample(status=Status.NONE), commanding=True) == FaultReason.BOARD_STATE
    assert check(monitor(), sample(status=Status.ARMED), commanding=True) is None
    assert check(monitor(), sample(status=Status.NONE), commanding=False) is None


def test_a_board_clock_that_jumps_is_a_restart() -> None:
    """The latch clock must advance by about the periods since the last sample: back to near
    zero (a restart) or not at all (a replayed SAMPLE) is BOARD_RESTARTED."""
    m = monitor()
    assert check(m, sample(seq=5), cycle=5) is None
    assert check(m, sample(seq=6), cycle=6, board_us=1_234) == FaultReason.BOARD_RESTARTED
    m = monitor()
    assert check(m, sample(seq=5), cycle=5) is None
    assert check(m, sample(seq=6), cycle=6, board_us=500_000) == FaultReason.BOARD_RESTARTED
    m = monitor()
    assert check(m, sample(seq=5), cycle=5, board_us=700_000) is None
    assert check(m, sample(seq=6), cycle=6, board_us=700_000) == FaultReason.BOARD_RESTARTED


def test_the_board_clock_may_wrap_and_may_span_skipped_periods() -> None:
    m = monitor()
    assert check(m, sample(seq=5), cycle=5, board_us=2**32 - 50_000) is None
    assert check(m, sample(seq=6), cycle=6, board_us=50_000) is None  # wrapped, 0.1 s later
    assert check(m, sample(seq=30), cycle=30, board_us=50_000 + 24 * 100_000) is None


def test_the_soft_limits_act_on_the_position_predicted_at_the_measured_velocity() -> None:
    """At 10 Hz a rod at 200 mm/s moves 20 mm per period: 12 mm inside the limit is already
    too close (y + v·T·1.5 = 30 mm beyond it); the same position at rest is fine."""
    m = monitor(position_max_mm=112.0)
    assert check(m, sample(count=100_000), v_mm_s=0.0) is None
    assert (
        check(monitor(position_max_mm=112.0), sample(count=100_000), v_mm_s=200.0)
        == FaultReason.SOFT_LIMIT
    )
    assert (
        check(monitor(position_min_mm=88.0), sample(count=100_000), v_mm_s=-200.0)
        == FaultReason.SOFT_LIMIT
    )
    assert check(monitor(position_max_mm=112.0), sample(count=100_000), v_mm_s=-200.0) is None


def test_a_sample_for_another_sync_is_a_sequence_fault() -> None:
    assert check(monitor(), sample(seq=7)) == FaultReason.SEQUENCE


def test_board_fault_bit_or_code_is_a_board_fault() -> None:
    assert check(monitor(), sample(fault=FaultCode.WATCHDOG)) == FaultReason.BOARD_FAULT
    assert check(monitor(), sample(status=Status.FAULT_LATCHED)) == FaultReason.BOARD_FAULT


def test_saturated_pressure_adc_is_out_of_range() -> None:
    assert check(monitor(), sample(p_b=CAL.adc_max)) == FaultReason.SENSOR_RANGE


def test_over_pressure_and_soft_limits() -> None:
    assert (
        check(monitor(max_pressure_bar=100), sample(p_a=CAL.bar_to_adc(120)))
        == FaultReason.OVER_PRESSURE
    )
    assert check(monitor(position_max_mm=50), sample(count=60_000)) == FaultReason.SOFT_LIMIT
    assert check(monitor(position_min_mm=150), sample(count=100_000)) == FaultReason.SOFT_LIMIT
    assert check(monitor(), sample()) is None


def test_encoder_jump_faster_than_max_speed_is_a_glitch() -> None:
    m = monitor(max_speed_mm_s=100.0)  # 10 mm per 0.1 s period
    assert check(m, sample(seq=5, count=100_000), cycle=5) is None
    assert check(m, sample(seq=6, count=109_000), cycle=6) is None
    assert check(m, sample(seq=7, count=120_000), cycle=7) == FaultReason.SENSOR_RANGE


def test_an_encoder_jump_after_skipped_deadlines_is_allowed_the_periods_it_spans() -> None:
    """After an overrun the loop skips the deadlines it slept through and its cycle (the SYNC
    seq is it mod 256) moves on by them: the plant moved for that many periods, so the jump
    is judged per period."""
    m = monitor(max_speed_mm_s=100.0)  # 10 mm per 0.1 s period
    assert check(m, sample(seq=5, count=100_000), cycle=5) is None
    assert check(m, sample(seq=8, count=125_000), cycle=8) is None  # 25 mm in 3 periods
    assert check(m, sample(seq=9, count=140_000), cycle=9) == FaultReason.SENSOR_RANGE


def test_the_periods_of_a_jump_are_counted_across_the_seq_wrap() -> None:
    m = monitor(max_speed_mm_s=100.0)
    assert check(m, sample(seq=254, count=100_000), cycle=254) is None
    assert check(m, sample(seq=1, count=125_000), cycle=257) is None  # 25 mm in 3 periods
    m = monitor(max_speed_mm_s=100.0)
    assert check(m, sample(seq=254, count=100_000), cycle=254) is None
    assert check(m, sample(seq=1, count=135_000), cycle=257) == FaultReason.SENSOR_RANGE


def test_a_skip_of_256_periods_is_not_mistaken_for_one() -> None:
    """The seq alone would alias: 256 skipped periods bring it back to the same value."""
    m = monitor(max_speed_mm_s=50.0)  # 5 mm per period
    assert check(m, sample(seq=10, count=50_000), cycle=10) is None
    assert check(m, sample(seq=10, count=150_000), cycle=266) is None  # 100 mm in 256 periods
    assert check(m, sample(seq=11, count=156_000), cycle=267) == FaultReason.SENSOR_RANGE


def test_missed_samples_fault_at_the_budget_and_reset_on_a_good_one() -> None:
    m = monitor(missed_sample_budget=3)
    assert m.on_missed() is None and m.on_missed() is None
    check(m, sample())  # a good sample resets the count
    assert m.on_missed() is None and m.on_missed() is None
    f = m.on_missed()
    assert f is not None and f.reason == FaultReason.MISSED_SAMPLES


def test_overrun_budget_counts_consecutive_overruns() -> None:
    m = monitor(overrun_budget=2)
    assert m.on_overrun(True) is None
    assert m.on_overrun(False) is None
    assert m.on_overrun(True) is None
    f = m.on_overrun(True)
    assert f is not None and f.reason == FaultReason.OVERRUN


@pytest.mark.parametrize("w", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_nulled_and_a_fault(w: float) -> None:
    w_out, f = monitor().check_command(w, True)
    assert w_out == 0.0 and f is not None and f.reason == FaultReason.NON_FINITE


def test_command_is_clamped_to_the_valve_limit() -> None:
    assert monitor(max_valve_volts=5).check_command(7.5, True) == (5.0, None)
    assert monitor(max_valve_volts=5).check_command(-7.5, True) == (-5.0, None)


def test_encoder_stuck_while_driven_hard_is_a_fault() -> None:
    m = monitor(sensor_stuck_cycles=3, sensor_stuck_volts=2.0)
    assert m.check_command(5.0, False)[1] is None
    assert m.check_command(5.0, False)[1] is None
    w, f = m.check_command(5.0, False)
    assert w == 0.0 and f is not None and f.reason == FaultReason.SENSOR_STUCK
    m2 = monitor(sensor_stuck_cycles=3, sensor_stuck_volts=2.0)
    for _ in range(10):  # a small command at rest is not "stuck"
        assert m2.check_command(1.0, False)[1] is None


def test_first_fault_stays_latched() -> None:
    """A later fault of another reason does not replace the first cause."""
    m = monitor(overrun_budget=1)
    first = m.check_command(math.nan, True)[1]
    later = m.on_overrun(True)
    assert first is not None and later is not None
    assert (first.reason, later.reason) == (FaultReason.NON_FINITE, FaultReason.OVERRUN)
    assert m.latch(first) is first
    assert m.latch(later) is first
    assert m.latched is first


def test_notifier_speaks_the_notify_socket_datagram_protocol(tmp_path: Path) -> None:
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = str(tmp_path / "n.sock")
    server.bind(path)
    server.settimeout(2)
    n = Notifier(path)
    assert n.enabled
    n.ready("board 1")
    n.watchdog()
    n.stopping()
    got = [server.recv(1024).decode() for _ in range(3)]
    assert got == ["READY=1\nSTATUS=board 1", "WATCHDOG=1", "STOPPING=1"]
    n.close()


def test_notifier_abstract_namespace_and_absent_socket() -> None:
    name = f"hydrod-test-{os.getpid()}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind("\0" + name)
    server.settimeout(2)
    Notifier("@" + name).notify("READY=1")
    assert server.recv(64) == b"READY=1"
    off = Notifier("")
    assert not off.enabled and off.notify("READY=1") is False


def test_scheduling_applies_what_is_permitted_and_warns_about_the_rest() -> None:
    """SCHED_FIFO where permitted (root here); an absent CPU is refused with a warning."""
    before = os.sched_getscheduler(0), os.sched_getaffinity(0)
    try:
        report = apply_scheduling(SchedulingConfig(fifo_priority=10, cpu_affinity=[4096]))
        assert any("cpu_affinity [4096] not applied" in w for w in report.warnings)
        if os.geteuid() == 0:
            assert report.fifo_priority == 10
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
        else:
            assert any("SCHED_FIFO" in w for w in report.warnings)
    finally:
        os.sched_setscheduler(0, before[0], os.sched_param(0))
        os.sched_setaffinity(0, before[1])


def test_cpu_dma_latency_request_is_written_and_held_until_release(tmp_path: Path) -> None:
    """The PM QoS request is the 32-bit latency written to the device; it lasts while the
    descriptor is open, and release() closes it (twice is harmless)."""
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    fd = hold_cpu_dma_latency(0, str(dev))
    try:
        assert dev.read_bytes() == (0).to_bytes(4, sys.byteorder)
        os.fstat(fd)  # still open: the request holds
    finally:
        os.close(fd)
    report = apply_scheduling(SchedulingConfig(cpu_dma_latency_us=0))
    held = report._qos_fd
    try:
        if os.access(runtime.CPU_DMA_LATENCY, os.W_OK):
            assert report.cpu_dma_latency_us == 0 and not report.warnings
            assert held is not None
            os.fstat(held)  # open while the report holds it
        else:
            assert any("cpu_dma_latency_us 0 not applied" in w for w in report.warnings)
    finally:
        report.release()
        report.release()
    if held is not None:
        with pytest.raises(OSError):
            os.fstat(held)  # released: the request is gone
    assert report.as_metadata()["cpu_dma_latency_us"] in ("0", "None")


def test_an_unusable_cpu_dma_latency_device_is_a_warning_not_a_failure(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A rig without the device (or under PrivateDevices=) keeps running, and says why."""
    monkeypatch.setattr(runtime, "CPU_DMA_LATENCY", str(tmp_path / "absent"))
    report = apply_scheduling(SchedulingConfig(cpu_dma_latency_us=10))
    assert report.cpu_dma_latency_us is None
    assert any("cpu_dma_latency_us 10 not applied" in w and "absent" in w for w in report.warnings)
