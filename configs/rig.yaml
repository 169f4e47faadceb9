# hydrod on the real rig: the DSP/DAQ board on SocketCAN can0 (bring it up first:
#   ip link set can0 type can bitrate 500000 && ip link set can0 up).
# Check it with `hydrod check-config configs/rig.yaml`; every key is documented in docs/configuration.md.
link:
  kind: can
  interface: socketcan        # any python-can interface name (pcan, kvaser, ...)
  channel: can0
  bitrate: 500000             # socketcan takes the bitrate from `ip link`; kept for other interfaces
  node_id: 1                  # the board's node id (DIP switches on the board)
  sample_timeout_s: 0.02      # SAMPLE must arrive within 20 ms of SYNC or the cycle is missed
  reconnect:
    enabled: true             # after a link loss: valve null, then reconnect with backoff ...
    initial_backoff_s: 0.2
    max_backoff_s: 5.0
    auto_rearm: false         # ... but never resume control on its own

period_s: 0.1                 # the paper's T = 0.1 s

calibration:                  # must match the board (encoder 1 um/count, 12-bit ADC/DAC)
  encoder_mm_per_count: 0.001
  encoder_zero_count: 0
  adc_bits: 12
  pressure_full_scale_bar: 250.0
  dac_bits: 12
  dac_full_scale_volts: 10.0

controller:
  mode: both                  # MRAC with static and Coulomb friction compensation
  nominal: {a1: 1.9685, a2: -0.9685, b0: 0.2174, b1: 0.0049}   # Table 1, 15 kg load
  friction:                   # initial guesses, valve volts (measured break-away/Coulomb)
    f_s_pos_volts: 1.0
    f_s_neg_volts: 0.6
    f_c_pos_volts: 0.5
    f_c_neg_volts: 0.3
  initial_relative_error: 0.0 # on the rig the nominal values are the best guess: start there
  reference_model: {omega_n_rad_s: 4.0, zeta: 1.0}

reference:                    # the paper's square wave, relative to where the rod starts
  kind: square
  amplitude_mm: 20.0
  period_s: 20.0

safety:
  stroke_mm: 200.0            # end stop to end stop
  position_min_mm: 25.0       # soft limits: at least max_speed_mm_s x period_s (250 mm/s x 0.1 s
  position_max_mm: 175.0      #   = 25 mm) from each end stop, or a rod at full speed could pass
                              #   the limit and hit the stop between two samples
  max_speed_mm_s: 250.0       # faster than the rod can move: an encoder jump beyond is a glitch
  max_pressure_bar: 180.0     # below the board's own hard limit
  max_valve_volts: 10.0
  missed_sample_budget: 3     # 3 missed samples in a row -> fault
  missed_sample_command: "null"  # valve null in a cycle without a SAMPLE (or hold: the last)
  overrun_budget: 5
  fault_policy: stop          # `hydrod run`: a fault exits 1 (`hydrod serve` latches it
                              # in FAULT and waits for `hydrod ctl reset-fault` instead)

logging:
  directory: /var/lib/hydrod/runs
  flush_interval_s: 0.5
  rotate_bytes: 268435456     # 256 MiB
  rotate_s: 3600

scheduling:                   # needs CAP_SYS_NICE / LimitRTPRIO and LimitMEMLOCK (hydrod.service)
  fifo_priority: 80
  cpu_affinity: [1]
  mlockall: true
  busy_wait_s: 0.0002         # sleep to 200 us before the deadline, then spin
  cpu_dma_latency_us: 0       # PM QoS: keep idle CPUs out of deep C-states while running (the
                              # wake-up from them costs 100 us and more); needs write access to
                              # /dev/cpu_dma_latency (see hydrod.service), else a warning

# `hydrod serve` (the systemd unit): the operator socket and who may use it.
service:
  socket: /run/hydrod/hydrod.sock   # systemd's RuntimeDirectory=hydrod
  socket_group: hydrod-operators    # the socket is 0660 root of trust: only this group connects
  viewers: ["@hydrod-operators"]    # status, watch, experiments
  operators: [alice, bob]           # every command (arm, start, stop, mode, reset-fault, ...)

# What `hydrod ctl start NAME` runs; the top level (reference, controller.mode, duration_s)
# is the experiment `default`. Each one gets its own MCAP file in logging.directory.
experiments:
  fig10:
    description: the paper's square wave, 20 mm, two minutes
    reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
    mode: both
    duration_s: 120
    estimates: carry            # start from the estimates adapted so far (the point of it)
  pid-baseline:
    description: the PID baseline on the same wave, for comparison
    reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
    mode: pid
    controller: {pid: {kp_v_per_mm: 3.0, ki_v_per_mm_s: 1.0}}
    duration_s: 120
  sine-fresh:
    reference: {kind: sine, amplitude_mm: 5.0, period_s: 8.0}
    duration_s: 60
    estimates: fresh            # from controller.nominal / controller.friction again
    then: idle                  # disarm at the end (default: hold the position)
