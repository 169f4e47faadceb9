"""The HIL harness: the virtual board and the daemon as separate processes, as a user runs them.

Everything here drives the real command line (``python -m hydrod sim|run|check-config``) and
judges only by what the processes emit: structlog JSON lines on stderr, exit statuses, the MCAP
log (read with ``hydrod.logs.read.read_run``) and traffic on the bus. Faults are injected
through the board's own control channel (``sim_target.control``).

Typical use (the ``rig`` fixture in conftest.py builds a `Rig` and closes it after the test)::

    cfg = rig.config(overrides={"reference": {"period_s": 4.0}})    # udp_multicast, own group
    board = rig.start_board(cfg)                                    # waits for board_ready
    daemon = rig.run_daemon(cfg, duration_s=3.0)                    # waits for the exit
    assert daemon.returncode == 0
    run = rig.read_log()

Transports:
- ``transport="udp"``: python-can udp_multicast on a fresh interface-local group
  ``ff11::1:<random 16-bit hex>`` and its own UDP port per config (never another group: others
  leave the host; the port because a group alone does not isolate, see `new_udp_port`);
- ``transport="serial"``: a pty bridge process (`PtyBridge`: two pty pairs and a select() copy
  loop between their masters), the board opening one slave path and the daemon the other;
- ``transport="vcan"``: socketcan on vcan0 (only where it exists).

Run as a script, this file is the pty bridge itself:
``python harness.py pty-bridge LINK_A LINK_B`` (symlinks to the two slave devices).
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import secrets
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from hydrod.drivers.udp_ports import private_udp_port

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
#: The base of most HIL configs: daemon `link:` and board `sim:` in one file.
BASE_CONFIG = CONFIGS / "sim-udp-table1-15kg.yaml"

#: Generous: python start-up + numba warm-up on a loaded 2-core machine (or the slow vcan VM).
DEFAULT_START_TIMEOUT_S = float(os.environ.get("HIL_START_TIMEOUT_S", "60"))
#: Slack added to a daemon run's --duration before it counts as hung.
DEFAULT_EXIT_SLACK_S = float(os.environ.get("HIL_EXIT_SLACK_S", "60"))

Transport = Literal["udp", "serial", "vcan"]


class HarnessError(AssertionError):
    """A process did not do what the harness waited for; the message carries its stderr tail."""


# ---- configs ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Replace:
    """In an override mapping: put this value in place of the base's, do not merge into it."""

    value: Any


class _Delete:
    def __repr__(self) -> str:
        return "DELETE"


#: In an override mapping: remove this key from the base.
DELETE: Any = _Delete()


def deep_merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `overrides` merged in: mappings merge key by key, anything else replaces;
    `Replace(v)` replaces even a mapping, `DELETE` removes the key. Neither input is changed."""
    out: dict[str, Any] = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if value is DELETE:
            out.pop(key, None)
        elif isinstance(value, Replace):
            out[key] = copy.deepcopy(value.value)
        elif isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    import yaml

    data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise HarnessError(f"{path}: not a YAML mapping")
    return data


def write_yaml(path: Path, data: Mapping[str, Any]) -> Path:
    import yaml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(dict(data), sort_keys=False), encoding="utf-8")
    return path


def new_multicast_group() -> str:
    """A fresh interface-local IPv6 group, ff11::1:<random 16-bit hex> (never leaves the host)."""
    return f"ff11::1:{secrets.randbits(16):x}"


#: A random UDP port for one udp_multicast bus.
#:
#: A group alone does not isolate two buses: python-can binds its socket to ("", port) and
#: Linux delivers a datagram to every socket bound to that port that any socket of the host
#: joined the group for (IPV6_MULTICAST_ALL is on by default). Two tests on different groups
#: but python-can's default port 43113 hear each other's boards, so each bus gets its own port,
#: below the kernel's ephemeral range where no OS-picked port sits: the same helper that
#: `hydrod run` uses for a `link.kind: sim` CAN link (hydrod.drivers.udp_ports).
new_udp_port = private_udp_port


def can_link(
    interface: str, channel: str, node_id: int = 1, bus_kwargs: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The daemon's `link:` for a python-can bus."""
    return {
        "kind": "can",
        "interface": interface,
        "channel": channel,
        "bitrate": None,
        "node_id": node_id,
        "bus_kwargs": dict(bus_kwargs or {}),
    }


def can_transport(
    interface: str, channel: str, node_id: int = 1, bus_kwargs: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The board's `sim.transport:` for a python-can bus."""
    return {
        "kind": "can",
        "interface": interface,
        "channel": channel,
        "node_id": node_id,
        "bus_kwargs": dict(bus_kwargs or {}),
    }


# ---- processes -------------------------------------------------------------------------------


def hydrod_argv(*args: str) -> list[str]:
    """The command line a user types, with this interpreter: ``python -m hydrod ARGS``."""
    return [sys.executable, "-m", "hydrod", *args]


def _parse_json_line(line: str) -> dict[str, Any] | None:
    text = line.strip()
    if not text.startswith("{"):
        return None
    try:
        obj = json.loads(text)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) else None


class Proc:
    """A child process whose stderr (structlog JSON lines) and stdout are collected by threads.

    `events` holds every stderr line that parsed as a JSON object, in order; `stderr` the whole
    text. Waiting methods raise `HarnessError` with the stderr tail, never hang forever.
    """

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        *,
        cwd: Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self._lines: list[str] = []
        self._out: list[str] = []
        self.events: list[dict[str, Any]] = []
        self._cond = threading.Condition()
        full_env = {**os.environ, **(env or {})}
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        self.popen = subprocess.Popen(
            self.argv,
            cwd=cwd,
            env=full_env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
            start_new_session=True,  # its own group: a ^C to pytest does not hit it first
        )
        assert self.popen.stdout is not None and self.popen.stderr is not None
        self._readers = [
            threading.Thread(target=self._pump, args=(self.popen.stderr, True), daemon=True),
            threading.Thread(target=self._pump, args=(self.popen.stdout, False), daemon=True),
        ]
        for t in self._readers:
            t.start()

    def _pump(self, stream: Any, is_err: bool) -> None:
        for line in stream:
            with self._cond:
                if is_err:
                    self._lines.append(line)
                    obj = _parse_json_line(line)
                    if obj is not None:
                        self.events.append(obj)
                else:
                    self._out.append(line)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    # -- state

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    @property
    def stderr(self) -> str:
        with self._cond:
            return "".join(self._lines)

    @property
    def stdout(self) -> str:
        with self._cond:
            return "".join(self._out)

    def named(self, event: str) -> list[dict[str, Any]]:
        """Every structlog record whose `event` is `event`."""
        with self._cond:
            return [e for e in self.events if e.get("event") == event]

    def tail(self, n: int = 25) -> str:
        with self._cond:
            return "".join(self._lines[-n:])

    # -- waiting

    def wait_for(
        self,
        event: str | Callable[[dict[str, Any]], bool],
        timeout_s: float = DEFAULT_START_TIMEOUT_S,
    ) -> dict[str, Any]:
        """The first structlog record matching `event` (a name or a predicate); HarnessError
        if the process exits or `timeout_s` passes first."""
        pred = (lambda e: e.get("event") == event) if isinstance(event, str) else event
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for e in self.events[seen:]:
                    if pred(e):
                        return e
                seen = len(self.events)
                if self.popen.poll() is not None and not any(t.is_alive() for t in self._readers):
                    raise HarnessError(
                        f"{self.name} exited ({self.popen.returncode}) before {event!r}:\n"
                        f"{''.join(self._lines[-25:])}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HarnessError(
                        f"{self.name}: no {event!r} within {timeout_s:g} s:\n"
                        f"{''.join(self._lines[-25:])}"
                    )
                self._cond.wait(min(left, 0.2))

    def wait_for_stdout(self, text: str, timeout_s: float = DEFAULT_START_TIMEOUT_S) -> None:
        """Until `text` appears on stdout (for tools that say they are ready there)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while text not in "".join(self._out):
                if self.popen.poll() is not None and not any(t.is_alive() for t in self._readers):
                    raise HarnessError(
                        f"{self.name} exited ({self.popen.returncode}) before "
                        f"printing {text!r}:\n{''.join(self._lines[-25:])}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HarnessError(
                        f"{self.name}: no {text!r} on stdout within "
                        f"{timeout_s:g} s:\n{''.join(self._out[-25:])}"
                    )
                self._cond.wait(min(left, 0.2))

    def wait(self, timeout_s: float) -> int:
        """The exit status; HarnessError (after killing it) if still running at `timeout_s`."""
        try:
            code = self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise HarnessError(
                f"{self.name} still running after {timeout_s:g} s (killed):\n{self.tail()}"
            ) from None
        for t in self._readers:
            t.join(timeout=5)
        return code

    # -- stopping

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.popen.pid, sig)

    def kill(self) -> None:
        """SIGKILL, as a crash would (no clean-up in the process)."""
        self.signal(signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(timeout=10)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, then SIGKILL if it has not exited within `timeout_s`; the exit status."""
        if self.popen.poll() is None:
            self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        for t in self._readers:
            t.join(timeout=5)
        return self.popen.poll()


# ---- pty bridge ------------------------------------------------------------------------------


def _bridge_main(link_a: str, link_b: str) -> int:
    """Two pty pairs; bytes from one master go to the other: the slaves are the cable's ends.

    The bridge keeps both slaves open itself so a master never reads EIO while an end is not
    (yet, or any more) opened by the board or the daemon; raw mode so no byte is translated.
    """
    ends = []
    for link in (link_a, link_b):
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        path = os.ttyname(slave)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(link)
        os.symlink(path, link)
        ends.append((master, slave))
    (ma, _), (mb, _) = ends
    peer = {ma: mb, mb: ma}
    stop = False

    def _stop(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(
        json.dumps({"event": "bridge_ready", "a": link_a, "b": link_b}), file=sys.stderr, flush=True
    )
    while not stop:
        try:
            ready, _, _ = select.select([ma, mb], [], [], 0.2)
        except InterruptedError:
            continue
        for fd in ready:
            try:
                data = os.read(fd, 4096)
            except OSError:
                continue
            view = memoryview(data)
            while view:
                try:
                    n = os.write(peer[fd], view)
                except BlockingIOError:
                    select.select([], [peer[fd]], [], 0.2)
                    continue
                view = view[n:]
    for link in (link_a, link_b):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(link)
    return 0


class PtyBridge:
    """A serial cable between two processes: `board_port` and `host_port` are device paths
    (symlinks to pty slaves) that the board and the daemon open like any serial port."""

    def __init__(self, directory: Path) -> None:
        self.board_port = str(directory / "board-tty")
        self.host_port = str(directory / "host-tty")
        self.proc = Proc(
            "pty-bridge",
            [
                sys.executable,
                str(Path(__file__).resolve()),
                "pty-bridge",
                self.board_port,
                self.host_port,
            ],
        )
        self.proc.wait_for("bridge_ready", timeout_s=20)

    def close(self) -> None:
        self.proc.stop(timeout_s=5)


# ---- the rig ---------------------------------------------------------------------------------


class Rig:
    """One test's processes, configs and logs; `close()` stops every process it started.

    `workdir` (the test's tmp_path) holds the configs and the run logs; control sockets and
    pty links live in a short private directory under /tmp (AF_UNIX paths are <= 107 bytes).
    """

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.log_dir = workdir / "runs"
        self.sockdir = Path(tempfile.mkdtemp(prefix="hil-"))
        self.procs: list[Proc] = []
        self.bridges: list[PtyBridge] = []
        self.control_socket: str | None = None
        #: the udp_multicast group and port of the last `udp` config (for bus listeners)
        self.group: str | None = None
        self.udp_port: int | None = None
        self._n = 0

    # -- configs

    def config(
        self,
        overrides: Mapping[str, Any] | None = None,
        *,
        base: str | Path | Mapping[str, Any] = BASE_CONFIG,
        transport: Transport = "udp",
        name: str | None = None,
        control: bool = True,
    ) -> Path:
        """Write a config for one board + one daemon run into `workdir` and return its path.

        `base` (a file, by default configs/sim-udp-table1-15kg.yaml, or a mapping) gets the
        transport set up (`udp`: a fresh ff11:: group and port for both ends; `serial`: a new
        pty bridge; `vcan`: socketcan vcan0), JSON structlog on, no tty status line, the log
        directory, a control socket for the board (`control`), then `overrides` deep-merged.
        """
        data = load_yaml(base) if isinstance(base, str | Path) else copy.deepcopy(dict(base))
        self._n += 1
        setup: dict[str, Any] = {
            "logging": {"directory": str(self.log_dir), "json_logs": True, "status_line": False},
        }
        if transport == "udp":
            self.group, self.udp_port = new_multicast_group(), new_udp_port()
            kw = {"port": self.udp_port}
            setup["link"] = Replace(can_link("udp_multicast", self.group, bus_kwargs=kw))
            setup["sim"] = {
                "transport": Replace(can_transport("udp_multicast", self.group, bus_kwargs=kw))
            }
        elif transport == "vcan":
            setup["link"] = Replace(can_link("socketcan", "vcan0"))
            setup["sim"] = {"transport": Replace(can_transport("socketcan", "vcan0"))}
        elif transport == "serial":
            bridge = self.pty_bridge()
            setup["link"] = Replace(
                {"kind": "serial", "port": bridge.host_port, "baudrate": 115200}
            )
            setup["sim"] = {
                "transport": Replace({"kind": "serial", "port": bridge.board_port, "baud": 115200})
            }
        else:  # pragma: no cover - Literal guards it
            raise ValueError(f"transport={transport!r}: expected udp, serial or vcan")
        if control:
            self.control_socket = str(self.sockdir / f"board{self._n}.sock")
            setup["sim"]["control_socket"] = self.control_socket
        data = deep_merge(deep_merge(data, setup), overrides or {})
        path = self.workdir / (name or f"hil-{self._n}.yaml")
        return write_yaml(path, data)

    def raw_config(self, data: Mapping[str, Any] | str, name: str = "raw.yaml") -> Path:
        """A config file written verbatim (a mapping as YAML, or text), for bad-config tests."""
        path = self.workdir / name
        if isinstance(data, str):
            path.write_text(data, encoding="utf-8")
            return path
        return write_yaml(path, data)

    def pty_bridge(self) -> PtyBridge:
        bridge = PtyBridge(self.sockdir)
        self.bridges.append(bridge)
        return bridge

    # -- processes

    def spawn(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None) -> Proc:
        """Any process, stopped at teardown like the rest."""
        proc = Proc(name, argv, cwd=self.workdir, env=env)
        self.procs.append(proc)
        return proc

    def start_board(
        self,
        config: Path,
        *,
        timeout_s: float = DEFAULT_START_TIMEOUT_S,
        via: Literal["hydrod", "module"] = "hydrod",
    ) -> Proc:
        """`hydrod sim --config F` (or `python -m sim_target --config F`); returns once it has
        logged `board_ready`."""
        argv = (
            hydrod_argv("sim", "--config", str(config))
            if via == "hydrod"
            else [sys.executable, "-m", "sim_target", "--config", str(config)]
        )
        board = self.spawn("board", argv)
        board.wait_for("board_ready", timeout_s=timeout_s)
        return board

    def start_daemon(
        self,
        config: Path,
        duration_s: float | None = None,
        log_dir: Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> Proc:
        """`hydrod run --config F [--duration S] --log-dir D`, not waited for."""
        args = ["run", "--config", str(config), "--log-dir", str(log_dir or self.log_dir)]
        if duration_s is not None:
            args += ["--duration", f"{duration_s:g}"]
        return self.spawn("daemon", hydrod_argv(*args), env=env)

    def run_daemon(
        self,
        config: Path,
        duration_s: float,
        *,
        timeout_s: float | None = None,
        log_dir: Path | None = None,
    ) -> Proc:
        """`start_daemon` and wait for its exit (within duration + DEFAULT_EXIT_SLACK_S)."""
        daemon = self.start_daemon(config, duration_s, log_dir)
        daemon.wait(timeout_s if timeout_s is not None else duration_s + DEFAULT_EXIT_SLACK_S)
        return daemon

    def cli(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
        """A short hydrod command (check-config, log info, ...) run to completion."""
        return subprocess.run(
            hydrod_argv(*args),
            cwd=self.workdir,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            stdin=subprocess.DEVNULL,
        )

    # -- the board's control channel

    def fault(self, spec: Mapping[str, Any], socket_path: str | None = None) -> None:
        """Inject a fault into the running board (sim_target.control.send_fault)."""
        from sim_target.control import send_fault

        send_fault(self._socket(socket_path), dict(spec))

    def status(self, socket_path: str | None = None) -> dict[str, Any]:
        """The running board's state, fault and counters (sim_target.control.query_status)."""
        from sim_target.control import query_status

        return query_status(self._socket(socket_path))

    def _socket(self, socket_path: str | None) -> str:
        path = socket_path or self.control_socket
        if path is None:
            raise HarnessError("no control socket: write the config with control=True")
        return path

    # -- logs

    def log_paths(self, log_dir: Path | None = None) -> list[Path]:
        return sorted((log_dir or self.log_dir).glob("*.mcap"))

    def read_log(self, log_dir: Path | None = None) -> Any:
        """The run's MCAP files (rotated sets in order) read with hydrod.logs.read.read_run."""
        from hydrod.logs.read import read_run

        paths = self.log_paths(log_dir)
        if not paths:
            raise HarnessError(f"no .mcap log in {log_dir or self.log_dir}")
        return read_run(paths)

    # -- teardown

    def close(self) -> None:
        """Stop the daemon(s) first, then the board(s), then the pty bridges; SIGKILL whatever
        does not stop on SIGTERM. Never leaves a process behind."""
        order = sorted(self.procs, key=lambda p: 0 if p.name == "daemon" else 1)
        for proc in order:
            proc.stop(timeout_s=10)
        for bridge in self.bridges:
            bridge.close()
        shutil.rmtree(self.sockdir, ignore_errors=True)


@contextlib.contextmanager
def rig_at(workdir: Path) -> Iterator[Rig]:
    """A `Rig` as a context manager (for use outside pytest fixtures)."""
    rig = Rig(workdir)
    try:
        yield rig
    finally:
        rig.close()


# ---- small helpers for assertions ------------------------------------------------------------


def unwrap_u8(seq: Sequence[int]) -> list[int]:
    """A u8 sequence counter (0..255, wrapping) as a monotone integer sequence."""
    out: list[int] = []
    base = 0
    prev: int | None = None
    for s in seq:
        s = int(s)
        if prev is not None and s < prev:
            base += 256
        out.append(base + s)
        prev = s
    return out


def answered(run: Any) -> Any:
    """Boolean mask of the logged cycles whose SAMPLE arrived (the rest have missed = 1)."""
    import numpy as np

    return np.asarray(run.samples["missed"]) == 0


def assert_misses_within_budget(
    run: Any, finished: Mapping[str, Any], budget: int = 3, max_fraction: float = 0.05
) -> None:
    """A missed sample is a row with missed = 1 (still logged: no gap), counted in the
    daemon's `finished` record; fewer than `budget` in a row (the daemon's
    safety.missed_sample_budget, default 3: that many is a fault) and at most
    `max_fraction` of the run. A busy 2-core CI machine may delay one reply past the sample
    timeout now and then; a broken link misses them all."""
    import numpy as np

    missed = np.asarray(run.samples["missed"]) != 0
    assert int(missed.sum()) == finished["missed"]
    assert int((~missed).sum()) == finished["samples"]
    longest = run_len = 0
    for m in missed:
        run_len = run_len + 1 if m else 0
        longest = max(longest, run_len)
    assert longest < budget, f"{longest} consecutive missed samples"
    assert missed.mean() <= max_fraction, f"{int(missed.sum())} of {missed.size} samples missed"


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "pty-bridge":
        sys.exit(_bridge_main(sys.argv[2], sys.argv[3]))
    print("usage: harness.py pty-bridge LINK_A LINK_B", file=sys.stderr)
    sys.exit(2)
