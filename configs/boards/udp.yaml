# The virtual board on python-can's udp_multicast bus (no SocketCAN needed).
# Run:  hydrod sim --config configs/boards/udp.yaml   (or python -m sim_target --config ...)
# A board config (a `transport:`, no `link:`); `hydrod check-config` validates it as one.
# The group must be interface-local IPv6 (ff11::...): other groups leave the host.
# python-can binds the wildcard address, so on Linux every bus on the same UDP port hears
# every group's traffic: runs that must not hear each other need distinct ports, too.
transport:
  kind: can
  interface: udp_multicast
  channel: "ff11::1:3"
  node_id: 1
  bus_kwargs: {port: 43113}   # python-can's default port; hydrod must use the same
timing: realtime          # or lockstep: one sample period of plant time per SYNC
sample_period_s: 0.1
plant:
  name: table1            # the paper's discrete model; or "hydraulic"
  mass: 15kg
y0_mm: 100.0             # mid-stroke: inside the daemon's soft limits (25..175 mm)
calibration:
  encoder_mm_per_count: 0.001
  adc_bits: 12
  pressure_full_scale_bar: 250.0
  dac_bits: 12
  dac_full_scale_volts: 10.0
transducers:
  a: {noise_bar: 0.2, offset_bar: 0.0}
  b: {noise_bar: 0.2, offset_bar: 0.0}
command_timeout_ms: 300
board_id: 1
firmware_version: "1.0.0"
over_pressure_bar: 200.0
rng_seed: 1
control_socket: /tmp/hydrod-sim-udp.sock
faults: []                # e.g. - {after_syncs: 100, fault: {kind: drop_replies, count: 2}}
