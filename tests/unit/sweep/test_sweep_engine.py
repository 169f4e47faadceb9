"""Specification of running a sweep: the same matrix on a real dask.distributed LocalCluster
of 2 worker processes and serially in this process gives the same rows, number for number; a
failing run is a row with its error; the command writes the table, the summary and the figure.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml
from sweep_tiny import TINY

from hydrod import __version__
from hydrod.cli import main
from hydrod.sweep.execute import DaskExecutor, SerialExecutor, SweepOutcome, run_matrix
from hydrod.sweep.matrix import parse_matrix
from hydrod.sweep.results import add_ratios, markdown_table, read_table, summary

pytestmark = pytest.mark.slow
#: what may differ between two executions of the same run
TIMING = {"wall_s", "worker_pid"}


def same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


@pytest.fixture(scope="module")
def serial() -> SweepOutcome:
    spec, variants = parse_matrix(TINY)
    return run_matrix(spec, variants, SerialExecutor())


def test_a_local_cluster_of_two_workers_gives_the_serial_numbers(serial: SweepOutcome) -> None:
    spec, variants = parse_matrix(TINY)
    executor = DaskExecutor(workers=2)
    try:
        assert executor.workers == 2
        dask = run_matrix(spec, variants, executor)
    finally:
        executor.close()
    assert len(dask.rows) == len(serial.rows) == 12
    for a, b in zip(serial.rows, dask.rows, strict=True):
        assert (a["variant"], a["controller"]) == (b["variant"], b["controller"])
        diff = [k for k in a if k not in TIMING and not same(a[k], b.get(k))]
        assert not diff, (a["variant"], a["controller"], {k: (a[k], b[k]) for k in diff})
    # the work was really spread: both worker processes ran some of it
    assert len({r["worker_pid"] for r in dask.rows if "worker_pid" in r}) == 2
    assert serial.resolved[("pid", "15kg")].tuning == dask.resolved[("pid", "15kg")].tuning


def test_rows_carry_the_run_identity_and_a_failing_run_is_a_row_with_its_error(
    serial: SweepOutcome,
) -> None:
    rows = {(r["variant"], r["controller"]): r for r in serial.rows}
    ok = rows[("15kg/nominal/square", "mrac_both")]
    assert ok["error"] is None and ok["hydrod_version"] == __version__
    assert ok["matrix"] == "tiny" and len(ok["config_hash"]) == 16
    assert ok["axis_plant"] == "nominal" and ok["axis_reference"] == "square"
    assert ok["cycles"] == ok["cycles_planned"] == 200 and ok["holds"] == 4
    # other plant, same controller: another config, another hash
    assert rows[("15kg/coulomb_x2/square", "mrac_both")]["config_hash"] != ok["config_hash"]
    for c in ("pid", "mrac_both"):
        bad = rows[("15kg/nominal/too_far", c)]
        # the cycle core's soft limit on the predicted position stops it
        assert bad["error"].startswith("fault SOFT_LIMIT") and bad["diverged"] is True
        assert bad["cycles"] < bad["cycles_planned"]


def test_ratios_are_to_the_best_baseline_of_the_variant(serial: SweepOutcome) -> None:
    rows = [dict(r) for r in serial.rows]
    add_ratios(rows)
    by = {(r["variant"], r["controller"]): r for r in rows}
    for v in ("15kg/nominal/square", "15kg/coulomb_x2/trapezoid"):
        pid, mrac = by[(v, "pid")], by[(v, "mrac_both")]
        assert pid["ratio"] == 1.0 and pid["best_baseline"] == "pid"
        assert mrac["ratio"] == pytest.approx(
            mrac["rms_e_second_half_mm"] / pid["rms_e_second_half_mm"]
        )
    assert math.isnan(by[("15kg/nominal/too_far", "mrac_both")]["ratio"])
    table = markdown_table(rows, ["pid", "mrac_both"]).splitlines()
    assert table[0] == "| variant | best baseline (µm) | pid | mrac_both |"
    assert len(table) == 2 + 6 and "| 15kg/nominal/too_far | - | fault | fault |" in table
    s = summary(rows, ["pid", "mrac_both"])
    assert s["pid"]["median_ratio"] == 1.0 and s["pid"]["diverged"] == 2
    assert s["mrac_both"]["diverged"] == 2 and s["mrac_both"]["runs"] == 6
    assert s["mrac_both"]["worst_ratio"] >= s["mrac_both"]["median_ratio"]


def test_hydrod_sweep_writes_table_summary_and_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--serial", "--variants", "trapezoid", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mrac_both" in text and "runs/s" in text
    rows = read_table(out / "runs.parquet")
    assert {r["variant"] for r in rows} == {
        "15kg/nominal/square",
        "15kg/nominal/trapezoid",
        "15kg/coulomb_x2/trapezoid",
    }
    assert all(r["config_hash"] and r["hydrod_version"] == __version__ for r in rows)
    doc = json.loads((out / "summary.json").read_text())
    assert set(doc["controllers"]) == {"pid", "mrac_both"} and doc["runs"] == 6
    assert (out / "ratios.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_without_pyarrow_the_table_is_csv(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, serial: SweepOutcome
) -> None:
    import builtins

    from hydrod.sweep.results import write_table

    real_import = builtins.__import__

    def no_pyarrow(name: str, *args: Any, **kw: Any) -> Any:
        if name.startswith("pyarrow"):
            raise ImportError("no pyarrow here")
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    path = write_table(serial.rows, tmp_path)
    assert path.suffix == ".csv"
    rows = read_table(path)
    assert len(rows) == 12 and rows[0]["variant"] == serial.rows[0]["variant"]
    assert float(rows[0]["rms_e_mm"]) == pytest.approx(serial.rows[0]["rms_e_mm"], rel=1e-12)


def test_bad_invocations_exit_2_or_3_with_a_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY), encoding="utf-8")
    assert main(["sweep", str(tmp_path / "missing.yaml"), "--serial"]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["sweep", str(path), "--serial", "--controllers", "pid,lqr"]) == 2
    assert "lqr" in capsys.readouterr().err
    # nothing listens there: the engine cannot start
    assert main(["sweep", str(path), "--scheduler", "tcp://127.0.0.1:9"]) == 3
    assert "cannot start the engine" in capsys.readouterr().err


def test_hydrod_sweep_runs_unchanged_on_a_users_scheduler(
    tmp_path: Path, serial: SweepOutcome, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--scheduler ADDRESS`: a scheduler started elsewhere (here a LocalCluster's, as a user's
    cluster would be) runs the same sweep, with the serial numbers."""
    from distributed import LocalCluster

    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY), encoding="utf-8")
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        assert (
            main(
                [
                    "sweep",
                    str(path),
                    "--scheduler",
                    cluster.scheduler_address,
                    "--variants",
                    "coulomb_x2",
                    "--out",
                    str(tmp_path / "o"),
                    "--no-figure",
                ]
            )
            == 0
        )
    out = capsys.readouterr()
    assert f"dask scheduler {cluster.scheduler_address}, 2 workers" in out.err
    rows = {(r["variant"], r["controller"]): r for r in read_table(tmp_path / "o" / "runs.parquet")}
    assert len(rows) == 8  # 3 coulomb_x2 variants and the nominal one, 2 controllers each
    for r in serial.rows:
        mine = rows.get((r["variant"], r["controller"]))
        if mine is not None:
            assert all(
                same(r[k], mine[k])
                for k in ("rms_e_second_half_mm", "max_abs_e_mm", "holds_within_1_count", "error")
            )
