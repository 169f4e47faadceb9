"""Specification of the cycle core (hydrod/cycle.py): every per-cycle decision, without I/O.

The core is fed SAMPLEs as a board would latch them (one per SYNC, board clock = cycle·T) and
judged by the command and the record it returns.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from firmware_protocol.messages import Fault as FaultFrame
from firmware_protocol.messages import FaultCode, Sample, Status
from hydrod.config import HydrodConfig, parse_config
from hydrod.control import ControllerParams, make_controller
from hydrod.control.reference import Step
from hydrod.cycle import REDISARM_CYCLES, BusInput, CycleCore, Next, sample_layout
from hydrod.lifecycle import State
from hydrod.safety import FaultReason

Y0_COUNTS = 100_000  # 100 mm at 1 um per count


def config(**top: Any) -> HydrodConfig:
    data: dict[str, Any] = {"link": {"kind": "can"}, "reference": {"kind": "step"}}
    for key, value in top.items():
        data[key] = value
    return parse_config(data, "test")


def core(cfg: HydrodConfig | None = None, mode: str = "both") -> CycleCore:
    cfg = cfg or config()
    controller = make_controller(ControllerParams(mode=mode))  # type: ignore[arg-type]
    # 10 mm step at t = 0.2 s, relative to the rod's position at the start
    return CycleCore(cfg, controller, Step(0.0, 10.0, 0.2, cfg.period_s))


def sample(
    cycle: int,
    counts: int = Y0_COUNTS,
    status: Status = Status.ARMED,
    fault: FaultCode = FaultCode.NONE,
    seq: int | None = None,
) -> Sample:
    return Sample(
        cycle & 0xFF if seq is None else seq, counts, 800, 800, cycle * 100_000, status, fault
    )


def test_a_clean_cycle_commands_the_controller_and_records_everything() -> None:
    c = core()
    res = c.step(0, 123, sample(0))
    rec = res.record
    assert res.new_fault is None and res.dac == rec.dac_counts
    assert (rec.cycle, rec.seq, rec.t_mono_ns, rec.missed, rec.fault_code) == (0, 0, 123, 0, 0)
    assert rec.y_mm == pytest.approx(100.0) and rec.control is not None
    assert rec.control.r_mm == pytest.approx(100.0)  # the reference starts where the rod is
    assert rec.host_state == State.RUNNING
    flat = sample_layout(c.controller).flatten(rec)
    assert "theta_9" in flat and "lateness_us" in flat


def test_the_reference_is_relative_to_the_first_sample_and_moves_on_with_the_cycle() -> None:
    c = core()
    for k in range(4):
        rec = c.step(k, 0, sample(k)).record
    assert rec.control is not None and rec.control.r_mm == pytest.approx(110.0)  # after 0.2 s


def test_a_missed_sample_nulls_the_valve_and_runs_no_controller() -> None:
    c = core()
    first = c.step(0, 0, sample(0, counts=Y0_COUNTS))
    c.step(1, 0, sample(1))
    c.step(2, 0, sample(2))
    assert c.step(3, 0, sample(3)).dac != 0 or first.dac != 0
    res = c.step(4, 0, None)
    assert res.dac == 0 and res.record.missed == 1 and res.record.control is None
    assert res.record.y_mm is None and res.missed_warning and res.new_fault is None


def test_hold_keeps_the_previous_command_for_a_missed_sample() -> None:
    c = core(config(safety={"missed_sample_command": "hold"}))
    last = 0
    for k in range(5):
        last = c.step(k, 0, sample(k)).dac
    assert last != 0
    assert c.step(5, 0, None).dac == last


def test_the_missed_sample_budget_faults_and_nulls() -> None:
    c = core(config(safety={"missed_sample_budget": 2}))
    c.step(0, 0, sample(0))
    assert c.step(1, 0, None).new_fault is None
    res = c.step(2, 0, None)
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.MISSED_SAMPLES
    assert res.dac == 0 and res.record.fault_code == FaultReason.MISSED_SAMPLES
    assert c.state == State.FAULT and res.record.host_state == State.FAULT


def test_a_fault_nulls_the_command_of_its_own_cycle_and_the_first_cause_stays() -> None:
    c = core(config(safety={"position_max_mm": 105.0}))
    c.step(0, 0, sample(0))
    res = c.step(1, 0, sample(1, counts=106_000))
    assert res.dac == 0 and res.new_fault is not None
    assert res.new_fault.reason == FaultReason.SOFT_LIMIT
    later = c.step(2, 0, sample(2, seq=9))  # a sequence error now is not a new fault
    assert later.new_fault is None and later.record.fault_code == FaultReason.SOFT_LIMIT
    assert later.record.control is None and later.dac == 0


def test_a_board_that_is_not_armed_while_commanded_faults_before_the_controller_runs() -> None:
    """No wind-up: the controller is not stepped on a plant that does not take its command."""
    c = core()
    c.step(0, 0, sample(0))
    theta = list(c.controller.telemetry().theta)  # type: ignore[union-attr, attr-defined]
    res = c.step(1, 0, sample(1, status=Status.NONE))
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.BOARD_STATE
    assert res.record.control is None and res.dac == 0
    assert list(c.controller.telemetry().theta) == theta  # type: ignore[union-attr, attr-defined]


def test_a_board_armed_while_hydrod_does_not_command_is_disarmed_again() -> None:
    c = core(config(safety={"fault_policy": "hold"}))
    c.step(0, 0, sample(0))
    c.step(1, 0, sample(1, status=Status.NONE))  # BOARD_STATE: hydrod stops commanding
    disarms, events = [], []
    for k in range(2, 2 + 2 * REDISARM_CYCLES + 1):
        res = c.step(k, 0, sample(k, status=Status.ARMED))  # someone armed it
        disarms.append(res.disarm)
        events += [kind for kind, _ in res.events]
        assert res.dac == 0 and res.record.control is None
    assert disarms.count(True) == 3 and disarms[0]
    assert events == ["board_armed_unexpectedly"]  # one per episode
    assert not c.step(40, 0, sample(40, status=Status.NONE)).disarm


def test_the_fault_cycles_own_sample_was_latched_armed_and_asks_no_extra_disarm() -> None:
    c = core()
    c.step(0, 0, sample(0))
    res = c.step(
        1,
        0,
        sample(1),
        link_lost=None,
        board_faults=[FaultFrame(FaultCode.OVER_PRESSURE, 0, 100_000)],
    )
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.BOARD_FAULT
    assert not res.disarm and res.events == []


def test_a_board_clock_that_restarts_is_a_fault() -> None:
    """A board that reset within the missed-sample budget (two misses) answers with its clock
    started again: BOARD_RESTARTED, not a 0.2 s step of the trajectory."""
    c = core()
    for k in range(50):
        c.step(k, 0, sample(k))
    c.step(50, 0, None)
    c.step(51, 0, None)
    s = Sample(52, Y0_COUNTS, 800, 800, 1_000, Status.ARMED, FaultCode.NONE)  # clock restarted
    res = c.step(52, 0, s)
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.BOARD_RESTARTED


def test_overruns_count_toward_the_budget_except_on_a_lockstep_board() -> None:
    cfg = config(safety={"overrun_budget": 2})
    c = core(cfg)
    c.step(0, 0, sample(0))
    assert c.step(2, 0, sample(2), overran=True).new_fault is None
    res = c.step(4, 0, sample(4), overran=True)
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.OVERRUN
    lockstep = parse_config(
        {"link": {"kind": "sim", "board": {"timing": "lockstep"}}, "safety": {"overrun_budget": 2}},
        "test",
    )
    c = core(lockstep)
    for k in range(0, 20, 2):
        assert c.step(k, 0, sample(k), overran=k > 0).new_fault is None


def test_a_lost_link_is_recorded_with_the_valve_null() -> None:
    c = core()
    c.step(0, 0, sample(0))
    res = c.step(1, 0, None, link_lost="pty closed")
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.LINK_LOST
    assert res.record.missed == 1 and res.dac == 0 and not res.missed_warning
    assert c.next_action(link_lost=True) is Next.STOP


def test_a_failed_write_makes_the_record_say_null() -> None:
    c = core()
    c.step(0, 0, sample(0))
    res = c.step(1, 0, sample(1))
    assert c.write_failed(res, "bus off") is not None
    assert res.dac == res.record.dac_counts == 0
    assert res.record.fault_code == FaultReason.LINK_LOST


@pytest.mark.parametrize(
    ("policy", "auto_rearm", "reason", "expected"),
    [
        ("stop", False, "MISSED_SAMPLES", Next.STOP),
        ("hold", False, "MISSED_SAMPLES", Next.CONTINUE),
        ("hold", True, "MISSED_SAMPLES", Next.RECONNECT),
        ("stop", True, "SOFT_LIMIT", Next.STOP),
    ],
)
def test_what_follows_a_fault_is_the_policys(
    policy: str, auto_rearm: bool, reason: str, expected: Next
) -> None:
    cfg = config(
        safety={"fault_policy": policy, "missed_sample_budget": 1, "position_max_mm": 105.0},
        link={"kind": "can", "reconnect": {"auto_rearm": auto_rearm}},
    )
    c = core(cfg)
    c.step(0, 0, sample(0))
    res = c.step(1, 0, None if reason == "MISSED_SAMPLES" else sample(1, counts=106_000))
    assert res.new_fault is not None and res.new_fault.reason.name == reason
    assert c.next_action(link_lost=False) is expected


def test_a_rearm_clears_the_fault_and_restarts_the_trajectory_where_the_rod_is() -> None:
    c = core(config(safety={"fault_policy": "hold", "missed_sample_budget": 1}))
    c.step(0, 0, sample(0))
    c.step(1, 0, None)
    assert c.latched is not None
    c.rearmed()
    rec = c.step(2, 0, sample(2, counts=103_000)).record
    assert c.latched is None and rec.fault_code == 0 and rec.control is not None
    assert rec.control.r_mm == pytest.approx(103.0)
    assert c.resets == 2


def test_the_same_inputs_give_the_same_records_bit_for_bit() -> None:
    """What hydrod replay relies on: the core is deterministic."""

    def run() -> list[dict[str, Any]]:
        c = core()
        layout = sample_layout(c.controller)
        out = []
        for k in range(60):
            counts = Y0_COUNTS + int(2000 * (1 - math.exp(-k / 8))) if k > 2 else Y0_COUNTS
            s = None if k == 30 else sample(k, counts=counts)
            out.append(layout.flatten(c.step(k, 0, s).record))
        return out

    assert run() == run()


@pytest.mark.parametrize(
    ("bus", "reason"),
    [
        (
            BusInput("foreign_command", "VALVE_CMD seq 1 dac 2047 of session 0x0123"),
            FaultReason.FOREIGN_COMMANDER,
        ),
        (BusInput("duplicate_sample", "a second SAMPLE for seq 1"), FaultReason.DUPLICATE_SAMPLE),
        (BusInput("board_heartbeat", "owner session 0x1111", "IDLE"), FaultReason.BOARD_STATE),
        (BusInput("session_lost", "owned by session 0x0042"), FaultReason.BOARD_STATE),
        (BusInput("board_rebooted", "heartbeat in BOOT"), FaultReason.BOARD_RESTARTED),
    ],
)
def test_what_the_bus_says_outside_the_sample_faults_while_commanding(
    bus: BusInput, reason: FaultReason
) -> None:
    c = core()
    c.step(0, 0, sample(0))
    res = c.step(1, 0, sample(1), bus=[bus])
    assert res.new_fault is not None and res.new_fault.reason == reason
    assert res.dac == 0 and res.record.control is None  # before the controller ran
    assert res.bus == [bus]  # acted on: the loop logs it for replay


def test_a_heartbeat_that_says_armed_while_commanding_is_nothing() -> None:
    c = core()
    c.step(0, 0, sample(0))
    res = c.step(1, 0, sample(1), bus=[BusInput("board_heartbeat", "", "ARMED")])
    assert res.new_fault is None and res.bus == []


def test_not_commanding_the_bus_anomalies_are_reported_and_change_nothing() -> None:
    c = core(config(safety={"fault_policy": "hold", "missed_sample_budget": 1}))
    c.step(0, 0, sample(0))
    c.step(1, 0, None)  # MISSED_SAMPLES: holding
    res = c.step(
        2,
        0,
        sample(2, status=Status.NONE),
        bus=[
            BusInput("foreign_command", "ARM of session 0x0123"),
            BusInput("board_heartbeat", "", "IDLE"),
            BusInput("foreign_reply", "SESSION REFUSED_IN_USE to session 0x0123"),
        ],
    )
    assert res.new_fault is None and res.record.fault_code == FaultReason.MISSED_SAMPLES
    assert [k for k, _ in res.events] == ["bus_anomaly", "foreign_reply"]
    assert [b.kind for b in res.bus] == ["foreign_command", "foreign_reply"]


@pytest.mark.parametrize(
    "bus",
    [
        BusInput("foreign_malformed", "3 malformed host frames for this board"),
        BusInput("foreign_hello", "HELLO without the force flag from session 0x0123"),
        BusInput("foreign_displaced", "VALVE_CMD from session 0x0042, the session we displaced"),
    ],
)
def test_host_frames_the_board_changes_nothing_for_are_reported_never_a_fault(
    bus: BusInput,
) -> None:
    """Issue 17's gaps 2-4: a malformed frame, a refused HELLO and the displaced session's
    last frames are bus_anomaly while commanding; the controller runs and commands as usual."""
    c = core()
    c.step(0, 0, sample(0))
    clean = core()
    clean.step(0, 0, sample(0))
    res = c.step(1, 0, sample(1), bus=[bus])
    ref = clean.step(1, 0, sample(1))
    assert res.new_fault is None and c.latched is None and c.commanding
    assert res.dac == ref.dac and res.record.control is not None
    assert res.events == [("bus_anomaly", {"anomaly": bus.kind, "detail": bus.detail})]
    assert res.bus == [bus]  # logged for replay


def test_a_decodable_foreign_command_beside_reported_frames_still_faults() -> None:
    c = core()
    c.step(0, 0, sample(0))
    res = c.step(
        1,
        0,
        sample(1),
        bus=[
            BusInput("foreign_malformed", "1 malformed host frame"),
            BusInput("foreign_command", "VALVE_CMD from session 0x0123"),
        ],
    )
    assert res.new_fault is not None and res.new_fault.reason == FaultReason.FOREIGN_COMMANDER
    assert res.dac == 0 and res.record.control is None


def test_what_the_core_only_reports_is_a_warning_in_the_run_log() -> None:
    """Reported, not a fault: the run log's level says so (Foxglove shows WARNING)."""
    from hydrod.logs.schemas import WARNING, event_level

    for kind in ("bus_anomaly", "foreign_reply", "board_armed_unexpectedly"):
        assert event_level({"kind": kind}) == WARNING, kind
