"""How good is the control? The scenario matrix (issue 15), with its targets.

Runs bench/scenarios/matrix.yaml (every controller on every variant of the hydraulic plant,
120 s of plant time each, through the controller stack against the lockstep virtual board;
baselines tuned and the plant identified first, per mass) on a local Dask cluster of worker
processes, then MRAC-both's friction check (600 s on the Table 1 plant, three scenarios), then
the speed-up over one process: a fixed sample of the runs again on the cluster and serially in
this process (their numbers must be identical). Prints the summary per controller and the
targets, `--json` a JSON document instead; exits 1 when a target is missed.

Targets: MRAC-both's median ratio to the best baseline <= 0.3 and worst <= 0.7, never diverges,
steady state within 1 count in >= 90 % of the holds; friction estimates within 10 % after
600 s in every friction scenario; the matrix in <= 300 s; speed-up >= 1.7x on 2 workers.
The machine yardstick printed with the timings is the hydraulic kernel's cost per 0.1 s step
measured in the same run (this VM's speed swings 3-7x from day to day).

    python bench/matrix.py [--json] [--workers 2] [--scheduler ADDR] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import sys
import time
from pathlib import Path
from typing import Any

from hydrod.commands.sweep import _json_safe, write_outputs
from hydrod.sweep.execute import DaskExecutor, Progress, run_matrix, run_task
from hydrod.sweep.friction import run_friction_check
from hydrod.sweep.matrix import load_matrix
from hydrod.sweep.results import add_ratios, format_summary, markdown_table, summary
from hydrod.sweep.tune import Resolved

MATRIX = Path(__file__).resolve().parent / "scenarios" / "matrix.yaml"
TARGETS = {
    "median_ratio": 0.3,
    "worst_ratio": 0.7,
    "holds_within_1_count_fraction": 0.9,
    "wall_s": 300.0,
    "speedup": 1.7,
}
MRAC = "mrac_both"


def kernel_us_per_step() -> float:
    """The machine yardstick: the hydraulic kernel's cost per 0.1 s step (best of 5 x 100)."""
    from sim_target.plants.hydraulic import HydraulicPlant

    plant = HydraulicPlant()
    best = math.inf
    for _ in range(5):
        s = plant.initial_state(100.0)
        t0 = time.perf_counter()
        for k in range(100):
            s = plant.step(s, 3.0 if (k // 10) % 2 else -3.0, 0.1)
        best = min(best, (time.perf_counter() - t0) / 100)
    return best * 1e6


def speedup(
    spec: Any, variants: list[Any], resolved: dict[tuple[str, str], Any], executor: Any, n: int
) -> dict[str, Any]:
    """A fixed sample of `n` runs on the cluster and serially here: wall times, identical?"""
    names = [
        c for c in spec.controllers if isinstance(resolved.get((c, variants[0].mass)), Resolved)
    ]
    pairs = [
        (v, c) for v in variants for c in names if isinstance(resolved.get((c, v.mass)), Resolved)
    ]
    sample = sorted(
        random.Random(0).sample(pairs, min(n, len(pairs))), key=lambda p: pairs.index(p)
    )  # spread over variants and controllers

    def args(v: Any, c: str) -> tuple[Any, ...]:
        return (
            spec.name,
            v,
            c,
            spec.controllers[c].baseline,
            resolved[(c, v.mass)],
            spec.duration_s,
        )

    t0 = time.perf_counter()
    futures = [executor.submit(f"speedup-{v.name}-{c}", run_task, *args(v, c)) for v, c in sample]
    parallel = list(executor.completed(futures))
    t_par = time.perf_counter() - t0
    t0 = time.perf_counter()
    serial = [run_task(*args(v, c)) for v, c in sample]
    t_ser = time.perf_counter() - t0
    skip = {"wall_s", "worker_pid"}
    key = {(r["variant"], r["controller"]): r for r in parallel}
    same = all(
        all(_same(r[k], key[(r["variant"], r["controller"])].get(k)) for k in r if k not in skip)
        for r in serial
    )
    return {
        "runs": len(sample),
        "cluster_wall_s": t_par,
        "serial_wall_s": t_ser,
        "speedup": t_ser / t_par,
        "identical": same,
    }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def check_targets(
    summ: dict[str, Any],
    friction: list[dict[str, Any]],
    wall_s: float,
    spd: dict[str, Any] | None,
    tolerance: float,
) -> list[dict[str, Any]]:
    m = summ[MRAC]
    out = [
        {
            "target": "mrac_both median ratio",
            "value": m["median_ratio"],
            "limit": f"<= {TARGETS['median_ratio']}",
            "met": m["median_ratio"] <= TARGETS["median_ratio"],
        },
        {
            "target": "mrac_both worst ratio",
            "value": m["worst_ratio"],
            "limit": f"<= {TARGETS['worst_ratio']}",
            "met": m["worst_ratio"] <= TARGETS["worst_ratio"],
            "where": m["worst_variant"],
        },
        {
            "target": "mrac_both never diverges",
            "value": m["diverged"],
            "limit": "== 0",
            "met": m["diverged"] == 0,
        },
        {
            "target": "mrac_both steady state <= 1 count",
            "value": m["holds_within_1_count_fraction"],
            "limit": f">= {TARGETS['holds_within_1_count_fraction']} of the holds",
            "met": m["holds_within_1_count_fraction"] >= TARGETS["holds_within_1_count_fraction"],
        },
    ]
    for f in friction:
        worst = f.get("worst_relative_error", math.nan)
        out.append(
            {
                "target": f"friction after {f['duration_s']:g} s, {f['scenario']}",
                "value": worst,
                "limit": f"<= {tolerance}",
                "met": worst <= tolerance,
                "error": f.get("error"),
            }
        )
    out.append(
        {
            "target": "matrix wall time",
            "value": wall_s,
            "limit": f"<= {TARGETS['wall_s']} s",
            "met": wall_s <= TARGETS["wall_s"],
        }
    )
    if spd is not None:
        out.append(
            {
                "target": "speed-up over one process",
                "value": spd["speedup"],
                "limit": f">= {TARGETS['speedup']}",
                "met": spd["speedup"] >= TARGETS["speedup"] and spd["identical"],
            }
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrix", type=Path, default=MATRIX)
    ap.add_argument("--json", action="store_true", help="print a JSON document")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    ap.add_argument("--out", type=Path, help="also write the table, summary and figure here")
    ap.add_argument(
        "--speedup-runs", type=int, default=56, help="runs in the speed-up sample (0: skip)"
    )
    ap.add_argument(
        "--table-md",
        type=Path,
        metavar="FILE",
        help="write the per-variant ratio table as Markdown (docs/control-matrix.md)",
    )
    args = ap.parse_args()
    spec, variants = load_matrix(args.matrix)
    names = list(spec.controllers)
    yardstick = kernel_us_per_step()
    executor = DaskExecutor(scheduler=args.scheduler, workers=args.workers)
    log = sys.stderr
    try:
        print(
            f"{spec.name}: {len(variants)} variants x {len(names)} controllers on "
            f"{executor.describe}",
            file=log,
        )
        outcome = run_matrix(
            spec, variants, executor, progress=Progress(len(variants) * len(names))
        )
        friction = run_friction_check(spec.friction_check, executor) if spec.friction_check else []
        spd = (
            speedup(spec, variants, outcome.resolved, executor, args.speedup_runs)
            if args.speedup_runs > 0
            else None
        )
    finally:
        executor.close()
    add_ratios(outcome.rows)
    summ = summary(outcome.rows, names)
    tolerance = spec.friction_check.tolerance if spec.friction_check else math.nan
    targets = check_targets(summ, friction, outcome.wall_s, spd, tolerance)
    paths = write_outputs(args.out, outcome, names, spec, summ, True) if args.out else {}
    if args.table_md:
        args.table_md.write_text(markdown_table(outcome.rows, names) + "\n", encoding="utf-8")
        paths["table_md"] = str(args.table_md)
    doc = {
        "matrix": spec.name,
        "variants": len(variants),
        "runs": outcome.runs,
        "controllers": summ,
        "wall_s": outcome.wall_s,
        "runs_per_s": outcome.runs_per_s,
        "engine": outcome.engine,
        "workers": outcome.workers,
        "speedup": spd,
        "friction_600s": {f["scenario"]: f for f in friction},
        "targets": targets,
        "tuning": {
            f"{c}/{m}": r.tuning
            for (c, m), r in outcome.resolved.items()
            if isinstance(r, Resolved) and r.tuning
        },
        "machine": {
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "host": platform.node(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "kernel_us_per_0.1s_step": yardstick,
        },
        "outputs": paths,
    }
    if args.json:
        print(json.dumps(_json_safe(doc), indent=2))
    else:
        print(format_summary(summ))
        for f in friction:
            est = f.get("estimates_volts") or {}
            print(
                f"friction {f['scenario']}: "
                + (
                    f"error {f['error']}"
                    if f.get("error")
                    else " / ".join(f"{est[k]:.3f}" for k in est)
                    + " V vs "
                    + " / ".join(f"{v:.3f}" for v in f["true_volts"].values())
                    + f" V, worst {100 * f['worst_relative_error']:.1f} %"
                )
            )
        print(
            f"{outcome.runs} runs in {outcome.wall_s:.1f} s ({outcome.runs_per_s:.2f} runs/s) on "
            f"{outcome.engine}; yardstick: hydraulic kernel {yardstick:.0f} us per 0.1 s step"
        )
        if spd is not None:
            print(
                f"speed-up: {spd['runs']} runs {spd['serial_wall_s']:.1f} s in one process, "
                f"{spd['cluster_wall_s']:.1f} s on the cluster: {spd['speedup']:.2f}x "
                f"(numbers identical: {spd['identical']})"
            )
        for t in targets:
            value = t["value"]
            shown = f"{value:.4g}" if isinstance(value, float) else str(value)
            where = f" ({t['where']})" if t.get("where") else ""
            print(
                f"target {t['target']}: {shown} (limit {t['limit']}) "
                f"{'met' if t['met'] else 'MISSED'}{where}"
            )
        for kind, path in paths.items():
            print(f"{kind}: {path}")
    return 0 if all(t["met"] for t in targets) else 1


if __name__ == "__main__":
    sys.exit(main())
