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
from pipeline.vision.tracker_import import TrackerFormatError, duplicate_frames, tracker_to_track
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
    folder = damaged_workspace(_occlude(400, 1400))
    shutil.rmtree(folder.parent / "dwell25s")  # the damaged session alone is tracked (twice): the other adds nothing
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


# Exports written byte for byte as Tracker writes them: its "Export > Data" puts the track's name first with spaces
# turned into "_", then the table with the system's line end (CRLF on Windows) and unformatted numbers as
# "0.000000000E0"; tables holding a named track, or several, have subscripted headers ("t_{A}").

T_KNOWN = [0.0, 1 / 30, 2 / 30, 3 / 30, 4 / 30]
Y_KNOWN_CM = [1.0, 1.1, 1.25, 1.25, 1.4]
DISPLACEMENT_KNOWN_MM = [0.0, 1.0, 2.5, 2.5, 4.0]


def _sci(value: float) -> str:
    """A number as Tracker's unformatted export writes it (Java's ``0.000000000E0``)."""
    mantissa, exponent = f"{value:.9E}".split("E")
    return f"{mantissa}E{int(exponent)}"


def _export(rows: list[list[str]], sep: str = "\t", eol: str = "\r\n", trailing: bool = False) -> bytes:
    return "".join(sep.join(r) + (sep if trailing else "") + eol for r in rows).encode()


def _known_rows(header: list[str], fill) -> list[list[str]]:
    return [header] + [fill(k, _sci(t), _sci(y)) for k, (t, y) in enumerate(zip(T_KNOWN, Y_KNOWN_CM))]


def _velocity(k: int) -> str:
    return "" if k in (0, 4) else _sci(0.1 * k)  # Tracker leaves v blank where the finite difference has no side


TRACKER_FORMS = {
    "windows_named_track": _export([["mass_A"]] + _known_rows(
        ["t", "x", "y", "v_{x}", "v_{y}"], lambda k, t, y: [t, "0.000000000E0", y, _velocity(k), _velocity(k)])),
    "trailing_tab_spaced_name": _export([["point mass B"]] + _known_rows(
        ["t", "y", ""], lambda k, t, y: [t, y, ""]), trailing=True),
    "subscripted_csv_trailing_comma": _export(_known_rows(
        ["t_{mass A}", "x_{mass A}", "y_{mass A}"], lambda k, t, y: [t, "0", y]), sep=",", trailing=True),
    "semicolon_blank_and_delimiter_lines": _export([["mass_A"]] + _known_rows(
        ["t_{A}", "y_{A}", "step"], lambda k, t, y: [t, y, str(k)])[:3] + [[], ["", "", ""]]
        + _known_rows(["t_{A}", "y_{A}", "step"], lambda k, t, y: [t, y, str(k)])[3:] + [["", "", ""]], sep=";"),
    "lf_plain": _export(_known_rows(["t", "y"], lambda k, t, y: [t, y]), eol="\n"),
}


@pytest.mark.parametrize("form", sorted(TRACKER_FORMS))
def test_tracker_exports_as_tracker_writes_them(tmp_path: Path, form: str) -> None:
    path = tmp_path / f"{form}.txt"
    path.write_bytes(TRACKER_FORMS[form])
    table = tracker_to_track(path, 30.0, units="cm")
    assert list(table.columns) == list(TRACK_COLUMNS)
    assert table.frame.tolist() == [0, 1, 2, 3, 4] and table.flag.tolist() == ["ok"] * 5
    np.testing.assert_allclose(table.t_s, T_KNOWN, rtol=1e-9)
    np.testing.assert_allclose(table.displacement_mm, DISPLACEMENT_KNOWN_MM, atol=1e-9)


def test_tracker_axis_picks_the_x_column_of_a_named_track(tmp_path: Path) -> None:
    path = tmp_path / "x.txt"
    path.write_bytes(_export([["mass_A"]] + _known_rows(["t_{A}", "x_{A}", "y_{A}"], lambda k, t, y: [t, y, "7"])))
    table = tracker_to_track(path, 30.0, units="cm", axis="x")
    np.testing.assert_allclose(table.displacement_mm, DISPLACEMENT_KNOWN_MM, atol=1e-9)


def _two_tracks() -> bytes:
    """Track A over five frames, "point mass B" over three (its cells blank below, as a table pads it)."""
    rows = [["t_{A}", "x_{A}", "y_{A}", "t_{point mass B}", "x_{point mass B}", "y_{point mass B}"]]
    for k, (t, y) in enumerate(zip(T_KNOWN, Y_KNOWN_CM)):
        rows.append([_sci(t), "0", _sci(y)] + ([_sci(t), "0", _sci(5.0 - k)] if k < 3 else ["", "", ""]))
    return _export(rows)


def test_tracker_several_tracks_need_tracker_columns_and_the_error_lists_them(tmp_path: Path) -> None:
    path = tmp_path / "two.txt"
    path.write_bytes(_two_tracks())
    with pytest.raises(TrackerFormatError) as err:
        tracker_to_track(path, 30.0)
    message = str(err.value)
    assert str(path) in message and "tracker_columns" in message
    assert "'A': t_{A}, y_{A}" in message and "'point mass B': t_{point mass B}, y_{point mass B}" in message
    assert '{"t": "t_{A}", "position": "y_{A}"}' in message  # an example the user can paste
    a = tracker_to_track(path, 30.0, units="cm", columns={"t": "t_{A}", "position": "y_{A}"})
    np.testing.assert_allclose(a.displacement_mm, DISPLACEMENT_KNOWN_MM, atol=1e-9)
    b = tracker_to_track(path, 30.0, units="cm", columns={"t": "t_{point mass B}", "position": "y_{point mass B}"})
    assert b.frame.tolist() == [0, 1, 2]  # B's padding rows are not frames
    np.testing.assert_allclose(b.displacement_mm, [0.0, -10.0, -20.0], atol=1e-9)


def test_tracker_shared_time_column_with_several_positions_is_several_tracks(tmp_path: Path) -> None:
    path = tmp_path / "shared.txt"
    path.write_bytes(_export(_known_rows(["t", "y_{A}", "y_{B}"], lambda k, t, y: [t, "3", y])))
    with pytest.raises(TrackerFormatError, match=r"several tracks \('A': y_\{A\}; 'B': y_\{B\}\)"):
        tracker_to_track(path, 30.0)
    table = tracker_to_track(path, 30.0, units="cm", columns={"t": "t", "position": "y_{B}"})
    np.testing.assert_allclose(table.displacement_mm, DISPLACEMENT_KNOWN_MM, atol=1e-9)


def test_tracker_jittered_times_on_one_frame_keep_both_rows_and_are_counted(tmp_path: Path) -> None:
    # at 30 fps: 0.049 s and 0.034 s both round to frame 1, 0.1335 s and 0.1400 s to frame 4
    times = [0.0, 0.034, 0.049, 0.1, 0.1335, 0.14]
    path = tmp_path / "jitter.txt"
    path.write_bytes(_export([["mass_A"], ["t", "y"]] + [[_sci(t), _sci(0.5 * k)] for k, t in enumerate(times)]))
    table = tracker_to_track(path, 30.0)
    assert table.frame.tolist() == [0, 1, 1, 3, 4, 4]
    np.testing.assert_allclose(table.t_s, times)
    np.testing.assert_allclose(table.displacement_mm, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    assert duplicate_frames(table) == 2
    path.write_bytes(_export([["t", "y"]] + [[_sci(t), "1"] for t in T_KNOWN]))
    assert duplicate_frames(tracker_to_track(path, 30.0)) == 0


def _comma(value: str) -> str:
    return value.replace(".", ",")


@pytest.mark.parametrize("sep", ["\t", ";"])
def test_tracker_exports_with_a_decimal_comma_read_the_same_numbers(tmp_path: Path, sep: str) -> None:
    """A locale with a decimal comma (Tracker's formatted export, a spreadsheet's copy): "3,333333333E-2"."""
    path = tmp_path / "comma.txt"
    path.write_bytes(_export([["mass_A"]] + _known_rows(
        ["t", "x", "y"], lambda k, t, y: [_comma(t), "0", _comma(y)]), sep=sep, trailing=True))
    table = tracker_to_track(path, 30.0, units="cm")
    np.testing.assert_allclose(table.t_s, T_KNOWN, rtol=1e-9)
    np.testing.assert_allclose(table.displacement_mm, DISPLACEMENT_KNOWN_MM, atol=1e-9)
    quoted = tmp_path / "quoted.csv"  # comma-separated, every number quoted: the csv module keeps them whole
    quoted.write_bytes(_export(_known_rows(["t", "y"], lambda k, t, y: [f'"{_comma(t)}"', f'"{_comma(y)}"']),
                               sep=","))
    np.testing.assert_allclose(tracker_to_track(quoted, 30.0, units="cm").displacement_mm, DISPLACEMENT_KNOWN_MM,
                               atol=1e-9)


TWO_TRACKS = _two_tracks()


@pytest.mark.parametrize(("data", "options", "message"), [
    (TWO_TRACKS, {"columns": {"position": "y_{A}"}}, "tracker_columns = {'position': 'y_{A}'}; expected"),
    (TWO_TRACKS, {"columns": "y_{A}"}, "tracker_columns = 'y_{A}'; expected"),
    (TWO_TRACKS, {"columns": {"t": "t_{A}", "position": " "}}, "tracker_columns = {'t': 't_{A}', 'position': ' '}"),
    (TWO_TRACKS, {"columns": {"t": "t_{A}", "position": "y_{C}"}},
     "no column ['y_{C}'] in the header ['t_{A}', 'x_{A}', 'y_{A}', 't_{point mass B}'"),
    (TWO_TRACKS, {"columns": {"t": "t_{C}", "position": "y_{A}"}},
     "no column ['t_{C}'] (named by session.json's tracker_columns) in a header row before the data"),
    (TWO_TRACKS, {"axis": "z"}, "tracker_axis = 'z'; expected one of ['x', 'y']"),
    (b"mass_A\r\n0\t1\r\n0.1\t2\r\n", {},
     "no column ['t'] (or 't_{track}') in a header row before the data (line 2: '0\\t1')"),
    (b"mass_A\r\nt_{A}\tx_{A}\r\n0\t1\r\n0.1\t2\r\n", {}, "no column ['y'] in the header ['t_{A}', 'x_{A}']"),
    (b"mass_A\r\nx\ty\r\n", {}, "no column ['t'] (or 't_{track}') in a header row anywhere in the file"),
    (b"t\ty\tt_{B}\ty_{B}\r\n0\t1\t0\t2\r\n0.1\t2\t0.1\t3\r\n", {},
     "several tracks ((unnamed): t, y; 'B': t_{B}, y_{B}); say which to import with session.json's tracker_columns, "
     'e.g. {"t": "t", "position": "y"}'),
    (b"t\ty\ty\r\n0\t1\t1\r\n0.1\t2\t2\r\n", {}, "2 columns ['y'] in the header ['t', 'y', 'y']"),
    (b"mass_A\r\nt\ty\t\r\n0\t1\t\r\n\r\n0.1\tabc\t\r\n", {}, "line 5: y = 'abc' is not a number"),
    (b"t_{A}\ty_{A}\r\n0\t1\r\n\t2\r\n", {}, "line 3: t_{A} = '' is not a number"),
    (b"mass_A\r\nt\ty\r\n0\t1\r\n\t\r\n\t\r\n", {}, "needs at least two rows of data, has 1"),
    (b"t\ty\r\n0\t\r\n0.1\t\r\n", {}, "column 'y' holds no values"),
    (b"t\ty\r\n0\t1\r\n0.1\t2\r\n0.1\t3\r\n", {}, "times must increase; line 4 has t = 0.1 after 0.1"),
    (b"t\ty\r\n0,0\t1,5\r\n0.1\t2.5\r\n", {},
     "numbers with a decimal comma (line 2) and with a decimal point (line 3) in one file"),
    (b"t,y\r\n0,0,1,5\r\n0,1,2,5\r\n", {},
     "line 2 has 4 cells, more than the header's 2 (numbers with a decimal comma in a comma-separated file?"),
    (b"mass_A\r\n0,0\t1,5\r\n", {}, "in a header row before the data (line 2: '0,0\\t1,5')"),
])
def test_rejected_tracker_forms_name_the_file_and_what_was_expected(tmp_path: Path, data: bytes, options: dict,
                                                                     message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_bytes(data)
    with pytest.raises(TrackerFormatError) as err:
        tracker_to_track(path, 30.0, **options)
    assert message in str(err.value) and str(path) in str(err.value)


def test_track_stage_reads_tracker_columns_and_counts_shared_frames(
        damaged_workspace, workspace: Path, tiny_workspace: Path, tiny_params_dict: dict) -> None:
    raw = workspace / "data/raw/nylon"
    for other in raw.iterdir():  # one Tracker session: no video to track, so the stage runs in a moment
        if other.name != "dwell25s":
            shutil.rmtree(other)
    folder = raw / "dwell25s"
    truth = _truth(tiny_workspace, "dwell25s")
    t = truth.t_video_s.to_numpy().copy()
    # 0.6 frame later: rows 10 and 11 then round to frame 11, rows 21 and 22 to frame 22 (frames 10 and 20 empty)
    t[[10, 20, 21]] += 0.6 / 30
    y_cm = (truth.displacement_mm.to_numpy() + 1.0) / 10
    rows = [["t_{A}", "y_{A}", "t_{B}", "y_{B}"]] + [[_sci(a), _sci(b), _sci(a), "0"] for a, b in zip(t, y_cm)]
    (folder / "tracker.txt").write_bytes(_export([["mass_A"]] + rows, trailing=True))
    (folder / "video.mp4").unlink()
    meta = json.loads((folder / "session.json").read_text())
    meta.update(video=None, tracker_export="tracker.txt", tracker_units="cm",
                tracker_columns={"t": "t_{A}", "position": "y_{A}"})
    (folder / "session.json").write_text(json.dumps(meta))
    metrics = track(parse_params(tiny_params_dict), ws(workspace), show_progress=False)
    session = metrics["sessions"]["dwell25s"]
    assert session["tracker_duplicate_frames"] == 2 and session["frames"] == len(truth)
    assert any("2 Tracker rows round to the same frame" in w for w in session["warnings"])
    imported = pd.read_parquet(workspace / "data/interim/nylon/track/dwell25s.parquet")
    np.testing.assert_allclose(imported.t_s, t)  # every row kept with its own time
    np.testing.assert_allclose(imported.displacement_mm, truth.displacement_mm - truth.displacement_mm.iloc[0],
                               atol=1e-6)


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
    assert metrics["sessions"]["dwell25s"]["tracker_duplicate_frames"] == 0
    assert "tracker_duplicate_frames" not in metrics["sessions"]["dwell15s"]  # a video session has no such count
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
