"""What the identification experiments talk to: a sampled actuator, transport-independent.

An `IdentTarget` is sampled once per period: `sample()` returns the measurement latched at the
start of the period (after the previous period's command was applied), `command(w_volts)` sets
the valve for the period that sample started. So y(k+1) is the response to w(k), the delay
d = 1 of the paper's model, whatever is behind the target.

`PlantTarget` runs a sim_target plant in-process (fast tests, `hydrod identify --in-process`)
with the board's measurement chain: encoder quantisation, DAC rounding, and ADC scaling (plus,
optionally, the transducers' noise and offset) from a Calibration. `BoardTarget`
(hydrod.identify.board_target) drives a real or virtual board through the daemon's driver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from firmware_protocol.scaling import Calibration
from sim_target.plants.base import Plant


class TargetError(RuntimeError):
    """The target cannot deliver a sample or take a command (the message says why)."""


@dataclass(frozen=True, slots=True)
class Measurement:
    """One sample in engineering units (after the calibration), at target time `t_s`."""

    t_s: float
    y_mm: float
    p_a_bar: float
    p_b_bar: float
    limit_retracted: bool = False
    limit_extended: bool = False


@runtime_checkable
class IdentTarget(Protocol):
    """A sampled valve-cylinder system: one `sample()` then one `command()` per period."""

    @property
    def period_s(self) -> float: ...

    @property
    def mm_per_count(self) -> float: ...

    def sample(self) -> Measurement: ...

    def command(self, w_volts: float) -> None: ...

    def close(self) -> None:
        """Valve null (and disarm, for a board); safe to call more than once."""
        ...


@dataclass(frozen=True, slots=True)
class TransducerNoise:
    """Gaussian noise (standard deviation) and a fixed offset per pressure channel, in bar."""

    noise_a_bar: float = 0.0
    noise_b_bar: float = 0.0
    offset_a_bar: float = 0.0
    offset_b_bar: float = 0.0
    seed: int = 0


class PlantTarget:
    """A sim_target plant behind the board's measurement chain, in-process and deterministic.

    The command is rounded to DAC counts and clamped to the DAC range, as the board's DAC
    would; positions are quantised to encoder counts and pressures to ADC counts (with
    saturation), so the experiments see what they would see over the wire.
    """

    def __init__(
        self,
        plant: Plant[Any],
        calibration: Calibration,
        period_s: float,
        y0_mm: float,
        noise: TransducerNoise | None = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s={period_s!r}: must be a positive number of seconds")
        self._plant = plant
        self._cal = calibration
        self._period_s = period_s
        self._state = plant.initial_state(y0_mm)
        self._noise = noise or TransducerNoise()
        self._rng = np.random.default_rng(self._noise.seed)
        self._k = 0
        self._w_volts = 0.0
        self._pending = False  # a sample was taken and its period's command not yet applied

    @property
    def plant(self) -> Plant[Any]:
        return self._plant

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def mm_per_count(self) -> float:
        return self._cal.encoder_mm_per_count

    def sample(self) -> Measurement:
        if self._pending:
            # No command for the last period: the board holds its DAC (the watchdog would
            # null it later); the plant advances with the held value.
            self._advance()
        out = self._plant.outputs(self._state)
        cal = self._cal
        n = self._noise
        p_a = out.p_a_bar + n.offset_a_bar
        p_b = out.p_b_bar + n.offset_b_bar
        if n.noise_a_bar > 0:
            p_a += float(self._rng.normal(0.0, n.noise_a_bar))
        if n.noise_b_bar > 0:
            p_b += float(self._rng.normal(0.0, n.noise_b_bar))
        self._pending = True
        return Measurement(
            t_s=self._k * self._period_s,
            y_mm=cal.counts_to_mm(cal.mm_to_counts(out.y_mm)),
            p_a_bar=cal.adc_to_bar(cal.bar_to_adc(p_a)),
            p_b_bar=cal.adc_to_bar(cal.bar_to_adc(p_b)),
            limit_retracted=out.limit_retracted,
            limit_extended=out.limit_extended,
        )

    def command(self, w_volts: float) -> None:
        if not math.isfinite(w_volts):
            raise TargetError(f"valve command {w_volts!r} V is not finite")
        cal = self._cal
        limit = cal.dac_full_scale_volts
        clamped = min(max(w_volts, -limit), limit)
        self._w_volts = cal.dac_to_volts(cal.volts_to_dac(clamped))
        if self._pending:
            self._advance()

    def _advance(self) -> None:
        self._state = self._plant.step(self._state, self._w_volts, self._period_s)
        self._k += 1
        self._pending = False

    def close(self) -> None:
        self._w_volts = 0.0
