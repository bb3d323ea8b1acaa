# The pipeline. Every stage is a `python -m pipeline.stages.<name>` module with --help and --material; its knobs
# are the params.yaml sections it lists (a material's `materials.<name>` section overrides them for that material).
# The data stages run once per material; nylon's controller is trained, nitinol's fine-tuned from it. Outputs
# persist: stages replace them atomically only when they succeed, so a failed stage leaves the previous good output.
# Metrics are cached like every output, so a DVC remote carries them with the data (dvc push / dvc pull).
vars:
  - material_names: [nylon, nitinol]

stages:
  acquire:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.acquire --material ${item}
      deps:
        - pipeline/stages/acquire.py
        - pipeline/bench
        - pipeline/contract.py
      params:
        - bench
        - acquire
        - materials.${item}
      outs:
        - data/raw/${item}:
            persist: true
        - data/bench_truth/${item}:
            persist: true
      metrics:
        - metrics/${item}/acquire.json:
            persist: true

  characterize:
    cmd: python -m pipeline.stages.characterize --material nylon
    deps:
      - pipeline/stages/characterize.py
      - pipeline/bench
    params:
      - bench
      - characterize
    outs:
      - plots/nylon/characterize:
          persist: true
    metrics:
      - metrics/nylon/characterize.json:
          persist: true

  track:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.track --material ${item}
      deps:
        - pipeline/stages/track.py
        - pipeline/vision
        - pipeline/contract.py
        - data/raw/${item}
      params:
        - track
        - materials.${item}
      outs:
        - data/interim/${item}/track:
            persist: true
      metrics:
        - metrics/${item}/track.json:
            persist: true

  resample:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.resample --material ${item}
      deps:
        - pipeline/stages/resample.py
        - pipeline/resampling.py
        - data/raw/${item}
        - data/interim/${item}/track
      params:
        - resample
        - materials.${item}
      outs:
        - data/interim/${item}/timeseries:
            persist: true
        - plots/${item}/resample:
            persist: true
      metrics:
        - metrics/${item}/resample.json:
            persist: true

  denoise:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.denoise --material ${item}
      deps:
        - pipeline/stages/denoise.py
        - pipeline/fit.py
        - data/interim/${item}/timeseries
      params:
        - denoise
        - materials.${item}
      outs:
        - data/processed/${item}/denoise:
            persist: true
        - plots/${item}/denoise:
            persist: true
      metrics:
        - metrics/${item}/denoise.json:
            persist: true

  split:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.split --material ${item}
      deps:
        - pipeline/stages/split.py
        - pipeline/dataset.py
        - data/processed/${item}/denoise
      params:
        - split
        - materials.${item}
      outs:
        - data/processed/${item}/dataset:
            persist: true
      metrics:
        - metrics/${item}/split.json:
            persist: true

  train:
    cmd: python -m pipeline.stages.train --material nylon
    deps:
      - pipeline/stages/train.py
      - pipeline/stages/_ensemble.py
      - pipeline/model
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
    metrics:
      - metrics/nylon/train.json:
          persist: true

  finetune:
    cmd: python -m pipeline.stages.finetune --material nitinol
    deps:
      - pipeline/stages/finetune.py
      - pipeline/stages/_ensemble.py
      - pipeline/model
      - data/processed/nitinol/dataset
      - models/nylon
      - data/processed/nylon/evaluate/verdict.json   # which nylon version is the champion changes with it
    params:
      - denoise.max_delay_s
      - train
      - finetune
      - materials.nitinol
    outs:
      - models/nitinol:
          persist: true
      - plots/nitinol/finetune:
          persist: true
    metrics:
      - metrics/nitinol/finetune.json:
          persist: true

  evaluate:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.evaluate --material ${item}
      deps:
        - pipeline/stages/evaluate.py
        - pipeline/control
        - pipeline/bench
        - pipeline/vision
        - models/${item}
        - data/processed/${item}/dataset
      params:
        - bench
        - track
        - evaluate
        - materials.${item}
      outs:
        - data/processed/${item}/evaluate:
            persist: true
        - plots/${item}/evaluate:
            persist: true
      metrics:
        - metrics/${item}/evaluate.json:
            persist: true

  transfer_report:
    cmd: python -m pipeline.stages.transfer_report --material nitinol
    deps:
      - pipeline/stages/transfer_report.py
      - metrics/nitinol/finetune.json
      - metrics/nitinol/evaluate.json
    metrics:
      - metrics/finetune.json

  deploy:
    foreach: ${material_names}
    do:
      cmd: python -m pipeline.stages.deploy --material ${item}
      deps:
        - pipeline/stages/deploy.py
        - pipeline/deploy
        - pipeline/model/numpy_ensemble.py
        - models/${item}
        - data/processed/${item}/evaluate/verdict.json   # which version holds the alias changes with it
      params:
        - evaluate.envelope_margin
        - deploy
        - materials.${item}
      outs:
        - models/deployed/${item}:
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
  - Error per target (mm) for the three controllers:
      template: scatter
      x: i
      y:
        plots/nylon/evaluate/error_per_target.csv: [ensemble_rmse_mm, static_rmse_mm, branch_rmse_mm]
  - plots/nylon/evaluate/fig5b_members.png
  - plots/nylon/evaluate/fig5c_runs.png
  - plots/nylon/evaluate/error_per_target.png
  - plots/nylon/train/loss.png
  - plots/nylon/train/pred_vs_true.png
  - plots/nylon/denoise/fig3a_fit.png
  - plots/nylon/denoise/fig3b_tau.png
  - plots/nylon/denoise/fig3c_power.png
  - plots/nylon/denoise/fig3d_trajectories.png
  - plots/nylon/characterize/fig1a_resistance.png
  - plots/nylon/characterize/fig1b_loop.png
  - plots/nylon/characterize/sources.png
