"""The ensemble as an MLflow pyfunc model: moves in, the ensemble's mean and std of the power out.

It serves with numpy alone (:class:`NumpyEnsemble`), so loading a registered model needs neither TensorFlow nor
this repository's training code. It takes a DataFrame in either of two forms, one row per move:

- **the dataset's own rows** (``train.parquet`` / ``val.parquet`` as they are): the desired trajectory in
  ``time_s`` / ``displacement_mm`` (lists), and whatever else the controller's inputs read (``di_mm`` … ``tau_s``,
  ``history_w``, ``r_start_ohm``, …; extra columns are ignored);
- **a plain move description**: ``di_mm`` (where the actuator is), ``df_mm`` (the target), ``duration_s``, and
  optionally ``prev_direction`` (``heating``, ``cooling`` or ``rest``, the default), ``history_w`` / ``history_s``
  (the holds before the move, most recent first) and ``r_start_ohm`` / ``r_prev_start_ohm`` / ``r_rest_ohm`` (the
  resistance readings), as the controller's inputs need them. The model then plans the feasible trajectory with its
  own τ-model, as the runner does.

The logged signature lists every column with only ``di_mm``, ``df_mm`` and ``duration_s`` required.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mlflow.pyfunc import PythonModel

from pipeline.model import numpy_ensemble as ne

# The signature is given explicitly at logging, so MLflow's nudge towards type-hint validation is noise here.
warnings.filterwarnings("ignore", message=".*Add type hints to the `predict` method.*")

#: the columns a move can be described by, and which of them are lists
MOVE_COLUMNS = ("di_mm", "df_mm", "duration_s", "prev_direction", "tau_s", "delay_s", "history_w", "history_s",
                "r_start_ohm", "r_prev_start_ohm", "r_rest_ohm", "time_s", "displacement_mm")
LIST_COLUMNS = ("history_w", "history_s", "time_s", "displacement_mm")
REQUIRED_COLUMNS = ("di_mm", "df_mm", "duration_s")


def move_frame(context: pd.DataFrame) -> pd.DataFrame:
    """Plain move descriptions of a dataset's rows (what a user would send): no trajectory, the model plans it."""
    keep = [c for c in MOVE_COLUMNS if c in context.columns and c not in ("time_s", "displacement_mm", "tau_s",
                                                                              "delay_s")]
    out = context[keep].reset_index(drop=True).copy()
    for c in LIST_COLUMNS:
        if c in out:
            out[c] = [np.asarray(v, dtype=float).tolist() for v in out[c]]
    return out


def summary_frame(members: np.ndarray, std_scale: float = 1.0) -> pd.DataFrame:
    """(n, members) powers → the model's output: ensemble mean and calibrated standard deviation per move."""
    return pd.DataFrame({"power_w_mean": members.mean(axis=1), "power_w_std": members.std(axis=1) * std_scale})


def signature() -> Any:
    """Every move column (:data:`MOVE_COLUMNS`), only :data:`REQUIRED_COLUMNS` required; the output's two columns."""
    from mlflow.models import ModelSignature
    from mlflow.types.schema import Array, ColSpec, DataType, Schema

    def spec(name: str) -> ColSpec:
        kind: Any = Array(DataType.double) if name in LIST_COLUMNS else \
            DataType.string if name == "prev_direction" else DataType.double
        return ColSpec(kind, name, required=name in REQUIRED_COLUMNS)

    return ModelSignature(inputs=Schema([spec(c) for c in MOVE_COLUMNS]),
                          outputs=Schema([ColSpec(DataType.double, "power_w_mean"),
                                          ColSpec(DataType.double, "power_w_std")]))


def describe(frame: pd.DataFrame, tau_spec: dict, points: int) -> tuple[np.ndarray, dict[str, Any]]:
    """The (n, points, 2) trajectories and the move fields of ``frame`` (either form; see the module docstring)."""
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"a move needs the columns {list(REQUIRED_COLUMNS)} (missing {missing}), or a dataset row")
    fields: dict[str, Any] = {c: frame[c].to_numpy() for c in MOVE_COLUMNS if c in frame.columns}
    given = "time_s" in frame.columns and "displacement_mm" in frame.columns and \
        frame.time_s.notna().all() and frame.displacement_mm.notna().all()
    if given:
        t = np.array([np.asarray(v, float) for v in frame.time_s])
        d = np.array([np.asarray(v, float) for v in frame.displacement_mm])
        return np.stack([t, d], axis=-1), fields
    previous = frame.prev_direction.fillna("rest").to_numpy() if "prev_direction" in frame.columns else "rest"
    di, df = frame.di_mm.to_numpy(float), frame.df_mm.to_numpy(float)
    tau, delay = ne.tau_predict(tau_spec, di, df, previous)
    trajectories = np.stack([ne.plan(a, b, s, points, ta, de)
                             for a, b, s, ta, de in zip(di, df, frame.duration_s.to_numpy(float), tau, delay)])
    fields.update({"tau_s": tau, "delay_s": delay})
    return trajectories, fields


class EnsembleController(PythonModel):
    """Loads the model's ``ensemble``, ``tau_model`` and ``envelope`` artifacts (the controller artifact,
    :mod:`pipeline.model.artifact`)."""

    def load_context(self, context: Any) -> None:
        self.ensemble = ne.NumpyEnsemble.load(Path(context.artifacts["ensemble"]))
        self.tau = json.loads(Path(context.artifacts["tau_model"]).read_text())
        self.envelope = json.loads(Path(context.artifacts["envelope"]).read_text())

    # deliberately unannotated: MLflow reads type hints on predict as a schema (wrapped in list[...]) and would
    # override the explicit signature logged with the model
    def predict(self, context, model_input, params=None):
        inputs = self.envelope.get("inputs", ["paper"])
        if not isinstance(model_input, pd.DataFrame):
            raise ValueError("give a DataFrame of moves (dataset rows, or di_mm, df_mm, duration_s, …)")
        trajectories, fields = describe(model_input, self.tau, int(self.envelope["points"]))
        if "history" in inputs and "history_w" not in fields:
            raise ValueError("this controller takes the move history: give history_w and history_s (the holds "
                             "before the move, most recent first)")
        if "resistance" in inputs and "r_start_ohm" not in fields:
            raise ValueError("this controller takes the resistance: give r_start_ohm, r_prev_start_ohm and "
                             "r_rest_ohm")
        x = ne.move_inputs(inputs, fields, trajectories)
        return summary_frame(self.ensemble.predict_members(x, fields), self.ensemble.std_scale)
