"""Reference trajectories r(k): pure, immutable, indexed by the sample number k >= 0.

Each is a function of k only (t = k·T), so the daemon, the simulator benches and the tests get
the same r(k) for the same k, without any clock.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

from hydrod.control.params import ControlConfigError


def _check(name: str, value: float, *, positive: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ControlConfigError(name, value, "must be a finite number")
    if positive and value <= 0.0:
        raise ControlConfigError(name, value, "must be > 0")


class Reference(ABC):
    """r(k) in mm for sample k (k >= 0), at the sample period given on construction."""

    sample_period_s: float

    @abstractmethod
    def value(self, k: int) -> float:
        """r(k) in mm."""

    def __call__(self, k: int) -> float:
        if k < 0:
            raise ValueError(f"k={k}: sample index must be >= 0")
        return self.value(k)

    def samples(self, n: int) -> list[float]:
        return [self.value(k) for k in range(n)]


@dataclass(frozen=True, slots=True)
class Constant(Reference):
    """Hold a position."""

    position_mm: float
    sample_period_s: float = 0.1

    def __post_init__(self) -> None:
        _check("position_mm", self.position_mm)
        _check("sample_period_s", self.sample_period_s, positive=True)

    def value(self, k: int) -> float:
        return self.position_mm


@dataclass(frozen=True, slots=True)
class Step(Reference):
    """initial_mm before t = at_s, final_mm from then on."""

    initial_mm: float
    final_mm: float
    at_s: float = 0.0
    sample_period_s: float = 0.1

    def __post_init__(self) -> None:
        _check("initial_mm", self.initial_mm)
        _check("final_mm", self.final_mm)
        _check("at_s", self.at_s)
        _check("sample_period_s", self.sample_period_s, positive=True)

    def value(self, k: int) -> float:
        # Compare in samples (rounded) so that float time never moves a step by one sample.
        return self.final_mm if k >= round(self.at_s / self.sample_period_s) else self.initial_mm


@dataclass(frozen=True, slots=True)
class Square(Reference):
    """A square wave between offset_mm and offset_mm + amplitude_mm (the paper's test signal).

    With start_high the first half-period is at the high level (a step up at t = 0).
    """

    amplitude_mm: float
    period_s: float
    offset_mm: float = 0.0
    start_high: bool = True
    sample_period_s: float = 0.1

    def __post_init__(self) -> None:
        _check("amplitude_mm", self.amplitude_mm)
        _check("period_s", self.period_s, positive=True)
        _check("offset_mm", self.offset_mm)
        _check("sample_period_s", self.sample_period_s, positive=True)
        half = self.period_s / (2.0 * self.sample_period_s)
        if abs(half - round(half)) > 1e-9 or round(half) < 1:
            raise ControlConfigError(
                "period_s",
                self.period_s,
                f"half a period must be a whole number (>= 1) of samples of "
                f"{self.sample_period_s} s",
            )

    @property
    def half_period_samples(self) -> int:
        return round(self.period_s / (2.0 * self.sample_period_s))

    def value(self, k: int) -> float:
        high = (k // self.half_period_samples) % 2 == 0
        if not self.start_high:
            high = not high
        return self.offset_mm + (self.amplitude_mm if high else 0.0)


@dataclass(frozen=True, slots=True)
class Trapezoid(Reference):
    """Ramp up by amplitude_mm in ramp_s, hold hold_s, ramp back down in ramp_s, hold hold_s,
    from offset_mm (the first ramp starts at t = 0). Ramps and holds are whole samples."""

    amplitude_mm: float
    ramp_s: float
    hold_s: float
    offset_mm: float = 0.0
    sample_period_s: float = 0.1

    def __post_init__(self) -> None:
        _check("amplitude_mm", self.amplitude_mm)
        _check("ramp_s", self.ramp_s, positive=True)
        _check("hold_s", self.hold_s, positive=True)
        _check("offset_mm", self.offset_mm)
        _check("sample_period_s", self.sample_period_s, positive=True)
        for name in ("ramp_s", "hold_s"):
            n = getattr(self, name) / self.sample_period_s
            if abs(n - round(n)) > 1e-9:
                raise ControlConfigError(
                    name,
                    getattr(self, name),
                    f"must be a whole number of samples of {self.sample_period_s} s",
                )

    def value(self, k: int) -> float:
        n_ramp = round(self.ramp_s / self.sample_period_s)
        n_hold = round(self.hold_s / self.sample_period_s)
        i = k % (2 * (n_ramp + n_hold))
        if i < n_ramp:
            frac = i / n_ramp
        elif i < n_ramp + n_hold:
            frac = 1.0
        elif i < 2 * n_ramp + n_hold:
            frac = 1.0 - (i - n_ramp - n_hold) / n_ramp
        else:
            frac = 0.0
        return self.offset_mm + self.amplitude_mm * frac


@dataclass(frozen=True, slots=True)
class Sine(Reference):
    """offset_mm + amplitude_mm·sin(2π t/period_s + phase_rad)."""

    amplitude_mm: float
    period_s: float
    offset_mm: float = 0.0
    phase_rad: float = 0.0
    sample_period_s: float = 0.1

    def __post_init__(self) -> None:
        _check("amplitude_mm", self.amplitude_mm)
        _check("period_s", self.period_s, positive=True)
        _check("offset_mm", self.offset_mm)
        _check("phase_rad", self.phase_rad)
        _check("sample_period_s", self.sample_period_s, positive=True)

    def value(self, k: int) -> float:
        t = k * self.sample_period_s
        return self.offset_mm + self.amplitude_mm * math.sin(
            2.0 * math.pi * t / self.period_s + self.phase_rad
        )


@dataclass(frozen=True, slots=True)
class Ramp(Reference):
    """start_mm + rate_mm_s·t, held at end_mm once reached (if given)."""

    start_mm: float
    rate_mm_s: float
    end_mm: float | None = None
    sample_period_s: float = 0.1

    def __post_init__(self) -> None:
        _check("start_mm", self.start_mm)
        _check("rate_mm_s", self.rate_mm_s)
        _check("sample_period_s", self.sample_period_s, positive=True)
        if self.end_mm is not None:
            _check("end_mm", self.end_mm)
            if (self.end_mm - self.start_mm) * self.rate_mm_s < 0.0:
                raise ControlConfigError(
                    "end_mm", self.end_mm, "lies behind the start in the ramp's direction"
                )

    def value(self, k: int) -> float:
        r = self.start_mm + self.rate_mm_s * k * self.sample_period_s
        if self.end_mm is not None and (r - self.end_mm) * self.rate_mm_s > 0.0:
            return self.end_mm
        return r


@dataclass(frozen=True, slots=True)
class FromSamples(Reference):
    """A recorded or planned trajectory, one value per sample; the last value is held after."""

    values_mm: tuple[float, ...]
    sample_period_s: float = 0.1

    def __init__(self, values_mm: Sequence[float], sample_period_s: float = 0.1) -> None:
        values = tuple(float(v) for v in values_mm)
        if not values:
            raise ControlConfigError("values_mm", values_mm, "needs at least one sample")
        for i, v in enumerate(values):
            if not math.isfinite(v):
                raise ControlConfigError(f"values_mm[{i}]", v, "must be finite")
        _check("sample_period_s", sample_period_s, positive=True)
        object.__setattr__(self, "values_mm", values)
        object.__setattr__(self, "sample_period_s", sample_period_s)

    def value(self, k: int) -> float:
        values = self.values_mm
        return values[k] if k < len(values) else values[-1]
