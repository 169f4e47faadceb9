"""A sweep's results: the ratio to the best baseline, the summary per controller, the table
file (Parquet with pyarrow, CSV without) and the figure.

ratio = RMS e (second half) of a run / the smallest RMS e (second half) of the baselines'
runs of that variant that neither diverged nor failed (NaN when no baseline succeeded). A
ratio below 1 beats every baseline on that variant; a baseline's own ratio is >= 1.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

RMS = "rms_e_second_half_mm"


def ok(row: dict[str, Any]) -> bool:
    """A run that ran to the end without diverging."""
    return not row.get("error") and row.get("diverged") is False


def add_ratios(rows: list[dict[str, Any]]) -> None:
    """Set each row's `best_baseline`, `best_baseline_rms_mm` and `ratio` (module docstring)."""
    best: dict[str, tuple[float, str]] = {}
    for r in rows:
        if r.get("baseline") and ok(r):
            value = float(r[RMS])
            if r["variant"] not in best or value < best[r["variant"]][0]:
                best[r["variant"]] = (value, r["controller"])
    for r in rows:
        b = best.get(r["variant"])
        r["best_baseline"] = b[1] if b else ""
        r["best_baseline_rms_mm"] = b[0] if b else math.nan
        rms = r.get(RMS)
        r["ratio"] = float(rms) / b[0] if b and rms is not None and ok(r) and b[0] > 0 else math.nan


def summary(rows: list[dict[str, Any]], controllers: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per controller: median and worst ratio (and where), runs that diverged or failed, how
    many variants it beats every baseline on, steady state within 1 count over all holds."""
    out: dict[str, dict[str, Any]] = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        ratios = [
            (float(r["ratio"]), r["variant"])
            for r in mine
            if isinstance(r.get("ratio"), float) and math.isfinite(r["ratio"])
        ]
        diverged = [r["variant"] for r in mine if not ok(r)]
        holds = sum(int(r.get("holds") or 0) for r in mine if ok(r))
        within = sum(int(r.get("holds_within_1_count") or 0) for r in mine if ok(r))
        worst = max(ratios) if ratios else (math.nan, "")
        out[c] = {
            "runs": len(mine),
            "baseline": bool(mine and mine[0].get("baseline")),
            "median_ratio": statistics.median(v for v, _ in ratios) if ratios else math.nan,
            "worst_ratio": worst[0],
            "worst_variant": worst[1],
            "best_ratio": min(v for v, _ in ratios) if ratios else math.nan,
            "beats_best_baseline": sum(1 for v, _ in ratios if v < 1.0),
            "loses_to_a_baseline": sum(1 for v, _ in ratios if v >= 1.0),
            "diverged": len(diverged),
            "diverged_variants": diverged,
            "holds": holds,
            "holds_within_1_count_fraction": within / holds if holds else math.nan,
            "median_rms_e_second_half_mm": statistics.median(float(r[RMS]) for r in mine if ok(r))
            if any(ok(r) for r in mine)
            else math.nan,
        }
    return out


def format_summary(summ: dict[str, dict[str, Any]]) -> str:
    head = (
        f"{'controller':22} {'median':>8} {'worst':>8} {'beats':>6} {'loses':>6} "
        f"{'diverged':>8} {'ss<=1ct':>8}  worst variant"
    )
    lines = [head, "-" * len(head)]
    for c, s in summ.items():
        tag = " (baseline)" if s["baseline"] else ""
        lines.append(
            f"{(c + tag):22} {s['median_ratio']:8.3f} {s['worst_ratio']:8.3f} "
            f"{s['beats_best_baseline']:6d} {s['loses_to_a_baseline']:6d} {s['diverged']:8d} "
            f"{100 * s['holds_within_1_count_fraction']:7.1f}%  {s['worst_variant']}"
        )
    lines.append(
        "ratio = RMS e (2nd half) / the best baseline's on the same variant; "
        "beats/loses: variants with ratio < 1 / >= 1"
    )
    return "\n".join(lines)


def _columns(rows: Iterable[dict[str, Any]]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def write_table(rows: list[dict[str, Any]], out_dir: Path, stem: str = "runs") -> Path:
    """One row per run: Parquet if pyarrow is installed, else CSV. Returns the path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cols = _columns(rows)
    plain = [{c: _plain(r.get(c)) for c in cols} for r in rows]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        path = out_dir / f"{stem}.csv"
        with path.open("w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=cols)
            writer.writeheader()
            writer.writerows(plain)
        return path
    path = out_dir / f"{stem}.parquet"
    pq.write_table(pa.Table.from_pylist(plain), path)
    return path


def _plain(value: Any) -> Any:
    if isinstance(value, list | dict):
        return json.dumps(value)
    return value


def read_table(path: Path) -> list[dict[str, Any]]:
    """The rows of a table `write_table` wrote (tests; CSV values come back as text)."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        rows: list[dict[str, Any]] = pq.read_table(path).to_pylist()
        return rows
    with path.open(encoding="utf-8") as f:
        return list(csv.DictReader(f))


def plot_ratios(
    rows: list[dict[str, Any]], controllers: Sequence[str], out: Path, title: str
) -> Path:
    """RMS ratio per variant (log scale), one marker per controller; 1 = the best baseline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(dict.fromkeys(r["variant"] for r in rows))
    index = {v: i for i, v in enumerate(variants)}
    markers = "os^vD<>xP*h+"
    fig, ax = plt.subplots(figsize=(max(10.0, 0.12 * len(variants)), 5.5))
    for j, c in enumerate(controllers):
        pts = [
            (index[r["variant"]], r["ratio"])
            for r in rows
            if r["controller"] == c
            and isinstance(r.get("ratio"), float)
            and math.isfinite(r["ratio"])
        ]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, s=16, marker=markers[j % len(markers)], label=c, alpha=0.8)
        bad = [index[r["variant"]] for r in rows if r["controller"] == c and not ok(r)]
        if bad:
            ax.scatter(
                bad, [ax.get_ylim()[1] if pts else 1.0] * len(bad), s=30, marker="x", color="red"
            )
    ax.axhline(1.0, color="0.3", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("variant (matrix order)")
    ax.set_ylabel("RMS e (2nd half) / best baseline's")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def markdown_table(rows: list[dict[str, Any]], controllers: Sequence[str]) -> str:
    """Per variant: the best baseline's RMS e (2nd half, µm) and every controller's ratio
    (bold below 1: it beats every baseline there; "fault": a safety fault stopped the run,
    "div": it diverged otherwise, "err": it could not run)."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    by = {(r["variant"], r["controller"]): r for r in rows}
    head = "| variant | best baseline (µm) | " + " | ".join(controllers) + " |"
    lines = [head, "|---|---:|" + "---:|" * len(controllers)]
    for v in variants:
        first = next(r for r in rows if r["variant"] == v)
        best = first.get("best_baseline_rms_mm", math.nan)
        cells = []
        for c in controllers:
            r = by.get((v, c))
            if r is None:
                cells.append("")
            elif str(r.get("error") or "").startswith("fault "):
                cells.append("fault")
            elif r.get("error"):
                cells.append("err")
            elif not ok(r):
                cells.append("div")
            else:
                ratio = float(r["ratio"])
                cells.append(f"**{ratio:.2f}**" if ratio < 1.0 else f"{ratio:.2f}")
        best_s = f"{1000 * best:.1f}" if isinstance(best, float) and math.isfinite(best) else "-"
        lines.append(f"| {v} | {best_s} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
