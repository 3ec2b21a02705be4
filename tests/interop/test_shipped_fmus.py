"""The shipped FMUs run their own bundled code, and that code equals the source maths.

The test process has imported the source package ``fmus`` (conftest builds the FMUs with it), so an
in-process fmpy run may execute the source instead of the FMU's ``resources/``. Two ways are used here
to be sure of what runs:

* a fresh interpreter with only fmpy and no path to the repository (``_fresh``): the FMU can only run
  what it ships;
* a tampered copy of ``HfvPlant.fmu`` (g doubled in the bundled ``model.py``): whatever process runs
  it must show the tampered numbers, also in the test process: each FMU imports only its own bundle,
  under a name unique to its build.

The comparisons are against the source maths (``fmus.hfv_plant.model``, ``cosim.studies.inprocess``), so they
compare the shipped FMU with the source, not the source with itself.
"""
import json
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cosim.studies.inprocess import simulate, with_params
from fmus.hfv_plant.model import PlantParams, integrate
from helpers import rewrite_fmu

ROOT = Path(__file__).resolve().parents[2]
G_TAMPERED = 2 * 32.174
H, N_OPEN = 0.01, 100

# a plain fmpy loop over one FMU (open loop, start-value inputs) or the three (closed loop, dependency
# order: plant outputs -> controllers -> delta_e, Phi -> plant -> all step), printing JSON
_SCRIPT = textwrap.dedent('''
    import json, shutil, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    def open_(path, name):
        md = read_model_description(path)
        d = extract(path)
        f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        return f, {v.name: v.valueReference for v in md.modelVariables}, d

    mode, H, n = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    if mode == "open":
        plant, pv, d = open_(sys.argv[4], "plant")
        plant.exitInitializationMode()
        out = []
        vr = [pv[k] for k in ("V", "h", "alpha", "gamma", "q")]
        for k in range(n + 1):
            out.append(plant.getReal(vr))
            if k < n:
                plant.doStep(k * H, H)
        dirs = [d]
    else:
        design = int(sys.argv[5])
        plant, pv, d1 = open_(sys.argv[4] + "/HfvPlant.fmu", "plant")
        ctrl, cv, d2 = open_(sys.argv[4] + "/GndscController.fmu", "gndsc")
        pid, iv, d3 = open_(sys.argv[4] + "/VelocityPid.fmu", "pid")
        ctrl.setInteger([cv["design"]], [design])
        for f in (plant, ctrl, pid):
            f.exitInitializationMode()
        p_out = [pv[k] for k in ("V", "h", "alpha", "gamma", "q")]
        c_in = [cv[k] for k in ("V", "h", "gamma", "theta", "q")]
        c_out = [cv[k] for k in ("delta_e", "h_r", "m1", "m3", "norm_w1", "norm_w3")]
        out = []
        for k in range(n + 1):
            V, h, alpha, gamma, q = plant.getReal(p_out)
            ctrl.setReal(c_in, [V, h, gamma, alpha + gamma, q])
            pid.setReal([iv["V"]], [V])
            c = ctrl.getReal(c_out)
            Phi = pid.getReal([iv["Phi"]])[0]
            out.append([V, h, alpha, gamma, q] + list(c) + [Phi])
            if k == n:
                break
            plant.setReal([pv["delta_e"], pv["Phi"]], [c[0], Phi])
            for f in (plant, ctrl, pid):
                f.doStep(k * H, H)
        dirs = [d1, d2, d3]
    files = [getattr(m, "__file__", None) for m in list(sys.modules.values())]
    print(json.dumps({"rows": out, "modules": [f for f in files if f]}))
    sys.stdout.flush()
    import os
    os._exit(0)  # skip interpreter teardown (pythonfmu exit-time crash, NTNU-IHB/PythonFMU#228)
''')


def _fresh(tmp_path, *args):
    """Run _SCRIPT in a fresh interpreter that cannot import the repository's sources."""
    script = tmp_path / "loop.py"
    script.write_text(_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    p = subprocess.run([sys.executable, str(script), *map(str, args)], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    data = json.loads(p.stdout.strip().splitlines()[-1])
    return np.array(data["rows"]), data["modules"]


def _check_modules(files):
    """The fresh process loaded the plant maths (a hfv_plant/model.py) from the FMU's bundle and
    nothing from the repository's source tree."""
    assert not [f for f in files if Path(f).resolve().is_relative_to(ROOT)], files
    assert [f for f in files if Path(f).name == "model.py" and Path(f).parent.name == "hfv_plant"], files


def _tampered_copy(fmu_dir, tmp_path):
    """A copy of HfvPlant.fmu whose bundled model.py has g = 2 * 32.174."""
    hits = 0

    def tamper(name, data):
        nonlocal hits
        if not name.endswith("/hfv_plant/model.py"):
            return data
        text, k = re.subn(r"g: float = 32\.174", f"g: float = {G_TAMPERED!r}", data.decode())
        hits += k
        return text.encode()

    dst = rewrite_fmu(fmu_dir / "HfvPlant.fmu", tmp_path / "HfvPlant.fmu", tamper)
    assert hits == 1, "the bundled model.py no longer sets g: float = 32.174"
    return dst


def _open_loop_maths(g=32.174):
    """The source maths of the plant over N_OPEN steps of H with the FMU's start values."""
    from fmus.hfv_plant.model import trim
    p = PlantParams(g=g).coefficients()
    alpha0 = math.radians(3.5)
    de, Phi = trim(7850.0, 86000.0, p)[1:]  # the FMU's input start values (its own model's trim)
    x = (7850.0, 86000.0, alpha0, 0.0, 0.0)
    rows = [x]
    for _ in range(N_OPEN):
        x = integrate(x, de, Phi, H, 0.005, p)
        rows.append(x)
    return np.array(rows)


def test_bundled_model_py_is_what_a_fresh_process_runs(fmu_dir, tmp_path):
    """Fresh interpreter, no repository on the path: the shipped plant equals the source maths bit
    for bit (same operations in the same order, same platform), and the tampered copy gives the
    tampered maths, so the FMU runs its own resources/ and the comparison can fail."""
    shipped, mods = _fresh(tmp_path, "open", H, N_OPEN, fmu_dir / "HfvPlant.fmu")
    _check_modules(mods)
    np.testing.assert_array_equal(shipped, _open_loop_maths())
    tampered, _ = _fresh(tmp_path, "open", H, N_OPEN, _tampered_copy(fmu_dir, tmp_path))
    np.testing.assert_array_equal(tampered, _open_loop_maths(G_TAMPERED))
    # doubling g is visible: after 1 s the flight-path angle differs by ~g/V * 1 s ~ 4e-3 rad
    assert abs(tampered[-1, 3] - shipped[-1, 3]) > 1e-3


def test_tampered_fmu_in_the_test_process(fmu_dir, tmp_path):
    """The tampered copy run by fmpy in this process (where ``fmus`` is imported) must give the
    tampered numbers, not the source's."""
    import fmus  # noqa: F401  (the situation of every test: the source package is imported)
    from fmpy import simulate_fmu
    path = _tampered_copy(fmu_dir, tmp_path)
    r = simulate_fmu(str(path), stop_time=N_OPEN * H, step_size=H, output_interval=H,
                     output=["gamma"])
    expected = _open_loop_maths(G_TAMPERED)[:, 3]
    np.testing.assert_allclose(r["gamma"], expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("design", [1, 2], ids=["indirect", "direct"])
def test_shipped_closed_loop_equals_inprocess_maths(fmu_dir, tmp_path, design):
    """The three shipped FMUs in a fresh process (plain fmpy loop, 20 s, H = 10 ms) against
    ``cosim.studies.inprocess.simulate`` on the source maths: identical bit for bit (README: "(a) and (b)
    trajectories are identical bit for bit"; same operations, same order, same platform).
    20 s covers the switching transient (m1, m3 < 1) and the adaptation."""
    n = 2000
    rows, mods = _fresh(tmp_path, "closed", H, n, fmu_dir, design)
    _check_modules(mods)
    ref = simulate(H=H, stop=n * H, gndsc=with_params(design=design))
    cols = ["V", "h", "alpha", "gamma", "q", "delta_e", "h_r", "m1", "m3", "norm_w1", "norm_w3", "Phi"]
    for j, c in enumerate(cols):
        np.testing.assert_array_equal(rows[:, j], ref[c], err_msg=c)
    assert np.min(ref["m1"]) < 0.5 and np.max(ref["norm_w3"]) > 0  # the comparison covers both


#: every column of the in-process loop and the master's name for it
_INPROCESS_COLUMNS = {"V": "plant.V", "h": "plant.h", "alpha": "plant.alpha", "gamma": "plant.gamma",
                      "theta": "plant.theta", "q": "plant.q", "delta_e": "gndsc.delta_e", "Phi": "pid.Phi",
                      "h_r": "gndsc.h_r", "V_r": "pid.V_r", "m1": "gndsc.m1", "m3": "gndsc.m3",
                      "u1r": "gndsc.u1r", "u3r": "gndsc.u3r", "norm_w1": "gndsc.norm_w1",
                      "norm_w3": "gndsc.norm_w3"}


@pytest.mark.parametrize("step, T", [(0.01, 20.0), (0.001, 5.0)], ids=["10ms", "1ms"])
@pytest.mark.parametrize("design", [1, 2], ids=["indirect", "direct"])
def test_master_equals_inprocess_bit_for_bit(fmu_dir, design, step, T):
    """README, Performance: "(a) and (b) trajectories are identical bit for bit": ``cosim.run`` (the
    fmpy master on the built FMUs) against ``cosim.studies.inprocess.simulate``, every column of the
    in-process loop, 20 s at H = 10 ms and 5 s at H = 1 ms (the FMUs' lazy output evaluation and the
    plant's split forces at another step). Exact equality: any change of operation order in either
    shows here."""
    import cosim
    r = cosim.run(step=step, stop=T, set={"gndsc.design": design}, fmu_dir=str(fmu_dir))
    ref = simulate(H=step, stop=T, gndsc=with_params(design=design))
    np.testing.assert_array_equal(r.time, ref["time"])
    for name, col in _INPROCESS_COLUMNS.items():
        np.testing.assert_array_equal(r[col], ref[name], err_msg=col)
    assert np.min(ref["m1"]) < 0.5 and np.max(ref["norm_w3"]) > 0  # the comparison covers both


_LIBCOSIM = textwrap.dedent('''
    import json, os, sys
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    fmu_dir, stop, h = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    cols = sys.argv[4].split(",")
    log_output_level(CosimLogLevel.WARNING)
    files = {"plant": "HfvPlant", "gndsc": "GndscController", "pid": "VelocityPid"}
    ex = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))
    idx = {c: ex.add_local_slave(CosimLocalSlave(fmu_path=f"{fmu_dir}/{f}.fmu", instance_name=c))
           for c, f in files.items()}
    vrs = {c: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for c, i in idx.items()}
    for a, av, b, bv in [("plant", "V", "gndsc", "V"), ("plant", "h", "gndsc", "h"),
                         ("plant", "gamma", "gndsc", "gamma"), ("plant", "theta", "gndsc", "theta"),
                         ("plant", "q", "gndsc", "q"), ("plant", "V", "pid", "V"),
                         ("gndsc", "delta_e", "plant", "delta_e"), ("pid", "Phi", "plant", "Phi")]:
        assert ex.connect_real_variables(idx[a], vrs[a][av], idx[b], vrs[b][bv]) == 0
    n = int(round(stop / h))
    ts = CosimObserver.create_time_series(buffer_size=n + 10)
    ex.add_observer(ts)
    for c in cols:
        inst, var = c.split(".")
        ts.start_time_series(idx[inst], vrs[inst][var], CosimVariableType.REAL)
    assert ex.simulate_until(int(round(stop * 1e9)))
    out = {}
    for c in cols:
        inst, var = c.split(".")
        _, steps, values = ts.time_series_real_samples(idx[inst], vrs[inst][var], from_step=0, sample_count=n + 1)
        out[c] = [list(steps), list(values)]
    files = [getattr(m, "__file__", None) for m in list(sys.modules.values())]
    print(json.dumps({"series": out, "modules": [f for f in files if f]}))
    sys.stdout.flush()
    os._exit(0)
''')


def test_libcosim_in_a_fresh_process_equals_the_master_bit_for_bit(fmu_dir, tmp_path):
    """libcosim running the shipped FMUs in a fresh interpreter (no repository on the path) against
    the fmpy master's Jacobi scheme in this process, at H = 2^-9 s (exact binary times and steps,
    see test_tool_neutrality.py): bit-equal over 3 s. The fresh process can only run the FMUs'
    bundled code; this process runs whatever its FMUs import, so the equality holds only if the
    shipped code equals the source."""
    pytest.importorskip("libcosimpy")
    import cosim
    cols = ["plant.h", "plant.V", "plant.alpha", "plant.q", "gndsc.delta_e", "pid.Phi"]
    stop, h = 3.0, 2.0 ** -9
    script = tmp_path / "lc.py"
    script.write_text(_LIBCOSIM)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    p = subprocess.run([sys.executable, str(script), str(fmu_dir), str(stop), repr(h), ",".join(cols)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    data = json.loads(p.stdout.strip().splitlines()[-1])
    _check_modules(data["modules"])
    jac = cosim.run(fmu_dir=str(fmu_dir), stop=stop, step=h, scheme="jacobi", record=cols)
    for c in cols:
        steps, values = data["series"][c]
        assert len(steps) >= round(stop / h)
        np.testing.assert_array_equal(np.array(values), jac[c][np.array(steps)], err_msg=c)
