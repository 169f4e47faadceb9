"""hydrod as a rig service: `hydrod serve` and its operator interface, `hydrod ctl`.

- `config`: the `experiments:` and `service:` sections of the config (pydantic models);
- `experiments`: an experiment (with `--set` overrides) resolved into what the core runs;
- `protocol`: the socket's JSON-lines requests and answers (docs/service.md);
- `access`: who may command it (SO_PEERCRED against `service.viewers` / `operators`);
- `server`: the socket thread (never touches the driver: a queue to the control loop);
- `engine`: what the control loop does with the commands at its cycle boundaries;
- `logs`: one MCAP file per experiment, the service log for the samples in between;
- `client`: `hydrod ctl`.

The lifecycle state machine itself is pure and lives in `hydrod.lifecycle`; the per-cycle
decisions (and the hooks that apply state changes at a cycle boundary) in `hydrod.cycle`.
"""
