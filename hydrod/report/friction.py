"""Friction from the measured pressures against the adaptation's estimate (the paper's Fig. 12).

Measured:  F = p_A·A_A − p_B·A_B − m·a   (N; p in bar, A in mm², 1 bar·mm² = 0.1 N; a from the
           second derivative of the measured position y in plant time, so that a run sped up
           by ``time_scale`` does not get a time_scale² too large m·a).
Estimated: the adaptation's friction compensation σ (``sigma_volts``), which is referred to the
           valve input in volts, converted to newtons with a factor ``n_per_volt``.

Where the piston areas, the mass and the factor come from (first match wins, recorded in
``PlantFacts.source``):

1. explicit keys anywhere in the resolved config outside the virtual board:
   ``piston_area_a_mm2``, ``piston_area_b_mm2`` (or one ``piston_area_mm2``), ``mass_kg``,
   ``friction_force_n_per_volt``;
2. for a ``sim`` run, the virtual board's plant config (``hydraulic``: bore, rod and mass;
   ``table1``: its piston area, mass and ``friction_force_n_per_volt``);
3. for the factor only: the nominal model. A constant valve input u gives the steady velocity
   K·u against the viscous damping B = m/τ, i.e. a force B·K·u, so ``n_per_volt = m·K/τ``
   with K = (b0 + b1) / (T·(1 + a2)) (m/s per V) and τ = −T / ln(−a2).

Nothing is guessed: a missing quantity is reported as missing.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hydrod.logs.read import RunData
from hydrod.report.summary import time_s

MOVING_MM_S = 1.0  # friction is compared only where the rig moves faster than this


@dataclass
class PlantFacts:
    area_a_mm2: float | None = None
    area_b_mm2: float | None = None
    mass_kg: float | None = None
    n_per_volt: float | None = None
    source: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)


def _walk(obj: Any, path: str = "") -> Iterator[tuple[str, str, Any]]:
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            p = f"{path}.{k}" if path else str(k)
            if p in ("link.board", "sim"):
                continue  # the virtual board's own config: handled as source 2
            yield p, str(k), v
            yield from _walk(v, p)


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) and v > 0 else None


def _board_plant(config: Mapping[str, Any]) -> Mapping[str, Any] | None:
    link = config.get("link")
    if isinstance(link, Mapping) and link.get("kind") == "sim":
        board = link.get("board")
        if isinstance(board, Mapping):
            plant = board.get("plant")
            if isinstance(plant, Mapping):
                return plant
    sim = config.get("sim")
    if isinstance(sim, Mapping):
        plant = sim.get("plant")
        if isinstance(plant, Mapping):
            return plant
    return None


def _from_board(plant: Mapping[str, Any], facts: PlantFacts) -> None:
    name = plant.get("name")
    mapping = {k: v for k, v in plant.items() if k != "name"}
    try:
        if name == "hydraulic":
            from sim_target.plants.hydraulic import HydraulicParams

            hp = HydraulicParams.from_mapping(mapping)
            found = {
                "area_a_mm2": hp.area_a_m2 * 1e6,
                "area_b_mm2": hp.area_b_m2 * 1e6,
                "mass_kg": hp.mass_kg,
            }
        elif name == "table1":
            from dataclasses import fields, replace

            from sim_target.plants.table1 import Table1Params

            mass = mapping.pop("mass", "15kg")
            tp = Table1Params.preset(str(mass))
            known = {f.name for f in fields(tp)}
            tp = replace(tp, **{k: v for k, v in mapping.items() if k in known})
            found = {
                "area_a_mm2": tp.piston_area_mm2,
                "area_b_mm2": tp.piston_area_mm2,
                "mass_kg": tp.mass_kg,
                "n_per_volt": tp.friction_force_n_per_volt,
            }
        else:
            return
    except (ValueError, TypeError, ImportError):
        return
    for key, value in found.items():
        if getattr(facts, key) is None:
            setattr(facts, key, float(value))
            facts.source[key] = f"virtual board plant '{name}'"


def _from_nominal(config: Mapping[str, Any], mass_kg: float) -> float | None:
    nominal = (
        (config.get("controller") or {}).get("nominal")
        if isinstance(config.get("controller"), Mapping)
        else None
    )
    period = config.get("period_s", 0.1)
    if not isinstance(nominal, Mapping):
        return None
    try:
        a2, b0, b1 = float(nominal["a2"]), float(nominal["b0"]), float(nominal["b1"])
        T = float(period)
    except (KeyError, TypeError, ValueError):
        return None
    a = -a2
    if not (0 < a < 1) or T <= 0:
        return None
    k_m_s_per_v = (b0 + b1) / (T * (1 - a)) / 1000.0
    tau_s = -T / math.log(a)
    return mass_kg * k_m_s_per_v / tau_s


def plant_facts(config: Mapping[str, Any] | None) -> PlantFacts:
    facts = PlantFacts()
    if config:
        for path, key, value in _walk(config):
            v = _num(value)
            if v is None:
                continue
            target = {
                "piston_area_a_mm2": "area_a_mm2",
                "piston_area_b_mm2": "area_b_mm2",
                "mass_kg": "mass_kg",
                "friction_force_n_per_volt": "n_per_volt",
            }.get(key)
            if key == "piston_area_mm2":
                for t in ("area_a_mm2", "area_b_mm2"):
                    if getattr(facts, t) is None:
                        setattr(facts, t, v)
                        facts.source[t] = f"config {path}"
            elif target and getattr(facts, target) is None:
                setattr(facts, target, v)
                facts.source[target] = f"config {path}"
        plant = _board_plant(config)
        if plant is not None:
            _from_board(plant, facts)
        if facts.n_per_volt is None and facts.mass_kg is not None:
            k = _from_nominal(config, facts.mass_kg)
            if k is not None:
                facts.n_per_volt = k
                facts.source["n_per_volt"] = "nominal model: m·K/τ"
    facts.missing = [
        k
        for k in ("area_a_mm2", "area_b_mm2", "mass_kg", "n_per_volt")
        if getattr(facts, k) is None
    ]
    return facts


@dataclass
class FrictionComparison:
    t_s: np.ndarray
    measured_n: np.ndarray | None  # None when areas/mass/pressures are missing
    estimated_volts: np.ndarray | None  # None when sigma was not logged
    facts: PlantFacts
    problems: list[str]
    v_mm_s: np.ndarray | None = None

    @property
    def estimated_n(self) -> np.ndarray | None:
        if self.estimated_volts is None or self.facts.n_per_volt is None:
            return None
        out: np.ndarray = self.estimated_volts * self.facts.n_per_volt
        return out

    def _moving(self) -> np.ndarray | None:
        if self.measured_n is None or self.estimated_volts is None:
            return None
        ok: np.ndarray = np.isfinite(self.measured_n) & np.isfinite(self.estimated_volts)
        if self.v_mm_s is not None:
            ok &= np.abs(np.nan_to_num(self.v_mm_s)) > MOVING_MM_S
        return ok

    def fitted_n_per_volt(self) -> float | None:
        """Least-squares F ≈ k·σ over the moving samples: the factor the data imply.

        Shown next to the documented factor, never instead of it without saying so.
        """
        ok = self._moving()
        if ok is None or ok.sum() < 3:
            return None
        assert self.measured_n is not None and self.estimated_volts is not None
        sig = self.estimated_volts[ok]
        den = float(np.dot(sig, sig))
        return float(np.dot(self.measured_n[ok], sig) / den) if den > 0 else None

    @property
    def factor_is_explicit(self) -> bool:
        """True when N/V is given (config or plant), not derived from the nominal model."""
        src = self.facts.source.get("n_per_volt", "")
        return bool(src) and not src.startswith("nominal model")

    def stats(self) -> dict[str, Any]:
        """RMS of measured − estimated (N) and their correlation, over the samples in motion.

        At rest static friction takes whatever force the pressures exert (up to break-away),
        so only moving samples (|v| > MOVING_MM_S, or all if v was not logged) are compared.
        """
        out: dict[str, Any] = {
            "rms_difference_n": None,
            "correlation": None,
            "samples": 0,
            "moving_threshold_mm_s": MOVING_MM_S,
            "fitted_n_per_volt": None,
        }
        est = self.estimated_n
        if self.measured_n is None or est is None:
            return out
        ok = np.isfinite(self.measured_n) & np.isfinite(est)
        if self.v_mm_s is not None:
            ok &= np.abs(np.nan_to_num(self.v_mm_s)) > MOVING_MM_S
        out["samples"] = int(ok.sum())
        out["fitted_n_per_volt"] = self.fitted_n_per_volt()
        if ok.sum() < 3:
            return out
        d = self.measured_n[ok] - est[ok]
        out["rms_difference_n"] = float(np.sqrt(np.mean(d * d)))
        if np.std(self.measured_n[ok]) > 0 and np.std(est[ok]) > 0:
            out["correlation"] = float(np.corrcoef(self.measured_n[ok], est[ok])[0, 1])
        return out


def compare_friction(run: RunData) -> FrictionComparison:
    facts = plant_facts(run.config())
    t = time_s(run)
    problems: list[str] = []
    p_a, p_b, y = run.field("p_a_bar"), run.field("p_b_bar"), run.field("y_mm")
    measured = None
    absent = [n for n, a in (("p_a_bar", p_a), ("p_b_bar", p_b), ("y_mm", y)) if a is None]
    if absent:
        problems.append(f"not logged: {', '.join(absent)}")
    lacking = [k for k in ("area_a_mm2", "area_b_mm2", "mass_kg") if getattr(facts, k) is None]
    if lacking:
        problems.append(f"config lacks {', '.join(lacking)}: no measured friction")
    if not absent and not lacking and t.size >= 3:
        assert p_a is not None and p_b is not None and y is not None
        assert facts.area_a_mm2 and facts.area_b_mm2 and facts.mass_kg
        y_m = y / 1000.0
        acc = np.gradient(np.gradient(y_m, t), t)
        measured = 0.1 * (p_a * facts.area_a_mm2 - p_b * facts.area_b_mm2) - facts.mass_kg * acc
    sigma = run.field("sigma_volts")
    if sigma is None:
        problems.append("sigma_volts not logged: no estimated friction")
    if facts.n_per_volt is None:
        problems.append("no N/V factor in the config: estimate shown in volts only")
    v = run.field("v_mm_s")
    if v is None and y is not None and t.size >= 2:
        v = np.gradient(y, t)
    return FrictionComparison(t, measured, sigma, facts, problems, v)
