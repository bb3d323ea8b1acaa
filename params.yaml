# One section per stage. Every knob a stage uses is here; `python -m pipeline.config check` validates.

bench:                      # the simulated rig (used by acquire and characterize)
  material: nylon
  overrides: {}             # dotted actuator parameters, e.g. {strain.hysteresis_width_k: 12.0}
  camera: {}                # camera parameters, e.g. {read_noise_dn: 2.0}

acquire:                    # protocol (c) of the paper: the training-data recordings
  source: bench             # bench: simulate; recorded: validate real sessions from recorded_dir
  recorded_dir: data/recordings
  seed: 20240613
  levels_w: {min: 0.0, max: 4.0, step: 0.4}   # 11 power levels, every ordered pair visited once
  dwells_s: [20, 30, 40]    # one session per excitation/relaxation time
  precondition_s: 60        # hold at the lowest level before the first transition
  log_rate_hz: 10           # power platform log rate
  workers: 0                # parallel sessions; 0 = one per core

characterize:               # protocols (a) and (b): Fig. 1A and 1B
  seed: 7
  training: {base_w: 0.1, amplitudes_w: [1, 2, 3, 4, 5, 6], step_s: 30}
  cycle: {max_w: 6.0, step_w: 0.5, dwell_s: 30, cycles: 2}
