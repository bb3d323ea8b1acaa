"""Reference pipeline for sensorless, neural open-loop position control of thermal artificial muscles.

Stages live in :mod:`pipeline.stages` (one module each, run by ``dvc repro``); the science they share
lives in small modules (:mod:`pipeline.bench` for the simulated rig, :mod:`pipeline.contract` for the raw
data contract) so that notebooks and the hardware runner can use it without running a stage.
"""

__version__ = "0.1.0"
