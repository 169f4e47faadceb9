# hydrod serve against the virtual board, to try the service without a rig:
#   hydrod serve --config configs/sim-service.yaml --socket /tmp/hydrod.sock &
#   hydrod ctl --socket /tmp/hydrod.sock status     # IDLE: connected, disarmed, valve null
#   hydrod ctl --socket /tmp/hydrod.sock arm        # HOLDING where the rod is
#   hydrod ctl --socket /tmp/hydrod.sock start fig10 --set reference.amplitude_mm=10
#   hydrod ctl --socket /tmp/hydrod.sock mode pid   # bumpless, while RUNNING
#   hydrod ctl --socket /tmp/hydrod.sock watch      # a live status line (^C)
# The board is the lockstep Table 1 plant at 4x real time (the loop period is 25 ms).
link:
  kind: sim
  transport: serial
  sample_timeout_s: 0.02
  board:
    timing: lockstep
    plant: {name: table1, mass: 15kg}
    y0_mm: 100.0
period_s: 0.1
time_scale: 4.0
controller: {mode: both, initial_relative_error: 0.0}
reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
logging: {directory: runs, status_line: false}
service:
  socket: /tmp/hydrod.sock
experiments:
  fig10:
    description: the paper's square wave for two minutes
    reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
    duration_s: 120
  sine:
    reference: {kind: sine, amplitude_mm: 5.0, period_s: 8.0}
    mode: coulomb
    duration_s: 60
    then: idle
