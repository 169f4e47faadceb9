"""Scenario sweeps: many runs of the controller stack on varied plants, in parallel.

- `run`: one run (`RunSpec` -> `RunResult`), a plant behind the in-process lockstep virtual
  board, through the daemon's controller stack;
- `metrics`: a run's figures of merit;
- `references`: the references a sweep can use;
- `matrix`: a matrix file (YAML) and its expansion into runs;
- `tune`: the baselines' tuning and the identification they and the MRAC start from;
- `execute`: running the runs on Dask (a local cluster, or a user's), serially, and the
  results (Parquet / CSV rows, summary, figure).

`hydrod sweep MATRIX.yaml` (hydrod.commands.sweep) and `python bench/matrix.py` use it. The
Dask and pyarrow parts need the `sweep` extra (`pip install 'hydrod[sweep]'`).
"""
