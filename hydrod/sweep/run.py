"""One run of a sweep: a variant's plant behind sim_target's VirtualBoard, in lockstep, driven
through the daemon's controller stack one cycle at a time, in this process.

The path is the daemon's: the run's `HydrodConfig` is validated by `hydrod.config`, the
controller comes from the daemon's own mapping (`daemon.controller_params`), and every cycle
goes board → SYNC/SAMPLE → estimate → safety → controller → safety → VALVE_CMD → board, as
`hydrod run` against a lockstep virtual board does, with no process, socket or clock (time is
the cycle count; the board's plant advances one period per SYNC). The board's measurement chain
is the rig's: encoder counts, ADC counts with transducer noise, DAC counts.

THE SEAM: `run_variant`'s cycle (`_LockstepRun.cycle`) follows `hydrod/loop.py`
(`ControlLoop._cycle`) for a loop that never misses a sample and stops at the first fault
(`fault_policy: stop`): sequence/status checks, counts -> mm/bar, first-sample reset, the
reference relative to the start, the command checks, valve null on a fault. It is the one
copy of those semantics outside the loop and is replaced by the daemon's sans-I/O cycle core
(hydrod/cycle.py) when that lands: the core takes the SAMPLE and returns the command and the
cycle's record, so `cycle` shrinks to feeding it.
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
    FaultCode,
    Hello,
    Sample,
    Sync,
    ValveCmd,
)
from hydrod.config import HydrodConfig, SimLinkConfig, parse_config
from hydrod.control import Controller, MracController, make_controller
from hydrod.control.feedforward import PidFeedforward
from hydrod.control.reference import Reference
from hydrod.loop import Estimator
from hydrod.safety import Fault as HostFault
from hydrod.safety import FaultReason, SafetyMonitor
from hydrod.sweep.metrics import RunMetrics, compute_metrics
from hydrod.sweep.references import build_reference, config_reference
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
    ref = config_reference(spec.reference)
    if ref is not None:
        data["reference"] = dict(ref)
    return parse_config(data, f"<sweep run {spec.variant} / {spec.controller}>")


def controller_of(spec: RunSpec, cfg: HydrodConfig) -> Controller:
    """The daemon's controller for cfg, plus the spec's PID feedforward."""
    from hydrod.daemon import controller_params

    params = controller_params(cfg)
    if spec.feedforward:
        params = replace(params, feedforward=PidFeedforward(**spec.feedforward))
    return make_controller(params)


class _LockstepRun:
    """The board and the host side of one run (module docstring: the seam)."""

    def __init__(self, cfg: HydrodConfig, controller: Controller, reference: Reference,
                 relative: bool) -> None:
        assert isinstance(cfg.link, SimLinkConfig)
        board_cfg = cfg.link.board
        self.board = VirtualBoard(board_cfg, board_cfg.plant.build())
        self.cal = cfg.calibration.to_calibration()
        self.period_us = round(cfg.period_s * 1e6)
        self.controller = controller
        self.reference = reference
        self.relative = relative
        self.safety = SafetyMonitor(cfg.safety, self.cal, cfg.period_s)
        self.estimator = Estimator(self.cal, cfg.period_s, cfg.velocity_filter_tau_s)
        self.r0_mm: float | None = None
        self.last_count: int | None = None
        self.fault: HostFault | None = None
        self._handshake()

    def _handshake(self) -> None:
        for msg in (Hello(PROTOCOL_VERSION, 1), CommandMsg(Command.ARM)):
            self.board.handle(msg, 0)
        if self.board.state != BoardState.ARMED:
            raise RuntimeError(f"the virtual board did not arm (fault {self.board.fault.name})")

    def cycle(self, k: int) -> tuple[float, tuple[float, ...]] | None:
        """Cycle k: the applied command in V and the controller's telemetry, or None after a
        fault (latched in self.fault; the valve went null)."""
        now_us = k * self.period_us
        seq = k & 0xFF
        replies = self.board.handle(Sync(seq), now_us)
        sample = next((m for m in replies if isinstance(m, Sample)), None)
        fault: HostFault | None = None
        for m in replies:
            if isinstance(m, Fault) and m.code != FaultCode.NONE:
                fault = HostFault(FaultReason.BOARD_FAULT,
                                  f"board FAULT frame {m.code.name} (info {m.info})", m.code)
        if sample is None:  # a lockstep board always answers; anything else is a fault here
            fault = fault or self.safety.on_missed() or HostFault(FaultReason.MISSED_SAMPLES,
                                                                  "no SAMPLE")
        w_volts = 0.0
        tel: tuple[float, ...] = ()
        if sample is not None and fault is None:
            y, _, p_a, p_b = self.estimator.update(sample)
            fault = self.safety.check_sample(k, sample, y, p_a, p_b)
            count_changed = self.last_count is None or sample.encoder_count != self.last_count
            self.last_count = sample.encoder_count
            if fault is None:
                if self.r0_mm is None:
                    self.r0_mm = y if self.relative else 0.0
                    self.controller.reset(y)
                w_raw = self.controller.step(self.r0_mm + self.reference(k), y)
                tel = self.controller.telemetry()
                w_volts, fault = self.safety.check_command(w_raw, count_changed)
        dac = 0 if fault is not None else self.cal.volts_to_dac(w_volts)
        self.board.handle(ValveCmd(seq, dac), now_us)
        if fault is not None:
            self.fault = self.safety.latch(fault)
            self.board.handle(CommandMsg(Command.DISARM), now_us)
            return None
        return w_volts, tel


#: telemetry kept per cycle for the metrics (the controller's names)
_TRACE_FIELDS = ("r_mm", "x_mm", "y_mm", "e_mm", "w_volts")


def run_variant(spec: RunSpec) -> RunResult:
    """Run `spec` to its duration or its first fault; errors are a result, never raised."""
    t0 = time.perf_counter()
    try:
        cfg = config_of(spec)
        controller = controller_of(spec, cfg)
        reference, relative = build_reference(spec.reference, cfg)
        run = _LockstepRun(cfg, controller, reference, relative)
        n = round(spec.duration_s / cfg.period_s)
        if n < 2:
            raise ValueError(f"duration_s={spec.duration_s}: needs at least two periods")
        fields = controller.telemetry_fields
        index = [fields.index(f) for f in _TRACE_FIELDS]
        trace: dict[str, list[float]] = {f: [] for f in (*_TRACE_FIELDS, "w_applied_volts")}
        mrac = controller if isinstance(controller, MracController) else None
        theta_half: tuple[float, ...] | None = None
        for k in range(n):
            out = run.cycle(k)
            if out is None:
                break
            w_applied, tel = out
            for name, i in zip(_TRACE_FIELDS, index, strict=True):
                trace[name].append(tel[i])
            trace["w_applied_volts"].append(w_applied)
            if mrac is not None and k == n // 2:
                theta_half = tuple(mrac.theta)
        metrics = compute_metrics(
            trace, cfg.period_s, cfg.calibration.encoder_mm_per_count,
            min(cfg.controller.w_max_volts, cfg.safety.max_valve_volts), n,
            theta_half=theta_half,
            theta_end=tuple(mrac.theta) if mrac is not None else None,
            friction_volts=mrac.friction_estimates() if mrac is not None else None,
            fault=None if run.fault is None else f"{run.fault.reason.name}: {run.fault.detail}")
        error = None if run.fault is None else f"fault {run.fault.reason.name}: {run.fault.detail}"
        return RunResult(spec.variant, spec.controller, metrics, error,
                         time.perf_counter() - t0, trace if spec.keep_trace else None)
    except Exception as exc:  # a failing run is a row with its error, not a crashed sweep
        message = f"{type(exc).__name__}: {exc}"
        return RunResult(spec.variant, spec.controller, None, message, time.perf_counter() - t0)

