# Daemon + virtual board in one file: `hydrod run --config configs/sim-15kg.yaml` starts the board
# process itself (hydraulic plant, 15kg load) over a serial link and runs the paper's square wave.
link:
  kind: sim
  transport: serial
  board:
    timing: realtime
    plant: {name: hydraulic, mass: "15kg"}
    y0_mm: 100.0
period_s: 0.1
controller:
  mode: both
  # The hydraulic plant's own linearisation (extending, w_op 3 V, T = period_s) and its
  # valve-referred friction (mostly the valve overlap), from `python -m
  # sim_target.plants.linearise` (sim_target/PLANTS.md); tests/unit/daemon/test_config.py
  # recomputes them from the plant. Not Table 1's model: this plant is an integrator
  # (K 18.55 mm/s/V, tau 3.8 ms << T) with the same gain for both loads.
  nominal: {a1: 1.0, a2: -3.44542e-12, b0: 1.78512, b1: 0.0702971}
  friction: {f_s_pos_volts: 1.002, f_s_neg_volts: 0.8018, f_c_pos_volts: 0.99701,
             f_c_neg_volts: 0.79694}
  initial_relative_error: 0.4   # the paper's 40 % initial error
  # The rod of this plant breaks away in 40-200 um steps, so it can rarely settle within one
  # count of target and the default hold (1, 2 counts) seldom engages: it hunts at ~2 Hz.
  # A 30/60 um window stops that (measured in-process: RMS at rest 0.061 -> 0.020 mm).
  rest_guard: {hold_counts: [30, 60]}
reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
safety: {position_min_mm: 25.0, position_max_mm: 175.0}   # >= max_speed_mm_s x period_s (25 mm) from the stops
logging: {directory: runs}
