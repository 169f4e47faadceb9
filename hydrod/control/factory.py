"""Controllers by mode, like python-can's backends by name."""

from __future__ import annotations

from hydrod.control.base import Controller
from hydrod.control.mrac import MracController
from hydrod.control.params import ControllerParams
from hydrod.control.pid import PidController, PidFeedforwardController


def make_controller(params: ControllerParams) -> Controller:
    """ "pid" -> the PID baseline (with feedforward when `params.feedforward` is active);
    "none" | "static" | "coulomb" | "both" -> the MRAC."""
    if params.mode == "pid":
        if params.feedforward.active:
            return PidFeedforwardController(params)
        return PidController(params)
    return MracController(params)
