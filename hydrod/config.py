"""hydrod's configuration: pydantic v2 models loaded from YAML.

Every model forbids unknown keys (a typo must not silently fall back to a default on a rig).
`load_config` turns pydantic's errors into one line per problem that names the field path,
the offending value and the reason, e.g. ``link.node_id: 300 — must be <= 127``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

from firmware_protocol.scaling import Calibration
from hydrod.service import config as service_config
from sim_target.config import SimConfig


class ConfigError(ValueError):
    """A config that cannot be used; `errors` holds one human-readable line per problem."""

    def __init__(self, source: str, errors: list[str]) -> None:
        self.source = source
        self.errors = errors
        super().__init__(f"{source}: invalid config\n" + "\n".join(f"  {e}" for e in errors))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


# ---- link ---------------------------------------------------------------------------


class ReconnectConfig(_Model):
    """What happens after a link loss: the valve is nulled first, always."""

    enabled: bool = Field(default=True, description="try to reconnect and handshake again")
    initial_backoff_s: PositiveFloat = 0.2
    max_backoff_s: PositiveFloat = 5.0
    max_attempts: int = Field(default=0, ge=0, description="0 = keep trying until stopped")
    auto_rearm: bool = Field(
        default=False,
        description="re-arm and resume control after a successful reconnect (off: hold in a "
        "safe state until `hydrod` is restarted or the fault policy says otherwise)",
    )

    @model_validator(mode="after")
    def _backoff_order(self) -> ReconnectConfig:
        if self.max_backoff_s < self.initial_backoff_s:
            raise ValueError(
                f"max_backoff_s ({self.max_backoff_s}) must be >= initial_backoff_s "
                f"({self.initial_backoff_s})"
            )
        return self


class _LinkCommon(_Model):
    sample_timeout_s: PositiveFloat | None = Field(
        default=None,
        description="how long after SYNC the SAMPLE may take before the cycle counts as missed; "
        "default: min(period/2, 50 ms)",
    )
    handshake_timeout_s: PositiveFloat = 2.0
    reconnect: ReconnectConfig = ReconnectConfig()


BusKwarg = str | int | float | bool


class CanLinkConfig(_LinkCommon):
    """A python-can bus: any interface python-can knows (socketcan, pcan, udp_multicast, ...)."""

    kind: Literal["can"]
    interface: str = Field(default="socketcan", min_length=1)
    channel: str = Field(default="can0", min_length=1)
    bitrate: int | None = Field(default=500_000, gt=0, le=1_000_000)
    node_id: int = Field(default=1, ge=1, le=127, description="the board's node id (CANopen-style)")
    bus_kwargs: dict[str, BusKwarg] = Field(
        default_factory=dict, description="extra keyword arguments for can.Bus"
    )


class SerialLinkConfig(_LinkCommon):
    """A serial port (RS-232/USB-serial) opened with pyserial."""

    kind: Literal["serial"]
    port: str = Field(min_length=1)
    baudrate: int = Field(default=115_200, gt=0)


#: The transport of an embedded board config is chosen by `hydrod run` (a pty pair or a fresh
#: udp_multicast group), so configs leave it out; this placeholder is replaced at start.
SIM_TRANSPORT_PLACEHOLDER: dict[str, Any] = {"kind": "serial", "port": "(pty created by hydrod)"}


class SimLinkConfig(_LinkCommon):
    """`hydrod run` starts the virtual board process itself and talks to it over `transport`."""

    kind: Literal["sim"]
    transport: Literal["serial", "can"] = Field(
        default="serial", description="serial: a pty pair; can: a fresh udp_multicast ff11:: group"
    )
    startup_timeout_s: PositiveFloat = 20.0
    board: SimConfig = Field(
        default_factory=lambda: SimConfig.model_validate(
            {"transport": SIM_TRANSPORT_PLACEHOLDER, "plant": {"name": "table1"}}
        ),
        description="the virtual board's config (sim_target.config.SimConfig) without "
        "`transport`; sample_period_s defaults to the daemon's period_s",
    )

    @field_validator("board", mode="before")
    @classmethod
    def _fill_transport(cls, v: Any) -> Any:
        if isinstance(v, Mapping):
            # The placeholder itself is accepted so that a resolved config reads back in.
            given = v.get("transport")
            placeholder = SIM_TRANSPORT_PLACEHOLDER["port"]
            if given is not None and not (
                isinstance(given, Mapping) and given.get("port") == placeholder
            ):
                raise ValueError("leave `transport` out: hydrod run picks it (link.transport)")
            data = dict(v)
            data["transport"] = SIM_TRANSPORT_PLACEHOLDER
            data.setdefault("plant", {"name": "table1"})
            return data
        return v


LinkConfig = Annotated[
    CanLinkConfig | SerialLinkConfig | SimLinkConfig, Field(discriminator="kind")
]


# ---- calibration --------------------------------------------------------------------


class CalibrationConfig(_Model):
    """Counts <-> engineering units; must match the board's (firmware_protocol.scaling)."""

    encoder_mm_per_count: PositiveFloat = 0.001
    encoder_zero_count: int = 0
    adc_bits: int = Field(default=12, ge=8, le=16)
    pressure_full_scale_bar: PositiveFloat = 250.0
    dac_bits: int = Field(default=12, ge=8, le=16)
    dac_full_scale_volts: PositiveFloat = 10.0

    def to_calibration(self) -> Calibration:
        return Calibration(**self.model_dump())


# ---- controller ---------------------------------------------------------------------


class NominalModelConfig(_Model):
    """The nominal plant y(k+1) = a1 y(k) + a2 y(k-1) + b0 m(k) + b1 m(k-1) (Table 1, mm/V)."""

    a1: FiniteFloat = 1.9685
    a2: FiniteFloat = -0.9685
    b0: FiniteFloat = 0.2174
    b1: FiniteFloat = 0.0049

    @model_validator(mode="after")
    def _structure(self) -> NominalModelConfig:
        if abs(self.a1 + self.a2 - 1.0) > 1e-3:
            raise ValueError(
                f"a1 + a2 = {self.a1 + self.a2:.6g}: must be 1 (the cylinder integrates)"
            )
        if self.b0 == 0:
            raise ValueError("b0 = 0: must be non-zero (relative degree 1)")
        if abs(self.b1) >= abs(self.b0):
            raise ValueError(
                f"|b1| ({abs(self.b1)}) must be < |b0| ({abs(self.b0)}): minimum phase"
            )
        return self


class FrictionConfig(_Model):
    """Nominal friction referred to the valve input, volts, all >= 0 (derivation §3)."""

    f_s_pos_volts: NonNegFloat = 1.0
    f_s_neg_volts: NonNegFloat = 0.6
    f_c_pos_volts: NonNegFloat = 0.5
    f_c_neg_volts: NonNegFloat = 0.3


class AdaptationConfig(_Model):
    """The normalised projection estimator (derivation §6, §8)."""

    gain_a: float = Field(default=1.0, gt=0, lt=2, description="a in 0 < a < 2")
    c: float = Field(default=0.97, ge=0.95, le=0.99, description="normalisation constant")
    epsilon0_volts: NonNegFloat | None = Field(
        default=None, description="adaptation dead zone; None: from the encoder quantum"
    )
    velocity_zero_counts: int = Field(
        default=10,
        ge=2,
        description="|Δcount| per sample <= this reads as 'velocity zero' (s = 1)",
    )
    alpha0_bounds: tuple[PositiveFloat, PositiveFloat] = Field(
        default=(1 / 3, 3.0), description="α̂0 kept within these multiples of α̂0(0)"
    )
    friction_max_volts: PositiveFloat = 5.0
    beta_max: float = Field(default=0.95, gt=0, lt=1, description="|b̂1/b̂0| limit")
    gamma_scaling: bool = Field(default=True, description="Γ puts the y entries in volts")
    adapt: bool = Field(default=True, description="false freezes the parameter estimates")

    @field_validator("alpha0_bounds")
    @classmethod
    def _bounds_order(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] <= 1 <= v[1]:
            raise ValueError("must be [low, high] with low <= 1 <= high")
        return v


class RestGuardConfig(_Model):
    """Stops valve chatter at rest (hydrod/control/mrac.py, "Hunting at rest"): no static
    compensation while the rod sits on target, and a hysteresis on the break-away direction."""

    enabled: bool = Field(
        default=True, description="false: the paper's scheme (static compensation every sample)"
    )
    hold_counts: tuple[PositiveFloat, PositiveFloat] | None = Field(
        default=(1.0, 2.0),
        description="(enter, leave) in encoder counts: at rest within `enter` counts of target "
        "no static compensation, until r moves or the error exceeds `leave` twice; null: no hold",
    )
    break_away_hysteresis_volts: NonNegFloat | None = Field(
        default=None, description="break-away direction hysteresis; null: the adaptation dead zone"
    )

    @field_validator("hold_counts")
    @classmethod
    def _enter_below_leave(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not v[0] <= v[1]:
            raise ValueError("must be [enter, leave] with enter <= leave")
        return v


class PidConfig(_Model):
    """Parallel PID on e = x - y (the baseline): filtered D, conditional integration."""

    kp_v_per_mm: NonNegFloat = 1.0
    ki_v_per_mm_s: NonNegFloat = 0.2
    kd_v_s_per_mm: NonNegFloat = 0.0
    tf_s: NonNegFloat = 0.2


class ReferenceModelConfig(_Model):
    """ZOH of ωn²/(s² + 2ζωn s + ωn²) at period_s: unit DC gain, relative degree 1."""

    omega_n_rad_s: PositiveFloat = 4.0
    zeta: PositiveFloat = 1.0


class ControllerConfig(_Model):
    mode: Literal["pid", "none", "static", "coulomb", "both"] = Field(
        default="both",
        description="pid, or the MRAC with friction compensation none/static/coulomb/both",
    )
    nominal: NominalModelConfig = NominalModelConfig()
    friction: FrictionConfig = FrictionConfig()
    initial_relative_error: float = Field(
        default=0.4,
        ge=-0.9,
        le=0.9,
        description="start the estimates this far off (paper: 0.4): b's ×(1+e), friction ×(1-e)",
    )
    adaptation: AdaptationConfig = AdaptationConfig()
    rest_guard: RestGuardConfig = RestGuardConfig()
    pid: PidConfig = PidConfig()
    reference_model: ReferenceModelConfig = ReferenceModelConfig()
    w_max_volts: PositiveFloat = Field(default=10.0, description="controller output saturation")


# ---- reference ----------------------------------------------------------------------


class _RefCommon(_Model):
    relative_to_start: bool = Field(
        default=True,
        description="add the rod position at start to the trajectory (0 = where it starts)",
    )


class SquareReference(_RefCommon):
    """The paper's test signal: offset, then offset + amplitude, each for half a period."""

    kind: Literal["square"]
    amplitude_mm: FiniteFloat = 20.0
    period_s: PositiveFloat = 20.0
    offset_mm: FiniteFloat = 0.0
    start_high: bool = True


class StepReference(_RefCommon):
    kind: Literal["step"]
    initial_mm: FiniteFloat = 0.0
    final_mm: FiniteFloat = 10.0
    at_s: NonNegFloat = 1.0


class SineReference(_RefCommon):
    kind: Literal["sine"]
    amplitude_mm: FiniteFloat = 10.0
    period_s: PositiveFloat = 10.0
    offset_mm: FiniteFloat = 0.0
    phase_rad: FiniteFloat = 0.0


class RampReference(_RefCommon):
    kind: Literal["ramp"]
    start_mm: FiniteFloat = 0.0
    rate_mm_s: FiniteFloat = 1.0
    end_mm: FiniteFloat | None = None


class FileReference(_RefCommon):
    """A text file with one r value (mm) per sample period per line; the last is held."""

    kind: Literal["file"]
    path: Path


ReferenceConfig = Annotated[
    SquareReference | StepReference | SineReference | RampReference | FileReference,
    Field(discriminator="kind"),
]


# ---- safety -------------------------------------------------------------------------


class SafetyConfig(_Model):
    """Limits checked every cycle; any violation nulls the valve, disarms and latches."""

    position_min_mm: FiniteFloat = 5.0
    position_max_mm: FiniteFloat = 195.0
    max_pressure_bar: PositiveFloat = 210.0
    max_valve_volts: PositiveFloat = Field(default=10.0, description="|w| clamp before the DAC")
    missed_sample_budget: int = Field(
        default=3, ge=1, description="this many consecutive missed samples is a fault"
    )
    missed_sample_command: Literal["null", "hold"] = Field(
        default="null",
        description="hydrod run's valve command for a cycle without a SAMPLE: null (no fresh "
        "measurement, no drive) or hold (the previous command, a ZOH)",
    )
    overrun_budget: int = Field(
        default=10, ge=1, description="this many consecutive overrun cycles is a fault"
    )
    sensor_stuck_cycles: int = Field(
        default=50, ge=2, description="encoder unchanged this many cycles while |w| >= stuck volts"
    )
    sensor_stuck_volts: PositiveFloat = 3.0
    max_speed_mm_s: PositiveFloat = Field(
        default=250.0,
        description="a bigger encoder jump between two samples is a glitch (SENSOR_RANGE)",
    )
    fault_policy: Literal["stop", "hold"] = Field(
        default="stop",
        description="stop: exit non-zero; hold: keep the valve null, wait for a reset",
    )

    @field_validator("missed_sample_command", mode="before")
    @classmethod
    def _yaml_null(cls, value: object) -> object:
        # Unquoted, YAML reads `missed_sample_command: null` as None; that means the valve null.
        return "null" if value is None else value

    @model_validator(mode="after")
    def _limits_order(self) -> SafetyConfig:
        if not self.position_min_mm < self.position_max_mm:
            raise ValueError(
                f"position_min_mm ({self.position_min_mm}) must be < position_max_mm "
                f"({self.position_max_mm})"
            )
        return self


# ---- logging / scheduling -----------------------------------------------------------


class LoggingConfig(_Model):
    directory: Path = Path("runs")
    prefix: str = Field(default="hydrod", pattern=r"^[A-Za-z0-9_.-]+$")
    # 0.95 s: no record waits longer than this to be on disk; at 10 Hz the writer then ends a
    # chunk every 10th sample (fewer, larger chunks: smaller and cheaper to write, measured by
    # bench/log_cost.py), with 50 ms of margin either side of the 10th, and a kill -9 loses at
    # most 0.95 s + one chunk write (< 1 ms).
    flush_interval_s: float = Field(
        default=0.95, ge=0.001, le=1.0,
        description="<= 1 s: a kill -9 loses at most this much plus one chunk write; "
                    ">= 1 ms: the writer thread would spin against the loop",
    )
    rotate_bytes: int | None = Field(default=256 * 1024 * 1024, gt=0)
    rotate_s: PositiveFloat | None = 3600.0
    json_logs: bool | None = Field(
        default=None, description="structlog JSON (default: not on a tty)"
    )
    level: Literal["debug", "info", "warning", "error"] = "info"
    status_line: bool = Field(default=True, description="live one-line status on a tty (<= 2 Hz)")


class SchedulingConfig(_Model):
    """Real-time knobs; each is optional and degrades with a warning when not permitted."""

    fifo_priority: int | None = Field(default=None, ge=1, le=99, description="SCHED_FIFO priority")
    cpu_affinity: list[Annotated[int, Field(ge=0)]] | None = Field(default=None, min_length=1)
    mlockall: bool = False
    busy_wait_s: NonNegFloat = Field(
        default=0.0, description="sleep until this long before the deadline, then spin"
    )
    gc_freeze: bool = True
    cpu_dma_latency_us: int | None = Field(
        default=None,
        ge=0,
        le=1_000_000,
        description="hold this PM QoS CPU wake-up latency bound (/dev/cpu_dma_latency) while "
        "running; 0 keeps idle CPUs out of deep idle states, as cyclictest does",
    )


# ---- top level ----------------------------------------------------------------------

service_config.bind_forward_refs(globals())


class HydrodConfig(_Model):
    link: LinkConfig
    period_s: float = Field(default=0.1, gt=0, le=10, allow_inf_nan=False)
    time_scale: float = Field(
        default=1.0,
        ge=1.0,
        le=1000.0,
        description="run the loop this many times faster than period_s (plant time); only "
        "with a lockstep virtual board, whose plant advances one period per SYNC",
    )
    duration_s: PositiveFloat | None = Field(
        default=None,
        description="stop after this long in plant time (wall: /time_scale); None: run",
    )
    calibration: CalibrationConfig = CalibrationConfig()
    controller: ControllerConfig = ControllerConfig()
    reference: ReferenceConfig = Field(default_factory=lambda: SquareReference(kind="square"))
    safety: SafetyConfig = SafetyConfig()
    velocity_filter_tau_s: NonNegFloat = Field(
        default=0.0,
        description="first-order low-pass on the backward-difference velocity (0: none)",
    )
    logging: LoggingConfig = LoggingConfig()
    scheduling: SchedulingConfig = SchedulingConfig()
    sim: SimConfig | None = Field(
        default=None, description="the virtual board's config for `hydrod sim --config` (this file)"
    )
    experiments: dict[service_config.ExperimentName, service_config.ExperimentConfig] = Field(
        default_factory=dict, description="what `hydrod ctl start NAME` runs (hydrod serve)")
    service: service_config.ServiceConfig = service_config.ServiceConfig()

    @model_validator(mode="before")
    @classmethod
    def _sim_period_default(cls, data: Any) -> Any:
        # The embedded board samples at the daemon's rate unless the file says otherwise.
        if isinstance(data, Mapping):
            link = data.get("link")
            if isinstance(link, Mapping) and link.get("kind") == "sim":
                board = link.get("board") or {}
                if isinstance(board, Mapping) and "sample_period_s" not in board:
                    board = {**board, "sample_period_s": data.get("period_s", 0.1)}
                    data = {**data, "link": {**link, "board": board}}
        return data

    @property
    def sample_timeout_s(self) -> float:
        t = self.link.sample_timeout_s
        return t if t is not None else min(self.loop_period_s / 2, 0.05)

    @property
    def loop_period_s(self) -> float:
        """The wall-clock period of the loop (period_s unless time_scale speeds it up)."""
        return self.period_s / self.time_scale

    @model_validator(mode="after")
    def _cross_checks(self) -> HydrodConfig:
        t = self.link.sample_timeout_s
        if t is not None and t >= self.loop_period_s:
            raise ValueError(
                f"link.sample_timeout_s ({t}) must be < the loop period ({self.loop_period_s}): "
                "a sample may not be awaited into the next cycle"
            )
        if isinstance(self.link, SimLinkConfig):
            board_period = self.link.board.sample_period_s
            if abs(board_period - self.period_s) > 1e-12:
                raise ValueError(
                    f"link.board.sample_period_s ({board_period}) must equal period_s "
                    f"({self.period_s})"
                )
        if self.time_scale != 1.0 and not (
            isinstance(self.link, SimLinkConfig) and self.link.board.timing == "lockstep"
        ):
            raise ValueError(
                f"time_scale ({self.time_scale}) != 1 needs link.kind 'sim' with "
                "link.board.timing 'lockstep' (a real-time plant cannot be sped up)"
            )
        if self.scheduling.busy_wait_s >= self.loop_period_s:
            raise ValueError(
                f"scheduling.busy_wait_s ({self.scheduling.busy_wait_s}) must be < period_s"
            )
        if self.safety.max_valve_volts > self.calibration.dac_full_scale_volts:
            raise ValueError(
                f"safety.max_valve_volts ({self.safety.max_valve_volts}) exceeds the DAC full "
                f"scale calibration.dac_full_scale_volts ({self.calibration.dac_full_scale_volts})"
            )
        return self


# ---- loading and error formatting -------------------------------------------------------

_TAGS = {"can", "serial", "sim", "square", "step", "sine", "ramp", "file"}
_UNION_TAG = re.compile(r"^(function-after|function-before|function-wrap)\[.*\]$")


def _field_path(loc: tuple[int | str, ...], data: Any) -> str:
    """`('link', 'can', 'node_id')` -> `link.node_id` (drop discriminator tags pydantic adds)."""
    parts: list[str] = []
    node: Any = data
    for item in loc:
        if isinstance(item, str) and _UNION_TAG.match(item):
            continue
        if (
            isinstance(item, str)
            and item in _TAGS
            and not (isinstance(node, Mapping) and item in node)
        ):
            continue  # a discriminated-union tag, not a key of the input
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + item)
        node = node.get(item) if isinstance(node, Mapping) else None
    return "".join(parts) or "(top level)"


def _reason(err: ErrorDetails) -> str:
    kind = err["type"]
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        return "unknown key (not a field of this section)"
    if kind == "missing":
        return "required field is missing"
    if kind in ("less_than_equal", "less_than", "greater_than", "greater_than_equal"):
        op = {
            "less_than_equal": "<=",
            "less_than": "<",
            "greater_than": ">",
            "greater_than_equal": ">=",
        }[kind]
        bound = next(iter(ctx.values()), "?")
        return f"must be {op} {bound}"
    if kind == "union_tag_invalid":
        return f"unknown kind; expected one of {ctx.get('expected_tags', '?')}"
    if kind == "union_tag_not_found":
        return f"missing '{str(ctx.get('discriminator', 'kind')).strip(chr(39))}' key"
    if kind == "value_error":
        msg = str(err["msg"])
        return msg.removeprefix("Value error, ")
    if kind == "finite_number":
        return "must be a finite number"
    msg = str(err["msg"])
    return msg[:1].lower() + msg[1:]


def _value(err: ErrorDetails) -> str:
    if err["type"] == "missing":
        return "(absent)"
    value = err.get("input")
    if isinstance(value, Mapping):
        return "{...}"
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 60 else text[:57] + "..."


def format_errors(exc: ValidationError, data: Any) -> list[str]:
    """One `path: value — reason` line per pydantic error."""
    lines = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        path, value = _field_path(loc, data), _value(err)
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            key = str((err.get("ctx") or {}).get("discriminator", "kind")).strip("'")
            path = f"{path}.{key}"
            tag = (err.get("ctx") or {}).get("tag")
            value = repr(tag) if tag is not None else "(absent)"
        # A model-level validator reports at its section; its message names the fields.
        lines.append(f"{path}: {value} — {_reason(err)}")
    return lines


def parse_config(data: Any, source: str = "<config>") -> HydrodConfig:
    """Validate an already-parsed mapping; raises ConfigError with formatted lines."""
    if not isinstance(data, Mapping):
        raise ConfigError(source, [f"(top level): {type(data).__name__} — must be a mapping"])
    try:
        return HydrodConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(source, format_errors(exc, data)) from None


def load_config(path: str | Path) -> HydrodConfig:
    """Read and validate a YAML config file; raises ConfigError (never a bare traceback)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), [f"cannot read the file: {exc.strerror or exc}"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(str(p), [f"YAML syntax error at {where}: {problem}"]) from None
    if data is None:
        data = {}
    return parse_config(data, str(p))


def resolved_data(cfg: HydrodConfig) -> dict[str, Any]:
    """The config with every default filled in, as plain data that `parse_config` takes back
    to the same config (check-config, MCAP metadata).

    An embedded board's `transport` is left out: `hydrod run` picks it at start, so the model
    only holds a placeholder, which is no part of what the user configured.
    """
    data = cfg.model_dump(mode="json")
    board = data["link"].get("board")
    if isinstance(board, dict):
        board.pop("transport", None)
    return data


def resolved_yaml(cfg: HydrodConfig) -> str:
    """`resolved_data` as YAML."""
    return yaml.safe_dump(resolved_data(cfg), sort_keys=False)
