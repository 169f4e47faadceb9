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
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import structlog

from firmware_protocol.errors import VersionMismatchError
from firmware_protocol.messages import Identify, SessionResult
from hydrod import __version__
from hydrod.config import (
    HydrodConfig,
    controller_params,
    make_reference,
    resolved_data,
    resolved_yaml,
)
from hydrod.control import ControlConfigError, Controller, make_controller
from hydrod.control.reference import Reference
from hydrod.cycle import LOG_FORMAT, AnyControllerLayout, CycleCore, Plan, sample_layout
from hydrod.drivers import BoardDriver, DriverError, SessionRefusedError, make_driver
from hydrod.lifecycle import State
from hydrod.live import LiveConfig, LiveTap
from hydrod.logs.mcap_log import DEFAULT_LIVE_PERIOD_S, RunLogger
from hydrod.logs.setup import configure_logging, say_error
from hydrod.loop import ControlLoop, LoopResult, status_stream_for
from hydrod.record import Layout
from hydrod.runtime import (
    Notifier,
    RuntimeReport,
    apply_scheduling,
    defer_stop,
    freeze_gc,
    stop_is_deferred,
)
from hydrod.service.config import DEFAULT_EXPERIMENT

_Handler = Any

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_CONFIG = 2
EXIT_BOARD = 3


@dataclass
class Built:
    controller: Controller
    reference: Reference


def build_control(cfg: HydrodConfig) -> Built:
    """Controller and reference; ControlConfigError names the parameter (mapped to config)."""
    return Built(make_controller(controller_params(cfg)), make_reference(cfg))


def with_overrides(
    cfg: HydrodConfig, *, duration_s: float | None = None, log_dir: str | Path | None = None
) -> HydrodConfig:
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


@dataclass
class _Held:
    """What run_daemon must release however it ends (filled in as start-up gets that far)."""

    logger: RunLogger | None = None
    rt: RuntimeReport | None = None


def run_daemon(
    cfg: HydrodConfig,
    *,
    source: str = "<config>",
    configure_logs: bool = True,
    take_over: bool = False,
) -> RunOutcome:
    """Run one session to its end; never raises for board, link or config problems.

    `take_over`: HELLO with the force flag, taking the board from another host's live session
    (PROTOCOL.md §9.1; logged). Without it a board in use is refused (exit 3), untouched."""
    if configure_logs:
        configure_logging(json=cfg.logging.json_logs, level=cfg.logging.level)
    log = structlog.get_logger("hydrod")
    try:
        built = build_control(cfg)
    except ControlConfigError as exc:
        say_error(
            log,
            "config_invalid",
            f"hydrod: {source}: controller: {exc}",
            source=source,
            error=str(exc),
        )
        return RunOutcome(EXIT_CONFIG, None, [])

    original = _install_signals(_interrupt)  # until the loop owns the stop: see _StartupInterrupted
    notifier = Notifier()
    driver = make_driver(cfg.link)
    held = _Held()
    try:
        return _session(cfg, source, driver, built, notifier, held, log, take_over)
    except _StartupInterrupted as stop:
        # SIGTERM/SIGINT before the loop ran: nothing was armed by this run (ARM comes last,
        # after the loop owns the stop); a stop is a clean stop.
        _install_signals(_ignore)
        log.info("finished", **LoopResult(EXIT_OK, stop.signame).outcome_fields())
        return RunOutcome(EXIT_OK, None, held.logger.paths if held.logger is not None else [])
    finally:
        _install_signals(_ignore)
        notifier.stopping()
        # Each clean-up runs even if one before it raises: the board process must stop and
        # the PM QoS request must not outlive us.
        try:
            if held.logger is not None:
                held.logger.close()
        finally:
            try:
                driver.shutdown()
            finally:
                if held.rt is not None:
                    held.rt.release()
                notifier.close()
                _restore_signals(original)


def _handshake(driver: BoardDriver, take_over: bool, log: Any) -> Identify | RunOutcome:
    """Connect and HELLO; a refusal or an unreachable board is exit 3, said once."""
    try:
        driver.start()
        driver.connect()
        return driver.handshake(force=take_over)
    except VersionMismatchError as exc:
        say_error(
            log,
            "board_refused",
            f"hydrod: {exc}",
            reason="protocol_version",
            error=str(exc),
            local=exc.local,
            remote=exc.remote,
        )
    except SessionRefusedError as exc:
        say_error(
            log,
            "board_in_use",
            f"hydrod: {exc}",
            owner_session=exc.owner_session,
            board_state=exc.state.name,
        )
    except DriverError as exc:
        say_error(
            log,
            "board_unreachable",
            f"hydrod: board unreachable ({driver.describe()}): {exc}",
            driver=driver.describe(),
            error=str(exc),
        )
    return RunOutcome(EXIT_BOARD, None, [])


def _session(
    cfg: HydrodConfig,
    source: str,
    driver: BoardDriver,
    built: Built,
    notifier: Notifier,
    held: _Held,
    log: Any,
    take_over: bool,
) -> RunOutcome:
    """Start-up in its safe order (handshake, scheduling, log, READY), then arm and run."""
    ident = _handshake(driver, take_over, log)
    if isinstance(ident, RunOutcome):
        return ident
    taken = _session_taken(driver)
    if taken is not None:
        log.warning("session_taken_over", **taken)
    log.info(
        "board_identified",
        driver=driver.describe(),
        board_id=ident.board_id,
        firmware=f"{ident.fw_major}.{ident.fw_minor}.{ident.fw_patch}",
        protocol_version=ident.protocol_version,
        command_timeout_ms=ident.command_timeout_ms,
    )
    held.rt = rt = apply_scheduling(cfg.scheduling)
    for warning in rt.warnings:
        log.warning("realtime_degraded", detail=warning)
    try:
        held.logger = logger = open_run_logger(
            cfg, built.controller, _metadata(cfg, source, driver, rt.as_metadata()), live=cfg.live
        )
    except OSError as exc:
        # Before ARM: nothing was commanded, and a run that cannot be logged must not start.
        why = exc.strerror or str(exc)
        say_error(
            log,
            "log_unwritable",
            f"hydrod: {source}: logging.directory {cfg.logging.directory}: cannot "
            f"create the run log: {why}",
            directory=str(cfg.logging.directory),
            error=why,
        )
        return RunOutcome(EXIT_CONFIG, None, [])
    notifier.ready(f"board {ident.board_id} identified on {driver.describe()}")
    loop = ControlLoop(
        cfg,
        driver,
        one_shot_core(cfg, built),
        logger,
        log,
        notifier=notifier,
        status_stream=status_stream_for(cfg.logging.status_line),
    )
    _install_signals(_stopper(loop))
    try:
        result = _arm_and_run(cfg, driver, loop, logger, ident, taken, log)
    finally:
        _install_signals(_ignore)  # stopping anyway: a second SIGTERM must not cut clean-up
    if result is None:
        return RunOutcome(EXIT_BOARD, None, logger.paths)
    return _finish(loop, logger, result, log)


def _arm_and_run(
    cfg: HydrodConfig,
    driver: BoardDriver,
    loop: ControlLoop,
    logger: RunLogger,
    ident: Identify,
    taken: dict[str, Any] | None,
    log: Any,
) -> LoopResult | None:
    """ARM, then the loop to its end; None if the board refused to arm (it is disarmed)."""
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
        say_error(
            log,
            "arm_refused",
            f"hydrod: the board refused to arm: {exc}",
            error=str(exc),
            disarmed=disarmed,
        )
        loop.event("arm_refused", reason=str(exc), disarmed=disarmed)
        return None
    if taken is not None:
        loop.event("session_taken_over", **taken)
    loop.event("armed", board_id=ident.board_id, session=driver.session)
    log.info(
        "armed",
        period_s=cfg.period_s,
        loop_period_s=cfg.loop_period_s,
        log=str(logger.paths[-1]) if logger.paths else None,
    )
    wall_s = None if cfg.duration_s is None else cfg.duration_s / cfg.time_scale
    return loop.run(wall_s)


def _finish(loop: ControlLoop, logger: RunLogger, result: LoopResult, log: Any) -> RunOutcome:
    """The `finished` line, the log closed; a run whose log failed is not clean."""
    if loop.status_stream is not None:
        loop.status_stream.write("\n")
    # A clean stop while a fault is held is not an error, but must not look like no fault.
    level = (
        log.error
        if result.exit_code != 0
        else log.warning
        if result.fault is not None
        else log.info
    )
    level("finished", **result.outcome_fields())
    exit_code = result.exit_code
    failure = logger.close()
    if failure is not None:
        # The logger never raises into the loop.
        say_error(
            log,
            "log_failure",
            f"hydrod: {failure.describe()}; {logger.lost} log records lost",
            error=failure.describe(),
            lost=logger.lost,
        )
        exit_code = exit_code or EXIT_FAULT
    return RunOutcome(
        exit_code, result, logger.paths, logger.writer_cpu_s, logger.writer_cpu_steady_per_sample_s
    )


def _session_taken(driver: BoardDriver) -> dict[str, Any] | None:
    """How this host's session took the board from another one, if it did (for the logs)."""
    answer = driver.session_answer
    if answer is None or answer.result not in (
        SessionResult.TAKEN_OVER_TIMEOUT,
        SessionResult.TAKEN_OVER_FORCED,
    ):
        return None
    return {
        "how": answer.result.name,
        "previous_session": answer.previous,
        "session": answer.session,
    }


def one_shot_core(cfg: HydrodConfig, built: Built) -> CycleCore:
    """`hydrod run`'s policy on the service's cycle core: armed and running the default
    experiment (the config's reference and controller) from the first cycle, its estimates
    fresh; the run's duration and its fault policy are the loop's (`fault_policy`)."""
    params = controller_params(cfg)
    core = CycleCore(cfg, state=State.IDLE, params=params)
    core.arm(0)
    core.start(
        0,
        Plan(
            DEFAULT_EXPERIMENT,
            params,
            built.reference,
            bool(getattr(cfg.reference, "relative_to_start", True)),
            estimates="fresh",
        ),
    )
    return core


def open_run_logger(
    cfg: HydrodConfig,
    controller: Controller | Layout | AnyControllerLayout,
    metadata: Mapping[str, Mapping[str, str]],
    *,
    prefix: str | None = None,
    live: LiveConfig | None = None,
    **logger_kw: Any,
) -> RunLogger:
    """The run's MCAP logger as the daemon opens it: the sample channel of the record layout
    (the controller's, hydrod.cycle.sample_layout, or a given one: its schema, and its
    flattening as the encoder, run in the writer thread), with cfg.logging's directory, flush
    interval, rotation and prefix (or `prefix`); feeding `hydrod live` if `live.enabled`.
    `logger_kw`: more RunLogger arguments (a test's `opener`)."""
    layout = sample_layout(controller) if isinstance(controller, Controller) else controller
    tap = LiveTap(live.socket) if live is not None and live.enabled else None
    return RunLogger(
        cfg.logging.directory,
        sample_schema=layout.json_schema(),
        sample_encoder=layout.flatten,
        metadata=metadata,
        flush_interval_s=cfg.logging.flush_interval_s,
        rotate_bytes=cfg.logging.rotate_bytes,
        rotate_s=cfg.logging.rotate_s,
        prefix=cfg.logging.prefix if prefix is None else prefix,
        live=tap,
        live_period_s=live.period_s if live is not None else DEFAULT_LIVE_PERIOD_S,
        **logger_kw,
    )


def _metadata(
    cfg: HydrodConfig, source: str, driver: BoardDriver, rt: dict[str, str]
) -> dict[str, dict[str, str]]:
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
        "session": f"{driver.session:#06x}",
    }
    if ident is not None:
        run.update(
            board_id=str(ident.board_id),
            firmware=f"{ident.fw_major}.{ident.fw_minor}.{ident.fw_patch}",
            protocol_version=str(ident.protocol_version),
            command_timeout_ms=str(ident.command_timeout_ms),
        )
    run.update({f"rt_{k}": v for k, v in rt.items()})
    return {
        "config": {
            "json": json.dumps(resolved_data(cfg)),
            "yaml": resolved_yaml(cfg),
            "source": source,
        },
        "run": run,
    }


_STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class _StartupInterrupted(Exception):  # noqa: N818 - a stop request, not an error
    """SIGTERM/SIGINT during start-up (raised from the handler, out of whatever blocking call
    was waiting: a board process start, a handshake): the clean-up runs and exit is 0."""

    def __init__(self, signame: str) -> None:
        super().__init__(signame)
        self.signame = signame


def _interrupt(signum: int, frame: FrameType | None) -> None:
    if stop_is_deferred():  # creating something the clean-up must find: after that block
        defer_stop(signum)
        return
    raise _StartupInterrupted(signal.Signals(signum).name)


def _ignore(signum: int, frame: FrameType | None) -> None:
    """During clean-up: the process is stopping already."""


def _stopper(loop: ControlLoop) -> dict[int, _Handler]:
    def stop(signum: int, frame: FrameType | None) -> None:
        loop.request_stop(signal.Signals(signum).name)

    def reset(signum: int, frame: FrameType | None) -> None:
        loop.request_reset()

    return {signal.SIGTERM: stop, signal.SIGINT: stop, signal.SIGUSR1: reset}


def _install_signals(handlers: dict[int, _Handler] | _Handler) -> dict[int, _Handler]:
    """Install `handlers` (one per signal, or one handler for SIGTERM and SIGINT); returns the
    ones they replace. Outside the main thread (tests) signals cannot be handled: a no-op."""
    table = handlers if isinstance(handlers, dict) else dict.fromkeys(_STOP_SIGNALS, handlers)
    previous: dict[int, _Handler] = {}
    for sig, handler in table.items():
        with contextlib.suppress(ValueError):
            previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_signals(previous: dict[int, _Handler]) -> None:
    for sig, handler in previous.items():
        with contextlib.suppress(ValueError):
            signal.signal(sig, handler)
