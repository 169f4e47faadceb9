"""Deterministic replay of a logged run: rebuild the run's cycle core (hydrod.cycle) from its
own config, feed it the logged inputs, and check every logged output bit for bit.

The log holds everything the cycle core decides on (run metadata ``log_format`` 2):

- per cycle, the SAMPLE as it arrived (raw counts, latch time, status, the SAMPLE's own seq
  and fault code) or its absence (``missed``); a gap in the cycle numbers is the skipped
  deadlines before a cycle (an overrun);
- as events, in file order before the cycle's sample: a lost link (``link_lost``, at read or
  at write), the board's FAULT frames (``board_fault_frame``) and what the bus told the core
  that it acted on (``bus_event``: a foreign command, a second SAMPLE, a board heartbeat in
  the wrong state, ...); and the state changes made
  outside the cycle: ``rearmed`` (a reset or a reconnect re-armed the board), ``safe_stop``.

The same core is fed the same inputs and must produce the same record: estimates, the
reference r(k), the controller's telemetry, the DAC count, the latched fault code and the
host state. Timing fields (wake-up lateness etc.) measure the host and are not compared. A
field the log rounded (``x-hydrod-decimals`` in its schema) is compared after the same
rounding, by the same record layout that wrote it. A file reference that cannot be read
where replay runs is replaced by the logged r_mm (and said so).

Floats are compared as IEEE-754 bit patterns (so 0.0 != -0.0). An absent field (a value not
available, or not finite) matches only an absent field. Logs of another format (hydrod
before log format 2) are refused, naming their version.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata

from firmware_protocol.messages import Fault as FaultFrame
from firmware_protocol.messages import FaultCode, Sample, Status
from hydrod.config import (
    ConfigError,
    HydrodConfig,
    SafetyConfig,
    controller_params,
    make_reference,
    parse_config,
    resolved_data,
)
from hydrod.control import MODES, ControlConfigError, Controller, make_controller
from hydrod.control.reference import Reference
from hydrod.control.transfer import Estimates, params_from_dict
from hydrod.cycle import (
    REPLAYED_FORMATS,
    TIMING_FIELDS,
    AnyControllerLayout,
    BusInput,
    CycleCore,
    sample_layout,
)
from hydrod.lifecycle import State
from hydrod.logs.mcap_log import EVENT_TOPIC, SAMPLE_TOPIC
from hydrod.logs.read import (
    FileInfo,
    LogReadError,
    check_mcap,
    decode_json_object,
    expand_paths,
    iter_records,
)
from hydrod.record import Layout, same_value
from hydrod.service.experiments import plan_of
from hydrod.service.logs import LAYOUT_ANY


class ReplayInputError(ValueError):
    """The input cannot be replayed at all (exit 2); the message names the file and reason."""


@dataclass(frozen=True)
class Mismatch:
    """The first logged value the replay does not reproduce."""

    cycle: int
    quantity: str  # a sample field name, or "stepped" / "sample_fields" for the loop's own state
    stage: str  # "estimate" | "reference" | "controller" | "command" | "loop"
    logged: Any
    replayed: Any
    detail: str = ""

    def describe(self) -> str:
        text = (
            f"cycle {self.cycle}: {self.quantity} ({self.stage}) differs: "
            f"logged {_show(self.logged)}, replayed {_show(self.replayed)}"
        )
        return text + (f" ({self.detail})" if self.detail else "")

    def as_dict(self) -> dict[str, Any]:
        return {
            "cycle": self.cycle,
            "quantity": self.quantity,
            "stage": self.stage,
            "logged": repr(self.logged),
            "replayed": repr(self.replayed),
            "logged_bits": _bits_hex(self.logged),
            "replayed_bits": _bits_hex(self.replayed),
            "detail": self.detail,
        }


@dataclass
class ReplayResult:
    """What was replayed and the first mismatch, if any."""

    files: list[FileInfo]
    mode: str
    logged_version: str | None
    cycles: int = 0  # logged samples replayed
    first_cycle: int | None = None
    last_cycle: int | None = None
    steps: int = 0  # controller steps replayed
    missed: int = 0  # cycles logged without a SAMPLE
    held: int = 0  # cycles with a SAMPLE but the controller not run (fault, hold)
    gaps: int = 0  # cycle numbers without a logged sample (overrun skips, link losses)
    resets: int = 0  # controller resets (start, re-arms)
    faults: int = 0
    rearms: int = 0
    values_checked: int = 0
    reference_checked: bool = True
    mismatch: Mismatch | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def truncated(self) -> bool:
        return any(f.truncated for f in self.files)

    @property
    def match(self) -> bool:
        return self.mismatch is None

    def as_dict(self) -> dict[str, Any]:
        return {
            "match": self.match,
            "mode": self.mode,
            "logged_hydrod_version": self.logged_version,
            "truncated": self.truncated,
            "files": [
                {
                    "path": str(f.path),
                    "truncated": f.truncated,
                    "messages": f.messages,
                    "stop_reason": f.stop_reason,
                }
                for f in self.files
            ],
            "cycles": self.cycles,
            "first_cycle": self.first_cycle,
            "last_cycle": self.last_cycle,
            "controller_steps": self.steps,
            "missed_cycles": self.missed,
            "held_cycles": self.held,
            "cycle_gaps": self.gaps,
            "controller_resets": self.resets,
            "faults": self.faults,
            "rearms": self.rearms,
            "values_checked": self.values_checked,
            "reference_checked": self.reference_checked,
            "first_mismatch": None if self.mismatch is None else self.mismatch.as_dict(),
            "notes": list(self.notes),
        }


# ---- float comparison -----------------------------------------------------------------------

_DOUBLE = struct.Struct("<d")
_U64 = struct.Struct("<Q")


def _bits_hex(value: Any) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return f"0x{_U64.unpack(_DOUBLE.pack(float(value)))[0]:016x}"
    except OverflowError:  # an int beyond float range
        return None


def _show(value: Any) -> str:
    bits = _bits_hex(value)
    return repr(value) + (f" [{bits}]" if bits is not None and isinstance(value, float) else "")


# ---- reading ---------------------------------------------------------------------------------


@dataclass
class _Record:
    kind: str  # "meta" | "sample" | "event" | "end"
    path: Path
    payload: Any


#: RunLogger's file names: <prefix>-<UTC start stamp>-<part index>.mcap
_PART_NAME = re.compile(r"^(?P<run>.+)-(?P<part>\d{3,})\.mcap$")


def _check_parts(paths: Sequence[Path]) -> None:
    """Files named like one rotated run must be its consecutive parts, in order."""
    parts = [_PART_NAME.match(p.name) for p in paths]
    if len(paths) < 2 or not all(parts):
        return
    runs = {m.group("run") for m in parts if m}
    if len(runs) != 1:
        return  # renamed or different runs: the metadata check decides
    for prev, cur, m0, m1 in zip(paths, paths[1:], parts, parts[1:], strict=False):
        assert m0 is not None and m1 is not None
        if int(m1.group("part")) != int(m0.group("part")) + 1:
            raise ReplayInputError(
                f"{cur} follows {prev}: not consecutive parts of one rotated run; pass all "
                "of the run's files, first to last"
            )


def _records(paths: Sequence[Path], infos: list[FileInfo]) -> Iterator[_Record]:
    """Metadata, samples and events of every file, in file order (the loop's logging order)."""
    for path in paths:
        info = FileInfo(path=path, truncated=False, messages=0)
        infos.append(info)
        topics: dict[int, str] = {}
        # As logged: the comparison ignores absent and null alike, no need to fill them in.
        for record in iter_records(path, info, complete_samples=False):
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                yield _Record("meta", path, (record.name, dict(record.metadata)))
            elif isinstance(record, Message):
                topic = topics.get(record.channel_id)
                if topic not in (SAMPLE_TOPIC, EVENT_TOPIC):
                    continue
                try:
                    obj = decode_json_object(record.data)
                except ValueError as exc:
                    info.truncated = True
                    info.stop_reason = f"undecodable message on {topic}: {exc}"
                    break
                info.messages += 1
                yield _Record("sample" if topic == SAMPLE_TOPIC else "event", path, obj)
        yield _Record("end", path, None)


# ---- config ----------------------------------------------------------------------------------


def config_from_metadata(path: Path, metadata: Mapping[str, Mapping[str, str]]) -> HydrodConfig:
    """The run's resolved config from its ``config`` metadata record (key ``json``)."""
    record = metadata.get("config")
    if record is None:
        raise ReplayInputError(
            f"{path}: no 'config' metadata record: the run's controller "
            "cannot be rebuilt (was it written by hydrod run?)"
        )
    text = record.get("json")
    if text is None:
        raise ReplayInputError(
            f"{path}: the 'config' metadata record has no 'json' key (keys: {sorted(record)})"
        )
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ReplayInputError(f"{path}: config metadata 'json' is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ReplayInputError(f"{path}: config metadata 'json' is not a JSON object")
    controller = data.get("controller")
    mode = controller.get("mode", "both") if isinstance(controller, dict) else "both"
    if mode not in MODES:
        raise ReplayInputError(
            f"{path}: config controller.mode {mode!r}: unknown controller "
            f"mode (this hydrod knows {', '.join(MODES)})"
        )
    try:
        return parse_config(data, f"{path}: config metadata")
    except ConfigError as exc:
        raise ReplayInputError(str(exc)) from None


# ---- the replay ------------------------------------------------------------------------------

#: Stages of the flat sample fields, for naming a mismatch.
_ESTIMATES = frozenset({"y_mm", "v_mm_s", "p_a_bar", "p_b_bar"})
_INPUTS = frozenset(
    {
        "cycle",
        "seq",
        "t_board_us",
        "encoder_count",
        "p_a_raw",
        "p_b_raw",
        "status",
        "board_fault",
        "sample_seq",
        "missed",
    }
)


def _stage(name: str) -> str:
    if name in _INPUTS:
        return "input"
    if name in _ESTIMATES:
        return "estimate"
    if name == "r_mm":
        return "reference"
    if name == "dac_counts":
        return "command"
    if name in ("fault_code", "host_state"):
        return "loop"
    return "controller"


def _int_field(s: Mapping[str, Any], name: str, cycle: int) -> int:
    value = s.get(name)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ReplayInputError(
            f"cycle {cycle}: {name} = {value!r}: a cycle with a SAMPLE must log it as an integer"
        )
    return value


class _Replayer:
    """Feeds a run's logged inputs to a fresh CycleCore (or, for an experiment of hydrod
    serve, to the core resumed from the experiment's checkpoint); `sample()` returns the
    first mismatch."""

    def __init__(
        self,
        cfg: HydrodConfig,
        result: ReplayResult,
        experiment: Mapping[str, str] | None = None,
        any_layout: bool = False,
    ) -> None:
        self.cfg = cfg
        self.res = result
        self.experiment = experiment
        try:
            controller: Controller = make_controller(controller_params(cfg))
        except ControlConfigError as exc:
            raise ReplayInputError(f"config metadata: controller: {exc}") from None
        reference: Reference | None = None
        try:
            reference = make_reference(cfg)
        except ControlConfigError as exc:
            # A file reference is read relative to where hydrod ran; without it the logged
            # r_mm still drives the controller, only r(k) itself is not re-derived.
            result.reference_checked = False
            result.notes.append(
                f"reference not rebuilt ({exc}): the logged r_mm is fed to "
                "the controller but not re-derived"
            )
        self.core = CycleCore(cfg, controller, reference)
        if experiment is not None and "checkpoint" in experiment:
            self.core = _resumed(cfg, experiment)
        self.layout: Layout | AnyControllerLayout = (
            AnyControllerLayout() if any_layout else sample_layout(controller)
        )
        self.compared = tuple(n for n in self.layout.names if n not in TIMING_FIELDS)
        self.started = False
        self.prev_cycle: int | None = None
        self._link_lost: dict[str, str] = {}  # stage -> detail, for the next sample
        self._frames: list[FaultFrame] = []
        self._bus: list[BusInput] = []

    # -- events ---------------------------------------------------------------------------

    def event(self, ev: Mapping[str, Any]) -> None:
        kind = ev.get("kind")
        if kind == "started":
            self.started = True
        elif kind == "link_lost":
            self._link_lost[str(ev.get("stage"))] = str(ev.get("detail", ""))
        elif kind == "board_fault_frame":
            code, info, t_us = ev.get("code"), ev.get("info", 0), ev.get("board_time_us", 0)
            try:
                frame = FaultFrame(
                    code=FaultCode(code),  # type: ignore[arg-type]
                    info=int(info),  # type: ignore[arg-type]
                    board_time_us=int(t_us),  # type: ignore[arg-type]
                )
            except (ValueError, TypeError):
                raise ReplayInputError(
                    f"event board_fault_frame at cycle {ev.get('cycle')}: "
                    f"code {code!r}, info {info!r} not a FAULT frame"
                ) from None
            self._frames.append(frame)
        elif kind == "bus_event":
            state = ev.get("board_state")
            self._bus.append(
                BusInput(
                    str(ev.get("bus")),
                    str(ev.get("detail", "")),
                    None if state is None else str(state),
                )
            )
        elif kind == "fault":
            self.res.faults += 1
        elif kind == "rearmed":
            self.res.rearms += 1
            self.core.rearmed()
        elif kind == "safe_stop":
            self.core.stopped()
        elif kind in _SERVICE_EVENTS and self.experiment is not None:
            self._service_event(str(kind), ev)

    def _service_event(self, kind: str, ev: Mapping[str, Any]) -> None:
        """The service's state changes inside an experiment's file, applied at their cycle
        as the loop applied them (hydrod.service.engine)."""
        cycle = ev.get("cycle")
        if not isinstance(cycle, int):
            raise ReplayInputError(f"event {kind} has cycle {cycle!r}: not an integer")
        try:
            if kind == "experiment_started":
                self.started = True
                est = ev.get("estimates")
                estimates = (
                    est
                    if isinstance(est, str)
                    else Estimates.from_dict(est if isinstance(est, dict) else {})
                )
                then = State.IDLE if ev.get("then") == "IDLE" else State.HOLDING
                plan = plan_of(
                    str(ev.get("experiment")), self.cfg, estimates, then, ev.get("duration_cycles")
                )
                self.core.start(cycle, plan)
            elif kind in ("mode_switched", "reconfigured"):
                if kind == "reconfigured":
                    self.cfg = self.cfg.model_copy(
                        update={
                            "safety": SafetyConfig.model_validate(ev["safety"]),
                            "service": self.cfg.service.model_copy(
                                update={"reference_transfer_s": ev["reference_transfer_s"]}
                            ),
                        }
                    )
                    self.core.reconfigure(self.cfg)
                if ev.get("params") is not None:
                    self.core.switch_controller(cycle, params_from_dict(ev["params"]))
            elif kind == "reference_switched":
                data = resolved_data(self.cfg)
                data["reference"] = ev["reference"]
                cfg = parse_config(data, f"event reference_switched at cycle {cycle}")
                self.core.switch_reference(
                    cycle,
                    make_reference(cfg),
                    bool(getattr(cfg.reference, "relative_to_start", True)),
                )
        except (KeyError, TypeError, ValueError, ConfigError, ControlConfigError) as exc:
            raise ReplayInputError(
                f"event {kind} at cycle {cycle}: cannot be applied: {exc}"
            ) from None

    # -- samples --------------------------------------------------------------------------

    def _advance(self, cycle: Any) -> tuple[int, bool]:
        """Book-keeping of the cycle count: the cycle, and whether the loop skipped deadlines
        before it."""
        if not isinstance(cycle, int) or isinstance(cycle, bool):
            raise ReplayInputError(f"a sample has cycle {cycle!r}: not an integer")
        overran = False
        if self.prev_cycle is None:
            if not self.started:
                raise ReplayInputError(
                    f"the first sample (cycle {cycle}) comes before any 'started' event: "
                    "this file continues a rotated run; pass all its files from the first "
                    "(...-000.mcap) on, in order"
                )
            self.res.first_cycle = cycle
        elif cycle <= self.prev_cycle:
            raise ReplayInputError(
                f"cycle {cycle} follows cycle {self.prev_cycle}: the files "
                "are not in order or are not one run"
            )
        else:
            gap = cycle - self.prev_cycle - 1
            self.res.gaps += gap
            overran = gap > 0  # the loop skipped deadlines before this cycle
        self.prev_cycle = cycle
        self.res.cycles += 1
        self.res.last_cycle = cycle
        return cycle, overran

    def sample(self, s: Mapping[str, Any]) -> Mismatch | None:
        cycle, overran = self._advance(s.get("cycle"))

        missed = s.get("missed") == 1
        sample: Sample | None = None
        if missed:
            self.res.missed += 1
        else:
            sample = Sample(
                seq=_int_field(s, "sample_seq", cycle),
                encoder_count=_int_field(s, "encoder_count", cycle),
                p_a_raw=_int_field(s, "p_a_raw", cycle),
                p_b_raw=_int_field(s, "p_b_raw", cycle),
                board_time_us=_int_field(s, "t_board_us", cycle),
                status=Status(_int_field(s, "status", cycle)),
                fault=_board_fault(_int_field(s, "board_fault", cycle), cycle),
            )
        lost, frames, bus = self._link_lost, self._frames, self._bus
        self._link_lost, self._frames, self._bus = {}, [], []
        logged_r = s.get("r_mm")
        core = self.core
        r_override = None
        if not self.res.reference_checked and isinstance(logged_r, int | float):
            r_override = float(logged_r)  # the reference could not be rebuilt here
        res = core.step(
            cycle,
            0,
            sample,
            overran=overran,
            link_lost=lost.get("read"),
            board_faults=frames,
            bus=bus,
            r_mm=r_override,
        )
        if "write" in lost:
            core.write_failed(res, lost["write"])
        self.res.resets = core.resets
        if res.record.control is not None:
            self.res.steps += 1
        elif sample is not None:
            self.res.held += 1
        replayed = self.layout.flatten(res.record)
        logged = {k: v for k, v in s.items() if v is not None}  # null: hydrod's older writer
        for name in self.compared:
            self.res.values_checked += 1
            a, b = logged.get(name), replayed.get(name)
            if not same_value(a, b):
                return Mismatch(cycle, name, _stage(name), a, b)
        extra = sorted(set(logged) - set(self.layout.names))
        if extra:
            return Mismatch(
                cycle,
                "sample_fields",
                "loop",
                extra,
                None,
                f"the log has fields this hydrod does not log for mode {self.res.mode!r}: {extra}",
            )
        return None


#: The service's events that change what the core does inside an experiment.
_SERVICE_EVENTS = frozenset(
    {"experiment_started", "mode_switched", "reference_switched", "reconfigured"}
)


def _resumed(cfg: HydrodConfig, experiment: Mapping[str, str]) -> CycleCore:
    """The holding core an experiment of hydrod serve started from (its checkpoint)."""
    try:
        checkpoint = json.loads(experiment["checkpoint"])
        return CycleCore.resume(cfg, checkpoint)
    except (KeyError, TypeError, ValueError, ControlConfigError) as exc:
        raise ReplayInputError(
            f"experiment metadata: the checkpoint cannot be read: {exc}"
        ) from None


def _board_fault(code: int, cycle: int) -> FaultCode:
    try:
        return FaultCode(code)
    except ValueError:
        raise ReplayInputError(
            f"cycle {cycle}: board_fault {code}: not a fault code this hydrod knows"
        ) from None


def replay(paths: str | Path | Iterable[str | Path]) -> ReplayResult:
    """Replay one log or a rotated set (in order); raises ReplayInputError for bad input."""
    try:
        files = expand_paths(paths)
        for path in files:  # every file before any is read: no partial replay of a bad set
            check_mcap(path)
    except LogReadError as exc:
        raise ReplayInputError(str(exc)) from None
    _check_parts(files)
    infos: list[FileInfo] = []
    rp: _Replayer | None = None
    first_meta: dict[str, dict[str, str]] | None = None
    file_meta: dict[str, dict[str, str]] = {}
    meta_done = False
    for rec in _records(files, infos):
        if rec.kind == "meta":
            name, values = rec.payload
            file_meta.setdefault(name, values)
            continue
        if not meta_done:
            # The logger writes a file's metadata before its first message.
            meta_done = True
            if first_meta is None:
                first_meta = file_meta
                rp = _start(rec.path, first_meta, infos)
            else:
                _check_same_run(rec.path, file_meta, first_meta)
        if rec.kind == "end":
            file_meta, meta_done = {}, False
            info = infos[-1]
            if info.truncated and rec.path != files[-1]:
                assert rp is not None
                later = files[files.index(rec.path) + 1 :]
                rp.res.notes.append(
                    f"{rec.path} is truncated ({info.stop_reason}); the {len(later)} later "
                    "file(s) were not replayed: their state depends on the lost cycles"
                )
                break
            continue
        assert rp is not None
        if rec.kind == "event":
            rp.event(rec.payload)
            continue
        mismatch = rp.sample(rec.payload)
        if mismatch is not None:
            rp.res.mismatch = mismatch
            break
    assert rp is not None  # _records yields at least the first file's "end"
    result = rp.res
    if result.cycles == 0 and result.mismatch is None:
        why = "; ".join(f"{f.path}: {f.stop_reason}" for f in infos if f.truncated)
        raise ReplayInputError(
            f"{files[0]}: the log holds no samples to replay"
            + (f" (truncated: {why})" if why else "")
        )
    # Files not read because of an earlier mismatch or truncation are still listed.
    seen = {f.path for f in result.files}
    result.files.extend(
        FileInfo(path=p, truncated=False, messages=0, stop_reason="not read")
        for p in files
        if p not in seen
    )
    return result


def _start(path: Path, meta: dict[str, dict[str, str]], infos: list[FileInfo]) -> _Replayer:
    run = meta.get("run", {})
    version = run.get("hydrod_version", "(unknown version)")
    fmt = run.get("log_format", "1")
    if not fmt.isdigit() or int(fmt) not in REPLAYED_FORMATS:
        known = ", ".join(str(f) for f in sorted(REPLAYED_FORMATS))
        raise ReplayInputError(
            f"{path}: written by hydrod {version} in log format {fmt}; this hydrod replays "
            f"log formats {known} only (its cycle records and input events differ): "
            f"replay it with hydrod {version}. `hydrod report` still reads it."
        )
    if run.get("log_kind") == "service":
        raise ReplayInputError(
            f"{path}: a service log (hydrod serve's cycles outside experiments): replay "
            "works on experiment files and hydrod run logs; `hydrod report` and `hydrod log "
            "info` read it"
        )
    cfg = config_from_metadata(path, meta)
    result = ReplayResult(files=infos, mode=cfg.controller.mode, logged_version=version)
    return _Replayer(
        cfg, result, meta.get("experiment"), any_layout=run.get("layout") == LAYOUT_ANY
    )


def _check_same_run(
    path: Path, meta: Mapping[str, Mapping[str, str]], first: Mapping[str, Mapping[str, str]]
) -> None:
    """A later rotated file must carry the same config and run identity as the first."""
    for name, key in (("config", "json"), ("run", "started_utc_ns"), ("run", "pid")):
        a = first.get(name, {}).get(key)
        b = meta.get(name, {}).get(key)
        if a != b:
            raise ReplayInputError(
                f"{path}: metadata {name}.{key} differs from the first "
                "file's: not a file of the same run"
            )
