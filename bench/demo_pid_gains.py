"""The PID gains of `hydrod demo --mode pid`: the Fig. 10 bench's tuning, stored as data.

For each demo mass this runs `hydrod.paper.fig10.tune_pid` (Nelder–Mead on the RMS of
e = x − y over the bench's 40 s tuning run of the Table 1 plant, log-gains, three starts; see
hydrod/paper/fig10.py) and prints the gains, the tuning run's RMS and the evaluations. With
`--write` it stores them in hydrod/data/demo_pid_gains.json, which the demo reads (tuning at
each demo start would add ~2 s to a 20 s demo); tests/unit/daemon/test_demo.py re-tunes and
checks the file still holds what the bench finds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from hydrod.commands.demo import DEMO_MASSES, PID_GAINS_PATH, PID_TUNE_DURATION_S
from hydrod.paper.fig10 import tune_pid


def tuned() -> dict[str, Any]:
    out: dict[str, Any] = {
        "about": "PID gains of `hydrod demo --mode pid`: hydrod.paper.fig10.tune_pid(mass, "
        f"{PID_TUNE_DURATION_S:g}) (the Fig. 10 bench's Nelder-Mead tuning on the "
        "Table 1 plant); regenerate with `python bench/demo_pid_gains.py --write`",
        "tune_duration_s": PID_TUNE_DURATION_S,
    }
    for mass in DEMO_MASSES:
        gains, cost, evaluations = tune_pid(mass, PID_TUNE_DURATION_S)
        out[mass] = {
            "kp_v_per_mm": gains.kp_v_per_mm,
            "ki_v_per_mm_s": gains.ki_v_per_mm_s,
            "kd_v_s_per_mm": gains.kd_v_s_per_mm,
            "tf_s": gains.tf_s,
            "tuning_rms_mm": cost,
            "evaluations": evaluations,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--write", action="store_true", help=f"store the gains in {PID_GAINS_PATH}")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    data = tuned()
    for mass in DEMO_MASSES:
        g = data[mass]
        print(
            f"{mass}: kp {g['kp_v_per_mm']:.6g} V/mm, ki {g['ki_v_per_mm_s']:.6g} V/(mm s), "
            f"kd {g['kd_v_s_per_mm']:.6g} V s/mm, tf {g['tf_s']:.6g} s; tuning-run RMS "
            f"{g['tuning_rms_mm']:.4f} mm after {g['evaluations']} evaluations"
        )
    print(f"tuning took {time.perf_counter() - t0:.1f} s")
    if args.write:
        Path(PID_GAINS_PATH).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        print(f"written to {PID_GAINS_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
