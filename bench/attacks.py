"""Attacks and faults on the rig's bus: what detects each, how fast, and when the valve is null.

Runs the adversarial HIL scenarios of tests/hil/adversary.py (the test suite's attacker process,
listener and verdicts, tests/hil/test_adversarial.py) N times each, against `hydrod run` and a
virtual board at the rig's period (10 Hz, realtime board by default), all separate processes
on a private udp_multicast ff11:: group, and prints the table for README's safety section and
docs/safety.md: per scenario, what detected it (the daemon's latched reason, over the runs),
the detection latency (attack frame sent -> the detecting cycle's null command sent; in
control periods and in ms, median / max), when the daemon's null was on the bus, how long the
board held a foreign command (a copied session only), and how many runs passed every check of
the verdict.

Context for the ms figures: "link RTT" is the median SYNC -> SAMPLE time the daemon logged in
the same runs (the bare link's round trip on this machine, this day); a same-cycle detection
costs a few of those, a next-cycle one a period more.

    python bench/attacks.py [--runs 5] [--timing realtime|lockstep] [--only NAME,...]
                            [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "hil"))  # the suite's harness, attacker, scenarios

from adversary import SCENARIOS, Outcome, Scenario, arena_at, median_max  # noqa: E402


def _fmt(mm: tuple[float, float] | None, unit: str, digits: int = 0) -> str:
    if mm is None:
        return "–"
    med, top = mm
    return f"{med:.{digits}f} / {top:.{digits}f}{unit}"


def run_all(scenarios: list[Scenario], runs: int, timing: str) -> dict[str, list[dict[str, Any]]]:
    results: dict[str, list[dict[str, Any]]] = {s.name: [] for s in scenarios}
    with arena_at(Path(tempfile.mkdtemp(prefix="bench-attacks-")), timing=timing) as arena:
        for i in range(runs):
            for sc in scenarios:
                t0 = time.monotonic()
                o: Outcome = arena.run(sc)
                row = o.row()
                try:
                    o.verdict()
                    row["verdict"] = None
                except AssertionError as exc:
                    row["verdict"] = str(exc).splitlines()[0][:300]
                row["wall_s"] = round(time.monotonic() - t0, 1)
                results[sc.name].append(row)
                print(
                    f"run {i + 1}/{runs} {o.summary()} "
                    f"[{'ok' if row['verdict'] is None else 'FAILED: ' + row['verdict']}]",
                    flush=True,
                )
    return results


def table(scenarios: list[Scenario], results: dict[str, list[dict[str, Any]]]) -> str:
    lines = [
        "| attack or fault | what detects it | detected as | within (periods, median / max) "
        "| within (ms, median / max) | valve null on the bus (ms after the attack) "
        "| verdict |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for sc in scenarios:
        rows = results[sc.name]
        n = len(rows)
        seen = Counter(r["detected_as"] for r in rows)
        detected = ", ".join(
            f"{k} ({v}/{n})" if len(seen) > 1 or v != n else k for k, v in seen.most_common()
        )
        periods = _fmt(median_max([r["periods"] for r in rows]), "")
        ms = _fmt(median_max([r["detection_ms"] for r in rows]), "", 1)
        null = _fmt(median_max([r["valve_null_ms"] for r in rows]), "", 1)
        extra = []
        exposure = median_max([r["foreign_exposure_ms"] for r in rows])
        if exposure is not None:
            extra.append(f"the board held the foreign +10 V for {_fmt(exposure, ' ms', 1)}")
        refusal = median_max([r["refusal_ms"] for r in rows])
        if refusal is not None:
            extra.append(f"the board answered the second HELLO in {_fmt(refusal, ' ms', 1)}")
        codes = Counter(r["second_exit_code"] for r in rows if r["second_exit_code"] is not None)
        if codes:
            extra.append(
                "second hydrod exit " + ", ".join(f"{c} ({k}/{n})" for c, k in codes.items())
            )
        floods = [r["flood"] for r in rows if r["flood"]]
        if floods:
            total = median_max([sum(f.values()) for f in floods])
            host = median_max([r["daemon_link_errors"] for r in rows])
            board = median_max([r["board_link_errors"] for r in rows])
            extra.append(
                f"{_fmt(total, '')} frames sent; bad ones counted by hydrod "
                f"{_fmt(host, '')}, by the board {_fmt(board, '')}"
            )
        if extra:
            null = f"{null} ({'; '.join(extra)})"
        ok = sum(1 for r in rows if r["verdict"] is None)
        verdict = f"{ok}/{n} pass" + (
            "" if ok == n else f": {next(r['verdict'] for r in rows if r['verdict'])}"
        )
        lines.append(
            f"| {sc.label} | {sc.detector} | {detected} | {periods} | {ms} | {null} | {verdict} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs per scenario (default 5)")
    ap.add_argument(
        "--timing",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="the virtual board's timing (default realtime: the rig's)",
    )
    ap.add_argument("--only", default="", help="comma-separated scenario names")
    ap.add_argument("--json", type=Path, help="write the per-run rows here")
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n]
    unknown = sorted(set(names) - {s.name for s in SCENARIOS})
    if unknown:
        ap.error(
            f"--only: unknown scenario(s) {', '.join(unknown)}; known: "
            f"{', '.join(s.name for s in SCENARIOS)}"
        )
    scenarios = [s for s in SCENARIOS if not names or s.name in names]
    started = time.strftime("%Y-%m-%d %H:%M")
    t0 = time.monotonic()
    results = run_all(scenarios, args.runs, args.timing)
    rtt = median_max([r["sync_to_sample_median_us"] for rows in results.values() for r in rows])
    print()
    print(
        f"{started}, {platform.node()} ({os.cpu_count()} CPUs, {platform.platform()}), "
        f"python {platform.python_version()}; {args.runs} runs per scenario, {args.timing} "
        f"board at 10 Hz; link RTT (SYNC -> SAMPLE, median of the runs' medians / max) "
        f"{_fmt(rtt, ' us')}; {time.monotonic() - t0:.0f} s"
    )
    print()
    print(table(scenarios, results))
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {"started": started, "runs": args.runs, "timing": args.timing, "results": results},
                indent=1,
            ),
            encoding="utf-8",
        )


if __name__ == "__main__":
    main()
