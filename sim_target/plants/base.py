"""The plant interface: pure functions of (state, input) -> state, no clock, no I/O.

The virtual board owns the clock and calls `step` with the valve voltage held constant over
`dt_s` (the DAC is a zero-order hold). Positions are absolute cylinder positions: 0 mm is fully
retracted, `stroke_mm` fully extended.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

S = TypeVar("S")


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """What the board's transducers see (before quantisation, noise and offset; a plant may add
    its own encoder jitter, as `hydraulic`'s position_noise_mm does)."""

    y_mm: float  # rod position, 0 = fully retracted
    v_mm_s: float  # rod velocity, positive = extending
    p_a_bar: float  # cap-side (A) chamber pressure, gauge
    p_b_bar: float  # rod-side (B) chamber pressure, gauge
    limit_retracted: bool  # end-limit switch at y <= limit band
    limit_extended: bool  # end-limit switch at y >= stroke - limit band


class Plant(ABC, Generic[S]):
    """A hydraulic plant behind the board. Implementations are immutable after construction."""

    #: the registry name used in configs (`plant: table1`)
    name: ClassVar[str]

    @abstractmethod
    def initial_state(self, y0_mm: float) -> S:
        """The state at rest at position `y0_mm` (pressures at their equilibrium)."""

    @abstractmethod
    def step(self, state: S, w_volts: float, dt_s: float) -> S:
        """Advance by `dt_s` with the valve input voltage `w_volts` held constant."""

    @abstractmethod
    def outputs(self, state: S) -> PlantOutputs:
        """The physical quantities the board's sensors measure in `state`."""

    @property
    @abstractmethod
    def stroke_mm(self) -> float:
        """Usable stroke (end stop to end stop)."""


_REGISTRY: dict[str, type[Plant[Any]]] = {}


def register_plant(cls: type[Plant[Any]]) -> type[Plant[Any]]:
    """Class decorator: make a plant available by its `name` in configs."""
    if cls.name in _REGISTRY:
        raise ValueError(f"plant name {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls
    return cls


def plant_names() -> list[str]:
    return sorted(_REGISTRY)


def plant_class(name: str) -> type[Plant[Any]]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown plant {name!r}; known plants: {', '.join(plant_names())}"
        ) from None
