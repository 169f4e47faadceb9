"""`hydrod serve` for an hour of IDLE and HOLDING and through 1000 experiment starts and stops:
does it leak memory or file descriptors? (issue 14: RSS growth <= 5 MB, no fd leaked.)

The service runs as its own process against the lockstep table1 board at `--time-scale`
(plant time; 50x: one hour in ~72 s of loop time), driven over its socket like an operator:

1. warm-up: arm, one experiment started and stopped, disarm (every code path imported once);
   the baseline is taken after it;
2. `--hours` of plant time, half IDLE, half HOLDING;
3. `--starts` experiments, each started, run for a few cycles and stopped (each its own MCAP
   file, opened and closed);
4. a short settle (the background closes finish).

After each phase it prints the process's RSS (VmRSS), its open file descriptors (/proc/PID/fd),
its threads, the cycles run and the samples missed.

    python bench/service_soak.py [--hours 1] [--starts 1000] [--time-scale 50]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from hydrod.service.client import CtlClient, CtlError


def proc_figures(pid: int) -> dict[str, float]:
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return {
        "rss_mb": int(fields["VmRSS"].split()[0]) / 1024,
        "threads": float(fields["Threads"]),
        "fds": float(len(os.listdir(f"/proc/{pid}/fd"))),
    }


def config(tmp: Path, time_scale: float, gc_freeze: bool = True) -> Path:
    data: dict[str, Any] = {
        "link": {
            "kind": "sim",
            "transport": "serial",
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1", "mass": "15kg"},
                "y0_mm": 100.0,
            },
        },
        "period_s": 0.1,
        "time_scale": time_scale,
        "controller": {"mode": "both", "initial_relative_error": 0.0},
        "reference": {"kind": "square", "amplitude_mm": 5.0, "period_s": 4.0},
        # A soak, not a timing bench: count misses instead of faulting on a few in a row.
        "safety": {"missed_sample_budget": 1000},
        "logging": {
            "directory": str(tmp / "runs"),
            "json_logs": True,
            "status_line": False,
            "level": "warning",
        },
        "service": {"socket": str(tmp / "hydrod.sock")},
        "scheduling": {"gc_freeze": gc_freeze},
        # Started and stopped 1000 times: r = where it was held (no drift over the starts).
        "experiments": {
            "churn": {"reference": {"kind": "step", "initial_mm": 0.0, "final_mm": 0.0}}
        },
    }
    path = tmp / "soak.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


class Operator:
    def __init__(self, socket_path: Path) -> None:
        self.client = CtlClient(socket_path, timeout_s=30)

    def ok(self, cmd: str, **args: Any) -> dict[str, Any]:
        answer = self.client.request({"cmd": cmd, **args})
        if not answer["ok"]:
            raise SystemExit(f"{cmd}: {answer}")
        return answer

    def status(self) -> dict[str, Any]:
        return self.client.request({"cmd": "status"})["status"]  # type: ignore[no-any-return]

    def until_cycle(self, cycle: int) -> dict[str, Any]:
        st = self.status()
        while st["cycle"] < cycle:
            time.sleep(min(0.5, max(0.002, (cycle - st["cycle"]) * 0.001)))
            st = self.status()
        return st


def wait_socket(path: Path, proc: subprocess.Popen[bytes], timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"hydrod serve exited ({proc.returncode})")
        try:
            with CtlClient(path, 2) as c:
                if c.request({"cmd": "status"})["state"] == "IDLE":
                    return
        except CtlError:
            pass
        time.sleep(0.1)
    raise SystemExit("hydrod serve did not come up IDLE")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--hours", type=float, default=1.0, help="plant time IDLE + HOLDING")
    ap.add_argument("--starts", type=int, default=1000)
    ap.add_argument("--time-scale", type=float, default=50.0)
    ap.add_argument(
        "--no-gc-freeze", action="store_true", help="scheduling.gc_freeze: false (for comparison)"
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="hydrod-soak-") as d:
        tmp = Path(d)
        cfg = config(tmp, args.time_scale, not args.no_gc_freeze)
        sock = tmp / "hydrod.sock"
        proc = subprocess.Popen(
            [sys.executable, "-m", "hydrod", "serve", "--config", str(cfg)],
            stderr=subprocess.DEVNULL,
        )
        try:
            rows = soak(proc, sock, args)
        finally:
            proc.terminate()
            code = proc.wait(60)
        files = len(list((tmp / "runs").glob("churn-*.mcap")))
    print(f"\n{'after':<34}{'RSS MB':>8}{'fds':>6}{'threads':>9}{'cycles':>9}{'missed':>8}")
    for name, r in rows:
        print(
            f"{name:<34}{r['rss_mb']:>8.1f}{r['fds']:>6.0f}{r['threads']:>9.0f}"
            f"{r['cycle']:>9.0f}{r['missed']:>8.0f}"
        )
    base = rows[0][1]
    end = rows[-1][1]
    print(
        f"\nRSS growth from the baseline: {end['rss_mb'] - base['rss_mb']:+.2f} MB "
        f"(after the hours {rows[1][1]['rss_mb'] - base['rss_mb']:+.2f} MB; target <= 5 MB);"
        f" fds {base['fds']:.0f} -> {end['fds']:.0f} (no leak: equal); experiment files "
        f"written {files}; exit status {code}"
    )


def soak(
    proc: subprocess.Popen[bytes], sock: Path, args: argparse.Namespace
) -> list[tuple[str, dict[str, float]]]:
    wait_socket(sock, proc)
    op = Operator(sock)
    rows: list[tuple[str, dict[str, float]]] = []

    def measure(name: str) -> None:
        st = op.status()
        rows.append(
            (name, {**proc_figures(proc.pid), "cycle": st["cycle"], "missed": st["missed"]})
        )
        print(f"  {name}: {rows[-1][1]}", flush=True)

    op.ok("arm")
    op.ok("start", experiment="default")
    op.until_cycle(op.status()["cycle"] + 20)
    op.ok("stop")
    op.ok("disarm")
    time.sleep(1.0)
    measure("warm-up (baseline)")
    half = round(args.hours * 3600 / 0.1 / 2)
    k = op.status()["cycle"]
    op.until_cycle(k + half)
    op.ok("arm")
    op.until_cycle(k + 2 * half)
    measure(f"{args.hours:g} h plant time IDLE+HOLDING")
    t0 = time.monotonic()
    for i in range(args.starts):
        op.ok("start", experiment="churn")
        op.until_cycle(op.status()["cycle"] + 3)
        op.ok("stop")
        if (i + 1) % 200 == 0:
            print(f"  {i + 1} starts/stops ({time.monotonic() - t0:.0f} s)", flush=True)
    measure(f"{args.starts} experiment starts/stops")
    time.sleep(3.0)
    measure("a 3 s settle")
    op.client.close()
    return rows


if __name__ == "__main__":
    main()
