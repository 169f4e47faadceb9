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
from itertools import pairwise
from typing import Any, ClassVar

import numpy as np

from sim_target.plants import hydraulic_kernel as _k
from sim_target.plants.base import Plant, PlantOutputs, register_plant

_BAR_PA = 1.0e5
_U64 = (1 << 64) - 1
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
        "coulomb_friction_pressure_n_per_bar",
        "mass_step_at_s",
        "mass_step_kg",
        "mass_step_back_at_s",
        "position_noise_mm",
        "position_noise_seed",
    }
)

#: the variation options `from_mapping` takes on top of the parameters (a scenario matrix's
#: knobs; each maps onto the physical parameters, so the plant sees plain values)
VARIATIONS: dict[str, str] = {
    "friction_scale": "multiplies every friction parameter (static, Coulomb, viscous, the "
    "pressure coefficient)",
    "friction_reversed": "1: swap the extending and retracting friction parameters (the "
    "retract side larger with the defaults)",
    "supply_pressure_scale": "multiplies supply_pressure_bar",
    "overlap_scale": "multiplies both valve overlaps",
}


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
    # pressure-loaded seals (Simscape Fluids' form): F_c = F_c0 + f·(p_A + p_B), gauge, p >= 0;
    # the break-away excess F_s - F_c stays that of the parameters
    coulomb_friction_pressure_n_per_bar: float = 0.0
    # a load change: from plant time mass_step_at_s on the moving mass is mass_step_kg, and
    # mass_kg again from mass_step_back_at_s on (if later); mass_step_kg 0 = no change
    mass_step_at_s: float = 0.0
    mass_step_kg: float = 0.0
    mass_step_back_at_s: float = 0.0
    # encoder jitter: the position output is off by -1, 0 or +1 times this (equally likely, a
    # fresh draw per step, deterministic from the seed and the step count); 0 = none
    position_noise_mm: float = 0.0
    position_noise_seed: float = 0.0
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
            self.position_noise_seed == int(self.position_noise_seed),
            "position_noise_seed",
            self.position_noise_seed,
            "must be a whole number",
        )
        self._check(
            self.mass_step_back_at_s == 0.0 or self.mass_step_back_at_s > self.mass_step_at_s,
            "mass_step_back_at_s",
            self.mass_step_back_at_s,
            "must be 0 (never) or after mass_step_at_s",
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
        """Build from a config mapping: optional "mass" preset name, field overrides, and the
        variation options (VARIATIONS), which apply after the overrides.

        `mass` and `mass_kg` are mutually exclusive. Unknown keys and bad values raise
        ValueError / TypeError naming the key.
        """
        if not isinstance(mapping, Mapping):
            raise TypeError(f"hydraulic plant config: expected a mapping, got {mapping!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(
            str(k) for k in mapping if k != "mass" and k not in known and k not in VARIATIONS
        )
        if unknown:
            raise ValueError(
                f"hydraulic plant config: unknown key(s) {', '.join(map(repr, unknown))}; "
                f"known keys: mass, {', '.join(sorted(known | set(VARIATIONS)))}"
            )
        overrides = {str(k): v for k, v in mapping.items() if k in known}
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
        numbers = {**overrides, **{k: v for k, v in mapping.items() if k in VARIATIONS}}
        for key, value in numbers.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(f"hydraulic plant config: {key!r} must be a number, got {value!r}")
        params = replace(base, **{k: float(v) for k, v in overrides.items()})
        return params.varied(**{k: float(v) for k, v in mapping.items() if k in VARIATIONS})

    def varied(
        self,
        friction_scale: float = 1.0,
        friction_reversed: float = 0.0,
        supply_pressure_scale: float = 1.0,
        overlap_scale: float = 1.0,
    ) -> HydraulicParams:
        """These parameters with the VARIATIONS applied (reversal first, then the scales)."""
        for name, value in (
            ("friction_scale", friction_scale),
            ("supply_pressure_scale", supply_pressure_scale),
            ("overlap_scale", overlap_scale),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"hydraulic plant config: {name!r} must be > 0, got {value!r}")
        if friction_reversed not in (0.0, 1.0):
            raise ValueError(
                f"hydraulic plant config: 'friction_reversed' must be 0 or 1, got "
                f"{friction_reversed!r}"
            )
        out = self
        if friction_reversed:
            swap: dict[str, float] = {}
            for kind in ("static_friction", "coulomb_friction"):
                swap[f"{kind}_extend_n"] = getattr(self, f"{kind}_retract_n")
                swap[f"{kind}_retract_n"] = getattr(self, f"{kind}_extend_n")
            swap["viscous_friction_extend_n_s_per_m"] = self.viscous_friction_retract_n_s_per_m
            swap["viscous_friction_retract_n_s_per_m"] = self.viscous_friction_extend_n_s_per_m
            out = replace(out, **swap)
        if friction_scale != 1.0:
            names = [
                f"{k}_friction_{d}_n" for k in ("static", "coulomb") for d in ("extend", "retract")
            ]
            names += [
                "viscous_friction_extend_n_s_per_m",
                "viscous_friction_retract_n_s_per_m",
                "coulomb_friction_pressure_n_per_bar",
            ]
            out = replace(out, **{n: getattr(out, n) * friction_scale for n in names})
        if supply_pressure_scale != 1.0:
            out = replace(out, supply_pressure_bar=out.supply_pressure_bar * supply_pressure_scale)
        if overlap_scale != 1.0:
            out = replace(
                out,
                overlap_extend_frac=out.overlap_extend_frac * overlap_scale,
                overlap_retract_frac=out.overlap_retract_frac * overlap_scale,
            )
        return out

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
        p[_k.P_FC_PRESS] = self.coulomb_friction_pressure_n_per_bar / _BAR_PA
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
    #: plant time since initial_state, integer ns (a mass step's time is hit exactly)
    t_ns: int = 0
    #: steps taken since initial_state (indexes the position noise)
    steps: int = 0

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
        p = self._params
        self._prm = p.kernel_vector()
        self._h_max_s = p.integration_step_s
        # a load change: the parameter vector with the other mass, and its window in ns
        self._prm_step: np.ndarray[Any, np.dtype[np.float64]] | None = None
        self._step_window_ns = (0, 0)
        if p.mass_step_kg > 0.0:
            self._prm_step = replace(p, mass_kg=p.mass_step_kg).kernel_vector()
            back_ns = round(p.mass_step_back_at_s * 1e9) if p.mass_step_back_at_s else -1
            self._step_window_ns = (round(p.mass_step_at_s * 1e9), back_ns)
        self._noise_mm = p.position_noise_mm
        self._noise_key = int(p.position_noise_seed) << 32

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
        t0 = state.t_ns
        t1 = t0 + round(dt_s * 1e9)
        a = state.as_array()
        if self._prm_step is None:
            n = self.substeps(dt_s)
            a = _k.advance(a, float(w_volts), n, dt_s / n, self._prm)
        else:
            for seg_s, prm in self._segments(t0, t1, dt_s):
                n = self.substeps(seg_s)
                a = _k.advance(a, float(w_volts), n, seg_s / n, prm)
        return HydraulicState(
            float(a[0]),
            float(a[1]),
            float(a[2]),
            float(a[3]),
            float(a[4]),
            float(a[5]),
            t1,
            state.steps + 1,
        )

    def mass_kg_at(self, t_ns: int) -> float:
        """The moving mass at plant time t_ns (the load change of mass_step_*)."""
        p = self._params
        return p.mass_step_kg if self._stepped(t_ns) else p.mass_kg

    def _stepped(self, t_ns: int) -> bool:
        at_ns, back_ns = self._step_window_ns
        return self._prm_step is not None and t_ns >= at_ns and (back_ns < 0 or t_ns < back_ns)

    def _segments(
        self, t0_ns: int, t1_ns: int, dt_s: float
    ) -> list[tuple[float, np.ndarray[Any, np.dtype[np.float64]]]]:
        """[t0, t1) split at the load change's instants, each part with its parameters."""
        step = self._prm_step
        assert step is not None
        cuts = [t for t in self._step_window_ns if t0_ns < t < t1_ns]
        if not cuts:  # the common case: the whole step, its dt exactly as given
            return [(dt_s, step if self._stepped(t0_ns) else self._prm)]
        edges = [t0_ns, *cuts, t1_ns]
        return [
            ((b_ns - a_ns) / 1e9, step if self._stepped(a_ns) else self._prm)
            for a_ns, b_ns in pairwise(edges)
        ]

    def position_noise_mm(self, steps: int) -> float:
        """The encoder jitter after `steps` steps: -1, 0 or +1 times position_noise_mm."""
        if self._noise_mm == 0.0:
            return 0.0
        return self._noise_mm * (_splitmix64(self._noise_key + steps) % 3 - 1)

    def outputs(self, state: HydraulicState) -> PlantOutputs:
        y_mm = state.x_m * 1e3
        band = self._params.limit_switch_band_mm
        return PlantOutputs(
            y_mm=y_mm + self.position_noise_mm(state.steps) if self._noise_mm else y_mm,
            v_mm_s=state.v_m_s * 1e3,
            p_a_bar=state.p_a_pa / _BAR_PA,
            p_b_bar=state.p_b_pa / _BAR_PA,
            limit_retracted=y_mm <= band,
            limit_extended=y_mm >= self._params.stroke_mm - band,
        )


def _splitmix64(x: int) -> int:
    """SplitMix64's output function (Steele et al. 2014): a well-mixed 64-bit hash of x."""
    z = (x + 0x9E3779B97F4A7C15) & _U64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _U64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _U64
    return z ^ (z >> 31)
