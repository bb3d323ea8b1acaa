"""The acquire stage and the raw data contract it writes and checks."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import cli, ws

from pipeline.bench import build_bench
from pipeline.bench.protocols import Schedule
from pipeline.bench.recorder import Instrument, record_session
from pipeline.config import parse_params
from pipeline.contract import POWER_LOG_COLUMNS, ContractError, find_sessions, load_session
from pipeline.stages.acquire import acquire, main


def test_tiny_acquire_writes_contract_sessions(tiny_workspace: Path, tiny_params) -> None:
    folders = find_sessions(tiny_workspace / "data/raw")
    assert [f.name for f in folders] == ["dwell15s", "dwell25s"]
    for folder in folders:
        assert sorted(p.name for p in folder.iterdir()) == ["power_log.csv", "session.json", "video.mp4"]
        session = load_session(folder)
        cap = cv2.VideoCapture(str(session.video_path))
        decoded = 0
        while cap.read()[0]:
            decoded += 1
        assert decoded == session.meta.frame_count == int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(session.meta.fps) == 30.0
        cap.release()
        assert list(session.power_log.columns) == list(POWER_LOG_COLUMNS)
        # the power log covers the whole video
        t_end = session.meta.video_start_in_log_s + session.meta.frame_count / session.meta.fps
        assert session.power_log.t_s.iloc[-1] >= t_end - 0.1
        truth = pd.read_parquet(tiny_workspace / "data/bench_truth/nylon" / folder.name / "truth.parquet")
        assert len(truth) == session.meta.frame_count
        assert truth.displacement_mm.max() > 3.0  # the 4 W level contracts the actuator by millimetres
    metrics = json.loads((tiny_workspace / "metrics/nylon/acquire.json").read_text())
    assert metrics["sessions"] == 2 and metrics["frames"] == sum(load_session(f).meta.frame_count for f in folders)


def test_shorter_sessions_each_start_from_rest_and_age_the_specimen_in_turn(tmp_path: Path,
                                                                          tiny_params_dict: dict) -> None:
    acq = dict(tiny_params_dict["acquire"], levels_w={"min": 0.0, "max": 4.0, "step": 2.0}, dwells_s=[5],
               precondition_s=5, session_transitions=4)  # 3 levels: a circuit of 6 transitions, cut 4 + 2
    acquire(parse_params(dict(tiny_params_dict, acquire=acq)), ws(tmp_path), show_progress=False)
    folders = find_sessions(tmp_path / "data/raw")
    assert [f.name for f in folders] == ["dwell5s-01", "dwell5s-02"]
    first, second = (load_session(f).meta.protocol for f in folders)
    assert len(first["sequence_w"]) - 1 == 4
    # the second session starts at rest at 0 W, then moves to where the first left the circuit, then goes on
    assert second["sequence_w"][0] == 0.0 and second["sequence_w"][1] == first["sequence_w"][-1] > 0
    # each session is preconditioned, and the second starts as old as the first left the coil
    assert second["start_dose_j"] == pytest.approx(first["sequence_w"][0] * 5 + sum(first["sequence_w"][1:]) * 5)
    # the camera's first frame, the rest every displacement is measured from, is at rest in both: where the first
    # session started, not where it ended (at 4 W: millimetres away)
    starts, ends = zip(*(pd.read_parquet(tmp_path / f"data/bench_truth/nylon/{f.name}/truth.parquet")
                         .displacement_mm.iloc[[0, -1]] for f in folders))
    assert abs(starts[1] - starts[0]) < 0.02 and ends[0] - starts[0] > 1.0


def test_a_negative_session_length_is_refused_before_anything_is_recorded(
        tiny_params_dict: dict, workspace: Path, capsys: pytest.CaptureFixture[str]) -> None:
    previous = workspace / "data/raw/nylon/dwell15s/keep.txt"
    previous.parent.mkdir(parents=True)
    previous.write_text("previous good output")
    params = dict(tiny_params_dict, acquire=dict(tiny_params_dict["acquire"], session_transitions=-3))
    (workspace / "params.yaml").write_text(yaml.safe_dump(params))
    assert main(cli(workspace, "--quiet")) == 2
    assert "acquire.session_transitions = -3" in capsys.readouterr().err
    assert previous.read_text() == "previous good output"
    assert [p.name for p in (workspace / "data/raw/nylon").iterdir()] == ["dwell15s"]


def test_identical_seeds_give_byte_identical_sessions(tmp_path: Path) -> None:
    actuator, camera = build_bench("nylon")
    sched = Schedule(np.array([0.0, 3.0]), np.array([5.0, 5.0]))
    for run in ("a", "b", "c"):
        seed = 11 if run != "c" else 12
        record_session("s", "nylon", actuator, camera, sched, {}, seed, tmp_path / run / "s", tmp_path / f"t{run}",
                       Instrument(log_rate_hz=10.0))
    for name in ("video.mp4", "power_log.csv", "session.json"):
        assert (tmp_path / "a/s" / name).read_bytes() == (tmp_path / "b/s" / name).read_bytes(), name
    assert (tmp_path / "a/s/video.mp4").read_bytes() != (tmp_path / "c/s/video.mp4").read_bytes()


def _break_missing_log(folder: Path) -> None:
    (folder / "power_log.csv").unlink()


def _break_columns(folder: Path) -> None:
    log = pd.read_csv(folder / "power_log.csv").rename(columns={"current_a": "amps"})
    log.to_csv(folder / "power_log.csv", index=False)


def _break_fps(folder: Path) -> None:
    meta = json.loads((folder / "session.json").read_text())
    meta["fps"] = -30
    (folder / "session.json").write_text(json.dumps(meta))


def _break_number(folder: Path) -> None:
    log = pd.read_csv(folder / "power_log.csv").astype({"voltage_v": object})
    log.loc[3, "voltage_v"] = "n/a"
    log.to_csv(folder / "power_log.csv", index=False)


def _break_time(folder: Path) -> None:
    log = pd.read_csv(folder / "power_log.csv")
    log.loc[5, "t_s"] = log.loc[2, "t_s"]
    log.to_csv(folder / "power_log.csv", index=False)


def _break_video(folder: Path) -> None:
    (folder / "video.mp4").write_bytes(b"")


def _break_video_garbage(folder: Path) -> None:
    (folder / "video.mp4").write_bytes(b"this is not a video" * 100)


def _break_metadata(folder: Path) -> None:
    (folder / "session.json").unlink()


@pytest.mark.parametrize(("breaker", "message"), [
    (_break_missing_log, "power_log.csv: missing power log"),
    (_break_columns, "missing columns ['current_a']"),
    (_break_fps, "fps = -30: Input should be greater than 0"),
    (_break_number, "column 'voltage_v' holds a non-numeric or non-finite value 'n/a' at data row 4"),
    (_break_time, "t_s must increase strictly"),
    (_break_video, "video.mp4: the video file is empty"),
    (_break_video_garbage, "video.mp4: OpenCV cannot open this video"),
    (_break_metadata, "session.json: missing"),
])
def test_recorded_source_rejects_malformed_sessions_and_keeps_previous_output(
        tiny_workspace: Path, tiny_params_dict: dict, workspace: Path, breaker: Callable[[Path], None],
        message: str, capsys: pytest.CaptureFixture[str]) -> None:
    recorded = workspace / "recordings/nylon"
    for folder in find_sessions(tiny_workspace / "data/raw"):
        shutil.copytree(folder, recorded / folder.name)
    victim = recorded / "dwell25s"
    breaker(victim)
    before = {p: p.read_bytes() for p in recorded.rglob("*") if p.is_file()}
    previous = workspace / "data/raw/nylon/earlier/keep.txt"
    previous.parent.mkdir(parents=True)
    previous.write_text("previous good output")

    params = dict(tiny_params_dict, acquire=dict(tiny_params_dict["acquire"], source="recorded",
                                                 recorded_dir="recordings"))
    (workspace / "params.yaml").write_text(yaml.safe_dump(params))
    assert main(cli(workspace, "--quiet")) == 2
    err = capsys.readouterr().err
    assert message in err and "dwell25s" in err
    assert previous.read_text() == "previous good output"
    assert sorted(p.name for p in (workspace / "data/raw").iterdir()) == ["nylon"]  # no temporary folders left
    assert not (workspace / "metrics/nylon/acquire.json").exists()
    assert before == {p: p.read_bytes() for p in recorded.rglob("*") if p.is_file()}  # raw data untouched


def test_recorded_source_copies_valid_sessions(tiny_workspace: Path, tiny_params_dict: dict, workspace: Path) -> None:
    for folder in find_sessions(tiny_workspace / "data/raw"):
        shutil.copytree(folder, workspace / "recordings/nylon" / folder.name)
    params = dict(tiny_params_dict, acquire=dict(tiny_params_dict["acquire"], source="recorded",
                                                 recorded_dir="recordings"))
    metrics = acquire(parse_params(params), ws(workspace), show_progress=False)
    assert metrics["sessions"] == 2
    for folder in find_sessions(workspace / "recordings"):
        assert (workspace / "data/raw/nylon" / folder.name / "video.mp4").read_bytes() == \
            (folder / "video.mp4").read_bytes()


def test_recorded_source_with_no_sessions_says_where_it_looked(tiny_params_dict: dict, workspace: Path) -> None:
    params = dict(tiny_params_dict, acquire=dict(tiny_params_dict["acquire"], source="recorded",
                                                 recorded_dir="nowhere"))
    with pytest.raises(ContractError, match="nowhere/nylon: no session folders"):
        acquire(parse_params(params), ws(workspace), show_progress=False)


def test_session_name_must_match_folder(tiny_workspace: Path, tmp_path: Path) -> None:
    src = find_sessions(tiny_workspace / "data/raw")[0]
    dst = tmp_path / "renamed"
    shutil.copytree(src, dst)
    with pytest.raises(ContractError, match="but the folder is named 'renamed'"):
        load_session(dst)
