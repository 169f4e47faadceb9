"""Closed-loop experiments on a simulated plant, and the figures of merit of the paper's Fig. 10.

Pure and deterministic: the plant is any object with `initial_state / step / outputs` (the
sim_target plant interface, duck-typed so the control core does not depend on sim_target), the
encoder is modelled as q·round(y/q), and optional measurement noise comes from a seeded RNG.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from hydrod.control.base import Controller
from hydrod.control.reference import Reference


class _Outputs(Protocol):
    @property
    def y_mm(self) -> float: ...


class SimPlant(Protocol):
    def initial_state(self, y0_mm: float) -> Any: ...
    def step(self, state: Any, w_volts: float, dt_s: float) -> Any: ...
    def outputs(self, state: Any) -> _Outputs: ...


@dataclass(frozen=True, slots=True)
class Trace:
    """One closed-loop run, sample by sample (index k, t = k·T)."""

    sample_period_s: float
    r_mm: tuple[float, ...]
    y_meas_mm: tuple[float, ...]  # what the controller saw (quantised, noisy)
    y_true_mm: tuple[float, ...]
    w_volts: tuple[float, ...]
    telemetry_fields: tuple[str, ...]
    telemetry: tuple[tuple[float, ...], ...]

    def column(self, name: str) -> list[float]:
        try:
            i = self.telemetry_fields.index(name)
        except ValueError:
            raise KeyError(f"no telemetry field {name!r}; have {self.telemetry_fields}") from None
        return [row[i] for row in self.telemetry]

    @property
    def e_mm(self) -> list[float]:
        """x(k) - y_meas(k), the tracking error the controller is judged by."""
        return self.column("e_mm")


def quantise(y_mm: float, quantum_mm: float) -> float:
    return quantum_mm * round(y_mm / quantum_mm)


def simulate(
    plant: SimPlant,
    controller: Controller,
    reference: Reference,
    n_samples: int,
    y0_mm: float,
    *,
    quantum_mm: float = 0.001,
    noise_mm: float = 0.0,
    seed: int = 0,
) -> Trace:
    """Run `n_samples` samples: measure, control, hold w over one sample period (ZOH)."""
    if n_samples < 1:
        raise ValueError(f"n_samples={n_samples}: must be >= 1")
    if quantum_mm <= 0.0:
        raise ValueError(f"quantum_mm={quantum_mm}: must be > 0")
    T = reference.sample_period_s
    rng = random.Random(seed)
    state = plant.initial_state(y0_mm)
    controller.reset(quantise(y0_mm, quantum_mm))
    rs: list[float] = []
    ym: list[float] = []
    yt: list[float] = []
    ws: list[float] = []
    tel: list[tuple[float, ...]] = []
    for k in range(n_samples):
        y = plant.outputs(state).y_mm
        y_meas = y + rng.gauss(0.0, noise_mm) if noise_mm > 0.0 else y
        y_meas = quantise(y_meas, quantum_mm)
        r = reference.value(k)
        w = controller.step(r, y_meas)
        tel.append(tuple(controller.telemetry_values().values()))
        rs.append(r)
        ym.append(y_meas)
        yt.append(y)
        ws.append(w)
        state = plant.step(state, w, T)
    return Trace(
        T, tuple(rs), tuple(ym), tuple(yt), tuple(ws), controller.telemetry_fields, tuple(tel)
    )


def rms(values: Sequence[float]) -> float:
    if not values:
        return math.nan
    return math.sqrt(math.fsum(v * v for v in values) / len(values))


def square_wave_metrics(
    trace: Trace, half_period_samples: int, motion_window_s: float = 3.0
) -> dict[str, float]:
    """Fig. 10 figures of merit for a square-wave run (error e = x - y_meas, in mm).

    rms_mm, rms_second_half_mm (t >= duration/2), max_abs_mm, steady_state_mm (mean |e| at the
    last sample of each half-period), rms_motion_mm (the first `motion_window_s` after each
    reference step, the step sample included), rms_rest_mm (all other samples).
    """
    e = trace.e_mm
    n = len(e)
    motion_n = round(motion_window_s / trace.sample_period_s)
    in_motion = [(k % half_period_samples) < motion_n for k in range(n)]
    ends = [e[k] for k in range(half_period_samples - 1, n, half_period_samples)]
    return {
        "rms_mm": rms(e),
        "rms_second_half_mm": rms(e[n // 2 :]),
        "max_abs_mm": max(abs(v) for v in e),
        "steady_state_mm": math.fsum(abs(v) for v in ends) / len(ends) if ends else math.nan,
        "rms_motion_mm": rms([v for v, m in zip(e, in_motion, strict=True) if m]),
        "rms_rest_mm": rms([v for v, m in zip(e, in_motion, strict=True) if not m]),
    }


def parameter_drift(
    trace: Trace, n_params: int, window_s: float = 20.0, floor: float = 0.1
) -> float:
    """max_i |θ̂_i(end) - θ̂_i(end - window)| / max(|θ̂_i(end)|, floor).

    Relative change over the last `window_s`; `floor` (in the parameter's units, V for the
    friction terms) keeps near-zero entries such as β̂·f̂ from inflating the figure.
    """
    n = len(trace.telemetry)
    back = min(n - 1, round(window_s / trace.sample_period_s))
    worst = 0.0
    for i in range(n_params):
        col = trace.column(f"theta_{i}")
        change = abs(col[-1] - col[-1 - back]) / max(abs(col[-1]), floor)
        worst = max(worst, change)
    return worst
