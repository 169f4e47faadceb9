"""How well `hydrod identify` recovers a plant: `hydrod bench identify [--plant table1|hydraulic]
[--mass M] [--seeds N] [--noise-bar S]` runs the in-process identification over N
transducer-noise seeds and prints each identified value's error against the plant's truth,
then the worst error of each over the seeds (README, "Looking at runs", quotes the table1 run).

Truth: table1 — Table 1 (and its lag pole a = -a2) and the plant's friction volts; hydraulic —
the friction forces of its parameters (static at each break-away position, Coulomb, viscous)
and the volt equivalents of its linearisation (sim_target.plants.linearise).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from firmware_protocol.scaling import Calibration
from hydrod.identify import PlantTarget, SafetyLimits, areas_from_plant, identify
from hydrod.identify.runner import IdentificationResult
from hydrod.identify.target import TransducerNoise
from hydrod.progress import Progress
from sim_target.plants.hydraulic import HydraulicPlant
from sim_target.plants.linearise import friction_in_volts, linearise
from sim_target.plants.table1 import TABLE1_COEFFICIENTS, Table1Plant

LIMITS = SafetyLimits(5.0, 195.0, 210.0, 10.0)


def _err(x: float | None, true: float) -> str:
    if x is None:
        return "   n/a"
    return f"{100.0 * (x - true) / abs(true):+7.2f}%"


Row = tuple[str, float | None, float]  # quantity, identified (None: not found), truth


def _table1_rows(plant: Table1Plant, mass: str, r: IdentificationResult) -> list[Row]:
    """The Table 1 model's coefficients and friction, against Table 1."""
    arx = r.arx
    _, a1, a2, b0, b1 = TABLE1_COEFFICIENTS[mass]
    tp = plant.params
    return [
        ("a1", arx.a1, a1),
        ("a2", arx.a2, a2),
        ("pole", arx.a, -a2),
        ("b0", arx.b0, b0),
        ("b1/b0", (arx.b1 - b1) / abs(b0) + 1.0, 1.0),
        ("f_s+", r.f_s_pos_volts, tp.f_s_pos_volts),
        ("f_s-", r.f_s_neg_volts, tp.f_s_neg_volts),
        ("f_c+", r.f_c_pos_volts, tp.f_c_pos_volts),
        ("f_c-", r.f_c_neg_volts, tp.f_c_neg_volts),
    ]


def _hydraulic_rows(plant: HydraulicPlant, r: IdentificationResult) -> list[Row]:
    """Break-away forces, Coulomb and viscous friction, valve-referred friction and gains,
    against the hydraulic plant's parameters and its linearisation at ±3 V."""
    hp = plant.params
    fv = friction_in_volts(hp)
    lin_p = linearise(hp, 3.0)
    lin_n = linearise(hp, -3.0)
    fits = r.velocity_fits
    rows: list[Row] = [
        (
            "F_s+ mid",
            r.breakaway_at(r.mid_mm, 1).force_n,
            hp.static_friction_n(r.breakaway_at(r.mid_mm, 1).position_mm, True),
        ),
        (
            "F_s- mid",
            r.breakaway_at(r.mid_mm, -1).force_n,
            hp.static_friction_n(r.breakaway_at(r.mid_mm, -1).position_mm, False),
        ),
    ]
    for b in r.breakaways:
        if abs(b.position_mm - r.mid_mm) > 20:
            rows.append(
                (
                    f"F_s{'+' if b.direction > 0 else '-'} {b.position_mm:.0f}mm",
                    b.force_n,
                    hp.static_friction_n(b.position_mm, b.direction > 0),
                )
            )
    return [
        *rows,
        ("F_c+", fits[1].F_c_n, hp.coulomb_friction_extend_n),
        ("F_c-", fits[-1].F_c_n, hp.coulomb_friction_retract_n),
        ("B+", fits[1].B_n_s_per_mm, hp.viscous_friction_extend_n_s_per_m / 1e3),
        ("B-", fits[-1].B_n_s_per_mm, hp.viscous_friction_retract_n_s_per_m / 1e3),
        ("f_s+ V", r.f_s_pos_volts, fv.f_s_pos_volts),
        ("f_s- V", r.f_s_neg_volts, fv.f_s_neg_volts),
        ("f_c+ V", r.f_c_pos_volts, fv.f_c_pos_volts),
        ("f_c- V", r.f_c_neg_volts, fv.f_c_neg_volts),
        ("K+", fits[1].K_mm_s_per_volt, lin_p.K_mm_per_s_per_volt),
        ("K-", fits[-1].K_mm_s_per_volt, lin_n.K_mm_per_s_per_volt),
    ]


def sweep(
    plant_name: str, mass: str, seeds: int, noise_bar: float
) -> tuple[list[str], dict[str, float]]:
    """The report's lines, and the worst relative error of each quantity over the seeds."""
    lines = []
    worst: dict[str, float] = {}
    progress = Progress(seeds, label="hydrod bench identify", unit="seeds")
    for seed in range(seeds):
        progress.update(detail=f"seed {seed}")
        plant: Table1Plant | HydraulicPlant
        if plant_name == "table1":
            plant = Table1Plant.from_config({"mass": mass})
        else:
            plant = HydraulicPlant.from_config({"mass": mass})
        target = PlantTarget(
            plant, Calibration(), 0.1, 100.0, TransducerNoise(noise_bar, noise_bar, 0.0, 0.0, seed)
        )
        r = identify(target, LIMITS, areas_from_plant(plant))
        progress.advance()
        arx = r.arx
        rows = (
            _table1_rows(plant, mass, r)
            if isinstance(plant, Table1Plant)
            else _hydraulic_rows(plant, r)
        )
        lines.append(
            f"seed {seed}: {r.samples} samples, LS residual "
            f"{arx.residual_rms_mm * 1000:.2f} um; "
            + "  ".join(f"{name} {_err(x, t)}" for name, x, t in rows)
        )
        for name, x, t in rows:
            if x is not None:
                key = name.split(" ")[0] if "mm" in name else name
                worst[key] = max(worst.get(key, 0.0), abs(x - t) / abs(t))
    progress.finish(detail="done")
    lines.append("worst |error|: " + "  ".join(f"{k} {100 * v:.2f}%" for k, v in worst.items()))
    return lines, worst


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", choices=["table1", "hydraulic"], default="hydraulic")
    p.add_argument("--mass", choices=sorted(TABLE1_COEFFICIENTS), default="15kg")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument(
        "--noise-bar",
        type=float,
        default=0.2,
        help="pressure transducer noise (standard deviation), the sim's default",
    )


def run(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        print(f"--seeds {args.seeds}: must be >= 1", file=sys.stderr)
        return 2
    if not args.noise_bar >= 0.0:
        print(f"--noise-bar {args.noise_bar}: must be >= 0", file=sys.stderr)
        return 2
    lines, _ = sweep(args.plant, args.mass, args.seeds, args.noise_bar)
    for line in lines:
        print(line)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hydrod bench identify", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))
