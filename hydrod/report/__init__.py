"""`hydrod report`: figures like the paper's Fig. 9, 10 and 12 and a run summary."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydrod.logs.read import LogReadError, RunData, read_run
from hydrod.report.friction import FrictionComparison, compare_friction, plant_facts
from hydrod.report.summary import summarize


@dataclass
class Report:
    summary: dict[str, Any]
    figures: list[Path]


def full_summary(run: RunData, cmp: FrictionComparison | None = None) -> dict[str, Any]:
    """summarize() plus the friction comparison and where the plant facts came from."""
    cmp = cmp or compare_friction(run)
    out = summarize(run)
    out["friction"] = {
        **cmp.stats(),
        "n_per_volt": cmp.facts.n_per_volt,
        "area_a_mm2": cmp.facts.area_a_mm2,
        "area_b_mm2": cmp.facts.area_b_mm2,
        "mass_kg": cmp.facts.mass_kg,
        "sources": cmp.facts.source,
        "problems": cmp.problems,
    }
    out["files"] = [
        {"path": str(f.path), "truncated": f.truncated, "stop_reason": f.stop_reason}
        for f in run.files
    ]
    out["replaced"] = [str(p) for p in run.replaced]
    return out


def make_report(paths: Any, out_dir: Path | None) -> Report:
    """Read a run (truncated logs too) and write its figures into ``out_dir`` if given."""
    run = read_run(paths)
    if run.n_samples == 0:
        names = ", ".join(str(f.path) for f in run.files)
        kinds = ", ".join(str(e.get("kind")) for e in run.events[:5]) or "none"
        why = "; ".join(f"{f.path}: {f.stop_reason}" for f in run.files if f.stop_reason)
        raise LogReadError(
            f"{names}: no samples to report on (events: {kinds})"
            + (f"; reading stopped: {why}" if why else "")
        )
    cmp = compare_friction(run)
    figures: list[Path] = []
    if out_dir is not None:
        from hydrod.report.figures import write_figures  # matplotlib only when drawing

        figures = write_figures(run, cmp, out_dir)
    return Report(full_summary(run, cmp), figures)


__all__ = ["Report", "compare_friction", "full_summary", "make_report", "plant_facts", "summarize"]
