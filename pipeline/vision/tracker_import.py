"""Import of data tables exported from the Tracker video-analysis program (physlets.org/tracker).

Accepted forms (what Tracker's "Export > Data" writes, and what people save by copying its table):

- tab-, comma- or semicolon-separated text, UTF-8, ``\\n`` or ``\\r\\n`` line ends; plain or scientific notation
  (``3.333333333E-2``, Tracker's unformatted export), with a decimal point or, as Tracker and spreadsheets write
  numbers in locales that use one, a decimal comma (``3,333333333E-2``) when the cells are separated by tabs or
  semicolons (or quoted): the file's mark is read from its data, and a file mixing both is refused;
- optional lines before the header naming the track, as Tracker writes it (``mass_A``: spaces become ``_``) or
  as typed (``point mass B``): text lines with no number, skipped;
- a header row with a time column and the position column, plain (``t``, ``y``) or subscripted by the track's name,
  as Tracker writes it for a named track or a table of several tracks (``t_{A}``, ``y_{mass A}``); the position is
  ``tracker_axis`` (``x`` or ``y``, default ``y``) in ``session.json``. A header holding several tracks needs
  ``tracker_columns`` (``{"t": "t_{A}", "position": "y_{A}"}``: header cells, as written) to say which one;
  ``tracker_columns`` may also name any other pair of columns. Further columns (``v_{y}``, ``a_{y}``, ``step``…)
  are ignored;
- trailing delimiters (empty header cells and empty trailing cells), and rows whose time and position are both
  empty (a line of delimiters, or the padding of a track shorter than the table), which are skipped;
- times in seconds, increasing, not necessarily uniform (jittered times that round two rows to one frame keep both
  rows, counted by :func:`duplicate_frames`); lengths in the unit Tracker was calibrated in (``tracker_units`` in
  ``session.json``: ``mm``, ``cm``, ``m`` or ``in``; default ``mm``);
- empty position cells where the track was not marked (those frames become ``lost``).

Tracker's world frame has y pointing up; ``tracker_sign`` (default +1) says whether the coordinate grows with
contraction. Anything else is rejected with an error naming the file and what was expected.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.contract import ContractError

UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
AXES = ("x", "y")
DELIMITERS = "\t,;"
COLUMNS_EXAMPLE = '{"t": "t_{A}", "position": "y_{A}"}'
EXPECTED = ("expected a Tracker data export: optional track-name lines, a header row with 't' and the "
            "position column (or 't_{track}', 'y_{track}'), then one row of numbers per frame, separated by tabs, "
            "commas or semicolons")
_SUBSCRIPTED = re.compile(r"^(?P<quantity>.*?)_\{(?P<track>[^{}]*)\}$")


class TrackerFormatError(ContractError):
    """A file is not a Tracker data export of an accepted form (a session's measurement breaks the contract)."""


def _is_number(text: str, decimal: str = ".") -> bool:
    try:
        return math.isfinite(_number(text, decimal))
    except ValueError:
        return False


def _number(text: str, decimal: str) -> float:
    """A cell's number, read with the file's decimal mark (``,``: ``'3,5E-2'`` → 0.035; a ``.`` is then refused, as
    ``float`` refuses a ``,`` otherwise, so a cell never parses under both readings)."""
    if decimal == ",":
        if "." in text:
            raise ValueError(text)
        text = text.replace(",", ".", 1)
    return float(text)


_DECIMAL_COMMA = re.compile(r"^[+-]?\d*,\d+([eE][+-]?\d+)?$")
_DECIMAL_POINT = re.compile(r"^[+-]?\d*\.\d+([eE][+-]?\d+)?$")


def _decimal_mark(path: Path, rows: list[tuple[int, list[str]]]) -> str:
    """The data's decimal mark: ``,`` when its cells hold numbers written with a decimal comma, else ``.``. A file
    holding both forms is refused (which reading is meant would be a guess), naming a line of each."""
    comma = next((number for number, cells in rows if any(_DECIMAL_COMMA.match(c) for c in cells)), None)
    if comma is None:
        return "."
    point = next((number for number, cells in rows if any(_DECIMAL_POINT.match(c) for c in cells)), None)
    if point is not None:
        raise TrackerFormatError(f"{path}: numbers with a decimal comma (line {comma}) and with a decimal point "
                                 f"(line {point}) in one file; export the table again with one number format")
    return ","


def split_column_name(name: str) -> tuple[str, str | None]:
    """A header cell's quantity and track: ``'y_{mass A}'`` → ``('y', 'mass A')``, ``'y'`` → ``('y', None)``.

    Only the last subscript names the track, so Tracker's own component subscripts stay in the quantity
    (``'v_{y}_{A}'`` → ``('v_{y}', 'A')``; ``'v_{y}'`` → ``('v', 'y')``, which is neither a time nor a position).
    """
    match = _SUBSCRIPTED.match(name)
    return (match["quantity"], match["track"]) if match else (name, None)


def parse_tracker_columns(path: Path, value: object) -> tuple[str, str] | None:
    """``session.json``'s ``tracker_columns`` as ``(time column, position column)``; None when not given."""
    if value is None:
        return None
    if (isinstance(value, dict) and set(value) == {"t", "position"}
            and all(isinstance(v, str) and v.strip() for v in value.values())):
        return value["t"].strip(), value["position"].strip()
    raise TrackerFormatError(f"{path}: session.json's tracker_columns = {value!r}; expected "
                             f"{COLUMNS_EXAMPLE}: the time and position columns' names as the header writes them")


def _numbered_lines(path: Path) -> list[tuple[int, str]]:
    """The file's non-blank lines with their 1-based line numbers (for messages), CRLF or LF alike."""
    if not path.is_file():
        raise TrackerFormatError(f"{path}: missing Tracker export")
    try:
        text = path.read_text(encoding="utf-8-sig")  # Tracker writes UTF-8; a spreadsheet may add a BOM
    except UnicodeDecodeError as exc:
        raise TrackerFormatError(f"{path}: not a text file ({exc}); {EXPECTED}") from exc
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise TrackerFormatError(f"{path}: the file is empty; {EXPECTED}")
    return lines


def _cells(line: str, delimiter: str) -> list[str]:
    return [cell.strip() for cell in next(csv.reader([line], delimiter=delimiter))]


def _is_time_column(cell: str, time_name: str | None) -> bool:
    return cell == time_name if time_name is not None else split_column_name(cell)[0] == "t"


def _find_header(path: Path, lines: list[tuple[int, str]], time_name: str | None) -> tuple[int, str, list[str]]:
    """The position in ``lines`` of the header row (the first naming a time column), its delimiter and cells.

    Text lines before it are the track's name (one per track in some exports) and are skipped; a row holding a
    number before any header means the header is missing.
    """
    data_line = None
    for index, (number, line) in enumerate(lines):
        # the delimiter is the one the line uses most (csv.Sniffer is thrown off by the track-name line)
        delimiter = max(DELIMITERS, key=line.count)
        cells = _cells(line, delimiter)
        if any(_is_time_column(cell, time_name) for cell in cells):
            return index, delimiter, cells
        if any(_is_number(cell) or _is_number(cell, ",") for cell in cells):
            data_line = f"before the data (line {number}: {line.strip()!r})"
            break
    wanted = f"[{time_name!r}] (named by session.json's tracker_columns)" if time_name else "['t'] (or 't_{track}')"
    raise TrackerFormatError(f"{path}: no column {wanted} in a header row {data_line or 'anywhere in the file'}; "
                             f"{EXPECTED}")


def _column_index(path: Path, header: list[str], name: str, chosen: bool) -> int:
    """Where the header cell ``name`` is; a missing or repeated name is refused (the choice would be a guess)."""
    count = header.count(name)
    if count != 1:
        found = "no column" if count == 0 else f"{count} columns"
        source = " (named by session.json's tracker_columns)" if chosen else ""
        raise TrackerFormatError(f"{path}: {found} [{name!r}] in the header {[h for h in header if h]}{source}; "
                                 f"{EXPECTED}")
    return header.index(name)


def _track_order(track: str | None) -> tuple[bool, str]:
    """Sort key for tracks: the unnamed one first, then by name."""
    return track is not None, track or ""


def _pick_columns(path: Path, header: list[str], axis: str) -> tuple[str, str]:
    """The time and position columns of the header's only track (``t``/``axis``, or ``t_{X}``/``axis_{X}``)."""
    parts = {name: split_column_name(name) for name in header if name}
    times = {track: name for name, (quantity, track) in parts.items() if quantity == "t"}
    positions = {track: name for name, (quantity, track) in parts.items() if quantity == axis}
    if not positions:
        raise TrackerFormatError(f"{path}: no column [{axis!r}] in the header {list(parts)} (the position, "
                                 f"tracker_axis: '{axis}' or '{axis}_{{track}}'); {EXPECTED}")
    # a plain 't' shared by subscripted positions is not a track of its own
    tracks = set(positions) | {track for track in times if track is not None}
    if len(tracks) > 1:
        listed = "; ".join(
            f"{'(unnamed)' if track is None else repr(track)}: "
            f"{', '.join(n for n in (times.get(track), positions.get(track)) if n)}"
            for track in sorted(tracks, key=_track_order))
        first = min(positions, key=_track_order)
        example = json.dumps({"t": times.get(first) or times.get(None, "t"), "position": positions[first]})
        raise TrackerFormatError(f"{path}: the header holds several tracks ({listed}); say which to import with "
                                 f"session.json's tracker_columns, e.g. {example}")
    (track,) = positions
    # _find_header saw a time column: with a single track it is this track's or a plain 't' shared by all
    return times.get(track) or times[None], positions[track]


def read_tracker_table(path: Path, axis: str = "y", columns: tuple[str, str] | None = None) -> pd.DataFrame:
    """Read the time and position columns of a Tracker export as floats: columns ``t`` and ``position``.

    ``columns`` names the (time, position) header cells to read; by default the header's only track's ``t`` and
    ``axis``. Position cells may be empty (NaN); rows with both cells empty are skipped.
    """
    lines = _numbered_lines(path)
    start, delimiter, header = _find_header(path, lines, columns[0] if columns else None)
    t_name, p_name = columns if columns else _pick_columns(path, header, axis)
    ti, pi = (_column_index(path, header, name, columns is not None) for name in (t_name, p_name))
    rows = [(number, _cells(line, delimiter)) for number, line in lines[start + 1:]]
    width = max((i + 1 for i, cell in enumerate(header) if cell), default=0)
    for number, cells in rows:
        if any(cells[width:]):
            # a row wider than its header: most likely numbers written with a decimal comma in a comma-separated
            # file, which split every number in two; reading it would shift the columns silently
            hint = " (numbers with a decimal comma in a comma-separated file? export with tabs or semicolons)" \
                if delimiter == "," else ""
            raise TrackerFormatError(f"{path}: line {number} has {len(cells)} cells, more than the header's {width}"
                                     f"{hint}; {EXPECTED}")
    decimal = _decimal_mark(path, rows)
    numbers, times, values = [], [], []
    for number, cells in rows:
        t_cell, p_cell = (cells[i] if i < len(cells) else "" for i in (ti, pi))
        if not t_cell and not p_cell:
            continue  # a line of delimiters, or a row where this track has ended and another goes on
        if not _is_number(t_cell, decimal):
            raise TrackerFormatError(f"{path}: line {number}: {t_name} = {t_cell!r} is not a number; {EXPECTED}")
        if p_cell and not _is_number(p_cell, decimal):
            raise TrackerFormatError(f"{path}: line {number}: {p_name} = {p_cell!r} is not a number; {EXPECTED}")
        numbers.append(number)
        times.append(_number(t_cell, decimal))
        values.append(_number(p_cell, decimal) if p_cell else math.nan)
    if len(times) < 2:
        raise TrackerFormatError(f"{path}: needs at least two rows of data, has {len(times)}")
    if all(math.isnan(v) for v in values):
        raise TrackerFormatError(f"{path}: column {p_name!r} holds no values")
    t = np.asarray(times)
    steps = np.diff(t)
    if np.any(steps <= 0):
        row = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise TrackerFormatError(f"{path}: times must increase; line {numbers[row]} has {t_name} = {t[row]} after "
                                 f"{t[row - 1]}")
    return pd.DataFrame({"t": t, "position": np.asarray(values)})


def duplicate_frames(track: pd.DataFrame) -> int:
    """Rows of an imported track whose frame index repeats the previous row's (times jittered around a frame).

    Times increase strictly, so such rows are neighbours and each is counted once beyond the first of its frame.
    """
    return int(np.count_nonzero(np.diff(track["frame"].to_numpy()) == 0))


def tracker_to_track(path: Path, fps: float, units: str = "mm", axis: str = "y", sign: float = 1.0,
                     columns: object = None) -> pd.DataFrame:
    """A Tracker export as a track table (same schema as video tracking; pixel columns are NaN).

    ``units``, ``axis``, ``sign`` and ``columns`` are session.json's ``tracker_units``, ``tracker_axis``,
    ``tracker_sign`` and ``tracker_columns`` (validated here, so the messages name the export).
    """
    if units not in UNIT_TO_MM:
        raise TrackerFormatError(f"{path}: tracker_units = {units!r}; expected one of {sorted(UNIT_TO_MM)}")
    if axis not in AXES:
        raise TrackerFormatError(f"{path}: tracker_axis = {axis!r}; expected one of {list(AXES)}")
    chosen = parse_tracker_columns(path, columns)
    table = read_tracker_table(path, axis, chosen)
    position_mm = table["position"].to_numpy() * UNIT_TO_MM[units] * sign
    first = position_mm[np.isfinite(position_mm)]  # not empty: read_tracker_table refuses a column of blanks
    lost = ~np.isfinite(position_mm)
    t = table["t"].to_numpy()
    # Jittered times can round two rows to one frame. Both rows are kept, each with its own t_s (the clock the
    # resample stage interpolates on), and frame stays round(t * fps): dropping a row would lose a measurement and
    # moving it to a neighbouring frame would invent one, while the TRACK_COLUMNS schema holds either way. The
    # repeats are counted by duplicate_frames for the track stage's metrics.
    return pd.DataFrame({
        "frame": np.rint(t * fps).astype(np.int64),
        "t_s": t,
        "x_px": np.full(len(table), np.nan), "y_px": np.full(len(table), np.nan),
        "displacement_mm": position_mm - first[0],
        "score": np.where(lost, np.nan, 1.0),
        "flag": np.where(lost, "lost", "ok"),
    })
