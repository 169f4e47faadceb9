"""A sweep's references: the daemon's `reference:` section, any kind it knows (the matrix's
trapezoid included), built the daemon's way.

`build_reference(spec, cfg)` returns the reference and whether it is relative to the start
position (the daemon's `relative_to_start`, default true).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hydrod.config import HydrodConfig, make_reference, parse_config
from hydrod.control.reference import Reference


class ReferenceSpecError(ValueError):
    """A sweep reference that cannot be built; the message names the field."""


def config_reference(spec: Mapping[str, Any]) -> Mapping[str, Any]:
    """The mapping for the config's `reference:` section (every sweep reference is one)."""
    return spec


def build_reference(spec: Mapping[str, Any], cfg: HydrodConfig) -> tuple[Reference, bool]:
    """The reference of cfg (built from `spec`) at cfg.period_s, and whether it is relative."""
    return make_reference(cfg), bool(getattr(cfg.reference, "relative_to_start", True))


def check_reference(spec: Mapping[str, Any], period_s: float = 0.1) -> None:
    """Validate a reference spec alone (matrix loading): ReferenceSpecError if it is bad."""
    data: dict[str, Any] = {"link": {"kind": "sim"}, "period_s": period_s, "reference": dict(spec)}
    try:
        cfg = parse_config(data, "<reference>")
        build_reference(spec, cfg)
    except ValueError as exc:
        raise ReferenceSpecError(str(exc)) from None
