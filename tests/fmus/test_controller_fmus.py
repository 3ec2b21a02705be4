"""FMU quality of GndscController and VelocityPid (with HfvPlant where it matters): validation, model
structure, capability flags, FMU state and serialization round trips, independent instances,
all three FMUs in one process, refused steps with a logged reason (fmi2Discard, never fmi2Fatal),
and independence from whether the importer exchanges values during initialization."""
import math
import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from helpers import LoggedSlave
from fmus.gndsc_controller.gndsc import Gndsc, GndscParams, Measurement
from fmus.hfv_plant.model import integrate
from fmus.velocity_pid.pid import PidGains, PidState, advance as pid_advance, output as pid_output

FMI2_DISCARD, FMI2_FATAL = 2, 4
NAMES = ("HfvPlant", "GndscController", "VelocityPid")
CTRL_IN = ["V", "h", "gamma", "theta", "q"]
CTRL_OUT = ["delta_e", "h_r", "e_h", "gamma_d", "gammadot_d", "x2c", "x2d", "x3c", "x3d", "m1", "m3",
            "u1N", "u3N", "u1r", "u3r", "norm_w1", "norm_w3", "Wg1_hat", "Wg3_hat", "vartheta1", "vartheta3"]
PLANT_OUT = ["V", "h", "alpha", "gamma", "theta", "q"]


class Fmu:
    """Model description and extracted folder of one built FMU."""

    def __init__(self, path):
        self.path = path
        self.md = read_model_description(path)
        self.dir = extract(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.type = {v.name: v.type for v in self.md.modelVariables}


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    out = {n: Fmu(str(fmu_dir / f"{n}.fmu")) for n in NAMES}
    yield out
    for f in out.values():
        shutil.rmtree(f.dir, ignore_errors=True)


class Slave(LoggedSlave):
    """An instantiated FMU through fmpy, collecting its log messages."""

    def __init__(self, fmu, name):
        super().__init__(fmu.md, fmu.dir, name, fmu.vr)
        self.type = fmu.type

    def set_any(self, values):
        for k, v in values.items():
            t = self.type[k]
            if t == "Integer":
                self.fmu.setInteger([self.vr[k]], [int(v)])
            elif t == "Boolean":
                self.fmu.setBoolean([self.vr[k]], [bool(v)])
            else:
                self.fmu.setReal([self.vr[k]], [float(v)])

    def setup(self, params=None, inputs=None):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        if params:
            self.set_any(params)
        if inputs:
            self.set(**inputs)
        self.fmu.exitInitializationMode()
        return self

@pytest.fixture
def make(fmus):
    made = []

    def _make(name, instance=None):
        s = Slave(fmus[name], instance or f"{name}_{len(made)}")
        made.append(s)
        return s

    yield _make
    for s in made:
        s.close()


def synthetic(k):
    """A fixed measurement sequence near the paper's start, passing through the switching bands."""
    return dict(V=7850.0 + 0.3 * k, h=86000.0 + 2.0 * k, gamma=0.004 * math.sin(0.05 * k),
                theta=0.0611 + 0.01 * math.sin(0.03 * k), q=0.05 * math.cos(0.04 * k))


H = 0.01


def drive(ctrl, k0, n, record=True):
    out = []
    for k in range(k0, k0 + n):
        ctrl.set(**synthetic(k))
        if record:
            out.append(ctrl.get(CTRL_OUT))
        ctrl.fmu.doStep(k * H, H)
    return np.array(out)


# ---- model description ----------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_validate_fmu(fmus, name):
    assert validate_fmu(fmus[name].path) == []


@pytest.mark.parametrize("name", NAMES)
def test_capability_flags(fmus, name):
    cs = fmus[name].md.coSimulation
    assert cs.canGetAndSetFMUstate is True
    assert cs.canSerializeFMUstate is True


def test_dependencies(fmus):
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in fmus["GndscController"].md.outputs}
    assert deps["delta_e"] == sorted(["V", "h", "gamma", "theta", "q"])  # not h_cmd: h_r is a state
    for state in ("h_r", "x2d", "x3d", "norm_w1", "norm_w3", "Wg1_hat", "Wg3_hat", "vartheta1", "vartheta3"):
        assert deps[state] == [], state
    plant = {u.variable.name: [d.name for d in u.dependencies] for u in fmus["HfvPlant"].md.outputs}
    for name in PLANT_OUT:
        assert plant[name] == [], name
    pid = {u.variable.name: sorted(d.name for d in u.dependencies) for u in fmus["VelocityPid"].md.outputs}
    assert pid["Phi"] == ["V"] and pid["V_r"] == []
    # Every output is an initial unknown.
    for n in NAMES:
        md = fmus[n].md
        assert {u.variable.name for u in md.initialUnknowns} == {u.variable.name for u in md.outputs}


# ---- FMU state ------------------------------------------------------------------------------

@pytest.mark.parametrize("design", [1, 2])
def test_state_and_serialization_round_trip(make, design):
    ctrl = make("GndscController").setup({"design": design}, synthetic(0))
    drive(ctrl, 0, 30, record=False)
    assert ctrl.get(["norm_w1"])[0] > 0 or ctrl.get(["norm_w3"])[0] > 0  # the NN weights have moved
    saved = ctrl.fmu.getFMUState()
    blob = ctrl.fmu.serializeFMUstate(saved)
    first = drive(ctrl, 30, 25)
    assert np.ptp(first[:, CTRL_OUT.index("norm_w3")]) > 0  # weights change during the replay window
    ctrl.fmu.setFMUState(saved)
    np.testing.assert_array_equal(drive(ctrl, 30, 25), first)
    restored = ctrl.fmu.deSerializeFMUstate(blob)
    ctrl.fmu.setFMUState(restored)
    np.testing.assert_array_equal(drive(ctrl, 30, 25), first)
    ctrl.fmu.freeFMUState(saved)
    ctrl.fmu.freeFMUState(restored)
    # a fresh instance with the same parameters continues identically from the serialized state
    fresh = make("GndscController").setup({"design": design})
    state = fresh.fmu.deSerializeFMUstate(blob)
    fresh.fmu.setFMUState(state)
    np.testing.assert_array_equal(drive(fresh, 30, 25), first)
    fresh.fmu.freeFMUState(state)


@pytest.mark.parametrize("params", [{"design": 2}, {"design": 1, "ind_k3": 8.0}])
def test_serialized_state_into_fresh_default_instance(make, params):
    ctrl = make("GndscController").setup(params, synthetic(0))
    drive(ctrl, 0, 30, record=False)
    blob = ctrl.fmu.serializeFMUstate(ctrl.fmu.getFMUState())
    first = drive(ctrl, 30, 10)
    fresh = make("GndscController").setup()  # default parameters: design 1, ind_k3 = 5
    fresh.fmu.setFMUState(fresh.fmu.deSerializeFMUstate(blob))
    # the FMU state includes the parameter values ...
    assert fresh.get(["ind_k3"] if "ind_k3" in params else ["ind_k1"])[0] == params.get("ind_k3", 2.0)
    # ... so the continuation must be the original one
    np.testing.assert_array_equal(drive(fresh, 30, 10), first)


def test_pid_state_round_trip(make):
    pid = make("VelocityPid").setup()
    for k in range(20):
        pid.set(V=7850.0 + k)
        pid.fmu.doStep(k * H, H)
    saved = pid.fmu.getFMUState()
    blob = pid.fmu.serializeFMUstate(saved)

    def run():
        out = []
        for k in range(20, 40):
            pid.set(V=7850.0 + 0.5 * k)
            out.append(pid.get(["Phi", "V_r", "e_V"]))
            pid.fmu.doStep(k * H, H)
        return np.array(out)

    first = run()
    pid.fmu.setFMUState(saved)
    np.testing.assert_array_equal(run(), first)
    restored = pid.fmu.deSerializeFMUstate(blob)
    pid.fmu.setFMUState(restored)
    np.testing.assert_array_equal(run(), first)


def test_two_designs_side_by_side(make):
    a = make("GndscController", "a").setup({"design": 1}, synthetic(0))
    b = make("GndscController", "b").setup({"design": 2}, synthetic(0))
    ra, rb = [], []
    for k in range(40):
        for c, r in ((a, ra), (b, rb)):
            c.set(**synthetic(k))
            r.append(c.get(CTRL_OUT))
            c.fmu.doStep(k * H, H)
    alone_a = drive(make("GndscController", "a1").setup({"design": 1}, synthetic(0)), 0, 40)
    alone_b = drive(make("GndscController", "b1").setup({"design": 2}, synthetic(0)), 0, 40)
    np.testing.assert_array_equal(np.array(ra), alone_a)
    np.testing.assert_array_equal(np.array(rb), alone_b)
    assert not np.array_equal(alone_a[:, 0], alone_b[:, 0])  # the two designs do differ


@pytest.mark.parametrize("design", [1, 2])
def test_three_fmus_in_one_process(make, design):
    """Plant, controller and PID in one process, exchanged in dependency order; each FMU computes
    what its own core computes (no FMU runs another FMU's code)."""
    plant = make("HfvPlant").setup()
    ctrl = make("GndscController").setup({"design": design})
    pid = make("VelocityPid").setup()
    core = Gndsc(GndscParams(design=design))
    g = PidGains()
    x = (7850.0, 86000.0, 3.5 * math.pi / 180, 0.0, 0.0)
    s = None
    ps, r = PidState(), None
    from fmus.common import prefilter
    for k in range(100):
        y = plant.get(PLANT_OUT)
        np.testing.assert_allclose([y[0], y[1], y[2], y[3], y[5]], x, rtol=1e-12, atol=1e-12)  # V h alpha gamma q
        meas = dict(V=y[0], h=y[1], gamma=y[3], theta=y[4], q=y[5])
        ctrl.set(**meas)
        pid.set(V=y[0])
        de, = ctrl.get(["delta_e"])
        Phi, = pid.get(["Phi"])
        # independent in-process recomputation
        m = Measurement(y[0], y[1], y[3], y[4], y[5], 87000.0)
        if s is None:
            s = core.start(m)
            r = np.array([y[0], 0.0, 0.0])
        ev = core.evaluate(s, m)
        e = r[0] - y[0]
        Phi_ref = pid_output(g, ps, e)[0]
        assert de == pytest.approx(ev.delta_e, rel=1e-12, abs=1e-15)
        assert Phi == pytest.approx(Phi_ref, rel=1e-12, abs=1e-15)
        plant.set(delta_e=de, Phi=Phi)
        for f in (plant, ctrl, pid):
            f.fmu.doStep(k * H, H)
        s = core.advance(s, ev, m, H)
        ps = pid_advance(g, ps, e, H)
        r = prefilter.step(r, 8250.0, H, 0.3, 0.2, 0.7)
        x = integrate(x, de, Phi, H, 0.005)
    assert all(math.isfinite(v) for v in plant.get(PLANT_OUT))


# ---- refused steps --------------------------------------------------------------------------

def assert_discard(slave, t, h, *words):
    with pytest.raises(FMICallException) as err:
        slave.fmu.doStep(t, h)
    assert err.value.status == FMI2_DISCARD
    assert all(st != FMI2_FATAL for st, _ in slave.messages), slave.messages
    text = " ".join(m for _, m in slave.messages)
    for w in words:
        assert w in text, (w, slave.messages)


@pytest.mark.parametrize("design", [1, 2])
@pytest.mark.parametrize("name, value", [("V", float("nan")), ("q", float("inf")), ("h", -float("inf"))])
def test_nonfinite_input_discarded(make, design, name, value):
    ctrl = make("GndscController").setup({"design": design})
    ctrl.fmu.doStep(0.0, H)
    before = ctrl.get(CTRL_OUT)
    ctrl.set(**{name: value})
    assert_discard(ctrl, H, H, f"input {name}", "expected a finite value")
    # the instance is intact: a finite value again and the step goes through, from the old state
    ctrl.set(**{name: synthetic(0)[name] if name != "V" else 7850.0})
    assert np.all(np.isfinite(ctrl.get(CTRL_OUT)))
    assert ctrl.get(["h_r", "x2d", "x3d"]) == [before[CTRL_OUT.index(n)] for n in ("h_r", "x2d", "x3d")]
    ctrl.fmu.doStep(H, H)


def test_weights_that_would_overflow_refuse_the_step(make):
    """Only the NN weights overflow: with e_h = 0 (h at the reference) every other state stays finite
    over a step of 1e308 s, while h * dw1 with Gamma_f = 1000 exceeds the largest double. The step
    is refused (fmi2Discard), the outputs stay as they were, and a normal step then goes through."""
    ctrl = make("GndscController").setup({"ind_Gamma_f": 1000.0})
    ctrl.set(gamma=0.004)
    before = ctrl.get(CTRL_OUT)
    assert np.all(np.isfinite(before))
    assert_discard(ctrl, 0.0, 1e308, "refused", "non-finite")
    assert ctrl.get(CTRL_OUT) == before
    ctrl.fmu.doStep(0.0, H)
    assert np.all(np.isfinite(ctrl.get(CTRL_OUT)))


@pytest.mark.parametrize("params, inputs, h", [
    ({"ind_Gamma_f": 1000.0}, {"gamma": 0.004}, 1e308),  # h * dw and the weight norms overflow
    ({}, {"h": 86500.0}, 1e306),                          # the integral of e_h and the norms overflow
])
def test_a_refused_overflow_leaves_no_numpy_warning_in_the_host(make, params, inputs, h):
    """The step whose numbers overflow is refused without a RuntimeWarning reaching this (host)
    Python, and the host's numpy error settings are those it had; the host's own overflow still
    warns (so the check below can see one)."""
    import warnings

    ctrl = make("GndscController").setup(params)
    ctrl.set(**inputs)
    before = np.geterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert_discard(ctrl, 0.0, h, "refused")
        assert np.geterr() == before
        assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
        big = np.array([1e200])
        big.dot(big)
    assert [str(w.message) for w in caught] == ["overflow encountered in dot"]
    ctrl.fmu.doStep(0.0, H)
    assert np.all(np.isfinite(ctrl.get(CTRL_OUT)))


@pytest.mark.parametrize("params, words", [
    ({"r_i1": 1.5}, ["r_i1 = 1.5", "r_i2 = 1.0", "r_i1 < r_i2"]),
    ({"x2_lo": 0.09}, ["x2_lo = 0.09", "x2_hi = 0.09", "x2_lo < x2_hi"]),
    ({"x2_lo": 0.1}, ["x2_lo = 0.1", "x2_lo < x2_hi"]),
    ({"alpha2": 0.0}, ["alpha2 = 0.0", "(0.0, inf)"]),
    ({"ind_k1": -1.0}, ["ind_k1 = -1.0", "(0.0, inf)"]),
    ({"design": 3}, ["design = 3", "[1, 2]"]),
    ({"w3": float("nan")}, ["w3", "finite"]),
])
def test_bad_controller_parameter_discarded(make, params, words):
    ctrl = make("GndscController").setup(params)
    assert_discard(ctrl, 0.0, H, *words)


@pytest.mark.parametrize("h", [0.0, -0.01, float("nan")])
@pytest.mark.parametrize("name", ["GndscController", "VelocityPid"])
def test_bad_step_size_discarded(make, name, h):
    f = make(name).setup()
    assert_discard(f, 0.0, h, "step size", "expected a finite value > 0")
    f.fmu.doStep(0.0, H)  # still usable


@pytest.mark.parametrize("params, words", [
    ({"Phi_min": 1.0, "Phi_max": 1.0}, ["Phi_min = 1.0", "Phi_max = 1.0", "Phi_min < Phi_max"]),
    ({"Phi_min": 2.0, "limits": True}, ["Phi_min = 2.0", "Phi_min < Phi_max"]),
    ({"T_f": 0.0}, ["T_f = 0.0", "(0.0, inf)"]),
])
def test_bad_pid_parameter_discarded(make, params, words):
    pid = make("VelocityPid").setup(params)
    assert_discard(pid, 0.0, H, *words)


def test_pid_nan_input_discarded(make):
    pid = make("VelocityPid").setup()
    pid.set(V=float("nan"))
    assert_discard(pid, 0.0, H, "input V", "finite")


# ---- initialization exchange ----------------------------------------------------------------

@pytest.mark.parametrize("design", [1, 2])
def test_init_exchange_does_not_matter(make, design):
    # (a) inputs set in initialization mode
    a = make("GndscController").setup({"design": design}, synthetic(0))
    ra = drive(a, 0, 30)
    # (b) inputs set only after exitInitializationMode, at t = 0
    b = make("GndscController").setup({"design": design})
    rb = drive(b, 0, 30)
    np.testing.assert_array_equal(ra, rb)
    # (c) outputs read in initialization mode with other inputs first, then the real ones
    c = make("GndscController")
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set_any({"design": design})
    c.set(V=8000.0, h=85000.0, theta=0.08, q=0.03)
    c.get(CTRL_OUT)
    c.fmu.exitInitializationMode()
    np.testing.assert_array_equal(drive(c, 0, 30), ra)
    # the start values matter (so the comparison is not vacuous)
    assert ra[0, CTRL_OUT.index("h_r")] == 86000.0


def test_pid_init_exchange_does_not_matter(make):
    a = make("VelocityPid").setup(inputs={"V": 7900.0})
    b = make("VelocityPid").setup()
    b.set(V=7900.0)
    ra, rb = [], []
    for k in range(20):
        for f, r in ((a, ra), (b, rb)):
            f.set(V=7900.0 + k)
            r.append(f.get(["Phi", "V_r", "e_V"]))
            f.fmu.doStep(k * H, H)
    np.testing.assert_array_equal(ra, rb)
    assert ra[0][1] == 7900.0  # V_r starts at the measured V
