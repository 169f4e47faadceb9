"""The cycle core's service hooks (hydrod.cycle), pure: a core in closed loop with the Table 1
plant in this process (no driver, no clock), driven the way the loop drives it.

Each spec compares with a twin core fed the same samples ("lockstep": the same run with
and without the change at that cycle) where the claim is about a change's effect.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from typing import Any

import pytest

from firmware_protocol.messages import Fault as FaultFrame
from firmware_protocol.messages import FaultCode, Sample, Status
from hydrod.config import HydrodConfig, parse_config
from hydrod.cycle import CycleCore, CycleResult
from hydrod.daemon import controller_params
from hydrod.lifecycle import State
from hydrod.safety import FaultReason
from hydrod.service.experiments import duration_cycles, plan_of, resolve, start_estimates
from sim_target.plants.table1 import Table1Plant


def config(**extra: Any) -> HydrodConfig:
    data: dict[str, Any] = {
        "link": {"kind": "sim"},
        "controller": {"mode": "both", "initial_relative_error": 0.0},
        "reference": {"kind": "square", "amplitude_mm": 10.0, "period_s": 8.0},
        "experiments": {
            "short": {"duration_s": 3.0},
            "far": {"reference": {"kind": "step", "initial_mm": 0, "final_mm": 120, "at_s": 0}},
            "tail": {"duration_s": 2.0, "then": "idle"},
        },
    }
    data.update(extra)
    return parse_config(data, "test")


class Bench:
    """The plant and the sample it gives at each cycle (board time = plant time)."""

    def __init__(self, cfg: HydrodConfig, y0_mm: float = 100.0) -> None:
        self.cfg = cfg
        self.cal = cfg.calibration.to_calibration()
        self.plant = Table1Plant.from_config({"mass": "15kg"})
        self.state = self.plant.initial_state(y0_mm)
        self.cycle = 0

    def sample(self) -> Sample:
        y = self.plant.outputs(self.state).y_mm
        return Sample(
            self.cycle & 0xFF,
            self.cal.mm_to_counts(y),
            self.cal.bar_to_adc(50.0),
            self.cal.bar_to_adc(40.0),
            (self.cycle * 100_000) & 0xFFFFFFFF,
            Status.ARMED,
            FaultCode.NONE,
        )

    def apply(self, res: CycleResult) -> None:
        self.state = self.plant.step(self.state, self.cal.dac_to_volts(res.dac), 0.1)
        self.cycle += 1


def run(core: CycleCore, bench: Bench, n: int, **kw: Any) -> list[CycleResult]:
    out = []
    for _ in range(n):
        res = core.step(bench.cycle, 0, bench.sample(), **kw)
        bench.apply(res)
        out.append(res)
    return out


def service_core(cfg: HydrodConfig) -> CycleCore:
    core = CycleCore(cfg, state=State.CONNECTING, params=controller_params(cfg), service=True)
    core.connected(0)
    return core


def start(
    core: CycleCore, cfg: HydrodConfig, name: str, cycle: int, sets: dict[str, Any] | None = None
) -> None:
    r = resolve(cfg, name, sets)
    core.start(
        cycle,
        plan_of(name, r.cfg, start_estimates(r.definition, r.cfg), r.then, duration_cycles(r.cfg)),
    )


def test_idle_commands_nothing_and_arm_holds_the_position() -> None:
    cfg = config()
    core, bench = service_core(cfg), Bench(cfg)
    idle = run(core, bench, 20)
    assert all(r.dac == 0 and r.record.control is None for r in idle)
    assert {r.record.host_state for r in idle} == {int(State.IDLE)}
    core.arm(bench.cycle)
    held = run(core, bench, 50)
    assert core.state is State.HOLDING
    y = [r.record.y_mm for r in held]
    assert max(y) - min(y) <= 0.002  # holds within two counts
    assert all(
        r.record.control is not None and r.record.control.r_mm == held[0].record.y_mm for r in held
    )


def test_an_experiment_runs_its_reference_from_the_held_position_and_ends_by_duration() -> None:
    cfg = config()
    core, bench = service_core(cfg), Bench(cfg)
    core.arm(0)
    run(core, bench, 10)
    hold_r = core.trajectory(bench.cycle)
    start(core, cfg, "short", bench.cycle)
    k0 = bench.cycle
    res = run(core, bench, 30)
    assert core.state is State.RUNNING
    r = [x.record.control.r_mm for x in res]  # type: ignore[union-attr]
    assert r[0] == hold_r + 10.0  # square wave, start high, relative to the held position
    assert core.tick(k0 + 29) == []
    assert core.tick(k0 + 30) == [
        ("experiment_finished", {"experiment": "short", "reason": "duration", "then": "HOLDING"})
    ]
    assert core.state is State.HOLDING and core.experiment is None


def test_an_experiment_ending_then_idle_disarms() -> None:
    cfg = config()
    core, bench = service_core(cfg), Bench(cfg)
    core.arm(0)
    run(core, bench, 5)
    start(core, cfg, "tail", bench.cycle)
    run(core, bench, 20)
    events = core.tick(bench.cycle)
    assert events[0][1]["then"] == "IDLE" and core.state is State.IDLE
    assert all(r.dac == 0 for r in run(core, bench, 5))


def lockstep_pair(cfg: HydrodConfig, before: int) -> tuple[CycleCore, CycleCore, Bench, Bench]:
    """Two identical cores on two identical plants, RUNNING the default experiment for
    `before` cycles."""
    pair = []
    for _ in range(2):
        core, bench = service_core(cfg), Bench(cfg)
        core.arm(0)
        run(core, bench, 5)
        start(core, cfg, "default", 5)
        run(core, bench, before)
        pair.append((core, bench))
    (a, ba), (b, bb) = pair
    return a, b, ba, bb


@pytest.mark.parametrize("mode", ["pid", "none", "static", "coulomb"])
@pytest.mark.parametrize("when", [12, 45])  # moving after the step; at rest on the plateau
def test_a_mode_switch_while_running_does_not_bump_the_valve(mode: str, when: int) -> None:
    """Switched at the boundary before cycle k: at k the command is the one the twin without
    the switch sends (within one DAC count: the switch's own step <= 0.05 V), and no cycle is
    missed; the switch is reported with its method."""
    cfg = config()
    a, b, ba, bb = lockstep_pair(cfg, when)
    k = ba.cycle
    params = controller_params(
        cfg.model_copy(update={"controller": dataclasses.replace(cfg.controller, mode=mode)})
    )
    b.switch_controller(k, params)
    ra, rb = run(a, ba, 1)[0], run(b, bb, 1)[0]
    assert rb.record.missed == 0 and rb.record.control is not None
    step_v = abs(ra.dac - rb.dac) * cfg.calibration.to_calibration().dac_volts_per_count
    assert step_v <= 0.05, step_v
    assert abs(ra.dac - rb.dac) <= 1
    switched = [f for kind, f in rb.events if kind == "switched"]
    assert switched and switched[0]["mode"] == mode and switched[0]["method"] != "closest"
    assert b.params is not None and b.params.mode == mode


def test_a_reference_switch_keeps_r_continuous_then_moves_to_the_new_one() -> None:
    """A new amplitude mid-plateau: r at the switch is the old r (bumpless), then the step
    decays with service.reference_transfer_s (1 s: a factor e^-1 over 10 cycles) onto the new
    reference; the command at the switch equals the twin's."""
    cfg = config()
    a, b, ba, bb = lockstep_pair(cfg, 20)
    k = bb.cycle
    new = resolve(cfg, "default", {"reference.amplitude_mm": 4.0}).cfg
    from hydrod.daemon import make_reference

    b.switch_reference(k, make_reference(new), True)
    ra, rb = run(a, ba, 1)[0], run(b, bb, 1)[0]
    assert rb.record.control is not None and ra.record.control is not None
    assert rb.record.control.r_mm == ra.record.control.r_mm
    assert rb.dac == ra.dac
    later = run(b, bb, 10)
    r0 = b.trajectory.r0_mm
    assert r0 is not None
    offset = [x.record.control.r_mm - (r0 + 4.0) for x in later]  # type: ignore[union-attr]
    assert offset[-1] == pytest.approx(6.0 * math.exp(-1.0), rel=1e-9)
    assert all(x > y for x, y in itertools.pairwise(offset))


def test_a_fault_ends_the_experiment_and_stays_latched_until_reset() -> None:
    """A step to 120 mm above the held 100 mm crosses the 195 mm soft limit: SOFT_LIMIT
    latches (valve null in that cycle), the next boundary ends the experiment naming the
    fault, the core stays FAULT (never re-arms by itself) until reset_fault, then IDLE."""
    cfg = config()
    core, bench = service_core(cfg), Bench(cfg)
    core.arm(0)
    run(core, bench, 5)
    start(core, cfg, "far", bench.cycle)
    res = run(core, bench, 60)
    faulted = [r for r in res if r.new_fault is not None]
    assert faulted and faulted[0].new_fault.reason == FaultReason.SOFT_LIMIT  # type: ignore
    assert faulted[0].dac == 0 and core.state is State.FAULT
    assert core.latched_cycle == faulted[0].record.cycle
    assert core.tick(bench.cycle)[0][1]["reason"] == "fault SOFT_LIMIT"
    more = run(core, bench, 20)
    assert all(r.dac == 0 and r.record.host_state == int(State.FAULT) for r in more)
    core.reset_fault(bench.cycle)
    assert core.state is State.IDLE and core.latched is None


def test_idle_under_the_service_no_fault_for_a_lost_link_but_the_boards_own_fault() -> None:
    cfg = config()
    core, bench = service_core(cfg), Bench(cfg)
    run(core, bench, 3)
    res = core.step(bench.cycle, 0, None, link_lost="pty closed")
    assert res.new_fault is None and core.latched is None and core.state is State.CONNECTING
    core.connected(bench.cycle + 1)
    bench.cycle += 1
    frame = FaultFrame(FaultCode.WATCHDOG, 0, 0)
    res = core.step(bench.cycle, 0, bench.sample(), board_faults=[frame])
    assert core.state is State.FAULT and res.new_fault is not None
    assert res.new_fault.board_code == FaultCode.WATCHDOG and res.dac == 0


@pytest.mark.parametrize("held", [0, 7])
def test_a_resumed_checkpoint_continues_bit_for_bit(held: int) -> None:
    """The checkpoint an experiment's file starts from: a core resumed from it (through
    JSON), fed the same samples and the same start, gives the same records as the live one,
    adapted estimates and all; also when the next experiment starts at the very boundary the
    last one ended at (its hold not yet taken over by a sample: held = 0)."""
    cfg = config()
    core, bench = service_core(cfg), Bench(cfg)
    core.arm(0)
    run(core, bench, 5)
    start(core, cfg, "short", bench.cycle)
    run(core, bench, 40)  # adapt a little, then hold
    core.tick(bench.cycle)
    run(core, bench, held)
    data = json.loads(json.dumps(core.checkpoint()))
    twin = CycleCore.resume(cfg, data)
    k = bench.cycle
    start(core, cfg, "default", k)
    start(twin, cfg, "default", k)
    for _ in range(60):
        s = bench.sample()
        live, again = core.step(bench.cycle, 0, s), twin.step(bench.cycle, 0, s)
        assert repr(again.record) == repr(live.record), bench.cycle
        bench.apply(live)


@pytest.mark.parametrize("estimates", ["carry", "fresh"])
def test_carry_and_fresh_estimates_at_an_experiment_start(estimates: str) -> None:
    """Started 40 % off, 8 s of a square wave move the estimates; the next experiment starts
    from them (`carry`) or from the configured start again (`fresh`): after its first step
    (one adaptation) the estimates are nearer the chosen start than the other."""
    cfg = config(controller={"mode": "both", "initial_relative_error": 0.4})
    core, bench = service_core(cfg), Bench(cfg)
    core.arm(0)
    run(core, bench, 5)
    start(core, cfg, "default", bench.cycle)
    run(core, bench, 80)
    core.hold(bench.cycle)
    run(core, bench, 3)
    carried = core.carried_estimates()
    from hydrod.control.transfer import initial_estimates

    own = initial_estimates(controller_params(cfg))
    assert carried is not None and own is not None
    assert abs(carried.alpha[0] - own.alpha[0]) > 0.05 * abs(own.alpha[0])  # it did learn
    start(core, cfg, "default", bench.cycle, {"estimates": estimates})
    run(core, bench, 1)
    now = core.carried_estimates()
    assert now is not None
    to_own = abs(now.alpha[0] - own.alpha[0])
    to_carried = abs(now.alpha[0] - carried.alpha[0])
    assert (to_carried < to_own) if estimates == "carry" else (to_own < to_carried)
