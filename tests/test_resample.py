"""Resampling track and power log onto one uniform clock."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import cli, ws

from pipeline.contract import load_session
from pipeline.resampling import TIMESERIES_COLUMNS, CoverageError, gap_mask, hold, resample
from pipeline.stages.resample import main as resample_main
from pipeline.stages.resample import resample_all
from pipeline.stages.track import track


def _log(t: np.ndarray, power: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"t_s": t, "set_power_w": power, "voltage_v": np.sqrt(power * 30), "current_a":
                         np.sqrt(power / 30), "resistance_ohm": np.full(len(t), 30.0)})


def _track(n: int, fps: float, displacement: np.ndarray, lost: slice | None = None) -> pd.DataFrame:
    flag = np.array(["ok"] * n, dtype=object)
    d = displacement.copy()
    if lost is not None:
        flag[lost] = "lost"
        d[lost] = np.nan
    return pd.DataFrame({"frame": np.arange(n), "t_s": np.arange(n) / fps, "x_px": 0.0, "y_px": 0.0,
                         "displacement_mm": d, "score": 1.0, "flag": flag})


def test_zero_order_hold_keeps_the_applied_setting() -> None:
    t_log = np.array([0.0, 1.0, 2.0])
    assert hold(t_log, np.array([5.0, 6.0, 7.0]), np.array([0.0, 0.99, 1.0, 1.5, 2.5])).tolist() == \
        [5.0, 5.0, 6.0, 6.0, 7.0]


def test_resample_applies_clock_offset_and_interpolates_displacement() -> None:
    fps, offset = 30.0, 1.25
    n = 900  # 30 s of video
    t_video = np.arange(n) / fps
    displacement = 0.1 * (t_video + offset)  # a ramp in log time: known value everywhere
    t_log = np.arange(0, 40, 0.1)
    power = np.where(t_log >= 10.0, 2.0, 0.5)
    series = resample(_track(n, fps, displacement), _log(t_log, power), offset, rate_hz=10.0, max_gap_s=0.5)
    assert list(series.columns) == list(TIMESERIES_COLUMNS)
    assert series.t_s.iloc[0] == pytest.approx(1.3) and series.t_s.iloc[-1] <= offset + t_video[-1]
    np.testing.assert_allclose(np.diff(series.t_s), 0.1, atol=1e-9)
    np.testing.assert_allclose(series.displacement_mm, 0.1 * series.t_s, atol=1e-9)
    assert (series.set_power_w[series.t_s < 10.0 - 1e-9] == 0.5).all()
    assert (series.set_power_w[series.t_s >= 10.0 - 1e-9] == 2.0).all()
    np.testing.assert_allclose(series.measured_power_w, series.set_power_w, rtol=1e-9)


def test_lost_runs_longer_than_the_gap_limit_are_not_bridged() -> None:
    n, fps = 600, 30.0
    track_table = _track(n, fps, np.linspace(0, 1, n), lost=slice(100, 160))  # 2 s lost
    track_table.loc[300:305, ["displacement_mm"]] = np.nan
    track_table.loc[300:305, "flag"] = "lost"  # 0.2 s lost: short enough to bridge
    series = resample(track_table, _log(np.arange(0, 30, 0.1), np.ones(300)), 0.0, 10.0, 0.5)
    gap = (series.t_s > 100 / fps + 0.05) & (series.t_s < 159 / fps)
    assert (~series.valid[gap]).all() and series.displacement_mm[gap].isna().all()
    short = (series.t_s > 300 / fps) & (series.t_s < 305 / fps)
    assert series.valid[short].all()
    assert gap_mask(np.array([0.0, 1.0]), np.array([0.5]), 0.5).tolist() == [False]


def test_a_power_log_that_does_not_cover_the_video_is_refused() -> None:
    track_table = _track(900, 30.0, np.zeros(900))
    with pytest.raises(CoverageError, match="covers 0.00–19.90 s but the video spans 0.50–30.47 s"):
        resample(track_table, _log(np.arange(0, 20, 0.1), np.ones(200)), 0.5, 10.0, 0.5)


def test_stage_end_to_end_and_failure_keeps_previous_output(tiny_workspace: Path, tiny_params_dict: dict,
                                                            tiny_params, workspace: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copytree(tiny_workspace / "data", workspace / "data")
    (workspace / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict))
    track(tiny_params, ws(workspace), show_progress=False)
    metrics = resample_all(tiny_params, ws(workspace))
    for name, info in metrics["sessions"].items():
        series = pd.read_parquet(workspace / "data/interim/nylon/timeseries" / f"{name}.parquet")
        assert len(series) == info["samples"] and info["invalid"] == 0
        session = load_session(workspace / "data/raw/nylon" / name, check_media=False)
        assert series.set_power_w.max() == pytest.approx(max(session.meta.protocol["levels_w"]))
        assert (workspace / f"plots/nylon/resample/{name}.png").stat().st_size > 10_000
    # a truncated power log: the stage refuses, names the file, and keeps its previous output
    log_path = workspace / "data/raw/nylon/dwell25s/power_log.csv"
    log = pd.read_csv(log_path)
    log.iloc[: len(log) // 2].to_csv(log_path, index=False)
    before = (workspace / "data/interim/nylon/timeseries/dwell25s.parquet").read_bytes()
    assert resample_main(cli(workspace)) == 2
    err = capsys.readouterr().err
    assert "dwell25s" in err and "the log must cover the video" in err
    assert (workspace / "data/interim/nylon/timeseries/dwell25s.parquet").read_bytes() == before
