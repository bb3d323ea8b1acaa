"""The denoise and split stages on the tiny pipeline, and their handling of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import cli, ws

from pipeline.config import parse_params
from pipeline.dataset import DATASET_COLUMNS, DatasetError, read_dataset
from pipeline.fit import SEGMENT_COLUMNS
from pipeline.stages.denoise import denoise
from pipeline.stages.denoise import main as denoise_main
from pipeline.stages.split import main as split_main
from pipeline.stages.split import split

SERIES = Path("data/interim/nylon/timeseries")


def test_segments_trajectories_and_figures(tiny_pipeline: Path) -> None:
    segments = pd.read_parquet(tiny_pipeline / "data/processed/nylon/denoise/segments.parquet")
    assert list(segments.columns) == list(SEGMENT_COLUMNS)
    assert len(segments) == 40  # 20 transitions in each of 2 sessions
    # the realistic bench's air currents and swinging load make a small move's samples wander: such a move may be
    # rejected as not monotone; a 15 s dwell on a slow creep fits a near-straight line whose asymptote is an
    # extrapolation (measured: Df = 17.7 mm for a move that reached 6 mm): rejected as τ not identified. Most are
    # accepted.
    rejected = segments[segments.status != "ok"]
    assert len(rejected) <= 4
    assert set(rejected.reason.str.split(" [(]").str[0]) <= {"not monotone enough", "tau not identified"}
    segments = segments[segments.status == "ok"]
    assert set(segments.direction) == {"heating", "cooling"}
    heating = segments.direction == "heating"
    assert (segments.df_mm[heating] > segments.di_mm[heating]).all()
    assert set(segments.dwell_s) == {15.0, 25.0}
    traj = pd.read_parquet(tiny_pipeline / "data/processed/nylon/denoise/trajectories.parquet")
    assert traj.groupby(["session", "index"]).ngroups == 40
    traj = traj.merge(segments[["session", "index"]], on=["session", "index"])
    # the exponential is a denoiser, not a perfect model (heating from cold starts slowly below Tg): within 5 %
    assert (segments.rmse_mm < 0.05 * (segments.df_mm - segments.di_mm).abs()).all()
    rmse = traj.assign(err=(traj.measured_mm - traj.fitted_mm) ** 2).groupby(["session", "index"]).err.mean() ** 0.5
    np.testing.assert_allclose(np.sort(rmse.to_numpy()), np.sort(segments.rmse_mm.to_numpy()), rtol=1e-6)
    for png in ("fig3a_fit", "fig3b_tau", "fig3c_power", "fig3d_trajectories"):
        assert (tiny_pipeline / f"plots/nylon/denoise/{png}.png").stat().st_size > 10_000
    metrics = json.loads((tiny_pipeline / "metrics/nylon/denoise.json").read_text())
    assert metrics["rejected_fraction"] <= 0.1 and set(metrics["tau_by_direction"]) == {"heating", "cooling"}


def test_dataset_schema_and_split(tiny_pipeline: Path, tiny_params) -> None:
    train = read_dataset(tiny_pipeline / "data/processed/nylon/dataset/train.parquet")
    val = read_dataset(tiny_pipeline / "data/processed/nylon/dataset/val.parquet")
    accepted = json.loads((tiny_pipeline / "metrics/nylon/denoise.json").read_text())["accepted"]
    assert len(train) + len(val) == accepted and 0.2 <= len(val) / accepted <= 0.4
    assert train.inputs.shape[1:] == val.inputs.shape[1:] == (100, 2)
    assert set(train.context.sample_id).isdisjoint(val.context.sample_id)
    assert list(train.context.columns) + ["time_s", "displacement_mm"] == list(DATASET_COLUMNS)
    assert set(train.context.fold) == {"fit", "inner"} and set(val.context.fold) == {"val"}
    row = train.context.iloc[0]
    np.testing.assert_allclose(train.inputs[0, :, 0], np.linspace(0, row.duration_s, 100))
    assert train.inputs[0, 0, 1] == pytest.approx(row.di_mm)
    tail = row.df_mm + (row.di_mm - row.df_mm) * np.exp(-(row.duration_s - row.delay_s) / row.tau_s)
    assert train.inputs[0, -1, 1] == pytest.approx(tail)


def test_split_is_deterministic_for_a_seed_and_changes_with_it(pipeline_copy: Path, tiny_params_dict: dict) -> None:
    def ids(seed: int) -> list[str]:
        params = dict(tiny_params_dict, split=dict(tiny_params_dict["split"], seed=seed))
        split(parse_params(params), ws(pipeline_copy))
        return read_dataset(pipeline_copy / "data/processed/nylon/dataset/val.parquet").context.sample_id.tolist()

    assert ids(42) == ids(42)
    assert any(ids(s) != ids(42) for s in (1, 2, 3))


def test_split_refuses_impossible_stratification(pipeline_copy: Path, tiny_params_dict: dict) -> None:
    path = pipeline_copy / "data/processed/nylon/denoise/segments.parquet"
    segments = pd.read_parquet(path)
    segments.loc[segments.index[1:], "dwell_s"] = 99.0  # leaves a stratum of one
    segments.to_parquet(path)
    by_transition = dict(tiny_params_dict, split=dict(tiny_params_dict["split"], group="none"))
    with pytest.raises(DatasetError, match="set split.stratify: false"):
        split(parse_params(by_transition), ws(pipeline_copy))
    params = dict(tiny_params_dict, split=dict(tiny_params_dict["split"], group="none", stratify=False))
    kept = int((segments.status == "ok").sum())
    assert abs(split(parse_params(params), ws(pipeline_copy))["val"] - 0.3 * kept) <= 1


def test_the_grouped_split_holds_out_whole_pairs_and_the_inner_set_too(pipeline_copy: Path,
                                                                       tiny_params_dict: dict) -> None:
    from pipeline.dataset import pair_key

    metrics = split(parse_params(tiny_params_dict), ws(pipeline_copy))
    train = read_dataset(pipeline_copy / "data/processed/nylon/dataset/train.parquet").context
    val = read_dataset(pipeline_copy / "data/processed/nylon/dataset/val.parquet").context
    fit, inner = train[train.fold == "fit"], train[train.fold == "inner"]
    assert set(val.fold) == {"val"} and len(inner) > 0 and len(fit) > len(inner)
    assert set(pair_key(val)).isdisjoint(pair_key(train))  # every pair, at all dwells, on one side
    assert set(pair_key(inner)).isdisjoint(pair_key(fit))
    assert metrics["group"] == "pair" and metrics["val_pair_seen_in_train"] == 0.0
    assert set(val.direction) == set(inner.direction) == {"heating", "cooling"}  # stratified by direction
    by_transition = dict(tiny_params_dict, split=dict(tiny_params_dict["split"], group="none"))
    # the paper's split: with two sessions a pair has one twin at the other dwell, so about half of validation
    # has its pair in training (measured 0.45 on the tiny profile)
    assert split(parse_params(by_transition), ws(pipeline_copy))["val_pair_seen_in_train"] > 0.3


def _rewrite(root: Path, name: str, edit) -> None:
    path = root / SERIES / f"{name}.parquet"
    series = pd.read_parquet(path)
    edit(series).to_parquet(path, index=False)


def test_empty_session_is_reported_by_file(pipeline_copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _rewrite(pipeline_copy, "dwell15s", lambda s: s.iloc[:0])
    before = (pipeline_copy / "data/processed/nylon/denoise/segments.parquet").read_bytes()
    assert denoise_main(cli(pipeline_copy)) == 2
    err = capsys.readouterr().err
    assert "dwell15s.parquet: the session's time series is empty" in err
    assert (pipeline_copy / "data/processed/nylon/denoise/segments.parquet").read_bytes() == before


def test_nan_gaps_reject_their_transitions_and_fail_past_the_share(pipeline_copy: Path, tiny_params_dict: dict,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    def gap(series: pd.DataFrame) -> pd.DataFrame:
        holes = (series.t_s > 40) & (series.t_s < 140) & ((series.t_s // 2) % 2 == 0)  # half of every 4 s
        series.loc[holes, ["displacement_mm"]] = np.nan
        series.loc[holes, "valid"] = False
        return series

    _rewrite(pipeline_copy, "dwell25s", gap)
    strict = dict(tiny_params_dict, denoise=dict(tiny_params_dict["denoise"], max_rejected_fraction=0.05))
    (pipeline_copy / "params.yaml").write_text(yaml.safe_dump(strict))
    assert denoise_main(cli(pipeline_copy)) == 2  # 4 or more of 40 rejected is above 5 %
    err = capsys.readouterr().err
    assert "dwell25s/" in err and "too many missing samples" in err and "denoise.max_rejected_fraction" in err
    params = dict(tiny_params_dict, denoise=dict(tiny_params_dict["denoise"], max_rejected_fraction=0.2))
    metrics = denoise(parse_params(params), ws(pipeline_copy))
    assert set(metrics["rejected_by_reason"]) <= {"too many missing samples", "not monotone enough",
                                                  "tau not identified"}
    assert metrics["rejected_by_reason"]["too many missing samples"] >= 3


def test_session_with_constant_power_is_named_in_a_warning(pipeline_copy: Path, tiny_params) -> None:
    _rewrite(pipeline_copy, "dwell15s", lambda s: s.assign(set_power_w=1.0))
    metrics = denoise(tiny_params, ws(pipeline_copy))
    assert metrics["transitions"] == 20
    assert metrics["warnings"] == ["dwell15s: the set power never changes, so the session has no transitions"]


def test_a_very_short_step_is_rejected_with_too_few_points(pipeline_copy: Path, tiny_params_dict: dict) -> None:
    def blip(series: pd.DataFrame) -> pd.DataFrame:
        at = (series.t_s >= 70.0) & (series.t_s < 70.5)  # a 0.5 s glitch to 3 W
        series.loc[at, "set_power_w"] = 3.0
        return series

    _rewrite(pipeline_copy, "dwell25s", blip)
    params = dict(tiny_params_dict, denoise=dict(tiny_params_dict["denoise"], max_rejected_fraction=0.5))
    metrics = denoise(parse_params(params), ws(pipeline_copy))
    assert metrics["rejected_by_reason"].get("too few points") == 1


def test_split_without_segments_and_bad_dataset(pipeline_copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (pipeline_copy / "data/processed/nylon/denoise/segments.parquet").unlink()
    assert split_main(cli(pipeline_copy)) == 2
    assert "segments.parquet: missing (run the denoise stage first)" in capsys.readouterr().err
    bad = pipeline_copy / "bad.parquet"
    pd.DataFrame({"x": [1]}).to_parquet(bad)
    with pytest.raises(DatasetError, match="missing columns"):
        read_dataset(bad)
