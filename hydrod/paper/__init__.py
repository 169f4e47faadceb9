"""Reproducing the paper and measuring the controllers: benchmark code, not the daemon.

Nothing on `hydrod run`'s path imports this package; `hydrod bench` does.

- `experiments`: closed-loop runs of a controller on a plant model, in-process (no board), and
  the paper's figures of merit (RMS, steady state, parameter drift);
- `tuning`: the Nelder–Mead minimiser that tunes the baselines;
- `fig10`: the paper's Fig. 10 on the Table 1 plant (`hydrod bench fig10`);
- `identify_accuracy`: `hydrod identify` against each plant's truth (`hydrod bench identify`).
"""
