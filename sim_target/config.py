"""The virtual board's configuration (pydantic v2), and its YAML loader.

The hydrod daemon embeds `SimConfig` as the `sim:` section of its own config, so one file can
describe both ends of a run; `load_sim_config` reads either that section or a file that is a
SimConfig as a whole. Every error names the field path, the value and the reason.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from firmware_protocol.messages import DEFAULT_COMMAND_TIMEOUT_MS, PROTOCOL_VERSION
from firmware_protocol.scaling import Calibration
from sim_target.faults import ScheduledFault
from sim_target.plants.base import plant_class, plant_names


class SimConfigError(ValueError):
    """A sim config that cannot be read or is invalid; the message names every bad field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CanTransport(_Model):
    """A python-can bus: any interface python-can knows (socketcan, udp_multicast, ...)."""

    kind: Literal["can"]
    interface: str = Field(min_length=1)
    channel: str = Field(min_length=1)
    bitrate: int | None = Field(default=None, gt=0)
    node_id: int = Field(default=1, ge=1, le=127)
    #: extra keyword arguments for can.Bus (e.g. udp_multicast's `port`: on Linux only a
    #: distinct port isolates two udp_multicast buses, the group alone does not)
    bus_kwargs: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _no_default_multicast_group(self) -> CanTransport:
        # udp_multicast's default and IPv4 groups leave the host; only interface-local IPv6.
        if self.interface == "udp_multicast" and not self.channel.lower().startswith("ff11:"):
            raise ValueError(
                f"channel={self.channel!r}: udp_multicast needs an interface-local IPv6 group "
                "(ff11::...), other groups leave the host"
            )
        return self


class SerialTransport(_Model):
    """A serial device path (a UART, a USB adapter, or a pty slave)."""

    kind: Literal["serial"]
    port: str = Field(min_length=1)
    baud: int = Field(default=115200, ge=9600)


Transport = Annotated[CanTransport | SerialTransport, Field(discriminator="kind")]


class PlantConfig(BaseModel):
    """`name` picks the plant; every other key goes to that plant's `from_config`."""

    model_config = ConfigDict(extra="allow", frozen=True)

    name: str
    mass: str = "15kg"

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        _import_builtin_plants()
        known = plant_names()
        if v not in known:
            raise ValueError(f"unknown plant {v!r}; known plants: {', '.join(known) or 'none'}")
        return v

    def mapping(self) -> dict[str, Any]:
        """The mapping for the plant's from_config (everything but `name`)."""
        data = self.model_dump()
        data.pop("name")
        return data

    def build(self) -> Any:
        """The plant this section describes (the plant's own from_config checks its keys)."""
        cls: Any = plant_class(self.name)
        return cls.from_config(self.mapping())

    @model_validator(mode="after")
    def _plant_accepts_it(self) -> PlantConfig:
        # Build it once now, so a bad plant key fails at config load with the other errors.
        self.build()
        return self


def _import_builtin_plants() -> None:
    """Import the built-in plant modules so they register; tolerate one that is missing."""
    import importlib

    for mod in ("sim_target.plants.table1", "sim_target.plants.hydraulic"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


class CalibrationConfig(_Model):
    """Maps onto firmware_protocol.scaling.Calibration (the host must use the same values)."""

    encoder_mm_per_count: float = Field(default=0.001, gt=0)
    encoder_zero_count: int = Field(default=0, ge=-(2**31), le=2**31 - 1)
    adc_bits: int = Field(default=12, ge=8, le=16)
    pressure_full_scale_bar: float = Field(default=250.0, gt=0)
    dac_bits: int = Field(default=12, ge=8, le=16)
    dac_full_scale_volts: float = Field(default=10.0, gt=0)

    def to_calibration(self) -> Calibration:
        return Calibration(**self.model_dump())


class TransducerConfig(_Model):
    """One pressure transducer: Gaussian noise (standard deviation) and a fixed offset."""

    noise_bar: float = Field(default=0.2, ge=0)
    offset_bar: float = 0.0

    @field_validator("offset_bar")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be finite")
        return v


class TransducersConfig(_Model):
    a: TransducerConfig = TransducerConfig()
    b: TransducerConfig = TransducerConfig()


_FW_RE = re.compile(r"^(\d{1,3})\.(\d{1,3})\.(\d{1,3})$")


class SimConfig(_Model):
    """The virtual board: transport, timing, plant, sensors, limits, faults."""

    transport: Transport
    timing: Literal["realtime", "lockstep"] = "realtime"
    sample_period_s: float = Field(default=0.1, gt=0, le=10)
    plant: PlantConfig
    y0_mm: float = 0.0
    calibration: CalibrationConfig = CalibrationConfig()
    transducers: TransducersConfig = TransducersConfig()
    command_timeout_ms: int = Field(default=DEFAULT_COMMAND_TIMEOUT_MS, ge=1, le=65535)
    board_id: int = Field(default=1, ge=0, le=0xFFFF)
    firmware_version: str = "1.0.0"
    #: the protocol version this board speaks; set another value to emulate old firmware
    protocol_version: int = Field(default=PROTOCOL_VERSION, ge=0, le=255)
    #: the board's hard limit: a port pressure above it latches OVER_PRESSURE
    over_pressure_bar: float = Field(default=200.0, gt=0)
    rng_seed: int = Field(default=0, ge=0)
    faults: list[ScheduledFault] = Field(default_factory=list)
    #: Unix datagram socket for run-time fault injection (None: no control channel)
    control_socket: str | None = None

    @field_validator("firmware_version")
    @classmethod
    def _semver(cls, v: str) -> str:
        m = _FW_RE.match(v)
        if not m or any(int(g) > 255 for g in m.groups()):
            raise ValueError("must be MAJOR.MINOR.PATCH with each part 0..255")
        return v

    @field_validator("y0_mm")
    @classmethod
    def _within_stroke(cls, v: float, info: ValidationInfo) -> float:
        plant = info.data.get("plant")
        if plant is not None:
            stroke_mm = plant.build().stroke_mm
            if not 0.0 <= v <= stroke_mm:
                raise ValueError(
                    f"must lie within the {plant.name} plant's stroke [0, {stroke_mm:g}] mm"
                )
        return v

    @field_validator("command_timeout_ms")
    @classmethod
    def _timeout_vs_period(cls, v: int, info: ValidationInfo) -> int:
        period_s = info.data.get("sample_period_s")
        if period_s is not None and v < 1.5 * period_s * 1000:
            raise ValueError(
                f"must be at least 1.5 sample periods ({1.5 * period_s * 1000:g} ms for "
                f"sample_period_s={period_s:g}), or the watchdog trips between two good commands"
            )
        return v

    @field_validator("over_pressure_bar")
    @classmethod
    def _limit_within_span(cls, v: float, info: ValidationInfo) -> float:
        cal = info.data.get("calibration")
        if cal is not None and v > cal.pressure_full_scale_bar:
            raise ValueError(
                f"above the transducer full scale {cal.pressure_full_scale_bar:g} bar: the "
                "board could never see it"
            )
        return v

    @property
    def firmware_tuple(self) -> tuple[int, int, int]:
        major, minor, patch = (int(p) for p in self.firmware_version.split("."))
        return major, minor, patch

    @property
    def sample_period_us(self) -> int:
        return round(self.sample_period_s * 1_000_000)


def format_validation_error(exc: ValidationError, prefix: str = "") -> str:
    """One line per error: `path: value=...: reason`."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in (prefix, *err["loc"]) if p != "")
        value = err.get("input")
        reason = err["msg"].removeprefix("Value error, ")
        if isinstance(value, dict) and err["type"] != "model_type":
            # A check across fields of a section: its message names them, not one value.
            lines.append(f"{loc or '<top>'}: {reason}")
            continue
        shown = repr(value)
        if len(shown) > 60:
            shown = shown[:57] + "..."
        lines.append(f"{loc or '<top>'}: value={shown}: {reason}")
    return "\n".join(lines)


def parse_sim_config(data: Any, prefix: str = "") -> SimConfig:
    """Validate a mapping; SimConfigError names every bad field."""
    if not isinstance(data, dict):
        where = prefix or "<top>"
        raise SimConfigError(f"{where}: value={data!r}: must be a mapping")
    try:
        return SimConfig.model_validate(data)
    except ValidationError as exc:
        raise SimConfigError(format_validation_error(exc, prefix)) from None


def load_sim_config(path: str | Path) -> SimConfig:
    """Load a YAML file: its `sim:` section if it has one, else the whole file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SimConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SimConfigError(f"{p}: not valid YAML: {exc}") from None
    if isinstance(data, dict) and "sim" in data:
        return parse_sim_config(data["sim"], prefix="sim")
    return parse_sim_config(data)
