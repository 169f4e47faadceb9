"""`table1`: the paper's own discrete plant (Lee & Park, Table 1) with valve-referred friction.

This is the model of docs/mrac-derivation.md §9, the setting in which the paper's
Fig. 10 is reproduced. Everything is in valve-voltage units: the friction constants are the
valve voltages needed to overcome the friction forces.

Linear block (d = 1), with D(k) = y(k) - y(k-1):

    D(k+1) = a D(k) + b0 m(k) + b1 m(k-1),   y(k+1) = y(k) + D(k+1),   a = -a2 (a1 + a2 = 1)

Friction in front of it, turning the valve command w (|w| <= w_max) into the linear-block input m:

* static regime (|D(k)| <= v_static * T): the asymmetric dead zone of the paper's eq. 3,
  m = w - f_s+ (w >= f_s+), 0 (-f_s- < w < f_s+), w + f_s- (w <= -f_s-). Inside the band the mass
  is held: D(k+1) = 0 and m(k) = 0.
* moving: Coulomb friction opposes the motion, m = w - f_c+ (D > 0) or m = w + f_c- (D < 0). If
  the Coulomb term would reverse the motion while w is inside the static band, the mass sticks:
  D(k+1) = 0 and m(k) = 0 (friction cannot push a mass backwards).

End stops: y is clamped to [0, stroke]; hitting a stop zeroes the motion (an inelastic stop), and
driving into a stop shows as the full supply pressure across the piston.

Port pressures are not part of the paper's model; they are synthesised so that they are
consistent with the motion (documented in `Table1Params`): the load force is
F = M·acc + B·v + F_friction, with B = M/τ the viscous coefficient implied by τ = -T/ln a, and
F_friction = friction_force_n_per_volt · (friction in volts) — while stuck, the holding friction
equals the (band-limited) drive w. The load pressure p_L = F/A_piston is split symmetrically
around half the supply pressure: p_A = (p_s + p_L)/2, p_B = (p_s - p_L)/2, each clipped to
[0, p_s]. So the pressures rise and fall with the drive and the acceleration, as a
transducer would show, without pretending to be a flow model (that is the `hydraulic` plant).

The model is discrete: `step(state, w, dt_s)` needs `dt_s` to be a whole multiple of T and
advances that many samples with w held (a ZOH). Measurement quantisation is the board's job:
`outputs` gives the true position.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple

from hydrod.control.params import TABLE1_COEFFICIENTS as TABLE1_COEFFICIENTS  # defined once
from sim_target.plants.base import Plant, PlantOutputs, register_plant


class Table1ConfigError(ValueError):
    """A table1 plant configuration is invalid; the message names the key, value and reason."""


@dataclass(frozen=True, slots=True)
class Table1Params:
    """Coefficients and friction of the table1 plant (units in the names; friction in volts)."""

    mass_kg: float
    a1: float
    a2: float
    b0: float  # mm per V (per sample)
    b1: float  # mm per V (per sample)
    sample_period_s: float = 0.1
    f_s_pos_volts: float = 1.0  # static (break-away) friction when starting to extend
    f_s_neg_volts: float = 0.6  # ... when starting to retract
    f_c_pos_volts: float = 0.5  # Coulomb friction while extending
    f_c_neg_volts: float = 0.3  # ... while retracting
    v_static_mm_s: float = 0.1  # |velocity| at or below which the static regime applies
    w_max_volts: float = 10.0  # the valve amplifier's input range
    stroke_mm: float = 200.0
    limit_band_mm: float = 1.0  # end-limit switches trip this close to a stop
    # Pressure synthesis only (the motion does not depend on these):
    supply_pressure_bar: float = 70.0
    piston_area_mm2: float = 1256.6  # 40 mm bore
    friction_force_n_per_volt: float = 100.0  # 1 V of valve-referred friction = 100 N

    @classmethod
    def preset(cls, mass: str) -> Table1Params:
        """Table 1's coefficients for `mass` ("15kg" | "1.5kg"), the derivation's friction."""
        try:
            mass_kg, a1, a2, b0, b1 = TABLE1_COEFFICIENTS[mass]
        except KeyError:
            raise Table1ConfigError(
                f"mass={mass!r}: unknown preset; known: {', '.join(sorted(TABLE1_COEFFICIENTS))}"
            ) from None
        return cls(mass_kg=mass_kg, a1=a1, a2=a2, b0=b0, b1=b1)

    def __post_init__(self) -> None:
        def bad(name: str, reason: str) -> Table1ConfigError:
            return Table1ConfigError(f"{name}={getattr(self, name)!r}: {reason}")

        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise bad(f.name, "must be a number")
            if not math.isfinite(value):
                raise bad(f.name, "must be finite")
        if abs(self.a1 + self.a2 - 1.0) > 1e-6:
            raise Table1ConfigError(
                f"a1={self.a1!r}, a2={self.a2!r}: a1 + a2 must be 1 (the plant is an integrator "
                f"in series with a first-order lag), got {self.a1 + self.a2!r}"
            )
        if not 0.0 < -self.a2 < 1.0:
            raise bad("a2", "-a2 is the lag pole e^(-T/tau) and must lie in (0, 1)")
        if self.b0 <= 0.0:
            raise bad("b0", "must be > 0 (positive valve voltage extends the cylinder)")
        if abs(self.b1) >= self.b0:
            raise bad("b1", f"|b1| must be < b0={self.b0!r} (minimum phase, zero inside |z|=1)")
        positive = (
            "mass_kg",
            "sample_period_s",
            "w_max_volts",
            "stroke_mm",
            "supply_pressure_bar",
            "piston_area_mm2",
            "friction_force_n_per_volt",
        )
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise bad(name, "must be > 0")
        nonneg = (
            "f_s_pos_volts",
            "f_s_neg_volts",
            "f_c_pos_volts",
            "f_c_neg_volts",
            "v_static_mm_s",
            "limit_band_mm",
        )
        for name in nonneg:
            if getattr(self, name) < 0.0:
                raise bad(name, "must be >= 0")

    @property
    def tau_s(self) -> float:
        """The lag time constant implied by the pole a = -a2: tau = -T / ln a."""
        return -self.sample_period_s / math.log(-self.a2)


class Table1State(NamedTuple):
    """The state after sample k: y(k), D(k) = y(k) - y(k-1), m(k-1), and the synthesised p_L."""

    y_mm: float
    d_mm: float  # displacement over the last sample
    m_prev_volts: float  # linear-block input of the last sample
    p_load_bar: float  # synthesised load pressure p_A - p_B


@register_plant
class Table1Plant(Plant[Table1State]):
    """The paper's Table 1 discrete plant with static (dead zone) and Coulomb friction."""

    name = "table1"

    __slots__ = (
        "_a",
        "_b0",
        "_b1",
        "_dstatic",
        "_fcn",
        "_fcp",
        "_force_to_bar",
        "_fsn",
        "_fsp",
        "_m_over_t2",
        "_params",
        "_stroke",
        "_t",
        "_visc",
        "_wmax",
    )

    def __init__(self, params: Table1Params) -> None:
        self._params = params
        p = params
        # Hot-path constants as plain floats: step() must stay under ~10 µs per sample.
        self._a = -p.a2
        self._b0 = p.b0
        self._b1 = p.b1
        self._fsp = p.f_s_pos_volts
        self._fsn = p.f_s_neg_volts
        self._fcp = p.f_c_pos_volts
        self._fcn = p.f_c_neg_volts
        self._wmax = p.w_max_volts
        self._dstatic = p.v_static_mm_s * p.sample_period_s
        self._stroke = p.stroke_mm
        self._t = p.sample_period_s
        mass = p.mass_kg
        # Load force in N from: acceleration (mm per sample^2 -> m/s^2), velocity (mm per
        # sample -> m/s, viscous B = M/tau) and friction volts.
        self._m_over_t2 = mass * 1e-3 / (p.sample_period_s**2)
        self._visc = (mass / p.tau_s) * 1e-3 / p.sample_period_s
        self._force_to_bar = 10.0 / p.piston_area_mm2  # N/mm^2 = 10 bar

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Table1Plant:
        """Build from a mapping: {"mass": "15kg" | "1.5kg", <any Table1Params field>: value}.

        Unknown keys and invalid values raise Table1ConfigError naming the key.
        """
        if not isinstance(config, Mapping):
            raise Table1ConfigError(f"table1 config must be a mapping, got {type(config).__name__}")
        cfg = dict(config)
        mass = cfg.pop("mass", "15kg")
        if not isinstance(mass, str):
            raise Table1ConfigError(f"mass={mass!r}: must be a preset name such as '15kg'")
        base = Table1Params.preset(mass)
        known = {f.name for f in fields(Table1Params)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise Table1ConfigError(
                f"unknown table1 config key(s) {', '.join(map(repr, unknown))}; known: "
                f"'mass', {', '.join(sorted(known))}"
            )
        for key, value in cfg.items():
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise Table1ConfigError(f"{key}={value!r}: must be a number")
        return cls(replace(base, **{k: float(v) for k, v in cfg.items()}))

    @property
    def params(self) -> Table1Params:
        return self._params

    @property
    def stroke_mm(self) -> float:
        return self._stroke

    def initial_state(self, y0_mm: float) -> Table1State:
        if not 0.0 <= y0_mm <= self._stroke:
            raise ValueError(f"y0_mm={y0_mm!r}: must lie within the stroke [0, {self._stroke}]")
        return Table1State(float(y0_mm), 0.0, 0.0, 0.0)

    def step(self, state: Table1State, w_volts: float, dt_s: float) -> Table1State:
        n = round(dt_s / self._t)
        if n < 1 or abs(n * self._t - dt_s) > 1e-9 * max(1.0, abs(dt_s)):
            raise ValueError(
                f"dt_s={dt_s!r}: the table1 plant is discrete and can only advance by a whole "
                f"multiple (>= 1) of its sample period T={self._t} s"
            )
        w = w_volts
        if w != w:  # NaN: a board would never output it; refuse rather than poison the state
            raise ValueError(f"w_volts={w_volts!r}: must be a finite voltage")
        wmax = self._wmax
        if w > wmax:
            w = wmax
        elif w < -wmax:
            w = -wmax
        y, d, m_prev, p_load = state
        a = self._a
        b0 = self._b0
        b1 = self._b1
        fsp = self._fsp
        fsn = self._fsn
        in_band = -fsn < w < fsp
        for _ in range(n):
            if -self._dstatic <= d <= self._dstatic:
                if in_band:  # held by static friction, which balances the drive
                    d_next = 0.0
                    m = 0.0
                    f_fric = w
                else:
                    m = w - fsp if w >= fsp else w + fsn
                    d_next = a * d + b0 * m + b1 * m_prev
                    f_fric = w - m
            else:
                m = w - self._fcp if d > 0.0 else w + self._fcn
                d_next = a * d + b0 * m + b1 * m_prev
                if in_band and (d_next < 0.0) != (d < 0.0) and d_next != 0.0:
                    d_next = 0.0  # Coulomb friction would reverse the motion: it sticks
                    m = 0.0
                    f_fric = w
                else:
                    f_fric = w - m
            y_next = y + d_next
            force_n = (
                self._m_over_t2 * (d_next - d)
                + self._visc * d_next
                + self._params.friction_force_n_per_volt * f_fric
            )
            p_load = force_n * self._force_to_bar
            if y_next <= 0.0:
                y_next = 0.0
                d_next = 0.0
                if m < 0.0:  # driven into the stop: the stop takes the full supply pressure
                    p_load = -self._params.supply_pressure_bar
            elif y_next >= self._stroke:
                y_next = self._stroke
                d_next = 0.0
                if m > 0.0:
                    p_load = self._params.supply_pressure_bar
            y = y_next
            d = d_next
            m_prev = m
        return Table1State(y, d, m_prev, p_load)

    def outputs(self, state: Table1State) -> PlantOutputs:
        ps = self._params.supply_pressure_bar
        p_a = min(max(0.5 * (ps + state.p_load_bar), 0.0), ps)
        p_b = min(max(0.5 * (ps - state.p_load_bar), 0.0), ps)
        band = self._params.limit_band_mm
        return PlantOutputs(
            y_mm=state.y_mm,
            v_mm_s=state.d_mm / self._t,
            p_a_bar=p_a,
            p_b_bar=p_b,
            limit_retracted=state.y_mm <= band,
            limit_extended=state.y_mm >= self._stroke - band,
        )
