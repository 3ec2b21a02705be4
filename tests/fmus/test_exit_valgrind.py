"""pythonfmu 0.7.0's double release of its interpreter keeper at process exit, compensated by the
FMUs (fmus/common/entry_support.py), checked under valgrind in both kinds of host: a Python host
(fmpy) and a host without Python (cosim/hosts/c/fmi2_host.c). Without the compensation valgrind reports an
invalid access in ``finalizePythonInterpreter`` at exit, in both."""
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

from cosim import doctor
from helpers import c_host_env

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed"),
              pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")]


def _valgrind(cmd, env, cwd):
    p = subprocess.run(["valgrind", "--error-exitcode=99", *cmd], capture_output=True, text=True, env=env,
                       cwd=cwd, timeout=600)
    return p.returncode, p.stdout, p.stderr


def test_python_host_exit_has_no_invalid_access(fmu_dir, tmp_path):
    script = tmp_path / "one.py"
    script.write_text(f"import fmpy\nfmpy.simulate_fmu({str(fmu_dir / 'HfvPlant.fmu')!r}, stop_time=0.02, "
                      "step_size=0.01)\nprint('done')\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    rc, out, err = _valgrind([os.path.realpath(sys.executable), str(script)], env, tmp_path)
    assert "done" in out, err[-3000:]
    assert "finalizePythonInterpreter" not in err, err[-3000:]


def test_c_host_exit_has_no_invalid_access(fmu_dir, tmp_path):
    if doctor.find_compiler() is None:
        pytest.skip("no C compiler")
    (tmp_path / "host").mkdir()
    host = doctor.compile_host(tmp_path / "host")
    env = c_host_env([fmu_dir / "HfvPlant.fmu"])
    if env is None:
        pytest.skip("this Python has no shared libpython")
    with zipfile.ZipFile(fmu_dir / "HfvPlant.fmu") as z:
        z.extractall(tmp_path / "HfvPlant")
    rc, out, err = _valgrind([str(host), "check", str(tmp_path / "HfvPlant")], env, tmp_path)
    assert out.startswith("ok HfvPlant"), err[-3000:]
    assert "finalizePythonInterpreter" not in err, err[-3000:]
