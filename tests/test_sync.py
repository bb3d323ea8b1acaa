"""Camera–log synchronization (``video_start_in_log_s: "auto"``): bench sessions with the offset hidden, the refusals,
the contract, and the track → resample path."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import REPO, ws

from pipeline.bench import build_bench
from pipeline.bench.load import load_motion
from pipeline.bench.protocols import Schedule, power_levels, transitions
from pipeline.bench.recorder import Instrument, record_session
from pipeline.bench.simulate import simulate
from pipeline.config import SyncSection, TrackSection, load_params, parse_params
from pipeline.contract import ContractError, load_session, read_metadata
from pipeline.stages.resample import resample_all
from pipeline.stages.track import track
from pipeline.vision.measure import track_video
from pipeline.vision.sync import (
    SyncError,
    estimate_video_offset,
    masked_ncc,
    power_template,
    record_path,
    sync_session,
)

FPS = 30.0
# (log clock shifted by, first video frames dropped, log rows before this time dropped): each hides a different true
# offset: positive, negative, sub-frame, the video starting before the log
HIDDEN = [(0.0, 0, 0.0), (-5.0, 0, 0.0), (7.3217, 0, 0.0), (-20.0173, 17, 0.0), (0.0, 45, 0.0), (0.0, 0, 3.0)]


def _settings(material: str) -> SyncSection:
    return load_params(REPO / "params.yaml", material).track.sync


def _hide(track_table: pd.DataFrame, log: pd.DataFrame, truth_s: float, shift_s: float, trim: int,
          crop_s: float) -> tuple[dict, float]:
    """The estimator's inputs with the offset moved by a known amount, and the new true offset."""
    kept = track_table.iloc[trim:]
    log = log[log.t_s >= crop_s]
    inputs = {"track_t_s": kept.t_s.to_numpy() - trim / FPS, "displacement_mm": kept.displacement_mm.to_numpy(),
              "valid": kept.flag.to_numpy() != "lost", "log_t_s": log.t_s.to_numpy() + shift_s,
              "power_w": log.set_power_w.to_numpy(), "resistance_ohm": log.resistance_ohm.to_numpy()}
    return inputs, truth_s + shift_s + trim / FPS


@pytest.fixture(scope="module")
def nitinol_recordings(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[object, pd.DataFrame]]:
    """Two short nitinol bench sessions (20 transitions, 86 s each), their videos tracked; some frames lost."""
    root = tmp_path_factory.mktemp("sync_nitinol")
    actuator, camera = build_bench("nitinol")
    out = []
    for seed in (1, 3):  # cameras starting 20.14 and 31.77 frames after the log
        schedule = transitions(power_levels(0.06, 0.26, 0.05), 4.0, seed, 10.0)
        record_session(f"s{seed}", "nitinol", actuator, camera, schedule, {}, seed, root / f"raw/s{seed}",
                       root / f"truth/s{seed}", Instrument(log_rate_hz=10.0))
        session = load_session(root / f"raw/s{seed}")
        table, _ = track_video(session, TrackSection())
        lost = np.zeros(len(table), bool)
        lost[500:530] = True  # a second out of sight
        lost[np.random.default_rng(seed).choice(len(table), len(table) // 100, replace=False)] = True
        table.loc[lost, ["displacement_mm", "y_px"]] = np.nan
        table.loc[lost, "flag"] = "lost"
        out.append((session, table))
    return out


@pytest.mark.parametrize(("shift_s", "trim", "crop_s"), HIDDEN)
def test_hidden_offsets_of_tracked_bench_videos_are_recovered_within_a_frame(
        nitinol_recordings, shift_s: float, trim: int, crop_s: float) -> None:
    """Nitinol, the configured resistance reference: the true offset to a frame, whatever it is."""
    settings = _settings("nitinol")
    assert settings.reference == "resistance"
    for session, table in nitinol_recordings:
        truth = session.meta.video_start_in_log_s
        assert abs(truth * FPS - round(truth * FPS)) > 0.1  # the bench's own offset is not a whole frame
        inputs, hidden = _hide(table, session.power_log, truth, shift_s, trim, crop_s)
        estimate = estimate_video_offset(**inputs, settings=settings)
        assert abs(estimate.offset_s - hidden) <= 1 / FPS, (session.meta.session, hidden, estimate)
        assert estimate.confidence >= settings.min_confidence and estimate.polarity == -1  # R falls as it contracts
        assert estimate.steps >= 15


def test_the_power_reference_follows_the_offset_and_is_off_by_the_muscles_lag(tiny_workspace: Path) -> None:
    """Nylon, the power reference: the estimate moves with the true offset to well within a frame; its absolute error
    is the spread of the coil's lag behind a step (benchmarks/sync.py: −0.56 to +0.37 s), not a frame."""
    settings = _settings("nylon")
    folder = tiny_workspace / "data/raw/nylon/dwell15s"
    session = load_session(folder, check_media=False)
    truth_table = pd.read_parquet(tiny_workspace / "data/bench_truth/nylon/dwell15s/truth.parquet")
    seen = truth_table.load_y_mm.to_numpy() - truth_table.load_y_mm.iloc[0]
    noise = 0.1 / 8.0 * np.random.default_rng(0).standard_normal(len(seen))  # the tracker's 0.1 px at 8 px/mm
    table = pd.DataFrame({"t_s": truth_table.t_video_s, "displacement_mm": seen + noise, "flag": "ok"})
    errors = []
    for shift_s, trim, crop_s in HIDDEN:
        inputs, hidden = _hide(table, session.power_log, session.meta.video_start_in_log_s, shift_s, trim, crop_s)
        errors.append(estimate_video_offset(**inputs, settings=settings).offset_s - hidden)
    assert np.ptp(errors) <= 1 / FPS
    assert max(abs(e) for e in errors) < 0.6


def test_a_constant_power_log_is_refused(tmp_path: Path) -> None:
    t = np.arange(0, 120, 0.1)
    with pytest.raises(SyncError) as err:
        estimate_video_offset(np.arange(3000) / FPS, np.zeros(3000), np.ones(3000, bool), t, np.full(len(t), 2.0),
                              SyncSection(), where=str(tmp_path / "s1"))
    message = str(err.value)
    assert str(tmp_path / "s1") in message and "holds 0 power step(s)" in message
    assert "set video_start_in_log_s" in message and "by hand" in message


def _periodic(material: str, levels: list[float], dwell_s: float, cycles: int) -> dict:
    """A bench run of identical steps, up and down, the video starting 1.2345 s after the log."""
    actuator, _ = build_bench(material)
    schedule = Schedule(np.array(levels * cycles, float), np.full(2 * cycles, dwell_s))
    rng = np.random.default_rng(7)
    run = simulate(actuator, schedule, 1 / FPS, rng)
    motion = load_motion(run.displacement_mm, 1 / FPS, actuator.load, rng)
    n = int((schedule.total_s - 1.2345 - 0.5) * FPS)
    t_frames = 1.2345 + np.arange(n) / FPS
    seen = np.interp(t_frames, run.t_s, run.displacement_mm + motion.y_mm) + 0.0125 * rng.standard_normal(n)
    t_log = np.arange(0, schedule.total_s, 0.1)
    idx = np.clip(np.searchsorted(run.t_s, t_log), 0, len(run.t_s) - 1)
    return {"track_t_s": np.arange(n) / FPS, "displacement_mm": seen, "valid": np.ones(n, bool), "log_t_s": t_log,
            "power_w": schedule.at(t_log), "resistance_ohm": run.resistance_ohm[idx]}


@pytest.mark.parametrize(("material", "levels", "dwell_s"),
                         [("nylon", [0.0, 2.0], 12.0), ("nitinol", [0.06, 0.2], 4.0)])
def test_identical_periodic_steps_are_refused_as_ambiguous(material: str, levels: list[float], dwell_s: float) -> None:
    """A period (2 × dwell) shorter than the search window: every period matches as well as the true offset."""
    with pytest.raises(SyncError) as err:
        estimate_video_offset(**_periodic(material, levels, dwell_s, cycles=8), settings=_settings(material),
                              where="data/raw/x/periodic")
    message = str(err.value)
    assert message.startswith("data/raw/x/periodic: the video's start on the log clock is ambiguous: ")
    assert message.count(" s (score ") == 2 and "track.sync.min_confidence" in message and "by hand" in message


def test_a_window_with_too_little_overlap_is_refused() -> None:
    inputs = _periodic("nitinol", [0.06, 0.2], 4.0, cycles=4)
    inputs["log_t_s"] = inputs["log_t_s"] + 200.0  # the log's clock started 200 s before the camera's: beyond ±60 s
    with pytest.raises(SyncError, match=r"no offset within ±60 s .* cover 50% of the video"):
        estimate_video_offset(**inputs, settings=SyncSection())


def test_the_template_and_the_masked_correlation_are_exact() -> None:
    steps_t, steps_dp = np.array([0.93, 4.31, 7.77]), np.array([1.0, -0.4, 2.0])
    start, dt, tau, delay = 0.517, 1 / 30, 1.3, 0.25
    t = start + np.arange(400) * dt
    direct = sum(dp * np.where(t >= ts + delay, np.exp(-(t - ts - delay) / tau) / tau, 0.0)
                 for ts, dp in zip(steps_t, steps_dp))
    np.testing.assert_allclose(power_template(steps_t, steps_dp, start, dt, 400, tau, delay), direct, atol=1e-12)
    rng = np.random.default_rng(1)
    ref, vid = rng.standard_normal(300), rng.standard_normal(120)
    w_ref, w_vid = (rng.random(300) > 0.1).astype(float), (rng.random(120) > 0.2).astype(float)
    lags, overlap, ncc = masked_ncc(ref, w_ref, vid, w_vid)
    for lag in (0, 37, 180):
        k = np.arange(120)
        keep = (w_vid * w_ref[k + lag]) > 0
        i = int(np.flatnonzero(lags == lag)[0])
        assert overlap[i] == keep.sum()
        assert ncc[i] == pytest.approx(np.corrcoef(vid[keep], ref[k + lag][keep])[0, 1], abs=1e-9)


def test_auto_is_a_valid_offset_and_a_word_is_refused(tiny_workspace: Path, tmp_path: Path) -> None:
    folder = tmp_path / "dwell15s"
    shutil.copytree(tiny_workspace / "data/raw/nylon/dwell15s", folder)
    meta = json.loads((folder / "session.json").read_text())
    for value, expected in (("auto", "auto"), (1.25, 1.25), ("1.25", 1.25)):
        (folder / "session.json").write_text(json.dumps({**meta, "video_start_in_log_s": value}))
        assert read_metadata(folder).video_start_in_log_s == expected
    (folder / "session.json").write_text(json.dumps({**meta, "video_start_in_log_s": "later"}))
    with pytest.raises(ContractError) as err:
        read_metadata(folder)
    assert str(folder / "session.json") in str(err.value)
    assert "video_start_in_log_s = 'later'" in str(err.value) and 'or "auto"' in str(err.value)


def test_an_auto_session_goes_through_track_and_resample(tiny_workspace: Path, tiny_params_dict: dict,
                                                         workspace: Path) -> None:
    shutil.copytree(tiny_workspace / "data", workspace / "data")
    (workspace / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict))
    params, paths = parse_params(tiny_params_dict), ws(workspace)
    meta_path = paths.raw / "dwell15s/session.json"
    meta = json.loads(meta_path.read_text())
    truth = meta["video_start_in_log_s"]
    meta_path.write_text(json.dumps({**meta, "video_start_in_log_s": "auto"}))
    stated = load_session(paths.raw / "dwell25s", check_media=False).meta.video_start_in_log_s

    sync = track(params, paths, show_progress=False)["sessions"]["dwell15s"]["sync"]
    assert abs(sync["video_start_in_log_s"] - truth) < 0.6  # the power reference: the coil's lag spread (above)
    assert sync["confidence"] >= params.track.sync.min_confidence and sync["reference"] == "power"
    assert {"runner_up_offset_s", "runner_up_score", "steps", "method"} <= sync.keys() and sync["steps"] >= 15
    assert json.loads(record_path(paths.track, "dwell15s").read_text()) == sync  # one record, in both places
    assert not record_path(paths.track, "dwell25s").exists()  # a stated offset is not estimated

    sessions = resample_all(params, paths)["sessions"]
    assert sessions["dwell15s"]["video_start_in_log_s"] == pytest.approx(sync["video_start_in_log_s"], abs=1e-6)
    assert sessions["dwell15s"]["video_start_source"] == "estimated by the track stage"
    assert sessions["dwell25s"]["video_start_in_log_s"] == stated
    assert sessions["dwell25s"]["video_start_source"] == "session.json"
    series = pd.read_parquet(paths.timeseries / "dwell15s.parquet")
    table = pd.read_parquet(paths.track / "dwell15s.parquet")
    assert series.t_s.iloc[0] >= sync["video_start_in_log_s"] - 1e-9
    assert series.t_s.iloc[-1] <= sync["video_start_in_log_s"] + table.t_s.iloc[-1] + 1e-9
    assert json.loads(meta_path.read_text())["video_start_in_log_s"] == "auto"  # raw data untouched
    assert sync_session(load_session(paths.raw / "dwell15s"), table, params.track.sync).offset_s == \
        pytest.approx(sync["video_start_in_log_s"], abs=1e-6)

    record_path(paths.track, "dwell15s").unlink()
    with pytest.raises(ContractError, match="dwell15s.sync.json: missing.*run the track stage first"):
        resample_all(params, paths)
