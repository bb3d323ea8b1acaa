"""``runner.py record``: drive a supply through a calibration protocol and write the session as the data contract
expects it (``power_log.csv`` at the measurement period, ``session.json`` with everything but the camera's fields).

The protocols are the bench's own (:mod:`.protocols`): Fig. 1A sample training, the Fig. 1B loop, Fig. 2A's pairs
at each dwell (one session per dwell), or a user's CSV of ``power_w,hold_s`` rows. A camera can be bracketed around
the recording by a user hook: a command started before the first power and stopped after the output is off.

Each session is written into ``<out>/.<session>.partial/`` as it runs (a crash keeps what was measured, and says
so) and renamed to ``<out>/<session>/`` only when it completed; an existing session folder is never overwritten.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shlex
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .drivers import Driver
from .errors import RunnerError
from .evaluation_plan import EvaluationProtocol
from .execution import Hold, execute
from .protocols import Schedule, characterization, power_levels, recording, sample_training
from .runlog import RunLog

POWER_LOG_COLUMNS = ("t_s", "set_power_w", "voltage_v", "current_a", "resistance_ohm")  # the data contract's
CAMERA_FIELDS = ("video", "fps", "calibration", "marker_roi_px")  # what only the camera (and its user) can tell
PROTOCOLS = ("fig1a", "fig1b", "fig2a", "csv", "evaluation")


@dataclass(frozen=True)
class ProtocolSession:
    """One session to record: its folder name, schedule, and what ``session.json: protocol`` says about it."""

    name: str
    schedule: Schedule
    protocol: dict


def read_schedule_csv(path: str | Path) -> Schedule:
    """A user's protocol: a CSV with the columns ``power_w`` and ``hold_s``, one row per hold."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"{path}: no such file")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        columns = [c.strip() for c in reader.fieldnames or []]
        if not {"power_w", "hold_s"} <= set(columns):
            raise RunnerError(f"{path}: a protocol CSV needs the columns power_w and hold_s, found {columns}")
        rows = [{(k or "").strip(): (v or "").strip() for k, v in row.items()} for row in reader]
    levels, holds = [], []
    for line, row in enumerate(rows, 2):
        try:
            power, hold = float(row["power_w"]), float(row["hold_s"])
        except ValueError:
            raise RunnerError(f"{path} line {line}: power_w {row['power_w']!r} and hold_s {row['hold_s']!r} must "
                              "be numbers") from None
        if not (math.isfinite(power) and math.isfinite(hold)) or power < 0 or hold <= 0:
            raise RunnerError(f"{path} line {line}: needs power_w ≥ 0 and hold_s > 0, got {power:g} W, {hold:g} s")
        levels.append(power)
        holds.append(hold)
    if not levels:
        raise RunnerError(f"{path}: no holds")
    return Schedule(np.asarray(levels), np.asarray(holds))


def protocol_sessions(protocol: str, csv_path: str | None = None, levels_w: tuple[float, float, float] = (0, 4, 0.4),
                      dwells_s: tuple[float, ...] = (20, 30, 40), seed: int = 20240613,
                      precondition_s: float = 60.0, evaluation: EvaluationProtocol | None = None,
                      name: str = "evaluation", session_transitions: int = 0) -> list[ProtocolSession]:
    """The sessions a protocol records, from the shared protocol definitions (the paper's parameters by default);
    ``evaluation`` is the bundle's evaluation plan made into runs (:mod:`.evaluation_plan`); ``session_transitions``
    > 0 cuts fig2a's circuits into sessions of at most that many transitions (:func:`.protocols.recording`)."""
    if protocol == "fig1a":
        return [ProtocolSession("fig1a_training", sample_training(), {"name": "sample_training"})]
    if protocol == "fig1b":
        return [ProtocolSession("fig1b_cycle", characterization(), {"name": "characterization"})]
    if protocol == "fig2a":
        levels = power_levels(*levels_w)
        return [ProtocolSession(s.name, s.schedule, {"name": "transitions", "dwell_s": s.dwell_s, "seed": s.seed,
                                                     "levels_w": levels.tolist(), "precondition_s": precondition_s})
                for s in recording(levels, list(dwells_s), seed, precondition_s, session_transitions)]
    if protocol == "evaluation":
        if evaluation is None:
            raise RunnerError("--protocol evaluation needs the bundle's evaluation plan (--bundle)")
        return [ProtocolSession(name, evaluation.schedule, evaluation.describe())]
    if protocol == "csv":
        if not csv_path:
            raise RunnerError("--protocol csv needs --protocol-csv FILE (columns power_w,hold_s)")
        return [ProtocolSession(Path(csv_path).stem, read_schedule_csv(csv_path),
                                {"name": "csv", "file": Path(csv_path).name})]
    raise RunnerError(f"--protocol {protocol!r}: choose one of {', '.join(PROTOCOLS)}")


def check_sessions(sessions: list[ProtocolSession], max_power_w: float, max_hold_s: float) -> None:
    """Refuse, with every reason at once, a protocol that exceeds the power bound or the hold limit."""
    problems = []
    for s in sessions:
        if not np.all(np.isfinite(s.schedule.levels)):
            problems.append(f"{s.name}: a power is not a finite number")
            continue
        peak = float(np.max(s.schedule.levels))
        if peak > max_power_w + 1e-12:
            problems.append(f"{s.name}: reaches {peak:g} W, above the power bound {max_power_w:g} W")
        if s.schedule.total_s > max_hold_s:
            problems.append(f"{s.name}: lasts {s.schedule.total_s:g} s, more than --max-hold-s {max_hold_s:g} s")
    if problems:
        raise RunnerError("protocol refused, nothing was sent:\n  " + "\n  ".join(problems))


class PowerLog(RunLog):
    """The run log that also writes the contract's ``power_log.csv``: one row per measurement, flushed as it comes.

    ``set_power_w`` is the setpoint in force at the row's time, as the contract (and the bench's logs) have it: a
    step applies from the first row holding it. The executor reads the supply right after every command, so a
    reading at the same instant as the one before supersedes it (each row is written when the next one shows whether
    it was superseded). ``resistance_ohm`` is
    V/I; when the output carries too little current to tell (0 W on a supply without a sense current) it is the last
    reading that could, so that every row is finite as the contract requires.
    """

    def __init__(self, path: Path, power_log: Path, clock: Callable[[], float], min_current_a: float = 0.005) -> None:
        super().__init__(path, clock)
        self.min_current = min_current_a
        self.resistance = math.nan
        self.last_t = -math.inf
        self.samples = 0
        self._pending: list[float] | None = None  # the last row: t, set power, V, I, R
        self.step_times: list[float] = []  # when each hold's command went out, on the log's clock
        self._power_fh = power_log.open("w", newline="")
        self._power = csv.writer(self._power_fh)
        self._power.writerow(POWER_LOG_COLUMNS)

    def _flush(self) -> None:
        if self._pending is not None and self._power_fh is not None:
            t, p, v, i, r = self._pending
            self._power.writerow([f"{t:.4f}", f"{p:.6g}", f"{v:.6g}", f"{i:.6g}", f"{r:.6g}"])
            self._power_fh.flush()
            self._pending = None

    def __call__(self, event: str, detail: str = "", /, **values: Any) -> None:
        super().__call__(event, detail, **values)
        t = self.rows[-1]["t_s"]
        if event == "step":
            self.step_times.append(float(t))
        if event == "resistance" and isinstance(values.get("resistance_ohm"), float):
            self.resistance = values["resistance_ohm"]
        if event != "measure" or self._power_fh is None:
            return
        v, i = values.get("voltage_v"), values.get("current_a")
        if v is None or i is None or t < self.last_t:
            return
        if i > self.min_current:
            self.resistance = v / i
        if math.isfinite(self.resistance):
            if t > self.last_t:
                self._flush()
                self.samples += 1
            self._pending = [t, float(values.get("power_set_w", 0.0)), v, i, self.resistance]
            self.last_t = t

    def close(self) -> None:
        super().close()
        self._flush()
        if self._power_fh is not None:
            self._power_fh.close()
            self._power_fh = None  # type: ignore[assignment]


def _sigint_default() -> None:
    """In the camera's process, before it starts: SIGINT back to its default. A runner started in the background
    (``nohup … &``, a non-interactive shell's job) ignores SIGINT, every child inherits that, and a recorder that
    ignores the stop signal would be killed after the grace time instead of finishing its file."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class CameraHook:
    """A user's camera command, started before the recording and stopped after it (``--camera-start/--camera-stop``).

    Without a stop command the start command's process is sent SIGINT (how ffmpeg and most recorders finish their
    file), then terminated if it has not exited within ``grace_s``.
    """

    def __init__(self, start: str | None, stop: str | None, grace_s: float = 10.0) -> None:
        self.start_cmd, self.stop_cmd, self.grace_s = start, stop, grace_s
        self.process: subprocess.Popen | None = None

    @property
    def active(self) -> bool:
        return bool(self.start_cmd)

    def finish(self, folder: Path) -> dict:
        """A user's camera writes its own file: nothing to add to ``session.json`` (its fields are filled in)."""
        return {}

    def start(self) -> None:
        if self.start_cmd:
            try:
                self.process = subprocess.Popen(shlex.split(self.start_cmd), preexec_fn=_sigint_default
                                                if os.name == "posix" else None)
            except OSError as exc:
                raise RunnerError(f"--camera-start {self.start_cmd!r} could not be started: {exc}") from None

    def stop(self) -> str:
        """Stop the camera; returns what happened, for the session's metadata."""
        if self.stop_cmd:
            done = subprocess.run(shlex.split(self.stop_cmd), check=False, timeout=60)
            outcome = f"stop command exited {done.returncode}"
        elif self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            outcome = "sent SIGINT"
        else:
            outcome = "nothing to stop"
        if self.process is not None:
            try:
                self.process.wait(timeout=self.grace_s)
            except subprocess.TimeoutExpired:
                self.process.terminate()
                outcome += "; terminated after the grace time"
        return outcome


class Camera(Protocol):
    """What brackets a recording: a user's command (:class:`CameraHook`) or the virtual rig's camera."""

    @property
    def active(self) -> bool: ...

    def start(self) -> None: ...

    def stop(self) -> str: ...

    def finish(self, folder: Path) -> dict: ...


def record_session(session: ProtocolSession, driver: Driver, out: Path, meta: dict, max_power_w: float,
                   period_s: float = 0.1, camera: Camera | None = None, lead_s: float = 2.0,
                   echo: Callable[[str], None] = print) -> Path:
    """Record one session: camera start, a rest resistance reading, the protocol's holds (framed by ``lead_s`` at 0 W
    when filmed: ``recording.protocol_start_in_log_s`` says where the protocol starts; the camera stops during the
    last one, so that the log covers the video), output off.

    Returns the completed session folder. On any failure the output is off, the partial folder keeps what was
    measured (``session.json`` says ``"complete": false``), and the exception propagates.
    """
    final = out / session.name
    if final.exists():
        raise RunnerError(f"{final} exists: recordings are never overwritten (choose another --out or --session)")
    partial = out / f".{session.name}.partial"
    if partial.exists():
        raise RunnerError(f"{partial} is left from an interrupted recording: move it away first")
    partial.mkdir(parents=True)
    log = PowerLog(partial / "runner-log.csv", partial / "power_log.csv", driver.now)
    filmed = camera is not None and camera.active
    # with a camera, the log runs from before the video starts until after it stops, at 0 W on both sides (the
    # contract wants the log to cover the video): lead_s for the camera's start-up, then the protocol, lead_s of
    # filmed relaxation, and lead_s more while the camera stops
    lead = [lead_s] if filmed and lead_s > 0 else []
    levels = [0.0] * len(lead) + list(session.schedule.levels) + [0.0] * 2 * len(lead)
    durations = lead + list(session.schedule.durations_s) + lead * 2
    holds = [Hold(k, float(p), float(d)) for k, (p, d) in enumerate(zip(levels, durations), 1)]
    info: dict[str, Any] = {"complete": False, "protocol_start_in_log_s": lead[0] if lead else 0.0}
    fields: dict = {}
    started = time.time()
    stopped = not filmed

    def stop_camera(_index: int | None = None) -> None:
        nonlocal stopped
        if stopped or camera is None or (_index is not None and _index != len(holds)):
            return
        stopped = True
        info["camera_stopped_at_log_s"] = round(driver.now() - log.t0, 4)
        try:
            info["camera"] = camera.stop()
        except Exception as exc:
            info["camera"] = f"stopping the camera failed: {type(exc).__name__}: {exc}"

    try:
        if camera is not None and filmed:
            camera.start()
            info["camera_started_at_log_s"] = round(driver.now() - log.t0, 4)
        execute(holds, driver, log, max_power_w, period_s, probe_first=True, on_step=stop_camera if lead else None)
        info["complete"] = True
    finally:
        # the output is off here (execute's own finally); nothing below may lose the record or mask why it stopped
        stop_camera()
        log.close()
        info["samples"] = log.samples
        info["wall_s"] = round(time.time() - started, 1)
        # when each protocol hold's command went out: the scoring reads the moves there, not at the nominal times
        info["hold_starts_in_log_s"] = [round(t, 4) for t in log.step_times[len(lead):len(lead) + len(
            session.schedule.levels)]]
        if camera is not None and filmed and info["complete"]:
            try:
                fields = camera.finish(partial)
            except Exception as exc:
                info["complete"] = False
                info["camera"] = f"the camera's video could not be written: {type(exc).__name__}: {exc}"
        _write_metadata(partial, session, meta, info, fields)
    if not info["complete"]:
        raise RunnerError(f"{partial}: {info['camera']} (the recording is kept there)")
    partial.rename(final)
    echo(f"record: {final}: {log.samples} power-log rows over {session.schedule.total_s:g} s")
    return final


def _write_metadata(folder: Path, session: ProtocolSession, meta: dict, info: dict, camera: dict) -> None:
    """``session.json`` with everything the runner knows; the camera's fields, where the camera did not give them,
    are listed in ``fill_in``."""
    body = {"schema_version": 1, "session": session.name, "material": meta["material"], "load_g": meta["load_g"],
            "source": "rig", "power_log": "power_log.csv", "video_start_in_log_s": "auto",
            "contraction": meta.get("contraction", "up"), "protocol": session.protocol,
            "recording": {**info, "driver": meta.get("driver"), "instrument": meta.get("instrument"),
                          "period_s": meta.get("period_s"), "max_power_w": meta.get("max_power_w")},
            **camera, "fill_in": [f for f in CAMERA_FIELDS if f not in camera]}
    if not body["fill_in"]:
        del body["fill_in"]
    tmp = folder / "session.json.tmp"
    tmp.write_text(json.dumps(body, indent=2) + "\n")
    tmp.replace(folder / "session.json")
