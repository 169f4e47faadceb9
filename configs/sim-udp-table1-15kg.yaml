# Two processes on one CAN bus (python-can udp_multicast on an interface-local IPv6 group):
#   hydrod sim --config configs/sim-udp-table1-15kg.yaml     # the board (reads `sim:`)
#   hydrod run --config configs/sim-udp-table1-15kg.yaml     # the daemon (reads `link:`)
link:
  kind: can
  interface: udp_multicast
  channel: "ff11::1:3"        # interface-local: never leaves this host
  bitrate: null
  node_id: 1
  # python-can binds ("", port): every bus on one UDP port hears every group joined on the
  # host, so a private bus needs its own port as well (below the ephemeral range, 32768).
  bus_kwargs: {port: 23113}
sim:
  transport: {kind: can, interface: udp_multicast, channel: "ff11::1:3", node_id: 1,
              bus_kwargs: {port: 23113}}
  timing: realtime
  sample_period_s: 0.1
  plant: {name: table1, mass: "15kg"}
  y0_mm: 100.0
period_s: 0.1
controller:
  mode: both
  nominal: {a1: 1.9685, a2: -0.9685, b0: 0.2174, b1: 0.0049}
  initial_relative_error: 0.4   # the paper's 40 % initial error
reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
safety: {position_min_mm: 25.0, position_max_mm: 175.0}   # >= max_speed_mm_s x period_s (25 mm) from the stops
logging: {directory: runs}
