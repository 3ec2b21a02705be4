"""Tool neutrality: the same FMUs and system in other FMI tools give the same answer.

Tools compared
--------------
* this project's fmpy master (``cosim.run``), schemes ``jacobi`` and ``dependency``;
* libcosim (libcosimpy 0.0.6), once connecting the three FMUs itself
  (``CosimExecution.from_step_size`` + ``connect_real_variables``) and once from the ``.ssp`` written
  by ``hfv-cosim export-ssp``;
* ``fmpy.simulate_fmu`` on the plant FMU alone with fixed inputs, against the plain-Python plant model
  (``fmus.hfv_plant.model.integrate``) and against libcosim running the plant alone.

How libcosim initializes (``fixed_step_algorithm::initialize`` in libcosim's source): it applies the
start values, calls ``fmi2SetupExperiment`` + ``fmi2EnterInitializationMode`` on every FMU, then runs
N rounds (N = number of simulators) of "every simulator sets its exposed inputs and reads its outputs,
then every connection is transferred", then ``fmi2ExitInitializationMode`` and one more transfer.
So yes, it exchanges values *during* initialization with the connected inputs, Jacobi-like, for N
rounds, and does no exchange in dependency order. This master instead iterates the exchange in
initialization mode until the values stop changing. Both end at the same consistent point here
because the FMUs compute their initial outputs from the inputs they see (the controllers restart
their prefilters and DSC filters at the measured state until the first doStep) and the plant's
outputs do not depend on its inputs except the diagnostics T, Myy: two Jacobi rounds reach the fixed
point of this loop (plant -> controllers -> plant). The first libcosim sample therefore equals this
master's t = 0 row (asserted below to round-off).

Stepping: libcosim's fixed-step algorithm steps every simulator over [t, t+H], then transfers the
outputs: a controller's output at t+H is computed from the plant output at t (one step of delay
through the direct-feedthrough outputs gndsc.delta_e and pid.Phi). The master's ``jacobi`` scheme has
the same semantics (same exchange, same order of FMI calls per FMU), and at H = 1 ms (the loop is
stable with this delay only at small steps) the two agree to round-off amplified by
the loop. What differs by design: libcosim keeps time in integer nanoseconds and hands the FMU
``to_double_duration(H, t) = double(t + H) - double(t)`` (libcosim ``time.hpp``). At H = 1 ms those
step sizes are 0.001 only up to an ulp (first at k = 9: 9e6 ns -> 0.009000000000000001), while this
master passes exactly 0.001; in the closed loop (high-gain adaptive controller, a sharp transient near
t = 1 s) these 1e-16 relative perturbations grow to 1e-6 .. 1e-4 of a signal's range (delta_e worst,
the value depends on the build), then decay. So the tight comparison is made at H = 2**-9 s =
1953125 ns (~1.95 ms, inside the 1-2 ms range where the Jacobi loop is stable): there every time point
k/512 and every step 1/512 is exact in binary, libcosim's doStep arguments equal the master's, and the
trajectories are asserted **bit-equal**. At H = 1 ms the tolerance is 1e-3 of each signal's range (ten
times the worst value measured, 1.1e-4 for delta_e), and the first 9 samples, before the first ulp-off
step, are asserted bit-equal.

The default ``dependency`` scheme exchanges in dependency order (no extra delay), so it differs from
libcosim by design by the effect of one step of delay in the loop: a first-order O(H) difference.
Asserted at H = 2**-9 s: libcosim-vs-dependency equals the master's own jacobi-vs-dependency
difference exactly (libcosim = jacobi bit for bit), it stays below 5 % of the range for the slow states h, V, alpha (measured h 2.4e-3; the fast q and
delta_e, which ring near the delayed loop's stability limit at ~2 ms, differ by 0.1 and 1.15 of range), and the master's
jacobi-vs-dependency difference of the plant states vanishes with H: halving H from 2**-9 s divides it by at least 1.5
(measured 2-3: first order, a bit more near 2 ms where the delayed loop nears its stability limit).
"""
from __future__ import annotations

import logging
import math
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from helpers import libcosim_collect, libcosim_observe, libcosim_ssp

FMUS = ("HfvPlant", "GndscController", "VelocityPid")
COLS = ["plant.h", "plant.V", "plant.alpha", "plant.q", "gndsc.delta_e", "pid.Phi"]
STOP, H = 3.0, 2.0 ** -9          # 1953125 ns: exact binary time points and steps
H_MS = 0.001
CONNECTIONS = [("plant", "V", "gndsc", "V"), ("plant", "h", "gndsc", "h"), ("plant", "gamma", "gndsc", "gamma"),
               ("plant", "theta", "gndsc", "theta"), ("plant", "q", "gndsc", "q"), ("plant", "V", "pid", "V"),
               ("gndsc", "delta_e", "plant", "delta_e"), ("pid", "Phi", "plant", "Phi")]


def _fmu(fmu_dir, name):
    return str(Path(fmu_dir) / f"{name}.fmu")


def _md_xml(path):
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


# ================================================================================================
# Compliance
# ================================================================================================
@pytest.mark.parametrize("name", FMUS)
def test_fmpy_validate_finds_no_problem(fmu_dir, name):
    from fmpy.validation import validate_fmu

    assert validate_fmu(_fmu(fmu_dir, name)) == []
    r = subprocess.run([sys.executable, "-m", "fmpy", "validate", _fmu(fmu_dir, name)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout, r.stdout + r.stderr


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append(f"{record.levelname}: {record.getMessage()}")


@pytest.mark.parametrize("name", FMUS)
def test_fmu_manipulation_toolbox_checker_finds_no_problem(fmu_dir, name):
    pytest.importorskip("fmu_manipulation_toolbox", reason="pip install fmu-manipulation-toolbox (test extra)")
    from fmu_manipulation_toolbox.checker import OperationGenericCheck, OperationSemanticCheck, get_checkers
    from fmu_manipulation_toolbox.operations import FMU

    log = logging.getLogger("fmu_manipulation_toolbox")
    h = _Collect()
    log.addHandler(h)
    try:
        checkers = [c() for c in get_checkers()]
        assert {type(c) for c in checkers} >= {OperationGenericCheck, OperationSemanticCheck}
        with FMU(_fmu(fmu_dir, name)) as fmu:
            for c in checkers:
                fmu.apply_operation(c)
    finally:
        log.removeHandler(h)
    generic = next(c for c in checkers if isinstance(c, OperationGenericCheck))
    semantic = next(c for c in checkers if isinstance(c, OperationSemanticCheck))
    assert generic.compliant_with_version == "2.0"          # XSD of FMI 2.0: valid
    assert semantic.errors == []                             # FMI 2.0 rules the XSD cannot express
    assert h.records == []


def test_fmutool_cli_check_exits_zero(fmu_dir):
    pytest.importorskip("fmu_manipulation_toolbox", reason="pip install fmu-manipulation-toolbox (test extra)")
    code = "from fmu_manipulation_toolbox.cli.fmutool import fmutool; fmutool()"
    r = subprocess.run([sys.executable, "-c", code, "-input", _fmu(fmu_dir, "HfvPlant"), "-check"],
                       capture_output=True, text=True)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "compliant with FMI-2.0" in out and "No semantic error" in out and "ERROR" not in out


DATETIME = re.compile(r"^\d{4}-(0[1-9]|1[0-2])-(0[1-9]|[12]\d|3[01])T([01]\d|2[0-3]):[0-5]\d:[0-5]\d(\.\d+)?Z$")
GUID = re.compile(r"^\{?[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}\}?$")


@pytest.mark.parametrize("name", FMUS)
def test_model_description_is_meaningful_for_a_parameter_dialog(fmu_dir, name):
    root = _md_xml(_fmu(fmu_dir, name))
    a = root.attrib
    assert a["fmiVersion"] == "2.0"
    assert a["modelName"] == name
    assert GUID.match(a["guid"]), a["guid"]
    assert DATETIME.match(a["generationDateAndTime"]), a["generationDateAndTime"]   # xs:dateTime, UTC "Z"
    assert a.get("variableNamingConvention") in ("flat", "structured")
    for key in ("description", "author", "version", "generationTool", "license"):
        assert a.get(key), key
    cs = root.find("CoSimulation")
    assert cs.get("modelIdentifier") == name
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    assert cs.get("canHandleVariableCommunicationStepSize") == "true"
    units = {u.get("name") for u in root.iter("Unit")}
    assert units and all(u.find("BaseUnit") is not None for u in root.iter("Unit"))
    seen = set()
    for sv in root.find("ModelVariables"):
        n, c = sv.get("name"), sv.get("causality", "local")
        assert n not in seen
        seen.add(n)
        assert sv.get("description"), f"{n}: no description"
        assert c in ("parameter", "input", "output", "local", "calculatedParameter", "independent")
        assert sv.get("variability") in ("constant", "fixed", "tunable", "discrete", "continuous"), n
        typ = sv[0]
        if c in ("parameter", "input"):
            assert typ.get("start") is not None, f"{n}: {c} without start"
        if c == "parameter":
            assert sv.get("variability") in ("fixed", "tunable") and sv.get("initial") == "exact", n
        if c == "output":
            assert sv.get("initial") == "calculated" and typ.get("start") is None, n
        if typ.tag == "Real" and c in ("parameter", "input", "output"):
            u = typ.get("unit")
            assert u, f"{n}: Real {c} without unit"
            assert u in units, f"{n}: unit {u} not in UnitDefinitions"
            if typ.get("start") is not None:
                assert math.isfinite(float(typ.get("start")))
    outs = [i + 1 for i, sv in enumerate(root.find("ModelVariables")) if sv.get("causality") == "output"]
    ms = root.find("ModelStructure")
    assert [int(u.get("index")) for u in ms.find("Outputs")] == outs
    assert {int(u.get("index")) for u in ms.find("InitialUnknowns")} >= set(outs)


# ================================================================================================
# Cross-tool agreement
# ================================================================================================
def libcosim_direct(fmu_dir, stop, h, columns, components=("plant", "gndsc", "pid"), connections=CONNECTIONS,
                    initial=None):
    """libcosim connecting the FMUs itself: one slave per FMU, one connection per linked variable."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    files = {"plant": "HfvPlant", "gndsc": "GndscController", "pid": "VelocityPid"}
    ex = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))
    idx = {}
    for c in components:
        idx[c] = ex.add_local_slave(CosimLocalSlave(fmu_path=_fmu(fmu_dir, files[c]), instance_name=c))
        assert idx[c] >= 0
    vrs = {c: {v.name.decode(): v.reference for v in ex.slave_variables(idx[c])} for c in components}
    for a, av, b, bv in connections:
        assert ex.connect_real_variables(idx[a], vrs[a][av], idx[b], vrs[b][bv]) == 0   # C status: 0 = ok
    for (c, var), value in (initial or {}).items():
        assert ex.real_initial_value(idx[c], vrs[c][var], float(value))
    n = int(round(stop / h))
    ts, refs = libcosim_observe(ex, columns, n)
    assert ex.simulate_until(int(round(stop * 1e9)))
    return libcosim_collect(ts, refs, n)


@pytest.fixture(scope="module")
def runs(fmu_dir):
    pytest.importorskip("libcosimpy")
    lc = libcosim_direct(fmu_dir, STOP, H, COLS)
    jac = cosim.run(fmu_dir=fmu_dir, stop=STOP, step=H, scheme="jacobi", record=COLS)
    dep = cosim.run(fmu_dir=fmu_dir, stop=STOP, step=H, record=COLS)
    return lc, jac, dep


def _rel(a, b, ref):
    return float(np.max(np.abs(a - b)) / (np.ptp(ref) + 1e-300))


def _check_libcosim_samples(lc, res, stop, h):
    n = int(round(stop / h))
    k = len(lc["time"])          # libcosim's time series holds samples 0 .. n-1 after simulate_until(n*H)
    assert k >= n and np.allclose(lc["time"], res.time[:k], rtol=0, atol=1e-12)
    for c in COLS:
        steps, values = lc[c]
        assert list(steps) == list(range(k))
        assert np.all(np.isfinite(values))
        # initialization: libcosim's first sample is the master's consistent initial point
        assert values[0] == res[c][0], c


def test_libcosim_direct_equals_fmpy_master_jacobi_bit_for_bit(runs):
    lc, jac, _ = runs
    _check_libcosim_samples(lc, jac, STOP, H)
    for c in COLS:
        steps, values = lc[c]
        print(f"libcosim vs jacobi (H = 2^-9 s) {c:15s} max|diff| = {np.max(np.abs(values - jac[c][steps])):.3e}")
        assert np.array_equal(values, jac[c][steps]), (c, _rel(values, jac[c][steps], jac[c]))


@pytest.mark.slow
def test_libcosim_direct_matches_fmpy_master_jacobi_at_1ms(fmu_dir):
    pytest.importorskip("libcosimpy")
    stop = 2.0
    lc = libcosim_direct(fmu_dir, stop, H_MS, COLS)
    jac = cosim.run(fmu_dir=fmu_dir, stop=stop, step=H_MS, scheme="jacobi", record=COLS)
    _check_libcosim_samples(lc, jac, stop, H_MS)
    for c in COLS:
        steps, values = lc[c]
        err = _rel(values, jac[c][steps], jac[c])
        print(f"libcosim vs jacobi (H = 1 ms) {c:15s} max|diff|/range = {err:.3e}")
        assert np.array_equal(values[:9], jac[c][:9]), c     # identical until the first ulp-off step size
        assert err <= 1e-3, (c, err)


def test_libcosim_differs_from_dependency_scheme_by_one_step_of_delay(runs, fmu_dir):
    """The dependency scheme has no extra delay: the difference is O(H), by design (see module doc)."""
    lc, jac, dep = runs
    jac2 = cosim.run(fmu_dir=fmu_dir, stop=STOP, step=H / 2, scheme="jacobi", record=COLS)
    dep2 = cosim.run(fmu_dir=fmu_dir, stop=STOP, step=H / 2, record=COLS)
    for c in COLS:
        steps, values = lc[c]
        d_lc = _rel(values, dep[c][steps], dep[c])
        d_1 = _rel(jac[c][steps], dep[c][steps], dep[c])
        s2 = 2 * steps                                     # the same time points at H/2
        d_2 = _rel(jac2[c][s2], dep2[c][s2], dep2[c])
        print(f"libcosim vs dependency {c:15s} {d_lc:.3e} (master jacobi-dependency: H {d_1:.3e}, H/2 {d_2:.3e},"
              f" ratio {d_1 / d_2:.2f})")
        assert d_lc == d_1, c
        assert d_lc > 1e-8, c                               # the schemes really differ
        if c in ("plant.h", "plant.V", "plant.alpha"):    # slow states: a small O(H) amount
            assert d_lc <= 0.05, c
        if c.startswith("plant."):                         # states: vanishes with H, at least ~first order
            assert d_1 / d_2 >= 1.5, (c, d_1 / d_2)
        # the controller outputs (direct feedthrough, sampled at H) have step-dependent transients:
        # their max-norm difference is not monotone in H (delta_e: 1.15 of range at 2^-9 s, 4.3 at 2^-10 s)


def test_libcosim_from_exported_ssp_is_identical_to_direct_libcosim(runs, tmp_path, fmu_dir):
    from cosim.cli import main

    lc, _, _ = runs
    ssp = tmp_path / "hfv.ssp"
    assert main(["export-ssp", str(ssp), "--fmus", str(fmu_dir), "--step", repr(H), "--stop", str(STOP)]) == 0
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
    assert {"SystemStructure.ssd", "resources/HfvPlant.fmu", "resources/GndscController.fmu",
            "resources/VelocityPid.fmu"} <= names
    ls = libcosim_ssp(ssp, STOP, H, COLS)
    for c in COLS:
        assert np.array_equal(ls[c][0], lc[c][0])
        print(f"libcosim ssp vs direct {c:15s} max|diff| = {np.max(np.abs(ls[c][1] - lc[c][1])):.3e}")
        assert np.array_equal(ls[c][1], lc[c][1]), c       # same tool, same wiring, same start values


# ---- the plant alone, fixed inputs ---------------------------------------------------------------
PLANT_STOP, PLANT_H = 2.0, 0.01
PLANT_OUT = ["V", "h", "alpha", "gamma", "q"]


def _plant_inputs(fmu_dir):
    from fmpy import read_model_description

    md = read_model_description(_fmu(fmu_dir, "HfvPlant"))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality in ("input", "parameter")
             and v.type == "Real"}
    # the start values of the inputs are the level-flight trim: add an elevator offset so the
    # trajectory moves (a near-constant trajectory would agree trivially)
    return start, {"delta_e": start["delta_e"] + 0.01, "Phi": start["Phi"]}


@pytest.fixture(scope="module")
def plant_alone(fmu_dir):
    from fmpy import simulate_fmu

    start, inputs = _plant_inputs(fmu_dir)
    r = simulate_fmu(_fmu(fmu_dir, "HfvPlant"), fmi_type="CoSimulation", start_time=0.0, stop_time=PLANT_STOP,
                     output_interval=PLANT_H, start_values={"delta_e": inputs["delta_e"]}, output=PLANT_OUT)
    return start, inputs, r


def test_fmpy_simulate_plant_matches_the_python_model(plant_alone):
    """fmpy.simulate_fmu with fixed inputs vs fmus.hfv_plant.model.integrate on the same time grid.

    fmpy computes each communication point as start + (k+1)*interval and steps by the difference,
    so the reference integrates over exactly those step sizes. Equal up to 1e-12 relative."""
    from fmus.hfv_plant.model import integrate

    start, inputs, r = plant_alone
    n = int(round(PLANT_STOP / PLANT_H))
    assert len(r) == n + 1
    t = np.array([k * PLANT_H for k in range(n + 1)])
    assert np.allclose(r["time"], t, rtol=0, atol=1e-12)
    x = (start["V0"], start["h0"], start["alpha0"], start["gamma0"], start["q0"])
    ref = [x]
    for k in range(n):
        x = integrate(x, inputs["delta_e"], inputs["Phi"], (k + 1) * PLANT_H - k * PLANT_H, start["dt_max"])
        ref.append(x)
    ref = np.array(ref)
    assert np.ptp(ref[:, 3]) > 1e-4            # gamma moves: the comparison is not trivial
    for j, name in enumerate(PLANT_OUT):
        err = float(np.max(np.abs(r[name] - ref[:, j]) / np.maximum(np.abs(ref[:, j]), 1.0)))
        print(f"fmpy simulate vs model {name:6s} {err:.3e}")
        assert err <= 1e-12, (name, err)


def test_fmpy_simulate_plant_matches_libcosim_plant_alone(plant_alone, fmu_dir):
    """libcosim with the plant alone and the same fixed input (set as an initial value).

    libcosim steps over ns-exact intervals (k * 1e7 ns -> the double k*0.01), fmpy by differences of
    start + k*interval: the step sizes differ by ulps, so the trajectories agree to round-off (1e-12)."""
    pytest.importorskip("libcosimpy")
    start, inputs, r = plant_alone
    lc = libcosim_direct(fmu_dir, PLANT_STOP, PLANT_H, [f"plant.{n}" for n in PLANT_OUT],
                         components=("plant",), connections=[],
                         initial={("plant", "delta_e"): inputs["delta_e"]})
    for name in PLANT_OUT:
        steps, values = lc[f"plant.{name}"]
        err = float(np.max(np.abs(values - r[name][steps]) / np.maximum(np.abs(r[name][steps]), 1.0)))
        print(f"libcosim plant vs fmpy simulate {name:6s} {err:.3e}")
        assert err <= 1e-12, (name, err)


# ================================================================================================
# Rollback: get state, step H, set state, two steps H/2 == two steps H/2 taken directly
# ================================================================================================
ROLLBACK_INPUTS = {
    "HfvPlant": lambda k, x: {"delta_e": x["delta_e"] + 0.02 * math.sin(0.7 * k), "Phi": x["Phi"] + 0.05 * math.cos(0.3 * k)},
    "GndscController": lambda k, x: {"V": 7850.0 + 3.0 * k, "h": 86000.0 + 20.0 * math.sin(0.5 * k),
                                     "gamma": 0.001 * math.sin(k), "theta": 0.06 + 0.002 * math.cos(k),
                                     "q": 0.001 * math.sin(0.3 * k)},
    "VelocityPid": lambda k, x: {"V": 7850.0 + 5.0 * math.sin(0.4 * k)},
}


def _slave(fmu_dir, name, unzipdirs):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path = _fmu(fmu_dir, name)
    md = read_model_description(path)
    if name not in unzipdirs:
        unzipdirs[name] = extract(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdirs[name], modelIdentifier=name,
                  instanceName=f"{name}_{len(unzipdirs)}_{id(md)}")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "input"}
    return s, vr, outs, start


@pytest.mark.parametrize("name", FMUS)
def test_rollback_reproduces_the_smaller_steps_bit_for_bit(fmu_dir, name):
    unzip = {}
    a, vr, outs, start = _slave(fmu_dir, name, unzip)     # rejects every big step, then takes H/2 twice
    b, _, _, _ = _slave(fmu_dir, name, unzip)             # takes H/2 twice directly
    # plant: 3 RK4 substeps of 5 ms for H, 2 of 3.75 ms for H/2: the big step really differs
    h = 0.015 if name == "HfvPlant" else 0.01
    t = 0.0
    try:
        for k in range(15):
            u = ROLLBACK_INPUTS[name](k, start)
            for s in (a, b):
                s.setReal([vr[n] for n in u], list(u.values()))
            before = a.getFMUstate()
            a.doStep(t, h)
            big = a.getReal(outs)
            a.setFMUstate(before)
            a.freeFMUstate(before)
            assert a.getReal(outs) == b.getReal(outs)       # restored: outputs as before the step
            for s in (a, b):
                s.doStep(t, h / 2)
            assert a.getReal(outs) == b.getReal(outs), k
            for s in (a, b):
                s.doStep(t + h / 2, h / 2)
            ya, yb = a.getReal(outs), b.getReal(outs)
            assert ya == yb, (k, [x - y for x, y in zip(ya, yb)])     # bit-equal
            assert all(math.isfinite(v) for v in ya)
            t += h
        # the rejected big steps did something (so the rollback is not vacuous)
        assert big != ya
    finally:
        for s in (a, b):
            s.terminate()
            s.freeInstance()


# ================================================================================================
# Importer-side requirements: a missing run-time package is a clear logged error, not a crash
# ================================================================================================
_MISSING = textwrap.dedent(r"""
    import sys, importlib.abc
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path, blocked = sys.argv[1], sys.argv[2]
    md = read_model_description(path)
    d = extract(path)

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, p=None, target=None):
            if fullname == blocked or fullname.startswith(blocked + "."):
                raise ModuleNotFoundError(f"No module named '{fullname}'", name=fullname)
            return None

    # fmpy itself needs numpy: it is loaded already; from here on the FMU's Python code sees no
    # `blocked` package, as on a machine where it is not installed
    for m in [m for m in sys.modules if m == blocked or m.startswith(blocked + ".")]:
        del sys.modules[m]
    sys.meta_path.insert(0, Block())

    import ctypes
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    def logger(env, instance, status, category, message):
        print(f"FMU LOG [{status}]:", message.decode("utf-8", "replace"), flush=True)

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(cb))

    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="x")
    try:
        s.instantiate(loggingOn=True, callbacks=cb)
    except Exception as e:
        print("INSTANTIATE FAILED:", e, flush=True)
        sys.exit(3)
    print("INSTANTIATED", flush=True)
""")


@pytest.mark.parametrize("name,blocked", [("HfvPlant", "numpy"), ("VelocityPid", "numpy"),
                                          ("GndscController", "numpy")])
def test_missing_runtime_package_fails_cleanly(fmu_dir, name, blocked, tmp_path):
    """numpy is imported when the FMU is instantiated (the FMUs' only requirement outside the standard
    library; without scipy they run: tests/fmus/test_fmu_runtime.py). Without it fmi2Instantiate returns
    NULL: no segfault, the process goes on, and the Python traceback naming the missing module
    reaches stderr (and the FMI logger)."""
    r = subprocess.run([sys.executable, "-c", _MISSING, _fmu(fmu_dir, name), blocked],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    out = r.stdout + r.stderr
    print(out)
    assert r.returncode == 3, out                            # a handled failure, not a signal
    assert "INSTANTIATE FAILED" in r.stdout
    assert f"No module named '{blocked}" in out, out        # the cause is named
    assert "need numpy>=1.26 in the Python 3.11" in out, out  # and what to install
