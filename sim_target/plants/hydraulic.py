"""`hydraulic`: a nonlinear continuous-time valve-cylinder-mass model (PLANTS.md documents it).

Proportional 4/3 valve with second-order spool and overlap (dead band), turbulent orifice flow on
each metering edge, single-rod cylinder with compressible chambers and end stops, a mass load and
Stribeck friction with true stick-slip. Integrated with a fixed substep (≤ `integration_step_s`)
inside every `step` by the numba kernel in `hydraulic_kernel.py`.

`python -m sim_target.plants.linearise` prints the derived quantities and the linearised model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np

from sim_target.plants import hydraulic_kernel as _k
from sim_target.plants.base import Plant, PlantOutputs, register_plant

_BAR_PA = 1.0e5
_L_MIN_M3_S = 1.0e-3 / 60.0

#: the two load masses of the paper's experiments
MASS_PRESETS_KG: dict[str, float] = {"15kg": 15.0, "1.5kg": 1.5}

# fields that may be zero (everything else must be > 0); bounds checked in __post_init__
_MAY_BE_ZERO = frozenset(
    {
        "tank_pressure_bar",
        "cavitation_floor_bar_abs",
        "piston_leakage_l_min_per_bar",
        "overlap_extend_frac",
        "overlap_retract_frac",
        "static_friction_extend_n",
        "static_friction_retract_n",
        "coulomb_friction_extend_n",
        "coulomb_friction_retract_n",
        "viscous_friction_extend_n_s_per_m",
        "viscous_friction_retract_n_s_per_m",
        "static_end_rise_frac",
        "stick_band_mm_s",
        "end_stop_restitution",
        "limit_switch_band_mm",
    }
)


@dataclass(frozen=True, slots=True)
class HydraulicParams:
    """Every parameter of the `hydraulic` plant; defaults: a small lab rig with the 15 kg load."""

    # load
    mass_kg: float = 15.0  # moving mass: load + piston + rod
    # cylinder
    bore_mm: float = 40.0
    rod_mm: float = 20.0
    stroke_mm: float = 200.0
    dead_volume_a_cm3: float = 25.0  # cap side at full retraction: port, hose, valve passage
    dead_volume_b_cm3: float = 25.0  # rod side at full extension
    bulk_modulus_bar: float = 10000.0  # effective, incl. hose compliance and some entrained air
    piston_leakage_l_min_per_bar: float = 0.0  # laminar leakage A <-> B across the piston seal
    # supply
    supply_pressure_bar: float = 80.0  # gauge
    tank_pressure_bar: float = 0.0  # gauge
    atmospheric_pressure_bar: float = 1.013  # absolute
    cavitation_floor_bar_abs: float = 0.02  # chambers never go below this absolute pressure
    # valve
    rated_flow_l_min: float = 10.0  # per metering edge at full opening and the rated drop
    rated_drop_per_edge_bar: float = 35.0  # i.e. 70 bar total drop across the valve
    discharge_coeff: float = 0.7  # Cd, only for the equivalent orifice area gradient
    oil_density_kg_m3: float = 870.0
    spool_travel_mm: float = 1.0  # full spool travel, only for the equivalent area gradient
    laminar_transition_bar: float = 0.2  # below this drop the orifice law turns laminar
    rated_input_volts: float = 10.0  # ±10 V = full spool travel
    spool_natural_freq_hz: float = 60.0
    spool_damping_ratio: float = 0.7
    overlap_extend_frac: float = 0.10  # spool overlap before P->A / B->T open (fraction of travel)
    overlap_retract_frac: float = 0.08  # before P->B / A->T open
    # friction (rod and piston seals)
    static_friction_extend_n: float = 150.0  # break-away force at mid-stroke, extending
    static_friction_retract_n: float = 110.0
    coulomb_friction_extend_n: float = 80.0
    coulomb_friction_retract_n: float = 60.0
    viscous_friction_extend_n_s_per_m: float = 800.0
    viscous_friction_retract_n_s_per_m: float = 600.0
    stribeck_velocity_mm_s: float = 8.0  # the paper: static friction dominates below ~8 mm/s
    stribeck_exponent: float = 2.0
    static_end_rise_frac: float = 1.0  # static friction at an end stop = (1 + this) x mid-stroke
    static_end_length_mm: float = 10.0  # decay length of that rise away from the ends
    stick_band_mm_s: float = 0.001  # Karnopp band: below it and under break-away force, it sticks
    # end stops and switches
    end_stop_restitution: float = 0.3  # rigid stops; rebound speed / impact speed, <= 1
    limit_switch_band_mm: float = 1.0
    # numerics
    integration_step_s: float = 1.0e-4  # upper bound; each step uses ceil(dt/h) equal substeps

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(
                    f"HydraulicParams.{f.name}: expected a number, got {value!r} "
                    f"({type(value).__name__})"
                )
            if not math.isfinite(value):
                raise ValueError(f"HydraulicParams.{f.name}: must be finite, got {value!r}")
            if f.name in _MAY_BE_ZERO:
                if value < 0.0:
                    raise ValueError(f"HydraulicParams.{f.name}: must be >= 0, got {value!r}")
            elif value <= 0.0:
                raise ValueError(f"HydraulicParams.{f.name}: must be > 0, got {value!r}")
        self._check(self.rod_mm < self.bore_mm, "rod_mm", self.rod_mm, "must be < bore_mm")
        self._check(
            self.tank_pressure_bar < self.supply_pressure_bar,
            "tank_pressure_bar",
            self.tank_pressure_bar,
            "must be < supply_pressure_bar",
        )
        self._check(
            self.end_stop_restitution <= 1.0,
            "end_stop_restitution",
            self.end_stop_restitution,
            "must be <= 1 (an impact cannot create energy)",
        )
        for name in ("overlap_extend_frac", "overlap_retract_frac"):
            value = getattr(self, name)
            self._check(value < 1.0, name, value, "must be < 1 (a fraction of spool travel)")
        self._check(
            self.cavitation_floor_bar_abs < self.atmospheric_pressure_bar,
            "cavitation_floor_bar_abs",
            self.cavitation_floor_bar_abs,
            "must be < atmospheric_pressure_bar",
        )
        for kind in ("extend", "retract"):
            fs = getattr(self, f"static_friction_{kind}_n")
            fc = getattr(self, f"coulomb_friction_{kind}_n")
            self._check(
                fc <= fs, f"coulomb_friction_{kind}_n", fc, f"must be <= static_friction_{kind}_n"
            )
        self._check(
            self.spool_damping_ratio < 10.0,
            "spool_damping_ratio",
            self.spool_damping_ratio,
            "must be < 10",
        )
        self._check(
            self.integration_step_s <= 2.0e-4,
            "integration_step_s",
            self.integration_step_s,
            "must be <= 2e-4 s (well below the hydraulic natural period)",
        )

    @staticmethod
    def _check(ok: bool, name: str, value: float, reason: str) -> None:
        if not ok:
            raise ValueError(f"HydraulicParams.{name}: {reason}, got {value!r}")

    @classmethod
    def preset(cls, mass: str) -> HydraulicParams:
        """The default rig with one of the paper's loads: "15kg" or "1.5kg"."""
        try:
            return cls(mass_kg=MASS_PRESETS_KG[mass])
        except KeyError:
            raise ValueError(
                f"HydraulicParams.preset: unknown mass preset {mass!r}; "
                f"known: {', '.join(sorted(MASS_PRESETS_KG))}"
            ) from None

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> HydraulicParams:
        """Build from a config mapping: optional "mass" preset name, plus field overrides.

        `mass` and `mass_kg` are mutually exclusive. Unknown keys and bad values raise
        ValueError / TypeError naming the key.
        """
        if not isinstance(mapping, Mapping):
            raise TypeError(f"hydraulic plant config: expected a mapping, got {mapping!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in mapping if k != "mass" and k not in known)
        if unknown:
            raise ValueError(
                f"hydraulic plant config: unknown key(s) {', '.join(map(repr, unknown))}; "
                f"known keys: mass, {', '.join(sorted(known))}"
            )
        overrides = {str(k): v for k, v in mapping.items() if k != "mass"}
        base = cls()
        if "mass" in mapping:
            if "mass_kg" in mapping:
                raise ValueError(
                    "hydraulic plant config: give either 'mass' or 'mass_kg', not both"
                )
            mass = mapping["mass"]
            if not isinstance(mass, str):
                raise TypeError(
                    f"hydraulic plant config: 'mass' must be a preset name "
                    f"({', '.join(sorted(MASS_PRESETS_KG))}), got {mass!r}"
                )
            base = cls.preset(mass)
        for key, value in overrides.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(f"hydraulic plant config: {key!r} must be a number, got {value!r}")
        return replace(base, **{k: float(v) for k, v in overrides.items()})

    # ---- derived SI quantities -------------------------------------------------------------

    @property
    def area_a_m2(self) -> float:
        return math.pi / 4.0 * (self.bore_mm * 1e-3) ** 2

    @property
    def area_b_m2(self) -> float:
        return math.pi / 4.0 * ((self.bore_mm * 1e-3) ** 2 - (self.rod_mm * 1e-3) ** 2)

    @property
    def flow_coeff_m3_s_per_sqrt_pa(self) -> float:
        """k_v = Cd·w·x_max·sqrt(2/ρ): full-opening flow per sqrt(pressure drop)."""
        return (
            self.rated_flow_l_min * _L_MIN_M3_S / math.sqrt(self.rated_drop_per_edge_bar * _BAR_PA)
        )

    @property
    def area_gradient_m(self) -> float:
        """The orifice area gradient w that gives the rated flow with Cd, ρ and spool travel."""
        return self.flow_coeff_m3_s_per_sqrt_pa / (
            self.discharge_coeff
            * self.spool_travel_mm
            * 1e-3
            * math.sqrt(2.0 / self.oil_density_kg_m3)
        )

    def static_friction_n(self, x_mm: float, extending: bool) -> float:
        """Break-away force at position `x_mm`, rising towards both end stops (paper Fig. 8a)."""
        xc = min(max(x_mm, 0.0), self.stroke_mm)
        base = self.static_friction_extend_n if extending else self.static_friction_retract_n
        rise = math.exp(-xc / self.static_end_length_mm) + math.exp(
            -(self.stroke_mm - xc) / self.static_end_length_mm
        )
        return base * (1.0 + self.static_end_rise_frac * rise)

    def rest_pressures_pa(self) -> tuple[float, float]:
        """Gauge (p_A, p_B) at rest: zero net force, the pressures of unloaded steady extension.

        With α = A_B/A_A, force balance p_A·A_A = p_B·A_B and equal orifice coefficients
        on P->A and B->T give (p_s − p_A)·α² = p_B − p_t, independent of the opening: so
        p_B = (α²·p_s + p_t)/(1 + α³), p_A = α·p_B. The valve closes on these pressures.

        With piston leakage (> 0) trapped pressures equalise through the seal, so the only
        rest state is p_A = p_B with zero force: both at 0 bar gauge.
        """
        if self.piston_leakage_l_min_per_bar > 0.0:
            return 0.0, 0.0
        alpha = self.area_b_m2 / self.area_a_m2
        ps = self.supply_pressure_bar * _BAR_PA
        pt = self.tank_pressure_bar * _BAR_PA
        pb = (alpha**2 * ps + pt) / (1.0 + alpha**3)
        return alpha * pb, pb

    def kernel_vector(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        """The flat SI parameter vector of hydraulic_kernel."""
        p = np.zeros(_k.N_PARAM)
        p[_k.P_MASS] = self.mass_kg
        p[_k.P_AREA_A] = self.area_a_m2
        p[_k.P_AREA_B] = self.area_b_m2
        p[_k.P_STROKE] = self.stroke_mm * 1e-3
        p[_k.P_V0_A] = self.dead_volume_a_cm3 * 1e-6
        p[_k.P_V0_B] = self.dead_volume_b_cm3 * 1e-6
        p[_k.P_BETA] = self.bulk_modulus_bar * _BAR_PA
        p[_k.P_PS] = self.supply_pressure_bar * _BAR_PA
        p[_k.P_PT] = self.tank_pressure_bar * _BAR_PA
        p[_k.P_PFLOOR] = (self.cavitation_floor_bar_abs - self.atmospheric_pressure_bar) * _BAR_PA
        p[_k.P_KV] = self.flow_coeff_m3_s_per_sqrt_pa
        p[_k.P_PTR2] = (self.laminar_transition_bar * _BAR_PA) ** 2
        p[_k.P_W_RATED] = self.rated_input_volts
        p[_k.P_SPOOL_W] = 2.0 * math.pi * self.spool_natural_freq_hz
        p[_k.P_SPOOL_Z] = self.spool_damping_ratio
        p[_k.P_OVL_POS] = self.overlap_extend_frac
        p[_k.P_OVL_NEG] = self.overlap_retract_frac
        p[_k.P_LEAK] = self.piston_leakage_l_min_per_bar * _L_MIN_M3_S / _BAR_PA
        p[_k.P_FS_POS] = self.static_friction_extend_n
        p[_k.P_FS_NEG] = self.static_friction_retract_n
        p[_k.P_FC_POS] = self.coulomb_friction_extend_n
        p[_k.P_FC_NEG] = self.coulomb_friction_retract_n
        p[_k.P_B_POS] = self.viscous_friction_extend_n_s_per_m
        p[_k.P_B_NEG] = self.viscous_friction_retract_n_s_per_m
        p[_k.P_V_STRIBECK] = self.stribeck_velocity_mm_s * 1e-3
        p[_k.P_STRIBECK_EXP] = self.stribeck_exponent
        p[_k.P_END_RISE] = self.static_end_rise_frac
        p[_k.P_END_LEN] = self.static_end_length_mm * 1e-3
        p[_k.P_STICK_BAND] = self.stick_band_mm_s * 1e-3
        p[_k.P_STOP_E] = self.end_stop_restitution
        p.setflags(write=False)
        return p


@dataclass(frozen=True, slots=True)
class HydraulicState:
    """The plant state, SI units; pressures are gauge."""

    x_m: float  # rod position, 0 = fully retracted
    v_m_s: float  # rod velocity, + = extending; exactly 0.0 while stuck
    p_a_pa: float  # cap-side chamber pressure, gauge
    p_b_pa: float  # rod-side chamber pressure, gauge
    spool_frac: float  # spool position, ±1 = full travel
    spool_rate_per_s: float

    def as_array(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        return np.array(
            [
                self.x_m,
                self.v_m_s,
                self.p_a_pa,
                self.p_b_pa,
                self.spool_frac,
                self.spool_rate_per_s,
            ],
            dtype=np.float64,
        )

    @classmethod
    def from_array(cls, a: np.ndarray[Any, np.dtype[np.float64]]) -> HydraulicState:
        return cls(float(a[0]), float(a[1]), float(a[2]), float(a[3]), float(a[4]), float(a[5]))


@register_plant
class HydraulicPlant(Plant[HydraulicState]):
    """The nonlinear valve-cylinder-mass plant."""

    name: ClassVar[str] = "hydraulic"

    def __init__(self, params: HydraulicParams | None = None) -> None:
        self._params = params if params is not None else HydraulicParams()
        self._prm = self._params.kernel_vector()
        self._h_max_s = self._params.integration_step_s

    @classmethod
    def from_config(cls, mapping: Mapping[str, Any]) -> HydraulicPlant:
        """From a config mapping: {"mass": "15kg"|"1.5kg"} or {"mass_kg": ...}, plus overrides."""
        return cls(HydraulicParams.from_mapping(mapping))

    @property
    def params(self) -> HydraulicParams:
        return self._params

    @property
    def stroke_mm(self) -> float:
        return self._params.stroke_mm

    def initial_state(self, y0_mm: float) -> HydraulicState:
        if not (math.isfinite(y0_mm) and 0.0 <= y0_mm <= self._params.stroke_mm):
            raise ValueError(
                f"hydraulic plant: y0_mm must be within [0, {self._params.stroke_mm}] mm, "
                f"got {y0_mm!r}"
            )
        pa, pb = self._params.rest_pressures_pa()
        return HydraulicState(y0_mm * 1e-3, 0.0, pa, pb, 0.0, 0.0)

    def substeps(self, dt_s: float) -> int:
        """How many equal substeps (each <= integration_step_s) one `step(dt_s)` takes."""
        # the tiny slack keeps 0.1 s / 1e-4 s at 1000 substeps despite rounding
        return max(1, math.ceil(dt_s / self._h_max_s * (1.0 - 1e-12)))

    def step(self, state: HydraulicState, w_volts: float, dt_s: float) -> HydraulicState:
        if not math.isfinite(w_volts):
            raise ValueError(f"hydraulic plant: w_volts must be finite, got {w_volts!r}")
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"hydraulic plant: dt_s must be finite and >= 0, got {dt_s!r}")
        if dt_s == 0.0:
            return state
        n = self.substeps(dt_s)
        out = _k.advance(state.as_array(), float(w_volts), n, dt_s / n, self._prm)
        return HydraulicState.from_array(out)

    def outputs(self, state: HydraulicState) -> PlantOutputs:
        y_mm = state.x_m * 1e3
        band = self._params.limit_switch_band_mm
        return PlantOutputs(
            y_mm=y_mm,
            v_mm_s=state.v_m_s * 1e3,
            p_a_bar=state.p_a_pa / _BAR_PA,
            p_b_bar=state.p_b_pa / _BAR_PA,
            limit_retracted=y_mm <= band,
            limit_extended=y_mm >= self._params.stroke_mm - band,
        )
