"""The identification experiments (paper Fig. 8 and Table 1), each driving a `Session`.

* `breakaway`: from rest, ramp the valve command until the encoder moves (static friction,
  Fig. 8a), then hold it for a short creep to read the friction force from the pressures;
* `excite`: keep the mass moving around a centre (a relay on position with a PRBS dither)
  and record it for the least-squares fit of a1, a2, b0, b1 (Table 1);
* `constant_velocity`: drive at a steady speed, hold the command constant and measure the
  speed and the force (Coulomb and viscous friction, Fig. 8b);
* `move_to`, `brake`, `settle`: positioning between experiments.

The motion controllers here (`VelocityController`) use the model identified so far; they only
place and pace the experiments: every reported value comes from a measurement.
"""

from __future__ import annotations

import itertools
import math
import statistics
from dataclasses import dataclass

from hydrod.identify.fit import fit_line
from hydrod.identify.session import IdentificationError, Session

# ---- a model-based velocity loop (for positioning and constant-velocity runs) ------------


@dataclass(frozen=True, slots=True)
class DirModel:
    """One direction's linear block and friction (volts, magnitudes)."""

    a: float
    b0: float
    b1: float
    f_s_volts: float
    f_c_volts: float


@dataclass(frozen=True, slots=True)
class MotionModel:
    """What the motion loops need, per direction of motion."""

    pos: DirModel
    neg: DirModel

    def for_direction(self, direction: float) -> DirModel:
        return self.pos if direction > 0 else self.neg


class VelocityController:
    """One-step velocity loop on the model: D(k+1) → D(k) + g·(D_ref − D(k)), plus integral.

    Inverts D(k+1) = a D(k) + b0 m(k) + b1 m(k−1) for m(k) with the model of the direction
    asked for, and adds the friction (static at rest, Coulomb while moving) to get the valve
    command; clamped to ±w_max. The integral corrects the model's error in the speed; it is
    bounded and cleared when the requested direction changes (no wind-up across a reversal).
    """

    def __init__(
        self,
        model: MotionModel,
        moving_mm: float,
        w_max_volts: float,
        gain: float = 0.5,
        integral_gain: float = 0.2,
    ) -> None:
        for md in (model.pos, model.neg):
            if md.b0 + md.b1 <= 0:
                raise IdentificationError(
                    f"identified b0 + b1 = {md.b0 + md.b1!r} is not positive: a positive valve "
                    "command must extend the cylinder (check the valve and encoder polarity)"
                )
        self.model = model
        self.moving_mm = moving_mm
        self.w_max = w_max_volts
        self.gain = gain
        self.integral_gain = integral_gain
        self._int_max = 0.5 * max(model.pos.f_s_volts, model.neg.f_s_volts) + 0.5
        self._m_prev = 0.0
        self._m_int = 0.0
        self._ref_sign = 0

    def reset(self) -> None:
        self._m_prev = 0.0
        self._m_int = 0.0
        self._ref_sign = 0

    def stopping_distance_mm(self, d_mm: float) -> float:
        """How far the model says the rod travels while this loop brakes it from D = d_mm
        (the loop's own law, saturated at ±w_max): the margin a run must leave to an end."""
        direction = 1 if d_mm > 0 else -1
        md = self.model.for_direction(direction)
        d, m_prev, travelled = abs(d_mm), 0.0, 0.0
        fc = md.f_c_volts
        for _ in range(200):
            if d <= self.moving_mm:
                break
            m = (d * (1 - self.gain) - md.a * d - md.b1 * m_prev) / max(md.b0, 1e-9)
            m = max(m, -self.w_max - fc)  # the command saturates; friction helps braking
            d = max(md.a * d + md.b0 * m + md.b1 * m_prev, 0.0)
            m_prev = m
            travelled += d
        return travelled

    def __call__(self, d_mm: float, d_ref_mm: float) -> float:
        ref_sign = (d_ref_mm > 0) - (d_ref_mm < 0)
        moving = abs(d_mm) > self.moving_mm
        if ref_sign != self._ref_sign or not moving:
            # At rest the break-away compensation acts, not the speed integral.
            self._m_int = 0.0
            self._ref_sign = ref_sign
        md = self.model.for_direction(d_ref_mm if ref_sign else d_mm)
        d_des = d_mm + self.gain * (d_ref_mm - d_mm)
        # A model with b0 near zero (b1 carrying the gain) must not blow up the command.
        b0 = max(md.b0, 0.25 * (md.b0 + md.b1))
        m = (d_des - md.a * d_mm - md.b1 * self._m_prev) / b0
        if moving and ref_sign and abs(d_ref_mm - d_mm) <= 0.2 * abs(d_ref_mm):
            # Conditional integration: only near the target speed (no wind-up while the
            # one-step law is still accelerating the mass).
            self._m_int += self.integral_gain * (d_ref_mm - d_mm) / (md.b0 + md.b1)
            self._m_int = min(max(self._m_int, -self._int_max), self._int_max)
        m += self._m_int
        if moving:
            f = self.model.for_direction(d_mm)
            fric = f.f_c_volts if d_mm > 0 else -f.f_c_volts
        elif m > 0:
            fric = self.model.pos.f_s_volts
        elif m < 0:
            fric = -self.model.neg.f_s_volts
        else:
            fric = 0.0
        w = min(max(m + fric, -self.w_max), self.w_max)
        self._m_prev = w - fric if (moving or w != 0.0) else 0.0
        return w


def settle(session: Session, still_samples: int = 5, max_samples: int = 600) -> None:
    """Valve null until the encoder has not changed for `still_samples` periods."""
    still = 0
    for _ in range(max_samples):
        session.step(0.0)
        still = still + 1 if abs(session.d_mm) < 0.5 * session.q_mm else 0
        if still >= still_samples:
            return
    raise IdentificationError(
        f"the rod did not come to rest within {max_samples} samples with the valve null "
        f"(last displacement {session.d_mm:.4f} mm per sample)"
    )


def brake(session: Session, ctl: VelocityController | None, max_samples: int = 200) -> None:
    """Stop the motion (actively with the velocity loop when a model exists), then settle."""
    if ctl is not None:
        for _ in range(max_samples):
            if abs(session.d_mm) <= ctl.moving_mm:
                break
            session.step(ctl(session.d_mm, 0.0))
    settle(session)


def move_to(
    session: Session,
    ctl: VelocityController,
    target_mm: float,
    v_max_mm_s: float,
    tol_mm: float = 0.5,
    approach_s: float = 0.8,
    max_samples: int = 3000,
) -> None:
    """Bring the rod to rest within `tol_mm` of `target_mm` (trapezoid-like speed limit)."""
    lim = session.limits
    if not lim.position_min_mm < target_mm < lim.position_max_mm:
        raise IdentificationError(
            f"move target {target_mm:.2f} mm outside the soft limits "
            f"[{lim.position_min_mm:g}, {lim.position_max_mm:g}] mm"
        )
    T = session.period_s
    for _attempt in range(5):
        ctl.reset()
        for _ in range(max_samples):
            e = target_mm - session.last.y_mm
            if abs(e) <= tol_mm:
                break
            v_ref = max(min(e / approach_s, v_max_mm_s), -v_max_mm_s)
            session.step(ctl(session.d_mm, v_ref * T))
        else:
            raise IdentificationError(
                f"positioning to {target_mm:.2f} mm did not converge in {max_samples} samples "
                f"(at {session.last.y_mm:.2f} mm)"
            )
        brake(session, ctl)
        if abs(target_mm - session.last.y_mm) <= 3 * tol_mm:
            return
    raise IdentificationError(
        f"positioning to {target_mm:.2f} mm: still {target_mm - session.last.y_mm:.2f} mm off "
        "after 5 attempts"
    )


# ---- break-away (static friction, Fig. 8a) ---------------------------------------------------


@dataclass(frozen=True, slots=True)
class Breakaway:
    """One break-away test: the command and the piston force at which the rod first moved."""

    position_mm: float
    direction: int  # +1 extending, −1 retracting
    volts: float  # magnitude, ramp latency corrected
    force_n: float | None  # magnitude, from the pressures
    first_motion_command_volts: float  # magnitude of the command that produced first motion
    ramp_volts_per_sample: float
    samples: int


def breakaway(
    session: Session,
    direction: int,
    ramp_volts_per_sample: float,
    start_volts: float = 0.0,
    detect_counts: int = 3,
    creep_samples: int = 50,
    creep_speed_mm_s: float = 1.0,
    min_creep_samples: int = 10,
) -> Breakaway:
    """Ramp from rest in `direction` until the encoder moves `detect_counts` counts.

    The break-away command is the command of the first period after which the encoder moved
    at all, minus half a ramp step (the true value lies within the last step). Then the
    command is held: if the rod creeps on below `creep_speed_mm_s` for at least
    `min_creep_samples` periods (a hydraulic drive: once the valve opens, the pressure builds
    to break-away within one period and the rod slides quasi-statically, far below the
    Stribeck velocity), the break-away force is the mean piston force while creeping; if it
    accelerates away instead (friction drops to Coulomb at once, as in the table1 model), it
    is the force the friction held at rest, extrapolated along the ramp to the break-away
    command.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction={direction!r}: must be +1 or -1")
    if not ramp_volts_per_sample > 0:
        raise ValueError(f"ramp_volts_per_sample={ramp_volts_per_sample!r}: must be > 0")
    start = max(0.0, start_volts)
    n0 = session.samples
    for _retry in range(4):
        settle(session)
        position = session.last.y_mm
        commands, held, first = _ramp_to_motion(
            session, direction, ramp_volts_per_sample, start, detect_counts
        )
        if first == 0 and start > 0:
            # Moved on the very first command: the start was already beyond break-away.
            brake(session, None)
            start *= 0.5
            continue
        creep = _creep(session, direction, commands[-1], creep_samples, creep_speed_mm_s)
        session.step(0.0)
        settle(session)
        force: float | None = None
        if len(creep) >= min_creep_samples:
            force = statistics.fmean(creep)
        elif held:
            force = _held_force_at(held, commands[first])
        return Breakaway(
            position_mm=position,
            direction=direction,
            volts=max(commands[first] - 0.5 * ramp_volts_per_sample, 0.0),
            force_n=force,
            first_motion_command_volts=commands[first],
            ramp_volts_per_sample=ramp_volts_per_sample,
            samples=session.samples - n0,
        )
    raise IdentificationError(
        f"break-away at {session.last.y_mm:.1f} mm: the rod moved on the first command even "
        "from a start of 0 V (it was not at rest)"
    )


def _ramp_to_motion(
    session: Session, direction: int, ramp_volts_per_sample: float, start: float, detect_counts: int
) -> tuple[list[float], list[tuple[float, float]], int]:
    """Ramp from `start` until the encoder moved `detect_counts` counts: (the commands sent,
    the (command, force) pairs while still at rest, the index of the first that moved it)."""
    q = session.q_mm
    w_max = session.limits.max_valve_volts
    y0 = session.last.y_mm
    w = start
    commands: list[float] = []
    held: list[tuple[float, float]] = []
    first: int | None = None
    while True:
        if w > w_max:
            brake(session, None)
            raise IdentificationError(
                f"no break-away {'extending' if direction > 0 else 'retracting'} at "
                f"{y0:.1f} mm up to the maximum valve command {w_max:g} V"
            )
        m = session.step(direction * w)
        commands.append(w)
        moved = abs(m.y_mm - y0)
        if moved < 0.5 * q:
            f = session.force_n(m)
            if f is not None:
                held.append((w, direction * f))
        elif first is None:
            first = len(commands) - 1
        if moved >= detect_counts * q - 1e-12:
            assert first is not None
            return commands, held, first
        w += ramp_volts_per_sample


def _creep(
    session: Session, direction: int, w: float, creep_samples: int, creep_speed_mm_s: float
) -> list[float]:
    """Hold the break-away command `w`: the piston forces while the rod creeps on below
    `creep_speed_mm_s` (stops at once if it accelerates away)."""
    T = session.period_s
    creep: list[float] = []
    for _ in range(creep_samples):
        if abs(session.d_mm) > creep_speed_mm_s * T:
            break
        m = session.step(direction * w)
        d = session.d_mm
        f = session.force_n(m)
        if f is not None and 0 < direction * d <= creep_speed_mm_s * T:
            creep.append(direction * f)
    return creep


def _held_force_at(held: list[tuple[float, float]], w_break: float) -> float:
    """The held force extrapolated to the break-away command: a line through the (command,
    force) pairs at rest (the friction balances the drive, so it follows the ramp), which
    averages the pressure noise over the whole ramp instead of one sample."""
    if len(held) < 3 or len({w for w, _ in held}) < 2:
        return held[-1][1]
    line = fit_line([w for w, _ in held], [f for _, f in held])
    return line.slope * w_break + line.intercept


def fine_breakaway(
    session: Session,
    direction: int,
    coarse_ramp_volts_per_sample: float,
    fine_ramp_volts_per_sample: float,
    creep_samples: int = 50,
) -> Breakaway:
    """A coarse ramp from 0 V to find the region, then a fine ramp from 80 % of it."""
    coarse = breakaway(session, direction, coarse_ramp_volts_per_sample, 0.0, creep_samples=0)
    start = max(0.0, 0.8 * coarse.volts - coarse_ramp_volts_per_sample)
    fine = breakaway(
        session, direction, fine_ramp_volts_per_sample, start, creep_samples=creep_samples
    )
    return fine


# ---- excitation for the least-squares fit (Table 1) -----------------------------------------


def prbs(n: int, seed: int = 0x5A) -> list[int]:
    """±1 maximum-length sequence of a 7-bit LFSR (x^7 + x^6 + 1), period 127."""
    state = (seed & 0x7F) or 1
    out = []
    for _ in range(n):
        bit = ((state >> 6) ^ (state >> 5)) & 1
        state = ((state << 1) | bit) & 0x7F
        out.append(1 if bit else -1)
    return out


@dataclass(frozen=True, slots=True)
class ExcitationRecord:
    """y[k+1] is the response to w[k]; `in_leg[k]` is False for the braking commands."""

    y_mm: list[float]
    w_volts: list[float]
    in_leg: list[bool]
    legs: int
    excess_volts: dict[int, float]  # the final relay excess over break-away per direction


def excite(
    session: Session,
    center_mm: float,
    span_mm: float,
    f_s_pos_volts: float,
    f_s_neg_volts: float,
    legs: int = 12,
    max_leg_samples: int = 300,
    target_speed_mm_s: float = 20.0,
    brake_volts: float | None = None,
    seed: int = 0x5A,
) -> ExcitationRecord:
    """Relay on position with a PRBS dither: legs between centre ± span, braked reversals.

    In a leg towards direction d the command is d·(1.15 f_s,d + e_d + δ_d·prbs) with the dither
    δ_d = 0.15 f_s,d + e_d/2, so it never drops below break-away: the mass keeps moving, which
    is what the fit needs. The excess e_d adapts from leg to leg towards a mean leg speed of
    `target_speed_mm_s` (gain-free: nothing about the plant is assumed). Beyond the switch
    point a strong opposing command (`brake_volts`, default half the maximum) stops the mass
    before the next leg starts, so even a fast, heavy load reverses within a few mm.
    """
    lim = session.limits
    w_cap = 0.8 * lim.max_valve_volts
    brake_v = brake_volts if brake_volts is not None else 0.5 * lim.max_valve_volts
    fs = {1: f_s_pos_volts, -1: f_s_neg_volts}
    excess = {1: 0.15 * fs[1] + 0.05, -1: 0.15 * fs[-1] + 0.05}
    T = session.period_s
    ys = [session.last.y_mm]
    ws: list[float] = []
    in_leg: list[bool] = []
    bits = prbs(legs * max_leg_samples, seed)
    i_bit = 0
    direction = 1 if session.last.y_mm < center_mm else -1

    def record_step(w_volts: float, leg: bool) -> float:
        """One sample, recorded; returns the new position."""
        y_mm = session.step(w_volts).y_mm
        ws.append(session.w_last_volts)
        in_leg.append(leg)
        ys.append(y_mm)
        return y_mm

    for _leg in range(legs):
        y_leg0 = session.last.y_mm
        n = 0
        for n in range(1, max_leg_samples + 1):  # noqa: B007 - n is the leg length after
            e = excess[direction]
            dither = 0.15 * fs[direction] + 0.5 * e
            w = direction * min(1.15 * fs[direction] + e + dither * bits[i_bit], w_cap)
            i_bit += 1
            if direction * (record_step(w, True) - center_mm) > span_mm:
                break
        speed = abs(session.last.y_mm - y_leg0) / (n * T)
        # Brake: oppose until the motion has stopped or reversed.
        for _ in range(50):
            if direction * session.d_mm <= 0.5 * session.q_mm:
                break
            record_step(-direction * brake_v, False)
        if speed > 0:
            factor = min(max(target_speed_mm_s / speed, 0.5), 3.0)
            excess[direction] = min(
                max(excess[direction] * factor, 0.02), w_cap - 1.3 * fs[direction]
            )
        direction = -direction
    return ExcitationRecord(ys, ws, in_leg, legs, dict(excess))


class ShortWindowError(IdentificationError):
    """A constant-velocity run found too little stroke left for its measuring window."""


# ---- constant velocity (Coulomb + viscous, Fig. 8b) ------------------------------------------


@dataclass(frozen=True, slots=True)
class VelocityPoint:
    """A steady motion under a constant command: the command, the speed and the force."""

    direction: int
    w_volts: float  # signed constant command held over the window
    v_mm_s: float  # signed mean speed over the window
    force_n: float | None  # signed mean piston force over the window
    window_samples: int
    drift_fraction: float  # (v last third − v first third)/v: how steady it was
    ripple_mm: float  # RMS of the per-sample displacement about its linear trend (oscillation)

    def steady(self, period_s: float, q_mm: float, max_fraction: float = 0.001) -> bool:
        """Steady enough for Fig. 8b: the per-sample displacement varies by at most
        `max_fraction` of its mean (or 1.5 encoder counts, the quantisation floor)."""
        d_mean = abs(self.v_mm_s) * period_s
        return self.ripple_mm <= max(max_fraction * d_mean, 1.5 * q_mm)


def constant_velocity(
    session: Session,
    ctl: VelocityController,
    direction: int,
    speed_mm_s: float,
    start_mm: float,
    end_mm: float,
    max_window_samples: int = 100,
    min_window_samples: int = 8,
    max_accel_samples: int = 200,
) -> VelocityPoint:
    """From `start_mm` run towards `end_mm` at `speed_mm_s`; hold the command, measure.

    The velocity loop brings the speed to the target; once speed and command have settled,
    the command is frozen and the window runs
    for as long as the stroke allows (up to `max_window_samples`): the mean command, the mean
    speed and the mean piston force over the window are one point of the friction-velocity
    curve (Fig. 8b). In the window the command is constant: the settled loop's mean command.
    """
    T = session.period_s
    move_to(session, ctl, start_mm, v_max_mm_s=max(speed_mm_s, 5.0))
    ctl.reset()
    d_ref = direction * speed_mm_s * T
    latest_hold = end_mm - direction * (
        (min_window_samples + 2) * speed_mm_s * T + ctl.stopping_distance_mm(d_ref)
    )
    wv = _settle_speed(session, ctl, direction, d_ref, latest_hold, max_accel_samples)
    if wv is None:
        brake(session, ctl)
        raise ShortWindowError(
            f"constant-velocity run at {direction * speed_mm_s:.1f} mm/s: the speed had not "
            f"settled by {session.last.y_mm:.1f} mm, too late for a window before "
            f"{end_mm:.1f} mm"
        )
    # The window: the command is held constant at the settled loop's mean command.
    w_hold = statistics.fmean(wv[-8:])
    ys = [session.last.y_mm]
    forces: list[float] = []
    stop_at = end_mm - direction * (abs(session.d_mm) + ctl.stopping_distance_mm(session.d_mm))
    for _ in range(max_window_samples):
        if direction * (session.last.y_mm - stop_at) >= 0:
            break
        m = session.step(w_hold)
        ys.append(m.y_mm)
        f = session.force_n(m)
        if f is not None:
            forces.append(f)
    n = len(ys) - 1
    brake(session, ctl)
    if n < min_window_samples:
        raise ShortWindowError(
            f"constant-velocity run at {direction * speed_mm_s:.1f} mm/s: only {n} samples at "
            f"constant command before {end_mm:.1f} mm (need {min_window_samples}); lower the "
            "speed or widen the soft limits"
        )
    return _velocity_point(direction, w_hold, ys, forces, T)


def _settle_speed(
    session: Session,
    ctl: VelocityController,
    direction: int,
    d_ref: float,
    latest_hold: float,
    max_accel_samples: int,
) -> list[float] | None:
    """Run the velocity loop until speed and command have settled (the commands sent), or
    None when `latest_hold` or `max_accel_samples` came first."""
    ds: list[float] = []
    wv: list[float] = []
    for _ in range(max_accel_samples):
        w = ctl(session.d_mm, d_ref)
        session.step(w)
        ds.append(session.d_mm)
        wv.append(w)
        if len(ds) >= 10:
            # Steady: the speed has settled and so has the command; the command jitters by
            # the encoder quantum through the loop gain, which its tolerance allows for.
            tail_d = ds[-8:]
            tail_w = wv[-8:]
            tol_d = max(2.5 * session.q_mm, 0.005 * abs(d_ref))
            tol_w = max(
                0.003 * abs(statistics.fmean(tail_w)),
                0.002,
                4.0 * session.q_mm * ctl.gain / ctl.model.for_direction(direction).b0,
            )
            if (
                max(tail_d) - min(tail_d) <= tol_d
                and max(tail_w) - min(tail_w) <= tol_w
                and abs(statistics.fmean(tail_d) - d_ref) <= 0.05 * abs(d_ref)
            ):
                return wv
        if direction * (session.last.y_mm - latest_hold) >= 0:
            return None
    return None


def _velocity_point(
    direction: int, w_hold: float, ys: list[float], forces: list[float], T: float
) -> VelocityPoint:
    """The window's point of the friction-velocity curve, with its drift and ripple."""
    n = len(ys) - 1
    v = (ys[-1] - ys[0]) / (n * T)
    third = max(n // 3, 1)
    v_first = (ys[third] - ys[0]) / (third * T)
    v_last = (ys[-1] - ys[-1 - third]) / (third * T)
    drift = (v_last - v_first) / v if v != 0 else math.inf
    steps = [b - a for a, b in itertools.pairwise(ys)]
    ripple = 0.0
    if len(steps) > 2:
        # Ripple = what a straight line (a slow drift) does not explain: an oscillation.
        trend = fit_line(list(range(len(steps))), steps)
        ripple = trend.residual_rms
    return VelocityPoint(
        direction=direction,
        w_volts=w_hold,
        v_mm_s=v,
        force_n=statistics.fmean(forces) if forces else None,
        window_samples=n,
        drift_fraction=drift,
        ripple_mm=ripple,
    )
