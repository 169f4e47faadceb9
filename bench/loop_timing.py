"""Loop timing of the whole daemon against the virtual board process.

Scenarios: 10 Hz and 1 kHz, lockstep table1 15 kg plant over a pty, each with and without a
busy process (a spinning child) on the other core. The daemon is pinned to the last CPU with
SCHED_FIFO 80, mlockall, a short final busy-wait and, at 10 Hz, a PM QoS CPU latency of 0 us
(each degrading with a warning where not permitted); the board process (SCHED_FIFO 70,
standing in for a DSP with its own hardware) and the busy process (SCHED_OTHER) share the
other CPU.

Prints, per scenario: wake-up lateness median / p99 / max, SYNC->command p99, missed and
skipped cycles, the logger's cost per sample (the loop's log_sample call, which enqueues, as
timed by the loop in the run; the writer thread's CPU per sample from the run, with and
without its file set-up and close) and
the log size per hour extrapolated from the run (chunks scaled to an hour, the file's fixed
header/schemas/metadata/summary counted once, as in an hour-long rotated file).

Targets (issue 5): 10 Hz p99 lateness <= 100 us, max <= 2 ms; 1 kHz <= 0.1 % missed cycles;
SYNC->command p99 <= 1 ms; logging <= 50 us per sample and <= 10 MB per hour.

    python bench/loop_timing.py [--seconds-10hz 30] [--seconds-1khz 20] [--rates 10,1000]
                                [--board-cpu other|daemon]

Service scenario (`--service`, issue 14): `hydrod serve` in this process (the 10 Hz
scenario's placement and real-time settings), RUNNING an experiment, for `--seconds-service`
each: once with nobody asking, once with a client process polling `status` at 20 Hz (a
fresh connection per request, as `hydrod ctl status` makes it), then the bare 10 Hz link of
bench/platform_floor.py (same placement, PM QoS 0) in the same run. Prints the lateness of
each (the experiment's samples), the ratio of the p99s with and without the poller (target
<= 1.2), each p99 over the bare link's, and the poller's round trips (target p99 <= 5 ms).

    python bench/loop_timing.py --service [--seconds-service 60] [--repeat 1]

Live-view scenario (`--live`, issue 13): the 10 Hz scenario, alternating runs with the live
view off and with it on (`live.enabled`, a `hydrod live` process, and a Foxglove WebSocket
client that is not ours, tests/js/live-client.mjs, subscribed to the sample channel; needs
node and `npm ci` in tests/js), then the bare 10 Hz link in the same run. Prints lateness and
SYNC->command p99 of each, the ratios on / off per pair (target: the live view costs the loop
nothing measurable), each over the bare link, and what the client received.

    python bench/loop_timing.py --live [--seconds-10hz 30] [--repeat 1]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hydrod.config import HydrodConfig, parse_config
from hydrod.daemon import run_daemon
from hydrod.logs.read import read_run


def busy_spin(cpu: int) -> None:
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # an ordinary busy process
    os.sched_setaffinity(0, [cpu])
    while True:
        pass


def scenario_config(
    rate_hz: int, seconds: float, log_dir: Path, daemon_cpu: int, live_socket: Path | None = None
) -> HydrodConfig:
    period = 1.0 / rate_hz
    plant: dict[str, Any] = {"name": "table1", "mass": "15kg"}
    if rate_hz != 10:
        plant["sample_period_s"] = period  # a timing bench: the same plant, sampled faster
    return parse_config(
        {
            "link": {
                "kind": "sim",
                "transport": "serial",
                "board": {
                    "timing": "lockstep",
                    "plant": plant,
                    "y0_mm": 100.0,
                    "transducers": {"a": {"noise_bar": 0.2}, "b": {"noise_bar": 0.2}},
                },
                # The board's own reply time dominates at 1 kHz: wait up to 80 % of a period.
                "sample_timeout_s": min(period * 0.8, 0.02),
            },
            "period_s": period,
            "duration_s": seconds,
            "controller": {"mode": "both"},
            "reference": {"kind": "square", "amplitude_mm": 5.0, "period_s": 4.0},
            # A timing bench: count misses instead of stopping at the first few, and the table1
            # plant sampled at 1 kHz moves 100x more per second than a real one (no glitch check).
            "safety": {
                "missed_sample_budget": 1000,
                "overrun_budget": 1000,
                "max_speed_mm_s": 1e6,
                "position_min_mm": 1.0,
                "position_max_mm": 199.0,
            },
            "logging": {
                "directory": str(log_dir),
                "status_line": False,
                "json_logs": True,
                "level": "error",
            },
            # PM QoS 0 at 10 Hz: an idle CPU's wake-up (~100-300 us here) is the lateness p99.
            # Not at 1 kHz: the polling idle CPUs make the VM look fully busy to its host, which
            # then throttles it for 1-7 ms of every 100 ms (bench/platform_floor.py shows it).
            "scheduling": {
                "fifo_priority": 80,
                "cpu_affinity": [daemon_cpu],
                "mlockall": True,
                "cpu_dma_latency_us": 0 if rate_hz == 10 else None,
                "busy_wait_s": min(0.0002, period / 10),
            },
            "live": (
                {"enabled": True, "socket": str(live_socket)}
                if live_socket is not None
                else {"enabled": False}
            ),
        },
        f"bench {rate_hz} Hz",
    )


def run_scenario(
    rate_hz: int,
    seconds: float,
    busy: bool,
    board_cpu: str = "other",
    live_socket: Path | None = None,
) -> dict[str, float]:
    from log_cost import file_bytes_split  # bench/ is on sys.path when run as a script

    cpus = sorted(os.sched_getaffinity(0))
    daemon_cpu, other_cpu = cpus[-1], cpus[0]
    spinner = None
    if busy:
        spinner = mp.get_context("fork").Process(target=busy_spin, args=(other_cpu,), daemon=True)
        spinner.start()
    try:
        # The board process inherits this process's CPU and SCHED_FIFO (it stands in for a
        # DSP with its own hardware); run_daemon then moves the daemon to its own CPU.
        # --board-cpu daemon puts the board beside the daemon instead, away from the busy
        # process: what is left of the SYNC->command tail is then not the board's contention.
        os.sched_setaffinity(0, [daemon_cpu if board_cpu == "daemon" else other_cpu])
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
        except PermissionError:
            print("  (not permitted: the board process runs SCHED_OTHER)")
        with tempfile.TemporaryDirectory(prefix="hydrod-bench-") as tmp:
            cfg = scenario_config(rate_hz, seconds, Path(tmp), daemon_cpu, live_socket)
            outcome = run_daemon(cfg, source="bench")
            run = read_run(outcome.log_paths)
            growing, once = file_bytes_split(outcome.log_paths)
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.join()
        # run_daemon applied SCHED_FIFO/affinity to this process: undo for the next scenario.
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, cpus)
    late = run.field("lateness_us")
    s2c = run.field("sync_to_cmd_us")
    s2s = run.field("sync_to_sample_us")
    comp = run.field("compute_us")
    assert late is not None and s2c is not None and s2s is not None and comp is not None
    assert outcome.result is not None
    res = outcome.result
    planned = res.cycles  # every deadline, including skipped ones
    missed = res.missed + res.skipped
    return {
        "rate_hz": rate_hz,
        "busy": float(busy),
        "cycles": float(planned),
        "exit": float(outcome.exit_code),
        "late_med": float(np.median(late)),
        "late_p99": float(np.percentile(late, 99)),
        "late_max": float(np.max(late)),
        "s2c_p99": float(np.nanpercentile(s2c, 99)),
        "s2s_p99": float(np.nanpercentile(s2s, 99)),
        "host_p99": float(np.nanpercentile(s2c - s2s, 99)),
        # sample -> controller output: shows how much slower than warm the cycle's code runs
        "compute_med": float(np.nanmedian(comp)),
        "missed": float(res.missed),
        "skipped": float(res.skipped),
        "missed_pct": 100.0 * missed / planned if planned else math.nan,
        "writer_us": (outcome.log_writer_cpu_s or math.nan) / max(run.n_samples, 1) * 1e6,
        # per sample in a long run: between the first and last flush (no file set-up/close)
        "writer_steady_us": (outcome.log_writer_steady_s or math.nan) * 1e6,
        # the loop's log_sample call, timed by the loop itself (mean over the run)
        "log_call_us": res.timing.get("log_call_mean_us", math.nan),
        # An hour-long file: the growing part (chunks) scaled, the fixed part once.
        "mb_per_h": (growing / seconds * 3600 + once) / 1e6,
    }


def service_config(
    seconds: float, log_dir: Path, daemon_cpu: int, socket_path: Path
) -> HydrodConfig:
    """The 10 Hz scenario as a service: the default experiment runs until stopped."""
    cfg = scenario_config(10, seconds, log_dir, daemon_cpu)
    service = cfg.service.model_copy(update={"socket": socket_path})
    return cfg.model_copy(update={"duration_s": None, "service": service})


def _operator(socket_path: str, seconds: float, poll_hz: float | None, out: Any) -> None:
    """The other process: arm, start, then poll status (or not) for `seconds`, then SIGTERM
    the service; sends the poll round trips (s) back through `out`."""
    import signal
    import time as _time

    from hydrod.service.client import CtlError, call

    deadline = _time.monotonic() + 120
    while True:
        try:
            if call(socket_path, {"cmd": "status"})["state"] == "IDLE":
                break
        except CtlError:
            pass
        if _time.monotonic() > deadline:
            out.send([])
            return
        _time.sleep(0.05)
    call(socket_path, {"cmd": "arm"})
    _time.sleep(1.0)
    call(socket_path, {"cmd": "start", "experiment": "default"})
    rtts: list[float] = []
    end = _time.monotonic() + seconds
    if poll_hz is None:
        _time.sleep(seconds)
    else:
        nxt = _time.monotonic()
        while _time.monotonic() < end:
            t0 = _time.perf_counter()
            answer = call(socket_path, {"cmd": "status"})
            rtts.append(_time.perf_counter() - t0)
            assert answer["state"] == "RUNNING", answer
            nxt += 1.0 / poll_hz
            _time.sleep(max(0.0, nxt - _time.monotonic()))
    out.send(rtts)
    os.kill(os.getppid(), signal.SIGTERM)


def run_service_scenario(seconds: float, poll_hz: float | None) -> dict[str, float]:
    from hydrod.logs.read import read_run as _read
    from hydrod.service.run import run_service

    cpus = sorted(os.sched_getaffinity(0))
    daemon_cpu, other_cpu = cpus[-1], cpus[0]
    with tempfile.TemporaryDirectory(prefix="hydrod-bench-svc-") as tmp:
        sock = Path(tmp) / "hydrod.sock"
        ctx = mp.get_context("fork")
        recv, send = ctx.Pipe(duplex=False)
        # Forked before the placement below: an ordinary process on any CPU, as a client is.
        client = ctx.Process(target=_operator, args=(str(sock), seconds, poll_hz, send))
        client.start()
        try:
            os.sched_setaffinity(0, [other_cpu])
            with contextlib.suppress(PermissionError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
            cfg = service_config(seconds, Path(tmp) / "runs", daemon_cpu, sock)
            code = run_service(cfg, source="bench")
        finally:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            os.sched_setaffinity(0, cpus)
            rtts = recv.recv() if recv.poll(30) else []
            client.join(30)
        files = sorted((Path(tmp) / "runs").glob("default-*.mcap"))
        run = _read(files)
    late, s2c, comp = (run.field(n) for n in ("lateness_us", "sync_to_cmd_us", "compute_us"))
    assert late is not None and s2c is not None and comp is not None and code == 0
    out = {
        "late_med": float(np.median(late)),
        "late_p99": float(np.percentile(late, 99)),
        "late_max": float(np.max(late)),
        "cycles": float(late.size),
        "s2c_p99": float(np.nanpercentile(s2c, 99)),
        "compute_med": float(np.nanmedian(comp)),
        "missed": float(np.nansum(run.field("missed"))),  # type: ignore[arg-type]
        "polls": float(len(rtts)),
    }
    if rtts:
        r = np.asarray(rtts) * 1e3
        out.update(
            rtt_med_ms=float(np.median(r)),
            rtt_p99_ms=float(np.percentile(r, 99)),
            rtt_max_ms=float(r.max()),
        )
    return out


def print_pairs_table(
    rows: list[tuple[str, dict[str, float]]], bare: dict[str, float], width: int
) -> None:
    """The --service / --live table: each run and the bare link, p99s also over the bare's."""
    print(
        f"\n{'scenario':<{width}}{'cycles':>8}{'late med':>10}{'p99':>9}{'max':>9}"
        f"{'missed':>8}{'p99/bare':>10}{'S->C p99':>10}{'S->C/bare':>11}{'comp med':>10}"
    )
    for name, r in [*rows, ("bare 10 Hz link", bare)]:
        comp = r.get("compute_med")
        print(
            f"{name:<{width}}{r['cycles']:>8.0f}{r['late_med']:>10.1f}{r['late_p99']:>9.1f}"
            f"{r['late_max']:>9.1f}{r['missed']:>8.0f}"
            f"{r['late_p99'] / bare['late_p99']:>10.2f}{r['s2c_p99']:>10.1f}"
            f"{r['s2c_p99'] / bare['s2c_p99']:>11.2f}"
            f"{'-' if comp is None else format(comp, '.1f'):>10}"
        )


def service_main(seconds: float, repeat: int = 1) -> None:
    from platform_floor import bare_link

    rows: list[tuple[str, dict[str, float]]] = []
    for i in range(repeat):  # alternating, so a slow phase of the VM hits both alike
        for poll in (None, 20.0):
            what = "status at 20 Hz" if poll else "no client"
            print(
                f"running hydrod serve, RUNNING, {what}, for {seconds:g} s ({i + 1}/{repeat}) ...",
                flush=True,
            )
            rows.append((f"serve, {what}", run_service_scenario(seconds, poll)))
    print(f"running the bare 10 Hz link for {seconds:g} s ...", flush=True)
    bare = bare_link(seconds, 10, qos=True, busy_s=0.0002)
    print_pairs_table(rows, bare, width=26)
    pairs = [(rows[2 * i][1], rows[2 * i + 1][1]) for i in range(repeat)]
    late = [p["late_p99"] / q["late_p99"] for q, p in pairs]
    s2c = [p["s2c_p99"] / q["s2c_p99"] for q, p in pairs]
    comp = [p["compute_med"] / q["compute_med"] for q, p in pairs]
    print(
        f"\npolled / not polled, per pair: lateness p99 {_span(late)} (target <= 1.2), "
        f"S->C p99 {_span(s2c)}, compute median {_span(comp)}"
    )
    print(
        "(us; late = wake-up lateness, S->C = SYNC->VALVE_CMD, comp = SAMPLE->command; "
        "the bare link: the board process and SYNC/read/VALVE_CMD only, same placement, "
        "PM QoS 0 and 200 us final spin)"
    )
    polled = [r for _, r in rows[1::2] if "rtt_p99_ms" in r]
    if polled:
        print(
            "status round trip (fresh connection each, while RUNNING): median "
            + _span([r["rtt_med_ms"] for r in polled])
            + " ms, p99 "
            + _span([r["rtt_p99_ms"] for r in polled])
            + " ms, max "
            + _span([r["rtt_max_ms"] for r in polled])
            + f" ms over {len(polled)} run(s) of "
            f"{polled[0]['polls']:.0f} polls (target p99 <= 5 ms)"
        )


JS_DIR = Path(__file__).resolve().parents[1] / "tests" / "js"


def _start_live_view(tmp: Path) -> tuple[subprocess.Popen[str], subprocess.Popen[str], Path]:
    """`hydrod live` on a free port and the npm FoxgloveClient waiting for /hydrod/sample."""
    sock = tmp / "live.sock"
    server = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "live", "--socket", str(sock), "--port", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert server.stderr is not None
    line = server.stderr.readline()
    if "serving ws://" not in line:
        server.kill()
        raise SystemExit(f"hydrod live did not start: {line.strip()}")
    url = line.split("serving ", 1)[1].split()[0]
    # It subscribes when the daemon's channels are advertised, i.e. in the run's first cycles.
    client = subprocess.Popen(
        ["node", str(JS_DIR / "live-client.mjs"), url, "/hydrod/sample", "3"],
        stdout=subprocess.PIPE,
        text=True,
        cwd=JS_DIR,
    )
    return server, client, sock


def live_main(seconds: float, repeat: int = 1) -> None:
    from platform_floor import bare_link

    if shutil.which("node") is None or not (JS_DIR / "node_modules" / "@foxglove").is_dir():
        raise SystemExit("--live needs node and `npm ci` in tests/js")
    rows: list[tuple[str, dict[str, float]]] = []
    received: list[dict[str, Any]] = []
    for i in range(repeat):  # alternating, so a slow phase of the VM hits both alike
        print(f"running 10 Hz, live view off, for {seconds:g} s ({i + 1}/{repeat}) ...", flush=True)
        rows.append(("10 Hz, live off", run_scenario(10, seconds, False)))
        print(
            f"running 10 Hz, live view on + a client, for {seconds:g} s ({i + 1}/{repeat}) ...",
            flush=True,
        )
        with tempfile.TemporaryDirectory(prefix="hydrod-bench-live-") as tmp:
            server, client, sock = _start_live_view(Path(tmp))
            try:
                rows.append(
                    ("10 Hz, live + client", run_scenario(10, seconds, False, live_socket=sock))
                )
                out, _ = client.communicate(timeout=60)
                lines = out.strip().splitlines()
                if not lines or lines[0] != "subscribed":
                    raise SystemExit(f"the live client never subscribed: {out.strip()!r}")
                received.append(json.loads(lines[-1]))
            finally:
                for proc in (client, server):
                    if proc.poll() is None:
                        proc.terminate()
                        proc.wait(timeout=30)
    print(f"running the bare 10 Hz link for {seconds:g} s ...", flush=True)
    bare = bare_link(seconds, 10, qos=True, busy_s=0.0002)
    print_pairs_table(rows, bare, width=22)
    pairs = [(rows[2 * i][1], rows[2 * i + 1][1]) for i in range(repeat)]
    late = [on["late_p99"] / off["late_p99"] for off, on in pairs]
    s2c = [on["s2c_p99"] / off["s2c_p99"] for off, on in pairs]
    print(
        f"\nlive on + client / live off, per pair: lateness p99 {_span(late)}, "
        f"S->C p99 {_span(s2c)}"
    )
    for (_, on), got in zip(pairs, received, strict=True):
        if not got["messages"]:
            print(
                f"client received nothing of {on['cycles']:.0f} samples ({got['reason']}, "
                f"the topic advertised {got.get('advertised')} time(s))"
            )
            continue
        print(
            f"client received {got['messages']} of {on['cycles']:.0f} samples "
            f"({got['distinct_cycles']} distinct cycles); latency ms p50 "
            f"{got['latency_ms']['p50']:.1f}, p99 {got['latency_ms']['p99']:.1f}, max "
            f"{got['latency_ms']['max']:.1f}"
        )
    print(
        "(us; late = wake-up lateness, S->C = SYNC->VALVE_CMD; the bare link: the board "
        "process and SYNC/read/VALVE_CMD only, same placement, PM QoS 0, 200 us final spin)"
    )


def _span(values: list[float]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:.3g}" if lo == hi else f"{lo:.3g}-{hi:.3g}"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds-10hz", type=float, default=30.0)
    ap.add_argument("--seconds-1khz", type=float, default=20.0)
    ap.add_argument(
        "--rates",
        default="10,1000",
        help="comma-separated loop rates to run, of 10 and 1000 (default: both)",
    )
    ap.add_argument(
        "--board-cpu",
        choices=("other", "daemon"),
        default="other",
        help="where the board process runs: the other CPU, with the busy process "
        "(default), or the daemon's (at 1 kHz it then takes ~40%% of it)",
    )
    ap.add_argument(
        "--service",
        action="store_true",
        help="the hydrod serve scenario instead (see the module docstring)",
    )
    ap.add_argument("--seconds-service", type=float, default=60.0)
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="--service / --live: alternating pairs of runs (without, with)",
    )
    ap.add_argument(
        "--live",
        action="store_true",
        help="the live-view scenario instead (see the module docstring)",
    )
    args = ap.parse_args()
    if args.live:
        live_main(args.seconds_10hz, args.repeat)
        return
    if args.service:
        service_main(args.seconds_service, args.repeat)
        return
    rates = {int(r) for r in args.rates.split(",") if r}
    if not rates or rates - {10, 1000}:
        ap.error(f"--rates: {args.rates!r} must name 10 and/or 1000")
    rows = []
    for rate, seconds in ((10, args.seconds_10hz), (1000, args.seconds_1khz)):
        if rate not in rates:
            continue
        for busy in (False, True):
            print(
                f"running {rate} Hz{' + busy core' if busy else ''} for {seconds:g} s "
                f"(board on the {args.board_cpu} CPU) ...",
                flush=True,
            )
            rows.append(run_scenario(rate, seconds, busy, args.board_cpu))
    hdr = (
        f"{'scenario':<14}{'cycles':>8}{'late med':>10}{'p99':>9}{'max':>9}"
        f"{'S->C p99':>10}{'S->S p99':>10}{'host p99':>10}{'comp med':>9}"
        f"{'missed':>8}{'skipped':>8}{'miss %':>8}{'log call':>9}{'writer':>8}{'steady':>8}"
        f"{'total':>7}{'MB/h':>7}"
    )
    print()
    print(hdr)
    print(
        f"{'':<14}{'':>8}{'us':>10}{'us':>9}{'us':>9}{'us':>10}{'us':>10}{'us':>10}{'us':>9}"
        f"{'':>8}{'':>8}{'':>8}{'us/smp':>9}{'us/smp':>8}{'us/smp':>8}{'us/smp':>7}{'':>7}"
    )
    for r in rows:
        name = f"{int(r['rate_hz'])} Hz{' busy' if r['busy'] else ''}"
        print(
            f"{name:<14}{r['cycles']:>8.0f}{r['late_med']:>10.1f}{r['late_p99']:>9.1f}"
            f"{r['late_max']:>9.1f}{r['s2c_p99']:>10.1f}{r['s2s_p99']:>10.1f}"
            f"{r['host_p99']:>10.1f}{r['compute_med']:>9.1f}{r['missed']:>8.0f}"
            f"{r['skipped']:>8.0f}{r['missed_pct']:>8.3f}{r['log_call_us']:>9.1f}"
            f"{r['writer_us']:>8.1f}{r['writer_steady_us']:>8.1f}"
            f"{r['log_call_us'] + r['writer_steady_us']:>7.1f}"
            f"{r['mb_per_h']:>7.2f}"
        )
    print(
        "\nlog call = the loop's log_sample call as the loop timed it (mean); writer = the "
        "writer thread's CPU per sample over the run, steady = between its first and last "
        "flush (a long run: no file set-up or close); total = log call + steady"
    )
    print(
        "S->C = SYNC->command, S->S = SYNC->sample (the board's reply), host = sample->command,"
        " comp = sample->controller output (estimate, reference, MRAC step, safety)"
    )
    print(
        "targets: 10 Hz p99 <= 100 us, max <= 2000 us; 1 kHz missed <= 0.1 %; "
        "S->C p99 <= 1000 us; logging <= 50 us/sample, <= 10 MB/h"
    )


if __name__ == "__main__":
    main()
