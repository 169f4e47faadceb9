"""What a missed sample does to tracking: the valve null for that cycle, or the command held.

In-process and deterministic (no board process, no clock): a shipped config's controller and
plant, the loop's rules for a cycle without a SAMPLE (the controller is not called; the valve
gets `safety.missed_sample_command`: null, or the previous command), and misses drawn at
random: isolated ones with probability p per cycle, or bursts of n in a row. The plant runs on
through every missed cycle, as a rig's does. Prints the RMS tracking error e = x - y over the
second half of the run and the largest |e|, per seed, for both policies. Not modelled: the
DAC's quantisation and the safety checks (the controller saturates at its own w_max).

    python bench/missed_samples.py [--config configs/sim-15kg.yaml] [--seconds 300]
"""

from __future__ import annotations

import argparse
import math
import random
from pathlib import Path
from typing import Any

from hydrod.config import HydrodConfig, load_config
from hydrod.daemon import build_control

# (probability per cycle, burst length); bursts of 2: 3 in a row is MISSED_SAMPLES at the
# default safety.missed_sample_budget, which this in-process loop does not model.
CASES = ((0.0, 1), (0.01, 1), (0.05, 1), (0.02, 2))
SEEDS = (1, 2, 3)


def run(
    cfg: HydrodConfig, plant: Any, n: int, p_miss: float, burst: int, command: str, seed: int
) -> tuple[float, float]:
    board = cfg.link.board  # type: ignore[union-attr]
    built = build_control(cfg)
    controller, reference = built.controller, built.reference
    quantum_mm = cfg.calibration.encoder_mm_per_count
    rng = random.Random(seed)
    state = plant.initial_state(board.y0_mm)
    y0 = round(plant.outputs(state).y_mm / quantum_mm) * quantum_mm
    controller.reset(y0)
    e_index = controller.telemetry_fields.index("e_mm")
    w, left, errors = 0.0, 0, []
    for k in range(n):
        if k > 0:
            state = plant.step(state, w, cfg.period_s)  # the command of cycle k-1, held
        if left == 0 and k > 10 and rng.random() < p_miss:
            left = burst
        if left:
            left -= 1
            if command == "null":
                w = 0.0
            continue
        y = round(plant.outputs(state).y_mm / quantum_mm) * quantum_mm
        w = controller.step(y0 + reference(k), y)
        errors.append(controller.telemetry()[e_index])
    second = errors[len(errors) // 2 :]
    return math.sqrt(math.fsum(e * e for e in second) / len(second)), max(map(abs, errors))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=Path("configs/sim-15kg.yaml"))
    ap.add_argument("--seconds", type=float, default=300.0)
    args = ap.parse_args()
    cfg = load_config(args.config)
    if cfg.link.kind != "sim":
        raise SystemExit(f"{args.config}: link.kind is {cfg.link.kind!r}; this needs a sim config")
    plant = cfg.link.board.plant.build()  # type: ignore[union-attr]
    n = round(args.seconds / cfg.period_s)
    print(
        f"{args.config} ({cfg.link.board.plant.name} plant, "  # type: ignore[union-attr]
        f"mode {cfg.controller.mode}), {n} cycles of {cfg.period_s} s, seeds {SEEDS}"
    )
    print("misses                   command   RMS e 2nd half (mm)        max |e| (mm)")
    for p_miss, burst in CASES:
        label = f"p {p_miss:.2f}, bursts of {burst}"
        for command in ("null", "hold"):
            res = [run(cfg, plant, n, p_miss, burst, command, s) for s in SEEDS]
            rms = "  ".join(f"{r:.4f}" for r, _ in res)
            peak = "  ".join(f"{m:6.2f}" for _, m in res)
            print(f"{label:<24} {command:<8}  {rms:<25}  {peak}")


if __name__ == "__main__":
    main()
