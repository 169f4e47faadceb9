# The virtual board over a serial link (a pty pair that `hydrod run` creates), table1 15 kg.
link:
  kind: sim
  transport: serial
  board:
    plant: {name: table1, mass: "15kg"}
    y0_mm: 100.0
controller: {initial_relative_error: 0.4}   # the paper's 40 % initial error
reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
logging: {directory: runs}
