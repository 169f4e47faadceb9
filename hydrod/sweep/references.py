"""A sweep's references: the daemon's `reference:` section, any kind it knows (the matrix's
trapezoid included), built the daemon's way.

A run builds its reference as the daemon does (`hydrod.config.make_reference`); here is only
the check of a spec on its own, at matrix loading.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hydrod.config import make_reference, parse_config


class ReferenceSpecError(ValueError):
    """A sweep reference that cannot be built; the message names the field."""


def check_reference(spec: Mapping[str, Any], period_s: float = 0.1) -> None:
    """Validate a reference spec alone (matrix loading): ReferenceSpecError if it is bad."""
    data: dict[str, Any] = {"link": {"kind": "sim"}, "period_s": period_s, "reference": dict(spec)}
    try:
        cfg = parse_config(data, "<reference>")
        make_reference(cfg)
    except ValueError as exc:
        raise ReferenceSpecError(str(exc)) from None
