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
    """h(100 s) - 87000 measured -1.30e-3 ft (indirect) / -1.10e-3 ft (direct), of which -1.27e-3 ft
    is the prefiltered reference's own remaining distance (analytic step response of the third-order
    prefilter, scipy); V - 8250 measured -0.2147 ft/s for both. Bounds: 5e-3 ft (4x: the reference's
    tail plus a tracking error at most ~3x the measured 1.7e-4 ft) and 0.3 ft/s (1.4x). A frozen
    indirect NN ends at -2.4e-3 ft of tracking error at 60 s, the old bounds (5 ft, 2 ft/s) were
    1000x and 10x the measured values."""
    h, V = col(run, "h")[-1], col(run, "V")[-1]
    assert abs(h - 87000.0) < 5e-3, h
    assert abs(V - 8250.0) < 0.3, V
    assert abs(h - col(run, "h_r")[-1]) < 1e-3  # measured 2.9e-5 / 1.7e-4 ft


def test_altitude_error_bounded(run):
    """max |h - h_r| over 100 s: measured 9.32 ft (indirect) / 19.86 ft (direct) at H = 10 ms; the
    README's sensitivity tables give 8.9-9.8 / 17.6-20.5 ft for H = 1-50 ms, so the bounds 10.5 / 21 ft
    hold across steps and platforms and fail on a 10 % worse transient."""
    e = col(run, "h") - col(run, "h_r")
    bound = 10.5 if run["design"] == 1 else 21.0
    assert np.max(np.abs(e)) < bound, np.max(np.abs(e))


def test_switching_signals(run):
    t = run["t"]
    m1, m3 = col(run, "m1"), col(run, "m3")
    late = t >= 50.0
    assert np.min(m1[late]) > 0.999 and np.min(m3[late]) > 0.999
    # the pitch rate leaves its window early on: m3 is off at some time in the first 15 s
    assert np.min(m3[t <= 15.0]) < 1.0
    assert np.all((m1 >= 0) & (m1 <= 1)) and np.all((m3 >= 0) & (m3 <= 1))


def test_states_finite_and_bounded(run):
    """Envelopes of the 100 s run, measured (indirect / direct): V 7849.71-8262.25 / 7849.73-8262.25
    ft/s, h 85999.73-87041.69 / 85998.83-87034.92 ft, max |alpha| 0.128 / 0.110 rad, max |gamma|
    0.0107 / 0.0112 rad, max |q| 0.502 / 0.0434 rad/s (the indirect chatter), max |Phi| 1.252 / 1.256.
    Bounds about 1.2x the excursion from the start/target (overshoots: V 12.3 ft/s, h 42 ft)."""
    assert np.all(np.isfinite(run["X"])) and np.all(np.isfinite(run["C"])) and np.all(np.isfinite(run["Phi"]))
    V, h, alpha, gamma, q = (col(run, n) for n in ("V", "h", "alpha", "gamma", "q"))
    assert 7849.0 < V.min() and V.max() < 8265.0
    assert 85997.0 < h.min() and h.max() < 87050.0
    assert np.max(np.abs(alpha)) < 0.15 and np.max(np.abs(gamma)) < 0.0125
    # the paper sets no actuator limits (docs/model.md gap 7): delta_e's peaks are tested in
    # test_readme_claims.py; q carries the indirect design's chatter
    assert np.max(np.abs(q)) < (0.6 if run["design"] == 1 else 0.06)
    assert np.max(np.abs(run["Phi"])) < 1.35


def test_settles_at_new_trim(run):
    """At 100 s against trim(8250 ft/s, 87000 ft), measured (both designs alike): alpha 2.9e-6 rad,
    gamma 3.6e-8 rad, q 1.5e-8 rad/s, delta_e 8.9e-6 rad, Phi 2.0e-5 off; what remains is the
    reference's analytic tail (h_r still 1.3e-3 ft short). Bounds about 2.5x."""
    alpha_trim, de_trim, Phi_trim = trim(8250.0, 87000.0)
    assert abs(col(run, "alpha")[-1] - alpha_trim) < 1e-5
    assert abs(col(run, "gamma")[-1]) < 1e-7
    assert abs(col(run, "q")[-1]) < 5e-8
    assert abs(col(run, "delta_e")[-1] - de_trim) < 2e-5
    assert abs(run["Phi"][-1] - Phi_trim) < 5e-5


def test_reference_is_the_prefilter_step_response(run):
    """h_r against the analytic step response of 0.5 * 0.2^2 / ((s + 0.5)(s^2 + 0.28 s + 0.04))
    (scipy.signal, an independent evaluation): the controller's exact zero-order-hold discretization
    of a constant command equals it to rounding (1e-6 ft on 1000 ft)."""
    from scipy import signal
    sys_ = signal.lti([0.5 * 0.2 ** 2], np.polymul([1.0, 0.5], [1.0, 2 * 0.7 * 0.2, 0.2 ** 2]))
    t = run["t"][::100]
    _, y = signal.step(sys_, T=t)
    np.testing.assert_allclose(col(run, "h_r")[::100], 86000.0 + 1000.0 * y, rtol=0, atol=1e-6)


def test_fmu_loop_equals_the_source_maths(run):
    """This loop of the FMUs as built against ``cosim.studies.inprocess.simulate`` on the source maths, bit
    for bit over 100 s. In a fresh process the same comparison is made in test_shipped_fmus.py; here
    it holds as long as the in-process FMUs run their bundled code (per-build isolation)."""
    from cosim.studies.inprocess import simulate, with_params
    ref = simulate(H=H, stop=T_END, gndsc=with_params(design=run["design"]))
    for name in PLANT_OUT[:4] + ["q", "delta_e", "h_r", "m1", "m3", "norm_w1", "norm_w3"]:
        np.testing.assert_array_equal(col(run, name), ref[name], err_msg=name)
    np.testing.assert_array_equal(run["Phi"], ref["Phi"])
