# The pipeline. Every stage is `bin/stage <name> --material <m>`, i.e. `python -m pipeline.stages.<name>` run with
# the project's own interpreter whichever shell or dvc starts it; each has --help. Its knobs are the params.yaml
# sections it lists (a material's `materials.<name>` section overrides them for that material). The data stages run
# once per material, for every key of params.yaml's `materials` (the one list of materials); nylon's controller is
# trained, nitinol's fine-tuned from it. Outputs persist: stages replace them atomically only when they succeed, so
# a failed stage leaves the previous good output. The paths below are the ones pipeline/paths.py derives (a test
# holds them in step). A stage depends on every module of `pipeline` it imports, directly or not (a test follows
# the imports and holds the deps in step, naming the few modules that cannot change an output). Only metrics/<m>.json is declared as metrics (the headline numbers); every stage's
# full report is metrics/<m>/<stage>.json, cached like any output, so a DVC remote carries it with the data.
stages:
  acquire:
    foreach: ${materials}
    do:
      cmd: bin/stage acquire --material ${key}
      deps:
        - pipeline/stages/acquire.py
        - pipeline/bench
        - pipeline/hysteresis.py   # the coil's play operator
        - pipeline/jit.py   # numba, optional: the bench's loop compiled (the same runs, bit for bit)
        - pipeline/runner   # the protocols (importing pipeline.runner runs the whole package's __init__)
        - pipeline/model/numpy_ensemble.py   # imported by the runner's bundle module
        - pipeline/contract.py
        - pipeline/parallel.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
      params:
        - bench
        - acquire
        - materials.${key}
      outs:
        - data/raw/${key}:
            persist: true
        - data/bench_truth/${key}:
            persist: true
        - metrics/${key}/acquire.json:
            persist: true

  characterize:
    cmd: bin/stage characterize --material nylon
    deps:
      - pipeline/stages/characterize.py
      - pipeline/bench
      - pipeline/hysteresis.py
      - pipeline/jit.py   # numba, optional: the bench's loop compiled
      - pipeline/runner
      - pipeline/control/__init__.py
      - pipeline/control/evaluation.py   # the variability runs go through the virtual rig
      - pipeline/control/statistics.py
      - pipeline/control/virtual_rig.py
      - pipeline/vision
      - pipeline/model/numpy_ensemble.py
      - pipeline/contract.py
      - pipeline/fit.py
      - pipeline/plots/__init__.py
      - pipeline/plots/characterize.py
      - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
      - pipeline/config.py
      - pipeline/io.py
    params:
      - bench
      - characterize
      - denoise   # the τ of its training responses
      - track     # its variability runs are filmed and tracked
    outs:
      - plots/nylon/characterize:
          persist: true
      - metrics/nylon/characterize.json:
          persist: true

  track:
    foreach: ${materials}
    do:
      cmd: bin/stage track --material ${key}
      deps:
        - pipeline/stages/track.py
        - pipeline/vision
        - pipeline/contract.py
        - pipeline/parallel.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - data/raw/${key}
      params:
        - track
        - materials.${key}
      outs:
        - data/interim/${key}/track:
            persist: true
        - metrics/${key}/track.json:
            persist: true

  resample:
    foreach: ${materials}
    do:
      cmd: bin/stage resample --material ${key}
      deps:
        - pipeline/stages/resample.py
        - pipeline/resampling.py
        - pipeline/vision   # reads the track stage's estimated offsets ("auto" sessions)
        - pipeline/contract.py
        - pipeline/plots/__init__.py
        - pipeline/plots/resample.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - data/raw/${key}
        - data/interim/${key}/track
      params:
        - resample
        - materials.${key}
      outs:
        - data/interim/${key}/timeseries:
            persist: true
        - plots/${key}/resample:
            persist: true
        - metrics/${key}/resample.json:
            persist: true

  denoise:
    foreach: ${materials}
    do:
      cmd: bin/stage denoise --material ${key}
      deps:
        - pipeline/stages/denoise.py
        - pipeline/fit.py
        - pipeline/resampling.py
        - pipeline/contract.py
        - pipeline/plots/__init__.py
        - pipeline/plots/denoise.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - data/interim/${key}/timeseries
      params:
        - denoise
        - materials.${key}
      outs:
        - data/processed/${key}/denoise:
            persist: true
        - plots/${key}/denoise:
            persist: true
        - metrics/${key}/denoise.json:
            persist: true

  split:
    foreach: ${materials}
    do:
      cmd: bin/stage split --material ${key}
      deps:
        - pipeline/stages/split.py
        - pipeline/dataset.py
        - pipeline/fit.py
        - pipeline/model/numpy_ensemble.py   # the inputs' features, computed as the runner computes them
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - data/processed/${key}/denoise
      params:
        - split
        - materials.${key}
      outs:
        - data/processed/${key}/dataset:
            persist: true
        - metrics/${key}/split.json:
            persist: true

  train:
    cmd: bin/stage train --material nylon
    deps:
      - pipeline/stages/train.py
      - pipeline/model
      - pipeline/experiment.py
      - pipeline/dataset.py
      - pipeline/fit.py
      - pipeline/plots/__init__.py
      - pipeline/plots/training.py
      - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
      - pipeline/config.py
      - pipeline/io.py
      - data/processed/nylon/dataset
    params:
      - denoise.max_delay_s
      - train
      - materials.nylon
    outs:
      - models/nylon:
          persist: true
      - plots/nylon/train:
          persist: true
      - metrics/nylon/train.json:
          persist: true

  finetune:
    cmd: bin/stage finetune --material nitinol
    deps:
      - pipeline/stages/finetune.py
      - pipeline/model
      - pipeline/experiment.py
      - pipeline/dataset.py
      - pipeline/fit.py
      - pipeline/control/__init__.py
      - pipeline/control/statistics.py   # the learning curve's intervals
      - pipeline/plots/__init__.py
      - pipeline/plots/training.py
      - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
      - pipeline/config.py
      - pipeline/io.py
      - data/processed/nitinol/dataset
      - models/nylon
      - data/processed/nylon/evaluate/verdict.json   # which nylon version is the champion changes with it
    params:
      - denoise.max_delay_s
      - train
      - finetune
      - evaluate.gate   # the learning curve's intervals
      - materials.nitinol
    outs:
      - models/nitinol:
          persist: true
      - plots/nitinol/finetune:
          persist: true
      - plots/nitinol/learning_curve:
          persist: true
      - metrics/nitinol/finetune.json:
          persist: true

  evaluate:
    foreach: ${materials}
    do:
      cmd: bin/stage evaluate --material ${key}
      deps:
        - pipeline/stages/evaluate.py
        - pipeline/control
        - pipeline/bench
        - pipeline/hysteresis.py   # the bench's coil and the identified baseline's play operators
        - pipeline/jit.py   # numba, optional: the bench's and the identified baseline's loops compiled
        - pipeline/vision
        - pipeline/runner
        - pipeline/model   # the registered controller: its inputs, its MLflow wrapper
        - pipeline/experiment.py
        - pipeline/dataset.py
        - pipeline/fit.py
        - pipeline/resampling.py
        - pipeline/contract.py
        - pipeline/parallel.py
        - pipeline/plots/__init__.py
        - pipeline/plots/evaluate.py
        - pipeline/plots/training.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - models/${key}
        - data/processed/${key}/dataset
        - data/processed/${key}/denoise
        - data/interim/${key}/timeseries
      params:
        - bench
        - acquire    # the specimen's ageing dose from its recording; its source
        - track
        - resample   # a recorded evaluation's sessions are resampled as the training data was
        - split.group
        - evaluate
        - deploy.max_power_w
        - deploy.max_std_w
        - deploy.on_uncertain
        - materials.${key}
      outs:
        - data/processed/${key}/evaluate:
            persist: true
        - plots/${key}/evaluate:
            persist: true
        - metrics/${key}/evaluate.json:
            persist: true

  transfer_report:
    cmd: bin/stage transfer_report --material nitinol
    deps:
      - pipeline/stages/transfer_report.py
      - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
      - pipeline/config.py
      - pipeline/io.py
      - metrics/nitinol/finetune.json
      - metrics/nitinol/evaluate.json
    params:
      - transfer_report
    outs:
      - metrics/finetune.json

  deploy:
    foreach: ${materials}
    do:
      cmd: bin/stage deploy --material ${key}
      deps:
        - pipeline/stages/deploy.py
        - pipeline/deploy
        - pipeline/runner
        - pipeline/bench   # imported by the runner's sim driver
        - pipeline/jit.py   # numba, optional: the bench's loop compiled
        - pipeline/model
        - pipeline/experiment.py
        - pipeline/dataset.py
        - pipeline/fit.py
        - pipeline/contract.py
        - pipeline/plots/__init__.py
        - pipeline/plots/training.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - models/${key}
        - data/processed/${key}/evaluate/verdict.json   # which version holds the alias changes with it
        - data/processed/${key}/evaluate/evaluation_plan.json   # shipped in the bundle for the rig
      params:
        - evaluate.envelope_margin
        - deploy
        - materials.${key}
      outs:
        - models/deployed/${key}:
            persist: true

  summary:
    foreach: ${materials}
    do:
      cmd: bin/stage summary --material ${key}
      deps:
        - pipeline/stages/summary.py
        - pipeline/stages/_cli.py   # every stage's command line: params loaded by config.py, outputs written by io.py
        - pipeline/config.py
        - pipeline/io.py
        - metrics/${key}
      metrics:
        - metrics/${key}.json:
            persist: true

plots:
  - Fig. 1A resistance during sample training:
      template: linear
      x: t_s
      y:
        plots/nylon/characterize/fig1a_resistance.csv: resistance_ohm
  - Fig. 1B strain vs power loop:
      template: scatter
      x: power_w
      y:
        plots/nylon/characterize/fig1b_loop.csv: displacement_mm
  - Fig. 3 fitted τ vs stroke:
      template: scatter
      x: tau_s
      y:
        plots/nylon/denoise/segments.csv: df_mm
  - Ensemble validation error (mean over members):
      template: linear
      x: epoch
      y:
        plots/nylon/train/loss.csv: val_rmse_w
  - Ensemble predicted vs true power (validation):
      template: scatter
      x: target_power_w
      y:
        plots/nylon/train/pred_vs_true.csv: predicted_power_w
  - Reliability of the ensemble's sigma (validation; the diagonal is calibrated):
      template: linear
      x: nominal
      y:
        plots/nylon/train/reliability.csv: [observed_raw, observed_calibrated]
  - Error per target (mm), every controller:
      template: scatter
      x: i
      y:
        plots/nylon/evaluate/error_per_target.csv: [ensemble_error_mm, static_error_mm, branch_error_mm, gp_error_mm,
                                                     model_error_mm, oracle_error_mm]
  - plots/nylon/evaluate/forest.png
  - plots/nylon/evaluate/error_vs_move.png
  - plots/nylon/evaluate/sequence.png
  - plots/nylon/evaluate/fig5b_members.png
  - plots/nylon/evaluate/fig5c_runs.png
  - plots/nylon/train/loss.png
  - plots/nylon/train/pred_vs_true.png
  - plots/nylon/train/reliability.png
  - plots/nylon/denoise/fig3a_fit.png
  - plots/nylon/denoise/fig3b_tau.png
  - plots/nylon/denoise/fig3c_power.png
  - plots/nylon/denoise/fig3d_trajectories.png
  - plots/nylon/characterize/fig1a_resistance.png
  - plots/nylon/characterize/fig1b_loop.png
  - plots/nylon/characterize/sources.png
