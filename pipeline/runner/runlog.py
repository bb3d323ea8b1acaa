"""The run log: every command and measurement, one CSV row each, flushed as it happens."""

from __future__ import annotations

import csv
import datetime as _dt
from collections.abc import Callable
from pathlib import Path
from typing import Any


class RunLog:
    """Every command and measurement, one CSV row each, flushed as it happens (a crash keeps the record)."""

    COLUMNS = ("t_s", "utc", "event", "step", "detail", "power_set_w", "voltage_v", "current_a", "power_w",
               "displacement_mm", "resistance_ohm")

    def __init__(self, path: str | Path | None, clock: Callable[[], float]) -> None:
        self.clock, self.t0 = clock, clock()
        self.rows: list[dict] = []
        self._fh = None
        if path is not None:
            self.path = Path(path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", newline="")
            self._writer = csv.DictWriter(self._fh, self.COLUMNS)
            self._writer.writeheader()

    def __call__(self, event: str, detail: str = "", /, **values: Any) -> None:
        utc = _dt.datetime.now(_dt.timezone.utc)  # noqa: UP017 (datetime.UTC is 3.11: the bundle runs on 3.9)
        row = {"t_s": round(self.clock() - self.t0, 4), "utc": utc.isoformat(), "event": event, "detail": detail,
               **values}
        self.rows.append(row)
        if self._fh:
            self._writer.writerow(row)
            self._fh.flush()

    def close(self) -> None:
        if self._fh:
            self._fh.close()
            self._fh = None


