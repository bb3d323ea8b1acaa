# The pipeline. Every stage is a `python -m pipeline.stages.<name>` module with --help; its knobs are the
# params.yaml sections it lists. Outputs persist: stages replace them atomically only when they succeed, so
# a failed stage leaves the previous good output in place.
stages:
  acquire:
    cmd: python -m pipeline.stages.acquire
    deps:
      - pipeline/stages/acquire.py
      - pipeline/bench
      - pipeline/contract.py
    params:
      - bench
      - acquire
    outs:
      - data/raw/nylon:
          persist: true
      - data/bench_truth/nylon:
          persist: true
    metrics:
      - metrics/acquire.json:
          cache: false
          persist: true

  characterize:
    cmd: python -m pipeline.stages.characterize
    deps:
      - pipeline/stages/characterize.py
      - pipeline/bench
    params:
      - bench
      - characterize
    outs:
      - plots/characterize:
          persist: true
    metrics:
      - metrics/characterize.json:
          cache: false
          persist: true

  track:
    cmd: python -m pipeline.stages.track
    deps:
      - pipeline/stages/track.py
      - pipeline/vision
      - pipeline/contract.py
      - data/raw/nylon
    params:
      - bench.material
      - track
    outs:
      - data/interim/nylon/track:
          persist: true
    metrics:
      - metrics/track.json:
          cache: false
          persist: true

  resample:
    cmd: python -m pipeline.stages.resample
    deps:
      - pipeline/stages/resample.py
      - pipeline/resampling.py
      - data/raw/nylon
      - data/interim/nylon/track
    params:
      - bench.material
      - resample
    outs:
      - data/interim/nylon/timeseries:
          persist: true
      - plots/resample:
          persist: true
    metrics:
      - metrics/resample.json:
          cache: false
          persist: true

  denoise:
    cmd: python -m pipeline.stages.denoise
    deps:
      - pipeline/stages/denoise.py
      - pipeline/fit.py
      - data/interim/nylon/timeseries
    params:
      - bench.material
      - denoise
    outs:
      - data/processed/nylon/denoise:
          persist: true
      - plots/denoise:
          persist: true
    metrics:
      - metrics/denoise.json:
          cache: false
          persist: true

  split:
    cmd: python -m pipeline.stages.split
    deps:
      - pipeline/stages/split.py
      - pipeline/dataset.py
      - data/processed/nylon/denoise
    params:
      - bench.material
      - split
    outs:
      - data/processed/nylon/dataset:
          persist: true
    metrics:
      - metrics/split.json:
          cache: false
          persist: true

  train:
    cmd: python -m pipeline.stages.train
    deps:
      - pipeline/stages/train.py
      - pipeline/model
      - data/processed/nylon/dataset
    params:
      - bench.material
      - denoise.max_delay_s
      - train
    outs:
      - models/nylon:
          persist: true
      - plots/train:
          persist: true
    metrics:
      - metrics/train.json:
          cache: false
          persist: true

  evaluate:
    cmd: python -m pipeline.stages.evaluate
    deps:
      - pipeline/stages/evaluate.py
      - pipeline/control
      - pipeline/bench
      - pipeline/vision
      - models/nylon
      - data/processed/nylon/dataset
    params:
      - bench
      - track
      - evaluate
    outs:
      - data/processed/nylon/evaluate:
          persist: true
      - plots/evaluate:
          persist: true
    metrics:
      - metrics/evaluate.json:
          cache: false
          persist: true

plots:
  - Fig. 1A resistance during sample training:
      template: linear
      x: t_s
      y:
        plots/characterize/fig1a_resistance.csv: resistance_ohm
  - Fig. 1B strain vs power loop:
      template: scatter
      x: power_w
      y:
        plots/characterize/fig1b_loop.csv: displacement_mm
  - Fig. 3 fitted τ vs stroke:
      template: scatter
      x: tau_s
      y:
        plots/denoise/segments.csv: df_mm
  - Ensemble validation error (mean over members):
      template: linear
      x: epoch
      y:
        plots/train/loss.csv: val_rmse_w
  - Ensemble predicted vs true power (validation):
      template: scatter
      x: target_power_w
      y:
        plots/train/pred_vs_true.csv: predicted_power_w
  - Error per target (mm) for the three controllers:
      template: scatter
      x: i
      y:
        plots/evaluate/error_per_target.csv: [ensemble_rmse_mm, static_rmse_mm, branch_rmse_mm]
  - plots/evaluate/fig5b_members.png
  - plots/evaluate/fig5c_runs.png
  - plots/evaluate/error_per_target.png
  - plots/train/loss.png
  - plots/train/pred_vs_true.png
  - plots/denoise/fig3a_fit.png
  - plots/denoise/fig3b_tau.png
  - plots/denoise/fig3c_power.png
  - plots/denoise/fig3d_trajectories.png
  - plots/characterize/fig1a_resistance.png
  - plots/characterize/fig1b_loop.png
  - plots/characterize/sources.png
