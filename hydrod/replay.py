"""Deterministic replay of a logged run: rebuild the controller from the run's own config, feed
it the logged measurements, check every logged command and telemetry value bit for bit.

What is replayed, per logged cycle, following hydrod.loop.ControlLoop._cycle:

- estimate: y_mm, v_mm_s, p_a_bar, p_b_bar from the logged raw counts (the loop's Estimator,
  reset at every re-arm), for every cycle with a SAMPLE;
- reference: r(k) = r0 + reference(k - k0), r0 = y at the (re)start when relative_to_start;
- controller: reset(y) at the first step and at the first step after every re-arm, then
  step(r_mm, y_mm) with the *logged* r_mm and y_mm; every telemetry field is compared;
- precision: a field the log rounded (its schema says so, ``x-hydrod-decimals``: the display
  estimates v_mm_s, p_a_bar, p_b_bar and the controller's diagnostic state, see
  hydrod.loop.LOGGED_DECIMALS) is compared after the same rounding of the replayed value, bit
  for bit; the replay itself runs on unrounded state. The command (u, sigma, w, the DAC count)
  and y_mm are never rounded;
- command: the safety clamp and stuck-encoder check (SafetyMonitor.check_command), the DAC
  count, the fault code; on a missed SAMPLE the controller is not called at all and the DAC
  count is 0 (or, with safety.missed_sample_command: hold, the previous one unless a fault is
  latched; a log from before that key held it).

Whether the loop stepped the controller in a cycle is read from the log (telemetry present or
all null) and checked for consistency with the loop's state (armed, holding after a fault),
which is rebuilt from the event channel in file order: the writer keeps the order in which the
loop logged samples and events, so a re-arm is known to come before or after a cycle's sample.
The sample-validity checks themselves (SEQUENCE, board fault bits) cannot be replayed: the
SAMPLE's own seq and fault fields are not logged; their verdict is taken from the logged
fault code and events.

Floats are compared as IEEE-754 bit patterns (so 0.0 != -0.0), except that NaN equals NaN.
The logger writes NaN and ±inf as JSON null, so a logged null matches any non-finite replayed
value; replayed infinities are counted and reported as such.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata, Schema

from firmware_protocol.messages import FaultCode, Sample, Status
from hydrod.config import (
    ConfigError,
    HydrodConfig,
    controller_params,
    make_reference,
    parse_config,
)
from hydrod.control import MODES, ControlConfigError, Controller, make_controller
from hydrod.control.reference import Reference
from hydrod.logs.mcap_log import (
    EVENT_TOPIC,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    round_to_decimals,
    schema_decimals,
)
from hydrod.logs.read import (
    FileInfo,
    LogReadError,
    check_mcap,
    decode_json_object,
    expand_paths,
    iter_records,
)
from hydrod.loop import HEAD_FIELDS, TAIL_FIELDS, Estimator, sample_fields
from hydrod.safety import SafetyMonitor

#: The precision of a log whose sample schema records none (hydrod up to 0fb3103 rounded
#: these three display estimates, and nothing else, without saying so in the schema).
LEGACY_DECIMALS: dict[str, int] = {"v_mm_s": 4, "p_a_bar": 4, "p_b_bar": 4}

#: The estimate stage's fields, compared in this order before the reference and controller.
ESTIMATE_FIELDS: tuple[str, ...] = ("y_mm", "v_mm_s", "p_a_bar", "p_b_bar")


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
        text = (f"cycle {self.cycle}: {self.quantity} ({self.stage}) differs: "
                f"logged {_show(self.logged)}, replayed {_show(self.replayed)}")
        return text + (f" ({self.detail})" if self.detail else "")

    def as_dict(self) -> dict[str, Any]:
        return {"cycle": self.cycle, "quantity": self.quantity, "stage": self.stage,
                "logged": repr(self.logged), "replayed": repr(self.replayed),
                "logged_bits": _bits_hex(self.logged), "replayed_bits": _bits_hex(self.replayed),
                "detail": self.detail}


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
    nonfinite_logged_as_null: int = 0  # replayed ±inf, which the logger writes as null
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
            "files": [{"path": str(f.path), "truncated": f.truncated, "messages": f.messages,
                       "stop_reason": f.stop_reason} for f in self.files],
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
            "nonfinite_logged_as_null": self.nonfinite_logged_as_null,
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


def same_float(logged: Any, replayed: float) -> bool:
    """Bit-identical, NaN equal to NaN; a logged null (NaN/inf at logging) matches non-finite."""
    if logged is None:
        return not math.isfinite(replayed)
    if isinstance(logged, bool) or not isinstance(logged, int | float):
        return False
    lv = float(logged)
    if math.isnan(lv) and math.isnan(replayed):
        return True
    return _DOUBLE.pack(lv) == _DOUBLE.pack(replayed)


# ---- reading ---------------------------------------------------------------------------------


@dataclass
class _Record:
    kind: str  # "schema" | "meta" | "sample" | "event" | "end"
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
                "of the run's files, first to last")


def _records(paths: Sequence[Path], infos: list[FileInfo]) -> Iterator[_Record]:
    """Metadata, samples and events of every file, in file order (the loop's logging order)."""
    for path in paths:
        info = FileInfo(path=path, truncated=False, messages=0)
        infos.append(info)
        topics: dict[int, str] = {}
        for record in iter_records(path, info):
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Schema) and record.name == SAMPLE_SCHEMA_NAME:
                try:
                    schema = json.loads(record.data)
                except ValueError:
                    schema = {}
                decimals = schema_decimals(schema) if isinstance(schema, dict) else {}
                yield _Record("schema", path, decimals or dict(LEGACY_DECIMALS))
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
        raise ReplayInputError(f"{path}: no 'config' metadata record: the run's controller "
                               "cannot be rebuilt (was it written by hydrod run?)")
    text = record.get("json")
    if text is None:
        raise ReplayInputError(f"{path}: the 'config' metadata record has no 'json' key "
                               f"(keys: {sorted(record)})")
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ReplayInputError(f"{path}: config metadata 'json' is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ReplayInputError(f"{path}: config metadata 'json' is not a JSON object")
    controller = data.get("controller")
    mode = controller.get("mode", "both") if isinstance(controller, dict) else "both"
    if mode not in MODES:
        raise ReplayInputError(f"{path}: config controller.mode {mode!r}: unknown controller "
                               f"mode (this hydrod knows {', '.join(MODES)})")
    safety = data.get("safety")
    if isinstance(safety, dict) and "missed_sample_command" not in safety:
        # Logged before the key existed: that hydrod held the previous command on a miss.
        data["safety"] = {**safety, "missed_sample_command": "hold"}
    try:
        return parse_config(data, f"{path}: config metadata")
    except ConfigError as exc:
        raise ReplayInputError(str(exc)) from None


# ---- the replay ------------------------------------------------------------------------------


class _Replayer:
    """The loop's per-cycle rules on logged data; `sample()` returns the first mismatch."""

    def __init__(self, cfg: HydrodConfig, result: ReplayResult,
                 decimals: Mapping[str, int] | None = None) -> None:
        self.cfg = cfg
        self.res = result
        #: the logged precision of rounded fields (from the sample schema): replayed values
        #: are rounded the same way before the bit-for-bit comparison
        self.decimals = dict(decimals or {})
        self.cal = cfg.calibration.to_calibration()
        try:
            self.controller: Controller = make_controller(controller_params(cfg))
        except ControlConfigError as exc:
            raise ReplayInputError(f"config metadata: controller: {exc}") from None
        self.reference: Reference | None = None
        try:
            self.reference = make_reference(cfg)
        except ControlConfigError as exc:
            # A file reference is read relative to where hydrod ran; without it the logged
            # r_mm still drives the controller, only r(k) itself is not re-derived.
            result.reference_checked = False
            result.notes.append(f"reference not rebuilt ({exc}): the logged r_mm is fed to "
                                "the controller but not re-derived")
        self.relative = bool(getattr(cfg.reference, "relative_to_start", True))
        self.safety = SafetyMonitor(cfg.safety, self.cal, cfg.period_s)
        self.estimator = Estimator(self.cal, cfg.period_s, cfg.velocity_filter_tau_s)
        self.fields = sample_fields(self.controller)
        self.tel_fields = self.fields[len(HEAD_FIELDS):len(self.fields) - len(TAIL_FIELDS)]
        self._tel_pos = {name: i for i, name in enumerate(self.controller.telemetry_fields)}
        # loop state
        self.started = False
        self.active = True
        self.latched_code = 0
        self.r0_mm: float | None = None
        self.start_cycle = 0
        self.last_dac = 0
        self.last_count: int | None = None
        self.prev_cycle: int | None = None
        self.pending_faults: list[dict[str, Any]] = []

    # -- events ---------------------------------------------------------------------------

    def event(self, ev: Mapping[str, Any]) -> None:
        kind = ev.get("kind")
        if kind == "started":
            self.started = True
        elif kind == "fault":
            # Applied with the next sample: a fault of the sample's own cycle may have come
            # after the controller step (the command check), not before it.
            self.pending_faults.append(dict(ev))
        elif kind == "rearmed":
            self._apply_faults()
            self.res.rearms += 1
            self.safety.reset()
            self.estimator.reset()
            self.last_count = None
            self.active = True
            self.latched_code = 0
            self.r0_mm = None  # the loop restarts the trajectory where the rod is
        elif kind == "safe_stop":
            self._apply_faults()
            self.active = False
            self.last_dac = 0

    def _apply_faults(self, before_cycle: int | None = None) -> None:
        keep = []
        for ev in self.pending_faults:
            if before_cycle is not None and ev.get("cycle") == before_cycle:
                keep.append(ev)
                continue
            self.res.faults += 1
            self.active = False
            self.last_dac = 0
            if self.latched_code == 0:
                code = ev.get("code")
                self.latched_code = code if isinstance(code, int) else -1
        self.pending_faults = keep

    # -- samples --------------------------------------------------------------------------

    def sample(self, s: Mapping[str, Any]) -> Mismatch | None:
        cycle = s.get("cycle")
        if not isinstance(cycle, int) or isinstance(cycle, bool):
            raise ReplayInputError(f"a sample has cycle {cycle!r}: not an integer")
        if list(s) != self.fields:
            missing = [f for f in self.fields if f not in s]
            extra = [f for f in s if f not in self.fields]
            return Mismatch(cycle, "sample_fields", "loop", sorted(s), self.fields,
                            f"the log's fields differ from what this hydrod logs for mode "
                            f"{self.res.mode!r}: missing {missing}, extra {extra}")
        if self.prev_cycle is None:
            if not self.started:
                raise ReplayInputError(
                    f"the first sample (cycle {cycle}) comes before any 'started' event: "
                    "this file continues a rotated run; pass all its files from the first "
                    "(...-000.mcap) on, in order")
            self.res.first_cycle = cycle
        elif cycle <= self.prev_cycle:
            raise ReplayInputError(f"cycle {cycle} follows cycle {self.prev_cycle}: the files "
                                   "are not in order or are not one run")
        else:
            self.res.gaps += cycle - self.prev_cycle - 1
        self.prev_cycle = cycle
        self.res.cycles += 1
        self.res.last_cycle = cycle

        stepped = s["r_mm"] is not None if "r_mm" in s else any(
            s[f] is not None for f in self.tel_fields)
        self._apply_faults(before_cycle=cycle if stepped else None)
        mismatch = self._cycle(cycle, s, stepped)
        self._apply_faults()
        return mismatch

    def _cycle(self, cycle: int, s: Mapping[str, Any], stepped: bool) -> Mismatch | None:
        res = self.res
        missed = s["missed"] == 1
        count_changed = True
        if missed:
            res.missed += 1
            if stepped:
                return Mismatch(cycle, "stepped", "loop", True, False,
                                "the controller ran in a cycle without a SAMPLE")
        else:
            bad = self._estimate(cycle, s)
            if bad is not None:
                return bad
            # The loop remembers every SAMPLE's count, stepped or not (stuck-encoder check).
            enc = s["encoder_count"]
            count_changed = self.last_count is None or enc != self.last_count
            self.last_count = enc
        if not stepped:
            for name in self.tel_fields:
                if s[name] is not None:
                    return Mismatch(cycle, name, "controller", s[name], math.nan,
                                    "telemetry logged in a cycle the controller did not run")
            if not missed and self.active:
                return Mismatch(cycle, "stepped", "loop", False, True,
                                "a SAMPLE arrived, the loop was armed and no fault is logged "
                                "for this cycle, yet the controller did not run")
            if not missed:
                res.held += 1
            hold = missed and self.active and self.cfg.safety.missed_sample_command == "hold"
            dac = self.last_dac if hold else 0
            bad = self._check_int(cycle, "dac_counts", "command", s["dac_counts"], dac)
            if bad is None:
                bad = self._check_int(cycle, "fault_code", "loop", s["fault_code"],
                                      self.latched_code)
            self.last_dac = dac
            return bad

        if not self.active:
            return Mismatch(cycle, "stepped", "loop", True, False,
                            "the controller ran while the loop was holding after a fault "
                            "(no 'rearmed' event since)")
        y_mm = s["y_mm"]
        r_mm = s["r_mm"]
        if self.r0_mm is None:
            self.r0_mm = y_mm if self.relative else 0.0
            self.start_cycle = cycle
            self.controller.reset(y_mm)
            res.resets += 1
        if self.reference is not None:
            r_expected = self.r0_mm + self.reference(cycle - self.start_cycle)
            bad = self._check_float(cycle, "r_mm", "reference", r_mm, r_expected)
            if bad is not None:
                return bad
        w_raw = self.controller.step(float(r_mm), float(y_mm))
        res.steps += 1
        tel = self.controller.telemetry()
        for name in self.tel_fields:
            value = tel[self._tel_pos[name]]
            decimals = self.decimals.get(name)
            if decimals is not None:
                value = round_to_decimals(value, decimals)
            bad = self._check_float(cycle, name, "controller", s[name], value)
            if bad is not None:
                return bad
        w_volts, fault = self.safety.check_command(w_raw, count_changed)
        dac = 0 if fault is not None else self.cal.volts_to_dac(w_volts)
        bad = self._check_int(cycle, "dac_counts", "command", s["dac_counts"], dac)
        if bad is None:
            code = int(fault.reason) if fault is not None else 0
            bad = self._check_int(cycle, "fault_code", "command", s["fault_code"], code)
        self.last_dac = dac
        return bad

    def _estimate(self, cycle: int, s: Mapping[str, Any]) -> Mismatch | None:
        raw = {name: s[name] for name in ("encoder_count", "p_a_raw", "p_b_raw", "t_board_us",
                                          "status", "seq")}
        for name, value in raw.items():
            if not isinstance(value, int) or isinstance(value, bool):
                return Mismatch(cycle, name, "estimate", value, "an integer",
                                "a cycle with a SAMPLE must log its raw counts")
        sample = Sample(seq=raw["seq"], encoder_count=raw["encoder_count"],
                        p_a_raw=raw["p_a_raw"], p_b_raw=raw["p_b_raw"],
                        board_time_us=raw["t_board_us"], status=Status(raw["status"]),
                        fault=FaultCode.NONE)
        values = self.estimator.update(sample)
        for name, value in zip(ESTIMATE_FIELDS, values, strict=True):
            decimals = self.decimals.get(name)
            if decimals is not None:
                value = round_to_decimals(value, decimals)
            bad = self._check_float(cycle, name, "estimate", s[name], value)
            if bad is not None:
                return bad
        return None

    def _check_float(self, cycle: int, name: str, stage: str, logged: Any,
                     replayed: float) -> Mismatch | None:
        self.res.values_checked += 1
        if same_float(logged, replayed):
            if logged is None and not math.isnan(replayed):
                self.res.nonfinite_logged_as_null += 1
            return None
        return Mismatch(cycle, name, stage, logged, replayed)

    def _check_int(self, cycle: int, name: str, stage: str, logged: Any,
                   replayed: int) -> Mismatch | None:
        self.res.values_checked += 1
        if isinstance(logged, int) and not isinstance(logged, bool) and logged == replayed:
            return None
        return Mismatch(cycle, name, stage, logged, replayed)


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
    decimals: dict[str, int] = {}
    for rec in _records(files, infos):
        if rec.kind == "schema":
            if rp is None:  # the first file's: every file of a run is logged the same way
                decimals = rec.payload
            continue
        if rec.kind == "meta":
            name, values = rec.payload
            file_meta.setdefault(name, values)
            continue
        if not meta_done:
            # The logger writes a file's metadata before its first message.
            meta_done = True
            if first_meta is None:
                first_meta = file_meta
                rp = _start(rec.path, first_meta, infos, decimals)
            else:
                _check_same_run(rec.path, file_meta, first_meta)
        if rec.kind == "end":
            file_meta, meta_done = {}, False
            info = infos[-1]
            if info.truncated and rec.path != files[-1]:
                assert rp is not None
                later = files[files.index(rec.path) + 1:]
                rp.res.notes.append(
                    f"{rec.path} is truncated ({info.stop_reason}); the {len(later)} later "
                    "file(s) were not replayed: their state depends on the lost cycles")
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
        raise ReplayInputError(f"{files[0]}: the log holds no samples to replay"
                               + (f" (truncated: {why})" if why else ""))
    # Files not read because of an earlier mismatch or truncation are still listed.
    seen = {f.path for f in result.files}
    result.files.extend(FileInfo(path=p, truncated=False, messages=0, stop_reason="not read")
                        for p in files if p not in seen)
    return result


def _start(path: Path, meta: dict[str, dict[str, str]], infos: list[FileInfo],
           decimals: Mapping[str, int]) -> _Replayer:
    cfg = config_from_metadata(path, meta)
    result = ReplayResult(files=infos, mode=cfg.controller.mode,
                          logged_version=meta.get("run", {}).get("hydrod_version"))
    return _Replayer(cfg, result, decimals)


def _check_same_run(path: Path, meta: Mapping[str, Mapping[str, str]],
                    first: Mapping[str, Mapping[str, str]]) -> None:
    """A later rotated file must carry the same config and run identity as the first."""
    for name, key in (("config", "json"), ("run", "started_utc_ns"), ("run", "pid")):
        a = first.get(name, {}).get(key)
        b = meta.get(name, {}).get(key)
        if a != b:
            raise ReplayInputError(f"{path}: metadata {name}.{key} differs from the first "
                                   "file's: not a file of the same run")
