"""The virtual board's configuration (pydantic v2), and its YAML loader.

`BoardSettings` is the board without its transport: hydrod embeds it as `link.board` of a
`link.kind: sim` config (`hydrod run` picks the transport). `SimConfig` adds the transport: the
config of a board started on its own (`hydrod sim`, `python -m sim_target`), a file of its own
or the `sim:` section of a daemon config. `load_sim_config` reads either; files are read and
errors reported as for hydrod's own config (`hydrod.config_io`): every error names the field
path, the value and the reason.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from firmware_protocol.messages import DEFAULT_COMMAND_TIMEOUT_MS, PROTOCOL_VERSION
from firmware_protocol.scaling import Calibration
from hydrod.config_io import (
    ConfigError,
    FieldError,
    Issue,
    Layers,
    file_issue,
    issues_from,
    read_layers,
    validate,
)
from hydrod.control.params import TABLE1_COEFFICIENTS
from sim_target.faults import ScheduledFault
from sim_target.plants.base import plant_class, plant_names


class SimConfigError(ConfigError):
    """A sim config that cannot be read or is invalid; the message names every bad field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class CanTransport(_Model):
    """A python-can bus: any interface python-can knows (socketcan, udp_multicast, ...)."""

    kind: Literal["can"]
    """`can`: a python-can bus"""
    interface: str = Field(min_length=1)
    """the python-can interface name (socketcan, udp_multicast, pcan, ...)"""
    channel: str = Field(min_length=1)
    """the channel (can0, vcan0; for udp_multicast an interface-local IPv6 group ff11::...)"""
    bitrate: int | None = Field(default=None, gt=0)
    """the bitrate for interfaces that set it (null: the interface's own)"""
    node_id: int = Field(default=1, ge=1, le=127)
    """this board's node id (CANopen-style, 1..127)"""
    bus_kwargs: dict[str, Any] = Field(default_factory=dict)
    """extra keyword arguments for can.Bus (e.g. udp_multicast's `port`: on Linux only a
    distinct port isolates two udp_multicast buses, the group alone does not)"""

    @model_validator(mode="after")
    def _no_default_multicast_group(self) -> CanTransport:
        # udp_multicast's default and IPv4 groups leave the host; only interface-local IPv6.
        if self.interface == "udp_multicast" and not self.channel.lower().startswith("ff11:"):
            raise FieldError(
                "channel",
                self.channel,
                "udp_multicast needs an interface-local IPv6 group (ff11::...), "
                "other groups leave the host",
            )
        return self


class SerialTransport(_Model):
    """A serial device path (a UART, a USB adapter, or a pty slave)."""

    kind: Literal["serial"]
    """`serial`: a serial device"""
    port: str = Field(min_length=1)
    """the device path (/dev/ttyUSB0, a pty slave)"""
    baud: int = Field(default=115200, ge=9600)
    """the baud rate"""


Transport = Annotated[CanTransport | SerialTransport, Field(discriminator="kind")]

#: the paper's two loads, the mass presets of the built-in plants
PAPER_LOADS = tuple(TABLE1_COEFFICIENTS)

# Prefixes the plants put in front of their messages; the config names the field instead.
_PLANT_PREFIX = re.compile(r"^(?:\w+Params\.\w+: |\w+ plant config: |table1 config )")


def _plant_error(exc: Exception, mapping: Mapping[str, Any]) -> FieldError:
    """A plant's own refusal, at the key it names (the one it names first)."""
    text = _PLANT_PREFIX.sub("", str(exc))
    named = [
        (m.start(), k)
        for k in mapping
        if (m := re.search(rf"(?<!\w){re.escape(str(k))}(?!\w)", str(exc)))
    ]
    if len(named) == 1 or (named and "not both" not in text):
        key = min(named)[1]
        text = re.sub(rf"^'?{re.escape(key)}'?(=\S+?)?:\s*", "", text)
        return FieldError(key, mapping[key], text)
    return FieldError(None, None, text)


class PlantConfig(BaseModel):
    """`name` picks the plant; every other key goes to that plant's `from_config`
    (sim_target/PLANTS.md lists them)."""

    model_config = ConfigDict(extra="allow", frozen=True, use_attribute_docstrings=True)

    name: str
    """the plant: table1 (the paper's discrete model) or hydraulic (nonlinear)"""
    mass: str | None = None
    """the load preset, '15kg' or '1.5kg' (the paper's two loads; default: 15kg). The
    hydraulic plant also takes mass_kg (kg) instead"""

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        _import_builtin_plants()
        known = plant_names()
        if v not in known:
            raise ValueError(f"unknown plant {v!r}; known plants: {', '.join(known) or 'none'}")
        return v

    @field_validator("mass", mode="before")
    @classmethod
    def _preset_name(cls, v: object) -> object:
        if v is not None and not isinstance(v, str):
            raise ValueError(
                f"must be a load preset name: {' or '.join(map(repr, PAPER_LOADS))}"
                " (the hydraulic plant takes a mass in kg as mass_kg)"
            )
        return v

    @model_serializer(mode="wrap")
    def _without_unset_mass(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data: dict[str, Any] = handler(self)
        if data.get("mass") is None:
            data.pop("mass", None)  # the plant's own default: no key, as in the file
        return data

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
        try:
            self.build()
        except (ValueError, TypeError) as exc:
            raise _plant_error(exc, self.mapping()) from None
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


class TransducerConfig(_Model):
    """One pressure transducer: Gaussian noise (standard deviation) and a fixed offset."""

    noise_bar: float = Field(default=0.2, ge=0, allow_inf_nan=False)
    """standard deviation of the Gaussian noise (bar)"""
    offset_bar: float = Field(default=0.0, allow_inf_nan=False)
    """a fixed offset added to the reading (bar)"""


class TransducersConfig(_Model):
    """The two port pressure transducers."""

    a: TransducerConfig = TransducerConfig()
    """the cap-side (A) port"""
    b: TransducerConfig = TransducerConfig()
    """the rod-side (B) port"""


_FW_RE = re.compile(r"^(\d{1,3})\.(\d{1,3})\.(\d{1,3})$")


class BoardSettings(_Model):
    """The virtual board without its transport: timing, plant, sensors, limits, faults."""

    timing: Literal["realtime", "lockstep"] = "realtime"
    """realtime: the plant runs on the wall clock; lockstep: one sample period of plant time
    per SYNC (reproducible, and can run faster than real time)"""
    sample_period_s: float = Field(default=0.1, gt=0, le=10, allow_inf_nan=False)
    """the board's sample period (s); embedded in a daemon config: the daemon's period_s"""
    plant: PlantConfig = PlantConfig(name="table1")
    """the simulated plant behind the board (default: table1, 15 kg)"""
    y0_mm: float = Field(default=0.0, allow_inf_nan=False)
    """the rod position at start (mm, within the plant's stroke)"""
    calibration: Calibration = Calibration()
    """counts <-> units: must match the daemon's calibration"""
    transducers: TransducersConfig = TransducersConfig()
    """noise and offset of the pressure transducers"""
    command_timeout_ms: int = Field(default=DEFAULT_COMMAND_TIMEOUT_MS, ge=1, le=65535)
    """the command watchdog: armed without a fresh VALVE_CMD this long, the board nulls the
    valve and latches WATCHDOG (>= 1.5 sample periods)"""
    board_id: int = Field(default=1, ge=0, le=0xFFFF)
    """the id the board reports in IDENTIFY"""
    firmware_version: str = "1.0.0"
    """the firmware version the board reports, MAJOR.MINOR.PATCH"""
    protocol_version: int = Field(default=PROTOCOL_VERSION, ge=0, le=255)
    """the protocol version this board speaks; set another value to emulate old firmware"""
    over_pressure_bar: float = Field(default=200.0, gt=0, allow_inf_nan=False)
    """the board's hard limit: a port pressure above it latches OVER_PRESSURE"""
    rng_seed: int = Field(default=0, ge=0)
    """seed of the transducer noise (runs are reproducible)"""
    faults: list[ScheduledFault] = Field(default_factory=list)
    """faults to inject at a time or a SYNC count (sim_target/BOARD.md)"""
    control_socket: str | None = None
    """Unix datagram socket for run-time fault injection (null: no control channel)"""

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

    @property
    def stroke_mm(self) -> float:
        """The plant's stroke (end stop to end stop)."""
        return float(self.plant.build().stroke_mm)


class SimConfig(BoardSettings):
    """The virtual board as its own process: its transport and everything in BoardSettings."""

    transport: Transport
    """the bus or device the board listens on"""


def format_validation_error(exc: ValidationError, prefix: str = "") -> str:
    """One line per error, `path: value — reason` (the fault injection channel's replies)."""
    loc = tuple(p for p in prefix.split(".") if p)
    return "\n".join(i.text() for i in issues_from(exc, None, None, prefix=loc))


def parse_sim_config(
    data: Any, prefix: str = "", source: str = "<sim config>", layers: Layers | None = None
) -> SimConfig:
    """Validate a mapping; SimConfigError names every bad field."""
    loc = tuple(p for p in prefix.split(".") if p)
    if isinstance(data, Mapping) and "transport" not in data and "link" in data:
        raise SimConfigError(source, [_daemon_config_issue(data)])
    config: SimConfig = validate(SimConfig, data, source, layers, loc, SimConfigError)
    return config


def _daemon_config_issue(data: Mapping[str, Any]) -> Issue:
    link = data.get("link")
    kind = link.get("kind") if isinstance(link, Mapping) else None
    if kind == "sim":
        why = (
            "it is a daemon config with `link.kind: sim`, whose virtual board `hydrod run` "
            "starts itself: run it with `hydrod run --config FILE`"
        )
    else:
        why = (
            "it is a daemon config: add a `sim:` section (a board config with a "
            "`transport:`, see configs/sim-udp-table1-15kg.yaml) or give a board config "
            "(configs/boards/)"
        )
    return file_issue(f"no `sim:` section: {why}")


def load_sim_config(paths: str | Path | Sequence[str | Path]) -> SimConfig:
    """Load YAML file(s), layered: the `sim:` section if there is one, else the whole file."""
    try:
        layers = read_layers(paths)
    except ConfigError as exc:
        raise SimConfigError(exc.source, exc.issues) from None
    data = layers.data
    if "sim" in data:
        return parse_sim_config(data["sim"], "sim", layers.source, layers)
    return parse_sim_config(data, "", layers.source, layers)
