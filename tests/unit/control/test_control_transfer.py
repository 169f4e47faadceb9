"""Controller state hand-over (hydrod.control.transfer): exact capture/restore, and a switch of
mode or gains that does not bump the valve, on the Table 1 plant in closed loop.

"The step caused by the switch" is measured in lockstep: the same run with and without the
switch at that sample (the same inputs up to it); issue 14 asks for at most 0.05 V.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import pytest
from control_sim import QUANTUM_MM, plant, square

from hydrod.control import ControllerParams, NominalModel, PidGains, make_controller
from hydrod.control import transfer as tr
from hydrod.control.base import Controller
from hydrod.control.mrac import MracController

MODES = ("none", "static", "coulomb", "both", "pid")


def quantise(y_mm: float, quantum_mm: float) -> float:
    """The encoder's reading of y (whole counts)."""
    return quantum_mm * round(y_mm / quantum_mm)


#: issue 14's bound on the command step a switch itself may cause
STEP_BOUND_VOLTS = 0.05


def params(mode: str) -> ControllerParams:
    # A tuned-ish PID (the default kp=1 is sluggish: its transients are what a switch meets).
    return ControllerParams(
        mode=mode,
        nominal=NominalModel.table1("15kg"),  # type: ignore[arg-type]
        pid=PidGains(3.0, 1.0, 0.05, 0.2),
    )


def closed_loop(
    mode: str, n: int, switch: tuple[int, str] | None = None, carry: bool = True
) -> tuple[list[float], Controller, list[str]]:
    """n samples on the 15 kg Table 1 plant (square wave, period 20 s); optionally switch to
    another mode at sample k. Returns the commands, the final controller and the methods."""
    pl, ref = plant("15kg"), square("15kg")
    p = params(mode)
    c = make_controller(p)
    state = pl.initial_state(50.0)
    c.reset(quantise(50.0, QUANTUM_MM))
    ws: list[float] = []
    hist_y: list[float] = []
    methods: list[str] = []
    for k in range(n):
        y = quantise(pl.outputs(state).y_mm, QUANTUM_MM)
        r = ref.value(k)
        if switch is not None and k == switch[0]:
            w_target = tr.clone(c, p).step(r, y)
            new_p = params(switch[1])
            to = tr.take_over(
                c,
                new_p,
                r_mm=r,
                y_mm=y,
                w_target=w_target,
                carried=tr.estimates_of(c) if carry else None,
                history=tr.History(tuple(hist_y[::-1][:3]), tuple(ws[::-1][:3])),
            )
            c, p = to.controller, new_p
            methods.append(to.method)
        w = c.step(r, y)
        hist_y.append(y)
        ws.append(w)
        state = pl.step(state, w, 0.1)
    return ws, c, methods


@pytest.mark.parametrize("mode", MODES)
def test_a_captured_state_restores_bit_for_bit_through_json(mode: str) -> None:
    """After 150 samples (adapted, mid-plateau), capture -> JSON -> restore continues with the
    same commands, bit for bit, as the original does."""
    pl, ref = plant("15kg"), square("15kg")
    p = params(mode)
    c = make_controller(p)
    state = pl.initial_state(50.0)
    c.reset(50.0)
    for k in range(150):
        w = c.step(ref.value(k), quantise(pl.outputs(state).y_mm, QUANTUM_MM))
        state = pl.step(state, w, 0.1)
    twin = tr.restore(p, json.loads(json.dumps(tr.capture(c))))
    for k in range(150, 260):
        y = quantise(pl.outputs(state).y_mm, QUANTUM_MM)
        w = c.step(ref.value(k), y)
        assert twin.step(ref.value(k), y) == w, k
        # repr: NaN (a value that does not exist this step) equals NaN here
        assert repr(twin.telemetry_values()) == repr(c.telemetry_values())
        state = pl.step(state, w, 0.1)


@pytest.mark.parametrize("mode", MODES)
def test_a_take_over_by_the_same_mode_and_gains_changes_nothing(mode: str) -> None:
    """Switching to the same parameters copies the state: the run goes on bit for bit."""
    base, _, _ = closed_loop(mode, 300)
    same, _, methods = closed_loop(mode, 300, switch=(137, mode))
    assert same == base
    assert methods == ["none"]


@pytest.mark.parametrize(("old", "new"), list(itertools.permutations(MODES, 2)))
def test_a_mode_switch_does_not_bump_the_command(old: str, new: str) -> None:
    """Every pair of modes, switched moving (k = 35, 205: just after the square wave's steps),
    at rest (150, 290) and a sample before a step (95): the command at the switch equals the
    one without the switch (lockstep: the same run up to it) within float rounding, far below
    issue 14's 0.05 V. (The same mode:
    test_a_take_over_by_the_same_mode_and_gains_changes_nothing.)"""
    for k in (35, 95, 150, 205, 290):
        base, _, _ = closed_loop(old, k + 1)
        switched, _, methods = closed_loop(old, k + 1, switch=(k, new))
        step = abs(switched[k] - base[k])
        assert step <= STEP_BOUND_VOLTS, (k, step, methods)
        assert step <= 1e-9, (k, step, methods)  # the absorption is exact, not just small
        assert methods[0] != "closest", (k, methods)
        assert switched[:k] == base[:k]


def test_carried_estimates_become_the_new_modes_friction_terms() -> None:
    """both -> static -> coulomb, each carrying over: the linear θ̂ entries are the old ones
    and each friction value the new mode models is the one the old mode had estimated."""
    _, both, _ = closed_loop("both", 400)
    assert isinstance(both, MracController)
    est = tr.estimates_of(both)
    assert est is not None
    static = MracController(params("static"))
    static.theta = tr.theta_from_estimates(static, est)
    assert static.theta[:3] == both.theta[:3]
    f_sp, f_sn, _, _ = static.friction_estimates()
    assert (f_sp, f_sn) == pytest.approx(est.friction[:2], abs=1e-12)
    coulomb = MracController(params("coulomb"))
    coulomb.theta = tr.theta_from_estimates(coulomb, est)
    _, _, f_cp, f_cn = coulomb.friction_estimates()
    assert (f_cp, f_cn) == pytest.approx(est.friction[2:], abs=1e-12)


def test_a_friction_value_the_old_mode_did_not_estimate_comes_from_the_new_modes_start() -> None:
    """static -> both: the Coulomb terms were never estimated (NaN): the new controller's own
    start values fill them; the static ones are carried."""
    _, static, _ = closed_loop("static", 300)
    est = tr.estimates_of(static)
    assert est is not None and math.isnan(est.friction[2]) and math.isnan(est.friction[3])
    both = MracController(params("both"))
    start = both.friction_estimates()
    both.theta = tr.theta_from_estimates(both, est)
    f = both.friction_estimates()
    assert f[:2] == pytest.approx(est.friction[:2], abs=1e-12)
    assert f[2:] == pytest.approx(start[2:], abs=1e-12)


def test_fresh_estimates_are_the_new_controllers_own_start() -> None:
    """carried=None: the new MRAC starts from its configured θ̂ (what `estimates: fresh` is)."""
    _, old, _ = closed_loop("both", 200)
    new_p = params("static")
    to = tr.take_over(old, new_p, r_mm=50.0, y_mm=50.0, w_target=0.0, carried=None)
    assert isinstance(to.controller, MracController)
    assert tr.capture(to.controller)["theta"] == list(MracController(new_p).theta)


def test_estimates_of_a_pid_are_none_and_merging_keeps_the_older_friction() -> None:
    assert tr.estimates_of(make_controller(params("pid"))) is None
    older = tr.Estimates((1.0, 2.0, 3.0), (0.1, 0.2, 0.3, 0.4))
    newer = tr.Estimates((4.0, 5.0, 6.0), (0.5, math.nan, math.nan, 0.8))
    merged = tr.merge_estimates(newer, older)
    assert merged == tr.Estimates((4.0, 5.0, 6.0), (0.5, 0.2, 0.3, 0.8))
    assert tr.merge_estimates(None, older) is older
    assert tr.Estimates.from_dict(json.loads(json.dumps(newer.as_dict()))).friction[3] == 0.8


def test_parameters_round_trip_as_data() -> None:
    """params_to_dict -> JSON -> params_from_dict gives equal parameters (the checkpoint and
    the mode_switched event carry them)."""
    p = replace(
        params("static"),
        initial_theta=(1.0, -0.5, 0.02, 0.9, -1.5, 0.01, -0.03),
    )
    back = tr.params_from_dict(json.loads(json.dumps(tr.params_to_dict(p))))
    assert back == p
    assert tr.params_from_dict(json.loads(json.dumps(tr.params_to_dict(params("pid"))))) == params(
        "pid"
    )


def test_loading_a_state_of_another_mode_is_refused() -> None:
    state = tr.capture(make_controller(params("both")))
    with pytest.raises(ValueError, match="mode 'both' cannot be loaded into mode 'static'"):
        tr.load(make_controller(params("static")), state)
