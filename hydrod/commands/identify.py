"""`hydrod identify --config FILE [--out FRAGMENT.yaml] [--in-process]`: know the plant.

Runs the identification (break-away at mid-stroke and near both ends, relay + PRBS
excitation fitted by least squares, constant-velocity runs) inside the config's safety
limits, on the board of the config's link (a rig, a separately started `hydrod sim`, or, for
`link.kind: sim`, the virtual board process started here), or with `--in-process` on the
config's sim plant directly (no board process). Writes a config fragment with
`controller.nominal` (a1, a2, b0, b1) and `controller.friction` for `hydrod run`.

Exit status: 0 done, 1 the identification failed or tripped a safety limit, 2 invalid
config or arguments, 3 board unreachable.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from hydrod.cli import add_config_argument, config_source
from hydrod.config import ConfigError, HydrodConfig, SimLinkConfig, load_config
from hydrod.identify import (
    IdentificationError,
    IdentOptions,
    PistonAreas,
    PlantTarget,
    SafetyLimits,
    TargetError,
    areas_from_plant,
    identify,
)
from hydrod.identify.fragment import fragment_text
from hydrod.identify.runner import planned_experiments
from hydrod.identify.target import IdentTarget, TransducerNoise
from hydrod.logs.setup import configure_logging
from hydrod.progress import Progress

if TYPE_CHECKING:  # sim_target only when a virtual board is used: a rig never imports it
    from sim_target.config import BoardSettings

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_BOARD = 0, 1, 2, 3


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "identify",
        help="identify the plant (friction, Table 1 model) and write a config fragment",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_argument(p)
    p.add_argument("--out", metavar="FRAGMENT.yaml", help="write the fragment here (else stdout)")
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run on the config's sim plant in this process (no board, no link)",
    )
    p.add_argument(
        "--bore-mm",
        type=float,
        metavar="MM",
        help="cylinder bore, for the forces from the pressures (default: from the "
        "sim plant; a real rig has none in its config)",
    )
    p.add_argument("--rod-mm", type=float, metavar="MM", help="rod diameter (with --bore-mm)")
    p.add_argument(
        "--velocity-repeats",
        type=int,
        metavar="N",
        help=f"constant-velocity runs per speed and direction (default "
        f"{IdentOptions().velocity_repeats}; more average the pressure noise, fewer "
        "shorten the run: at 10 Hz the default takes ~10 min on the hydraulic "
        "15 kg plant)",
    )
    p.set_defaults(func=main)


def limits_from_config(cfg: HydrodConfig) -> SafetyLimits:
    s = cfg.safety
    return SafetyLimits(s.position_min_mm, s.position_max_mm, s.max_pressure_bar, s.max_valve_volts)


def sim_board_config(cfg: HydrodConfig) -> BoardSettings | None:
    if isinstance(cfg.link, SimLinkConfig):
        return cfg.link.board
    return cfg.sim


def plant_target(cfg: HydrodConfig) -> tuple[PlantTarget, PistonAreas | None]:
    """The in-process target: the config's sim plant behind the board's measurement chain."""
    board = sim_board_config(cfg)
    if board is None:
        raise ConfigError(
            "--in-process",
            ["link: needs `link.kind: sim` (or a `sim:` section) to know which plant to simulate"],
        )
    from sim_target.plants.base import plant_class

    cls = plant_class(board.plant.name)
    factory = getattr(cls, "from_config", None)
    if factory is None:
        raise ConfigError("--in-process", [f"plant {board.plant.name!r} has no from_config"])
    try:
        plant = factory(board.plant.mapping())
    except (TypeError, ValueError) as exc:
        raise ConfigError("--in-process", [f"sim.plant: {exc}"]) from None
    tr = board.transducers
    noise = TransducerNoise(
        tr.a.noise_bar, tr.b.noise_bar, tr.a.offset_bar, tr.b.offset_bar, board.rng_seed
    )
    target = PlantTarget(plant, cfg.calibration.to_calibration(), cfg.period_s, board.y0_mm, noise)
    return target, areas_from_plant(plant)


def _areas_override(args: argparse.Namespace) -> PistonAreas | None:
    if args.bore_mm is None and args.rod_mm is None:
        return None
    bore, rod = args.bore_mm, args.rod_mm
    if bore is None or rod is None or not (0 <= rod < bore) or not math.isfinite(bore):
        raise ValueError(f"--bore-mm {bore} / --rod-mm {rod}: give both, with 0 <= rod < bore")
    a = math.pi / 4 * bore**2
    return PistonAreas(a, a - math.pi / 4 * rod**2)


def _summary(result: Any) -> str:
    arx = result.arx
    return (
        f"identified: a1 {arx.a1:.5f} a2 {arx.a2:.5f} b0 {arx.b0:.5f} b1 {arx.b1:.5f} "
        f"(residual {arx.residual_rms_mm * 1000:.2f} um); f_s+ {result.f_s_pos_volts:.3f} V, "
        f"f_s- {result.f_s_neg_volts:.3f} V, f_c+ {result.f_c_pos_volts:.3f} V, "
        f"f_c- {result.f_c_neg_volts:.3f} V; {result.samples} samples"
    )


def main(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
        override = _areas_override(args)
        options = IdentOptions()
        if args.velocity_repeats is not None:
            options = IdentOptions(velocity_repeats=args.velocity_repeats)
    except (ConfigError, ValueError) as exc:
        print(f"hydrod identify: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    # Progress off a tty, and the virtual board's start-up warnings, are structlog lines.
    configure_logging(json=cfg.logging.json_logs, level=cfg.logging.level)
    limits = limits_from_config(cfg)
    target: IdentTarget
    areas: PistonAreas | None
    source = config_source(args.config)
    try:
        if args.in_process:
            target, areas = plant_target(cfg)
            source += " (in-process plant)"
        else:
            from hydrod.identify.board_target import BoardTarget

            board_target = BoardTarget(cfg)
            board = sim_board_config(cfg)
            areas = None
            if board is not None and isinstance(cfg.link, SimLinkConfig):
                # The virtual board's plant parameters tell its geometry.
                areas = plant_target(cfg)[1]
            board_target.open()
            target = board_target
            source += f" ({board_target.driver.describe()})"
    except ConfigError as exc:
        print(f"hydrod identify: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except TargetError as exc:
        print(f"hydrod identify: {exc}", file=sys.stderr)
        return EXIT_BOARD
    areas = override or areas

    def on_sigterm(signum: int, frame: FrameType | None) -> None:
        # Unwind through the `finally` below: valve null, disarm, stop the board process.
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    # A live line on a tty; a `progress` record every 10 s otherwise (hydrod.progress).
    progress = Progress(planned_experiments(options), label="hydrod identify", unit="experiments")
    try:
        result = identify(target, limits, areas, options, progress=progress)
    except (IdentificationError, TargetError) as exc:
        progress.finish(detail="failed")
        print(f"hydrod identify: failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except BaseException:  # SIGINT / SIGTERM: the line says where it stopped
        progress.finish(detail="stopped")
        raise
    else:
        progress.finish(detail="done")
    finally:
        target.close()
        signal.signal(signal.SIGTERM, previous)
    text = fragment_text(result, source)
    if args.out:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            print(f"hydrod identify: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_FAILED
        print(f"hydrod identify: fragment written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    print(f"hydrod identify: {_summary(result)}", file=sys.stderr)
    return EXIT_OK
