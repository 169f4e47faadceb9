"""Controller state: capture, exact restore, and bumpless take-over by another mode (pure).

A controller's dynamic state (the reference model's x(k), x(k-1), r(k-1), the histories, the
MRAC's θ̂ and rest-guard state, the PID's integrator and derivative filter) is captured as
plain data (`capture`, JSON-ready floats) and restored bit for bit (`restore`): hydrod logs
it where an experiment starts, so that `hydrod replay` can start from the carried values.

`take_over` initialises a controller of another mode (or other gains) from the running one,
so that switching does not bump the valve. The switch happens inside a cycle, after y(k) has
been measured: the old controller's command for this cycle, `w_target`, is known (the core
computes it on a clone), and the new controller is prepared so that its own step gives it:

1. Shared state is handed on: the reference-model state (every mode tracks the same model),
   y(k-1), y(k-2), w(k-1), w(k-2) (the applied commands) and the friction indicators of the
   last two samples (the old MRAC's own, or computed from the history for a PID), the rest
   hold, and the number of samples since the reset (the MRAC adapts from its first step when
   its regressor has a real past).
2. Estimates (MRAC): `carried` (an `Estimates`): the linear entries θ̂0..2 = (1/b0, a2/b0,
   -b1/b0), shared by every MRAC mode, and the friction estimates f̂_s±, f̂_c± mapped onto
   the new mode's friction columns (derivation §3, §5; `friction_theta`), a value the old
   mode did not estimate taken from the new controller's own start; then projected. Without
   `carried` the new controller starts from its own initial θ̂ ("fresh").
3. What is left of the mismatch is absorbed where each law has its free state:
   - PID: the integrator, I(k) = w_target - kp·e(k) - D(k) (classic bumpless transfer);
   - MRAC: the reference model. The one-step-ahead law makes y(k+1) = x(k+1); shifting the
     model's state (x(k), x(k-1)) by δ moves x(k+1) by (a1+a2)·δ, so δ is chosen for
     x(k+1) = the position the old command leads to. The model then decays back to the
     reference with its own dynamics (ζ = 1: no overshoot). The friction compensation is
     piecewise constant in δ (break-away direction, rest hold), so each branch's δ is solved
     and checked by a trial step on a clone; the smallest consistent δ wins. At rest inside
     the break-away band no branch may reach the target (the MRAC's σ jumps from -f̂_s- to
     +f̂_s+); with the rest guard the transfer then starts in the rest hold (no static
     compensation this sample), which the guard leaves by its own rule.
   The estimator's update does not depend on the reference model, so the shift changes no
   adaptation; the MRAC's stored w(k-1) is the command it applied.

A transfer to the same mode and gains copies the state and changes nothing: the new
controller continues the old one bit for bit (a spec checks it).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hydrod.control.base import Controller, ReferenceModelState
from hydrod.control.factory import make_controller
from hydrod.control.mrac import MracController, friction_theta
from hydrod.control.params import ControllerParams
from hydrod.control.pid import PidController

NAN = math.nan

#: A trial step within this of the target counts as reaching it (float rounding of u + σ).
TOLERANCE_VOLTS = 1e-9

# The MRAC's dynamic state (set in reset() and step()), besides θ̂ and the reference model;
# an MRAC that works relative to the position it was reset at also has `_origin` (OPTIONAL:
# handed on and captured when the controller has it), a PID with feed-forward `_x_prev`.
_MRAC_FIELDS: tuple[str, ...] = (
    "_y1",
    "_y2",
    "_w1",
    "_w2",
    "_rest1",
    "_p1",
    "_hold_r",
    "_hold_out",
    "_since_reset",
)
_MRAC_FLAGS: tuple[str, ...] = ("_hold", "_initialised")
_MRAC_TUPLES: tuple[str, ...] = ("_ind1", "_ind2")
_PID_FIELDS: tuple[str, ...] = ("_e_prev", "_d", "_integral")
_OPTIONAL: tuple[str, ...] = ("_origin", "_x_prev")


@dataclass(frozen=True, slots=True)
class Estimates:
    """What the adaptation has learned, independent of the mode's columns.

    `alpha`: θ̂0..2 = (1/b0, a2/b0, -b1/b0), shared by every MRAC mode; `friction`:
    (f̂_s+, f̂_s-, f̂_c+, f̂_c-) in V, NaN where the mode did not estimate one.
    """

    alpha: tuple[float, float, float]
    friction: tuple[float, float, float, float]

    def as_dict(self) -> dict[str, Any]:
        return {
            "alpha": list(self.alpha),
            "friction_volts": [_json_float(v) for v in self.friction],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Estimates:
        a = [float(v) for v in data["alpha"]]
        f = [NAN if v is None else float(v) for v in data["friction_volts"]]
        if len(a) != 3 or len(f) != 4:
            raise ValueError(f"estimates {dict(data)!r}: need 3 alpha and 4 friction values")
        return cls((a[0], a[1], a[2]), (f[0], f[1], f[2], f[3]))


@dataclass(frozen=True, slots=True)
class History:
    """What the cycle core saw of the last commanded samples, newest first: the measured
    y (mm) and the controller's applied command w (V). Used where the old controller does not
    keep it (a PID hands over to an MRAC)."""

    y_mm: tuple[float, ...] = ()
    w_volts: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class TakeOver:
    """A prepared controller (step it with this cycle's r, y) and how the bump was absorbed."""

    controller: Controller
    #: MRAC: the reference-model shift δ (mm); PID: the integrator set (V); 0: nothing to do
    absorbed: float
    method: str  # "none" | "reference_shift" | "rest_hold" | "integrator" | "closest"


def _json_float(v: float) -> float | None:
    return v if math.isfinite(v) else None


# ---- capture / restore ---------------------------------------------------------------------


def _ref_state(c: Controller) -> ReferenceModelState:
    ref = getattr(c, "_ref", None)
    if not isinstance(ref, ReferenceModelState):
        raise TypeError(f"{type(c).__name__}: no reference-model state to hand on")
    return ref


def capture(controller: Controller) -> dict[str, Any]:
    """The controller's whole dynamic state as JSON-ready data (restore() inverts it)."""
    ref = _ref_state(controller)
    out: dict[str, Any] = {
        "kind": "pid" if isinstance(controller, PidController) else "mrac",
        "ref": [ref.x, ref.x_prev, ref.r_prev],
    }
    if isinstance(controller, MracController):
        out["mode"] = controller.mode
        out["theta"] = list(controller.theta)
        for name in _MRAC_FIELDS:
            out[name] = float(getattr(controller, name))
        for name in _MRAC_FLAGS:
            out[name] = bool(getattr(controller, name))
        for name in _MRAC_TUPLES:
            out[name] = list(getattr(controller, name))
    elif isinstance(controller, PidController):
        out["mode"] = "pid"
        for name in _PID_FIELDS:
            out[name] = float(getattr(controller, name))
        out["_initialised"] = bool(controller._initialised)
    else:
        raise TypeError(f"{type(controller).__name__}: no state capture for this controller")
    for name in _OPTIONAL:
        if hasattr(controller, name):
            out[name] = float(getattr(controller, name))
    return out


def load(controller: Controller, state: Mapping[str, Any]) -> None:
    """Put a captured state into a controller of the same kind and mode (bit for bit)."""
    mode = state.get("mode")
    own = "pid" if isinstance(controller, PidController) else getattr(controller, "mode", None)
    if mode != own:
        raise ValueError(f"captured state of mode {mode!r} cannot be loaded into mode {own!r}")
    ref = _ref_state(controller)
    ref.x, ref.x_prev, ref.r_prev = (float(v) for v in state["ref"])
    if isinstance(controller, MracController):
        theta = [float(v) for v in state["theta"]]
        if len(theta) != controller.n_params:
            raise ValueError(
                f"captured theta has {len(theta)} entries, mode {mode!r} has {controller.n_params}"
            )
        controller.theta = theta
        for name in _MRAC_FIELDS:
            value = float(state[name])
            setattr(
                controller, name, int(value) if name in ("_hold_out", "_since_reset") else value
            )
        for name in _MRAC_FLAGS:
            setattr(controller, name, bool(state[name]))
        for name in _MRAC_TUPLES:
            values = tuple(float(v) for v in state[name])
            if len(values) != 4:
                raise ValueError(f"captured {name} must have 4 indicators, got {values!r}")
            setattr(controller, name, values)
    else:
        for name in _PID_FIELDS:
            setattr(controller, name, float(state[name]))
        controller._initialised = bool(state["_initialised"])  # type: ignore[attr-defined]
    for name in _OPTIONAL:
        if name in state:
            setattr(controller, name, float(state[name]))


def restore(params: ControllerParams, state: Mapping[str, Any]) -> Controller:
    """A controller built from `params` with the captured `state` (exact)."""
    controller = make_controller(params)
    load(controller, state)
    return controller


def clone(controller: Controller, params: ControllerParams) -> Controller:
    """An independent copy (built from `params`, the ones `controller` was built from) with the
    same state: a trial step on it leaves the original as it was."""
    return restore(params, capture(controller))


def estimates_of(controller: Controller) -> Estimates | None:
    """The MRAC's learned values in mode-independent form; None for a PID."""
    if not isinstance(controller, MracController):
        return None
    th = controller.theta
    return Estimates((th[0], th[1], th[2]), controller.friction_estimates())


def initial_estimates(params: ControllerParams) -> Estimates | None:
    """The estimates an MRAC of `params` starts from (None for the PID)."""
    if params.mode == "pid":
        return None
    return estimates_of(MracController(params))


def merge_estimates(newer: Estimates | None, older: Estimates | None) -> Estimates | None:
    """`newer`, with the friction values it lacks (NaN) taken from `older`."""
    if newer is None:
        return older
    if older is None:
        return newer
    friction = tuple(
        n if math.isfinite(n) else o for n, o in zip(newer.friction, older.friction, strict=True)
    )
    return Estimates(newer.alpha, (friction[0], friction[1], friction[2], friction[3]))


def theta_from_estimates(controller: MracController, est: Estimates) -> list[float]:
    """θ̂ of `controller`'s mode from mode-independent estimates (NaN friction: the
    controller's own start values), projected onto its set."""
    own = controller.friction_estimates()
    f = [
        e if math.isfinite(e) else (o if math.isfinite(o) else 0.0)
        for e, o in zip(est.friction, own, strict=True)
    ]
    beta = -est.alpha[2]
    cur, dl = friction_theta(
        controller.cur_columns, controller.del_columns, beta, f[0], f[1], f[2], f[3]
    )
    theta = [est.alpha[0], est.alpha[1], est.alpha[2], *cur, *dl]
    controller._project(theta)
    return theta


# ---- take-over -----------------------------------------------------------------------------


def take_over(
    old: Controller,
    params: ControllerParams,
    *,
    r_mm: float,
    y_mm: float,
    w_target: float,
    carried: Estimates | None,
    history: History = History(),
    same_theta: bool = True,
) -> TakeOver:
    """A controller of `params` initialised from `old` (module docstring) so that its step
    with (r_mm, y_mm) gives `w_target`, the old controller's command for this sample.

    `old` must not yet have been stepped with this sample. `carried`: the estimates to start
    an MRAC from (None: its own initial θ̂); with `same_theta` an old MRAC of the same mode
    hands on its θ̂ itself (exact, not through the estimates' round trip); `history`: the
    core's record of the last commanded samples, for what `old` does not keep.
    """
    new = make_controller(params)
    _hand_on(old, new, history)
    if isinstance(new, MracController):
        if (
            same_theta
            and carried is not None
            and isinstance(old, MracController)
            and old.mode == new.mode
        ):
            theta = list(old.theta)
            new._project(theta)
            new.theta = theta
        elif carried is not None:
            new.theta = theta_from_estimates(new, carried)
        return _absorb_mrac(new, params, r_mm, y_mm, w_target)
    assert isinstance(new, PidController)
    return _absorb_pid(new, params, r_mm, y_mm, w_target)


def _origin(c: Controller) -> float:
    """Where the controller's positions are measured from (0: absolute)."""
    return float(getattr(c, "_origin", 0.0))


def _hand_on(old: Controller, new: Controller, history: History) -> None:
    """Reference model and histories (step 1 of the module docstring)."""
    ref_old, ref_new = _ref_state(old), _ref_state(new)
    if isinstance(new, MracController) and isinstance(old, MracController):
        for name in (*_MRAC_FIELDS, *_MRAC_FLAGS, *_MRAC_TUPLES):
            setattr(new, name, getattr(old, name))
        if hasattr(old, "_origin"):
            new._origin = old._origin  # type: ignore[attr-defined]
        ref_new.x, ref_new.x_prev, ref_new.r_prev = ref_old.x, ref_old.x_prev, ref_old.r_prev
        if not new._guard:
            new._hold = False
        return
    # Between kinds: through absolute positions (an MRAC may work relative to its origin).
    o_old = _origin(old)
    x, x_prev, r_prev = ref_old.x + o_old, ref_old.x_prev + o_old, ref_old.r_prev + o_old
    if isinstance(new, MracController):
        _mrac_from_history(new, old, history, (x, x_prev, r_prev))
        return
    assert isinstance(new, PidController)
    ref_new.x, ref_new.x_prev, ref_new.r_prev = x, x_prev, r_prev
    if isinstance(old, PidController):
        for name in (*_PID_FIELDS, "_x_prev"):
            if hasattr(old, name):
                setattr(new, name, getattr(old, name))
    else:
        assert isinstance(old, MracController)
        new._e_prev = x_prev - (old._y1 + o_old)  # e(k-1) = x(k-1) - y(k-1)
        new._d = 0.0
        new._integral = 0.0
        if hasattr(new, "_x_prev"):
            new._x_prev = x_prev  # x(k-1), for the acceleration feed-forward
    new._initialised = True


def _mrac_from_history(
    new: MracController, old: Controller, history: History, ref_abs: tuple[float, float, float]
) -> None:
    """An MRAC's past from the core's history of a PID's samples (y measured, w applied),
    the reference model from the PID's (absolute) one."""
    ys = list(history.y_mm)
    ws = list(history.w_volts)
    x, x_prev, r_prev = ref_abs
    y1 = ys[0] if ys else x
    # An MRAC that works relative to where it was reset: reset it here (where the rod was at
    # the last sample), all positions then relative to that.
    new.reset(y1)
    o = _origin(new)
    ref = new._ref
    ref.x, ref.x_prev, ref.r_prev = x - o, x_prev - o, r_prev - o
    if not ys:  # nothing commanded yet: at rest at the model's position
        return
    y2 = ys[1] if len(ys) > 1 else y1
    y3 = ys[2] if len(ys) > 2 else y2
    w1 = ws[0] if ws else 0.0
    w2 = ws[1] if len(ws) > 1 else 0.0

    def indicators(dy: float, w: float) -> tuple[float, float, float, float]:
        s = 1.0 if _at_rest(new, dy) else 0.0
        p = 1.0 if w < 0.0 else 0.0  # the direction of the applied force
        q = 1.0 if dy < 0.0 else 0.0
        return (s, p * s, 1.0 - s, q * (1.0 - s))

    new._y1, new._y2, new._w1, new._w2 = y1 - o, y2 - o, w1, w2
    new._ind1 = indicators(y1 - y2, w1)
    new._ind2 = indicators(y2 - y3, w2)
    new._rest1 = new._ind1[0]
    new._p1 = 1.0 if w1 < 0.0 else 0.0
    new._hold = False
    new._hold_r = y1 - o
    new._hold_out = 0
    # The estimator needs y(k-2), w(k-2) and χ(k-2) from a real past (mrac.py).
    new._since_reset = min(len(ys), len(ws), 3)
    new._initialised = True


def _at_rest(c: MracController, dy_mm: float) -> bool:
    """The MRAC's own "velocity zero" decision on an increment (whole counts where it
    decides on counts, else the threshold in mm)."""
    zero_counts = getattr(c, "_zero_counts", None)
    if zero_counts is not None:
        n = round(dy_mm / c.params.encoder_quantum_mm)
        return bool(-zero_counts <= n <= zero_counts)
    zero_mm = float(getattr(c, "_dy_zero"))  # noqa: B009 - the older MRAC's name
    return -zero_mm <= dy_mm <= zero_mm


def _trial(
    base: MracController,
    params: ControllerParams,
    r_mm: float,
    y_mm: float,
    shift_mm: float,
    rest_hold: bool = False,
) -> tuple[float, MracController]:
    c = clone(base, params)
    assert isinstance(c, MracController)
    _shift(c, shift_mm, r_mm if rest_hold else None)
    return c.step(r_mm, y_mm), c


def _shift(c: MracController, shift_mm: float, hold_r: float | None) -> None:
    ref = c._ref
    ref.x += shift_mm
    ref.x_prev += shift_mm
    if hold_r is not None:  # start in the rest hold, entered on this r (in its own frame)
        c._hold, c._hold_r, c._hold_out = True, hold_r - _origin(c), 0


def _absorb_mrac(
    new: MracController, params: ControllerParams, r_mm: float, y_mm: float, w_target: float
) -> TakeOver:
    w0, c0 = _trial(new, params, r_mm, y_mm, 0.0)
    if abs(w0 - w_target) <= TOLERANCE_VOLTS:
        return TakeOver(new, 0.0, "none")
    t = c0.telemetry()
    th = c0.theta  # after this sample's estimator update, which the shift does not change
    ref = params.reference
    slope = th[0] * (ref.a1 + ref.a2)  # du/dδ
    u0 = t.u_volts
    s, s1, q_star = t.ind_s, t.ind_s1, t.ind_q_star
    c_first = 3
    best: tuple[float, float, str] | None = None  # (|w - target|, δ, method)
    s_options = (s, 0.0) if (new._guard and s == 1.0) else (s,)
    for s_applied in s_options:
        for p in (0.0, 1.0):
            ind = (s_applied, p * s_applied, s1, q_star)
            sigma = sum(th[c_first + j] * ind[i] for j, i in enumerate(new._cur_idx))
            shift = (w_target - sigma - u0) / slope
            w, _ = _trial(new, params, r_mm, y_mm, shift)
            miss = abs(w - w_target)
            if best is None or (miss, abs(shift)) < (best[0], abs(best[1])):
                best = (miss, shift, "reference_shift")
    assert best is not None
    if best[0] > TOLERANCE_VOLTS and new._guard and s == 1.0:
        # At rest inside the break-away band: start in the rest hold (no static compensation
        # this sample; a held sample at rest is not adapted on, so u is the held trial's).
        _, held = _trial(new, params, r_mm, y_mm, 0.0, rest_hold=True)
        shift = (w_target - held.telemetry().u_volts) / (held.theta[0] * (ref.a1 + ref.a2))
        w, _ = _trial(new, params, r_mm, y_mm, shift, rest_hold=True)
        if abs(w - w_target) < best[0]:
            _shift(new, shift, r_mm)
            return TakeOver(
                new, shift, "rest_hold" if abs(w - w_target) <= TOLERANCE_VOLTS else "closest"
            )
    miss, shift, method = best
    _shift(new, shift, None)
    return TakeOver(new, shift, method if miss <= TOLERANCE_VOLTS else "closest")


def _absorb_pid(
    new: PidController, params: ControllerParams, r_mm: float, y_mm: float, w_target: float
) -> TakeOver:
    trial = clone(new, params)
    w0 = trial.step(r_mm, y_mm)
    if abs(w0 - w_target) <= TOLERANCE_VOLTS:
        return TakeOver(new, 0.0, "none")
    # u = kp·e + I + D: with I = 0 the trial's u is the rest; I makes up the difference.
    probe = clone(new, params)
    assert isinstance(probe, PidController)
    probe._integral = 0.0
    probe.step(r_mm, y_mm)
    u_rest = probe.telemetry().u_volts
    new._integral = w_target - u_rest
    return TakeOver(new, new._integral, "integrator")


# ---- parameters as data --------------------------------------------------------------------


def params_to_dict(params: ControllerParams) -> dict[str, Any]:
    """`params` as JSON-ready data (`params_from_dict` rebuilds them exactly)."""
    return _dc_to_data(params)  # type: ignore[no-any-return]


def params_from_dict(data: Mapping[str, Any]) -> ControllerParams:
    """The ControllerParams of `params_to_dict` (validated again on construction)."""
    return _dc_from_data(ControllerParams, data)  # type: ignore[no-any-return]


def _dc_to_data(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _dc_to_data(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_dc_to_data(v) for v in obj]
    return obj


def _dc_from_data(cls: type, data: Mapping[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name not in data:
            continue  # derived on construction, or a field this log's hydrod did not have
        kwargs[f.name] = _typed(hints[f.name], data[f.name])
    return cls(**kwargs)


def _typed(hint: Any, value: Any) -> Any:
    if value is None:
        return None
    for option in typing.get_args(hint) or (hint,):
        if dataclasses.is_dataclass(option) and isinstance(value, Mapping):
            return _dc_from_data(option, value)  # type: ignore[arg-type]
    if isinstance(value, list):
        return tuple(value)
    return value
