"""Observers: they only record what the execution hands them, one row per output point.

* :class:`CsvRecorder` streams rows to a CSV file (``time`` then ``instance.variable`` columns),
  buffering a bounded number of rows and flushing them to disk, so memory stays flat however
  long the run and a run that fails halfway keeps every row written before the failure. Where the
  process may use more than one CPU, the rows go as binary doubles through a pipe to a writer
  process that formats them (the same text: ``repr`` of each float), so the run does not wait for
  the formatting (~26 us per row of the default columns, a quarter of a 10 ms step).
* :class:`MemoryRecorder` keeps the rows as numpy arrays for :class:`cosim.execution.Result`.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time as _time
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np

from cosim.errors import CosimError

#: The writer process of :class:`CsvRecorder`: rows of ``n`` doubles on stdin, appended to the file
#: as text, each block flushed when it arrives. It ignores Ctrl-C: the master sends what it has
#: and closes the pipe, and the writer ends when the pipe does.
_WRITER = r"""
import signal, sys
from array import array
signal.signal(signal.SIGINT, signal.SIG_IGN)
path, n = sys.argv[1], int(sys.argv[2])
size = 8 * n
src = sys.stdin.buffer
rest = b""
with open(path, "a", encoding="utf-8", newline="") as f:
    while True:
        data = src.read1(1 << 20)
        if not data:
            break
        data = rest + data
        k = len(data) - len(data) % size
        rest = data[k:]
        v = array("d", data[:k]).tolist()
        f.write("".join([",".join(map(repr, v[i:i + n])) + "\n" for i in range(0, len(v), n)]))
        f.flush()
sys.exit(3 if rest else 0)
"""


def _grow_pipe(fd: int, size: int = 1 << 20) -> None:
    """Make the pipe ``fd`` hold ``size`` bytes where the system allows it (Linux)."""
    try:
        import fcntl
        if hasattr(fcntl, "F_SETPIPE_SZ"):
            fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, size)
    except (ImportError, OSError):
        pass


def _python_executable() -> bool:
    """Whether ``sys.executable`` is a Python interpreter (an application embedding Python may set it
    to itself)."""
    return os.path.basename(sys.executable or "").lower().startswith(("python", "pypy"))


def _several_cpus() -> bool:
    try:
        return len(os.sched_getaffinity(0)) > 1
    except AttributeError:  # not on Linux
        return (os.cpu_count() or 1) > 1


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


#: rows from which :class:`CsvRecorder` formats in a writer process by default
BACKGROUND_MIN_ROWS = 2000


class CsvRecorder(Observer):
    """Stream rows to ``path``; flush every ``flush_rows`` rows (to a writer process: blocks of at
    most 16 KiB) or ``flush_seconds`` of wall time.

    ``background``: format the rows in a writer process (True), in this one (False), or the first
    where this process may use several CPUs and the run is expected to have ``BACKGROUND_MIN_ROWS``
    rows or more (None; ``expected_rows``, when known: the writer's start, ~50 ms, pays for itself
    from a few thousand rows). The file's text is the same either way; after
    :meth:`close` it holds every row observed, also when the run failed halfway. A writer that fails
    (a full disk, say) is reported as a :class:`CosimError` naming the file.
    """

    copies_row = True  # formatted, or copied into the block for the writer, at once

    def __init__(self, path: Path | str, flush_rows: int = 500, flush_seconds: float = 1.0,
                 background: Optional[bool] = None, expected_rows: Optional[int] = None):
        self.path = Path(path)
        self.flush_rows = flush_rows
        self.flush_seconds = flush_seconds
        if background is None:
            background = ((expected_rows is None or expected_rows >= BACKGROUND_MIN_ROWS)
                          and _several_cpus() and _python_executable())
        self.background = background
        self._file = None
        self._buf: List[str] = []
        self._last = 0.0
        self.rows = 0
        self._proc = None
        self._err = None  # the writer's stderr
        self._block: Optional[np.ndarray] = None
        self._n = 0

    def start(self, columns):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w", encoding="utf-8", newline="") as f:  # errors here, at once
            f.write(",".join(["time", *columns]) + "\n")
        if self.background:
            try:
                self._err = tempfile.TemporaryFile()
                self._proc = subprocess.Popen([sys.executable, "-I", "-c", _WRITER, str(self.path),
                                               str(len(columns) + 1)],
                                              stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._err)
                # blocks of at most 16 KiB, and where it can be set a 1 MiB pipe: a write then never
                # waits for the writer to format what it sent before (with 500-row blocks, 144 KiB for
                # the default columns, through Linux's 64 KiB pipe, the run waited ~10 ms per block)
                _grow_pipe(self._proc.stdin.fileno())
                self._block = np.empty((max(1, min(self.flush_rows, 2048 // (len(columns) + 1))),
                                        len(columns) + 1))
                self._n = 0
            except OSError:  # no writer process here: format in this one
                self._proc = None
                if self._err is not None:
                    self._err.close()
        if self._proc is None:
            self._file = open(self.path, "a", encoding="utf-8", newline="")
        self._last = _time.monotonic()

    def observe(self, t, row):
        self.rows += 1
        if self._proc is not None:
            b, i = self._block, self._n
            b[i, 0] = t
            b[i, 1:] = row
            self._n = i + 1
            if self._n == len(b) or _time.monotonic() - self._last > self.flush_seconds:
                self.flush()
            return
        self._buf.append(repr(t) + "," + ",".join(map(repr, row.tolist())) + "\n")
        if len(self._buf) >= self.flush_rows or _time.monotonic() - self._last > self.flush_seconds:
            self.flush()

    def flush(self):
        if self._proc is not None:
            if self._n:
                data, self._n = self._block[:self._n].tobytes(), 0
                try:
                    self._proc.stdin.write(data)
                    self._proc.stdin.flush()
                except OSError:
                    self._writer_failed()
        elif self._file is not None and self._buf:
            try:
                self._file.write("".join(self._buf))
                self._file.flush()
            except OSError as e:
                raise CosimError(f"CSV file {self.path} cannot be written ({e})") from None
            self._buf.clear()
        self._last = _time.monotonic()

    def close(self):
        if self._proc is not None:
            self.flush()
            proc, self._proc = self._proc, None
            try:
                proc.stdin.close()
            except OSError:
                pass
            if proc.wait() != 0:
                self._writer_failed(proc)
            self._err.close()
        if self._file is not None:
            try:
                self.flush()
            finally:
                self._file.close()
                self._file = None

    def _writer_failed(self, proc=None):
        """End the writer and raise the error, with the last line it wrote to stderr."""
        proc, self._proc = proc or self._proc, None
        try:
            proc.stdin.close()
        except OSError:
            pass
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        self._err.seek(0)
        lines = self._err.read().decode(errors="replace").strip().splitlines()
        self._err.close()
        why = lines[-1] if lines else f"exit status {proc.returncode}"
        raise CosimError(f"CSV file {self.path}: the writer process failed ({why}); the file holds the rows "
                         "it had written")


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
