"""The config sections of the service: `experiments:` and `service:` (pydantic models).

`HydrodConfig` (hydrod/config.py) holds them as `experiments` and `service`; the reference and
controller models these refer to are hydrod.config's own (bound by `bind_forward_refs`,
which hydrod/config.py calls before it defines HydrodConfig, so that neither module imports
the other at load time).

An experiment is what `hydrod ctl start NAME` runs, relative to the rest of the config: its
`reference` (default: the top-level `reference`), its `mode` and `controller` overrides
(merged into the top-level `controller`), an optional `duration_s` (none: until `stop`), where
its estimates start (`estimates`: `carry` the running ones over, `fresh` from the controller's
configured start, or explicit start values) and what follows its end (`then`). The top-level
`reference`, `controller.mode` and `duration_s` are the experiment named `default` (what
`hydrod run` runs), unless `experiments:` defines one of that name.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from hydrod.control.params import FrictionVolts, Mode, NominalModel

if TYPE_CHECKING:  # bound at run time by bind_forward_refs (hydrod/config.py)
    from hydrod.config import ReferenceConfig

#: Experiment names become file name prefixes.
NAME_PATTERN = r"^[A-Za-z0-9_.-]+$"
ExperimentName = Annotated[str, Field(pattern=NAME_PATTERN, min_length=1, max_length=64)]

DEFAULT_EXPERIMENT = "default"
DEFAULT_SOCKET = Path("/run/hydrod/hydrod.sock")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class EstimateStart(_Model):
    """Explicit start values of the MRAC's estimates (exact: no initial_relative_error)."""

    nominal: NominalModel | None = Field(
        default=None, description="the plant model the parameter estimates start from"
    )
    friction: FrictionVolts | None = Field(
        default=None, description="the friction estimates' start values (V)"
    )


class ExperimentConfig(_Model):
    """One experiment (module docstring)."""

    description: str = Field(
        default="", description="what the experiment is for (shown by `hydrod ctl experiments`)"
    )
    reference: ReferenceConfig | None = Field(
        default=None, description="the trajectory (default: the top-level reference)"
    )
    mode: Mode | None = Field(
        default=None, description="controller mode (default: controller.mode)"
    )
    controller: dict[str, Any] = Field(
        default_factory=dict,
        description="keys merged into the top-level controller section (e.g. pid gains)",
    )
    duration_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        default=None, description="plant time; null: until `hydrod ctl stop`"
    )
    estimates: Literal["carry", "fresh"] | EstimateStart = Field(
        default="carry",
        description="carry: start from the running estimates; fresh: from the controller's "
        "configured start; or explicit start values {nominal, friction}",
    )
    then: Literal["hold", "idle"] = Field(
        default="hold", description="after the experiment: hold the position, or disarm"
    )

    @field_validator("estimates", mode="before")
    @classmethod
    def _estimates_form(cls, value: object) -> object:
        if isinstance(value, str) and value not in ("carry", "fresh"):
            raise ValueError("must be carry, fresh or a mapping {nominal, friction}")
        return value

    @field_validator("controller")
    @classmethod
    def _no_mode_twice(cls, v: dict[str, Any]) -> dict[str, Any]:
        if "mode" in v:
            raise ValueError("set the experiment's `mode`, not controller.mode")
        return v


def _octal(value: object) -> object:
    # YAML reads 0660 as the octal int 432 already; a quoted "0660" is taken as octal too.
    if isinstance(value, str) and value.isdigit():
        return int(value, 8)
    return value


class ServiceConfig(_Model):
    """`hydrod serve`: its operator socket, who may use it, its logs."""

    socket: Path = Field(
        default=DEFAULT_SOCKET,
        description="the Unix socket (systemd RuntimeDirectory=hydrod); `serve --socket` "
        "overrides it",
    )
    socket_group: str | None = Field(
        default=None,
        description="group of the socket (e.g. hydrod-operators); null: the service's own group",
    )
    socket_mode: int = Field(
        default=0o660, ge=0, le=0o777, description="permissions of the socket (octal, e.g. 0660)"
    )
    viewers: list[str | int] = Field(
        default_factory=list,
        description="may use read-only commands (status, watch, experiments): user names, "
        "uids, or @group",
    )
    operators: list[str | int] = Field(
        default_factory=list,
        description="may use every command (arm, start, ...): user names, uids, or @group; "
        "root and the service's own user always may",
    )
    log_prefix: str = Field(
        default="service",
        pattern=NAME_PATTERN,
        description="the service log (samples outside experiments): "
        "<logging.directory>/<log_prefix>-<UTC start>-<index>.mcap",
    )
    reference_transfer_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] = Field(
        default=1.0,
        description="time constant of the bumpless reference transfer (the "
        "step in r at a reference switch decays with it)",
    )
    answer_timeout_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = Field(
        default=5.0, description="how long a command waits for the control loop's answer"
    )

    @field_validator("socket_mode", mode="before")
    @classmethod
    def _mode_octal(cls, value: object) -> object:
        return _octal(value)

    @field_validator("viewers", "operators")
    @classmethod
    def _principals(cls, v: list[str | int]) -> list[str | int]:
        for item in v:
            if isinstance(item, str) and (not item or item == "@"):
                raise ValueError(f"{item!r}: a user name, a uid or @group")
        return v


def bind_forward_refs(namespace: Mapping[str, Any]) -> None:
    """Resolve the reference types these models use (from hydrod.config)."""
    types = {name: namespace[name] for name in ("ReferenceConfig",)}
    EstimateStart.model_rebuild(_types_namespace=types)
    ExperimentConfig.model_rebuild(_types_namespace=types)
