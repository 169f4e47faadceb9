"""SYNC -> SAMPLE reply time of the virtual board process, per transport and plant.

Starts `python -m sim_target` on a udp_multicast group (ff11::) and on a pty, arms it, runs
SYNC / SAMPLE / VALVE_CMD cycles at 10 Hz in real time and prints

* the host-side round trip (SYNC sent -> SAMPLE decoded, this process's python-can or pty
  stack included: an upper bound of what the board needs), and
* the board-side reply time (SYNC decoded -> SAMPLE written), which the board process
  measures itself, against PROTOCOL.md's SYNC_REPLY_MAX_US.

Usage: python bench/sim_reply.py [--cycles N] [--period-s 0.1]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path
from typing import Any

import yaml

from firmware_protocol import (
    PROTOCOL_VERSION,
    SYNC_REPLY_MAX_US,
    CanLink,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Hello,
    Identify,
    Link,
    Sample,
    SerialLink,
    Sync,
    ValveCmd,
)
from firmware_protocol.udp_multicast import open_bus
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port
from sim_target.control import query_status
from sim_target.ptyport import PtyMasterPort


def _wait_ready(proc: subprocess.Popen[str]) -> None:
    assert proc.stderr is not None
    for line in proc.stderr:
        if '"board_ready"' in line:
            return
    raise SystemExit(f"board did not start (exit {proc.wait()})")


def _recv(link: Link, want: type, timeout_s: float = 5.0) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = link.recv(0.1)
        if isinstance(msg, want):
            return msg
    raise SystemExit(f"no {want.__name__} from the board")


def run_one(transport: str, plant: str, cycles: int, period_s: float) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="sim-reply-"))
    ctl = str(tmp / "ctl.sock")
    master = slave = -1
    if transport == "udp_multicast":
        # A distinct port, not only a group: python-can binds the wildcard address, so on
        # Linux every socket on a port hears every joined group's traffic.
        group, port = private_multicast_group(), private_udp_port()
        tcfg: dict[str, Any] = {
            "kind": "can",
            "interface": "udp_multicast",
            "channel": group,
            "bus_kwargs": {"port": port},
        }
    else:
        master, slave = os.openpty()
        tty.setraw(slave)
        tcfg = {"kind": "serial", "port": os.ttyname(slave), "baud": 115200}
    cfg = {
        "transport": tcfg,
        "plant": {"name": plant, "mass": "15kg"},
        "y0_mm": 50.0,
        "control_socket": ctl,
    }
    (tmp / "sim.yaml").write_text(yaml.safe_dump(cfg))
    prof = os.environ.get("SIM_REPLY_PROFILE")
    pre = ["-m", "cProfile", "-o", f"{prof}-{transport}-{plant}.prof"] if prof else []
    proc = subprocess.Popen(
        [sys.executable, *pre, "-m", "sim_target", "--config", str(tmp / "sim.yaml")],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_ready(proc)
        link: Link
        if transport == "udp_multicast":
            bus = open_bus("udp_multicast", group, port=port)
            link = CanLink(bus, 1, role="host")
        else:
            link = SerialLink(PtyMasterPort(master), role="host")
        session = 1
        link.send(Hello(PROTOCOL_VERSION, session))
        _recv(link, Identify)
        link.send(CommandMsg(Command.ARM, session))
        ack = _recv(link, CommandAck)
        if ack.result != CommandResult.OK:
            raise SystemExit(f"ARM refused: {ack}")
        rtt_us: list[float] = []
        next_t = time.perf_counter()
        for k in range(cycles):
            next_t += period_s
            t0 = time.perf_counter()
            link.send(Sync(k % 256, session))
            while True:
                s = _recv(link, Sample)
                if s.seq == k % 256:
                    break
            rtt_us.append((time.perf_counter() - t0) * 1e6)
            # A P controller between 40 and 60 mm keeps the rod off the end limits.
            target_mm = 40.0 if (k // 30) % 2 == 0 else 60.0
            dac = round(100.0 * (target_mm - s.encoder_count * 0.001))
            link.send(ValveCmd(k % 256, max(-2047, min(2047, dac)), session))
            time.sleep(max(0.0, next_t - time.perf_counter()))
        status = query_status(ctl)
        link.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        if slave >= 0:
            os.close(slave)
    rtt_us.sort()
    return {
        "transport": transport,
        "plant": plant,
        "cycles": cycles,
        "rtt_median_us": statistics.median(rtt_us),
        "rtt_p99_us": rtt_us[int(0.99 * (len(rtt_us) - 1))],
        "rtt_max_us": rtt_us[-1],
        "board_reply_mean_us": status["sync_reply_us_mean"],
        "board_reply_median_us": status["sync_reply_us_median"],
        "board_reply_max_us": status["sync_reply_us_max"],
        "state": status["state"],
        "fault": status["fault"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--period-s", type=float, default=0.1)
    parser.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    args = parser.parse_args()
    rows = [
        run_one(t, p, args.cycles, args.period_s)
        for t in ("udp_multicast", "pty")
        for p in ("table1", "hydraulic")
    ]
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    print(
        f"SYNC reply, {args.cycles} cycles at {1 / args.period_s:g} Hz "
        f"(limit SYNC_REPLY_MAX_US = {SYNC_REPLY_MAX_US} us)"
    )
    print(
        f"{'transport':<14}{'plant':<10}{'rtt med':>10}{'rtt p99':>10}{'rtt max':>10}"
        f"{'board med':>11}{'board mean':>12}{'board max':>11}  state"
    )
    for r in rows:
        print(
            f"{r['transport']:<14}{r['plant']:<10}{r['rtt_median_us']:>8.0f}us"
            f"{r['rtt_p99_us']:>8.0f}us{r['rtt_max_us']:>8.0f}us"
            f"{r['board_reply_median_us']:>9.0f}us{r['board_reply_mean_us']:>10.0f}us"
            f"{r['board_reply_max_us']:>9d}us  {r['state']} {r['fault']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
