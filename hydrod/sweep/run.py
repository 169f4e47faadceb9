"""One run of a sweep: a variant's plant behind sim_target's VirtualBoard, in lockstep, driven
through the daemon's controller stack one cycle at a time, in this process.

The path is the daemon's: the run's `HydrodConfig` is validated by `hydrod.config`, the
controller comes from the daemon's own mapping (`daemon.controller_params`), and every cycle
is the daemon's cycle core (`hydrod.cycle.CycleCore`, the same object `hydrod run` drives):
board → SYNC → SAMPLE → core → VALVE_CMD → board, with no process, socket or clock (time is
the cycle count; the board's plant advances one period per SYNC, as with `hydrod run` against
a lockstep virtual board). The board's measurement chain is the rig's: encoder counts, ADC
counts with transducer noise, DAC counts. The I/O edge here does what hydrod/loop.py's does
for a link that never fails: the core's command goes out, a new fault or an unexpectedly
armed board gets DISARM, and the run ends when the core says so (`fault_policy: stop`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    BoardState,
    Command,
    CommandMsg,
    Fault,
    Hello,
    Sample,
    Sync,
    ValveCmd,
)
from hydrod.config import (
    HydrodConfig,
    SimLinkConfig,
    controller_params,
    make_reference,
    parse_config,
)
from hydrod.control import Controller, MracController, make_controller
from hydrod.control.feedforward import PidFeedforward
from hydrod.control.reference import Reference
from hydrod.cycle import CycleCore, CycleResult, Next
from hydrod.sweep.metrics import RunMetrics, compute_metrics
from sim_target.board import VirtualBoard


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs, as plain data (it travels to a Dask worker as is).

    config: a hydrod config mapping (`link.kind: sim`; its board runs in lockstep whatever the
    mapping says), validated by hydrod.config on the worker. reference: a sweep reference
    (hydrod.sweep.references). feedforward: PidFeedforward's fields (the PID's; {} = none).
    """

    variant: str
    controller: str
    config: Mapping[str, Any]
    reference: Mapping[str, Any]
    duration_s: float
    feedforward: Mapping[str, float] = field(default_factory=dict)
    #: keep the per-cycle trace in the result (tests, tuning diagnostics; large)
    keep_trace: bool = False


@dataclass
class RunResult:
    """A run's outcome: its metrics, or the error that stopped it (never an exception)."""

    variant: str
    controller: str
    metrics: RunMetrics | None
    error: str | None
    wall_s: float
    trace: dict[str, list[float]] | None = None


def config_of(spec: RunSpec) -> HydrodConfig:
    """The run's validated config, its board forced to lockstep timing."""
    data = dict(spec.config)
    link = dict(data.get("link") or {})
    if link.get("kind") != "sim":
        raise ValueError(f"{spec.variant}: link.kind must be 'sim' (got {link.get('kind')!r})")
    link["board"] = {**dict(link.get("board") or {}), "timing": "lockstep"}
    data["link"] = link
    if spec.reference is not None:
        data["reference"] = dict(spec.reference)
    return parse_config(data, f"<sweep run {spec.variant} / {spec.controller}>")


def controller_of(spec: RunSpec, cfg: HydrodConfig) -> Controller:
    """The daemon's controller for cfg, plus the spec's PID feedforward."""
    params = controller_params(cfg)
    if spec.feedforward:
        params = replace(params, feedforward=PidFeedforward(**spec.feedforward))
    return make_controller(params)


#: the host session of a run (the in-process board has no other host)
SESSION = 1


class _LockstepRun:
    """The board and the daemon's cycle core of one run (module docstring)."""

    def __init__(self, cfg: HydrodConfig, controller: Controller, reference: Reference) -> None:
        assert isinstance(cfg.link, SimLinkConfig)
        board_cfg = cfg.link.board
        self.board = VirtualBoard(board_cfg, board_cfg.plant.build())
        self.cal = cfg.calibration.to_calibration()
        self.period_us = round(cfg.period_s * 1e6)
        self.core = CycleCore(cfg, controller, reference)
        for msg in (Hello(PROTOCOL_VERSION, SESSION), CommandMsg(Command.ARM, SESSION)):
            self.board.handle(msg, 0)
        if self.board.state != BoardState.ARMED:
            raise RuntimeError(f"the virtual board did not arm (fault {self.board.fault.name})")

    def cycle(self, k: int) -> tuple[CycleResult, bool]:
        """Cycle k through the core: its result, and whether the run ends here."""
        now_us = k * self.period_us
        seq = k & 0xFF
        replies = self.board.handle(Sync(seq, SESSION), now_us)
        sample = next((m for m in replies if isinstance(m, Sample)), None)
        frames = [m for m in replies if isinstance(m, Fault)]
        result = self.core.step(k, now_us * 1000, sample, board_faults=frames)
        self.board.handle(ValveCmd(seq, result.dac, SESSION), now_us)
        if result.new_fault is not None or result.disarm:
            self.board.handle(CommandMsg(Command.DISARM, SESSION), now_us)
        return result, self.core.next_action(False) is Next.STOP


#: the controller's telemetry kept per cycle for the metrics
_TRACE_FIELDS = ("r_mm", "x_mm", "e_mm", "w_volts")


def run_variant(spec: RunSpec) -> RunResult:
    """Run `spec` to its duration or its first fault; errors are a result, never raised."""
    t0 = time.perf_counter()
    try:
        cfg = config_of(spec)
        controller = controller_of(spec, cfg)
        run = _LockstepRun(cfg, controller, make_reference(cfg))
        n = round(spec.duration_s / cfg.period_s)
        if n < 2:
            raise ValueError(f"duration_s={spec.duration_s}: needs at least two periods")
        trace: dict[str, list[float]] = {f: [] for f in (*_TRACE_FIELDS, "y_mm", "w_applied_volts")}
        mrac = controller if isinstance(controller, MracController) else None
        theta_half: tuple[float, ...] | None = None
        for k in range(n):
            result, stop = run.cycle(k)
            tel = result.record.control
            if tel is not None:  # the controller ran this cycle
                for name in _TRACE_FIELDS:
                    trace[name].append(getattr(tel, name))
                trace["y_mm"].append(float(result.record.y_mm or 0.0))
                trace["w_applied_volts"].append(run.cal.dac_to_volts(result.dac))
            if mrac is not None and k == n // 2:
                theta_half = tuple(mrac.theta)
            if stop:
                break
        fault = run.core.latched
        metrics = compute_metrics(
            trace,
            cfg.period_s,
            cfg.calibration.encoder_mm_per_count,
            min(cfg.controller.w_max_volts, cfg.safety.max_valve_volts),
            n,
            theta_half=theta_half,
            theta_end=tuple(mrac.theta) if mrac is not None else None,
            friction_volts=mrac.friction_estimates() if mrac is not None else None,
            fault=None if fault is None else f"{fault.reason.name}: {fault.detail}",
        )
        error = None if fault is None else f"fault {fault.reason.name}: {fault.detail}"
        return RunResult(
            spec.variant,
            spec.controller,
            metrics,
            error,
            time.perf_counter() - t0,
            trace if spec.keep_trace else None,
        )
    except Exception as exc:  # a failing run is a row with its error, not a crashed sweep
        message = f"{type(exc).__name__}: {exc}"
        return RunResult(spec.variant, spec.controller, None, message, time.perf_counter() - t0)
