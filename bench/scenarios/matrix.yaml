# The control matrix (issue 15): the hydraulic plant through the full controller stack in
# lockstep, every controller on every variant. `python bench/matrix.py` runs it and checks the
# targets; `hydrod sweep bench/scenarios/matrix.yaml` runs it as any user matrix. Format:
# hydrod/sweep/matrix.py. Change the matrix only with a new `name` (results carry it).
version: 1
name: control-matrix-1
duration_s: 120

base:
  period_s: 0.1
  link:
    kind: sim
    board:
      y0_mm: 100.0
      # encoder quantisation (the board's 1 um counts) and +-1-count jitter on, everywhere
      plant: {name: hydraulic, position_noise_mm: 0.001, position_noise_seed: 1}
  controller:
    # a rig starts from its nominal values (the identified ones, see `controllers`)
    initial_relative_error: 0.0
    # the shipped hydraulic configs' hold window: this plant breaks away in 40-200 um steps
    rest_guard: {hold_counts: [30, 60]}
  safety: {position_min_mm: 5.0, position_max_mm: 195.0}

axes:
  load:
    15kg: {link: {board: {plant: {mass: 15kg}}}}
    1.5kg: {link: {board: {plant: {mass: 1.5kg}}}}
    # a mid-run load change 15 -> 1.5 kg at 40 s and back at 80 s (tuned as 15 kg)
    15-1.5-15kg:
      link: {board: {plant: {mass: 15kg, mass_step_at_s: 40.0, mass_step_kg: 1.5,
                             mass_step_back_at_s: 80.0}}}
  plant:
    nominal: {}
    friction_x0.5: {link: {board: {plant: {friction_scale: 0.5}}}}
    friction_x2: {link: {board: {plant: {friction_scale: 2.0}}}}
    # retract side larger: static 110/150 N, Coulomb 60/80 N, viscous swapped
    friction_reversed: {link: {board: {plant: {friction_reversed: 1}}}}
    # pressure-loaded seals, F_c = F_c0 + f (p_A + p_B): f = 1 N/bar on top of the nominal
    # friction (+55 N at the rest pressures, ~+100 N under load), break-away raised alike
    seal_pressure: {link: {board: {plant: {coulomb_friction_pressure_n_per_bar: 1.0}}}}
    supply_85: {link: {board: {plant: {supply_pressure_scale: 0.85}}}}
    supply_70: {link: {board: {plant: {supply_pressure_scale: 0.70}}}}
    overlap_x0.5: {link: {board: {plant: {overlap_scale: 0.5}}}}
    overlap_x2: {link: {board: {plant: {overlap_scale: 2.0}}}}
  reference:
    square: {reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}}
    sine: {reference: {kind: sine, amplitude_mm: 10.0, period_s: 10.0}}
    trapezoid: {reference: {kind: trapezoid, amplitude_mm: 20.0, ramp_s: 2.0, hold_s: 8.0}}
    # small steps up and down, 5 s holds: where stick-slip dominates
    step_0.05: {reference: {kind: square, amplitude_mm: 0.05, period_s: 10.0}}
    step_0.2: {reference: {kind: square, amplitude_mm: 0.2, period_s: 10.0}}
    step_1: {reference: {kind: square, amplitude_mm: 1.0, period_s: 10.0}}

exclude:
  # the load change on the nominal plant only
  - load: [15-1.5-15kg]
    plant: [friction_x0.5, friction_x2, friction_reversed, seal_pressure, supply_85,
            supply_70, overlap_x0.5, overlap_x2]

# per mass: where the baselines are tuned and `hydrod identify` runs (encoder jitter off there)
nominal:
  15kg: 15kg/nominal/square
  1.5kg: 1.5kg/nominal/square

controllers:
  pid:
    baseline: true
    controller: {mode: pid}
    tune: &pid_tune
      parameters: [kp_v_per_mm, ki_v_per_mm_s, kd_v_s_per_mm, tf_s]
      starts:
        - {kp_v_per_mm: 0.3, ki_v_per_mm_s: 0.5, kd_v_s_per_mm: 0.01, tf_s: 0.05}
        - {kp_v_per_mm: 0.1, ki_v_per_mm_s: 0.05, kd_v_s_per_mm: 0.003, tf_s: 0.2}
      max_evaluations: 120
      duration_s: 40.0
  pid_ff:
    baseline: true
    controller: {mode: pid}
    tune: &ff_tune
      parameters: [kp_v_per_mm, ki_v_per_mm_s, kd_v_s_per_mm, tf_s, ff1_v_s_per_mm,
                   ff2_v_s2_per_mm]
      starts:
        # FF1 from K ~ 18.5 mm/s/V (PLANTS.md), FF2 from the lag: tau/K ~ 2e-4
        - {kp_v_per_mm: 0.3, ki_v_per_mm_s: 0.5, kd_v_s_per_mm: 0.01, tf_s: 0.05,
           ff1_v_s_per_mm: 0.054, ff2_v_s2_per_mm: 0.0002}
        - {kp_v_per_mm: 0.1, ki_v_per_mm_s: 0.05, kd_v_s_per_mm: 0.003, tf_s: 0.2,
           ff1_v_s_per_mm: 0.03, ff2_v_s2_per_mm: 0.001}
      max_evaluations: 160
      duration_s: 40.0
  pid_ff_friction:
    baseline: true
    controller: {mode: pid}
    friction_feedforward_from_identify: true
    tune: *ff_tune
  mrac_none: {controller: {mode: none}, nominal_from_identify: true}
  mrac_static: {controller: {mode: static}, nominal_from_identify: true}
  mrac_coulomb: {controller: {mode: coulomb}, nominal_from_identify: true}
  mrac_both: {controller: {mode: both}, nominal_from_identify: true}

# MRAC-both's friction estimates after 600 s on the paper's Table 1 plant (15 kg, the Fig. 10
# setting: 40 % initial error), against the plant's friction volts
friction_check:
  duration_s: 600
  tolerance: 0.10
  config:
    period_s: 0.1
    link: {kind: sim, board: {y0_mm: 100.0, plant: {name: table1, mass: 15kg}}}
    controller:
      mode: both
      nominal: {a1: 1.9685, a2: -0.9685, b0: 0.2174, b1: 0.0049}
      initial_relative_error: 0.4
  reference: {kind: square, amplitude_mm: 20.0, period_s: 20.0}
  scenarios:
    standard: {}
    reversed_asymmetry:
      link: {board: {plant: {f_s_pos_volts: 0.6, f_s_neg_volts: 1.0, f_c_pos_volts: 0.3,
                             f_c_neg_volts: 0.5}}}
    coulomb_x2:
      link: {board: {plant: {f_c_pos_volts: 1.0, f_c_neg_volts: 0.6}}}
