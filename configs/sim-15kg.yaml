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
  nominal: {a1: 1.9685, a2: -0.9685, b0: 0.2174, b1: 0.0049}
  initial_relative_error: 0.4   # the paper's 40 % initial error
reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
safety: {position_min_mm: 5.0, position_max_mm: 195.0}
logging: {directory: runs}
