# Daemon + virtual board in one file: `hydrod run --config configs/sim-table1-1.5kg.yaml` starts the board
# process itself (table1 plant, 1.5kg load) over a serial link and runs the paper's square wave.
link:
  kind: sim
  transport: serial
  board:
    timing: realtime
    plant: {name: table1, mass: "1.5kg"}
    y0_mm: 100.0
period_s: 0.1
controller:
  mode: both
  nominal: {a1: 1.7261, a2: -0.7261, b0: 0.0222, b1: 0.0045}
  initial_relative_error: 0.4   # the paper's 40 % initial error
reference: {kind: square, amplitude_mm: 2.0, period_s: 20.0}
safety: {position_min_mm: 25.0, position_max_mm: 175.0}   # >= max_speed_mm_s x period_s (25 mm) from the stops
logging: {directory: runs}
