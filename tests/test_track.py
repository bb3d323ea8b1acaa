"""Marker tracking, Tracker import, and the track stage's handling of bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import cli, ws

from pipeline.bench.camera import CameraParams
from pipeline.config import TrackSection, parse_params
from pipeline.contract import ContractError, find_sessions, load_session
from pipeline.stages.track import main as track_main
from pipeline.stages.track import track
from pipeline.vision.measure import TRACK_COLUMNS, measure_session, track_video
from pipeline.vision.tracker_import import TrackerFormatError, tracker_to_track
from pipeline.vision.tracking import LOST, REACQUIRED, refine_peak

SETTINGS = TrackSection(search_px=12, min_score=0.6, subpixel="gaussian")


@pytest.mark.parametrize("offset", [-0.4, -0.13, 0.0, 0.27, 0.45])
def test_peak_refinement_recovers_known_vertices(offset: float) -> None:
    parabola = [1.0 - 0.3 * (x - offset) ** 2 for x in (-1, 0, 1)]
    assert refine_peak(*parabola, "parabolic") == pytest.approx(offset, abs=1e-12)
    gauss = [np.exp(-((x - offset) ** 2) / (2 * 1.7**2)) for x in (-1, 0, 1)]
    assert refine_peak(*gauss, "gaussian") == pytest.approx(offset, abs=1e-12)
    assert refine_peak(0.5, 0.5, 0.5, "parabolic") == 0.0  # a flat top stays on the integer peak


def _truth(workspace: Path, session: str) -> pd.DataFrame:
    return pd.read_parquet(workspace / "data/bench_truth/nylon" / session / "truth.parquet")


def test_tracking_matches_ground_truth_to_a_tenth_of_a_pixel(tiny_workspace: Path) -> None:
    for folder in find_sessions(tiny_workspace / "data/raw"):
        table, summary = track_video(load_session(folder), SETTINGS)
        truth = _truth(tiny_workspace, folder.name)
        assert summary.lost == 0 and len(table) == len(truth)
        err = table.y_px.to_numpy() - truth.marker_y_px.to_numpy()
        err -= np.median(err)  # the template origin sits a constant offset from the marker centre
        assert np.sqrt(np.mean(err**2)) < 0.1  # the budget, on the realistic camera with the load swinging
        # what the camera reports is the load (the actuator plus the load's own bounce) at the ruler's scale, which
        # stands a little in front of the marker: about 1 % short
        load = truth.load_y_mm - truth.load_y_mm.iloc[0]
        scale = CameraParams().ruler_magnification
        assert np.abs(table.displacement_mm - load / scale).max() < 0.05  # mm, contraction positive
        actuator = truth.displacement_mm - truth.displacement_mm.iloc[0]
        assert float(np.polyfit(actuator, table.displacement_mm, 1)[0]) == pytest.approx(1 / scale, abs=0.004)
        assert list(table.columns) == list(TRACK_COLUMNS)
        np.testing.assert_allclose(table.t_s, table.frame / 30.0)


def _rewrite_video(src: Path, dst: Path, edit) -> int:
    cap = cv2.VideoCapture(str(src))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(edit(len(frames), cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)))
    cap.release()
    h, w = frames[0].shape
    writer = cv2.VideoWriter(str(dst), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (w, h), isColor=False)
    for f in frames:
        writer.write(f)
    writer.release()
    return len(frames)


@pytest.fixture
def damaged_workspace(tiny_workspace: Path, tiny_params_dict: dict, workspace: Path):
    """A copy of the tiny raw data whose ``dwell15s`` video is edited by the test."""
    shutil.copytree(tiny_workspace / "data", workspace / "data")
    (workspace / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict))

    def damage(edit) -> Path:
        folder = workspace / "data/raw/nylon/dwell15s"
        tmp = folder / "edited.mp4"
        _rewrite_video(folder / "video.mp4", tmp, edit)
        tmp.replace(folder / "video.mp4")
        return folder

    return damage


def _occlude(start: int, stop: int):
    def edit(k: int, frame: np.ndarray) -> np.ndarray:
        if start <= k < stop:
            frame[100:300, 100:200] = 128  # a hand in front of the load
        return frame
    return edit


def _leave_frame(start: int, stop: int):
    def edit(k: int, frame: np.ndarray) -> np.ndarray:
        if start <= k < stop:  # the camera is bumped: the load is out of the picture
            frame[:, 60:] = np.roll(frame, 200, axis=1)[:, 60:]
            frame[:, 60:] = 128
        return frame
    return edit


@pytest.mark.parametrize("edit", [_occlude(400, 460), _leave_frame(400, 460)])
def test_lost_marker_is_flagged_never_invented_and_reacquired(damaged_workspace, edit) -> None:
    folder = damaged_workspace(edit)
    table, summary = track_video(load_session(folder), SETTINGS)
    lost = table.flag == LOST
    assert lost.sum() == summary.lost == 60
    assert table.loc[lost, "frame"].tolist() == list(range(400, 460))
    assert table.loc[lost, ["x_px", "y_px", "displacement_mm"]].isna().all().all()
    assert table.flag.iloc[460] == REACQUIRED and table.flag.iloc[461] == "ok"


def test_stage_fails_past_the_lost_fraction_and_keeps_previous_output(
        damaged_workspace, workspace: Path, tiny_params_dict: dict, capsys: pytest.CaptureFixture[str]) -> None:
    previous = workspace / "data/interim/nylon/track/keep.txt"
    previous.parent.mkdir(parents=True)
    previous.write_text("previous good output")
    damaged_workspace(_occlude(400, 1400))
    assert track_main(cli(workspace, "--quiet")) == 2
    err = capsys.readouterr().err
    assert "dwell15s" in err and "lost in 1000 of" in err and "track.max_lost_fraction" in err
    assert previous.read_text() == "previous good output"
    assert not (workspace / "metrics/nylon/track.json").exists()
    # a looser limit accepts the session, with the lost frames counted in the metrics
    params = dict(tiny_params_dict, track=dict(tiny_params_dict["track"], max_lost_fraction=0.5))
    metrics = track(parse_params(params), ws(workspace), show_progress=False)
    assert metrics["sessions"]["dwell15s"]["lost"] == 1000


@pytest.mark.parametrize(("content", "message"), [(b"", "the video file is empty"),
                                                   (b"\x00garbage" * 50, "OpenCV cannot open this video")])
def test_unreadable_video_is_reported_by_file(damaged_workspace, workspace: Path, content: bytes, message: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    (workspace / "data/raw/nylon/dwell25s/video.mp4").write_bytes(content)
    assert track_main(cli(workspace, "--quiet")) == 2
    err = capsys.readouterr().err
    assert "dwell25s/video.mp4" in err and message in err
    assert not (workspace / "data/interim").exists()


def test_frame_count_mismatch_is_reported(damaged_workspace) -> None:
    folder = damaged_workspace(lambda k, f: f)
    meta = json.loads((folder / "session.json").read_text())
    meta["frame_count"] += 7
    (folder / "session.json").write_text(json.dumps(meta))
    _, summary = track_video(load_session(folder), SETTINGS)
    assert any("announces" in w and "decoded" in w for w in summary.warnings)


# --- Tracker import -------------------------------------------------------------------------------------------

def _tracker_text(t: np.ndarray, y: np.ndarray, sep: str = "\t", name: str | None = "mass A",
                  extra: bool = True) -> str:
    header = ["t", "x", "y"] + (["v_y"] if extra else [])
    lines = [name] if name else []
    lines.append(sep.join(header))
    for ti, yi in zip(t, y):
        cells = [f"{ti:.6f}", "0.0", "" if np.isnan(yi) else f"{yi:.8g}"] + (["0.1"] if extra else [])
        lines.append(sep.join(cells))
    return "\n".join(lines) + "\n"


def test_tracker_exports_import_in_all_accepted_forms(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    t = np.arange(200) / 30 + rng.normal(0, 0.002, 200)  # not exactly uniform
    y_mm = 3.0 * (1 - np.exp(-t / 2))
    cases = {"tab_named_mm": (_tracker_text(t, y_mm), "mm"),
             "comma_cm": (_tracker_text(t, y_mm / 10, sep=",", name=None, extra=False), "cm"),
             "semicolon_m": (_tracker_text(t, y_mm / 1000, sep=";"), "m")}
    for name, (text, units) in cases.items():
        path = tmp_path / f"{name}.txt"
        path.write_text(text)
        table = tracker_to_track(path, 30.0, units=units)
        assert list(table.columns) == list(TRACK_COLUMNS)
        np.testing.assert_allclose(table.displacement_mm, y_mm - y_mm[0], atol=2e-3)
        np.testing.assert_allclose(table.t_s, t, atol=1e-4)
        assert table.frame.tolist() == list(range(200))


def test_tracker_blank_cells_become_lost_frames(tmp_path: Path) -> None:
    y = np.linspace(0, 2, 50)
    y[10:13] = np.nan
    path = tmp_path / "gaps.txt"
    path.write_text(_tracker_text(np.arange(50) / 30, y))
    table = tracker_to_track(path, 30.0)
    assert table.flag.tolist().count("lost") == 3 and table.displacement_mm.isna().sum() == 3


@pytest.mark.parametrize(("text", "message"), [
    ("mass A\nt\tx\n0\t1\n0.1\t2\n", "no column ['y'] in the header"),
    ("t\ty\n0\t1\n0.1\tabc\n", "line 3: y = 'abc' is not a number"),
    ("t\ty\n0\t1\nsoon\t2\n", "line 3: t = 'soon' is not a number"),
    ("t\ty\n0\t1\n0.2\t2\n0.1\t3\n", "times must increase"),
    ("", "the file is empty"),
])
def test_malformed_tracker_exports_say_what_was_expected(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(TrackerFormatError) as err:
        tracker_to_track(path, 30.0)
    assert message in str(err.value) and str(path) in str(err.value)


def test_tracker_session_goes_through_the_stage_into_the_same_schema(
        damaged_workspace, workspace: Path, tiny_workspace: Path, tiny_params_dict: dict) -> None:
    folder = workspace / "data/raw/nylon/dwell25s"
    truth = _truth(tiny_workspace, "dwell25s")
    y_cm = (truth.displacement_mm.to_numpy() + 1.0) / 10  # Tracker's own origin, calibrated in cm, y up
    (folder / "tracker.txt").write_text(_tracker_text(truth.t_video_s.to_numpy(), y_cm))
    (folder / "video.mp4").unlink()
    meta = json.loads((folder / "session.json").read_text())
    meta.update(video=None, tracker_export="tracker.txt", tracker_units="cm")
    (folder / "session.json").write_text(json.dumps(meta))
    metrics = track(parse_params(tiny_params_dict), ws(workspace), show_progress=False)
    assert metrics["sessions"]["dwell25s"]["method"] == "tracker"
    imported = pd.read_parquet(workspace / "data/interim/nylon/track/dwell25s.parquet")
    video = pd.read_parquet(workspace / "data/interim/nylon/track/dwell15s.parquet")
    assert list(imported.columns) == list(video.columns) == list(TRACK_COLUMNS)
    moved = truth.displacement_mm - truth.displacement_mm.iloc[0]
    np.testing.assert_allclose(imported.displacement_mm, moved, atol=1e-3)


def test_tracker_error_in_stage_is_a_contract_error(damaged_workspace, workspace: Path, tiny_params_dict: dict) -> None:
    folder = workspace / "data/raw/nylon/dwell25s"
    (folder / "tracker.txt").write_text("t,x\n0,1\n")
    meta = json.loads((folder / "session.json").read_text())
    meta.update(tracker_export="tracker.txt")
    (folder / "session.json").write_text(json.dumps(meta))
    params = dict(tiny_params_dict, track=dict(tiny_params_dict["track"], prefer="tracker"))
    with pytest.raises(ContractError, match="no column"):
        track(parse_params(params), ws(workspace), show_progress=False)
    with pytest.raises(TrackerFormatError):
        measure_session(load_session(folder), SETTINGS, "tracker")
