"""The control core: pure, deterministic controllers (no I/O, no clock, no globals).

`make_controller(ControllerParams(mode=...))` gives the MRAC with adaptive friction
compensation ("none" | "static" | "coulomb" | "both") or the PID baseline ("pid"); reference
trajectories r(k) live in `hydrod.control.reference`.
"""

from hydrod.control.base import Controller
from hydrod.control.factory import make_controller
from hydrod.control.mrac import MracController, theta_star
from hydrod.control.params import (
    MODES,
    ControlConfigError,
    ControllerParams,
    FrictionVolts,
    NominalModel,
    PidGains,
    ReferenceModel,
)
from hydrod.control.pid import PidController

__all__ = [
    "MODES",
    "ControlConfigError",
    "Controller",
    "ControllerParams",
    "FrictionVolts",
    "MracController",
    "NominalModel",
    "PidController",
    "PidGains",
    "ReferenceModel",
    "make_controller",
    "theta_star",
]
