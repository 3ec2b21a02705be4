"""``hfv-cosim doctor``: the environment an FMI tool needs, checked with a real C host."""
import glob
import shutil
import subprocess
import sys

import pytest

from cosim import doctor


def run_doctor(*argv, cwd=None):
    return subprocess.run([sys.executable, "-m", "cosim.cli", "doctor", *argv], capture_output=True, text=True,
                          cwd=cwd)


@pytest.mark.skipif(doctor.find_compiler() is None, reason="no C compiler")
def test_ok_prints_the_environment_and_loads_every_fmu(fmu_dir):
    lib = doctor.libpython(doctor.python_info(sys.executable))
    if lib is None:
        pytest.skip("this Python has no shared libpython")
    p = run_doctor("--fmus", str(fmu_dir))
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    out = p.stdout.splitlines()
    assert f"  export LD_PRELOAD={lib}" in out
    for f in ("HfvPlant", "GndscController", "VelocityPid"):
        assert f"C host: {f}.fmu: loaded, instantiated, stepped 0.01 s, freed" in out
    assert any(x.startswith("module numpy (imported by HfvPlant, GndscController, VelocityPid): ") for x in out)
    v = sys.version_info
    assert any(x.startswith(f"Python the FMUs embed: CPython {v.major}.{v.minor}.{v.micro} ") for x in out)
    assert out[-1] == "ok: the FMUs run in this environment"


def test_missing_and_corrupt_fmus_one_line_each_exit_1(fmu_dir, tmp_path):
    shutil.copy(fmu_dir / "VelocityPid.fmu", tmp_path)
    (tmp_path / "GndscController.fmu").write_text("not a zip archive")
    p = run_doctor("--fmus", str(tmp_path))
    assert p.returncode == 1
    problems = p.stderr.strip().splitlines()
    assert problems[0] == (f"problem: HfvPlant.fmu: not found in {tmp_path} "
                           f"(build the FMUs with 'hfv-cosim build --out {tmp_path}')")
    assert problems[1].startswith("problem: GndscController.fmu: cannot read it (")
    assert len(problems) == 2
    assert "ok: the FMUs run" not in p.stdout


def _python_without_numpy():
    """Another CPython 3 whose base installation has no numpy (pyenv's, here), or None."""
    for exe in sorted(glob.glob("/root/.pyenv/versions/3.1[0-9]*/bin/python3")) + [shutil.which("python3") or ""]:
        if not exe:
            continue
        q = subprocess.run([exe, "-c", "import numpy"], capture_output=True)
        if q.returncode != 0:
            return exe
    return None


@pytest.mark.skipif(doctor.find_compiler() is None, reason="no C compiler")
def test_python_without_numpy_is_a_problem_with_the_fix(fmu_dir):
    exe = _python_without_numpy()
    if exe is None:
        pytest.skip("no Python without numpy on this machine")
    p = run_doctor("--fmus", str(fmu_dir), "--python", exe)
    assert p.returncode == 1
    problems = p.stderr.strip().splitlines()
    assert all(x.startswith("problem: ") for x in problems)
    numpy_line = [x for x in problems if x.startswith("problem: module numpy ")]
    assert len(numpy_line) == 1
    assert "No module named 'numpy'" in numpy_line[0] and f"'{exe} -m pip install numpy'" in numpy_line[0]
    # the C host really failed to instantiate each FMU, and says why
    for f in ("HfvPlant", "GndscController", "VelocityPid"):
        line = [x for x in problems if x.startswith(f"problem: {f}.fmu in a C host")]
        assert len(line) == 1 and "fmi2Instantiate returned NULL" in line[0] and "numpy" in line[0]


def test_unknown_python_is_one_line(fmu_dir, tmp_path):
    p = run_doctor("--fmus", str(fmu_dir), "--python", str(tmp_path / "python9"))
    assert p.returncode == 1
    assert len(p.stderr.strip().splitlines()) == 1
    assert p.stderr.startswith(f"problem: Python {tmp_path / 'python9'}: ")
