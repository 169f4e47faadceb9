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

# The settings are the `controller.feedforward` config section, defined with the others.
from hydrod.control.params import PidFeedforward

__all__ = ["PidFeedforward"]
