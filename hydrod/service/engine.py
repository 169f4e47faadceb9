"""What the control loop does for the service at each cycle boundary (in the loop's thread).

The operator interface (hydrod.service.server) runs in its own threads and never touches the
driver: it parses and authorises a request, validates what can be validated without the
loop (an experiment and its overrides, a reference, a reloaded config), and puts it on
`ServiceEngine.requests`. The loop calls `boundary` after every cycle, outside the timed
part: due transitions first (an experiment's end), then every waiting request, each decided
by the pure state machine (hydrod.lifecycle.decide), then the board command it needs (ARM,
DISARM, RESET_FAULT: the loop's thread is the driver's only user), then the cycle core's
hook, which takes effect at the next cycle; each is logged as an event with that cycle (the
inputs hydrod replay applies there) and answered with the resulting state. Then the status
snapshot is published: one immutable object, replaced by a plain assignment, which the
server reads without a lock.

systemd: READY=1 once IDLE the first time, STATUS= on every state change (from the loop,
never blocking), RELOADING=1 with MONOTONIC_USEC when a reload begins and READY=1 when it
was applied or refused.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import structlog

from firmware_protocol.errors import ProtocolError
from firmware_protocol.messages import CommandResult, Identify
from hydrod.config import ConfigError, HydrodConfig, load_config
from hydrod.control import ControlConfigError, ControllerParams
from hydrod.control.params import Mode
from hydrod.control.reference import Reference
from hydrod.control.transfer import params_to_dict
from hydrod.drivers.base import DriverError
from hydrod.lifecycle import Command, LatchedFault, Situation, State, Verdict, decide
from hydrod.runtime import Notifier
from hydrod.service.access import Peer
from hydrod.service.experiments import (
    ExperimentError,
    Resolved,
    check_experiments,
    duration_cycles,
    plan_of,
    resolve,
    start_estimates,
)
from hydrod.service.logs import ServiceLogs, json_meta
from hydrod.service.protocol import Request, refusal, success

if TYPE_CHECKING:
    from hydrod.loop import ControlLoop

#: How long a DISARM / ARM ack may take when a command asks for it (s).
COMMAND_ACK_S = 1.0
#: While no experiment runs, the cyclic garbage is collected this often (s).
GC_INTERVAL_S = 60.0


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The status the loop publishes after every cycle (read by `status` / `watch`)."""

    state: str
    cycle: int
    wall_ns: int
    mode: str | None
    y_mm: float | None = None
    r_mm: float | None = None
    e_mm: float | None = None
    w_volts: float | None = None
    dac_counts: int = 0
    fault: dict[str, Any] | None = None
    experiment: dict[str, Any] | None = None
    link: str = "down"
    board_id: int | None = None
    samples: int = 0
    missed: int = 0
    skipped: int = 0
    config: str = ""

    def as_dict(self) -> dict[str, Any]:
        # Shallow: the nested values are plain dicts already, never changed once published.
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def line(self) -> str:
        """The one-line status of `hydrod ctl watch` and `status`."""

        def num(v: float | None, fmt: str) -> str:
            return "-" if v is None or not math.isfinite(v) else format(v, fmt)

        parts = [
            f"{self.state:<10}",
            f"cycle {self.cycle}",
            f"mode {self.mode or '-'}",
            f"y {num(self.y_mm, '.3f')} mm",
            f"r {num(self.r_mm, '.3f')} mm",
            f"e {num(self.e_mm, '+.3f')} mm",
            f"w {num(self.w_volts, '+.2f')} V",
            f"link {self.link}",
        ]
        if self.experiment is not None:
            e = self.experiment
            left = e.get("remaining_s")
            parts.append(
                f"experiment {e['name']} {e['elapsed_s']:.1f} s"
                + ("" if left is None else f" ({left:.1f} s left)")
            )
        if self.fault is not None:
            parts.append(f"fault {self.fault['reason']} at cycle {self.fault['cycle']}")
        return "  ".join(parts)


@dataclass(slots=True)
class Submitted:
    """A request on its way to the loop, with what the server already validated."""

    request: Request
    peer: Peer
    #: delivers the loop's answer (called in the loop's thread: must not block)
    answer: Callable[[dict[str, Any]], None]
    prepared: Any = None


@dataclass(slots=True)
class Note:
    """An event the server wants logged (in the loop's thread, to the active log)."""

    kind: str
    fields: dict[str, Any] = field(default_factory=dict)


class ServiceEngine:
    """The loop's service half (module docstring)."""

    def __init__(
        self,
        cfg: HydrodConfig,
        source: str,
        logs: ServiceLogs,
        notifier: Notifier,
        metadata: Callable[[HydrodConfig, str], dict[str, dict[str, str]]],
    ) -> None:
        self.cfg = cfg
        self.source = source
        self.logs = logs
        self.notifier = notifier
        self._metadata = metadata
        self.log = structlog.get_logger("hydrod")
        self.requests: queue.SimpleQueue[Submitted | Note] = queue.SimpleQueue()
        self.snapshot = Snapshot(
            State.CONNECTING.name, 0, time.time_ns(), cfg.controller.mode, config=source
        )
        self.running: Resolved | None = None
        self.running_log: Path | None = None
        self.link_up = False
        self.attempt = 0
        self.board_id: int | None = None
        self.board_hello = False  # the board lost its session (reset): HELLO before ARM
        self._ready = False
        self._last_state: State | None = None
        self._reload_lock = threading.Lock()
        self._collect_due = False
        self._collect_at = time.monotonic() + GC_INTERVAL_S
        #: what the command line overrode (--socket, --log-dir), applied to a reloaded file too
        self.pin: Callable[[HydrodConfig], HydrodConfig] = lambda c: c

    # ---- the loop's side ----------------------------------------------------------------

    def boundary(self, loop: ControlLoop, next_cycle: int) -> None:
        """Between cycles: due transitions, waiting requests, status (module docstring)."""
        core = loop.core
        for _, fields in core.tick(next_cycle):
            self._experiment_over(loop, next_cycle, fields)
        while True:
            try:
                item = self.requests.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, Note):
                loop.event(item.kind, cycle=next_cycle, **item.fields)
            else:
                self._handle(loop, item, next_cycle)
        self._state_changed(loop)
        self.publish(loop)
        self._collect(core.state)

    def _collect(self, state: State) -> None:
        """The cyclic garbage of what ended (an experiment's logger and controllers, a
        reload): freeze_gc() leaves the oldest generation to be collected next to never, which
        over 1000 experiments held 3.7 MB of it (bench/service_soak.py). Collected at the
        boundary after an experiment ended and once a minute while none runs; never during
        one (its cycles' timing is untouched). Frozen start-up objects are not scanned: a
        collection with nothing to do takes microseconds."""
        now = time.monotonic()
        if state is State.RUNNING or not (self._collect_due or now >= self._collect_at):
            return
        self._collect_due = False
        self._collect_at = now + GC_INTERVAL_S
        gc.collect()

    def connected(self, loop: ControlLoop, ident: Identify, next_cycle: int) -> None:
        """The board answered HELLO (at start or after a reconnect)."""
        self.link_up = True
        self.attempt = 0
        self.board_id = ident.board_id
        self.board_hello = False
        loop.core.connected(next_cycle)
        self._state_changed(loop)
        if not self._ready and loop.core.state in (State.IDLE, State.FAULT):
            self._ready = True
            self.notifier.ready(self._status_text(loop))
        self.publish(loop)

    def link_down(self, loop: ControlLoop) -> None:
        self.link_up = False
        self.publish(loop)

    def connect_failed(self, loop: ControlLoop, attempt: int) -> None:
        self.attempt = attempt
        self.publish(loop)

    def stopping(self, loop: ControlLoop) -> None:
        """The service is on its way out: answer what is waiting, end the experiment."""
        while True:
            try:
                item = self.requests.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, Submitted):
                item.answer(
                    refusal(
                        State.STOPPING.name,
                        "refused: STOPPING: the service is shutting down",
                        item.request.id,
                    )
                )
        if self.running is not None:
            self._finish_experiment(loop, loop.cycle, "service stopped")

    def publish(self, loop: ControlLoop) -> None:
        core = loop.core
        rec = loop.last_record
        y = r = e = w = None
        dac = 0
        if rec is not None:
            y = rec.y_mm
            dac = rec.dac_counts
            w = dac * core.cal.dac_volts_per_count
            if rec.control is not None:
                r, e = rec.control.r_mm, rec.control.e_mm
        fault = None
        if core.latched is not None:
            f = core.latched
            fault = {
                "reason": f.reason.name,
                "code": int(f.reason),
                "cycle": core.latched_cycle,
                "detail": f.detail,
                "board_code": f.board_code.name,
            }
        exp = None
        if self.running is not None:
            elapsed = (loop.cycle - core.experiment_cycle) * core.cfg.period_s
            left = (
                None
                if core.experiment_end is None
                else max(0.0, (core.experiment_end - loop.cycle) * core.cfg.period_s)
            )
            exp = {
                "name": self.running.name,
                "started_cycle": core.experiment_cycle,
                "elapsed_s": elapsed,
                "remaining_s": left,
                "log": str(self.running_log) if self.running_log else None,
            }
        link = (
            "up"
            if self.link_up
            else (f"reconnecting (attempt {self.attempt})" if self.attempt else "down")
        )
        self.snapshot = Snapshot(
            core.state.name,
            loop.cycle,
            time.time_ns(),
            core.params.mode if core.params is not None else None,
            y,
            r,
            e,
            w,
            dac,
            fault,
            exp,
            link,
            self.board_id,
            core.samples,
            core.missed,
            loop.skipped,
            self.source,
        )

    # ---- requests -----------------------------------------------------------------------

    def situation(self, loop: ControlLoop) -> Situation:
        core = loop.core
        f = core.latched
        fault = None if f is None else LatchedFault(f.reason.name, core.latched_cycle, f.detail)
        rec = loop.last_record
        y = None if rec is None or rec.y_mm is None else rec.y_mm
        s = core.cfg.safety
        return Situation(
            core.state,
            fault,
            self.link_up,
            self.running.name if self.running is not None else None,
            y,
            (s.position_min_mm, s.position_max_mm),
        )

    def _handle(self, loop: ControlLoop, item: Submitted, k: int) -> None:
        req = item.request
        verdict = decide(self.situation(loop), req.command)
        if not verdict.accepted:
            answer = refusal(loop.core.state.name, verdict.text, req.id)
        else:
            handler = getattr(self, "_do_" + req.command.name.lower())
            try:
                answer = handler(loop, item, verdict, k)
            except (ControlConfigError, ExperimentError, ValueError) as exc:
                answer = refusal(loop.core.state.name, f"refused: {exc}", req.id)
        loop.event(
            "command",
            cycle=k,
            cmd=req.command.value,
            uid=item.peer.uid,
            user=item.peer.user,
            ok=answer["ok"],
            result=answer.get("message") or answer.get("error"),
        )
        self.log.info(
            "command",
            cmd=req.command.value,
            uid=item.peer.uid,
            ok=answer["ok"],
            result=answer.get("message") or answer.get("error"),
        )
        self._state_changed(loop)
        self.publish(loop)
        item.answer(answer)

    def _ok(self, loop: ControlLoop, item: Submitted, message: str, **extra: Any) -> dict[str, Any]:
        return success(loop.core.state.name, message, item.request.id, **extra)

    def _no(self, loop: ControlLoop, item: Submitted, error: str) -> dict[str, Any]:
        return refusal(loop.core.state.name, error, item.request.id)

    def _do_arm(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        if v.noop:
            return self._ok(loop, item, v.text)
        drv = loop.driver
        try:
            with loop.cover(self._board_wait_s(loop, 2)):
                if self.board_hello:
                    drv.handshake()
                    self.board_hello = False
                drv.arm()
        except DriverError as exc:
            with loop.cover(COMMAND_ACK_S + 1.0):
                disarmed = drv.disarm(COMMAND_ACK_S)
            loop.event("arm_refused", cycle=k, reason=str(exc), disarmed=disarmed)
            return self._no(loop, item, f"refused: the board refused ARM: {exc}")
        loop.core.arm(k)
        loop.event("armed", cycle=k, uid=item.peer.uid)
        return self._ok(loop, item, v.text)

    @staticmethod
    def _board_wait_s(loop: ControlLoop, exchanges: int) -> float:
        """The longest `exchanges` board handshakes can take (the watchdog cover's bound)."""
        return exchanges * loop.cfg.link.handshake_timeout_s + 1.0

    def _do_hold(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        if v.noop:
            return self._ok(loop, item, v.text)
        loop.core.hold(k)
        loop.event("hold", cycle=k, uid=item.peer.uid)
        self._finish_experiment(loop, k, "hold")
        return self._ok(loop, item, v.text)

    def _do_start(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        resolved: Resolved = item.prepared
        core = loop.core
        estimates = start_estimates(resolved.definition, resolved.cfg)
        plan = plan_of(
            resolved.name, resolved.cfg, estimates, resolved.then, duration_cycles(resolved.cfg)
        )
        carried = core.carried_estimates()
        started = {
            "experiment": resolved.name,
            "uid": item.peer.uid,
            "user": item.peer.user,
            "overrides": resolved.overrides,
            "estimates": estimates if isinstance(estimates, str) else estimates.as_dict(),
            "carried": None if carried is None else carried.as_dict(),
            "duration_cycles": plan.duration_cycles,
            "then": plan.then.name,
        }
        meta = self._metadata(resolved.cfg, "experiment")
        meta["experiment"] = {
            "name": resolved.name,
            "operator_uid": str(item.peer.uid),
            "operator": item.peer.user,
            "start_cycle": str(k),
            "overrides": json_meta(resolved.overrides),
            "estimates": json_meta(started["estimates"]),
            "carried": json_meta(started["carried"]),
            "checkpoint": json_meta(core.checkpoint()),
            "description": resolved.definition.description,
        }
        try:
            path = self.logs.begin_experiment(resolved.cfg, resolved.name, meta)
        except (OSError, ValueError) as exc:
            why = getattr(exc, "strerror", None) or str(exc)
            return self._no(
                loop,
                item,
                f"refused: cannot create the experiment's log in "
                f"{resolved.cfg.logging.directory}: {why}",
            )
        core.start(k, plan)
        self.running, self.running_log = resolved, path
        loop.event("experiment_started", cycle=k, **started)
        self.logs.log_service_event(
            loop.wall(), {"kind": "experiment_started", "cycle": k, "log": str(path), **started}
        )
        return self._ok(loop, item, f"ok: experiment {resolved.name} started", log=str(path))

    def _do_stop(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        assert self.running is not None
        if self.running.then is State.IDLE:
            loop.disarm_board()
            loop.core.disarm(k)
        else:
            loop.core.hold(k)
        loop.event("stop", cycle=k, uid=item.peer.uid)
        name = self.running.name
        self._finish_experiment(loop, k, "stop")
        return self._ok(loop, item, f"ok: experiment {name} stopped, {loop.core.state.name}")

    def _do_disarm(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        if v.noop:
            return self._ok(loop, item, v.text)
        acked = loop.disarm_board()
        loop.core.disarm(k)
        loop.event("disarmed", cycle=k, uid=item.peer.uid, acknowledged=acked)
        self._finish_experiment(loop, k, "disarm")
        note = "" if acked else " (the board did not acknowledge DISARM; the valve is null)"
        return self._ok(loop, item, v.text + note)

    def _do_reset_fault(
        self, loop: ControlLoop, item: Submitted, v: Verdict, k: int
    ) -> dict[str, Any]:
        drv = loop.driver
        try:
            with loop.cover(self._board_wait_s(loop, 2)):
                drv.handshake()  # after a board reset it needs HELLO; HELLO also disarms it
                ack = drv.reset_fault()
        except (DriverError, ProtocolError) as exc:  # e.g. a board reflashed to another version
            return self._no(loop, item, f"refused: the board did not reset its fault: {exc}")
        if ack.result != CommandResult.OK:
            return self._no(
                loop,
                item,
                f"refused: the board refused RESET_FAULT: "
                f"{ack.result.name} (board state {ack.state.name}): its cause "
                "is still there",
            )
        fault = loop.core.latched
        loop.core.reset_fault(k)
        self.board_hello = False
        loop.event(
            "fault_reset", cycle=k, uid=item.peer.uid, fault=fault.reason.name if fault else None
        )
        return self._ok(loop, item, v.text)

    def _do_mode(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        from hydrod.config import controller_params

        mode = item.request.mode
        assert mode is not None
        base = self.running.cfg if self.running is not None else self.cfg
        cfg = base.model_copy(
            update={"controller": dataclasses.replace(base.controller, mode=cast(Mode, mode))}
        )
        params = controller_params(cfg)
        self._switch(loop, k, params, "mode_switched", item.peer.uid)
        if self.running is not None:
            self.running = dataclasses.replace(self.running, cfg=cfg)
        else:
            self.cfg = cfg
        return self._ok(loop, item, f"ok: mode {mode} ({loop.core.state.name})")

    def _switch(
        self, loop: ControlLoop, k: int, params: ControllerParams, kind: str, uid: int
    ) -> None:
        loop.core.switch_controller(k, params)
        loop.event(kind, cycle=k, mode=params.mode, params=params_to_dict(params), uid=uid)

    def _do_reference(
        self, loop: ControlLoop, item: Submitted, v: Verdict, k: int
    ) -> dict[str, Any]:
        assert self.running is not None
        if item.prepared is None or self.running.name != item.request.extra.get("experiment"):
            return self._no(loop, item, "refused: the experiment it was meant for has ended")
        cfg, reference = item.prepared
        assert isinstance(cfg, HydrodConfig) and isinstance(reference, Reference)
        relative = bool(getattr(cfg.reference, "relative_to_start", True))
        loop.core.switch_reference(k, reference, relative)
        loop.event(
            "reference_switched",
            cycle=k,
            uid=item.peer.uid,
            reference=cfg.reference.model_dump(mode="json"),
        )
        self.running = dataclasses.replace(self.running, cfg=cfg)
        return self._ok(loop, item, "ok: reference switched (bumpless)")

    def _do_reload(self, loop: ControlLoop, item: Submitted, v: Verdict, k: int) -> dict[str, Any]:
        try:
            new = item.prepared
            if isinstance(new, list):
                return self._no(
                    loop, item, "refused: invalid config, nothing changed:\n  " + "\n  ".join(new)
                )
            assert isinstance(new, HydrodConfig)
            problems = reload_problems(self.cfg, new)
            if problems:
                return self._no(
                    loop,
                    item,
                    "refused: cannot change live, nothing changed:\n  " + "\n  ".join(problems),
                )
            return self._apply_reload(loop, item, new, k)
        finally:
            self.notifier.ready(self._status_text(loop))

    def _apply_reload(
        self, loop: ControlLoop, item: Submitted, new: HydrodConfig, k: int
    ) -> dict[str, Any]:
        from hydrod.config import controller_params

        core = loop.core
        mode = core.params.mode if core.params is not None else new.controller.mode
        if self.running is not None:
            running = resolve(new, self.running.name, self.running.overrides)
            base = running.cfg
        else:
            running, base = None, new
        cfg = base.model_copy(
            update={"controller": dataclasses.replace(base.controller, mode=mode)}
        )
        params = controller_params(cfg)
        core.reconfigure(new)
        changed = core.params != params
        loop.event(
            "reconfigured",
            cycle=k,
            uid=item.peer.uid,
            safety=new.safety.model_dump(mode="json"),
            reference_transfer_s=new.service.reference_transfer_s,
            params=params_to_dict(params) if changed else None,
        )
        if changed:
            core.switch_controller(k, params)
        self.cfg = new
        if running is not None:
            self.running = dataclasses.replace(running, cfg=cfg)
        return self._ok(
            loop, item, "ok: reloaded" + (" (controller switched bumplessly)" if changed else "")
        )

    # ---- experiments --------------------------------------------------------------------

    def _experiment_over(self, loop: ControlLoop, k: int, fields: dict[str, Any]) -> None:
        if fields.get("then") == State.IDLE.name:
            loop.disarm_board()
        self._finish_experiment(loop, k, fields["reason"])

    def _finish_experiment(self, loop: ControlLoop, k: int, reason: str) -> None:
        if self.running is None:
            return
        ev = {
            "kind": "experiment_finished",
            "cycle": k,
            "experiment": self.running.name,
            "reason": reason,
            "state": loop.core.state.name,
        }
        loop.sink.log_event(loop.wall(), ev)
        paths = self.logs.end_experiment()
        self.logs.log_service_event(loop.wall(), {**ev, "log": [str(p) for p in paths]})
        self.log.info(
            "experiment_finished",
            experiment=self.running.name,
            reason=reason,
            log=[str(p) for p in paths],
        )
        self.running = None
        self.running_log = None
        self._collect_due = True

    # ---- systemd ------------------------------------------------------------------------

    def _status_text(self, loop: ControlLoop) -> str:
        core = loop.core
        text = core.state.name
        if self.running is not None:
            text += f": experiment {self.running.name}"
        if core.latched is not None:
            text += f": {core.latched.reason.name} at cycle {core.latched_cycle}"
        if not self.link_up:
            text += f" (link down, attempt {self.attempt})"
        return text

    def _state_changed(self, loop: ControlLoop) -> None:
        state = loop.core.state
        if state is not self._last_state:
            self._last_state = state
            self.notifier.notify("STATUS=" + self._status_text(loop), wait=False)

    # ---- the server's side (its threads) -----------------------------------------------------

    def reloading(self) -> None:
        """sd_notify RELOADING=1 (with the monotonic time systemd wants)."""
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        self.notifier.notify(f"RELOADING=1\nMONOTONIC_USEC={usec}", wait=False)

    def prepare_reload(self) -> HydrodConfig | list[str]:
        """Read and validate the config file again (the same checks as check-config)."""
        from hydrod.daemon import build_control

        try:
            new = self.pin(load_config(self.source))
            build_control(new)
        except ConfigError as exc:
            return list(exc.errors)
        except ControlConfigError as exc:
            return [f"controller: {exc}"]
        errors = check_experiments(new)
        return errors or new

    def prepare(self, request: Request) -> Any:
        """What the server validates before queueing (raises ExperimentError/ValueError)."""
        if request.command is Command.START:
            from hydrod.service.experiments import parse_sets

            assert request.experiment is not None
            return resolve(self.cfg, request.experiment, parse_sets(request.sets))
        if request.command is Command.REFERENCE:
            return self._prepare_reference(request)
        if request.command is Command.RELOAD:
            with self._reload_lock:
                self.reloading()
                return self.prepare_reload()
        return None

    def _prepare_reference(self, request: Request) -> tuple[HydrodConfig, Reference] | None:
        from hydrod.config import make_reference
        from hydrod.service.experiments import parse_sets, reference_with

        running = self.running
        if running is None:
            return None  # the loop refuses it, naming the state
        request.extra["experiment"] = running.name
        cfg = reference_with(running.cfg, parse_sets(request.sets))
        return cfg, make_reference(cfg)


def reload_problems(old: HydrodConfig, new: HydrodConfig) -> list[str]:
    """Why `new` cannot replace `old` live (empty: it can): a changed link, period, time
    scale, calibration, scheduling, log directory or socket needs a restart; a safety limit
    may only get tighter."""
    out: list[str] = []
    fixed = ("link", "period_s", "time_scale", "calibration", "scheduling", "sim")
    for name in fixed:
        a, b = getattr(old, name), getattr(new, name)
        if a != b:
            out.append(f"{name}: changed: cannot change live (restart the service)")
    for name in ("directory", "prefix"):
        if getattr(old.logging, name) != getattr(new.logging, name):
            out.append(f"logging.{name}: changed: cannot change live (restart the service)")
    for name in ("socket", "socket_group", "socket_mode", "log_prefix"):
        if getattr(old.service, name) != getattr(new.service, name):
            out.append(f"service.{name}: changed: cannot change live (restart the service)")
    out.extend(looser_limits(old, new))
    return out


#: Safety keys and the direction that tightens them (+1: larger is tighter).
_TIGHTER: dict[str, int] = {
    "position_min_mm": +1,
    "position_max_mm": -1,
    "max_pressure_bar": -1,
    "max_valve_volts": -1,
    "missed_sample_budget": -1,
    "overrun_budget": -1,
    "sensor_stuck_cycles": -1,
    "sensor_stuck_volts": -1,
    "max_speed_mm_s": -1,
}


def looser_limits(old: HydrodConfig, new: HydrodConfig) -> list[str]:
    out = []
    for name, sign in _TIGHTER.items():
        a, b = getattr(old.safety, name), getattr(new.safety, name)
        if (b - a) * sign < 0:
            out.append(
                f"safety.{name}: {a} -> {b} loosens a limit: only tighter limits "
                "apply live (restart the service to loosen)"
            )
    if old.safety.missed_sample_command == "null" and new.safety.missed_sample_command == "hold":
        out.append("safety.missed_sample_command: null -> hold loosens it (restart the service)")
    return out
