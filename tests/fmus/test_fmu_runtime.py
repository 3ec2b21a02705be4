"""The FMUs in other hosts' processes: no crash at exit, each FMU runs its own bundled code, numpy is
all they need, FMI argument checks. Every check runs in fresh Python processes (what is measured
is how a process ends, or what a process imports)."""
from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from cosim.build import build_fmus

ROOT = Path(__file__).resolve().parents[2]
NAMES = ("HfvPlant", "GndscController", "VelocityPid")
ABORT = re.compile(r"corrupted|free\(\)|double free|Aborted|core dumped|Segmentation", re.I)


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)
    return env


def _python(code: str, *args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env=_env())


def _many(jobs):
    """Run (code, args) jobs two at a time; return the CompletedProcess of each."""
    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda job: _python(job[0], *job[1]), jobs))


# ---- 1. no crash at exit ------------------------------------------------------------------------
_FMPY_LIFE = """
import sys
import gc
def exact_refcount(model):
    # pythonfmu's entry module dict: its reference count equals the references held to it
    gc.collect()
    n, held = sys.getrefcount(sys.modules[model].__dict__) - 1, len(gc.get_referrers(sys.modules[model].__dict__))
    assert n == held, f"{model}: refcount {n}, references held {held}"
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu = sys.argv[1]
md = read_model_description(fmu)
d = extract(fmu)
for k in range(2):
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=f"i{k}")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    t = 0.0
    for n in range(50):
        s.doStep(currentCommunicationPoint=n * 0.01, communicationStepSize=0.01)
    s.terminate()
    s.freeInstance()
exact_refcount(md.coSimulation.modelIdentifier)
print("DONE", flush=True)
"""


@pytest.mark.slow
def test_no_crash_at_exit_fmpy(fmu_dir):
    """20 fresh processes per FMU: load with fmpy, instantiate twice, step, terminate, free, exit 0,
    and the reference count of pythonfmu's entry module dict is exact. (Before the compensation in
    fmus/common/entry_template.py about a third of them aborted.)"""
    jobs = [(_FMPY_LIFE, [fmu_dir / f"{n}.fmu"]) for n in NAMES for _ in range(20)]
    bad = [(j[1][0].name, r.returncode, (r.stdout + r.stderr)[-300:]) for j, r in zip(jobs, _many(jobs))
           if r.returncode != 0 or "DONE" not in r.stdout or ABORT.search(r.stderr)]
    assert not bad, bad


_LIBCOSIM_LIFE = """
import os, sys
import gc
def exact_refcount(model):
    # pythonfmu's entry module dict: its reference count equals the references held to it
    gc.collect()
    n, held = sys.getrefcount(sys.modules[model].__dict__) - 1, len(gc.get_referrers(sys.modules[model].__dict__))
    assert n == held, f"{model}: refcount {n}, references held {held}"
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimSlave import CosimLocalSlave
log_output_level(CosimLogLevel.ERROR)
ex = CosimExecution.from_step_size(step_size=10_000_000)
for k in range(2):
    for path in sys.argv[1:]:
        assert ex.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name=f"i{k}_{len(path)}_{path[-12:]}")) >= 0
assert ex.simulate_until(500_000_000)
for path in sys.argv[1:]:
    exact_refcount(os.path.basename(path)[:-4])
del ex
print("DONE", flush=True)
"""


@pytest.mark.slow
def test_no_crash_at_exit_libcosim(fmu_dir):
    """20 fresh processes, each running two instances of every FMU in libcosim for 0.5 s: the entry
    modules' reference counts are exact, and the process exits 0. (libcosim did not abort at exit
    with the unfixed FMUs, but their counts were short by one per instance.)"""
    pytest.importorskip("libcosimpy")
    args = [fmu_dir / f"{n}.fmu" for n in NAMES]
    results = _many([(_LIBCOSIM_LIFE, args)] * 20)
    bad = [(r.returncode, (r.stdout + r.stderr)[-300:]) for r in results
           if r.returncode != 0 or "DONE" not in r.stdout or ABORT.search(r.stderr)]
    assert not bad, bad


@pytest.mark.slow
def test_dask_campaign_shuts_down_cleanly(fmu_dir, tmp_path):
    """A small campaign on a local Dask cluster (2 worker processes): exit 0, no abort in any output."""
    pytest.importorskip("distributed")
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "campaign", "--fmus", str(fmu_dir), "--grid",
                        "plant.dCL=-0.1,0,0.1,0.2", "--stop", "1", "--workers", "2", "--no-plot", "--quiet",
                        "--out", str(tmp_path / "c")], capture_output=True, text=True, timeout=600,
                       env=_env(), cwd=tmp_path)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert not ABORT.search(out), out
    assert (tmp_path / "c" / "campaign.csv").is_file()


# ---- 2. each FMU runs its own code ----------------------------------------------------------------
_ORDER = """
import os, sys
import fmpy
for path in sys.argv[1:]:
    r = fmpy.simulate_fmu(path, stop_time=0.05, output_interval=0.01)   # extracts, then removes its folder
    assert len(r) == 6, (path, len(r))
print("DONE", flush=True)
"""


def test_all_load_orders(fmu_dir):
    """simulate_fmu of the three FMUs one after another in one process, in each of the 6 orders."""
    orders = list(itertools.permutations(NAMES))
    results = _many([(_ORDER, [fmu_dir / f"{n}.fmu" for n in order]) for order in orders])
    bad = [(o, r.returncode, (r.stdout + r.stderr)[-500:]) for o, r in zip(orders, results)
           if r.returncode != 0 or "DONE" not in r.stdout]
    assert not bad, bad


def _package(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return json.loads(z.read("resources/hfv_cosim_entry.json"))["package"]


def test_bundle_names_unique_per_build(fmu_dir, tmp_path):
    """The bundled package is named after the model and the build's guid (the FMU's guid)."""
    from fmpy import read_model_description

    again = build_fmus(tmp_path, names=["HfvPlant"])["HfvPlant"]
    for fmu in (fmu_dir / "HfvPlant.fmu", again):
        guid = read_model_description(fmu).guid.strip("{}")
        assert _package(fmu) == "hfv_cosim_HfvPlant_" + guid.replace("-", "")
    assert _package(again) != _package(fmu_dir / "HfvPlant.fmu")
    names = {_package(fmu_dir / f"{n}.fmu") for n in NAMES}
    assert len(names) == 3 and not any(n == "fmus" for n in names)


_TWO_BUILDS = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
def h_of(fmu, name):
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier="HfvPlant", instanceName=name)
    s.instantiate(); s.setupExperiment(startTime=0.0); s.enterInitializationMode(); s.exitInitializationMode()
    return s, vr
a, va = h_of(sys.argv[1], "a")
b, vb = h_of(sys.argv[2], "b")
c, vc = h_of(sys.argv[1], "c")      # the first build again, after the second one was loaded
print("H", a.getReal([va["h"]])[0], b.getReal([vb["h"]])[0], c.getReal([vc["h"]])[0], flush=True)
import importlib, sys as s
mods = sorted({m.split(".")[0] for m in s.modules if m.startswith("hfv_cosim_")})
print("MODS", " ".join(mods), flush=True)
"""


def test_two_builds_side_by_side(fmu_dir, tmp_path):
    """A second build of HfvPlant with another default h0 (86000 -> 90000 ft), loaded in one process
    beside the first: each instance behaves as its own build (its h output is its own h0)."""
    src = tmp_path / "src" / "fmus"
    shutil.copytree(ROOT / "fmus", src, ignore=shutil.ignore_patterns("__pycache__"))
    plant = src / "hfv_plant" / "HfvPlant.py"
    text = plant.read_text()
    old = 'self.real("h0", "parameter", H_CRUISE,'
    assert text.count(old) == 1
    plant.write_text(text.replace(old, 'self.real("h0", "parameter", 90000.0,'))
    other = build_fmus(tmp_path / "other", names=["HfvPlant"], source=src)["HfvPlant"]
    r = _python(_TWO_BUILDS, fmu_dir / "HfvPlant.fmu", other)
    assert r.returncode == 0, r.stdout + r.stderr
    h = [float(x) for x in re.search(r"^H (.*)$", r.stdout, re.M).group(1).split()]
    assert h == [86000.0, 90000.0, 86000.0]
    mods = re.search(r"^MODS (.*)$", r.stdout, re.M).group(1).split()
    packages = sorted([_package(fmu_dir / "HfvPlant.fmu"), _package(other)])
    assert mods == packages, (mods, packages)  # two builds: two guids, two package names


_SOURCE_IMPORTED = """
import os, sys
import fmus, fmus.common.slave, fmus.hfv_plant.HfvPlant, fmus.gndsc_controller.GndscController
import fmus.velocity_pid.VelocityPid
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
for path in sys.argv[1:]:
    md = read_model_description(path)
    d = extract(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="x")
    s.instantiate(); s.setupExperiment(startTime=0.0); s.enterInitializationMode(); s.exitInitializationMode()
    s.doStep(0.0, 0.01)
    res = os.path.realpath(os.path.join(d, "resources"))
    mine = [m for m in sys.modules.values()
            if m.__name__.startswith("hfv_cosim_" + md.coSimulation.modelIdentifier + "_")]
    assert len(mine) >= 4, [m.__name__ for m in mine]
    for m in mine:
        assert os.path.realpath(m.__file__).startswith(res + os.sep), (m.__name__, m.__file__, res)
    print("OK", md.coSimulation.modelIdentifier, len(mine), flush=True)
    s.terminate(); s.freeInstance()
src = os.path.realpath(os.path.dirname(fmus.__file__))
assert all(os.path.realpath(m.__file__).startswith(src) for n, m in sys.modules.items()
           if n == "fmus" or n.startswith("fmus.")), "the source package was replaced"
print("DONE", flush=True)
"""


def test_bundled_code_runs_with_source_imported(fmu_dir):
    """A host that has the project's own ``fmus`` imported: each FMU still runs the modules from its
    own extracted ``resources/`` (every module of its package, __file__ checked)."""
    r = _python(_SOURCE_IMPORTED, *[fmu_dir / f"{n}.fmu" for n in NAMES])
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("OK ") == 3 and "DONE" in r.stdout


_MASTER = """
import os, sys, tempfile
import cosim
res = cosim.run(stop=0.05, step=0.01, fmu_dir=sys.argv[1])
mods = {n: m for n, m in sys.modules.items() if n.startswith("hfv_cosim_")}
tops = sorted({n.split(".")[0] for n in mods})
print("TOPS", " ".join(t.split("_")[2] for t in tops), flush=True)
assert "fmus.hfv_plant.HfvPlant" not in sys.modules
"""


def test_master_runs_bundled_code(fmu_dir):
    """cosim.run loads the three bundles (and not the source FMU classes) in its own process."""
    r = _python(_MASTER, fmu_dir)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"^TOPS (.*)$", r.stdout, re.M).group(1).split() == sorted(NAMES)


# ---- 3. numpy is all the FMUs need ------------------------------------------------------------
_NO_SCIPY = """
import sys
class Block:                      # as on a machine without scipy
    def find_spec(self, fullname, path=None, target=None):
        if fullname == "scipy" or fullname.startswith("scipy."):
            raise ModuleNotFoundError(f"No module named {fullname!r}", name=fullname)
        return None
sys.meta_path.insert(0, Block())
for m in [m for m in sys.modules if m == "scipy" or m.startswith("scipy.")]:
    del sys.modules[m]
try:
    import scipy
    raise SystemExit("scipy still importable")
except ModuleNotFoundError:
    pass
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
for path in sys.argv[1:]:
    md = read_model_description(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="x")
    s.instantiate(); s.setupExperiment(startTime=0.0); s.enterInitializationMode(); s.exitInitializationMode()
    for n in range(20):
        s.doStep(n * 0.01, 0.01)      # fmpy raises on a status above warning
    vr = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    values = s.getReal(vr)
    assert all(v == v for v in values)
    s.terminate(); s.freeInstance()
    print("OK", md.coSimulation.modelIdentifier, flush=True)
assert not [m for m in sys.modules if m.startswith("scipy")]
print("DONE", flush=True)
"""


def test_fmus_run_without_scipy(fmu_dir):
    """All three FMUs instantiate and step in a Python where scipy cannot be imported."""
    r = _python(_NO_SCIPY, *[fmu_dir / f"{n}.fmu" for n in NAMES])
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("OK ") == 3 and "DONE" in r.stdout


def test_numpy_expm_matches_series():
    """The prefilter's numpy matrix exponential against scipy's and, for a triangular matrix,
    against the closed form exp(a t) (a Jordan block: t e^{at}, t^2/2 e^{at})."""
    import math

    import numpy as np
    import scipy.linalg

    from fmus.common import prefilter

    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.02, 0.5, 3.0, 20.0):
        M = rng.normal(size=(4, 4)) * scale
        E = prefilter.expm(M)
        assert np.allclose(E, scipy.linalg.expm(M), rtol=1e-13, atol=1e-13 * np.abs(E).max())
    a, t = -0.7, 2.5
    J = np.array([[a, 1.0, 0.0], [0.0, a, 1.0], [0.0, 0.0, a]]) * t
    e = math.exp(a * t)
    ref = np.array([[e, t * e, t * t / 2 * e], [0, e, t * e], [0, 0, e]])
    assert np.allclose(prefilter.expm(J), ref, rtol=1e-15, atol=1e-16)


# ---- 4. FMI argument checks ------------------------------------------------------------------
def _slave(fmu_dir, name, tmp_path, messages, stop=None):

    from fmpy import extract, read_model_description
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

    path = fmu_dir / f"{name}.fmu"
    md = read_model_description(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, unzipdir=tmp_path / name),
                  modelIdentifier=name, instanceName="x")
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: messages.append((status, msg.decode())))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    s._callbacks = cb           # keep the ctypes callbacks alive with the slave
    s.instantiate(callbacks=cb, loggingOn=True)
    if stop is None:
        s.setupExperiment(startTime=0.0)
    else:
        s.setupExperiment(startTime=0.0, stopTime=stop)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s, {v.name: v.valueReference for v in md.modelVariables}


def _status(s, t, h):
    """fmi2DoStep's status (0 = fmi2OK, 2 = fmi2Discard, 3 = fmi2Error)."""
    from fmpy.fmi1 import FMICallException

    try:
        s.doStep(t, h)
    except FMICallException as e:
        return e.status
    return 0


@pytest.mark.parametrize("name", NAMES)
def test_do_step_checks_times(fmu_dir, tmp_path, name):
    """doStep from a time that is not the FMU's current time, or ending after the stop time of
    setupExperiment, is refused (fmi2Discard, never fatal) with a message naming both times; the FMU
    stays usable, and a restored FMU state restores its time."""
    log = []
    s, vr = _slave(fmu_dir, name, tmp_path, log, stop=0.05)
    try:
        assert _status(s, 0.0, 0.01) == 0
        assert _status(s, 0.02, 0.01) == 2                          # skips [0.01, 0.02]
        assert "currentCommunicationPoint = 0.02 s" in log[-1][1] and "current time 0.01 s" in log[-1][1]
        assert log[-1][0] == 3                                      # logged as fmi2Error
        assert _status(s, 0.0, 0.01) == 2                           # goes back
        assert _status(s, 0.01, 0.01) == 0                          # still usable
        state = s.getFMUstate()                                     # at t = 0.02
        assert _status(s, 0.02 + 1e-13, 0.01) == 0                  # times within TIME_RTOL are accepted
        assert _status(s, 0.03, 0.03) == 2                          # ends at 0.06 > stop 0.05
        assert "ends at 0.06 s" in log[-1][1] and "stop time 0.05 s" in log[-1][1]
        s.setFMUstate(state)
        assert _status(s, 0.03, 0.01) == 2                          # the FMU is back at 0.02
        assert _status(s, 0.02, 0.01) == 0
        assert _status(s, 0.03, 0.02) == 0                          # ends exactly at the stop time
        s.freeFMUstate(state)
        s.terminate()
    finally:
        s.freeInstance()


# ---- 5. valid ranges -------------------------------------------------------------------------
def test_model_descriptions_declare_ranges(fmu_dir):
    """Parameters with a range declare min/max (inclusive, FMI's meaning; '> 0' as the smallest
    positive normal double), and every start value lies inside."""
    from fmpy import read_model_description

    mds = {n: {v.name: v for v in read_model_description(fmu_dir / f"{n}.fmu").modelVariables} for n in NAMES}
    design = mds["GndscController"]["design"]
    assert (design.type, int(design.min), int(design.max)) == ("Integer", 1, 2)
    assert float(mds["HfvPlant"]["dt_max"].min) == sys.float_info.min and mds["HfvPlant"]["dt_max"].max is None
    assert float(mds["HfvPlant"]["dCL"].min) == -1.0 + 2.0 ** -53      # > -1
    assert float(mds["VelocityPid"]["Kp"].min) == 0.0                  # >= 0
    assert mds["HfvPlant"]["h0"].min is None                           # no range
    for n, variables in mds.items():
        ranged = [v for v in variables.values() if v.min is not None or v.max is not None]
        assert ranged, n
        for v in ranged:
            assert v.causality == "parameter", (n, v.name)
            x = float(v.start)
            assert (v.min is None or float(v.min) <= x) and (v.max is None or x <= float(v.max)), (n, v.name)


def test_set_outside_range_fails_before_running(fmu_dir, tmp_path):
    """--set gndsc.design=7 stops at once: exit 2, one line naming the variable and the range,
    nothing run, no summary."""
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--fmus", str(fmu_dir), "--set", "gndsc.design=7",
                        "--out", str(tmp_path / "r.csv"), "--quiet"], capture_output=True, text=True,
                       timeout=120, env=_env(), cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "gndsc.design = 7" in lines[0] and "[1.0, 2.0]" in lines[0], r.stderr
    assert not (tmp_path / "r.csv").exists()


def test_ssp_parameter_outside_range(fmu_dir):
    """A parameter value in the system description is checked the same way (here plant.dt_max = 0,
    declared > 0), and a value on the bound passes the check."""
    import dataclasses

    import cosim
    from cosim.structure import ParameterBinding, load_system

    system, tmp = load_system(None)
    bad = dataclasses.replace(system, parameters=list(system.parameters) + [ParameterBinding("plant", "dt_max", 0.0)])
    with pytest.raises(cosim.CosimError, match=r"plant\.dt_max = 0\.0: outside the range \(0, inf\)"):
        cosim.Execution(bad, fmu_dir=fmu_dir)
    ok = dataclasses.replace(system, parameters=list(system.parameters) + [ParameterBinding("gndsc", "design", 2,
                                                                                             "Integer")])
    cosim.Execution(ok, fmu_dir=fmu_dir)


@pytest.mark.parametrize("numpy_major", [None, 1], ids=["this-numpy", "numpy-1.x-path"])
def test_quiet_runner_silences_numpy_inside_and_leaves_the_host_settings(numpy_major):
    """The FMUs' calls run with numpy's warnings off and the host keeps its own settings, on both
    paths: the context of numpy >= 2 and the save-and-restore that numpy 1.x needs (there a
    context-local seterr would switch the host's warnings off for good)."""
    import warnings

    import numpy as np

    from fmus.common.core import quiet_runner

    run = quiet_runner(numpy_major)
    big = np.array([1e200])
    before = np.geterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        inside = run(lambda: (big.dot(big), np.geterr()))
        assert inside[0] == np.inf and inside[1]["over"] == "ignore"
        assert not caught, [str(w.message) for w in caught]
        assert np.geterr() == before
        big.dot(big)  # the host's own overflow still warns
    assert [str(w.message) for w in caught] == ["overflow encountered in dot"]
