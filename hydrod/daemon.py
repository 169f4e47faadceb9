"""Wiring: config -> driver, controller, reference, logger, runtime -> ControlLoop.

Start-up order matters for safety and for systemd: the board is connected and its protocol
version checked before anything else touches it; READY=1 goes out only after that handshake;
the board is armed last, after the logger is open, so that every commanded cycle is logged.
A protocol mismatch is refused before the valve is ever commanded.

Exit statuses: 0 clean stop (duration, SIGTERM, SIGINT), 1 a fault stopped the run or was
still latched when the duration ended (fault_policy hold; SIGTERM/SIGINT while holding is a
clean stop, 0, with the fault in the finished line), 2 the config is invalid, 3 the board could
not be reached or refused the handshake.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import structlog

from firmware_protocol.errors import VersionMismatchError
from hydrod import __version__
from hydrod.config import FileReference, HydrodConfig, resolved_data, resolved_yaml
from hydrod.control import (
    ControlConfigError,
    Controller,
    ControllerParams,
    FrictionVolts,
    NominalModel,
    PidGains,
    ReferenceModel,
    make_controller,
)
from hydrod.control.reference import FromSamples, Ramp, Reference, Sine, Square, Step
from hydrod.cycle import (
    LOG_FORMAT,
    AnyControllerLayout,
    CycleCore,
    Plan,
    SampleRecord,
    sample_layout,
)
from hydrod.drivers import BoardDriver, DriverError, make_driver
from hydrod.lifecycle import State
from hydrod.logs.mcap_log import RunLogger
from hydrod.logs.setup import configure_logging
from hydrod.loop import ControlLoop, LoopResult, status_stream_for
from hydrod.record import Layout
from hydrod.runtime import Notifier, RuntimeReport, apply_scheduling, freeze_gc
from hydrod.service.config import DEFAULT_EXPERIMENT

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_CONFIG = 2
EXIT_BOARD = 3


def controller_params(cfg: HydrodConfig) -> ControllerParams:
    """Map the pydantic controller section onto hydrod.control's frozen dataclasses."""
    c = cfg.controller
    a = c.adaptation
    T = cfg.period_s
    q = cfg.calibration.encoder_mm_per_count
    return ControllerParams(
        mode=c.mode,
        sample_period_s=T,
        reference=ReferenceModel.second_order(c.reference_model.zeta,
                                              c.reference_model.omega_n_rad_s, T),
        nominal=NominalModel(c.nominal.a1, c.nominal.a2, c.nominal.b0, c.nominal.b1),
        nominal_friction=FrictionVolts(c.friction.f_s_pos_volts, c.friction.f_s_neg_volts,
                                       c.friction.f_c_pos_volts, c.friction.f_c_neg_volts),
        initial_relative_error=c.initial_relative_error,
        c=a.c,
        gain_a=a.gain_a,
        epsilon0_volts=a.epsilon0_volts,
        encoder_quantum_mm=q,
        v_zero_mm_s=a.velocity_zero_counts * q / T,
        w_max_volts=min(c.w_max_volts, cfg.safety.max_valve_volts),
        alpha0_bounds=a.alpha0_bounds,
        friction_max_volts=a.friction_max_volts,
        beta_max=a.beta_max,
        gamma_scaling=a.gamma_scaling,
        adapt=a.adapt,
        rest_guard=c.rest_guard.enabled,
        rest_hold_counts=c.rest_guard.hold_counts,
        break_away_hysteresis_volts=c.rest_guard.break_away_hysteresis_volts,
        pid=PidGains(c.pid.kp_v_per_mm, c.pid.ki_v_per_mm_s, c.pid.kd_v_s_per_mm, c.pid.tf_s),
    )


def make_reference(cfg: HydrodConfig) -> Reference:
    """r(k) relative to the start position (the loop adds it when relative_to_start)."""
    ref = cfg.reference
    T = cfg.period_s
    if ref.kind == "square":
        return Square(ref.amplitude_mm, ref.period_s, ref.offset_mm, ref.start_high, T)
    if ref.kind == "step":
        return Step(ref.initial_mm, ref.final_mm, ref.at_s, T)
    if ref.kind == "sine":
        return Sine(ref.amplitude_mm, ref.period_s, ref.offset_mm, ref.phase_rad, T)
    if ref.kind == "ramp":
        return Ramp(ref.start_mm, ref.rate_mm_s, ref.end_mm, T)
    assert isinstance(ref, FileReference)
    return FromSamples(_read_reference_file(ref.path), T)


def _read_reference_file(path: Path) -> list[float]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ControlConfigError("reference.path", str(path),
                                 f"cannot read: {exc.strerror or exc}") from None
    values = []
    for i, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            values.append(float(text.split(",")[-1]))
        except ValueError:
            raise ControlConfigError("reference.path", f"{path}:{i}", f"not a number: {text!r}"
                                     ) from None
    return values


@dataclass
class Built:
    controller: Controller
    reference: Reference


def build_control(cfg: HydrodConfig) -> Built:
    """Controller and reference; ControlConfigError names the parameter (mapped to config)."""
    return Built(make_controller(controller_params(cfg)), make_reference(cfg))


def with_overrides(cfg: HydrodConfig, *, duration_s: float | None = None,
                   log_dir: str | Path | None = None) -> HydrodConfig:
    update: dict[str, Any] = {}
    if duration_s is not None:
        update["duration_s"] = duration_s
    if log_dir is not None:
        update["logging"] = cfg.logging.model_copy(update={"directory": Path(log_dir)})
    return cfg.model_copy(update=update) if update else cfg


@dataclass
class RunOutcome:
    exit_code: int
    result: LoopResult | None
    log_paths: list[Path]
    #: CPU time the MCAP writer thread used (encode + write), for the logging-cost figures
    log_writer_cpu_s: float | None = None
    #: the writer's CPU per sample between its first and last flush (no set-up, no close)
    log_writer_steady_s: float | None = None


def run_daemon(cfg: HydrodConfig, *, source: str = "<config>",
               configure_logs: bool = True) -> RunOutcome:
    """Run one session to its end; never raises for board, link or config problems."""
    if configure_logs:
        configure_logging(json=cfg.logging.json_logs, level=cfg.logging.level)
    log = structlog.get_logger("hydrod")
    try:
        built = build_control(cfg)
    except ControlConfigError as exc:
        log.error("config_invalid", source=source, error=str(exc))
        print(f"hydrod: {source}: controller: {exc}", file=sys.stderr)
        return RunOutcome(EXIT_CONFIG, None, [])

    notifier = Notifier()
    driver = make_driver(cfg.link)
    logger: RecordLogger | None = None
    rt: RuntimeReport | None = None
    try:
        try:
            driver.start()
            driver.connect()
            ident = driver.handshake()
        except VersionMismatchError as exc:
            log.error("board_refused", reason="protocol_version", error=str(exc),
                      local=exc.local, remote=exc.remote)
            print(f"hydrod: {exc}", file=sys.stderr)
            return RunOutcome(EXIT_BOARD, None, [])
        except DriverError as exc:
            log.error("board_unreachable", driver=driver.describe(), error=str(exc))
            print(f"hydrod: board unreachable ({driver.describe()}): {exc}", file=sys.stderr)
            return RunOutcome(EXIT_BOARD, None, [])
        log.info("board_identified", driver=driver.describe(), board_id=ident.board_id,
                 firmware=f"{ident.fw_major}.{ident.fw_minor}.{ident.fw_patch}",
                 protocol_version=ident.protocol_version,
                 command_timeout_ms=ident.command_timeout_ms)
        rt = apply_scheduling(cfg.scheduling)
        for warning in rt.warnings:
            log.warning("realtime_degraded", detail=warning)
        try:
            logger = open_run_logger(cfg, built.controller,
                                     _metadata(cfg, source, driver, rt.as_metadata()))
        except OSError as exc:
            # Before ARM: nothing was commanded, and a run that cannot be logged must not start.
            why = exc.strerror or str(exc)
            log.error("log_unwritable", directory=str(cfg.logging.directory), error=why)
            print(f"hydrod: {source}: logging.directory {cfg.logging.directory}: cannot create "
                  f"the run log: {why}", file=sys.stderr)
            return RunOutcome(EXIT_CONFIG, None, [])
        notifier.ready(f"board {ident.board_id} identified on {driver.describe()}")
        core = one_shot_core(cfg, built)
        loop = ControlLoop(cfg, driver, core, logger, log,
                           notifier=notifier,
                           status_stream=status_stream_for(cfg.logging.status_line))
        previous = _install_signals(loop)
        try:
            # Collect before arming, not after: between ARM and the first VALVE_CMD the board's
            # command watchdog is running, and on a loaded 2-core PC this first full collection
            # took 0.46 s (demo faulted WATCHDOG at cycle 0 with a 300 ms board timeout).
            if cfg.scheduling.gc_freeze:
                freeze_gc()
            try:
                driver.arm()
            except DriverError as exc:
                # What was lost may be the ack, not the ARM: the board could be armed. Disarm
                # (best effort) rather than leave it to the board's command watchdog.
                disarmed = driver.disarm()
                log.error("arm_refused", error=str(exc), disarmed=disarmed)
                loop.event("arm_refused", reason=str(exc), disarmed=disarmed)
                print(f"hydrod: the board refused to arm: {exc}", file=sys.stderr)
                return RunOutcome(EXIT_BOARD, None, logger.paths)
            loop.event("armed", board_id=ident.board_id)
            log.info("armed", period_s=cfg.period_s, loop_period_s=cfg.loop_period_s,
                     log=str(logger.paths[-1]) if logger.paths else None)
            wall_s = None if cfg.duration_s is None else cfg.duration_s / cfg.time_scale
            result = loop.run(wall_s)
        finally:
            _restore_signals(previous)
        if loop.status_stream is not None:
            loop.status_stream.write("\n")
        # A clean stop while a fault is held is not an error, but must not look like no fault.
        level = (log.error if result.exit_code != 0
                 else log.warning if result.fault is not None else log.info)
        level("finished", exit_code=result.exit_code, reason=result.reason,
              cycles=result.cycles, samples=result.samples, missed=result.missed,
              skipped=result.skipped,
              fault=result.fault.reason.name if result.fault else None,
              fault_code=int(result.fault.reason) if result.fault else 0,
              fault_detail=result.fault.detail if result.fault else None)
        logger.close()
        return RunOutcome(result.exit_code, result, logger.paths, logger.writer_cpu_s,
                          logger.writer_cpu_steady_per_sample_s)
    finally:
        notifier.stopping()
        # Each clean-up runs even if one before it raises (a failed log writer's close()
        # raises): the board process must stop and the PM QoS request must not outlive us.
        try:
            if logger is not None:
                logger.close()
        finally:
            try:
                driver.shutdown()
            finally:
                if rt is not None:
                    rt.release()
                notifier.close()


def one_shot_core(cfg: HydrodConfig, built: Built) -> CycleCore:
    """`hydrod run`'s policy on the service's cycle core: armed and running the default
    experiment (the config's reference and controller) from the first cycle, its estimates
    fresh; the run's duration and its fault policy are the loop's (`fault_policy`)."""
    params = controller_params(cfg)
    core = CycleCore(cfg, state=State.IDLE, params=params)
    core.arm(0)
    core.start(0, Plan(DEFAULT_EXPERIMENT, params, built.reference,
                       bool(getattr(cfg.reference, "relative_to_start", True)),
                       estimates="fresh"))
    return core


class RecordLogger:
    """The run's RunLogger fed with SampleRecords (hydrod.cycle): flattened by a record
    layout (absent fields as NaN in the logger's positional form)."""

    def __init__(self, logger: RunLogger, layout: Controller | Layout | AnyControllerLayout
                 ) -> None:
        self.logger = logger
        self._layout = sample_layout(layout) if isinstance(layout, Controller) else layout
        self._names = self._layout.names

    def log_sample(self, log_time_ns: int, record: SampleRecord) -> None:
        flat = self._layout.flatten(record)
        nan = float("nan")
        self.logger.log_sample(log_time_ns, [flat.get(n, nan) for n in self._names])

    def __getattr__(self, name: str) -> Any:
        return getattr(self.logger, name)


def open_run_logger(cfg: HydrodConfig, controller: Controller | Layout | AnyControllerLayout,
                    metadata: Mapping[str, Mapping[str, str]], *,
                    prefix: str | None = None) -> RecordLogger:
    """The run's MCAP logger as the daemon opens it: the sample channel of the record layout
    (the controller's, hydrod.cycle.sample_layout, or a given one), with cfg.logging's
    directory, flush interval, rotation and prefix (or `prefix`)."""
    layout = sample_layout(controller) if isinstance(controller, Controller) else controller
    decimals = {f.name: f.decimals for f in layout.fields if f.decimals is not None}
    logger = RunLogger(
        cfg.logging.directory,
        sample_fields=list(layout.names),
        decimals=decimals,
        metadata=metadata,
        flush_interval_s=cfg.logging.flush_interval_s,
        rotate_bytes=cfg.logging.rotate_bytes,
        rotate_s=cfg.logging.rotate_s,
        prefix=cfg.logging.prefix if prefix is None else prefix,
    )
    return RecordLogger(logger, layout)


def _metadata(cfg: HydrodConfig, source: str, driver: BoardDriver,
              rt: dict[str, str]) -> dict[str, dict[str, str]]:
    ident = driver.identify
    run = {
        "hydrod_version": __version__,
        "source": source,
        "driver": driver.describe(),
        "pid": str(os.getpid()),
        "started_utc_ns": str(time.time_ns()),
        "period_s": repr(cfg.period_s),
        "loop_period_s": repr(cfg.loop_period_s),
        "log_format": str(LOG_FORMAT),
    }
    if ident is not None:
        run.update(board_id=str(ident.board_id),
                   firmware=f"{ident.fw_major}.{ident.fw_minor}.{ident.fw_patch}",
                   protocol_version=str(ident.protocol_version),
                   command_timeout_ms=str(ident.command_timeout_ms))
    run.update({f"rt_{k}": v for k, v in rt.items()})
    return {
        "config": {"json": json.dumps(resolved_data(cfg)), "yaml": resolved_yaml(cfg),
                   "source": source},
        "run": run,
    }


_Handler = Any


def _install_signals(loop: ControlLoop) -> dict[int, _Handler]:
    def stop(signum: int, frame: FrameType | None) -> None:
        loop.request_stop(signal.Signals(signum).name)

    def reset(signum: int, frame: FrameType | None) -> None:
        loop.request_reset()

    previous: dict[int, _Handler] = {}
    for sig, handler in ((signal.SIGTERM, stop), (signal.SIGINT, stop), (signal.SIGUSR1, reset)):
        # Outside the main thread (tests) signals cannot be handled: run without.
        with contextlib.suppress(ValueError):
            previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_signals(previous: dict[int, _Handler]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)
