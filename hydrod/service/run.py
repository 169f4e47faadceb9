"""`hydrod serve`: the wiring of the service (config -> logs, socket, driver, loop).

Start-up order, and why:
1. the config is checked whole (the experiments too): a bad one exits 2 before anything;
2. the service log opens (every cycle from the first is logged, CONNECTING included);
3. the socket is bound (0660, its group): an operator can ask the status while it connects;
   a socket served by another hydrod is an error (exit 2), a stale one is replaced;
4. the board: `start()` (a virtual board process for `link.kind: sim`), then the loop itself
   connects, in CONNECTING, with backoff, for as long as it takes; READY=1 once IDLE. It never
   arms by itself: after any (re)start, a crash and systemd's restart included, the valve
   stays null until an operator's `arm`;
5. real-time scheduling, GC freeze, signals: SIGTERM/SIGINT stop (valve null, disarm, the
   experiment's file closed, STOPPING=1, exit 0), SIGHUP reloads (as `hydrod ctl reload`).

A fault never ends the process: it latches in FAULT and waits for `reset-fault`. Exit status:
0 after a stop, 2 a bad config, socket or log directory, 3 the virtual board process could
not be started.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import structlog

from hydrod.config import HydrodConfig, controller_params
from hydrod.control import ControlConfigError
from hydrod.cycle import CycleCore
from hydrod.daemon import (
    EXIT_BOARD,
    EXIT_CONFIG,
    EXIT_OK,
    _metadata,
    build_control,
    with_overrides,
)
from hydrod.drivers import BoardDriver, DriverError, make_driver
from hydrod.lifecycle import Command, State
from hydrod.logs.setup import configure_logging
from hydrod.loop import ControlLoop, status_stream_for
from hydrod.priority import below_the_loop
from hydrod.runtime import (
    Notifier,
    RuntimeReport,
    apply_scheduling,
    freeze_gc,
)
from hydrod.service.access import Peer
from hydrod.service.engine import ServiceEngine, Submitted
from hydrod.service.experiments import check_experiments
from hydrod.service.logs import ServiceLogs
from hydrod.service.protocol import Request
from hydrod.service.server import ControlServer, SocketError

#: The GIL switch interval under the service: a server thread holding the interpreter when
#: the loop wakes gives it up within this (CPython's default is 5 ms).
SWITCH_INTERVAL_S = 0.0005


def pinned(
    socket_path: Path | None, log_dir: str | Path | None
) -> Callable[[HydrodConfig], HydrodConfig]:
    """The command line's overrides (--socket, --log-dir), for the config and its reloads."""

    def pin(cfg: HydrodConfig) -> HydrodConfig:
        cfg = with_overrides(cfg, log_dir=log_dir)
        if socket_path is not None:
            service = cfg.service.model_copy(update={"socket": socket_path})
            cfg = cfg.model_copy(update={"service": service})
        return cfg

    return pin


def run_service(
    cfg: HydrodConfig,
    *,
    source: str,
    socket_path: Path | None = None,
    log_dir: str | Path | None = None,
    configure_logs: bool = True,
) -> int:
    """Serve until stopped (module docstring); returns the exit status."""
    if configure_logs:
        configure_logging(json=cfg.logging.json_logs, level=cfg.logging.level)
    if _invalid(cfg, source):
        return EXIT_CONFIG
    pin = pinned(socket_path, log_dir)
    cfg = pin(cfg)
    driver = make_driver(cfg.link)
    rt_meta: dict[str, str] = {}

    def metadata(c: HydrodConfig, kind: str) -> dict[str, dict[str, str]]:
        meta = _metadata(c, source, driver, rt_meta)
        meta["run"]["log_kind"] = kind
        return meta

    try:
        logs = ServiceLogs(cfg, lambda kind: metadata(cfg, kind))
    except OSError as exc:
        print(
            f"hydrod: {source}: logging.directory {cfg.logging.directory}: cannot create "
            f"the service log: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    parts = _Parts(driver, logs, Notifier())
    parts.engine = ServiceEngine(cfg, source, logs, parts.notifier, metadata)
    parts.engine.pin = pin
    try:
        return _serve(cfg, parts, rt_meta)
    finally:
        parts.close()


def _invalid(cfg: HydrodConfig, source: str) -> bool:
    """The whole config's problems (experiments and controller too), printed; any?"""
    problems = check_experiments(cfg)
    try:
        build_control(cfg)
    except ControlConfigError as exc:
        problems.insert(0, f"controller: {exc}")
    if problems:
        print(
            f"hydrod: {source}: invalid config\n" + "\n".join(f"  {p}" for p in problems),
            file=sys.stderr,
        )
    return bool(problems)


@dataclass
class _Parts:
    """What the service set up, closed in order on every way out."""

    driver: BoardDriver
    logs: ServiceLogs
    notifier: Notifier
    engine: ServiceEngine | None = None
    server: ControlServer | None = None
    rt: RuntimeReport | None = None

    def close(self) -> None:
        # Each clean-up runs even if one before it raises: the board process must stop and
        # the PM QoS request must not outlive the service.
        self.notifier.stopping()
        try:
            if self.server is not None:
                self.server.close()
            self.logs.close()
        finally:
            try:
                self.driver.shutdown()
            finally:
                if self.rt is not None:
                    self.rt.release()
                self.notifier.close()


def _serve(cfg: HydrodConfig, parts: _Parts, rt_meta: dict[str, str]) -> int:
    log = structlog.get_logger("hydrod")
    engine = parts.engine
    assert engine is not None
    try:
        parts.server = ControlServer(
            cfg.service.socket, engine, mode=cfg.service.socket_mode, group=cfg.service.socket_group
        )
    except SocketError as exc:
        print(f"hydrod: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    driver = parts.driver
    try:
        driver.start()
    except DriverError as exc:
        print(
            f"hydrod: the board could not be started ({driver.describe()}): {exc}", file=sys.stderr
        )
        return EXIT_BOARD
    parts.rt = apply_scheduling(cfg.scheduling)
    rt_meta.update(parts.rt.as_metadata())
    for warning in parts.rt.warnings:
        log.warning("realtime_degraded", detail=warning)
    parts.server.start()  # after it: on the loop's CPU, one priority below (below_the_loop)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    core = CycleCore(cfg, state=State.CONNECTING, params=controller_params(cfg), service=True)
    loop = ControlLoop(
        cfg,
        driver,
        core,
        parts.logs,
        log,
        notifier=parts.notifier,
        engine=engine,
        status_stream=status_stream_for(cfg.logging.status_line),
    )
    log.info(
        "serving",
        socket=str(cfg.service.socket),
        driver=driver.describe(),
        log=str(parts.logs.paths[-1]) if parts.logs.paths else None,
    )
    if cfg.scheduling.gc_freeze:
        freeze_gc()
    previous = _install_signals(loop, engine)
    try:
        result = loop.run(None)
    finally:
        _restore_signals(previous)
    if loop.status_stream is not None:
        loop.status_stream.write("\n")
    log.info("finished", **result.outcome_fields())
    return EXIT_OK


def reload_in_background(engine: ServiceEngine) -> None:
    """SIGHUP: validate the file in a helper thread, then let the loop apply it (as `hydrod
    ctl reload`, with the service's own uid); the outcome is logged."""
    log = structlog.get_logger("hydrod")

    def work() -> None:
        below_the_loop()
        req = Request(Command.RELOAD)
        answer: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        prepared = engine.prepare(req)
        engine.requests.put(
            Submitted(req, Peer(os.getpid(), os.getuid(), os.getgid()), answer.put, prepared)
        )
        with contextlib.suppress(queue.Empty):
            out = answer.get(timeout=engine.cfg.service.answer_timeout_s)
            log.info("reload", ok=out["ok"], result=out.get("message") or out.get("error"))

    threading.Thread(target=work, name="hydrod-reload", daemon=True).start()


_Handler = Any


def _install_signals(loop: ControlLoop, engine: ServiceEngine) -> dict[int, _Handler]:
    def stop(signum: int, frame: FrameType | None) -> None:
        loop.request_stop(signal.Signals(signum).name)

    def reload(signum: int, frame: FrameType | None) -> None:
        reload_in_background(engine)

    previous: dict[int, _Handler] = {}
    for sig, handler in ((signal.SIGTERM, stop), (signal.SIGINT, stop), (signal.SIGHUP, reload)):
        with contextlib.suppress(ValueError):  # not the main thread (tests): none
            previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_signals(previous: dict[int, _Handler]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)
