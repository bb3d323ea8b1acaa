# A few minutes' worth of everything: for the end-to-end test and a first look.
acquire:
  levels_w: {min: 0.0, max: 4.0, step: 1.0}   # 5 levels, 20 transitions per session
  dwells_s: [15, 25]
  precondition_s: 15
  session_transitions: 0    # the paper's one session per dwell: the tiny circuit is too short to cut (the cut's own
                            #   tests: tests/test_acquire.py, tests/test_protocols.py)
denoise:
  max_rejected_fraction: 0.15  # measured 4 of 40: two small reversals, two 15 s dwells whose τ is not identified
characterize:
  training: {amplitudes_w: [2, 6], step_s: 20}
  cycle: {max_w: 6.0, step_w: 1.5, dwell_s: 20, cycles: 1}
train:
  epochs: 300
  log_every: 50
evaluate:
  seeds: [11]
  validation_targets: 4
  offgrid_targets: 2
  precondition_s: 30
  camera_check_targets: 1
  gp_restarts: 0
  sequences: {programs: 1, setpoints: 12}
  gate: {resamples: 999}
finetune:
  epochs: 100
  data_fraction: 0.5
  learning_curve: {fractions: [0.5, 1.0], seeds: [7, 8], members: 2, goal_fraction: 0.5}
  source: {force: true}
materials:
  nitinol:
    acquire:
      levels_w: {min: 0.06, max: 0.26, step: 0.05}   # 5 levels
      dwells_s: [6, 10]
      precondition_s: 10
    denoise:
      max_rejected_fraction: 0.8
    evaluate:
      precondition_s: 10
# a 300-epoch model is not meant to pass the evaluation gate: the stages that need a promoted model take the
# candidate instead, and say so (the bundle records "forced": true)
deploy:
  registry: {force: true}
  max_std_w: 5.0            # a 300-epoch model's calibrated σ is wide (≈0.3–1 W): with the default 0.3 W every
                            #   target would go to the fallback, and the end-to-end tests would never play the
                            #   ensemble itself (the fallback and refusal paths have their own tests: test_fallback)
