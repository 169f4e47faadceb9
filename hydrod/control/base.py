"""The controller interface the daemon drives, one call per sample period."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

from hydrod.control.params import ReferenceModel
from hydrod.record import Layout, logged

NAN = math.nan


@dataclass(slots=True)
class Telemetry:
    """What every controller reports of its last step (a named record, hydrod.record)."""

    r_mm: float = logged("number", "mm", "reference r(k)")
    x_mm: float = logged("number", "mm", "reference-model output x(k)", decimals=9)
    e_mm: float = logged("number", "mm", "tracking error e = x - y", decimals=9)
    u_volts: float = logged("number", "V", "linear control part u(k)")
    sigma_volts: float = logged("number", "V", "friction compensation sigma(k)")
    w_volts: float = logged("number", "V", "applied (saturated) command w(k)")


class Controller(ABC):
    """One sample at a time: reference r(k) and measured y(k) in, applied valve command out.

    Implementations are pure and deterministic (no I/O, clock or globals); the same sequence of
    calls gives bit-identical outputs. Before the first `step` (or after a fault) call
    `reset(y_mm)`; a `step` on a never-reset controller resets it at the measured y first.
    """

    #: the record class `telemetry()` returns
    telemetry_type: ClassVar[type[Telemetry]] = Telemetry

    def telemetry_sizes(self) -> dict[str, int]:
        """Sizes of the record's per-instance tuples (e.g. the MRAC's theta)."""
        return {}

    @property
    def telemetry_layout(self) -> Layout:
        """The flat view of `telemetry()`: names, units, logged precision (hydrod.record)."""
        layout: Layout | None = getattr(self, "_telemetry_layout", None)
        if layout is None:
            layout = Layout(
                self.telemetry_type,
                title=self.telemetry_type.__name__,
                description="controller telemetry",
                sizes=self.telemetry_sizes(),
            )
            self._telemetry_layout = layout
        return layout

    @property
    def telemetry_fields(self) -> tuple[str, ...]:
        """The flat names of `telemetry()` (theta expanded to theta_0 .. theta_n)."""
        return self.telemetry_layout.names

    def telemetry_values(self) -> dict[str, Any]:
        """The last step's telemetry as an exact flat mapping (NaN kept, nothing rounded)."""
        return self.telemetry_layout.exact(self.telemetry())

    @abstractmethod
    def step(self, r_mm: float, y_mm: float) -> float:
        """Sample k: reference r(k), measurement y(k) -> applied (saturated) command w(k) in V."""

    @abstractmethod
    def telemetry(self) -> Telemetry:
        """The last step's record (indicators 0/1, NaN where a value does not exist)."""

    @abstractmethod
    def reset(self, y_mm: float) -> None:
        """Re-initialise the dynamic state at rest at y_mm; adapted parameters are kept."""


class ReferenceModelState:
    """x(k+1) = a1 x(k) + a2 x(k-1) + b0 r(k) + b1 r(k-1), started at rest at a position."""

    __slots__ = ("_a1", "_a2", "_b0", "_b1", "r_prev", "x", "x_prev")

    def __init__(self, model: ReferenceModel, x0_mm: float) -> None:
        self._a1 = model.a1
        self._a2 = model.a2
        self._b0 = model.b0
        self._b1 = model.b1
        self.reset(x0_mm)

    def reset(self, x0_mm: float) -> None:
        # At rest at x0 with r = x0 the unit-DC-gain model stays put.
        self.x = x0_mm
        self.x_prev = x0_mm
        self.r_prev = x0_mm

    def advance(self, r_mm: float) -> tuple[float, float]:
        """Returns (x(k), x(k+1)) and moves on to k+1."""
        x = self.x
        x_next = self._a1 * x + self._a2 * self.x_prev + self._b0 * r_mm + self._b1 * self.r_prev
        self.x_prev = x
        self.x = x_next
        self.r_prev = r_mm
        return x, x_next


def require_finite(r_mm: float, y_mm: float) -> None:
    """A step's inputs must be finite: one NaN would poison the controller's state for good
    (the MRAC's adapted parameters, the PID's integrator)."""
    if not (math.isfinite(y_mm) and math.isfinite(r_mm)):
        raise ValueError(
            f"r_mm={r_mm!r}, y_mm={y_mm!r}: reference and measurement must be "
            "finite (a NaN would poison the controller's state)"
        )


def saturate(value: float, limit: float) -> float:
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value
