"""hfv-cosim campaign on a real external Dask cluster: `dask scheduler` and `dask worker` processes
from a separate virtual environment that has the runtime packages but not the project.

The environment is made once (python3 -m venv, pip install of the runtime packages at this
client's versions; about a minute) under the pytest cache folder (.pytest_cache/d) and reused; the scheduler and workers listen on
free loopback ports, without dashboards, and are stopped by the fixture."""
import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.errors import CosimError
from cosim.studies import campaign as C

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
STOP = "2"


def _runtime_packages():
    """The worker runtime at this client's versions (rows bit-identical to local runs)."""
    from importlib.metadata import version

    out = []
    for name, spec in C.worker_requirements().items():
        pin = spec if spec.startswith("==") else f"=={version(name)}"
        out.append(f"dask[distributed]{pin}" if name == "dask" else f"{name}{pin}")
    return out


@pytest.fixture(scope="session")
def worker_python(request):
    """Python of a venv with only the runtime packages (made once, kept in the pytest cache)."""
    pkgs = _runtime_packages()
    key = hashlib.sha256(" ".join([sys.version] + pkgs).encode()).hexdigest()[:12]
    cache = getattr(request.config, "cache", None)  # None with -p no:cacheprovider: build/ then
    venv = (Path(cache.mkdir(f"hfv-worker-venv-{key}")) if cache is not None
            else ROOT / "build" / f"hfv-worker-venv-{key}")
    python = venv / "bin" / "python"
    ready = venv / "READY"
    if not ready.is_file():
        shutil.rmtree(venv, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", *pkgs], check=True, env=_env())
        ready.write_text("\n".join(pkgs) + "\n")
    # the premise: this environment has the runtime but not the project, nor matplotlib
    probe = subprocess.run([str(python), "-c", "import fmpy, pythonfmu, scipy, distributed, importlib.util as u; "
                            "print(u.find_spec('cosim'), u.find_spec('fmus'), u.find_spec('matplotlib'))"],
                           capture_output=True, text=True, env=_env(), cwd=venv)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["None", "None", "None"]
    return python


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(extra)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    def __init__(self, python: Path, folder: Path):
        self.python, self.folder = python, folder
        self.procs = []
        port = _free_port()
        self.address = f"tcp://127.0.0.1:{port}"
        self.scheduler = self._start("scheduler", ["distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                                   "--port", str(port), "--no-dashboard"])
        t0 = time.monotonic()
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert self.scheduler.poll() is None, (self.folder / "scheduler.log").read_text()
                assert time.monotonic() - t0 < 60, "the scheduler did not start"
                time.sleep(0.2)

    def _start(self, name, args):
        log = open(self.folder / f"{name}.log", "w")
        p = subprocess.Popen([str(self.python), "-m", *args], stdout=log, stderr=subprocess.STDOUT, cwd=self.folder,
                             env=_env(DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="0"))
        self.procs.append(p)
        return p

    def worker(self, name="w"):
        d = self.folder / name
        d.mkdir(exist_ok=True)
        return self._start(name, ["distributed.cli.dask_worker", self.address, "--nthreads", "1", "--no-nanny",
                                  "--no-dashboard", "--name", name, "--local-directory", str(d)])

    def close(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def cluster(worker_python, tmp_path):
    c = Cluster(worker_python, tmp_path)
    yield c
    c.close()


def _campaign(*argv):
    return [sys.executable, "-m", "cosim.cli", "campaign", "--stop", STOP, "--no-plot", *argv]


def _cli(argv, **kw):
    """The campaign command in a subprocess with this project on its path."""
    return subprocess.run(argv, capture_output=True, text=True, timeout=240, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, **kw)


def _popen_campaign(*argv):
    """The campaign command started in a subprocess (this project on its path), output piped."""
    return subprocess.Popen(_campaign(*argv), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def _wait_for_rows(p, csv, n, timeout=180):
    """Wait until ``csv`` holds a header and ``n`` rows; the campaign ``p`` must still be running."""
    t0 = time.monotonic()
    while not (csv.is_file() and len(csv.read_text().splitlines()) >= n + 1):
        assert p.poll() is None and time.monotonic() - t0 < timeout, p.communicate()
        time.sleep(0.05)


def _serial_csv(fmu_dir, tmp_path, *argv):
    out = tmp_path / "serial"
    assert main(["campaign", "--fmus", str(fmu_dir), "--stop", STOP, "--no-plot", "--serial", "--quiet",
                 "--out", str(out), *argv]) == 0
    return (out / "campaign.csv").read_text()


def test_rows_equal_serial_rows_on_workers_without_the_project(cluster, fmu_dir, tmp_path):
    cluster.worker("w1")
    argv = ["--samples", "3", "--seed", "5", "--grid", "gndsc.design=1,2"]
    r = _cli(_campaign("--fmus", str(fmu_dir), "--scheduler", cluster.address, "--out", str(tmp_path / "d"),
                       *argv))
    assert r.returncode == 0, r.stderr
    assert f"6 runs, 0 to 2 s, step 0.01 s, on {cluster.address}" in r.stderr
    assert (tmp_path / "d" / "campaign.csv").read_text() == _serial_csv(fmu_dir, tmp_path, *argv)


def test_no_worker_fails_within_the_timeout(cluster, fmu_dir, tmp_path):
    r = _cli(_campaign("--fmus", str(fmu_dir), "--scheduler", cluster.address, "--out", str(tmp_path / "d"),
                       "--worker-timeout", "2"))
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert (f"hfv-cosim campaign: no Dask worker connected to {cluster.address}: waiting up to 2 s "
            "(--worker-timeout)") in lines
    assert lines[-1] == (f"hfv-cosim campaign: error: no Dask worker connected to {cluster.address} within 2 s "
                         f"(--worker-timeout); start workers with: dask worker {cluster.address}")


def test_a_worker_lacking_a_package_is_refused_in_one_line(cluster, fmu_dir, monkeypatch):
    cluster.worker("w1")
    monkeypatch.setitem(C.WORKER_PACKAGES, "matplotlib", ">=3.8")  # the venv has no matplotlib
    cases = C.typed_cases(C.make_cases(samples=1), fmu_dir, 2.0, 0.01)
    with pytest.raises(CosimError) as e:
        C.run_campaign(cases, fmu_dir, 2.0, scheduler=cluster.address, worker_timeout=30)
    text = str(e.value)
    assert "\n" not in text
    assert text.startswith("Dask worker tcp://127.0.0.1:") and f"({cluster.python})" in text
    assert "lacks matplotlib>=3.8; install the runtime there: python3.11 -m pip install" in text
    assert '"matplotlib>=3.8"' in text and '"fmpy==0.3.32"' in text


def _die_once(case, attempt):
    """Test hook, runs in the worker: run 1 kills its worker on its first attempt."""
    if case["run"] == 1 and attempt == 1:
        os._exit(3)


def test_killed_worker_is_reported_and_its_run_retried(cluster, fmu_dir):
    """One of two workers dies in run 1: the run is retried on the other, the rows are the serial ones."""
    import cloudpickle
    from distributed import Client

    w1, w2 = cluster.worker("w1"), cluster.worker("w2")
    cases = C.typed_cases(C.make_cases(samples=3, seed=2), fmu_dir, 2.0, 0.01)
    serial = C.run_campaign(cases, fmu_dir, 2.0, serial=True)
    with Client(cluster.address, timeout="30s") as c:
        c.wait_for_workers(2, timeout=60)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the hook travels to the workers
    try:
        info = {}
        rows = C.run_campaign(cases, fmu_dir, 2.0, scheduler=cluster.address, retries=1, hook=_die_once, info=info,
                              worker_timeout=30)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert (w1.poll() is None) != (w2.poll() is None)  # one of them died
    assert [r["attempts"] for r in rows] == [1, 2, 1]
    assert [n for n in info["notes"] if n.startswith("run 1: its worker died during attempt 1 (KilledWorker")]
    rows[1]["attempts"] = 1
    assert len(rows) == len(serial)
    for a, b in zip(rows, serial):  # exact equality, NaN equal to NaN
        assert list(a) == list(b) and [C.cell(a[k]) for k in a] == [C.cell(b[k]) for k in b], (a, b)


def test_all_workers_lost_then_resume_gives_the_uninterrupted_rows(cluster, fmu_dir, tmp_path):
    argv = ["--samples", "10", "--seed", "3"]
    out = tmp_path / "d"
    csv = out / "campaign.csv"
    w = cluster.worker("w1")
    p = _popen_campaign("--fmus", str(fmu_dir), "--scheduler", cluster.address, "--out", str(out),
                        "--worker-timeout", "2", *argv)
    try:
        _wait_for_rows(p, csv, 2)
        w.send_signal(signal.SIGKILL)  # the only worker dies mid-campaign
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, err
    kept = csv.read_text().splitlines()
    done = len(kept) - 1
    assert 2 <= done < 10
    last = err.splitlines()[-1]
    assert last.startswith(f"hfv-cosim campaign: error: {10 - done} of 10 runs missing (runs ")
    assert last.endswith(f"no Dask worker connected to {cluster.address} for 2 s (--worker-timeout); the {done} "
                         f"runs done are in {csv}: continue with --resume")
    serial = _serial_csv(fmu_dir, tmp_path, *argv)
    assert kept[1:] == [ln for ln in serial.splitlines()[1:] if ln in kept]  # rows done: the serial ones
    # resume with no worker connected yet: it waits, a worker that joins is used
    p = _popen_campaign("--fmus", str(fmu_dir), "--scheduler", cluster.address, "--out", str(out), "--resume", *argv)
    try:
        head = []
        while not (head and "no Dask worker connected" in head[-1]):
            line = p.stderr.readline()
            assert line, head
            head.append(line)
        cluster.worker("w2")
        _, err = p.communicate(timeout=180)
        err = "".join(head) + err
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert f"10 runs ({done} already in {csv}, {10 - done} to run)" in err
    assert csv.read_text() == serial


def test_the_only_worker_dies_and_a_new_one_joins_mid_campaign(cluster, fmu_dir, tmp_path):
    """Workers that join mid-campaign are used: the only worker is killed after two rows, a new one
    joins while the campaign waits (--worker-timeout 60), and the campaign completes with every row
    equal to the serial one (the run in flight on the dead worker is retried on the new one)."""
    argv = ["--samples", "8", "--seed", "5"]
    out = tmp_path / "j"
    csv = out / "campaign.csv"
    w = cluster.worker("w1")
    p = _popen_campaign("--fmus", str(fmu_dir), "--scheduler", cluster.address, "--out", str(out),
                        "--worker-timeout", "60", *argv)
    try:
        _wait_for_rows(p, csv, 2)
        w.send_signal(signal.SIGKILL)
        cluster.worker("w2")
        _, err = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    rows = csv.read_text().splitlines()
    serial = _serial_csv(fmu_dir, tmp_path, *argv).splitlines()
    assert len(rows) == 9
    # the run in flight when w1 died is retried (attempts 2); otherwise the rows are the serial ones
    assert [ln.split(",")[0] for ln in rows[1:]] == [ln.split(",")[0] for ln in serial[1:]]
    same = sum(a == b for a, b in zip(rows[1:], serial[1:]))
    assert same >= 7, (rows, serial)
