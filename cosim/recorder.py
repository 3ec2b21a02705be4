"""Observers: they only record what the execution hands them, one row per output point.

* :class:`CsvRecorder` streams rows to a CSV file (``time`` then ``instance.variable`` columns),
  buffering a bounded number of rows and flushing them to disk, so memory stays flat however
  long the run and a run that fails halfway keeps every row written before the failure.
* :class:`MemoryRecorder` keeps the rows as numpy arrays for :class:`cosim.execution.Result`.
"""
from __future__ import annotations

import time as _time
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np


class Observer:
    """Called with the column names once, then with each row (time first), then closed.

    An observer with ``wants_all = True`` sees every output, whatever ``record`` selects. One with
    ``copies_row = True`` copies what it needs of the row during :meth:`observe` (so it may be
    handed the master's own array, which changes after the call); the others get a fresh array.
    """

    wants_all = False
    copies_row = False

    def start(self, columns: Sequence[str]) -> None:
        pass

    def observe(self, t: float, row: np.ndarray) -> None:
        pass

    def close(self) -> None:
        pass


class CsvRecorder(Observer):
    """Stream rows to ``path``; flush every ``flush_rows`` rows or ``flush_seconds`` of wall time."""

    copies_row = True  # formatted at once

    def __init__(self, path: Path | str, flush_rows: int = 500, flush_seconds: float = 1.0):
        self.path = Path(path)
        self.flush_rows = flush_rows
        self.flush_seconds = flush_seconds
        self._file = None
        self._buf: List[str] = []
        self._last = 0.0
        self.rows = 0

    def start(self, columns):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", encoding="utf-8", newline="")
        self._file.write(",".join(["time", *columns]) + "\n")
        self._file.flush()
        self._last = _time.monotonic()

    def observe(self, t, row):
        self._buf.append(repr(t) + "," + ",".join(map(repr, row.tolist())) + "\n")
        self.rows += 1
        if len(self._buf) >= self.flush_rows or _time.monotonic() - self._last > self.flush_seconds:
            self.flush()

    def flush(self):
        if self._file is not None and self._buf:
            self._file.write("".join(self._buf))
            self._file.flush()
            self._buf.clear()
        self._last = _time.monotonic()

    def close(self):
        if self._file is not None:
            self.flush()
            self._file.close()
            self._file = None


class MemoryRecorder(Observer):
    """Keep the rows in chunks of numpy arrays; :meth:`arrays` joins them."""

    copies_row = True  # written into the chunk at once

    def __init__(self, chunk: int = 4096):
        self.chunk = chunk
        self.columns: List[str] = []
        self._chunks: List[np.ndarray] = []
        self._cur: Optional[np.ndarray] = None
        self._times: List[float] = []
        self._n = 0

    def start(self, columns):
        self.columns = list(columns)
        self._cur = np.empty((self.chunk, len(columns) + 1))
        self._times: List[float] = []
        self._n = 0

    def observe(self, t, row):
        if self._n == self.chunk:
            self._close_chunk()
            self._chunks.append(self._cur)
            self._cur = np.empty_like(self._cur)
            self._n = 0
        self._times.append(t)  # the time column is written once per chunk
        self._cur[self._n, 1:] = row
        self._n += 1

    def _close_chunk(self):
        self._cur[self._n - len(self._times):self._n, 0] = self._times  # the rows since the last write
        self._times = []

    def arrays(self) -> np.ndarray:
        if self._cur is not None and self._times:
            self._close_chunk()
        parts = self._chunks + ([self._cur[: self._n]] if self._cur is not None else [])
        return np.concatenate(parts) if parts else np.zeros((0, len(self.columns) + 1))


def read_csv(path: Path | str):
    """(columns, data) of a recorded CSV (``data[:, 0]`` is time)."""
    path = Path(path)
    with open(path, encoding="utf-8") as f:
        columns = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return columns, data
