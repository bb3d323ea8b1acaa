"""The ensemble as an MLflow pyfunc model: trajectories in, ensemble mean and std of the power out.

It serves with numpy alone (:class:`NumpyEnsemble`), so loading a registered model needs neither TensorFlow nor
this repository's training code. Input: a DataFrame with one row per trajectory and the columns of
:func:`feature_names` (the 100 (time, displacement) pairs, interleaved), or an (n, 100, 2) array.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mlflow.pyfunc import PythonModel

from pipeline.model.numpy_ensemble import NumpyEnsemble

# The signature is given explicitly at logging, so MLflow's nudge towards type-hint validation is noise here.
warnings.filterwarnings("ignore", message=".*Add type hints to the `predict` method.*")


def feature_names(points: int) -> list[str]:
    """``t_000, d_000, t_001, d_001, …``: the flattened order of an (n, points, 2) trajectory array."""
    return [f"{c}_{i:03d}" for i in range(points) for c in ("t", "d")]


def to_frame(trajectories: np.ndarray) -> pd.DataFrame:
    x = np.asarray(trajectories, dtype=np.float64)
    return pd.DataFrame(x.reshape(len(x), -1), columns=feature_names(x.shape[1]))


def summary_frame(members: np.ndarray) -> pd.DataFrame:
    """(n, members) powers → the model's output: ensemble mean and standard deviation per trajectory."""
    return pd.DataFrame({"power_w_mean": members.mean(axis=1), "power_w_std": members.std(axis=1)})


class EnsembleController(PythonModel):
    """Loads the model's ``ensemble`` artifact (the controller artifact's weights, :mod:`pipeline.model.artifact`)."""

    def load_context(self, context: Any) -> None:
        self.ensemble = NumpyEnsemble.load(Path(context.artifacts["ensemble"]))

    # deliberately unannotated: MLflow reads type hints on predict as a schema (wrapped in list[...]) and would
    # override the explicit signature logged with the model
    def predict(self, context, model_input, params=None):
        x = model_input.to_numpy(dtype=np.float64) if isinstance(model_input, pd.DataFrame) \
            else np.asarray(model_input, dtype=np.float64)
        return summary_frame(self.ensemble.predict_members(x.reshape(len(x), -1)))
