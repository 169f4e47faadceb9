"""Feedforward for the PID baseline: LinuxCNC `pid`'s FF1 / FF2 and a fixed friction term.

LinuxCNC's pid component adds FF1·d(command)/dt and FF2·d²(command)/dt² to its output. Here
the command is the reference model output x, whose next value x(k+1) the controller knows at
sample k (the MRAC uses it too), so the derivatives are taken over the period the command acts
on (the plant answers w(k) in y(k+1)):

    v_ref(k) = (x(k+1) - x(k)) / T
    a_ref(k) = (x(k+1) - 2·x(k) + x(k-1)) / T²
    ff(k)    = FF1·v_ref(k) + FF2·a_ref(k)
    σ(k)     = +f_pos if v_ref(k) > v_dir, -f_neg if v_ref(k) < -v_dir, else 0

σ is the "identify once, compensate statically" practice: the Coulomb friction in valve volts
that `hydrod identify` measured, applied in the direction of the demanded motion (v_dir: one
encoder count per period by default in the sweep; below it the demand has no direction).
All zero (the default) is the plain PID, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PidFeedforward:
    """Gains of the PID's feedforward (module docstring); every value finite and >= 0."""

    ff1_v_s_per_mm: float = 0.0  # V per mm/s of demanded velocity
    ff2_v_s2_per_mm: float = 0.0  # V per mm/s² of demanded acceleration
    friction_pos_volts: float = 0.0  # added while the demand extends
    friction_neg_volts: float = 0.0  # subtracted while the demand retracts
    direction_threshold_mm_s: float = 0.01  # |v_ref| above this gives the demand a direction

    def __post_init__(self) -> None:
        # Imported here: params imports this module for its ControllerParams field.
        from hydrod.control.params import ControlConfigError

        for name in (
            "ff1_v_s_per_mm",
            "ff2_v_s2_per_mm",
            "friction_pos_volts",
            "friction_neg_volts",
            "direction_threshold_mm_s",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ControlConfigError(f"feedforward.{name}", value, "must be a number")
            if not math.isfinite(value) or value < 0.0:
                raise ControlConfigError(f"feedforward.{name}", value, "must be finite and >= 0")

    @property
    def active(self) -> bool:
        return (
            self.ff1_v_s_per_mm != 0.0
            or self.ff2_v_s2_per_mm != 0.0
            or self.friction_pos_volts != 0.0
            or self.friction_neg_volts != 0.0
        )
