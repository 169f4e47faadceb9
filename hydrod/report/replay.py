"""Re-run the controller on a run's logged measurements and compare bit for bit.

The controller is rebuilt from the run's resolved config (metadata ``config``), then stepped
with the logged r(k) and y(k) exactly as the loop did: reset at the measured y on the first
active cycle and after every inactive stretch (fault, disarm); a missed sample (``missed`` = 1)
is skipped without a reset, as in the loop. Every controller telemetry field that was logged
and the DAC command are compared as IEEE-754 bit patterns (NaN equals NaN).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hydrod.logs.read import RunData


class ReplayError(ValueError):
    """The run cannot be replayed (no config, or one the controller cannot be built from)."""


@dataclass
class Mismatch:
    cycle: int
    quantity: str
    logged: float
    replayed: float

    def describe(self) -> str:
        return (f"cycle {self.cycle}: {self.quantity} logged {self.logged!r}, "
                f"replayed {self.replayed!r}")


@dataclass
class ReplayResult:
    cycles_compared: int
    quantities: list[str]
    mismatch: Mismatch | None = None
    resets: int = 0
    skipped_missed: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def exact(self) -> bool:
        return self.mismatch is None and self.cycles_compared > 0


def _bits(x: float) -> int:
    if math.isnan(x):
        return -1  # every NaN is the same "not available"
    bits: int = struct.unpack("<q", struct.pack("<d", x))[0]
    return bits


def _build(config: dict[str, Any]) -> tuple[Any, Any]:
    """The controller and the config, from the logged resolved config."""
    from hydrod.config import ConfigError, parse_config
    from hydrod.daemon import build_control

    data = dict(config)
    link = data.get("link")
    if isinstance(link, dict) and link.get("kind") == "sim" and isinstance(link.get("board"),
                                                                          dict):
        # The resolved config carries the transport hydrod picked; the model refuses it as input.
        board = {k: v for k, v in link["board"].items() if k != "transport"}
        data["link"] = {**link, "board": board}
    try:
        cfg = parse_config(data, "<logged config>")
    except ConfigError as exc:
        raise ReplayError(f"the logged config does not validate: {exc}") from None
    return build_control(cfg).controller, cfg


def replay(run: RunData) -> ReplayResult:
    """Replay ``run``; the result names the first cycle and quantity that differ, if any."""
    config = run.config()
    if not config or "controller" not in config:
        raise ReplayError("the log has no resolved config (metadata 'config'): cannot rebuild "
                          "the controller")
    controller, cfg = _build(config)
    tel_names: tuple[str, ...] = controller.telemetry_fields
    missing_inputs = [n for n in ("r_mm", "y_mm") if n not in run.samples]
    if missing_inputs:
        raise ReplayError(f"not logged: {', '.join(missing_inputs)} (replay inputs)")
    compared = [n for n in tel_names if n in run.samples]
    tel_idx = [tel_names.index(n) for n in compared]
    cols = {n: run.samples[n].astype(np.float64) for n in compared}
    r = run.samples["r_mm"].astype(np.float64)
    y = run.samples["y_mm"].astype(np.float64)
    n = run.n_samples
    cycle = run.samples.get("cycle", np.arange(n))
    missed = run.samples.get("missed", np.zeros(n))
    fault = run.samples.get("fault_code", np.zeros(n))
    dac = run.samples.get("dac_counts")
    cal = cfg.calibration.to_calibration()
    lim = float(cfg.safety.max_valve_volts)
    # Active = the controller ran this cycle: its telemetry was logged (finite u or w).
    probe = next((cols[n_] for n_ in ("w_volts", "u_volts", "e_mm") if n_ in cols), None)
    if probe is None:
        raise ReplayError("no controller output (w_volts/u_volts/e_mm) in the log")

    result = ReplayResult(0, [*compared, *(["dac_counts"] if dac is not None else [])])
    was_active = False
    for i in range(n):
        if missed[i]:
            result.skipped_missed += 1
            continue
        if not math.isfinite(probe[i]):
            was_active = False
            continue
        if not was_active:
            controller.reset(float(y[i]))
            result.resets += 1
            was_active = True
        w = controller.step(float(r[i]), float(y[i]))
        tel = controller.telemetry()
        result.cycles_compared += 1
        for name, j in zip(compared, tel_idx, strict=True):
            logged = float(cols[name][i])
            mine = float(tel[j])
            if _bits(logged) != _bits(mine):
                result.mismatch = Mismatch(int(cycle[i]), name, logged, mine)
                return result
        if dac is not None and fault[i] == 0 and math.isfinite(w):
            mine_dac = cal.volts_to_dac(min(max(w, -lim), lim))
            if int(dac[i]) != int(mine_dac):
                result.mismatch = Mismatch(int(cycle[i]), "dac_counts", float(dac[i]),
                                           float(mine_dac))
                return result
    if result.cycles_compared == 0:
        result.notes.append("no active control cycle in the log: nothing to compare")
    return result
