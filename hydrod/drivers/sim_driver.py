"""Kind `sim`: start the virtual board process (`python -m sim_target`) and talk to it.

Transport `serial`: a fresh pty pair, the board opens the slave path, hydrod keeps the master.
Transport `can`: a fresh random interface-local udp_multicast group (ff11::1:xxxx) on a
random UDP port below the ephemeral range (hydrod.drivers.udp_ports), so concurrent runs on one
host never hear each other (both ends bind the group: firmware_protocol.udp_multicast; a
python-can bus bound to ("", port) elsewhere on the host would still hear a run on its port,
so each run keeps a port of its own too).
The board is ready when it logs `board_ready` on stderr; it is stopped with SIGTERM (SIGKILL
after a grace period). The board's warnings before `board_ready` (its start-up: e.g. a plant
running without numba) are passed on to the daemon's log as `board_warning`; later ones are
the daemon's own to see (faults, link loss), and its stderr is otherwise kept only for errors.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog
import yaml

from firmware_protocol.link import Link
from hydrod.drivers.base import BoardDriver, DriverError, LinkLostError
from hydrod.drivers.can_driver import CanDriver
from hydrod.drivers.serial_driver import PtyDriver
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port
from hydrod.runtime import stop_deferred

if TYPE_CHECKING:
    from hydrod.config import SimLinkConfig

STOP_GRACE_S = 5.0


class BoardProcessError(DriverError):
    """The virtual board process did not start (its last stderr lines are in the message)."""


@dataclass(frozen=True)
class _PrivateBus:
    """The udp_multicast bus of one sim run (CanDriver's settings)."""

    channel: str
    handshake_timeout_s: float
    interface: str = "udp_multicast"
    bitrate: int | None = None
    node_id: int = 1
    bus_kwargs: dict[str, Any] = field(default_factory=dict)


class SimDriver(BoardDriver):
    kind = "sim"

    def __init__(self, cfg: SimLinkConfig) -> None:
        super().__init__(cfg.handshake_timeout_s)
        self.cfg = cfg
        self._proc: subprocess.Popen[bytes] | None = None
        self._inner: BoardDriver | None = None
        self._slave_fd = -1
        self._tmpdir: tempfile.TemporaryDirectory[str] | None = None
        self.stderr_tail: deque[str] = deque(maxlen=40)
        self._ready = threading.Event()

    def describe(self) -> str:
        inner = self._inner.describe() if self._inner else "not started"
        pid = self._proc.pid if self._proc else None
        return f"sim (board pid {pid}, {inner})"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    def start(self) -> None:
        """Start the board process and wait for `board_ready`."""
        if self.cfg.transport == "serial":
            master, slave = os.openpty()
            tty.setraw(slave)  # before the board opens it: no echo, no line discipline
            self._slave_fd = slave
            transport: dict[str, Any] = {"kind": "serial", "port": os.ttyname(slave)}
            self._inner = PtyDriver(master, self.cfg.handshake_timeout_s)
        else:
            group, port = private_multicast_group(), private_udp_port()
            bus = _PrivateBus(group, self.cfg.handshake_timeout_s, bus_kwargs={"port": port})
            transport = {
                "kind": "can",
                "interface": bus.interface,
                "channel": group,
                "node_id": bus.node_id,
                "bus_kwargs": {"port": port},
            }
            self._inner = CanDriver(bus)
        board = self.cfg.board.model_dump(mode="json")
        board["transport"] = transport
        # A stop signal may raise out of start-up (hydrod.daemon): not between creating the
        # directory or the process and recording it here, or shutdown() could not clean up.
        with stop_deferred():
            self._tmpdir = tempfile.TemporaryDirectory(prefix="hydrod-sim-")
            path = Path(self._tmpdir.name) / "board.yaml"
            path.write_text(yaml.safe_dump({"sim": board}, sort_keys=False), encoding="utf-8")
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "sim_target", "--config", str(path)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                close_fds=True,
            )
        threading.Thread(target=self._drain, name="sim-stderr", daemon=True).start()
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while not self._ready.wait(0.05):
            if self._proc.poll() is not None or time.monotonic() > deadline:
                code = self._proc.poll()
                self.stop()
                tail = "\n".join(self.stderr_tail) or "(no output)"
                why = (
                    f"exited with status {code}"
                    if code is not None
                    else f"not ready after {self.cfg.startup_timeout_s:g} s"
                )
                raise BoardProcessError(f"virtual board process {why}; its stderr:\n{tail}")
        if self._slave_fd >= 0:
            # The board holds the slave now; closing ours lets its death show as EIO here.
            os.close(self._slave_fd)
            self._slave_fd = -1

    def _drain(self) -> None:
        proc = self._proc
        if proc is None or proc.stderr is None:
            return
        for raw in proc.stderr:
            line = raw.decode("utf-8", "replace").rstrip()
            self.stderr_tail.append(line)
            if "board_ready" in line:
                self._ready.set()
            elif not self._ready.is_set():
                _pass_on_startup_warning(line)

    def no_answer_hint(self) -> str:
        tail = " | ".join(list(self.stderr_tail)[-3:]) or "(no output)"
        return f"the virtual board process (pid {self.pid}) did not answer; its last lines: {tail}"

    def _open_link(self) -> Link:
        if self._inner is None:
            raise LinkLostError("the virtual board was not started")
        if self._proc is not None and self._proc.poll() is not None:
            raise LinkLostError(f"the virtual board process exited ({self._proc.returncode})")
        return self._inner._open_link()

    def stop(self) -> int | None:
        """SIGTERM the board (SIGKILL after STOP_GRACE_S); its exit status."""
        self.close()
        proc, self._proc = self._proc, None
        code: int | None = None
        if proc is not None:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            code = proc.returncode
        if isinstance(self._inner, PtyDriver):
            self._inner.close_pty()
        if self._slave_fd >= 0:
            os.close(self._slave_fd)
            self._slave_fd = -1
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None
        return code

    def shutdown(self) -> None:
        # No RELEASE: the board process goes away with its bus, nobody else can be on it.
        self.stop()


def _pass_on_startup_warning(line: str) -> None:
    """A warning (or worse) the board process logged as a JSON line, re-logged here."""
    try:
        record = json.loads(line)
    except ValueError:
        return
    if not isinstance(record, dict) or record.get("level") not in ("warning", "error", "critical"):
        return
    fields = {k: v for k, v in record.items() if k not in ("event", "level", "timestamp")}
    structlog.get_logger("hydrod").warning(
        "board_warning", board_event=record.get("event"), **fields
    )
