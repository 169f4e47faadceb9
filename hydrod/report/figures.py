"""PNG figures of a run, laid out like the paper's Fig. 9, 10 and 12, plus a timing histogram.

Time axes are plant time (cycle × period_s, see summary.time_axis); the timing histogram is of
wall-clock quantities. Every figure degrades gracefully: a quantity the run did not log (e.g. θ̂
in a PID run) is named in the panel instead of drawn.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display on a rig PC or in CI

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hydrod.logs.read import RunData
from hydrod.report.friction import FrictionComparison
from hydrod.report.summary import time_axis

_STYLE: dict[str, Any] = {
    "font.size": 11,
    "axes.titlesize": 12,
    "axes.labelsize": 11,
    "legend.fontsize": 10,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "lines.linewidth": 1.4,
    "savefig.dpi": 120,
}


def _missing(ax: Axes, text: str) -> None:
    ax.text(
        0.5,
        0.5,
        text,
        ha="center",
        va="center",
        transform=ax.transAxes,
        fontsize=12,
        color="0.35",
        wrap=True,
    )
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)


def _title(run: RunData, what: str) -> str:
    note = "  [truncated log]" if run.truncated else ""
    return f"{what}{note}"


def fig_displacement(run: RunData) -> Figure:
    """Fig. 9: (a) reference r, model output x and measured y; (b) θ̂ trajectories."""
    axis = time_axis(run)
    t = axis.t_s
    fig, (ax1, ax2) = plt.subplots(
        2, 1, figsize=(11, 8), sharex=True, gridspec_kw={"height_ratios": [1.2, 1]}
    )
    drawn = False
    for name, label, style in (
        ("r_mm", "reference r", {"color": "0.6", "ls": "--"}),
        ("x_mm", "model output x", {"color": "tab:blue"}),
        ("y_mm", "measured y", {"color": "tab:red", "lw": 1.1}),
    ):
        v = run.field(name)
        if v is not None:
            ax1.plot(t, v, label=label, **style)  # type: ignore[arg-type]
            drawn = True
    if drawn:
        ax1.set_ylabel("displacement [mm]")
        ax1.legend(loc="upper right")
        ax1.set_title(_title(run, "(a) Displacement: model output x and measured y"))
    else:
        _missing(ax1, "no r_mm / x_mm / y_mm in this log")
    thetas = sorted(
        (n for n in run.sample_fields if re.fullmatch(r"theta_\d+", n)),
        key=lambda n: int(n.split("_")[1]),
    )
    if thetas:
        cmap = plt.get_cmap("tab10")
        for i, name in enumerate(thetas):
            v = run.field(name)
            assert v is not None
            ax2.plot(t, v, label=f"θ̂{name.split('_')[1]}", color=cmap(i % 10))
        ax2.set_ylabel("parameter estimate")
        ax2.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), ncol=1 + len(thetas) // 10)
        ax2.set_title("(b) On-line parameter estimation θ̂(k)")
    else:
        _missing(ax2, "no θ̂ (theta_*) in this log — e.g. a PID run")
    ax2.set_xlabel(axis.label)
    fig.tight_layout()
    return fig


def fig_error(run: RunData) -> Figure:
    """Fig. 10: the tracking error e = x − y (model output minus measured position, as the
    controller logs e_mm), with the valve command below for context."""
    axis = time_axis(run)
    t = axis.t_s
    fig, (ax1, ax2) = plt.subplots(
        2, 1, figsize=(11, 7), sharex=True, gridspec_kw={"height_ratios": [1.4, 1]}
    )
    e = run.field("e_mm")
    if e is not None:
        ax1.plot(t, e, color="tab:red", label="e = x − y")
        ax1.axhline(0.0, color="0.3", lw=0.8)
        ax1.set_ylabel("error e [mm]")
        fin = e[np.isfinite(e)]
        if fin.size:
            rms = float(np.sqrt(np.mean(fin * fin)))
            ax1.set_title(
                _title(
                    run, f"Position error (RMS {rms:.3f} mm, max |e| {np.max(np.abs(fin)):.3f} mm)"
                )
            )
        ax1.legend(loc="upper right")
    else:
        _missing(ax1, "no e_mm in this log")
    shown = False
    for name, label, color in (
        ("w_volts", "applied command w", "tab:blue"),
        ("u_volts", "linear part u", "tab:cyan"),
        ("sigma_volts", "friction compensation σ", "tab:orange"),
    ):
        v = run.field(name)
        if v is not None:
            ax2.plot(t, v, label=label, color=color, lw=1.0)
            shown = True
    if shown:
        ax2.set_ylabel("valve input [V]")
        ax2.legend(loc="upper right", ncol=3)
    else:
        _missing(ax2, "no valve command fields in this log")
    ax2.set_xlabel(axis.label)
    fig.tight_layout()
    return fig


SMOOTH_SAMPLES = 9


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average, NaN-tolerant, same length (shorter windows at the ends)."""
    ok = np.isfinite(x)
    kernel = np.ones(n)
    num = np.convolve(np.where(ok, x, 0.0), kernel, mode="same")
    den = np.convolve(ok.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.maximum(den, 1), np.nan)


def _draw_estimate(ax: Any, cmp: FrictionComparison, fitted: float | None) -> float | None:
    """σ in newtons, and the N/V factor it was drawn with (None: not drawn in newtons).

    The documented factor when it is explicit (config or plant). A factor derived from the
    nominal model can be far off (Table 1's b0 for 15 kg is suspect, see the derivation): then
    σ is drawn on its own volt axis, aligned with the least-squares factor the data imply."""
    t, facts, est_n = cmp.t_s, cmp.facts, cmp.estimated_n
    if est_n is not None and cmp.factor_is_explicit:
        assert facts.n_per_volt is not None
        ax.plot(
            t,
            est_n,
            color="tab:red",
            lw=1.6,
            label=f"adaptive estimate σ × {facts.n_per_volt:.4g} N/V "
            f"({facts.source['n_per_volt']})",
        )
        return facts.n_per_volt
    if cmp.estimated_volts is not None and cmp.measured_n is not None and fitted:
        ax.plot(
            t,
            cmp.estimated_volts * fitted,
            color="tab:red",
            lw=1.6,
            label=f"adaptive estimate σ, right axis [V] (aligned by LS fit {fitted:.4g} N/V)",
        )
        return fitted
    if est_n is not None:
        assert facts.n_per_volt is not None
        ax.plot(
            t,
            est_n,
            color="tab:red",
            lw=1.6,
            label=f"adaptive estimate σ × {facts.n_per_volt:.4g} N/V",
        )
        return facts.n_per_volt
    return None


def _newton_axes(ax: Any, k_plot: float | None) -> None:
    """Labels of a figure drawn in newtons; σ's volt scale on the right when a factor is known."""
    ax.set_ylabel("friction force [N]")
    ax.axhline(0.0, color="0.3", lw=0.8)
    if k_plot:
        k = k_plot

        def to_volts(n: Any) -> Any:
            return n / k

        def to_newtons(v: Any) -> Any:
            return v * k

        sec = ax.secondary_yaxis("right", functions=(to_volts, to_newtons))
        sec.set_ylabel("valve-referred σ [V]")
    ax.legend(loc="upper right")


def fig_friction(run: RunData, cmp: FrictionComparison) -> Figure:
    """Fig. 12: friction from the pressures vs the adaptation's estimate, in newtons."""
    t = cmp.t_s
    fig, ax = plt.subplots(figsize=(11, 5.5))
    if cmp.measured_n is not None:
        ax.plot(
            t, cmp.measured_n, color="0.7", lw=0.8, label="from pressures: p_A·A_A − p_B·A_B − m·a"
        )
        smooth = _moving_average(cmp.measured_n, SMOOTH_SAMPLES)
        ax.plot(
            t,
            smooth,
            color="0.15",
            lw=1.6,
            label=f"from pressures, {SMOOTH_SAMPLES}-sample moving average",
        )
    fitted = cmp.fitted_n_per_volt()
    k_plot = _draw_estimate(ax, cmp, fitted)
    if cmp.measured_n is not None or k_plot is not None:
        _newton_axes(ax, k_plot)
    elif cmp.estimated_volts is not None:
        ax.plot(t, cmp.estimated_volts, color="tab:red", label="adaptive estimate σ")
        ax.set_ylabel("friction compensation σ [V]")
        ax.legend(loc="upper right")
    else:
        _missing(ax, "neither measured nor estimated friction available")
    stats = cmp.stats()
    sub = []
    if stats["rms_difference_n"] is not None:
        sub.append(f"RMS difference {stats['rms_difference_n']:.3g} N")
    if stats["correlation"] is not None:
        sub.append(f"correlation {stats['correlation']:.2f}")
    ax.set_title(
        _title(
            run, "Friction force: measured vs estimated" + (f" ({', '.join(sub)})" if sub else "")
        )
    )
    notes = _friction_notes(cmp, stats, fitted)
    if notes:
        fig.text(0.01, 0.01, "\n".join(notes), fontsize=8.5, color="0.3", va="bottom")
    ax.set_xlabel(time_axis(run).label)
    fig.tight_layout(rect=(0, 0.03 + 0.025 * len(notes), 1, 1))
    return fig


def _friction_notes(
    cmp: FrictionComparison, stats: dict[str, Any], fitted: float | None
) -> list[str]:
    """Fig. 12's footnotes: the problems, where each plant fact came from, the factors."""
    facts = cmp.facts
    notes = list(cmp.problems)
    by_source: dict[str, list[str]] = {}
    for key, src in sorted(facts.source.items()):
        by_source.setdefault(src, []).append(key)
    for src, keys in by_source.items():
        notes.append(f"{', '.join(keys)} from {src}")
    if facts.n_per_volt is not None and fitted is not None and not cmp.factor_is_explicit:
        notes.append(
            f"documented factor {facts.n_per_volt:.4g} N/V "
            f"({facts.source.get('n_per_volt')}) vs least-squares fit "
            f"{fitted:.4g} N/V: RMS/correlation in the title use the documented one"
        )
    if stats["rms_difference_n"] is not None:
        notes.append(
            f"statistics over {stats['samples']} samples in motion "
            f"(|v| > {stats['moving_threshold_mm_s']} mm/s)"
        )
    return notes


def fig_timing(run: RunData) -> Figure:
    """Histograms of the loop's timing figures (log-scaled counts)."""
    names = [
        ("lateness_us", "wake-up lateness"),
        ("sync_to_sample_us", "SYNC → sample"),
        ("compute_us", "compute"),
        ("sync_to_cmd_us", "SYNC → command"),
    ]
    present = [(n, label) for n, label in names if run.field(n) is not None]
    fig, grid = plt.subplots(2, 2, figsize=(11, 7.5), squeeze=False)
    axes = list(grid.flat)
    if present:
        for ax in axes[len(present) :]:
            _missing(ax, "not logged")
    if not present:
        _missing(axes[0], "no timing fields in this log")
    for ax, (name, label) in zip(axes, present, strict=False):
        v = run.field(name)
        assert v is not None
        v = v[np.isfinite(v)]
        if not v.size:
            _missing(ax, f"{name}: no finite values")
            continue
        ax.hist(v, bins=60, color="tab:blue", alpha=0.85)
        ax.set_yscale("log")
        p50, p99, vmax = np.percentile(v, 50), np.percentile(v, 99), float(v.max())
        for val, style, lab in ((p50, "-", "median"), (p99, "--", "p99")):
            ax.axvline(val, color="tab:red", ls=style, lw=1.2, label=f"{lab} {val:.0f} µs")
        ax.set_title(f"{label} (max {vmax:.0f} µs)")
        ax.set_xlabel("µs")
        ax.set_ylabel("cycles")
        ax.legend(loc="upper right", fontsize=9)
    fig.suptitle(_title(run, "Loop timing"))
    fig.tight_layout()
    return fig


def write_figures(run: RunData, cmp: FrictionComparison, out_dir: Path) -> list[Path]:
    """Render every figure into ``out_dir``; returns the PNG paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    with plt.rc_context(_STYLE):  # type: ignore[arg-type]
        makers: list[tuple[str, Callable[[], Figure]]] = [
            ("fig9_displacement", lambda: fig_displacement(run)),
            ("fig10_error", lambda: fig_error(run)),
            ("fig12_friction", lambda: fig_friction(run, cmp)),
            ("timing", lambda: fig_timing(run)),
        ]
        for name, make in makers:
            fig = make()
            path = out_dir / f"{name}.png"
            fig.savefig(path)
            plt.close(fig)
            paths.append(path)
    return paths
