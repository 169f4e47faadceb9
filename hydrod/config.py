"""hydrod's configuration: pydantic v2 models loaded from YAML.

Every section forbids unknown keys (a typo must not silently fall back to a default on a rig).
Sections defined elsewhere are used here as they are, so that each default and check exists
once: `controller:` is `hydrod.control.params.ControllerSettings` (the control core's frozen
dataclasses), `calibration:` is `firmware_protocol.scaling.Calibration`, and the virtual
board's sections (`link.board`, `sim:`) are sim_target's models, imported only when such a
section is validated (a `link.kind: can` or `serial` config never imports sim_target).

`load_config` reads one file or several layered ones (`hydrod.config_io`: bounded, safe YAML)
and turns every error into one line that names the field path, the offending value and the
reason, e.g. ``link.node_id: 300 — must be <= 127``. `rig_checks` adds what a run on a rig
needs beyond a valid file: soft limits with room to stop, a reference that stays inside them.

Adding a setting: a field (with a docstring: it is the schema's description) on its section.
Adding a reference kind: a `_RefCommon` subclass with a `kind` literal, `trajectory` and
`range_mm`, listed in `ReferenceConfig`. Adding a link kind: a `_LinkCommon` subclass listed in
`LinkConfig` (and its driver in hydrod.drivers). Error paths need no table of kinds.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetCoreSchemaHandler,
    GetJsonSchemaHandler,
    RootModel,
    field_validator,
    model_validator,
)
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, core_schema

from firmware_protocol.scaling import Calibration
from hydrod.config_io import (
    ConfigError,
    FieldError,
    Issue,
    Layers,
    file_issue,
    read_layers,
    validate,
)
from hydrod.control.params import (
    ControlConfigError,
    ControllerParams,
    ControllerSettings,
)
from hydrod.control.reference import (
    FromSamples,
    Ramp,
    Reference,
    Sine,
    Square,
    Step,
    Trapezoid,
)
from hydrod.live.config import LiveConfig
from hydrod.service import config as service_config

if TYPE_CHECKING:
    from sim_target.config import BoardSettings, SimConfig

__all__ = ["ConfigError", "HydrodConfig", "load_config", "parse_config"]


class _Model(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, validate_default=True, use_attribute_docstrings=True
    )


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


# ---- the virtual board's sections, imported when used ----------------------------------------


class _Lazy:
    """A field whose type lives in sim_target, imported only when a value is validated or the
    schema is generated; `optional`: null is accepted (no section)."""

    def __init__(self, name: str, optional: bool = False) -> None:
        self.name = name
        self.optional = optional

    def target_type(self) -> type[BaseModel]:
        cls: type[BaseModel] = getattr(importlib.import_module("sim_target.config"), self.name)
        return cls

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        def validate(value: Any) -> Any:
            if value is None and self.optional:
                return None
            cls = self.target_type()
            return value if isinstance(value, cls) else cls.model_validate(value)

        return core_schema.no_info_plain_validator_function(validate)

    def __get_pydantic_json_schema__(
        self, schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        inner = handler(self.target_type().__pydantic_core_schema__)
        return {"anyOf": [inner, {"type": "null"}]} if self.optional else inner


if TYPE_CHECKING:
    EmbeddedBoard = BoardSettings
    OptionalSimConfig = SimConfig | None
else:
    EmbeddedBoard = Annotated[Any, _Lazy("BoardSettings")]
    OptionalSimConfig = Annotated[Any, _Lazy("SimConfig", optional=True)]


def _empty(**keys: Any) -> Any:
    """A section's default as the input it is validated from (validate_default)."""
    return dict(keys)


def _also_null(schema: dict[str, Any]) -> None:
    # YAML reads an unquoted `null` as None, which the validator takes as "null": say so.
    schema["enum"] = [*schema["enum"], None]
    schema["type"] = ["string", "null"]


# ---- link ------------------------------------------------------------------------------------


class ReconnectConfig(_Model):
    """What happens after a link loss: the valve is nulled first, always."""

    enabled: bool = True
    """try to reconnect and handshake again"""
    initial_backoff_s: PositiveFloat = 0.2
    """the first wait before a reconnect attempt (s); doubles per failed attempt"""
    max_backoff_s: PositiveFloat = 5.0
    """the longest wait between two attempts (s)"""
    max_attempts: int = Field(default=0, ge=0)
    """give up after this many failed attempts; 0 = keep trying until stopped"""
    auto_rearm: bool = False
    """re-arm and resume control after a successful reconnect (off: hold in a safe state until
    `hydrod` is restarted or the fault policy says otherwise)"""

    @model_validator(mode="after")
    def _backoff_order(self) -> ReconnectConfig:
        if self.max_backoff_s < self.initial_backoff_s:
            raise FieldError(
                "max_backoff_s",
                self.max_backoff_s,
                f"must be >= initial_backoff_s ({self.initial_backoff_s})",
            )
        return self


class _LinkCommon(_Model):
    sample_timeout_s: PositiveFloat | None = None
    """how long after SYNC the SAMPLE may take before the cycle counts as missed (s); null:
    min(loop period / 2, 50 ms)"""
    handshake_timeout_s: PositiveFloat = 2.0
    """how long the HELLO/IDENTIFY handshake may take (s)"""
    reconnect: ReconnectConfig = ReconnectConfig()
    """what happens after a link loss"""


BusKwarg = str | int | float | bool


class CanLinkConfig(_LinkCommon):
    """A python-can bus: any interface python-can knows (socketcan, pcan, udp_multicast, ...)."""

    kind: Literal["can"]
    """`can`: the board on a CAN bus"""
    interface: str = Field(default="socketcan", min_length=1)
    """the python-can interface name (socketcan, pcan, kvaser, udp_multicast, ...)"""
    channel: str = Field(default="can0", min_length=1)
    """the channel (can0; for udp_multicast an interface-local IPv6 group ff11::...)"""
    bitrate: int | None = Field(default=500_000, gt=0, le=1_000_000)
    """the bitrate for interfaces that set it (socketcan takes it from `ip link`); null: none"""
    node_id: int = Field(default=1, ge=1, le=127)
    """the board's node id (CANopen-style, 1..127)"""
    bus_kwargs: dict[str, BusKwarg] = Field(default_factory=dict)
    """extra keyword arguments for can.Bus (e.g. udp_multicast's `port`)"""


class SerialLinkConfig(_LinkCommon):
    """A serial port (RS-232/USB-serial) opened with pyserial."""

    kind: Literal["serial"]
    """`serial`: the board on a serial port"""
    port: str = Field(min_length=1)
    """the device path (/dev/ttyUSB0, ...)"""
    baudrate: int = Field(default=115_200, gt=0)
    """the baud rate"""


class SimLinkConfig(_LinkCommon):
    """`hydrod run` starts the virtual board process itself and talks to it over `transport`."""

    kind: Literal["sim"]
    """`sim`: hydrod starts the virtual board (python -m sim_target) itself"""
    transport: Literal["serial", "can"] = "serial"
    """serial: a fresh pty pair; can: a fresh udp_multicast ff11:: group and UDP port"""
    startup_timeout_s: PositiveFloat = 20.0
    """how long the board process may take to report `board_ready` (s)"""
    board: EmbeddedBoard = Field(default_factory=_empty)
    """the virtual board (sim_target's BoardSettings, sim_target/BOARD.md) without `transport`,
    which hydrod picks; sample_period_s defaults to the daemon's period_s"""

    @field_validator("board", mode="before")
    @classmethod
    def _no_transport(cls, v: Any) -> Any:
        if isinstance(v, Mapping) and "transport" in v:
            raise FieldError(
                "transport",
                v["transport"],
                "leave `transport` out: hydrod run picks it (link.transport)",
            )
        return v


LinkConfig = Annotated[
    CanLinkConfig | SerialLinkConfig | SimLinkConfig, Field(discriminator="kind")
]


# ---- controller --------------------------------------------------------------------------------


class ControllerConfig(RootModel[ControllerSettings]):
    """A `controller:` section on its own (e.g. identify's fragment); `root` is the section."""


# ---- reference -------------------------------------------------------------------------------


class _RefCommon(_Model):
    relative_to_start: bool = True
    """add the rod position at start to the trajectory (0 = where it starts)"""

    def trajectory(self, period_s: float) -> Reference:
        """r(k) at the sample period (relative to the start when relative_to_start)."""
        raise NotImplementedError

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        """The lowest and highest r over a run of duration_s (None: unbounded)."""
        raise NotImplementedError


class SquareReference(_RefCommon):
    """The paper's test signal: offset, then offset + amplitude, each for half a period."""

    kind: Literal["square"]
    """`square`: a square wave"""
    amplitude_mm: FiniteFloat = 20.0
    """the step from the low to the high level (mm; negative: the high level is below)"""
    period_s: PositiveFloat = 20.0
    """the full period (s); half of it must be a whole number of samples"""
    offset_mm: FiniteFloat = 0.0
    """the low level (mm)"""
    start_high: bool = True
    """start with the high level (a step at t = 0)"""

    def trajectory(self, period_s: float) -> Reference:
        return Square(self.amplitude_mm, self.period_s, self.offset_mm, self.start_high, period_s)

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        levels = (self.offset_mm, self.offset_mm + self.amplitude_mm)
        return min(levels), max(levels)


class StepReference(_RefCommon):
    """initial_mm until at_s, then final_mm."""

    kind: Literal["step"]
    """`step`: one step"""
    initial_mm: FiniteFloat = 0.0
    """the position before the step (mm)"""
    final_mm: FiniteFloat = 10.0
    """the position from at_s on (mm)"""
    at_s: NonNegFloat = 1.0
    """the time of the step (s)"""

    def trajectory(self, period_s: float) -> Reference:
        return Step(self.initial_mm, self.final_mm, self.at_s, period_s)

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        return min(self.initial_mm, self.final_mm), max(self.initial_mm, self.final_mm)


class SineReference(_RefCommon):
    """offset_mm + amplitude_mm·sin(2π t/period_s + phase_rad)."""

    kind: Literal["sine"]
    """`sine`: a sine wave"""
    amplitude_mm: FiniteFloat = 10.0
    """the amplitude (mm)"""
    period_s: PositiveFloat = 10.0
    """the period (s)"""
    offset_mm: FiniteFloat = 0.0
    """the centre (mm)"""
    phase_rad: FiniteFloat = 0.0
    """the phase at t = 0 (rad)"""

    def trajectory(self, period_s: float) -> Reference:
        return Sine(self.amplitude_mm, self.period_s, self.offset_mm, self.phase_rad, period_s)

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        return self.offset_mm - abs(self.amplitude_mm), self.offset_mm + abs(self.amplitude_mm)


class RampReference(_RefCommon):
    """start_mm + rate_mm_s·t, held at end_mm once reached (if given)."""

    kind: Literal["ramp"]
    """`ramp`: a constant-velocity ramp"""
    start_mm: FiniteFloat = 0.0
    """the position at t = 0 (mm)"""
    rate_mm_s: FiniteFloat = 1.0
    """the velocity (mm/s)"""
    end_mm: FiniteFloat | None = None
    """hold here once reached (mm); null: no end"""

    def trajectory(self, period_s: float) -> Reference:
        return Ramp(self.start_mm, self.rate_mm_s, self.end_mm, period_s)

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        if self.end_mm is not None:
            end = self.end_mm
        elif self.rate_mm_s == 0:
            end = self.start_mm
        elif duration_s is None:
            end = math.copysign(math.inf, self.rate_mm_s)
        else:
            end = self.start_mm + self.rate_mm_s * duration_s
        return min(self.start_mm, end), max(self.start_mm, end)


class FileReference(_RefCommon):
    """A text file with one r value (mm) per sample period per line (or `t, r` rows); comments
    (#) and blank lines are skipped; the last value is held."""

    kind: Literal["file"]
    """`file`: r read from a file"""
    path: Path
    """the file (relative paths: to the working directory)"""

    def values_mm(self) -> list[float]:
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            why = getattr(exc, "strerror", None) or str(exc)
            raise ControlConfigError(
                "reference.path", str(self.path), f"cannot read: {why}", "path"
            ) from None
        values = []
        for i, line in enumerate(lines, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            try:
                values.append(float(text.split(",")[-1]))
            except ValueError:
                raise ControlConfigError(
                    "reference.path", f"{self.path}:{i}", f"not a number: {text!r}", "path"
                ) from None
        return values

    def trajectory(self, period_s: float) -> Reference:
        return FromSamples(self.values_mm(), period_s)

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        values = [v for v in self.values_mm() if math.isfinite(v)] or [0.0]
        return min(values), max(values)


class TrapezoidReference(_RefCommon):
    """Ramp up by amplitude_mm in ramp_s, hold hold_s, ramp back down, hold hold_s; from
    offset_mm (the first ramp starts at t = 0)."""

    kind: Literal["trapezoid"]
    """`trapezoid`: ramps and holds"""
    amplitude_mm: FiniteFloat = 20.0
    """the height of the ramps (mm)"""
    ramp_s: PositiveFloat = 2.0
    """the duration of each ramp (s; a whole number of samples)"""
    hold_s: PositiveFloat = 8.0
    """the duration of each hold (s; a whole number of samples)"""
    offset_mm: FiniteFloat = 0.0
    """the low level (mm)"""

    def trajectory(self, period_s: float) -> Reference:
        return Trapezoid(self.amplitude_mm, self.ramp_s, self.hold_s, self.offset_mm, period_s)

    def range_mm(self, period_s: float, duration_s: float | None) -> tuple[float, float]:
        levels = (self.offset_mm, self.offset_mm + self.amplitude_mm)
        return min(levels), max(levels)


ReferenceConfig = Annotated[
    SquareReference
    | StepReference
    | SineReference
    | RampReference
    | TrapezoidReference
    | FileReference,
    Field(discriminator="kind"),
]


# ---- safety ----------------------------------------------------------------------------------

#: the stroke of a rig whose config gives none (and no virtual board): the lab's 200 mm cylinder
DEFAULT_STROKE_MM = 200.0


class SafetyConfig(_Model):
    """Limits checked every cycle; any violation nulls the valve, disarms and latches."""

    position_min_mm: FiniteFloat = 25.0
    """lower soft limit (mm): at least max_speed_mm_s × period_s from the end stop at 0"""
    position_max_mm: FiniteFloat = 175.0
    """upper soft limit (mm): at least max_speed_mm_s × period_s from the end stop at the
    stroke"""
    stroke_mm: PositiveFloat | None = None
    """the cylinder's stroke, end stop to end stop (mm); null: the virtual board plant's, or
    200 mm"""
    max_pressure_bar: PositiveFloat = 210.0
    """a port pressure above this is a fault (bar)"""
    max_valve_volts: PositiveFloat = 10.0
    """|w| clamp before the DAC (V)"""
    missed_sample_budget: int = Field(default=3, ge=1)
    """this many consecutive missed samples is a fault"""
    missed_sample_command: Literal["null", "hold"] = Field(
        default="null", json_schema_extra=_also_null
    )
    """hydrod run's valve command for a cycle without a SAMPLE: null (no fresh measurement, no
    drive) or hold (the previous command, a ZOH)"""
    overrun_budget: int = Field(default=10, ge=1)
    """this many consecutive overrun cycles is a fault"""
    sensor_stuck_cycles: int = Field(default=50, ge=2)
    """the encoder unchanged this many cycles while |w| >= sensor_stuck_volts is a fault"""
    sensor_stuck_volts: PositiveFloat = 3.0
    """the drive (V) above which an unchanged encoder counts as stuck"""
    max_speed_mm_s: PositiveFloat = 250.0
    """the fastest the rod can move (mm/s): a bigger encoder jump between two samples is a
    glitch (SENSOR_RANGE), and the soft limits keep at least one period of it from the stops"""
    fault_policy: Literal["stop", "hold"] = "stop"
    """stop: exit non-zero; hold: keep the valve null, wait for a reset (SIGUSR1)"""

    @field_validator("missed_sample_command", mode="before")
    @classmethod
    def _yaml_null(cls, value: object) -> object:
        # Unquoted, YAML reads `missed_sample_command: null` as None; that means the valve null.
        return "null" if value is None else value

    @model_validator(mode="after")
    def _limits_order(self) -> SafetyConfig:
        if not self.position_min_mm < self.position_max_mm:
            raise FieldError(
                "position_min_mm",
                self.position_min_mm,
                f"must be < position_max_mm ({self.position_max_mm})",
            )
        return self


# ---- logging / scheduling --------------------------------------------------------------------


class LoggingConfig(_Model):
    """The MCAP run log and the daemon's own log lines."""

    directory: Path = Path("runs")
    """where the MCAP run logs go"""
    prefix: str = Field(default="hydrod", pattern=r"^[A-Za-z0-9_.-]+$")
    """the log file name's prefix"""
    # 0.95 s: no record waits longer than this to be on disk; at 10 Hz the writer then ends a
    # chunk every 10th sample (fewer, larger chunks: smaller and cheaper to write, measured by
    # bench/log_cost.py), with 50 ms of margin either side of the 10th, and a kill -9 loses at
    # most 0.95 s + one chunk write (< 1 ms).
    flush_interval_s: float = Field(default=0.95, ge=0.001, le=1.0)
    """<= 1 s: a kill -9 loses at most this much plus one chunk write; >= 1 ms: the writer
    thread would spin against the loop"""
    rotate_bytes: int | None = Field(default=256 * 1024 * 1024, gt=0)
    """start a new log file after this many bytes; null: never"""
    rotate_s: PositiveFloat | None = 3600.0
    """start a new log file after this long (s); null: never"""
    json_logs: bool | None = None
    """structlog JSON lines on stderr; null: JSON when stderr is not a tty (journald)"""
    level: Literal["debug", "info", "warning", "error"] = "info"
    """the lowest level of log line written"""
    status_line: bool = True
    """a live one-line status on a tty (<= 2 Hz)"""
    on_failure: Literal["stop", "continue"] = "stop"
    """when the run log cannot be written (disk full, EFBIG, an I/O error): stop (a
    LOG_FAILURE fault: valve null, disarm; a run that cannot be logged must not go on) or
    continue (keep controlling, unlogged, with a warning every 10 s counting the records
    lost)"""


class SchedulingConfig(_Model):
    """Real-time knobs; each is optional and degrades with a warning when not permitted."""

    fifo_priority: int | None = Field(default=None, ge=1, le=99)
    """SCHED_FIFO priority of the loop thread; null: normal scheduling"""
    cpu_affinity: list[Annotated[int, Field(ge=0)]] | None = Field(default=None, min_length=1)
    """pin the process to these CPUs; null: any"""
    mlockall: bool = False
    """lock all memory (no page faults in the loop)"""
    busy_wait_s: NonNegFloat = 0.0
    """sleep until this long before the deadline, then spin (s)"""
    gc_freeze: bool = True
    """collect and freeze the garbage collector before arming"""
    cpu_dma_latency_us: int | None = Field(default=None, ge=0, le=1_000_000)
    """hold this PM QoS CPU wake-up latency bound (/dev/cpu_dma_latency) while running; 0
    keeps idle CPUs out of deep idle states, as cyclictest does"""


# ---- top level -------------------------------------------------------------------------------


def _is_period(value: Any) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and 0 < value <= 10
    )


service_config.bind_forward_refs(globals())


class HydrodConfig(_Model):
    """hydrod's config: the board link, the loop, the controller, the reference, the limits."""

    link: LinkConfig
    """how hydrod reaches the board: can, serial, or sim (starts the virtual board)"""
    period_s: float = Field(default=0.1, gt=0, le=10, allow_inf_nan=False)
    """the sample period T (s, plant time; the paper's 0.1)"""
    time_scale: float = Field(default=1.0, ge=1.0, le=1000.0)
    """run the loop this many times faster than period_s (plant time); only with a lockstep
    virtual board, whose plant advances one period per SYNC"""
    duration_s: PositiveFloat | None = None
    """stop after this long in plant time (wall: / time_scale); null: run until stopped"""
    calibration: Calibration = Calibration()
    """counts <-> engineering units; must match the board's"""
    controller: ControllerSettings = ControllerSettings()
    """the controller (hydrod/control/params.py)"""
    reference: ReferenceConfig = Field(default_factory=lambda: _empty(kind="square"))
    """the trajectory r(k) to follow"""
    safety: SafetyConfig = SafetyConfig()
    """limits checked every cycle"""
    velocity_filter_tau_s: NonNegFloat = 0.0
    """first-order low-pass on the backward-difference velocity (s; 0: none)"""
    logging: LoggingConfig = LoggingConfig()
    """the run log and log lines"""
    scheduling: SchedulingConfig = SchedulingConfig()
    """real-time scheduling"""
    sim: OptionalSimConfig = None
    """the virtual board for `hydrod sim --config` (this file), with its transport"""
    live: LiveConfig = LiveConfig()
    """the live view: the daemon feeds `hydrod live` (a separate process that serves the
    Foxglove WebSocket protocol) over a Unix socket"""
    experiments: dict[service_config.ExperimentName, service_config.ExperimentConfig] = Field(
        default_factory=dict
    )
    """what `hydrod ctl start NAME` runs under hydrod serve (the top level is the experiment
    `default`)"""
    service: service_config.ServiceConfig = service_config.ServiceConfig()
    """hydrod serve: its operator socket, who may command it, its service log"""

    @model_validator(mode="before")
    @classmethod
    def _sim_period_default(cls, data: Any) -> Any:
        # The embedded board samples at the daemon's rate unless the file says otherwise (a
        # period_s that is itself invalid is reported once, not again for the board).
        if isinstance(data, Mapping):
            link = data.get("link")
            period = data.get("period_s", 0.1)
            if isinstance(link, Mapping) and link.get("kind") == "sim" and _is_period(period):
                board = link.get("board", {})
                if isinstance(board, Mapping) and "sample_period_s" not in board:
                    board = {**board, "sample_period_s": period}
                    data = {**data, "link": {**link, "board": board}}
        return data

    @property
    def sample_timeout_s(self) -> float:
        """The effective link.sample_timeout_s."""
        t = self.link.sample_timeout_s
        return t if t is not None else min(self.loop_period_s / 2, 0.05)

    @property
    def loop_period_s(self) -> float:
        """The wall-clock period of the loop (period_s unless time_scale speeds it up)."""
        return self.period_s / self.time_scale

    @property
    def board(self) -> BoardSettings | None:
        """The virtual board this file describes: link.board, else the `sim:` section."""
        if isinstance(self.link, SimLinkConfig):
            return self.link.board
        return self.sim

    @property
    def stroke_mm(self) -> float:
        """The effective safety.stroke_mm."""
        if self.safety.stroke_mm is not None:
            return self.safety.stroke_mm
        board = self.board
        return board.stroke_mm if board is not None else DEFAULT_STROKE_MM

    @model_validator(mode="after")
    def _cross_checks(self) -> HydrodConfig:
        t = self.link.sample_timeout_s
        if t is not None and t >= self.loop_period_s:
            raise FieldError(
                "link.sample_timeout_s",
                t,
                f"must be < the loop period ({self.loop_period_s:g} s): a sample "
                "may not be awaited into the next cycle",
            )
        if isinstance(self.link, SimLinkConfig):
            board_period = self.link.board.sample_period_s
            if abs(board_period - self.period_s) > 1e-12:
                raise FieldError(
                    "link.board.sample_period_s",
                    board_period,
                    f"must equal period_s ({self.period_s})",
                )
        if self.time_scale != 1.0 and not (
            isinstance(self.link, SimLinkConfig) and self.link.board.timing == "lockstep"
        ):
            raise FieldError(
                "time_scale",
                self.time_scale,
                "!= 1 needs link.kind 'sim' with link.board.timing 'lockstep' (a "
                "real-time plant cannot be sped up)",
            )
        if self.scheduling.busy_wait_s >= self.loop_period_s:
            raise FieldError(
                "scheduling.busy_wait_s",
                self.scheduling.busy_wait_s,
                f"must be < the loop period ({self.loop_period_s:g} s)",
            )
        if self.safety.max_valve_volts > self.calibration.dac_full_scale_volts:
            raise FieldError(
                "safety.max_valve_volts",
                self.safety.max_valve_volts,
                "exceeds the DAC full scale calibration.dac_full_scale_volts "
                f"({self.calibration.dac_full_scale_volts:g})",
            )
        if not isinstance(self.reference, FileReference):  # a file is read when the run starts
            try:
                self.reference.trajectory(self.period_s)
            except ControlConfigError as exc:
                raise FieldError(f"reference.{exc.parameter}", exc.value, exc.reason) from None
        board = self.board
        stroke = self.safety.stroke_mm
        if board is not None and stroke is not None and abs(stroke - board.stroke_mm) > 1e-9:
            raise FieldError(
                "safety.stroke_mm",
                stroke,
                f"must equal the virtual board plant's stroke ({board.stroke_mm:g} "
                "mm), or be left out",
            )
        if self.live.enabled and self.live.period_s > self.logging.flush_interval_s:
            # The logger forwards to the live view at its flushes at the latest.
            raise FieldError(
                "live.period_s",
                self.live.period_s,
                f"must be <= logging.flush_interval_s ({self.logging.flush_interval_s:g} s)",
            )
        return self


# ---- loading ---------------------------------------------------------------------------------


def parse_config(data: Any, source: str = "<config>", layers: Layers | None = None) -> HydrodConfig:
    """Validate an already-parsed mapping; raises ConfigError with one issue per problem."""
    config: HydrodConfig = validate(HydrodConfig, data, source, layers)
    return config


def load_config(paths: str | Path | Sequence[str | Path]) -> HydrodConfig:
    """Read and validate a YAML config file, or several layered ones (later files override
    earlier ones key by key); raises ConfigError (never a bare traceback)."""
    layers = read_layers(paths)
    return parse_config(layers.data, layers.source, layers)


def resolved_data(cfg: HydrodConfig) -> dict[str, Any]:
    """The config with every default filled in, as plain data that `parse_config` takes back
    to the same config (the MCAP metadata)."""
    data: dict[str, Any] = cfg.model_dump(mode="json")
    return data


def resolved_yaml(cfg: HydrodConfig) -> str:
    """`resolved_data` as YAML."""
    return yaml.safe_dump(resolved_data(cfg), sort_keys=False)


def effective_data(cfg: HydrodConfig) -> dict[str, Any]:
    """`resolved_data` with the defaults that follow from other settings computed: the sample
    timeout, the stroke, the MRAC's adaptation dead zone ε0 and break-away hysteresis (what
    `check-config` prints; `parse_config` takes it to a config that runs the same)."""
    data = resolved_data(cfg)
    data["link"]["sample_timeout_s"] = cfg.sample_timeout_s
    data["safety"]["stroke_mm"] = cfg.stroke_mm
    controller = make_controller_for(cfg)
    eps0 = getattr(controller, "epsilon0_volts", None)
    if eps0 is not None:
        ctl = data["controller"]
        ctl["adaptation"]["epsilon0_volts"] = eps0
        if ctl["rest_guard"]["break_away_hysteresis_volts"] is None:
            ctl["rest_guard"]["break_away_hysteresis_volts"] = eps0
    return data


def controller_params(cfg: HydrodConfig) -> ControllerParams:
    """The controller section bound to this loop: period, encoder quantum, valve clamp."""
    return ControllerParams.bind(
        cfg.controller,
        sample_period_s=cfg.period_s,
        encoder_quantum_mm=cfg.calibration.encoder_mm_per_count,
        max_valve_volts=cfg.safety.max_valve_volts,
    )


def make_controller_for(cfg: HydrodConfig) -> Any:
    """The controller `hydrod run` builds from cfg."""
    from hydrod.control import make_controller

    return make_controller(controller_params(cfg))


def make_reference(cfg: HydrodConfig) -> Reference:
    """r(k) relative to the start position (the loop adds it when relative_to_start)."""
    return cfg.reference.trajectory(cfg.period_s)


# ---- what a run needs beyond a valid file -----------------------------------------------------


@dataclass
class RigChecks:
    """Problems that make a run fail for sure (`errors`) and ones that depend on where the rod
    starts (`warnings`)."""

    errors: list[Issue] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def rig_checks(cfg: HydrodConfig) -> RigChecks:
    """What a run needs beyond a valid file (`check-config` and `hydrod run` refuse a config
    with errors here): a controller and a reference that build (the controller's own checks;
    a reference file that reads), soft limits with room to stop before the end stops, and a
    reference that stays inside them (a relative one from the start position, when the file
    knows it: a virtual board's y0_mm; else a warning names the start positions that fail).

    Margins: between two samples a rod at `safety.max_speed_mm_s` moves max_speed · period_s;
    a soft limit closer than that to its end stop could be crossed and the stop hit before a
    sample shows it. (The loop also judges the position predicted at the measured velocity,
    y + v·T·k: hydrod.safety.PREDICTION_PERIODS.)
    """
    out = RigChecks()
    try:
        make_controller_for(cfg)
    except ControlConfigError as exc:
        out.errors.append(Issue(f"controller.{exc.parameter}", exc.value, exc.reason))
    # Each experiment resolved as `hydrod serve` runs it (imported here: it uses this module).
    from hydrod.service.experiments import check_experiments

    out.errors.extend(file_issue(problem) for problem in check_experiments(cfg))
    out.errors.extend(_margin_issues(cfg))
    _check_reference(cfg, out)
    return out


def _margin_issues(cfg: HydrodConfig) -> list[Issue]:
    """Soft limits inside the stroke, each at least one period at top speed from its stop."""
    s = cfg.safety
    lo, hi, stroke = s.position_min_mm, s.position_max_mm, cfg.stroke_mm
    step_mm = s.max_speed_mm_s * cfg.period_s
    why = (
        f"less than the {step_mm:g} mm a rod at safety.max_speed_mm_s ({s.max_speed_mm_s:g} "
        f"mm/s) travels in one period ({cfg.period_s:g} s): the end stop could be hit "
        "between two samples"
    )
    issues = []
    if hi > stroke:
        issues.append(
            Issue(
                "safety.position_max_mm", hi, f"beyond the end stop at the stroke ({stroke:g} mm)"
            )
        )
    elif stroke - hi < step_mm:
        issues.append(
            Issue(
                "safety.position_max_mm",
                hi,
                f"{stroke - hi:g} mm from the end stop at {stroke:g} mm: {why}",
            )
        )
    if lo < step_mm:
        issues.append(
            Issue("safety.position_min_mm", lo, f"{lo:g} mm from the end stop at 0 mm: {why}")
        )
    return issues


def _check_reference(cfg: HydrodConfig, out: RigChecks) -> None:
    """The reference builds and stays inside the soft limits (relative: from the board's
    start when the file knows it, else a warning naming the start positions that fail)."""
    lo, hi = cfg.safety.position_min_mm, cfg.safety.position_max_mm
    try:
        make_reference(cfg)
        rmin, rmax = cfg.reference.range_mm(cfg.period_s, cfg.duration_s)
    except ControlConfigError as exc:
        out.errors.append(Issue(f"reference.{exc.field or exc.parameter}", exc.value, exc.reason))
        return
    span = f"r from {rmin:g} to {rmax:g} mm"
    limits = f"the soft limits [{lo:g}, {hi:g}] mm"
    board = cfg.board
    where = "link.board" if isinstance(cfg.link, SimLinkConfig) else "sim"
    if board is not None and not lo <= board.y0_mm <= hi:
        out.errors.append(
            Issue(f"{where}.y0_mm", board.y0_mm, f"the virtual board starts outside {limits}")
        )
    if not cfg.reference.relative_to_start:
        if rmin < lo or rmax > hi:
            out.errors.append(Issue("reference", _Range(rmin, rmax), f"{span}: outside {limits}"))
    elif rmax - rmin > hi - lo:
        out.errors.append(
            Issue(
                "reference",
                _Range(rmin, rmax),
                f"{span} spans {rmax - rmin:g} mm, more than the "
                f"{hi - lo:g} mm between {limits}: no start position keeps it "
                "inside them",
            )
        )
    elif board is not None and lo <= board.y0_mm <= hi:
        y0 = board.y0_mm
        if y0 + rmin < lo or y0 + rmax > hi:
            out.errors.append(
                Issue(
                    "reference",
                    _Range(rmin, rmax),
                    f"relative to the start at {where}.y0_mm = {y0:g} mm it "
                    f"reaches {y0 + rmin:g} to {y0 + rmax:g} mm, outside "
                    f"{limits}",
                )
            )
    elif board is None:
        out.warnings.append(
            f"reference: relative to the start position, {span}: it stays inside {limits} "
            f"only if the rod starts between {lo - rmin:g} and {hi - rmax:g} mm; from a start "
            f"below {lo - rmin:g} mm or above {hi - rmax:g} mm it leaves them (SOFT_LIMIT)"
        )


def checked(layers: Layers) -> tuple[HydrodConfig, list[str]]:
    """The layered files as a config `hydrod run` may start (`parse_config` and `rig_checks`),
    and the warnings to show; ConfigError names every problem with its file and line."""
    cfg = parse_config(layers.data, layers.source, layers)
    checks = rig_checks(cfg)
    if checks.errors:
        located = []
        for issue in checks.errors:
            source, line = layers.where(tuple(issue.path.split(".")))
            located.append(replace(issue, source=source, line=line))
        raise ConfigError(layers.source, located)
    return cfg, checks.warnings


def load_checked(paths: str | Path | Sequence[str | Path]) -> tuple[HydrodConfig, list[str]]:
    """`checked` on the file(s) at `paths`."""
    return checked(read_layers(paths))


def is_board_config(data: Any) -> bool:
    """A file that is a virtual-board config as a whole (`transport:`, no daemon `link:`)."""
    return isinstance(data, Mapping) and "transport" in data and "link" not in data


@dataclass(frozen=True)
class _Range:
    lo: float
    hi: float

    def __repr__(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}]"
