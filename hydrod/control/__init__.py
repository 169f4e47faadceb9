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
    PAPER_INITIAL_RELATIVE_ERROR,
    TABLE1_COEFFICIENTS,
    Adaptation,
    ControlConfigError,
    ControllerParams,
    ControllerSettings,
    FrictionVolts,
    NominalModel,
    PidGains,
    ReferenceModel,
    RestGuard,
    SecondOrderModel,
)
from hydrod.control.pid import PidController

__all__ = [
    "MODES",
    "PAPER_INITIAL_RELATIVE_ERROR",
    "TABLE1_COEFFICIENTS",
    "Adaptation",
    "ControlConfigError",
    "Controller",
    "ControllerParams",
    "ControllerSettings",
    "FrictionVolts",
    "MracController",
    "NominalModel",
    "PidController",
    "PidGains",
    "ReferenceModel",
    "RestGuard",
    "SecondOrderModel",
    "make_controller",
    "theta_star",
]
