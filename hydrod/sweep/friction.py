"""The matrix's friction check: the MRAC's friction estimates after a long run on a table1 plant
(whose friction is given in valve volts), one run per scenario, against the plant's values."""

from __future__ import annotations

import math
from typing import Any

from hydrod.sweep.execute import Executor
from hydrod.sweep.matrix import FrictionCheckSpec, deep_merge, split_reference
from hydrod.sweep.run import RunSpec, run_variant

KEYS = ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")


def plant_friction_volts(config: dict[str, Any]) -> dict[str, float]:
    """The true friction volts of the config's table1 plant."""
    from sim_target.plants.table1 import Table1Plant

    plant = dict(config["link"]["board"]["plant"])
    if plant.pop("name", None) != "table1":
        raise ValueError("friction_check: the plant must be table1 (its friction is in volts)")
    params = Table1Plant.from_config(plant).params
    return {k: float(getattr(params, k)) for k in KEYS}


def friction_task(
    name: str, config: dict[str, Any], reference: dict[str, Any], duration_s: float
) -> dict[str, Any]:
    """One scenario's estimates, true values and relative errors (errors as a row field)."""
    out: dict[str, Any] = {"scenario": name, "duration_s": duration_s}
    try:
        out["true_volts"] = plant_friction_volts(config)
    except (KeyError, TypeError, ValueError) as exc:
        out["error"] = str(exc)
        return out
    result = run_variant(RunSpec(f"friction/{name}", "mrac", config, reference, duration_s))
    out["error"] = result.error
    out["wall_s"] = result.wall_s
    m = result.metrics
    if m is None or result.error:
        return out
    est = {k: float(getattr(m, k)) for k in KEYS}
    rel = {
        k: abs(est[k] - t) / t if t > 0 and math.isfinite(est[k]) else math.nan
        for k, t in out["true_volts"].items()
    }
    out.update(
        estimates_volts=est,
        relative_error=rel,
        worst_relative_error=max(rel.values()) if rel else math.nan,
    )
    return out


def run_friction_check(check: FrictionCheckSpec, executor: Executor) -> list[dict[str, Any]]:
    """Every scenario of the check, on `executor`, in the file's order."""
    base, reference = split_reference(deep_merge(check.config, {"reference": check.reference}))
    futures = [
        executor.submit(
            f"friction-{name}",
            friction_task,
            name,
            deep_merge(base, patch),
            reference,
            check.duration_s,
        )
        for name, patch in check.scenarios.items()
    ]
    order = {name: i for i, name in enumerate(check.scenarios)}
    return sorted(executor.completed(futures), key=lambda r: order[r["scenario"]])
