"""The FMUs in a host without Python: cosim/hosts/c/fmi2_host.c, compiled with the system C compiler.

The host dlopens each FMU binary with libpython preloaded (pythonfmu's binary does not link it),
runs the closed loop in the master's dependency order and must equal ``hfv-cosim run``.
"""
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from cosim import doctor
from helpers import c_host_env

FMUS = ("HfvPlant", "GndscController", "VelocityPid")


@pytest.fixture(scope="session")
def host(tmp_path_factory):
    if doctor.find_compiler() is None:
        pytest.skip("no C compiler")
    return doctor.compile_host(tmp_path_factory.mktemp("chost"))


@pytest.fixture(scope="session")
def host_env(fmu_dir):
    """LD_PRELOAD of this Python's libpython, PYTHONPATH to where it finds what the bundles import
    (the embedded interpreter sees the base installation only); nothing of the project's source."""
    env = c_host_env([fmu_dir / f"{f}.fmu" for f in FMUS])
    if env is None:
        pytest.skip("this Python has no shared libpython")
    return env


@pytest.fixture(scope="session")
def unzipped(fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("unzipped")
    for f in FMUS:
        with zipfile.ZipFile(fmu_dir / f"{f}.fmu") as z:
            z.extractall(root / f)
    return root


def test_closed_loop_equals_hfv_cosim_run(host, host_env, unzipped, fmu_dir, tmp_path):
    master = tmp_path / "master.csv"
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--fmus", str(fmu_dir), "--stop", "10",
                        "--step", "0.01", "--out", str(master), "--quiet"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    c = tmp_path / "c.csv"
    q = subprocess.run([str(host), "run", *(str(unzipped / f) for f in FMUS), "-h", "0.01", "-t", "10", "-o", str(c)],
                       capture_output=True, text=True, env=host_env, cwd=tmp_path)
    assert q.returncode == 0, q.stderr
    a = np.genfromtxt(master, delimiter=",", names=True)
    b = np.genfromtxt(c, delimiter=",", names=True)
    assert a.dtype.names == b.dtype.names
    assert {"plant.h", "plant.V", "gndsc.delta_e", "pid.Phi"} <= set(
        open(c).readline().strip().split(","))
    assert len(a) == len(b) == 1001
    np.testing.assert_array_equal(a["time"], b["time"])
    assert a["planth"][-1] - a["planth"][0] > 1.0  # the loop moved: the altitude command is +1000 ft
    for n in a.dtype.names:
        scale = max(float(np.max(np.abs(a[n]))), 1e-300)
        np.testing.assert_allclose(b[n], a[n], rtol=1e-9, atol=1e-9 * scale, err_msg=n)


def test_each_fmu_alone_loads_steps_frees_and_exits_0(host, host_env, unzipped):
    for f in FMUS:
        p = subprocess.run([str(host), "check", str(unzipped / f)], capture_output=True, text=True, env=host_env)
        assert p.returncode == 0, (f, p.returncode, p.stderr)
        assert p.stdout.startswith(f"ok {f}: loaded, instantiated, stepped 0.01 s, freed")


def test_three_fmus_in_one_process(host, host_env, unzipped):
    p = subprocess.run([str(host), "check", *(str(unzipped / f) for f in FMUS)], capture_output=True, text=True,
                       env=host_env)
    assert p.returncode == 0, p.stderr
    assert [x.split(":")[0] for x in p.stdout.splitlines()] == [f"ok {f}" for f in FMUS]


def test_without_libpython_a_clear_error(host, host_env, unzipped):
    env = {k: v for k, v in host_env.items() if k != "LD_PRELOAD"}
    p = subprocess.run([str(host), "check", str(unzipped / "HfvPlant")], capture_output=True, text=True, env=env)
    assert p.returncode == 2
    assert "undefined symbol: _Py" in p.stderr and "LD_PRELOAD=<libdir>/libpython3.X.so" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_bad_parameter_is_refused_at_the_first_step(host, host_env, unzipped, tmp_path):
    p = subprocess.run([str(host), "run", *(str(unzipped / f) for f in FMUS), "-t", "0.1", "-o", str(tmp_path / "x.csv"),
                        "-s", "gndsc.design=7"], capture_output=True, text=True, env=host_env)
    assert p.returncode == 2
    assert "design = 7" in p.stderr  # the FMU's message, through the FMI logger
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("fmi2_host: error: gndsc (GndscController): fmi2") and last.endswith(("discard", "error"))


@pytest.mark.skipif(shutil.which("unzip") is None, reason="no unzip program")
def test_fmu_files_are_extracted_by_the_host(host, host_env, fmu_dir):
    p = subprocess.run([str(host), "check", *(str(fmu_dir / f"{f}.fmu") for f in FMUS)], capture_output=True,
                       text=True, env=host_env)
    assert p.returncode == 0, p.stderr
    assert len(p.stdout.splitlines()) == 3
