"""A sweep's references: the daemon's (`reference:` of the config, any kind it knows) and the
trapezoid the matrix adds (2 s ramps, 8 s holds), which the daemon's config has no kind for yet.

`build_reference(spec, cfg)` returns the reference and whether it is relative to the start
position (the daemon's `relative_to_start`, default true).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from hydrod.config import HydrodConfig, format_errors, parse_config
from hydrod.control.reference import Reference, Trapezoid


class TrapezoidReference(BaseModel):
    """Ramp up by amplitude_mm in ramp_s, hold, ramp down, hold (hydrod.control.reference)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["trapezoid"]
    amplitude_mm: float = Field(default=20.0, allow_inf_nan=False)
    ramp_s: float = Field(default=2.0, gt=0, allow_inf_nan=False)
    hold_s: float = Field(default=8.0, gt=0, allow_inf_nan=False)
    offset_mm: float = Field(default=0.0, allow_inf_nan=False)
    relative_to_start: bool = True


class ReferenceSpecError(ValueError):
    """A sweep reference that cannot be built; the message names the field."""


def config_reference(spec: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The mapping for the config's `reference:` section, or None for a sweep-only kind."""
    return None if spec.get("kind") == "trapezoid" else spec


def build_reference(spec: Mapping[str, Any], cfg: HydrodConfig) -> tuple[Reference, bool]:
    """The reference of `spec` at cfg.period_s (cfg.reference holds a daemon-kind spec)."""
    if spec.get("kind") == "trapezoid":
        try:
            tz = TrapezoidReference.model_validate(dict(spec))
        except ValidationError as exc:
            lines = format_errors(exc, spec)
            raise ReferenceSpecError("reference: " + "; ".join(lines)) from None
        ref = Trapezoid(tz.amplitude_mm, tz.ramp_s, tz.hold_s, tz.offset_mm, cfg.period_s)
        return ref, tz.relative_to_start
    from hydrod.daemon import make_reference

    return make_reference(cfg), bool(getattr(cfg.reference, "relative_to_start", True))


def check_reference(spec: Mapping[str, Any], period_s: float = 0.1) -> None:
    """Validate a reference spec alone (matrix loading): ReferenceSpecError if it is bad."""
    data: dict[str, Any] = {"link": {"kind": "sim"}, "period_s": period_s}
    if config_reference(spec) is not None:
        data["reference"] = dict(spec)
    try:
        cfg = parse_config(data, "<reference>")
        build_reference(spec, cfg)
    except ValueError as exc:
        raise ReferenceSpecError(str(exc)) from None
