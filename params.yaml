# One section per stage. Every knob a stage uses is here; `python -m pipeline.config check` validates.

bench:                      # the simulated rig (used by acquire, characterize and evaluate)
  material: nylon           # the default; each stage runs per material (dvc.yaml foreach, --material)
  overrides: {}             # dotted actuator parameters, e.g. {strain.hysteresis_width_k: 12.0}
  camera: {}                # camera parameters, e.g. {read_noise_dn: 2.0}

acquire:                    # protocol (c) of the paper: the training-data recordings
  source: bench             # bench: simulate; recorded: validate real sessions from recorded_dir
  recorded_dir: data/recordings
  seed: 20240613
  levels_w: {min: 0.0, max: 4.0, step: 0.4}   # 11 power levels, every ordered pair visited once
  dwells_s: [20, 30, 40]    # one session per excitation/relaxation time
                            #   (extended by 25 and 35 s: +0.003 mm, level by pair; benchmarks/recording_size.sh)
  precondition_s: 60        # hold at the lowest level before the first transition
  session_transitions: 11   # > 0: each dwell's circuit recorded in sessions of at most this many transitions, each
                            #   from rest at the lowest level (on a rig: an hour's rest before each); 0: the paper's
                            #   one session per dwell. 11, chosen from the physics diagnosis (benchmarks/
                            #   start_states.py: the labels' end shift +0.100 → +0.062 mm): on 3 recordings each, the
                            #   same targets, trajectories and envelope (benchmarks/recording_protocol.sh), nylon's
                            #   ensemble gains +0.023, +0.021, +0.009 mm (fresh seeds 14-16: +0.024, +0.019, +0.009),
                            #   sequences level (docs/evaluation.md). Nitinol keeps the paper's (materials, below)
  log_rate_hz: 10           # power platform log rate
  workers: 0                # parallel sessions; 0 = $PIPELINE_WORKERS, else one per core

characterize:               # protocols (a) and (b): Fig. 1A and 1B
  seed: 7
  training: {base_w: 0.1, amplitudes_w: [1, 2, 3, 4, 5, 6], step_s: 30}
  cycle: {max_w: 6.0, step_w: 0.5, dwell_s: 30, cycles: 2}
  sources: {power_w: 2.0, duration_s: 120}   # constant P, V and I set to deliver this at ambient, held this long

track:                      # marker tracking in every session's video (or Tracker import)
  search_px: 12             # search window margin around the predicted position
  min_score: 0.6            # NCC score below which the marker is re-acquired over the whole frame
  subpixel: gaussian        # peak refinement: gaussian or parabolic
  template_inset_px: 0      # shrink the template inside marker_roi_px
  max_lost_fraction: 0.02   # the stage fails if more frames than this are lost in a session
  prefer: video             # video or tracker, for sessions that carry both
  workers: 0                # parallel sessions; 0 = $PIPELINE_WORKERS, else one per core
  sync:                     # session.json's video_start_in_log_s: "auto": the video's start on the log clock, found
                            #   by matching the motion's rate with the log (pipeline/vision/sync.py); the track
                            #   stage writes it to data/interim/<m>/track/<session>.sync.json, resample uses it
    search_s: 60            # offsets searched: ± this around the log's t = 0 (s)
    min_confidence: 1.5     # refused (set the offset by hand) when the best correlation peak is less than this × the
                            #   best competing peak: periodic identical steps score ≈1.0–1.1 on the bench, the
                            #   recording sessions ≥ 2.1 (benchmarks/sync.py, both materials)
    exclusion_s: 5.0        # a competing peak lies farther than this from the best (outside its main lobe)
    reference: power        # power: the power steps through a delayed first-order response (the matched filter);
                            #   resistance: the logged resistance, for materials whose resistance follows their strain
    tau_s: 10.0             # the power reference's response time (nylon ≈ 10 s)
    delay_s: 2.0            # … and its lag behind each step: the muscle's own, which power and motion alone cannot tell
                            #   from the clock's. Measured on the realistic nylon bench with the true offsets known
                            #   (benchmarks/sync.py: 4 specimens × the recording protocol and the tiny profile):
                            #   1.63–2.55 s, mean 2.02, so the estimate is good to about ±0.55 s, not to a frame.
                            #   On a rig: measure it once on a session whose offset is known
    smooth_s: 0.2           # σ of the Gaussian derivative that turns displacement (and resistance) into rates (s)
    min_steps: 2            # power steps the video must contain at the estimate
    min_overlap: 0.5        # share of the video's tracked frames the log must cover at a candidate offset

resample:                   # track + power log onto one uniform clock
  rate_hz: 10
  max_gap_s: 0.5            # never interpolate displacement across longer runs of lost frames

denoise:                    # τ-fit of every transition: d(t) = Df + (Di − Df)·exp(−t/τ)
  min_points: 20            # fewer measured samples: rejected
  min_valid_fraction: 0.8   # more missing samples: rejected
  flat_mm: 0.02             # |Df − Di| below this: rejected as flat
  min_monotonicity: 0.5     # net change / total variation of the smoothed samples
  min_r2: 0.9
  tau_bounds_s: [0.1, 200]
  max_delay_s: 5.0          # fitted dead time before the response starts (0: the paper's pure exponential)
  max_tau_rel_se: 0.3       # τ's standard error above 30 % of τ: the segment saw too little of the exponential and its
                            #   asymptote is an extrapolation (rejected: "tau not identified")
  max_rejected_fraction: 0.2  # the stage fails when more transitions than this are rejected. Measured on the default
                            #   realistic nylon bench: 11.9 % (42 of 354) in sessions of 11, 12.4 % (41 of 330) in
                            #   the paper's sessions (other recordings: 13.8-15.4 %), nearly all 0.4 W reversals that
                            #   stay inside the ≈1 W hysteresis band (they barely move, or keep creeping the old way: not
                            #   exponential), and 5 short dwells whose τ is not identified
  history_moves: 3          # the holds before each transition (power, duration), recorded for state-aware inputs
  grid_size: 40             # log-spaced τ candidates of the exact grid stage (then polished by least squares)
  delay_grid_size: 11       # dead-time candidates of the grid stage

split:                      # the network's dataset: 100 points of each denoised trajectory → power
  points: 100
  group: pair               # hold out whole (P_from, P_to) pairs at all dwells; none: the paper's split by transition
  val_fraction: 0.3         # held-out validation: only judges, never chooses
  inner_fraction: 0.2       # of the training pairs: the inner validation set every model choice is made on
  seed: 42
  stratify: true            # keep the heating/cooling proportions in every set

train:                      # the ensemble neural controller (paper Fig. 4)
  members: 20               # networks, each on its own bootstrap resample
  epochs: 6000              # with the schedule below, chosen on nylon's inner set by the one-standard-error rule
                            #   (the shortest within one SE of the best; benchmarks/model_sweep.py --schedule, inner
                            #   first-order RMSE, mm): 10000:2000 0.187 (SE 0.029), 8000:1600 0.200, 6000:1200 0.200;
                            #   10000 epochs took 144–158 s on the 2-core machine, over train's 120 s budget. Session
                            #   20 tried 3000:600 for the pipeline's budget (the networks 144 → 63 s): inner 0.146
                            #   (SE 0.024) against 0.145, so the one-SE rule on 41 moves would take it, but on the 202
                            #   inner + out-of-bag moves the stack is chosen on it is +0.005 [−0.001, +0.011] mm worse
                            #   (0.202 against 0.197) and on the bench significantly worse (+0.010 [+0.002, +0.035] mm,
                            #   paired; 31 moves to the fallback against 22; floor 1.54: the gate fails): not taken
  widths: [100, 50, 50, 20, 20, 20]   # ReLU hidden layers; 200 inputs, 1 linear output
  batch_size: 0             # 0 = full batch
  learning_rate: 0.002      # Adam, with an exponential schedule:
  lr_decay_rate: 0.5        #   × 0.5 …
  lr_decay_epochs: 1200     #   … every 1200 epochs (the same five halvings as 2000 over 10000)
  l2_mean: 1.2e-3           # each member's L2 weight ~ N(mean, std²), redrawn while negative; the loss is in units
  l2_std: 1.2e-3            #   of the targets' std. Chosen on nylon's inner validation set (never the held-out one):
                            #   inner RMSE 0.1361/0.1211/0.1197/0.1266 W at mean = std = 2/6/12/24 × 1e-4
                            #   (python benchmarks/model_sweep.py --l2 …, realistic bench)
  inputs: [paper]           # what the network is given, in this order (any of): paper (the 100 desired (t, d) points),
                            #   compact (Di, Df, τ, dead time, duration), history (the powers and durations of the
                            #   denoise.history_moves holds before the move), resistance (R/R_rest − 1 just before the
                            #   command, and its change over the previous move: the runner reads it before each move)
  loss: displacement        # displacement: power errors weighted by (dD/dP)², what the user feels (mm); power: the
                            #   paper's W². Inputs and loss chosen on nylon's inner set by benchmarks/model_sweep.py
                            #   (one-standard-error rule; inner first-order RMSE, mm: paper 0.1851 (power) / 0.1824
                            #   (displacement), compact 0.220/0.216, compact+history 0.259/0.255,
                            #   compact+history+resistance 0.260/0.255, paper+history+resistance 0.179/0.177;
                            #   SE ≈ 0.02 mm: the state inputs do not resolve on 42 inner moves). On the 41 inner
                            #   + 161 out-of-bag fit moves (pair bootstrap), paired against paper (session 12's data,
                            #   benchmarks/model_sweep.py): paper+history+resistance +0.011 [−0.003, +0.025], paper+
                            #   resistance +0.002 [−0.009, +0.011], paper+history +0.006 [−0.005, +0.019], compact
                            #   +0.053 [+0.032, +0.079] mm: compact is worse, the state inputs no better, paper stays.
                            #   Nitinol from scratch (prior branch, benchmarks/model_sweep.py --material nitinol, all its
                            #   data; 28 inner moves): paper 0.145 (SE 0.031), paper+resistance 0.143, paper+history+
                            #   resistance 0.185 mm: its resistance (the phase fraction) adds nothing Di does not carry.
                            #   Session 38, nylon under today's loss and stack (226 selection moves, mm): paper 0.1269,
                            #   +history 0.1274, +resistance 0.1283, +both 0.1282; bench paired against paper −0.0016
                            #   [−0.0066, +0.0023], −0.0002 [−0.0033, +0.0012], +0.0009 [−0.0043, +0.0061]: paper stays
  seed: 2024
  log_every: 100            # loss curves every N epochs (MLflow child runs, DVC plots)
  sensitivity: forward      # where the displacement loss and every score read dD/dP: pooled (one steady-state curve
                            #   of all fit moves, before session 35), branch (each move's own hysteresis branch's
                            #   curve), trajectory (on its branch, the RMS of ∂d/∂P along the level's planned move: the
                            #   end point's slope and τ's, sensitivity.LevelPlant.tangent_rms; session 35) or forward
                            #   (trajectory's loss weights; every score after training prices a move's power error
                            #   through its branch's plant, the displacement the wrong power makes along the planned
                            #   move, not the tangent times the error: sensitivity.LevelPlant.errors_mm; session 37).
                            #   Paired on the bench against trajectory, nitinol +0.0083 [+0.0025, +0.0171] mm (seeds
                            #   11-13) and +0.0121 [+0.0065, +0.0196] (fresh 14-16), all on its cooling moves (the ones
                            #   trajectory lost against pooled); nylon's controller bit for bit the same.
                            #   Session 35, the whole of train and finetune retrained, bench paired against pooled on the
                            #   same targets, states and noise (pooled − other, BCa 95 %), seeds 11-13 / fresh 14-16:
                            #   branch: nylon −0.0001 [−0.0009, +0.0007] / +0.0004 [−0.0004, +0.0012] mm, nitinol
                            #   +0.0050 [−0.0027, +0.0146] / −0.0064 [−0.0135, +0.0022] (level); trajectory: nylon
                            #   +0.0025 [+0.0007, +0.0072] / +0.0020 [+0.0005, +0.0075] (floor 1.461 → 1.429 / 1.417 →
                            #   1.389), nitinol +0.0216 [+0.0061, +0.0411] / +0.0088 [−0.0107, +0.0270] (floor 2.03 →
                            #   1.85 / 2.17 → 2.10; its cooling moves lose on both, −0.020 / −0.023 mm, heating gains)
  prior: none               # residual learning: branch (the network predicts the correction to the branch-aware
                            #   baseline's power; its heating and cooling curves, fitted on the fit rows, travel in
                            #   the bundle) or none (the power itself, the paper's way). Inner first-order RMSE (mm),
                            #   none / branch (benchmarks/model_sweep.py --prior none branch): nylon paper 0.182 /
                            #   0.261, paper+compact 0.184 / 0.199 (SE ≈ 0.026; the branch curves alone 0.321);
                            #   nitinol from scratch, paper 0.353 / 0.141 (SE 0.13 / 0.03; the curves alone 0.225).
                            #   One-SE rule on nylon: none. Nitinol is fine-tuned: finetune.priors. A residual on the
                            #   gp baseline (session 16, model_sweep.py --prior none gp; not a choice here: no bundle
                            #   carries a GP): inner 0.178 against none's 0.190 (SE 0.029), but on the 202 inner +
                            #   out-of-bag moves +0.036 [+0.008, +0.070] mm worse (0.253 against 0.217; that score can
                            #   be biased against it: a move's neighbours carry GP offsets fitted with its label); the
                            #   GP alone scores 0.212 there (cross-fitted by pair). Unresolved: not taken
  stack: gp                 # gp: each member's power is shrunk toward the gp baseline's Gaussian process (fitted on the
                            #   fit rows; the bundle carries it as arrays), w·member + (1 − w)·GP, w of stack_weights
                            #   chosen on the inner + out-of-bag moves by the loss's metric (pipeline/model/stack.py);
                            #   none: the networks alone, the paper's way. Fine-tuning does not stack (not measured).
                            #   Session 18, nylon: w = 0.5 chosen (first-order mm on 202 moves: 0.200 / 0.197 / 0.202 /
                            #   0.217 for w 0.25 / 0.5 / 0.75 / 1); bench 0.153 mm, 1.45× the floor (unstacked 0.167,
                            #   1.58×), gp − ensemble +0.004 [−0.002, +0.011]: the gate promotes it. Fresh seeds
                            #   14–16: 0.160 vs 0.179 mm unstacked (+0.019 [+0.010, +0.035]), floor 1.504 (fails)
  stack_weights: [0.25, 0.5, 0.75, 1.0]   # the networks' share; 1.0 is no stack, 0 (the GP alone) is not offered
  stack_by_direction: true  # w chosen apart for heating and cooling moves (target above or below the start), each on
                            #   its own selection moves (a direction with fewer than 20 keeps the pooled w), for the
                            #   finetune stage's candidates too. Session 34, nylon's 226 selection moves (first-order
                            #   mm at w 0.25 / 0.5 / 0.75 / 1): pooled 0.164 / 0.164 / 0.180 / 0.209 (w = 0.5);
                            #   heating, 127 moves, 0.194 / 0.190 / 0.195 / 0.209 (0.5); cooling, 99 moves, 0.115 /
                            #   0.121 / 0.157 / 0.209 (0.25): the GP places a cooling move (convection, not the supply,
                            #   drives it) better than the networks. Bench, paired against the pooled w on the same
                            #   targets, states and noise (pooled − per direction): seeds 11-13 0.1192 → 0.1138 mm,
                            #   +0.0053 [+0.0009, +0.0100] (cooling +0.0167 [+0.0087, +0.0251]), floor 1.529 → 1.461;
                            #   fresh seeds 14-16 0.1038 → 0.1011, +0.0027 [−0.0021, +0.0081] (cooling +0.0087 [+0.0001,
                            #   +0.0192]), floor 1.455 → 1.417. The idea came from seeds 11-13's breakdown by direction;
                            #   14-16 are its check. Nitinol's chosen candidate keeps w = 0.5 both ways (unchanged)
  stack_restarts: 2         # the GP's kernel fit restarts
  stack_refit: false        # true: once w is chosen (on the fit rows' GP), the GP the bundle carries is fitted again on
                            #   the fit and inner rows, the gp baseline's data. Session 38, train and finetune rerun,
                            #   bench paired against false (false − true, BCa 95 %), seeds 11-13 / fresh 14-16: nylon
                            #   +0.0009 [−0.0027, +0.0050] / −0.0012 [−0.0043, +0.0023] mm, nitinol +0.0018 [−0.0028,
                            #   +0.0082] / −0.0004 [−0.0057, +0.0051]: level on both draws, not taken
  bootstrap: pair           # what each member resamples: pair (whole (P_from, P_to) pairs, every dwell of a pair
                            #   together: a member that left a move out saw none of its pair, so its out-of-bag moves
                            #   are new moves to it, as the validation's and the rig's are) or row (single moves)
  calibration_coverage: 0.95  # the members' spread is scaled so that ±2σ covers this share of new moves: the split-
                            #   conformal quantile of the inner moves' z-scores and, with bootstrap: pair, every fit
                            #   move's from the members that left it out (jackknife+-after-bootstrap), so a small
                            #   dataset (nitinol's fine-tuning fraction: 3 inner moves) is calibrated too; an out-of-
                            #   bag score from k members is put on the 20 members' scale (training.member_count_ratio).
                            #   Validation ±2σ coverage on the default bench: nylon 97.7 % (84 of 86), nitinol 98.5 %
                            #   (66 of 67); before the tail correction 100 % and 100 % (benchmarks/calibration.py). The
                            #   runner's refusal threshold reads the calibrated σ; 0 keeps the raw spread
  early_stopping: true      # each member keeps its weights from its best logged epoch on the inner validation set
  deterministic: true       # bit-identical models for a seed: XLA's compiled CPU steps are (trained twice and compared,
                            #   tests/test_train.py); on a GPU, TensorFlow's op determinism instead, without XLA
  xla: true                 # XLA-compiled training steps: train's networks 1.47× faster on the 2-core machine than op
                            #   by op (benchmarks/train.py: 74 s against 109 s), the finetune stage 294 → 203–229 s; false:
                            #   TensorFlow's graph, with op determinism
  registry: {name: "controller-{material}", alias: candidate}

evaluate:                   # every controller on the same targets, states and noise (paired), five runs each
  source: bench             # bench: run the targets on the simulated bench; recorded: score the sessions a rig
                            #   recorded from the plan (runner.py record --protocol evaluation; docs/rig.md)
  recorded_dir: data/evaluations   # recorded: <recorded_dir>/<material>/<session>/, the data contract's form
  runs: 5
  precondition_s: 60        # from rest, hold the target's starting power this long before each run
  seeds: [11, 12, 13]       # target draws, pooled (the verdict is also reported per seed)
  validation_targets: 36    # per seed: held-out moves (whole power pairs never seen in training)
  offgrid_targets: 12       # per seed: new moves between the trained power levels
  measure: model            # model: the bench through the camera's measured error model; camera: render and
                            #   track every run (slow); direct: the bench's own output
  camera_check_targets: 4   # these targets are also measured through the camera path, to check the error model
  learning_curve_seeds: [11]   # the targets of these draws also run every learning-curve point's ensemble (when the
                            #   model folder holds them: finetune writes models/<m>/curve/), for the curve's bench
                            #   RMSE and its paired fine-tuned vs from-scratch CIs (metrics/<m>/evaluate.json:
                            #   learning_curve); [] skips them
  envelope_margin: 0.02     # targets beyond the trained displacement range ± this share of the stroke are refused
  oracle_tolerance: 0.002   # the oracle's power search stops within this share of the trained power range
  gp_restarts: 2            # the Gaussian-process baseline's kernel fit restarts
  model_radii: 5            # the identified-model baseline's play operators (besides r = 0) …
  model_knots: 8            # … and the hinges of its nonlinear map
  sequences: {programs: 3, setpoints: 12, seed: 5}   # programs through the runner's planner, five runs each
  gate:                     # promote when the ensemble is significantly better than must_beat, not significantly
    max_floor_ratio: 1.5    #   worse than not_worse_than (paired 95 % CIs) and within this of the oracle's RMSE
    confidence: 0.95
    resamples: 9999
    must_beat: [static, branch, model]
    not_worse_than: [gp]
  promote_alias: champion
  workers: 0

deploy:                     # the registered model → a self-contained runner bundle (models/deployed/<material>/)
  registry:                 # only a version the evaluation gate promoted is deployed, unless forced: then the
    name: controller-{material}   # fallback alias's version is, and the bundle says so
    alias: champion
    force: false
    fallback_alias: candidate
  target: models/deployed/{material}   # may be a mounted device path
  max_power_w: null         # P_max the runner clamps to (null: the highest trained power)
  max_std_w: 0.3            # the runner refuses moves whose ensemble std exceeds this (W). The std is the calibrated
                            #   one (train.calibration_coverage), so the threshold means what it says: ±2σ = ±0.6 W
                            #   covers 95 % of new moves. Set when nylon's factor was 1.52 (inner set alone, which
                            #   covered 89 %); the out-of-bag calibration's 2.29 (95 %) made it refuse 28 of 144
                            #   bench targets, the hardest (evaluate.json: accepted); the stacked ensemble's 4.29 on
                            #   a spread halved by w = 0.5 (2.14 on the networks' own) flags 22 (session 18; this
                            #   bound and deploy.on_uncertain were chosen on the unstacked model). Not raised to hide that
  on_uncertain: blend       # such a move: blend (the ensemble's mean and the bundle's branch-aware fallback, its
                            #   heating and cooling curves of the training moves, weighed by their precisions: the
                            #   move's calibrated σ against the curves' own leave-one-pair-out error; the plan says
                            #   so), fallback (the curves alone) or refuse (the power before it stays). Chosen on
                            #   nylon's inner set (benchmarks/refusal.py, first-order mm, 6 of 41 moves flagged):
                            #   hold 0.618, fallback 0.302, blend 0.220; hold − fallback +0.316 [+0.164, +0.508],
                            #   fallback − blend +0.083 [+0.030, +0.191]; playing the ensemble anyway scores 0.183
                            #   there (blend − act +0.037 [−0.009, +0.122]), but the threshold is the user's bound.
                            #   Blending every move, not only the flagged ones: 0.205 (− blend −0.014 [−0.046,
                            #   +0.005]); on nitinol's 3 inner moves +0.016 [+0.013, +0.028] worse: not taken

finetune:                   # adapt a trained controller to another material (runs for nitinol, from nylon)
  source_material: nylon
  source:                   # the promoted source controller is fine-tuned; when the source's gate failed, its
    name: controller-{material}   # fallback is (force: true), and finetune.json says so (source_forced), so the
    alias: champion         #   second material's results are still made and read for what they are
    force: true
    fallback_alias: candidate
  registry: {name: "controller-{material}", alias: candidate}
  data_fraction: 1.0        # share of the new material's training transitions the deployed controller is fine-tuned
                            #   on: all of them (the learning curve measures 10–100 %, and the transfer goal reads
                            #   learning_curve.goal_fraction). Session 31, a copy of the default workspace (frozen, stack
                            #   gp at w = 0.5 chosen on 160 selection moves): 0.245 mm, branch +0.142 [+0.105, +0.182],
                            #   model +0.051, static +0.270 (0.48×), gp +0.020 [−0.010, +0.046]; fresh draws (seeds
                            #   14–16) 0.263 mm, every baseline significantly worse (gp +0.048 [+0.013, +0.090], 0.49×
                            #   static), floor 2.05 / 2.17. At 0.25 (the default until session 32) every learner on the
                            #   fraction's 42 rows shares their bias (benchmarks/power_gap.py) and the branch-aware
                            #   inverse was better (−0.010 [−0.019, −0.000] mm). It waited on the stage's time: the
                            #   candidates train on 4× the rows. Since session 32 a frozen body's head trains alone on
                            #   the body's features (benchmarks/finetune_split.py), and the stage at 1.0 (≈660 s on
                            #   session 32's slow host) takes no longer than 0.25 did without it (701 s in the same hour)
  min_samples: 4            # a fraction with fewer transitions is refused
  epochs: 3000              # fine-tuning epochs (Adam at learning_rate, its own decay schedule below)
  learning_rate: 5.0e-4
  lr_decay_epochs: 2000     # fine-tuning's own schedule (× train.lr_decay_rate every this many epochs)
  seed: 7                   # which transitions make up the fraction
  strategies: [l2sp, frozen]  # each trained on the fraction, the one with the lowest inner error kept: l2sp (L2
                            #   toward the source's weights), frozen (the body kept, the last head_layers refitted);
                            #   l2 (toward zero: the prior can be erased) is the earlier behaviour
  head_layers: 2
  priors: [source, branch]  # what the fine-tuned network predicts, each with every strategy (the lowest inner error
                            #   kept, with the strategy): source (as the source does: nylon's network, the power),
                            #   branch (the correction to the branch-aware baseline fitted on the fraction's fit
                            #   rows; a source that predicts the power gets its output re-normalized and its head
                            #   learns the correction). Residual learning paid on nitinol from scratch (train.prior)
  stack: [branch, gp]       # what every candidate's members are shrunk toward (train.stack's kinds: none, gp, branch;
                            #   w of train.stack_weights chosen on the inner and out-of-bag moves against a target
                            #   that never saw the move's pair); for a branch residual this scales the correction by w.
                            #   Each (strategy, prior) is trained once and stacked with every kind listed; the
                            #   candidate (strategy × prior × stack) is chosen on the same moves (the inner and the
                            #   out-of-bag ones, not the inner alone). Session 19, at 25 % and branch alone: frozen at
                            #   w = 0.25 chosen, bench 0.291 mm against 0.337 unstacked. The learning curve is not
                            #   stacked (a stack is fitted per ensemble)
  learning_curve:           # fine-tuned (the chosen strategy) against from scratch at every fraction × seed, each arm
    fractions: [0.1, 0.25, 0.5, 1.0]   # one stacked model (members of all points trained together); [] disables
    seeds: [7, 8, 9]
    members: 2              # per curve point (× 3 seeds: 6 per fraction). The from-scratch comparisons at
                            #   data_fraction and at 100 % are the curve's points (mean over seeds); a fraction the
                            #   curve lacks gets a full ensemble trained from scratch. The from-scratch points are
                            #   trained with every prior of finetune.priors, each fraction keeping the one its points'
                            #   inner and out-of-bag moves score lowest (since session 33; the baseline gets the choice
                            #   the fine-tuned arm gets)
    goal_fraction: 0.25     # the transfer goal: fine-tuned on this share no worse than from scratch on all the data
    strategy: per_fraction  # per_fraction: every finetune.strategies member is trained at every point, and each
                            #   fraction keeps the one its points' inner and out-of-bag moves score lowest (first-order
                            #   mm, pooled over the seeds; the inner moves alone until session 31: 3 at 10 %); candidate:
                            #   the deployed candidate's everywhere (before session 27).
                            #   Session 27, nitinol (inner mm l2sp / frozen): 10 % 0.280 / 0.138, 25 % 0.556 / 0.421,
                            #   50 % 0.304 / 0.309, 100 % 0.303 / 0.292: frozen but at 50 %. L2-SP at every fraction
                            #   (an exploratory run, chosen by nothing) is the better on the validation and the bench
                            #   at 100 % too; the inner moves do not see it

transfer_report:            # metrics/finetune.json: did fine-tuning pay off
  baseline_factor: 2.0      # goal: on the new material's bench, beat the static baseline by this factor

materials:                  # what differs per material; merged onto the sections above for that material
  nylon: {}
  nitinol:                  # a 150 µm Flexinol wire, 100 mm, 100 MPa (pipeline/bench/nitinol.py): τ ≈ 1.3 s,
    acquire:                #   transformation between ≈0.08 W (Mf) and ≈0.25 W (Af), ≈4.2 mm stroke
      levels_w: {min: 0.06, max: 0.26, step: 0.02}   # 11 levels, fully martensite → fully austenite
      dwells_s: [6, 8, 10]  # 5–8 thermal time constants, as 20–40 s are for nylon
      precondition_s: 20
      session_transitions: 0  # the diagnosis predicts no gain (end shift RMS 0.453 → 0.455 mm at 11): not measured
    track:
      sync:                 # the wire's resistivity follows its phase fraction, so the logged resistance carries the
        reference: resistance  #   motion itself, without the thermal lag: benchmarks/sync.py, true offsets known,
                            #   −0.04 to +0.46 frames (20 sessions); a tracked video: tests/test_sync.py
        tau_s: 1.3          # the power reference's constants, for reference: power (lag 0.30–0.64 s, mean 0.49:
        delay_s: 0.49       #   good to ±0.22 s; 1 of the 20 sessions refused as ambiguous)
    denoise:
      max_delay_s: 3.0
      # inside the ≈20 K hysteresis many moves do not move the wire at all (rejected as flat): that is the
      # material, not a failed fit, so more rejections are expected than for nylon
      max_rejected_fraction: 0.35  # measured on the default realistic bench: 29.4 % (97 of 330: 42 flat, 22 reversed
                                   #   inside the band, 11 not monotone, 10 poor fit, 8 τ not identified, 4 τ at a bound)
    evaluate:
      precondition_s: 20
    # the fine-tuned nitinol controller does not pass its evaluation gate on the default bench: it is significantly
    # better than every baseline (session 19, stacked with its branch curves), but 2.56× the oracle floor (gate 1.5);
    # its bundle is still written, marked "forced" with the gate's reasons, so the runner can be tried on the
    # simulated wire, and the runner warns before it plans
    deploy:
      registry: {force: true}
