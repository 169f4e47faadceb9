"""The identification sequence: break-away, excitation + least squares, positioning,
break-away at mid-stroke and near both ends, constant-velocity runs; then the result.

Order matters: the first (coarse) break-away needs no model; the relay excitation needs only
the break-away levels; the least-squares model then paces the positioning and the
constant-velocity runs. The valve is nulled on every way out (the caller closes the target).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass, field

from hydrod.identify.experiments import (
    Breakaway,
    DirModel,
    MotionModel,
    ShortWindowError,
    VelocityController,
    VelocityPoint,
    breakaway,
    constant_velocity,
    excite,
    fine_breakaway,
    move_to,
    settle,
)
from hydrod.identify.fit import ArxFit, FitError, LineFit, fit_arx_friction, fit_line
from hydrod.identify.session import IdentificationError, PistonAreas, SafetyLimits, Session
from hydrod.identify.target import IdentTarget
from hydrod.progress import ProgressSink


@dataclass(frozen=True, slots=True)
class IdentOptions:
    """Tuning of the experiments; the defaults suit a 10 Hz rig."""

    coarse_ramp_volts_s: float = 0.5  # 0.05 V per sample at 10 Hz
    fine_ramp_volts_s: float = 0.05
    detect_counts: int = 3  # "the encoder moved": this many counts from rest
    moving_threshold_counts: int = 11  # |Δcount| per sample above this = moving (LS rows)
    end_margin_mm: float = 10.0  # the end break-away tests sit this far inside the soft limits
    guard_mm: float = 8.0  # experiments keep this far from the soft limits
    excitation_legs: int = 12
    excitation_target_speed_mm_s: float = 20.0
    velocity_steps: int = 2  # speeds per direction, evenly from min to max
    velocity_repeats: int = 12  # runs per speed and direction (averages the pressure noise)
    #: lowest speed of the Coulomb/viscous fit: above the Stribeck region (the paper saw
    #: static friction dominate below about 8 mm/s; below ~2x that the motion is unstable)
    min_speed_mm_s: float = 20.0
    max_speed_mm_s: float = 100.0
    velocity_min_window_samples: int = 10
    seed: int = 0x5A

    def __post_init__(self) -> None:
        for name in (
            "coarse_ramp_volts_s",
            "fine_ramp_volts_s",
            "end_margin_mm",
            "guard_mm",
            "excitation_target_speed_mm_s",
            "max_speed_mm_s",
            "min_speed_mm_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: must be a positive number")
        if self.fine_ramp_volts_s >= self.coarse_ramp_volts_s:
            raise ValueError(
                f"fine_ramp_volts_s={self.fine_ramp_volts_s!r}: must be below "
                f"coarse_ramp_volts_s={self.coarse_ramp_volts_s!r}"
            )
        if self.velocity_steps < 2:
            raise ValueError(f"velocity_steps={self.velocity_steps!r}: need at least 2 speeds")
        if self.velocity_repeats < 1:
            raise ValueError(f"velocity_repeats={self.velocity_repeats!r}: must be >= 1")


@dataclass(frozen=True, slots=True)
class DirectionFit:
    """Fig. 8b for one direction: v = K·(w − f_c) in volts, F = F_c + B·|v| in N."""

    direction: int
    K_mm_s_per_volt: float
    f_c_volts: float
    volts_residual_mm_s: float
    F_c_n: float | None
    B_n_s_per_mm: float | None
    force_residual_n: float | None
    points_used: int
    points_rejected: int  # runs that were not steady


@dataclass(slots=True)
class IdentificationResult:
    period_s: float
    arx: ArxFit
    coarse: list[Breakaway] = field(default_factory=list)
    breakaways: list[Breakaway] = field(default_factory=list)  # mid + ends, fine ramp
    velocity_points: list[VelocityPoint] = field(default_factory=list)
    velocity_fits: dict[int, DirectionFit] = field(default_factory=dict)
    mid_mm: float = 0.0
    samples: int = 0

    def breakaway_at(self, position_mm: float, direction: int) -> Breakaway:
        cands = [b for b in self.breakaways if b.direction == direction]
        if not cands:
            raise IdentificationError(f"no break-away test in direction {direction:+d}")
        return min(cands, key=lambda b: abs(b.position_mm - position_mm))

    # The controller's nominal values: static friction at mid-stroke, Coulomb from Fig. 8b.
    @property
    def f_s_pos_volts(self) -> float:
        return self.breakaway_at(self.mid_mm, 1).volts

    @property
    def f_s_neg_volts(self) -> float:
        return self.breakaway_at(self.mid_mm, -1).volts

    @property
    def f_c_pos_volts(self) -> float:
        return self.velocity_fits[1].f_c_volts

    @property
    def f_c_neg_volts(self) -> float:
        return self.velocity_fits[-1].f_c_volts


def _direction_fit(
    points: list[VelocityPoint], direction: int, period_s: float, q_mm: float
) -> DirectionFit:
    all_pts = [p for p in points if p.direction == direction]
    # Only steady runs are points of the friction-velocity curve: a run whose speed ripples
    # (an oscillating drive) samples the force at random phases.
    pts = [p for p in all_pts if p.steady(period_s, q_mm)]
    if len({round(p.v_mm_s, 3) for p in pts}) < 2:
        raise IdentificationError(
            f"constant-velocity runs, direction {direction:+d}: only {len(pts)} of "
            f"{len(all_pts)} runs were steady (speed ripple <= 0.1 %); need two speeds"
        )
    try:
        vf: LineFit = fit_line([abs(p.w_volts) for p in pts], [abs(p.v_mm_s) for p in pts])
    except FitError as exc:
        raise IdentificationError(
            f"constant-velocity fit, direction {direction:+d}: {exc}"
        ) from None
    if vf.slope <= 0:
        raise IdentificationError(
            f"constant-velocity fit, direction {direction:+d}: speed does not grow with the "
            f"command (slope {vf.slope:.4g} mm/s per V)"
        )
    F_c = B = res = None
    forces = [p.force_n for p in pts]
    if all(f is not None for f in forces):
        ff = fit_line(
            [abs(p.v_mm_s) for p in pts], [direction * f for f in forces if f is not None]
        )
        F_c, B, res = ff.intercept, ff.slope, ff.residual_rms
    return DirectionFit(
        direction=direction,
        K_mm_s_per_volt=vf.slope,
        f_c_volts=-vf.intercept / vf.slope,
        volts_residual_mm_s=vf.residual_rms,
        F_c_n=F_c,
        B_n_s_per_mm=B,
        force_residual_n=res,
        points_used=len(pts),
        points_rejected=len(all_pts) - len(pts),
    )


def planned_experiments(options: IdentOptions) -> int:
    """How many experiments `identify` runs (its progress total): two coarse break-aways, the
    excitation, a move and two break-aways at each of three positions, the constant-velocity
    runs, the move back to mid-stroke. A run retried at another speed is not a new one."""
    return 2 + 1 + 3 * 3 + options.velocity_steps * options.velocity_repeats * 2 + 1


def identify(
    target: IdentTarget,
    limits: SafetyLimits,
    areas: PistonAreas | None = None,
    options: IdentOptions | None = None,
    progress: ProgressSink | None = None,
) -> IdentificationResult:
    """Run the whole identification on `target`; the valve is null when it returns or raises.

    `progress`, if given, gets the total (`planned_experiments`), the experiment running now
    as its detail, one `advance` per finished experiment and a `tick` per sample; the caller
    finishes it.
    """
    run = _Run(target, limits, areas, options or IdentOptions(), progress)
    try:
        return run.all()
    finally:
        with contextlib.suppress(Exception):
            target.command(0.0)


class _Run:
    """One identification, experiment by experiment, in the order of the module docstring."""

    def __init__(
        self,
        target: IdentTarget,
        limits: SafetyLimits,
        areas: PistonAreas | None,
        opt: IdentOptions,
        progress: ProgressSink | None,
    ) -> None:
        self.opt = opt
        self.limits = limits
        self.progress = progress
        self.session = Session(target, limits, areas)
        if progress is not None:
            progress.set_total(planned_experiments(opt))
            self.session.on_sample = progress.tick
        self.T = target.period_s
        self.q = target.mm_per_count
        self.coarse_ramp = opt.coarse_ramp_volts_s * self.T
        self.fine_ramp = opt.fine_ramp_volts_s * self.T
        self.lo = limits.position_min_mm + opt.guard_mm
        self.hi = limits.position_max_mm - opt.guard_mm
        if self.hi - self.lo < 4 * opt.end_margin_mm:
            raise IdentificationError(
                f"soft limits [{limits.position_min_mm:g}, {limits.position_max_mm:g}] mm "
                f"leave too little room ({self.hi - self.lo:.1f} mm after the "
                f"{opt.guard_mm:g} mm guards)"
            )
        self.mid = 0.5 * (self.lo + self.hi)
        self.threshold = opt.moving_threshold_counts * self.q
        self.v_pos = min(opt.max_speed_mm_s, 30.0)

    def phase(self, text: str) -> None:
        if self.progress is not None:
            self.progress.update(detail=text)

    def done(self) -> None:
        if self.progress is not None:
            self.progress.advance()

    def all(self) -> IdentificationResult:
        session = self.session
        session.start()
        settle(session)
        # 1. Coarse break-away where the rod stands: levels for the excitation.
        coarse = []
        for d in (1, -1):
            self.phase(f"coarse break-away at {session.last.y_mm:.1f} mm, direction {d:+d}")
            coarse.append(breakaway(session, d, self.coarse_ramp, creep_samples=0))
            self.done()
        arx = self.excite(coarse)
        model = MotionModel(
            DirModel(
                arx.pos.a, arx.pos.b0, arx.pos.b1, coarse[0].volts, max(arx.pos.f_c_volts, 0.0)
            ),
            DirModel(
                arx.neg.a, arx.neg.b0, arx.neg.b1, coarse[1].volts, max(arx.neg.f_c_volts, 0.0)
            ),
        )
        result = IdentificationResult(period_s=self.T, arx=arx, coarse=coarse, mid_mm=self.mid)
        self.breakaways(
            VelocityController(model, self.threshold, self.limits.max_valve_volts), result
        )
        # Refine the loop's static friction with the mid-stroke values.
        model = MotionModel(
            dataclasses.replace(model.pos, f_s_volts=result.f_s_pos_volts),
            dataclasses.replace(model.neg, f_s_volts=result.f_s_neg_volts),
        )
        ctl = VelocityController(model, self.threshold, self.limits.max_valve_volts)
        self.velocity_runs(ctl, model, arx, result)
        for d in (1, -1):
            result.velocity_fits[d] = _direction_fit(result.velocity_points, d, self.T, self.q)
        self.phase(f"moving back to {self.mid:.1f} mm")
        move_to(session, ctl, self.mid, self.v_pos)
        self.done()
        result.samples = session.samples
        return result

    def excite(self, coarse: list[Breakaway]) -> ArxFit:
        """2. Relay + PRBS around mid-stroke, least squares."""
        span = 0.35 * (self.hi - self.lo)
        self.phase(f"relay + PRBS excitation around {self.mid:.1f} mm")
        opt = self.opt
        rec = excite(
            self.session,
            self.mid,
            span,
            coarse[0].volts,
            coarse[1].volts,
            legs=opt.excitation_legs,
            target_speed_mm_s=opt.excitation_target_speed_mm_s,
            seed=opt.seed,
        )
        self.done()
        try:
            return fit_arx_friction(rec.y_mm, rec.w_volts, self.threshold, rec.in_leg)
        except FitError as exc:
            raise IdentificationError(f"least-squares fit: {exc}") from None

    def breakaways(self, ctl: VelocityController, result: IdentificationResult) -> None:
        """3. Break-away at mid-stroke and near both ends (Fig. 8a)."""
        opt, limits = self.opt, self.limits
        for pos, dirs in (
            (self.mid, (1, -1)),
            (limits.position_min_mm + opt.end_margin_mm, (-1, 1)),
            (limits.position_max_mm - opt.end_margin_mm, (1, -1)),
        ):
            self.phase(f"moving to {pos:.1f} mm")
            move_to(self.session, ctl, pos, self.v_pos)
            self.done()
            for d in dirs:
                self.phase(f"break-away test at {pos:.1f} mm, direction {d:+d}")
                result.breakaways.append(
                    fine_breakaway(self.session, d, self.coarse_ramp, self.fine_ramp)
                )
                self.done()

    def velocity_runs(
        self, ctl: VelocityController, model: MotionModel, arx: ArxFit, result: IdentificationResult
    ) -> None:
        """4. Constant-velocity runs in both directions (Fig. 8b)."""
        opt, T = self.opt, self.T
        K = min(arx.pos.k_mm_s_per_volt(T), arx.neg.k_mm_s_per_volt(T))
        if not K > 0:
            K = math.inf  # no integrator gain from the fit: the stroke limits the speed
        run_len = self.hi - self.lo
        # The fastest run needs the minimum window plus ~10 samples to get up to speed and
        # stop; where a plant takes longer, the top speed comes down run by run (below).
        v_room = run_len / ((opt.velocity_min_window_samples + 10) * T)
        v_top = min(
            opt.max_speed_mm_s,
            v_room,
            K * (0.8 * self.limits.max_valve_volts - max(model.pos.f_c_volts, model.neg.f_c_volts)),
        )
        if not v_top > 0:
            raise IdentificationError(f"no usable speed for the constant-velocity runs ({v_top})")
        v_lo = opt.min_speed_mm_s if opt.min_speed_mm_s <= 0.6 * v_top else 0.4 * v_top
        # Per direction, the lowest speed moves up when a run there was not steady (a drive
        # can oscillate just above the Stribeck region), and the top speed down when the
        # stroke left too short a window; the steps spread between the two.
        low = {1: v_lo, -1: v_lo}
        top = {1: v_top, -1: v_top}
        for i in range(opt.velocity_steps):
            for _rep in range(opt.velocity_repeats):
                for d in (1, -1):
                    point = self.velocity_point(ctl, d, i, low, top)
                    result.velocity_points.append(point)
                    self.done()
                    if i == 0 and not point.steady(T, self.q):
                        low[d] = min(1.15 * low[d], 0.8 * top[d])

    def velocity_point(
        self, ctl: VelocityController, d: int, i: int, low: dict[int, float], top: dict[int, float]
    ) -> VelocityPoint:
        """One constant-velocity run at step i, retried at another speed when its window
        came out too short."""
        opt, n_v = self.opt, self.opt.velocity_steps
        start, end = (self.lo, self.hi) if d > 0 else (self.hi, self.lo)
        for _attempt in range(8):
            v = low[d] + (top[d] - low[d]) * i / (n_v - 1)
            self.phase(f"constant velocity {d * v:+.1f} mm/s")
            try:
                return constant_velocity(
                    self.session,
                    ctl,
                    d,
                    v,
                    start,
                    end,
                    min_window_samples=opt.velocity_min_window_samples,
                )
            except ShortWindowError:
                # At the lowest step the speed would not settle (an oscillating drive): go
                # faster; at the others the stroke ran out: go slower.
                if i == 0:
                    low[d] = min(1.15 * low[d], 0.8 * top[d])
                else:
                    top[d] = max(0.85 * top[d], 1.2 * low[d])
        raise IdentificationError(
            f"constant-velocity runs, direction {d:+d}: no speed left a window of "
            f"{opt.velocity_min_window_samples} samples"
        )
