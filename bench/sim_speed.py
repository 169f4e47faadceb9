"""Real-time factor of each plant in lockstep: plant time / wall time (issue 3, "Performance").

Scenario: the 15 kg load, T = 0.1 s, a P controller (0.3 V/mm, clipped to ±10 V) tracking a
square wave between 60 and 140 mm with a 10 s period, 60 s of plant time (600 steps) per run;
the best of several runs is reported (the machine is shared). The hydraulic plant's numba
kernel is timed separately: its first call in this process (cache load or compile) and a
from-scratch compile of the same function without the cache.

Targets: hydraulic >= 200x, table1 >= 10,000x.

    /tmp/venv/bin/python bench/sim_speed.py [--plant-seconds 60] [--runs 5]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time
from typing import Any

from sim_target.plants.base import Plant

T_S = 0.1
KP_V_PER_MM = 0.3
TARGETS = {"hydraulic": 200.0, "table1": 10_000.0}


def reference_mm(t_s: float) -> float:
    return 140.0 if (t_s % 10.0) < 5.0 else 60.0


def run_scenario(plant: Plant[Any], plant_seconds: float) -> tuple[float, float]:
    """One lockstep run; returns (wall seconds, final position mm)."""
    n = round(plant_seconds / T_S)
    s = plant.initial_state(60.0)
    y = plant.outputs(s).y_mm
    t0 = time.perf_counter()
    for k in range(n):
        w = max(-10.0, min(10.0, KP_V_PER_MM * (reference_mm(k * T_S) - y)))
        s = plant.step(s, w, T_S)
        y = plant.outputs(s).y_mm
    return time.perf_counter() - t0, y


def load(name: str) -> Plant[Any] | None:
    module_name, cls_name = {
        "hydraulic": ("sim_target.plants.hydraulic", "HydraulicPlant"),
        "table1": ("sim_target.plants.table1", "Table1Plant"),
    }[name]
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, AttributeError):
        return None
    plant: Plant[Any] = cls.from_config({"mass": "15kg"})
    return plant


def jit_costs() -> tuple[float, float]:
    """(first call of the cached kernel in this process, from-scratch compile without cache)."""
    import numba
    import numpy as np

    from sim_target.plants import hydraulic_kernel as k
    from sim_target.plants.hydraulic import HydraulicParams

    prm = HydraulicParams().kernel_vector()
    state = np.zeros(k.N_STATE)
    state[k.S_X_M] = 0.1
    t0 = time.perf_counter()
    k.advance(state, 0.0, 1, 1e-4, prm)
    first = time.perf_counter() - t0
    fresh = numba.njit(cache=False)(k._advance_py)
    t0 = time.perf_counter()
    fresh(state, 0.0, 1, 1e-4, prm)
    compile_s = time.perf_counter() - t0
    return first, compile_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant-seconds", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    if args.plant_seconds < 60.0:
        ap.error("--plant-seconds must be >= 60 (the issue's minimum)")

    first_s, compile_s = jit_costs()
    print(
        f"hydraulic kernel: first call in this process {first_s * 1e3:.1f} ms "
        f"(cache load, or compile if the cache is cold); "
        f"compile from scratch without cache {compile_s:.2f} s"
    )
    print(
        f"scenario: 15 kg, T = {T_S} s, P controller {KP_V_PER_MM} V/mm on a 60/140 mm "
        f"square wave (10 s period), {args.plant_seconds:g} s plant time, best of {args.runs}"
    )
    for name in ("hydraulic", "table1"):
        plant = load(name)
        if plant is None:
            print(f"{name}: not available")
            continue
        run_scenario(plant, T_S * 10)  # warm-up outside the timing
        walls = []
        y_end = 0.0
        for _ in range(args.runs):
            wall, y_end = run_scenario(plant, args.plant_seconds)
            walls.append(wall)
        best = min(walls)
        rtf = args.plant_seconds / best
        median_rtf = args.plant_seconds / statistics.median(walls)
        verdict = "meets" if rtf >= TARGETS[name] else "MISSES"
        print(
            f"{name}: real-time factor {rtf:,.0f}x (median {median_rtf:,.0f}x; "
            f"wall {best * 1e3:.1f} ms for {args.plant_seconds:g} s), "
            f"{verdict} target {TARGETS[name]:,.0f}x; final y = {y_end:.3f} mm"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
