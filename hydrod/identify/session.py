"""One identification run against a target: safety limits, the sample trace, pressures -> force.

Every command goes through `Session.step`, which clamps it to the configured maximum valve
command and checks each new sample against the safety limits (position soft limits, maximum
pressure, end-limit switches). A violation nulls the valve at once and raises `SafetyTripError`;
the runner then closes the target (valve null, disarm).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from hydrod.identify.target import IdentTarget, Measurement, TargetError


class IdentificationError(RuntimeError):
    """An experiment could not produce its result (the message says which and why)."""


class SafetyTripError(IdentificationError):
    """A safety limit was violated; the valve has been nulled."""


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """The daemon's limits that bound every experiment (config `safety:` section)."""

    position_min_mm: float
    position_max_mm: float
    max_pressure_bar: float
    max_valve_volts: float

    def __post_init__(self) -> None:
        for name in ("position_min_mm", "position_max_mm", "max_pressure_bar", "max_valve_volts"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name}={value!r}: must be finite")
        if not self.position_min_mm < self.position_max_mm:
            raise ValueError(
                f"position_min_mm={self.position_min_mm!r}: must be < position_max_mm="
                f"{self.position_max_mm!r}"
            )
        if self.max_valve_volts <= 0 or self.max_pressure_bar <= 0:
            raise ValueError(
                f"max_valve_volts={self.max_valve_volts!r}, max_pressure_bar="
                f"{self.max_pressure_bar!r}: must be > 0"
            )


@dataclass(frozen=True, slots=True)
class PistonAreas:
    """Areas the port pressures act on: F = p_A·A_A − p_B·A_B (N, with bar and mm²)."""

    a_mm2: float
    b_mm2: float

    def force_n(self, p_a_bar: float, p_b_bar: float) -> float:
        return 0.1 * (p_a_bar * self.a_mm2 - p_b_bar * self.b_mm2)  # 1 bar = 0.1 N/mm²


@dataclass(slots=True)
class Trace:
    """Everything the session saw and sent (for reports and debugging)."""

    t_s: list[float] = field(default_factory=list)
    y_mm: list[float] = field(default_factory=list)
    p_a_bar: list[float] = field(default_factory=list)
    p_b_bar: list[float] = field(default_factory=list)
    w_volts: list[float] = field(default_factory=list)  # command applied after each sample


class Session:
    """Drives `target` one period at a time inside `limits`."""

    def __init__(
        self,
        target: IdentTarget,
        limits: SafetyLimits,
        areas: PistonAreas | None = None,
        max_samples: int = 200_000,
    ) -> None:
        self.target = target
        self.limits = limits
        self.areas = areas
        self.max_samples = max_samples
        self.trace = Trace()
        self._last: Measurement | None = None
        self._prev: Measurement | None = None
        self.w_last_volts = 0.0
        #: called after every sample (progress reporting: `hydrod.progress.Progress.tick`)
        self.on_sample: Callable[[], None] | None = None

    @property
    def period_s(self) -> float:
        return self.target.period_s

    @property
    def q_mm(self) -> float:
        """The encoder quantum."""
        return self.target.mm_per_count

    @property
    def last(self) -> Measurement:
        if self._last is None:
            raise IdentificationError("session not started: no sample taken yet")
        return self._last

    @property
    def d_mm(self) -> float:
        """Displacement over the last period, y(k) − y(k−1) (0 before the second sample)."""
        if self._prev is None:
            return 0.0
        return self.last.y_mm - self._prev.y_mm

    @property
    def samples(self) -> int:
        return len(self.trace.t_s)

    def force_n(self, m: Measurement | None = None) -> float | None:
        """Piston force from the port pressures, or None when the areas are unknown."""
        if self.areas is None:
            return None
        m = m or self.last
        return self.areas.force_n(m.p_a_bar, m.p_b_bar)

    def start(self) -> Measurement:
        m = self.target.sample()
        self._record(m)
        self._check(m)
        return m

    def step(self, w_volts: float) -> Measurement:
        """Apply `w_volts` (clamped to the limit) for one period; return the next sample."""
        if not math.isfinite(w_volts):
            self._null()
            raise IdentificationError(f"experiment produced a non-finite command {w_volts!r} V")
        if self.samples >= self.max_samples:
            self._null()
            raise IdentificationError(
                f"sample budget of {self.max_samples} exhausted; the experiment did not finish"
            )
        lim = self.limits.max_valve_volts
        w = min(max(w_volts, -lim), lim)
        self.target.command(w)
        self.w_last_volts = w
        self.trace.w_volts.append(w)
        m = self.target.sample()
        self._record(m)
        self._check(m)
        return m

    def _record(self, m: Measurement) -> None:
        self._prev, self._last = self._last, m
        tr = self.trace
        tr.t_s.append(m.t_s)
        tr.y_mm.append(m.y_mm)
        tr.p_a_bar.append(m.p_a_bar)
        tr.p_b_bar.append(m.p_b_bar)
        if self.on_sample is not None:
            self.on_sample()

    def _null(self) -> None:
        self.w_last_volts = 0.0
        # If the target is already unusable, its close() nulls the valve again.
        with contextlib.suppress(TargetError):
            self.target.command(0.0)

    def _check(self, m: Measurement) -> None:
        lim = self.limits
        reason = None
        if not lim.position_min_mm <= m.y_mm <= lim.position_max_mm:
            reason = (
                f"position {m.y_mm:.3f} mm outside the soft limits "
                f"[{lim.position_min_mm:g}, {lim.position_max_mm:g}] mm"
            )
        elif max(m.p_a_bar, m.p_b_bar) > lim.max_pressure_bar:
            reason = (
                f"pressure p_A={m.p_a_bar:.1f} / p_B={m.p_b_bar:.1f} bar above the maximum "
                f"{lim.max_pressure_bar:g} bar"
            )
        elif m.limit_retracted or m.limit_extended:
            reason = "an end-limit switch closed"
        if reason is not None:
            self._null()
            raise SafetyTripError(f"safety limit at t={m.t_s:.1f} s: {reason}; valve nulled")
