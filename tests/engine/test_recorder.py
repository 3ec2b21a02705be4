"""The CSV recorder: the writer process writes the same text as formatting in process, keeps every
row when the run fails, and a failing writer or recorder is a clear error, not a silent loss."""
import os
import signal
import time

import numpy as np
import pytest

import cosim
from cosim import execution
from cosim.errors import CosimError
from cosim.recorder import CsvRecorder, Observer, read_csv
from mock_fmus.build import build_mocks, write_system

COLUMNS = [f"m.y{i}" for i in range(7)]


def _rows(n=1500):
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(n, len(COLUMNS))) * np.logspace(-300, 300, len(COLUMNS))
    rows[3, 1], rows[4, 2], rows[5, 3], rows[6, 4] = np.inf, np.nan, -0.0, 5e-324  # repr's edge cases
    rows[7, 5], rows[8, 6] = -np.inf, 1.7976931348623157e308
    return rows


def _record(path, background, rows, flush_rows=100):
    r = CsvRecorder(path, flush_rows=flush_rows, background=background)
    r.start(COLUMNS)
    for i, row in enumerate(rows):
        r.observe(i * 0.001, row)
    r.close()
    return r


def test_writer_process_writes_the_text_of_the_in_process_formatting(tmp_path):
    rows = _rows()
    a = _record(tmp_path / "here.csv", False, rows)
    b = _record(tmp_path / "writer.csv", True, rows)
    assert a.rows == b.rows == len(rows)
    assert (tmp_path / "writer.csv").read_bytes() == (tmp_path / "here.csv").read_bytes()
    cols, data = read_csv(tmp_path / "writer.csv")
    assert cols == ["time", *COLUMNS]
    assert np.array_equal(data[:, 1:], rows, equal_nan=True)  # repr round-trips every double
    assert list(data[:, 0]) == [i * 0.001 for i in range(len(rows))]


def test_rows_before_close_reach_the_file_in_blocks(tmp_path):
    path = tmp_path / "w.csv"
    r = CsvRecorder(path, flush_rows=50, background=True)
    r.start(COLUMNS)
    for i, row in enumerate(_rows(120)):
        r.observe(float(i), row)
    deadline = time.monotonic() + 30.0
    while len(path.read_text().splitlines()) < 1 + 100 and time.monotonic() < deadline:
        time.sleep(0.02)  # two full blocks were sent; the writer appends them as they arrive
    assert len(path.read_text().splitlines()) == 1 + 100
    r.close()
    assert len(path.read_text().splitlines()) == 1 + 120


def test_a_writer_that_dies_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / "k.csv"
    r = CsvRecorder(path, flush_rows=10, background=True)
    r.start(COLUMNS)
    rows = _rows(200)
    with pytest.raises(CosimError, match=r"CSV file .*k\.csv: the writer process failed"):
        for i, row in enumerate(rows):
            r.observe(float(i), row)
            if i == 50:
                os.kill(r._proc.pid, signal.SIGKILL)
                r._proc.wait()
        r.close()
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(["time", *COLUMNS])  # what it had written stays


@pytest.fixture(scope="module")
def mocks(tmp_path_factory):
    return build_mocks(tmp_path_factory.mktemp("mock_fmus_rec"))


@pytest.mark.parametrize("background", [False, True])
def test_run_that_fails_halfway_keeps_its_rows(mocks, tmp_path, monkeypatch, background):
    # MockNan's output becomes non-finite at t = 0.5 s: the rows up to then are in the CSV
    made = []

    class Forced(CsvRecorder):
        def __init__(self, path, background=None, **kw):
            super().__init__(path, background=forced, **kw)
            made.append(self)

        def start(self, columns):
            super().start(columns)
            assert (self._proc is not None) == forced  # the writer process runs (or not) as asked

    forced = background
    monkeypatch.setattr(execution, "CsvRecorder", Forced)
    ssd = write_system(tmp_path / "nan.ssd", {"n": mocks / "MockNan.fmu"}, [], [], stop=1.0, step=0.1)
    out = tmp_path / "n.csv"
    with pytest.raises(CosimError, match="non-finite"):
        cosim.run(ssd, out=out)
    _, data = read_csv(out)
    assert len(made) == 1
    assert list(data[:, 0]) == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert np.all(data[:, 1] == 1.0)


class _FailsOnClose(Observer):
    def close(self):
        raise OSError("disk full")


def test_an_observer_that_fails_at_close_fails_the_run(mocks, tmp_path):
    ssd = write_system(tmp_path / "loop.ssd",
                       {"integ": mocks / "MockIntegrator.fmu", "gain": mocks / "MockGain.fmu"},
                       ["integ.x -> gain.u", "gain.y -> integ.u"], [("gain", "k", -2.0, "Real")],
                       stop=1.0, step=0.1)
    out = tmp_path / "r.csv"
    with pytest.raises(CosimError, match="recording the result failed: disk full"):
        cosim.run(ssd, out=out, observers=[_FailsOnClose()])
    assert len(read_csv(out)[1]) == 11  # the CSV was closed all the same


def test_writer_process_policy_in_one_place(monkeypatch, tmp_path):
    from cosim import recorder
    monkeypatch.setattr(recorder, "_several_cpus", lambda: True)
    monkeypatch.setattr(recorder, "_python_executable", lambda: True)
    n = recorder.BACKGROUND_MIN_ROWS
    assert CsvRecorder(tmp_path / "a.csv", expected_rows=n - 1).background is False
    assert CsvRecorder(tmp_path / "a.csv", expected_rows=n).background is True
    assert CsvRecorder(tmp_path / "a.csv").background is True  # rows unknown: the CPUs decide
    assert CsvRecorder(tmp_path / "a.csv", expected_rows=10, background=True).background is True
    monkeypatch.setattr(recorder, "_several_cpus", lambda: False)
    assert CsvRecorder(tmp_path / "a.csv", expected_rows=10 * n).background is False


def test_run_tells_the_recorder_its_row_count(mocks, tmp_path, monkeypatch):
    seen = []

    class Spy(CsvRecorder):
        def __init__(self, path, **kw):
            seen.append(kw.get("expected_rows"))
            super().__init__(path, **kw)

    monkeypatch.setattr(execution, "CsvRecorder", Spy)
    ssd = write_system(tmp_path / "loop.ssd",
                       {"integ": mocks / "MockIntegrator.fmu", "gain": mocks / "MockGain.fmu"},
                       ["integ.x -> gain.u", "gain.y -> integ.u"], [("gain", "k", -2.0, "Real")],
                       stop=1.0, step=0.1)
    cosim.run(ssd, out=tmp_path / "r.csv")
    assert seen == [11]  # 10 steps of 0.1 s: 11 rows
