"""The FMUs on every other CPython 3 found on the machine, not only the one running the tests.

pythonfmu's binary links no libpython and runs in whichever interpreter the host process has
loaded. For each other CPython in the supported range (cosim.doctor.SUPPORTED) this test makes a
venv (cached in build/other-pythons/X.Y; rebuilt when the requirements change) with numpy and the
other modules the bundles import, plus fmpy 0.3.32 where it installs (Python >= 3.10), and checks:

* fmpy: each FMU alone (``fmpy.simulate_fmu``, its own process) equals the same run on this Python
  to 1e-9 relative (measured: <= 2e-13; numpy builds differ in the last bits);
* fmpy: the closed loop over 4 s (this project's fmpy-based master, run by that Python; on the
  newest other Python only) stays within 1e-3 of the range of h and V of the run on this Python;
* a C host: ``hfv-cosim doctor --python <venv python>`` passes, and the closed loop in the C host
  with the environment lines it prints (LD_PRELOAD of that libpython, PYTHONPATH to the venv)
  stays within the same bounds.

The closed-loop bounds are loose on purpose: the indirect design's robust terms are near-sign
functions that amplify last-bit differences between numpy/scipy builds (measured on h and V over
10 s: 0 with numpy 2.0-2.2, 1.6e-6 of the range with numpy 2.5, 3.2e-5 with numpy 1.24).

Other interpreters are found in pyenv's versions folder, as python3.X on PATH, and in
$HFV_OTHER_PYTHONS (paths separated by ':').
"""
import glob
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim import doctor

ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / "build" / "other-pythons"
FMUS = ("HfvPlant", "GndscController", "VelocityPid")
FMPY = "fmpy==0.3.32"

pytestmark = pytest.mark.slow


def _candidates():
    found = sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.*/bin/python3")))
    found += [shutil.which(f"python3.{m}") for m in range(8, 20)]
    found += [p for p in os.environ.get("HFV_OTHER_PYTHONS", "").split(os.pathsep)]
    return [p for p in dict.fromkeys(found) if p and os.path.isfile(p)]


def _others():
    """{"3.X": executable} of the other CPython 3 minor versions in the supported range."""
    here = sys.version_info[:2]
    out = {}
    for exe in _candidates():
        try:
            q = subprocess.run([exe, "-c", "import sys; print(sys.implementation.name, *sys.version_info[:2])"],
                               capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            continue
        parts = q.stdout.split()
        if q.returncode != 0 or len(parts) != 3 or parts[0] != "cpython":
            continue
        v = (int(parts[1]), int(parts[2]))
        if v != here and doctor.SUPPORTED[0] <= v <= doctor.SUPPORTED[1]:
            out.setdefault(f"{v[0]}.{v[1]}", exe)
    return dict(sorted(out.items(), key=lambda kv: tuple(map(int, kv[0].split(".")))))


OTHERS = _others()
VERSIONS = list(OTHERS) or [None]


def test_another_python_was_found():
    """The claim "any CPython 3" is tested on at least one other interpreter."""
    if not OTHERS:
        pytest.skip("no other CPython 3.8-3.13 on this machine (set HFV_OTHER_PYTHONS)")
    assert len(OTHERS) >= 1


@pytest.fixture(scope="session")
def needed(fmu_dir):
    std = doctor.python_info(sys.executable)["stdlib"]
    return sorted({m for f in FMUS for m in doctor.bundle_imports(fmu_dir / f"{f}.fmu", std)[1]} | {"numpy"})


def _venv(version: str, needed) -> Path:
    v = tuple(map(int, version.split(".")))
    reqs = sorted(set(needed) | ({FMPY} if v >= (3, 10) else set()))
    d = CACHE / version
    stamp = json.dumps({"python": OTHERS[version], "requirements": reqs})
    ready = d / ".ready"
    if ready.is_file() and ready.read_text() == stamp and (d / "bin" / "python").exists():
        return d
    shutil.rmtree(d, ignore_errors=True)
    CACHE.mkdir(parents=True, exist_ok=True)
    subprocess.run([OTHERS[version], "-m", "venv", str(d)], check=True, capture_output=True)
    p = subprocess.run([str(d / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                        *reqs], capture_output=True, text=True)
    assert p.returncode == 0, f"pip install {' '.join(reqs)} on Python {version}: {p.stderr[-2000:]}"
    ready.write_text(stamp)
    return d


def _clean_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD", "VIRTUAL_ENV")}
    env.update(extra)
    return env


ALONE = r"""
import json, os, sys
from fmpy import read_model_description, simulate_fmu
fmu, out = sys.argv[1], sys.argv[2]
md = read_model_description(fmu)
names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
r = simulate_fmu(fmu, fmi_type="CoSimulation", stop_time=2.0, output_interval=0.01, output=names)
with open(out, "w") as f:
    json.dump({"version": list(sys.version_info[:3]), "data": {n: r[n].tolist() for n in ["time"] + names}}, f)
sys.stdout.flush()
os._exit(0)  # results are written; the exit at process end is tested on its own elsewhere
"""


def _alone(python, fmu, out, cwd):
    p = subprocess.run([str(python), "-c", ALONE, str(fmu), str(out)], capture_output=True, text=True,
                       env=_clean_env(), cwd=cwd)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(Path(out).read_text())


@pytest.fixture(scope="session")
def reference(fmu_dir, tmp_path_factory):
    """Each FMU alone and the closed loop, on the Python running the tests."""
    d = tmp_path_factory.mktemp("reference")
    alone = {f: _alone(sys.executable, fmu_dir / f"{f}.fmu", d / f"{f}.json", d)["data"] for f in FMUS}
    csv = d / "loop.csv"
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--fmus", str(fmu_dir), "--stop", "4", "--step",
                        "0.01", "--out", str(csv), "--quiet"], capture_output=True, text=True,
                       env=_clean_env(PYTHONPATH=str(ROOT)), cwd=d)
    assert p.returncode == 0, p.stderr
    return alone, np.genfromtxt(csv, delimiter=",", names=True)


def _close_loop(ref, got, what):
    assert ref.dtype.names == got.dtype.names and len(ref) == len(got) == 401, what
    np.testing.assert_array_equal(got["time"], ref["time"])
    for n in ("planth", "plantV"):
        assert np.max(np.abs(got[n] - ref[n])) <= 1e-3 * np.ptp(ref[n]), (what, n)
    assert abs(got["planth"][-1] - ref["planth"][-1]) < 1.0, what  # ft


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_each_fmu_alone(version, needed, fmu_dir, reference, tmp_path):
    if version is None:
        pytest.skip("no other CPython found")
    if tuple(map(int, version.split("."))) < (3, 10):
        pytest.skip(f"fmpy 0.3.32 needs Python >= 3.10 (the C host test covers {version})")
    venv = _venv(version, needed)
    for f in FMUS:
        got = _alone(venv / "bin" / "python", fmu_dir / f"{f}.fmu", tmp_path / f"{f}.json", tmp_path)
        assert got["version"][:2] == list(map(int, version.split(".")))
        ref = reference[0][f]
        assert got["data"].keys() == ref.keys()
        for n, r in ref.items():
            scale = max(float(np.max(np.abs(r))), 1e-300)
            np.testing.assert_allclose(got["data"][n], r, rtol=1e-9, atol=1e-9 * scale, err_msg=f"{f}.{n}")


FMPY_VERSIONS = [v for v in OTHERS if tuple(map(int, v.split("."))) >= (3, 10)]


@pytest.mark.parametrize("version", FMPY_VERSIONS[-1:] or [None])
def test_fmpy_closed_loop(version, needed, fmu_dir, reference, tmp_path):
    """On the newest other Python only (suite time); the C host test runs the loop on every one."""
    if version is None:
        pytest.skip("no other CPython >= 3.10 found")
    venv = _venv(version, needed)
    csv = tmp_path / "loop.csv"
    p = subprocess.run([str(venv / "bin" / "python"), "-m", "cosim.cli", "run", "--fmus", str(fmu_dir), "--stop",
                        "4", "--step", "0.01", "--out", str(csv), "--quiet"], capture_output=True, text=True,
                       env=_clean_env(PYTHONPATH=str(ROOT)), cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    _close_loop(reference[1], np.genfromtxt(csv, delimiter=",", names=True), f"fmpy on {version}")


@pytest.mark.parametrize("version", VERSIONS)
def test_c_host_with_the_doctors_environment(version, needed, fmu_dir, reference, tmp_path):
    if version is None:
        pytest.skip("no other CPython found")
    if doctor.find_compiler() is None:
        pytest.skip("no C compiler")
    venv = _venv(version, needed)
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "doctor", "--fmus", str(fmu_dir), "--python",
                        str(venv / "bin" / "python")], capture_output=True, text=True,
                       env=_clean_env(PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stdout + p.stderr
    exports = dict(x.strip()[len("export "):].split("=", 1) for x in p.stdout.splitlines()
                   if x.strip().startswith("export "))
    assert Path(exports["LD_PRELOAD"]).name.startswith(f"libpython{version}")
    site = exports["PYTHONPATH"].split("$")[0]  # the venv's site-packages, then any PYTHONPATH already set
    assert Path(site).is_relative_to(venv)
    host = doctor.compile_host(tmp_path)
    unzipped = []
    for f in FMUS:
        with zipfile.ZipFile(fmu_dir / f"{f}.fmu") as z:
            z.extractall(tmp_path / f)
        unzipped.append(str(tmp_path / f))
    csv = tmp_path / "c.csv"
    q = subprocess.run([str(host), "run", *unzipped, "-h", "0.01", "-t", "4", "-o", str(csv)], capture_output=True,
                       text=True, env=_clean_env(LD_PRELOAD=exports["LD_PRELOAD"], PYTHONPATH=site))
    assert q.returncode == 0, q.stderr[-3000:]
    _close_loop(reference[1], np.genfromtxt(csv, delimiter=",", names=True), f"C host on {version}")
