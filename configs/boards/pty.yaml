# The virtual board on a serial device. For a pty pair, e.g.
#   socat -d -d pty,raw,echo=0,link=/tmp/hydrod-board pty,raw,echo=0,link=/tmp/hydrod-host
# the board opens one end by path and hydrod the other:
#   hydrod sim --config configs/boards/pty.yaml
# A board config (a `transport:`, no `link:`); `hydrod check-config` validates it as one.
transport:
  kind: serial
  port: /tmp/hydrod-board
  baud: 115200
timing: realtime
sample_period_s: 0.1
plant:
  name: table1
  mass: 15kg
y0_mm: 100.0             # mid-stroke: inside the daemon's soft limits (25..175 mm)
command_timeout_ms: 300
board_id: 2
firmware_version: "1.0.0"
rng_seed: 2
control_socket: /tmp/hydrod-sim-pty.sock
