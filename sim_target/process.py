"""The virtual board as its own process: the I/O around `SimCore`.

Opens the transport from the config (a python-can bus with this board's node id, udp_multicast
bound to its group by firmware_protocol.udp_multicast, or a serial device path such as a pty
slave), logs `board_ready`, then runs one event loop: receive with a
timeout up to the next deadline (heartbeat, watchdog, a delayed reply, a scheduled fault),
hand each message to the core, put what is due on the wire. SIGTERM / SIGINT: valve null,
transport closed, exit 0.

Exit codes: 0 clean stop, 2 bad config, 3 transport could not be opened or was lost.
"""

from __future__ import annotations

import gc
import signal
import statistics
import sys
import time
from collections import deque
from collections.abc import Sequence
from types import FrameType
from typing import Any

import can
import structlog
from pydantic import ValidationError

from firmware_protocol import CanDecoder, CanLink, Link, LinkError, SerialLink, SessionResult, Sync
from firmware_protocol.udp_multicast import open_bus
from sim_target.board import discrete_period_s
from sim_target.config import (
    CanTransport,
    SerialTransport,
    SimConfig,
    SimConfigError,
    format_validation_error,
    load_sim_config,
)
from sim_target.control import ControlServer
from sim_target.core import SimCore, parse_fault
from sim_target.faults import Outgoing
from sim_target.plants.base import Plant
from sim_target.wire import can_frames, serial_bytes

#: Upper bound of one wait, so control requests and signals are served within it.
_MAX_WAIT_S = 0.02
#: A transport that keeps failing this long is gone (e.g. the other end of a pty closed).
_LINK_LOST_S = 2.0

log = structlog.get_logger("sim_target")


def configure_logging() -> None:
    """structlog: JSON lines to stderr, or a console rendering when stderr is a tty."""
    renderer: Any = (
        structlog.dev.ConsoleRenderer()
        if sys.stderr.isatty()
        else structlog.processors.JSONRenderer()
    )
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=False,
    )


def build_plant(config: SimConfig) -> Plant[Any]:
    plant: Plant[Any] = config.plant.build()
    return plant


def warm_up(plant: Plant[Any], config: SimConfig) -> None:
    """One throw-away step, so a JIT-compiled plant is compiled before the board is ready
    (the first SYNC must be answered within SYNC_REPLY_MAX_US, not after a compile)."""
    dt_s = discrete_period_s(plant) or config.sample_period_s
    plant.step(plant.initial_state(config.y0_mm), 0.0, dt_s)


def now_us() -> int:
    return time.monotonic_ns() // 1000


class _Stats:
    """Mean, max and the median of the most recent values (bounded memory)."""

    def __init__(self, keep: int = 1024) -> None:
        self.n = 0
        self.total = 0
        self.max = 0
        self._recent: deque[int] = deque(maxlen=keep)

    def add(self, value: int) -> None:
        self.n += 1
        self.total += value
        self.max = max(self.max, value)
        self._recent.append(value)

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else 0.0

    @property
    def median(self) -> float:
        return float(statistics.median(self._recent)) if self._recent else 0.0


class StopRequest:
    """Set by SIGTERM / SIGINT; installed before start-up so a signal during it is clean too."""

    def __init__(self) -> None:
        self.signal_name: str | None = None

    def __bool__(self) -> bool:
        return self.signal_name is not None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.signal_name = signal.Signals(signum).name

    def install(self) -> None:
        signal.signal(signal.SIGTERM, self)
        signal.signal(signal.SIGINT, self)


class BoardProcess:
    """One running board: transport, control channel and core."""

    def __init__(self, config: SimConfig, stop: StopRequest | None = None) -> None:
        self.config = config
        self._stop = stop if stop is not None else StopRequest()
        self.plant = build_plant(config)
        warm_up(self.plant, config)
        self._bus: can.BusABC | None = None
        self._port: Any = None
        self.link = self._open_transport()
        self.serial = isinstance(config.transport, SerialTransport)
        self.core = SimCore(config, self.plant, start_us=now_us(), serial=self.serial)
        self.control = ControlServer(config.control_socket) if config.control_socket else None
        self.sent = 0
        #: decode-to-sent time of SYNC replies (the board side of SYNC_REPLY_MAX_US)
        self._reply_us = _Stats()
        self._logged_state = self.core.board.state
        self._logged_fault = self.core.board.fault
        self._logged_sessions = 0
        # Longer than the command timeout, so a board whose host vanished with its end of the
        # wire has tripped (and logged) its watchdog before it gives up on the transport.
        self._link_lost_s = max(_LINK_LOST_S, 2 * config.command_timeout_ms / 1000)

    def _open_transport(self) -> Link:
        t = self.config.transport
        if isinstance(t, CanTransport):
            kwargs: dict[str, Any] = dict(t.bus_kwargs)
            if t.bitrate is not None:
                kwargs["bitrate"] = t.bitrate
            kwargs.setdefault("can_filters", CanDecoder(t.node_id, accept="host").can_filters())
            self._bus = open_bus(t.interface, t.channel, **kwargs)
            return CanLink(self._bus, t.node_id, role="board")
        import serial

        self._port = serial.Serial(t.port, baudrate=t.baud, timeout=0)
        return SerialLink(self._port, role="board")

    def transport_details(self) -> dict[str, Any]:
        t = self.config.transport
        if isinstance(t, CanTransport):
            return {
                "transport": "can",
                "interface": t.interface,
                "channel": t.channel,
                "node_id": t.node_id,
                "bitrate": t.bitrate,
                "bus_kwargs": {k: v for k, v in t.bus_kwargs.items() if k != "can_filters"},
            }
        return {"transport": "serial", "port": t.port, "baud": t.baud}

    # ---- wire ----------------------------------------------------------------------------

    def _send(self, out: Outgoing) -> None:
        if out.corrupt == "none":
            self.link.send(out.msg)
        elif self.serial:
            # Written under the link: the link's encoder cannot produce a bad frame.
            self._port.write(serial_bytes(out))
        else:
            assert self._bus is not None and isinstance(self.config.transport, CanTransport)
            for frame in can_frames(out, self.config.transport.node_id):
                self._bus.send(frame)
        self.sent += 1

    def _flush(self) -> None:
        self._log_changes()
        for out in self.core.due(now_us()):
            self._send(out)

    def _log_changes(self) -> None:
        """Log every state change and fault latch/clear (the record a HIL test reads)."""
        b = self.core.board
        state, fault = b.state, b.fault
        if fault != self._logged_fault:
            if fault.name == "NONE":
                log.info("fault_cleared", was=self._logged_fault.name)
            else:
                log.warning(
                    "fault_latched",
                    fault=fault.name,
                    info=b.fault_info,
                    valve_volts=b.valve_volts,
                    board_time_us=b.board_time_us(now_us()),
                )
            self._logged_fault = fault
        if b.sessions_answered != self._logged_sessions and b.last_session is not None:
            # Every HELLO decision of this board's version; a refusal or a forced take-over
            # is a warning: another host meant to command this board.
            answer = b.last_session
            quiet = answer.result in (SessionResult.ACCEPTED, SessionResult.RESUMED)
            (log.info if quiet else log.warning)(
                "session",
                result=answer.result.name,
                session=f"{answer.session:#06x}",
                owner=f"{answer.owner:#06x}",
                previous=f"{answer.previous:#06x}",
                state=answer.state.name,
            )
            self._logged_sessions = b.sessions_answered
        if state != self._logged_state:
            log.info(
                "state_changed",
                state=state.name,
                was=self._logged_state.name,
                valve_volts=b.valve_volts,
            )
            self._logged_state = state

    # ---- control -------------------------------------------------------------------------

    def _on_control(self, request: dict[str, Any]) -> dict[str, Any]:
        if "fault" in request:
            try:
                fault = parse_fault(request["fault"])
            except ValidationError as exc:
                return {"ok": False, "error": format_validation_error(exc, "fault")}
            self.core.inject(fault, now_us())
            log.info("fault_injected", fault=fault.model_dump())
            return {"ok": True}
        if request.get("status"):
            return {"ok": True, "status": self.status()}
        keys = sorted(request)
        return {"ok": False, "error": f"unknown request {keys}: expected 'fault' or 'status'"}

    def status(self) -> dict[str, Any]:
        b = self.core.board
        s = self.core.shaper
        return {
            "state": b.state.name,
            "fault": b.fault.name,
            "valve_volts": b.valve_volts,
            "syncs": b.syncs,
            "valid_cmds": b.valid_cmds,
            "stale_cmds": b.stale_cmds,
            "owner_session": b.owner,
            "foreign_frames": b.foreign_frames,
            "y_mm": b.plant_outputs.y_mm,
            "plant_time_us": b.plant_time_us,
            "dropped": s.dropped,
            "delayed": s.delayed,
            "corrupted": s.corrupted,
            "silenced": s.silenced,
            "silent": s.silent,
            "sent": self.sent,
            "link_errors": self.link.error_count,
            "link_errors_by_kind": dict(self.link.error_counts),
            "sync_reply_us_mean": round(self._reply_us.mean, 1),
            "sync_reply_us_median": self._reply_us.median,
            "sync_reply_us_max": self._reply_us.max,
        }

    # ---- loop ----------------------------------------------------------------------------

    def run(self) -> int:
        self._stop.install()
        c = self.config
        log.info(
            "board_ready",
            **self.transport_details(),
            plant=c.plant.name,
            mass=c.plant.mass,
            timing=c.timing,
            board_id=c.board_id,
            firmware=c.firmware_version,
            protocol_version=c.protocol_version,
            command_timeout_ms=c.command_timeout_ms,
            control_socket=c.control_socket,
        )
        failing_since: float | None = None
        code = 0
        # Start-up objects (imports, numba, pydantic schemas) never die: keep them out of the
        # collector's scans, so a collection does not land in a SYNC reply.
        gc.collect()
        gc.freeze()
        try:
            while not self._stop:
                try:
                    t = now_us()
                    if t >= self.core.next_deadline_us():
                        self.core.tick(t)
                    self._flush()
                    if self.control is not None:
                        self.control.poll(self._on_control)
                        self._flush()
                    wait_s = (self.core.next_deadline_us() - now_us()) / 1e6
                    msg = self.link.recv(min(max(wait_s, 0.0), _MAX_WAIT_S))
                    if msg is not None:
                        t_rx = now_us()
                        self.core.handle(msg, t_rx)  # type: ignore[arg-type]
                        self._flush()
                        if isinstance(msg, Sync):
                            self._reply_us.add(now_us() - t_rx)
                    failing_since = None
                except (LinkError, OSError, can.CanError) as exc:
                    if failing_since is None:
                        failing_since = time.monotonic()
                        log.warning("link_error", error=str(exc))
                    elif time.monotonic() - failing_since > self._link_lost_s:
                        log.error("link_lost", error=str(exc), **self.transport_details())
                        code = 3
                        break
                    self._log_changes()
                    time.sleep(0.05)
        finally:
            self.shutdown(code)
        return code

    def shutdown(self, code: int) -> None:
        board = self.core.board
        # A board that stops drives its valve to null before anything else.
        board.power_down()
        self.link.close()
        if self.control is not None:
            self.control.close()
        log.info(
            "board_stopped",
            reason=self._stop.signal_name or ("error" if code else "stop"),
            exit_code=code,
            **self.status(),
        )


def run(config_path: str | Sequence[str]) -> int:
    """Load the config (one file, or layered files), run the board until SIGTERM / SIGINT; the
    process exit status."""
    configure_logging()
    stop = StopRequest()
    stop.install()
    try:
        config = load_sim_config(config_path)
    except SimConfigError as exc:
        log.error("config_invalid", path=exc.source, errors=exc.errors)
        print(f"sim_target: {exc}", file=sys.stderr)
        return 2
    return serve(config, stop)


def serve(config: SimConfig, stop: StopRequest | None = None) -> int:
    """Run the board of a validated config until SIGTERM / SIGINT; the process exit status."""
    if stop is None:
        configure_logging()
        stop = StopRequest()
        stop.install()
    try:
        proc = BoardProcess(config, stop)
    except (ValueError, TypeError) as exc:  # a plant's from_config refusing its mapping
        log.error("config_invalid", error=str(exc))
        print(f"sim_target: invalid config: {exc}", file=sys.stderr)
        return 2
    except (OSError, can.CanError, LinkError) as exc:
        log.error("transport_failed", error=str(exc))
        print(f"sim_target: cannot open the transport: {exc}", file=sys.stderr)
        return 3
    return proc.run()


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m sim_target", description="Run the virtual DSP/DAQ board."
    )
    parser.add_argument(
        "--config",
        required=True,
        action="append",
        help="YAML file (a SimConfig, or a `sim:` section); repeat to layer files",
    )
    args = parser.parse_args(argv)
    return run(args.config)
