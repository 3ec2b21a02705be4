"""The optional C kernels are built wherever they can be: a failed optional build would otherwise
show only as a slower run."""
import importlib
import shutil
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from fmus.common.kernels import pure_python


KERNELS = [("fmus.hfv_plant._rk4", "fmus/hfv_plant/_rk4.c", "HfvPlant.fmu"),
           ("fmus.gndsc_controller._arrays", "fmus/gndsc_controller/_arrays.c", "GndscController.fmu"),
           ("fmus.velocity_pid._pid", "fmus/velocity_pid/_pid.c", "VelocityPid.fmu")]


@pytest.mark.parametrize("module, source", [k[:2] for k in KERNELS] + [("cosim._fmicall", "cosim/_fmicall.c")])
def test_kernel_is_built_where_a_compiler_is(module, source):
    if pure_python():
        pytest.skip("switched off by HFV_COSIM_PURE_PYTHON")
    if sys.platform != "linux" or shutil.which("cc") is None:
        pytest.skip("no C compiler here: the Python code runs")
    if not Path(sysconfig.get_paths()["include"], "Python.h").is_file():
        pytest.skip("no Python headers here: the Python code runs")
    try:
        importlib.import_module(module)
    except ImportError as e:
        pytest.fail(f"{source} was not built (or does not load: {e}) although a C compiler is on PATH: "
                    "reinstall with `pip install -e .` and read its build output")


@pytest.mark.parametrize("module, source, fmu", KERNELS)
def test_the_fmu_carries_its_kernel(fmu_dir, module, source, fmu):
    try:
        importlib.import_module(module)
    except ImportError:
        pytest.skip(f"{source} is not built here")
    inside = "/" + module.split(".", 1)[1].replace(".", "/")  # e.g. /hfv_plant/_rk4
    with zipfile.ZipFile(fmu_dir / fmu) as z:
        names = z.namelist()
    assert any(n.startswith("resources/") and inside in n and n.endswith((".so", ".pyd")) for n in names), names
