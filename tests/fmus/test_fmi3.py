"""The FMI 3.0 set (``hfv-cosim build --fmi-version 3``, pythonfmu3): the same declarations as the
FMI 2.0 set, valid FMI 3.0, the same numbers alone and in the closed loop (bit for bit), mixed
systems, FMU state, bad input, the CLI and the exit status of fresh processes."""
import json
import math
import os
import re
import subprocess
import sys
import textwrap
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

import cosim
from cosim.errors import CosimError

ROOT = Path(__file__).resolve().parents[2]
NAMES = ("HfvPlant", "GndscController", "VelocityPid")
ABORT = re.compile(r"corrupted|free\(\)|double free|Aborted|core dumped|Segmentation", re.I)
FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def _md(path):
    return read_model_description(str(path), validate=False)


# ---- the model descriptions -------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_valid_fmi3(fmu3_dir, name):
    """fmpy's validator finds no problem; FMI 3.0 co-simulation with FMU state get/set/serialize."""
    from fmpy.validation import validate_fmu

    path = fmu3_dir / f"{name}.fmu"
    assert validate_fmu(str(path)) == []
    md = _md(path)
    assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == name
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.generationTool.startswith("PythonFMU3")


@pytest.mark.parametrize("name", NAMES)
def test_same_declarations_as_fmi2(fmu_dir, fmu3_dir, name):
    """Every FMI 2.0 variable is in the FMI 3.0 FMU, in the same order, with the same causality,
    variability, unit, start, min, max and description, of the corresponding type; the only addition
    is FMI 3.0's independent variable ``time``. Output dependencies and initial-unknown dependencies
    name the same variables; the units have the same base units and factors."""
    m2, m3 = _md(fmu_dir / f"{name}.fmu"), _md(fmu3_dir / f"{name}.fmu")
    v3 = [v for v in m3.modelVariables if v.name != "time"]
    (t,) = [v for v in m3.modelVariables if v.name == "time"]
    assert t.causality == "independent" and t.type == "Float64"
    assert [v.name for v in m2.modelVariables] == [v.name for v in v3]
    for a, b in zip(m2.modelVariables, v3):
        assert FMI3_TYPE[a.type] == b.type, a.name
        for attr in ("causality", "variability", "initial", "description", "min", "max"):
            assert getattr(a, attr) == getattr(b, attr), (a.name, attr)
        assert a.unit == b.unit, a.name
        if a.start is not None or b.start is not None:
            assert str(a.start).lower() == str(b.start).lower(), a.name
    for kind in ("outputs", "initialUnknowns"):
        d2 = {u.variable.name: sorted(d.name for d in u.dependencies) for u in getattr(m2, kind)}
        d3 = {u.variable.name: sorted(d.name for d in u.dependencies) for u in getattr(m3, kind)}
        assert d2 == d3, kind
    # sampled controllers: outputs with direct feedthrough are declared
    if name == "GndscController":
        d3 = {u.variable.name: [d.name for d in u.dependencies] for u in m3.outputs}
        assert sorted(d3["delta_e"]) == sorted(["V", "h", "gamma", "theta", "q"]) and d3["h_r"] == []
    units2 = {u.name: (u.baseUnit.kg, u.baseUnit.m, u.baseUnit.s, u.baseUnit.rad, u.baseUnit.factor)
              for u in m2.unitDefinitions}
    units3 = {u.name: (u.baseUnit.kg, u.baseUnit.m, u.baseUnit.s, u.baseUnit.rad, u.baseUnit.factor)
              for u in m3.unitDefinitions}
    assert units2 == units3 and units2["ft/s"] == (0, 1, -1, 0, 0.3048)


def test_bundle_is_the_same_package_for_fmi3(fmu3_dir):
    """The FMI 3.0 bundle is the ``fmus`` package under the build's unique name, FMI_VERSION = 3, and
    its entry file is the stable loader on pythonfmu3's base class."""
    with zipfile.ZipFile(fmu3_dir / "HfvPlant.fmu") as z:
        entry = json.loads(z.read("resources/hfv_cosim_entry.json"))
        init = z.read(f"resources/{entry['package']}/__init__.py").decode()
        loader = z.read("resources/HfvPlant.py").decode()
        model = z.read(f"resources/{entry['package']}/hfv_plant/HfvPlant.py").decode()
    assert entry["package"] == "hfv_cosim_HfvPlant_" + entry["guid"].replace("-", "")
    assert _md(fmu3_dir / "HfvPlant.fmu").guid == entry["guid"]  # the instantiationToken
    assert re.search(r"^FMI_VERSION = 3$", init, re.M) and f"BUILD_GUID = '{entry['guid']}'" in init
    assert "class HfvPlant(Fmi3Slave):" in loader and "from pythonfmu3 import Fmi3Slave" in loader
    assert model == (ROOT / "fmus" / "hfv_plant" / "HfvPlant.py").read_text()  # the same source file


# ---- each FMU alone ------------------------------------------------------------------------------
def _pair(fmu_dir, fmu3_dir, name):
    m2, m3 = _md(fmu_dir / f"{name}.fmu"), _md(fmu3_dir / f"{name}.fmu")
    s2 = FMU2Slave(guid=m2.guid, unzipDirectory=extract(str(fmu_dir / f"{name}.fmu")), modelIdentifier=name,
                   instanceName="a2")
    s3 = FMU3Slave(guid=m3.guid, unzipDirectory=extract(str(fmu3_dir / f"{name}.fmu")), modelIdentifier=name,
                   instanceName="a3")
    s2.instantiate()
    s3.instantiate(logMessage=lambda *a: None)
    s2.setupExperiment(startTime=0.0)
    s2.enterInitializationMode()
    s3.enterInitializationMode(startTime=0.0)
    return (m2, s2), (m3, s3)


@pytest.mark.parametrize("name", NAMES)
def test_alone_equal_to_fmi2(fmu_dir, fmu3_dir, name):
    """Each FMU alone, its inputs driven by the same sinusoids about their start values for 2 s at
    10 ms: every output of the FMI 3.0 FMU equals the FMI 2.0 one bit for bit at every point."""
    (m2, s2), (m3, s3) = _pair(fmu_dir, fmu3_dir, name)
    vr2 = {v.name: v.valueReference for v in m2.modelVariables}
    vr3 = {v.name: v.valueReference for v in m3.modelVariables}
    inputs = [v for v in m2.modelVariables if v.causality == "input"]
    outputs = [v.name for v in m2.modelVariables if v.causality == "output"]
    s2.exitInitializationMode()
    s3.exitInitializationMode()
    t, h = 0.0, 0.01
    for n in range(200):
        u = [float(v.start) * (1 + 1e-3 * math.sin(0.7 * n * h + k)) + 1e-3 * math.cos(n * h)
             for k, v in enumerate(inputs)]
        s2.setReal([vr2[v.name] for v in inputs], u)
        s3.setFloat64([vr3[v.name] for v in inputs], u)
        y2 = s2.getReal([vr2[o] for o in outputs])
        y3 = s3.getFloat64([vr3[o] for o in outputs])
        assert y2 == y3, (name, t)
        s2.doStep(t, h)
        s3.doStep(t, h)
        t = (n + 1) * h
    assert s3.getFloat64([vr3["time"]])[0] == t  # the FMU's time
    for s in (s2, s3):
        s.terminate()
        s.freeInstance()


def test_state_serialize_replay(fmu3_dir):
    """Full FMU state: save the controller's state at 0.5 s, serialize and deserialize it, go on to
    1 s, restore it: the replay is identical bit for bit (NN weights and filters included)."""
    path = fmu3_dir / "GndscController.fmu"
    md = _md(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    s = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="GndscController",
                  instanceName="g")
    s.instantiate(logMessage=lambda *a: None)
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()

    def go(n0, n1):
        rows = []
        for n in range(n0, n1):
            s.setFloat64([vr["h"], vr["gamma"]], [86000.0 + 2.0 * n, 1e-4 * math.sin(n / 7)])
            rows.append(s.getFloat64([vr[o] for o in outs]))
            s.doStep(n * 0.01, 0.01)
        return rows

    go(0, 50)
    blob = s.serializeFMUState(s.getFMUState())
    first = go(50, 100)
    state = s.deserializeFMUState(blob)
    s.setFMUState(state)
    assert s.getFloat64([vr["time"]])[0] == 0.5
    assert go(50, 100) == first
    assert first[-1][outs.index("norm_w1")] > 0  # the weights did move
    s.freeFMUState(state)
    s.terminate()
    s.freeInstance()


def test_bad_input_refused_without_fatal(fmu3_dir):
    """A non-finite input is logged as an error naming it; doStep returns discard (not fatal) until
    it is corrected; an impossible parameter pair is refused at the first doStep the same way."""
    path = fmu3_dir / "GndscController.fmu"
    md = _md(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log = []
    s = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="GndscController",
                  instanceName="g")
    s.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: log.append((status, msg.decode())))
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    s.setFloat64([vr["h"]], [math.nan])
    assert any(st == 3 and "input h = nan" in m for st, m in log)
    with pytest.raises(FMICallException) as e:
        s.doStep(0.0, 0.01)
    assert e.value.status == 2  # fmi3Discard
    s.setFloat64([vr["h"]], [86000.0])
    s.doStep(0.0, 0.01)  # usable again
    s.terminate()
    s.freeInstance()

    log.clear()
    s = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="GndscController",
                  instanceName="g2")
    s.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: log.append((status, msg.decode())))
    s.enterInitializationMode(startTime=0.0)
    s.setFloat64([vr["r_i1"], vr["r_i2"]], [0.95, 0.9])
    s.exitInitializationMode()
    with pytest.raises(FMICallException) as e:
        s.doStep(0.0, 0.01)
    assert e.value.status == 2 and any("r_i1" in m for _, m in log)
    s.terminate()
    s.freeInstance()


# ---- the master: closed loop, mixed systems, schemes, rollback ---------------------------------
def _equal(a, b):
    assert a.columns == b.columns
    bad = [c for c in a.columns if not np.array_equal(np.asarray(a[c]), np.asarray(b[c]))]
    assert not bad, bad


def test_closed_loop_fmi3_equals_fmi2_short(fmu_dir, fmu3_dir):
    """The closed loop of the FMI 3.0 set equals the FMI 2.0 one bit for bit (5 s at 10 ms), and it
    does track: the altitude follows the prefiltered command."""
    r3 = cosim.run(stop=5, step=0.01, fmu_dir=fmu3_dir, fmi_version=3)
    r2 = cosim.run(stop=5, step=0.01, fmu_dir=fmu_dir, fmi_version=2)
    _equal(r2, r3)
    assert len(r3.time) == 501 and np.max(np.abs(r3["gndsc.e_h"])) < 50


@pytest.mark.slow
@pytest.mark.parametrize("H, stop", [(0.01, 100.0), (0.001, 10.0)])
def test_closed_loop_fmi3_equals_fmi2(fmu_dir, fmu3_dir, H, stop):
    """Bit for bit at 10 ms (the whole 100 s scenario, indirect design) and at 1 ms (10 s)."""
    _equal(cosim.run(stop=stop, step=H, fmu_dir=fmu_dir), cosim.run(stop=stop, step=H, fmu_dir=fmu3_dir))


@pytest.fixture(scope="module")
def mixed_dirs(fmu_dir, fmu3_dir, tmp_path_factory):
    """Two mixed folders: FMI 3.0 plant and PID with the FMI 2.0 controller, and the reverse."""
    out = []
    for k, three in enumerate(({"HfvPlant", "VelocityPid"}, {"GndscController"})):
        d = tmp_path_factory.mktemp(f"mixed{k}")
        for n in NAMES:
            os.symlink((fmu3_dir if n in three else fmu_dir) / f"{n}.fmu", d / f"{n}.fmu")
        out.append(d)
    return out


def test_mixed_system(fmu_dir, mixed_dirs):
    """A system mixing FMI 2.0 and 3.0 components runs as the all-FMI 2.0 one, bit for bit, under
    every scheme (Jacobi and Gauss-Seidel with the controller at twice the base step)."""
    r2 = cosim.run(stop=2, step=0.01, fmu_dir=fmu_dir)
    for d in mixed_dirs:
        _equal(r2, cosim.run(stop=2, step=0.01, fmu_dir=d))
    for scheme in ("jacobi", "gauss-seidel"):
        kw = dict(stop=1, step=0.01, scheme=scheme, fmu_steps={"gndsc": 0.02})
        _equal(cosim.run(fmu_dir=fmu_dir, **kw), cosim.run(fmu_dir=mixed_dirs[0], **kw))
    with pytest.raises(CosimError, match=r"is FMI 2\.0, expected FMI 3\.0"):
        cosim.run(stop=1, fmu_dir=mixed_dirs[0], fmi_version=3)


def test_rollback_fmi3(fmu_dir, fmu3_dir):
    """Rollback (FMU state get/set every step, step doubling) on the FMI 3.0 set: the same accepted and
    rejected steps and the same result as on the FMI 2.0 set; with every step rejected down to H/4 it
    is the plain run at H/4."""
    kw = dict(stop=0.5, step=0.01, rollback_tol=1e-3, min_step=0.0025)
    a, b = cosim.run(fmu_dir=fmu_dir, **kw), cosim.run(fmu_dir=fmu3_dir, **kw)
    _equal(a, b)
    assert a.stats["rollback"]["rejected"] == b.stats["rollback"]["rejected"] > 0
    tiny = cosim.run(fmu_dir=fmu3_dir, stop=0.2, step=0.01, rollback_tol=1e-300, min_step=0.0025)
    plain = cosim.run(fmu_dir=fmu3_dir, stop=0.2, step=0.0025, output_interval=0.01)
    _equal(tiny, plain)


def test_sensitivity_ladder_on_fmi3(fmu_dir, fmu3_dir):
    """The step-size ladder (direct design, 1 s, H = 5, 10, 20 ms) on the FMI 3.0 set gives the
    FMI 2.0 set's numbers; the error grows with H."""
    from cosim.studies import sensitivity as S

    kw = dict(steps=[0.005, 0.01, 0.02], stop=1.0, kinds=["communication"])
    (l3,) = S.sensitivity("direct", fmu_dir=fmu3_dir, **kw)
    (l2,) = S.sensitivity("direct", fmu_dir=fmu_dir, **kw)
    h3 = [r["h_max"] for r in l3.rows]
    assert h3 == [r["h_max"] for r in l2.rows]
    assert h3[0] == 0.0 < h3[1] < h3[2]


# ---- the CLI -------------------------------------------------------------------------------------
def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=600)


def test_cli_run_and_export_fmi3(fmu_dir, fmu3_dir, tmp_path):
    """``run --fmi-version 3 --fmus DIR``, ``export-ssp --fmi-version 3`` (its FMUs are FMI 3.0, and
    running the .ssp gives the same rows), and a folder of FMI 2.0 files refused in one line."""
    r = _cli("run", "--fmi-version", "3", "--fmus", fmu3_dir, "--stop", "0.5", "--out", tmp_path / "a.csv", "--quiet")
    assert r.returncode == 0, r.stderr
    r = _cli("export-ssp", tmp_path / "x.ssp", "--fmi-version", "3", "--fmus", fmu3_dir, "--stop", "0.5")
    assert r.returncode == 0, r.stderr
    with zipfile.ZipFile(tmp_path / "x.ssp") as z:
        for n in NAMES:
            z.extract(f"resources/{n}.fmu", tmp_path / "ssp")
    assert all(_md(tmp_path / "ssp" / "resources" / f"{n}.fmu").fmiVersion == "3.0" for n in NAMES)
    r = _cli("run", "--system", tmp_path / "x.ssp", "--out", tmp_path / "b.csv", "--quiet")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
    r = _cli("run", "--fmi-version", "3", "--fmus", fmu_dir, "--stop", "0.1", "--out", tmp_path / "c.csv")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("hfv-cosim run: error: plant: FMU ")
    assert "is FMI 2.0, expected FMI 3.0" in r.stderr and "--fmi-version 3" in r.stderr


def test_cli_describe_fmi3(fmu_dir, fmu3_dir):
    """``describe`` reads FMI 3.0 model descriptions: the FMI 2.0 table's rows with Float64/Int32 for
    Real/Integer, plus the row of ``time``."""
    r2 = _cli("describe", "--fmus", fmu_dir, "--format", "csv")
    r3 = _cli("describe", "--fmus", fmu3_dir, "--format", "csv")
    assert r2.returncode == 0 and r3.returncode == 0, r2.stderr + r3.stderr
    rows3 = [line for line in r3.stdout.splitlines() if ",time,independent," not in line]
    assert len(rows3) == len(r3.stdout.splitlines()) - 3  # one time row per FMU
    conv = [line.replace(",Real,", ",Float64,").replace(",Integer,", ",Int32,") for line in r2.stdout.splitlines()]
    assert rows3 == conv


def test_cli_build_fmi3(tmp_path):
    """``hfv-cosim build --fmi-version 3 --out DIR`` writes the three FMI 3.0 FMUs."""
    r = _cli("build", "--fmi-version", "3", "--out", tmp_path / "f3")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "f3").glob("*.fmu")) == sorted(f"{n}.fmu" for n in NAMES)
    assert all(_md(tmp_path / "f3" / f"{n}.fmu").fmiVersion == "3.0" for n in NAMES)


# ---- exit status ---------------------------------------------------------------------------------
_LIFE3 = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave
fmu = sys.argv[1]
md = read_model_description(fmu)
d = extract(fmu)
for k in range(2):
    s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=f"i{k}")
    s.instantiate(logMessage=lambda *a: None)
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    for n in range(50):
        s.doStep(n * 0.01, 0.01)
    st = s.getFMUState(); s.serializeFMUState(st); s.setFMUState(st); s.freeFMUState(st)
    s.terminate()
    s.freeInstance()
print("DONE", flush=True)
"""

_MIXED_LIFE = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
out = []
for fmu in sys.argv[1:]:       # the FMI 2.0 and the FMI 3.0 build of one model, in one process
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    if md.fmiVersion == "3.0":
        s = FMU3Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier="HfvPlant", instanceName="b")
        s.instantiate(logMessage=lambda *a: None); s.enterInitializationMode(startTime=0.0)
        get = s.getFloat64
    else:
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier="HfvPlant", instanceName="a")
        s.instantiate(); s.setupExperiment(startTime=0.0); s.enterInitializationMode()
        get = s.getReal
    s.exitInitializationMode()
    for n in range(100):
        s.doStep(n * 0.01, 0.01)
    out.append(repr(get([vr["h"], vr["q"]])))
    s.terminate(); s.freeInstance()
print("H", *out, flush=True)
print("DONE", flush=True)
"""


def _python(code, *args, repo=True, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if not repo:  # a fresh interpreter that cannot see this repository
        env.pop("PYTHONPATH")
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *map(str, args)], capture_output=True,
                          text=True, timeout=300, env=env, cwd=cwd)


@pytest.mark.slow
def test_no_crash_at_exit_fmi3(fmu3_dir):
    """20 fresh processes per FMI 3.0 FMU: two instances, steps, FMU state, terminate, free: exit 0."""
    jobs = [fmu3_dir / f"{n}.fmu" for n in NAMES for _ in range(20)]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda p: _python(_LIFE3, p), jobs))
    bad = [(p.name, r.returncode, (r.stdout + r.stderr)[-300:]) for p, r in zip(jobs, results)
           if r.returncode != 0 or "DONE" not in r.stdout or ABORT.search(r.stderr)]
    assert not bad, bad


@pytest.mark.parametrize("order", [(2, 3), (3, 2)])
def test_fmi2_and_fmi3_builds_in_one_process(fmu_dir, fmu3_dir, order):
    """The FMI 2.0 and the FMI 3.0 HfvPlant in one process, in either order (pythonfmu and pythonfmu3
    cache the entry module by the same name): both run, give the same state after 1 s, and the
    process exits 0."""
    paths = {2: fmu_dir / "HfvPlant.fmu", 3: fmu3_dir / "HfvPlant.fmu"}
    r = _python(_MIXED_LIFE, *[paths[v] for v in order])
    assert r.returncode == 0 and "DONE" in r.stdout and not ABORT.search(r.stderr), r.stdout + r.stderr
    a, b = re.search(r"^H (.*)$", r.stdout, re.M).group(1).split("] [")
    assert a + "]" == "[" + b


_NO_PYTHONFMU = """
import sys
class Block:                      # as on a machine with pythonfmu3 only
    def find_spec(self, fullname, path=None, target=None):
        if fullname == "pythonfmu" or fullname.startswith("pythonfmu."):
            raise ModuleNotFoundError(f"No module named {fullname!r}", name=fullname)
        return None
sys.meta_path.insert(0, Block())
from fmpy import simulate_fmu
for path in sys.argv[1:]:
    r = simulate_fmu(path, stop_time=0.05, output_interval=0.01)
    assert len(r) == 6, len(r)
assert "pythonfmu" not in sys.modules and "fmus" not in sys.modules
print("DONE", flush=True)
"""


def test_fmi3_needs_no_pythonfmu(fmu3_dir, tmp_path):
    """The FMI 3.0 FMUs run (fmpy's simulate_fmu, each after the other in one process, in a fresh
    interpreter that cannot see this repository) where the FMI 2.0 library pythonfmu cannot be
    imported: they carry pythonfmu3 and their own code, and import only the FMI 3.0 mapping."""
    r = _python(_NO_PYTHONFMU, *[fmu3_dir / f"{n}.fmu" for n in NAMES], repo=False, cwd=tmp_path)
    assert r.returncode == 0 and "DONE" in r.stdout, r.stdout + r.stderr


def test_time_checks_fmi3(fmu3_dir):
    """pythonfmu3 0.3.4 does not pass the start time on: the first doStep's communication point is the
    start (a run from t = 5 s works and equals the FMI 2.0 run), and every later step must start at the
    FMU's time (a wrong communication point is refused with discard; the FMU stays usable)."""
    path = fmu3_dir / "VelocityPid.fmu"
    md = _md(path)
    log = []
    s = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="VelocityPid", instanceName="p")
    s.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: log.append(msg.decode()))
    s.enterInitializationMode(startTime=5.0)
    s.exitInitializationMode()
    s.doStep(5.0, 0.01)
    with pytest.raises(FMICallException) as e:
        s.doStep(5.0, 0.01)
    assert e.value.status == 2 and any("expected the FMU's current time 5.01 s" in m for m in log)
    s.doStep(5.01, 0.01)
    s.terminate()
    s.freeInstance()


def test_start_time_fmi3(fmu_dir, fmu3_dir):
    """The closed loop from t = 5 s to 6 s: the FMI 3.0 set equals the FMI 2.0 set bit for bit."""
    kw = dict(start=5.0, stop=6.0, step=0.01)
    _equal(cosim.run(fmu_dir=fmu_dir, **kw), cosim.run(fmu_dir=fmu3_dir, **kw))
