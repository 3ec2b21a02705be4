"""``hfv-cosim doctor``: the environment an FMI tool needs, checked with a real C host."""
import glob
import shutil
import subprocess
import sys

import pytest

from cosim import doctor
from helpers import rewrite_fmu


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
    assert any(x.startswith("bytecode: ") for x in out) and any(x.startswith("plant kernel: ") for x in out)
    assert any(x.startswith("controller kernel: ") for x in out)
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


@pytest.mark.slow
@pytest.mark.skipif(doctor.find_compiler() is None, reason="no C compiler")
def test_installed_wheel_builds_runs_and_doctors_outside_the_source_tree(tmp_path):
    """What `pip install hfv-cosim` gives a user: the wheel (built from this tree) installed into a
    venv that sees this Python's dependencies but not the source tree (fails if a file the commands
    need, such as the C host's source, is left out of the wheel); from an empty folder it
    builds the FMUs, runs 1 s of the loop, and `doctor` compiles its C host from the package."""
    import os
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    if doctor.libpython(doctor.python_info(sys.executable)) is None:
        pytest.skip("this Python has no shared libpython")
    src = tmp_path / "src"      # a copy without build/ (setuptools would reuse a stale build/lib)
    shutil.copytree(root, src, ignore=shutil.ignore_patterns(".git", "build", "out", "__pycache__", "*.egg-info",
                                                              ".venv*", "venv"))
    wheels = tmp_path / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = wheels.glob("hfv_cosim-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    # the dependencies: this interpreter's site-packages as plain path entries (not site dirs, so an
    # editable install of the project there is not activated)
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    import site
    Path(purelib, "deps.pth").write_text("\n".join(dict.fromkeys(site.getsitepackages())) + "\n")
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--force-reinstall", str(wheel)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    work = tmp_path / "user"
    work.mkdir()
    exe = str(venv / "bin" / "hfv-cosim")
    where = subprocess.run([str(py), "-c", "import cosim; print(cosim.__file__)"], capture_output=True, text=True,
                           cwd=work, env=env)
    assert str(venv) in where.stdout, f"the test must use the installed package, not {where.stdout}"
    r = subprocess.run([exe, "build", "--out", "fmus_out"], capture_output=True, text=True, cwd=work, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([exe, "run", "--fmus", "fmus_out", "--stop", "1", "--out", "run.csv"], capture_output=True,
                       text=True, cwd=work, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (work / "run.csv").read_text().startswith("time,")
    r = subprocess.run([exe, "doctor", "--fmus", "fmus_out"], capture_output=True, text=True, cwd=work, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert r.stdout.splitlines()[-1] == "ok: the FMUs run in this environment"


def test_speedups_are_reported_as_lines_not_problems(fmu_dir, tmp_path):
    from fmus.gndsc_controller import rbf
    from fmus.hfv_plant import model
    info = doctor.python_info(sys.executable)
    tag = sys.implementation.cache_tag
    fmus = [fmu_dir / f for f in doctor.FMU_FILES]
    lines = doctor.speedups(fmus, sys.executable, info)
    assert lines[0].startswith(f"bytecode: the FMUs carry {tag} bytecode: ") and "without compiling" in lines[0]
    if model.KERNEL is not None and rbf.ARRAYS is not None:
        assert lines[1].startswith("plant kernel: _rk4") and lines[1].endswith(" compiled"), lines
        assert lines[2].startswith("controller kernel: _arrays") and lines[2].endswith(" compiled"), lines
        from fmus.common.kernels import numpy_blas
        if numpy_blas() is not None:  # the same answer from the doctor's probe of the FMU's copy
            assert lines[-1].startswith("numpy BLAS: numpy's own OpenBLAS found in Python "), lines
        # a kernel this Python cannot load, and FMUs without bytecode
        broken = rewrite_fmu(fmu_dir / "HfvPlant.fmu", tmp_path / "HfvPlant.fmu",
                          lambda n, d: b"not an ELF file" if "/_rk4" in n and n.endswith(".so") else
                          (None if "__pycache__" in n else d))
        lines = doctor.speedups([broken], sys.executable, info)
        assert lines[0].startswith("bytecode: the FMUs carry none: ") and "compiles their sources" in lines[0]
        assert len(lines) == 2  # the controller's line only with GndscController.fmu
        assert "does not load in Python" in lines[1] and lines[1].endswith("(the same results, slower)"), lines
    (tmp_path / "none").mkdir()
    none = rewrite_fmu(fmu_dir / "GndscController.fmu", tmp_path / "none" / "GndscController.fmu",
                    lambda n, d: None if "/_arrays" in n and n.endswith(".so") else d)
    lines = doctor.speedups([none], sys.executable, info)
    assert lines[1].startswith("controller kernel: GndscController.fmu has none"), lines
