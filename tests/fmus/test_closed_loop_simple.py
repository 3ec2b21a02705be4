"""The paper's closed loop (Section VI) as a plain fmpy loop of the three FMUs, no master.

At every communication point the values move in dependency order: plant outputs (no feedthrough)
-> controller and PID inputs -> delta_e and Phi (direct feedthrough) -> plant inputs; then all three
FMUs step over H. Commands: +1000 ft (h_cmd = 87000) and +400 ft/s (V_cmd = 8250), the FMUs' start
values. One 100 s run per design.
"""
import math
import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmus.hfv_plant.model import trim

pytestmark = pytest.mark.slow  # closed-loop runs of 50-100 s

H = 0.01
T_END = 100.0
DEG = math.pi / 180.0
PLANT_OUT = ["V", "h", "alpha", "gamma", "theta", "q"]
CTRL_OUT = ["delta_e", "h_r", "m1", "m3", "norm_w1", "norm_w3"]


def _open(path, name):
    md = read_model_description(path)
    d = extract(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, d


@pytest.fixture(scope="module", params=[1, 2], ids=["indirect", "direct"])
def run(request, fmu_dir):
    design = request.param
    plant, pv, d1 = _open(str(fmu_dir / "HfvPlant.fmu"), "plant")
    ctrl, cv, d2 = _open(str(fmu_dir / "GndscController.fmu"), "ctrl")
    pid, iv, d3 = _open(str(fmu_dir / "VelocityPid.fmu"), "pid")
    for f in (plant, ctrl, pid):
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
    ctrl.setInteger([cv["design"]], [design])
    for f in (plant, ctrl, pid):
        f.exitInitializationMode()
    p_out = [pv[n] for n in PLANT_OUT]
    c_in = [cv[n] for n in ("V", "h", "gamma", "theta", "q")]
    c_out = [cv[n] for n in CTRL_OUT]
    i_in, i_out = [iv["V"]], [iv["Phi"]]
    p_in = [pv["delta_e"], pv["Phi"]]
    n = int(round(T_END / H))
    t = np.arange(n + 1) * H
    X = np.empty((n + 1, len(PLANT_OUT)))
    C = np.empty((n + 1, len(CTRL_OUT)))
    P = np.empty(n + 1)
    try:
        for k in range(n + 1):
            y = plant.getReal(p_out)
            V, h, alpha, gamma, theta, q = y
            ctrl.setReal(c_in, [V, h, gamma, theta, q])
            pid.setReal(i_in, [V])
            c = ctrl.getReal(c_out)
            Phi = pid.getReal(i_out)[0]
            X[k], C[k], P[k] = y, c, Phi
            if k == n:
                break
            plant.setReal(p_in, [c[0], Phi])
            tk = k * H
            for f in (plant, ctrl, pid):
                f.doStep(tk, H)
    finally:
        for f in (plant, ctrl, pid):
            f.terminate()
            f.freeInstance()
        for d in (d1, d2, d3):
            shutil.rmtree(d, ignore_errors=True)
    return dict(t=t, X=X, C=C, Phi=P, design=design)


def col(r, name):
    if name in PLANT_OUT:
        return r["X"][:, PLANT_OUT.index(name)]
    return r["C"][:, CTRL_OUT.index(name)]


def test_start_is_the_paper_initial_state(run):
    # V0 = 7850 ft/s, h0 = 86000 ft, alpha0 = 3.5 deg, gamma0 = q0 = 0 (Section VI)
    np.testing.assert_allclose(run["X"][0], [7850.0, 86000.0, 3.5 * DEG, 0.0, 3.5 * DEG, 0.0], rtol=1e-15)
    assert col(run, "h_r")[0] == 86000.0


def test_final_tracking(run):
    h, V = col(run, "h")[-1], col(run, "V")[-1]
    assert abs(h - 87000.0) < 5.0, h
    assert abs(V - 8250.0) < 2.0, V


def test_altitude_error_bounded(run):
    e = col(run, "h") - col(run, "h_r")
    assert np.max(np.abs(e)) < 50.0, np.max(np.abs(e))


def test_switching_signals(run):
    t = run["t"]
    m1, m3 = col(run, "m1"), col(run, "m3")
    late = t >= 50.0
    assert np.min(m1[late]) > 0.999 and np.min(m3[late]) > 0.999
    # the pitch rate leaves its window early on: m3 is off at some time in the first 15 s
    assert np.min(m3[t <= 15.0]) < 1.0
    assert np.all((m1 >= 0) & (m1 <= 1)) and np.all((m3 >= 0) & (m3 <= 1))


def test_states_finite_and_bounded(run):
    assert np.all(np.isfinite(run["X"])) and np.all(np.isfinite(run["C"])) and np.all(np.isfinite(run["Phi"]))
    V, h, alpha, gamma, q = (col(run, n) for n in ("V", "h", "alpha", "gamma", "q"))
    assert 7800 < V.min() and V.max() < 8300
    assert 85900 < h.min() and h.max() < 87100
    assert np.max(np.abs(alpha)) < 10 * DEG and np.max(np.abs(gamma)) < 2 * DEG
    # a divergence of the open-loop unstable short period (poles near +-1.7 1/s) would go far past this
    assert np.max(np.abs(q)) < 1.0
    # The paper sets no actuator limits (docs/model.md gap 7): delta_e is only required finite; its peak is
    # reported, not bounded here. Phi stays within the thrust fit's range assumed by f_3U (Phi_bound
    # 1) plus the velocity-step transient.
    assert np.max(np.abs(run["Phi"])) < 2.0


def test_settles_at_new_trim(run):
    alpha_trim = trim(8250.0, 87000.0)[0]
    assert abs(col(run, "alpha")[-1] - alpha_trim) < 0.05 * DEG
    assert abs(col(run, "gamma")[-1]) < 0.01 * DEG
    assert abs(col(run, "q")[-1]) < 1e-4
    _, de_trim, Phi_trim = trim(8250.0, 87000.0)
    assert abs(col(run, "delta_e")[-1] - de_trim) < 0.1 * DEG
    assert abs(run["Phi"][-1] - Phi_trim) < 2e-3
