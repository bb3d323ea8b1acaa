"""Import of data tables exported from the Tracker video-analysis program (physlets.org/tracker).

Accepted forms (what Tracker's "Export > Data" writes, and what people save by copying its table):

- tab- or comma-separated text (also semicolon); decimal point ``.``;
- an optional first line naming the track (e.g. ``mass A``), i.e. a line with one field that is not a number;
- a header row with ``t`` and at least the position column the session names (``x`` or ``y``); further
  columns (``v_y``, ``a_y``, ``step``…) are ignored;
- times in seconds, not necessarily uniform; lengths in the unit Tracker was calibrated in
  (``tracker_units`` in ``session.json``: ``mm``, ``cm``, ``m`` or ``in``; default ``mm``);
- empty position cells where the track was not marked (those frames become ``lost``).

Tracker's world frame has y pointing up; ``tracker_sign`` (default +1) says whether the coordinate grows with
contraction. Anything else is rejected with an error naming the file and what was expected.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.contract import ContractError

UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
EXPECTED = ("expected a Tracker data export: an optional track-name line, a header row with 't' and the "
            "position column, then one row of numbers per frame, separated by tabs, commas or semicolons")


class TrackerFormatError(ContractError):
    """A file is not a Tracker data export of an accepted form (a session's measurement breaks the contract)."""


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def read_tracker_table(path: Path, axis: str = "y") -> pd.DataFrame:
    """Read the ``t`` and ``axis`` columns of a Tracker export as floats (NaN where a cell is empty)."""
    if not path.is_file():
        raise TrackerFormatError(f"{path}: missing Tracker export")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TrackerFormatError(f"{path}: not a text file ({exc}); {EXPECTED}") from exc
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise TrackerFormatError(f"{path}: the file is empty; {EXPECTED}")
    # The delimiter is the one the header row uses most (csv.Sniffer is thrown off by the track-name line).
    header_line = lines[1] if len(lines) > 1 and not any(d in lines[0] for d in "\t,;") else lines[0]
    delimiter = max("\t,;", key=header_line.count)
    rows = list(csv.reader(io.StringIO("\n".join(lines)), delimiter=delimiter))
    if len(rows[0]) == 1 and len(rows) > 1 and not _is_number(rows[0][0]):
        rows = rows[1:]  # the track's name
    header = [h.strip() for h in rows[0]]
    missing = [c for c in ("t", axis) if c not in header]
    if missing:
        raise TrackerFormatError(f"{path}: no column {missing} in the header {header}; {EXPECTED}")
    ti, ai = header.index("t"), header.index(axis)
    times, values = [], []
    for number, row in enumerate(rows[1:], start=2):
        cells = [c.strip() for c in row] + [""] * (len(header) - len(row))
        t_cell, a_cell = cells[ti], cells[ai]
        if not _is_number(t_cell):
            raise TrackerFormatError(f"{path}: line {number}: t = {t_cell!r} is not a number; {EXPECTED}")
        if a_cell and not _is_number(a_cell):
            raise TrackerFormatError(f"{path}: line {number}: {axis} = {a_cell!r} is not a number; {EXPECTED}")
        times.append(float(t_cell))
        values.append(float(a_cell) if a_cell else math.nan)
    if len(times) < 2:
        raise TrackerFormatError(f"{path}: needs at least two rows of data, has {len(times)}")
    t = np.asarray(times)
    if np.any(np.diff(t) <= 0):
        line = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 3
        raise TrackerFormatError(f"{path}: times must increase; line {line} has t = {t[line - 2]} after "
                                 f"{t[line - 3]}")
    return pd.DataFrame({"t": t, axis: np.asarray(values)})


def tracker_to_track(path: Path, fps: float, units: str = "mm", axis: str = "y", sign: float = 1.0) -> pd.DataFrame:
    """A Tracker export as a track table (same schema as video tracking; pixel columns are NaN)."""
    if units not in UNIT_TO_MM:
        raise TrackerFormatError(f"{path}: tracker_units = {units!r}; expected one of {sorted(UNIT_TO_MM)}")
    table = read_tracker_table(path, axis)
    position_mm = table[axis].to_numpy() * UNIT_TO_MM[units] * sign
    first = position_mm[np.isfinite(position_mm)]
    if first.size == 0:
        raise TrackerFormatError(f"{path}: column '{axis}' holds no values")
    lost = ~np.isfinite(position_mm)
    return pd.DataFrame({
        "frame": np.rint(table["t"].to_numpy() * fps).astype(np.int64),
        "t_s": table["t"].to_numpy(),
        "x_px": np.full(len(table), np.nan), "y_px": np.full(len(table), np.nan),
        "displacement_mm": position_mm - first[0],
        "score": np.where(lost, np.nan, 1.0),
        "flag": np.where(lost, "lost", "ok"),
    })
