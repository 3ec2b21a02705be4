"""The HfvPlant FMU through fmpy: validation, trim hold, equality with the maths module,
FMU state round trips, independent instances and refused steps with a logged reason."""
import math
import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from cosim.build import build_fmus
from helpers import LoggedSlave
from fmus.hfv_plant.model import PlantParams, integrate, trim

V0, H0 = 7850.0, 86000.0
DEG = math.pi / 180.0
FMI2_DISCARD = 2


@pytest.fixture(scope="module")
def plant_fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("plant_fmu")
    return build_fmus(out, ["HfvPlant"])["HfvPlant"]


@pytest.fixture(scope="module")
def unzipped(plant_fmu):
    d = extract(plant_fmu)
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def md(plant_fmu):
    return read_model_description(plant_fmu)


@pytest.fixture(scope="module")
def vr(md):
    return {v.name: v.valueReference for v in md.modelVariables}


@pytest.fixture(scope="module")
def trim_point():
    return trim(V0, H0)


class Plant(LoggedSlave):
    """An instantiated HfvPlant through fmpy, collecting its log messages."""

    def __init__(self, md, unzipped, vr, name="plant"):
        super().__init__(md, unzipped, name, vr)

    def setup(self, reals=None, booleans=None):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        if reals:
            self.fmu.setReal([self.vr[k] for k in reals], list(reals.values()))
        if booleans:
            self.fmu.setBoolean([self.vr[k] for k in booleans], list(booleans.values()))
        self.fmu.exitInitializationMode()
        return self

@pytest.fixture
def make_plant(md, unzipped, vr):
    plants = []

    def make(name="plant"):
        p = Plant(md, unzipped, vr, name)
        plants.append(p)
        return p

    yield make
    for p in plants:
        p.close()


STATE = ["V", "h", "alpha", "gamma", "q"]


def test_validate_fmu_no_problems(plant_fmu):
    assert validate_fmu(str(plant_fmu)) == []


def test_variables_contract(md, trim_point):
    by = {v.name: v for v in md.modelVariables}
    for name, unit in [("delta_e", "rad"), ("Phi", "1")]:
        assert by[name].causality == "input" and by[name].unit == unit
    # Start values of the inputs are the nominal trim at V0, h0.
    assert float(by["delta_e"].start) == pytest.approx(trim_point[1], rel=1e-12)
    assert float(by["Phi"].start) == pytest.approx(trim_point[2], rel=1e-12)
    for name, unit in [("V", "ft/s"), ("h", "ft"), ("alpha", "rad"), ("gamma", "rad"),
                       ("theta", "rad"), ("q", "rad/s")]:
        assert by[name].causality == "output" and by[name].unit == unit
    defaults = {"V0": 7850.0, "h0": 86000.0, "alpha0": 3.5 * DEG, "gamma0": 0.0, "q0": 0.0,
                "dt_max": 0.005, "dCL": 0.0, "dCD": 0.0, "dCM": 0.0, "dCMde": 0.0, "dT": 0.0,
                "delta_e_min": -0.5236, "delta_e_max": 0.5236, "Phi_min": 0.0, "Phi_max": 1.5}
    for name, value in defaults.items():
        assert by[name].causality == "parameter"
        assert float(by[name].start) == pytest.approx(value, rel=1e-15, abs=1e-300), name
    assert by["limits"].type == "Boolean" and by["limits"].start in ("false", False)
    # Direct feedthrough: none for the states; T on Phi, Myy on delta_e and Phi.
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    for name in ["V", "h", "alpha", "gamma", "theta", "q", "D", "L", "qbar"]:
        assert deps[name] == [], name
    assert deps["T"] == ["Phi"]
    assert deps["Myy"] == ["Phi", "delta_e"]
    init = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.initialUnknowns}
    assert init["V"] == ["V0"] and init["theta"] == ["alpha0", "gamma0"]


def test_simulate_holds_trim(plant_fmu, trim_point):
    alpha = trim_point[0]
    res = simulate_fmu(str(plant_fmu), stop_time=1.0, output_interval=0.01,
                       start_values={"alpha0": alpha}, output=STATE + ["theta"])
    assert res["time"][-1] == pytest.approx(1.0)
    # Equilibrium: the unstable short period (~1.8/s) grows the ~1e-13 trim residual only by e^1.8.
    assert np.max(np.abs(res["V"] - V0)) < 1e-7
    assert np.max(np.abs(res["h"] - H0)) < 1e-7
    assert np.max(np.abs(res["alpha"] - alpha)) < 1e-10
    assert np.max(np.abs(res["gamma"])) < 1e-10 and np.max(np.abs(res["q"])) < 1e-10
    np.testing.assert_array_equal(res["theta"], res["alpha"] + res["gamma"])


def _reference(x0, de, Phi, H, n, dt_max=0.005, p=PlantParams()):
    xs = [tuple(x0)]
    for _ in range(n):
        xs.append(integrate(xs[-1], de, Phi, H, dt_max, p))
    return np.array(xs)


def test_trajectory_equals_model_integrate(make_plant, trim_point):
    # Off-trim start (the paper's alpha0 = 3.5 deg), inputs changing between steps, H not a
    # multiple of dt_max, a perturbed plant: the FMU must follow model.integrate step by step.
    p = PlantParams(dCL=-0.1, dCMde=0.2, dT=0.05)
    plant = make_plant().setup({"dCL": -0.1, "dCMde": 0.2, "dT": 0.05, "dt_max": 0.004})
    x = (V0, H0, 3.5 * DEG, 0.0, 0.0)
    np.testing.assert_array_equal(plant.get(STATE), x)
    t, H = 0.0, 0.0123
    for k in range(40):
        de = trim_point[1] + 0.01 * math.sin(0.3 * k)
        Phi = trim_point[2] + 0.02 * math.cos(0.2 * k)
        plant.set(delta_e=de, Phi=Phi)
        plant.fmu.doStep(t, H)
        t += H
        x = integrate(x, de, Phi, H, 0.004, p)
        got = plant.get(STATE + ["theta"])
        np.testing.assert_allclose(got[:5], x, rtol=1e-12, atol=1e-12)
        assert got[5] == pytest.approx(x[2] + x[3], abs=1e-12)


def test_limits_clip_inputs(make_plant, trim_point):
    # With limits on, delta_e = 1 rad acts as delta_e_max and Phi = -1 as Phi_min.
    plant = make_plant().setup(booleans={"limits": True})
    plant.set(delta_e=1.0, Phi=-1.0)
    plant.fmu.doStep(0.0, 0.1)
    x = integrate((V0, H0, 3.5 * DEG, 0.0, 0.0), 0.5236, 0.0, 0.1, 0.005)
    np.testing.assert_allclose(plant.get(STATE), x, rtol=1e-12, atol=1e-12)


def test_get_set_state_replays_exactly(make_plant, trim_point):
    plant = make_plant().setup()
    for k in range(5):
        plant.fmu.doStep(0.01 * k, 0.01)
    saved = plant.fmu.getFMUState()
    blob = plant.fmu.serializeFMUstate(saved)

    def run():
        out = []
        for k in range(5, 15):
            plant.set(delta_e=trim_point[1] + 0.001 * k)
            plant.fmu.doStep(0.01 * k, 0.01)
            out.append(plant.get(STATE + ["T", "Myy"]))
        return np.array(out)

    plant.set(delta_e=trim_point[1])
    first = run()
    plant.fmu.setFMUState(saved)
    plant.set(delta_e=trim_point[1])
    np.testing.assert_array_equal(run(), first)
    restored = plant.fmu.deSerializeFMUstate(blob)
    plant.fmu.setFMUState(restored)
    plant.set(delta_e=trim_point[1])
    np.testing.assert_array_equal(run(), first)
    plant.fmu.freeFMUState(saved)
    plant.fmu.freeFMUState(restored)


def test_two_instances_independent(make_plant):
    a = make_plant("a").setup({"V0": 7800.0})
    b = make_plant("b").setup({"V0": 7900.0, "dCD": 0.3})
    for k in range(10):
        a.fmu.doStep(0.01 * k, 0.01)
        b.fmu.doStep(0.01 * k, 0.01)
    xa = _reference((7800.0, H0, 3.5 * DEG, 0.0, 0.0), *trim(V0, H0)[1:], 0.01, 10)[-1]
    xb = _reference((7900.0, H0, 3.5 * DEG, 0.0, 0.0), *trim(V0, H0)[1:], 0.01, 10,
                    p=PlantParams(dCD=0.3))[-1]
    np.testing.assert_allclose(a.get(STATE), xa, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b.get(STATE), xb, rtol=1e-12, atol=1e-12)


def _assert_discard(plant, t, h, *words):
    with pytest.raises(FMICallException) as err:
        plant.fmu.doStep(t, h)
    assert err.value.status == FMI2_DISCARD
    text = " ".join(m for _, m in plant.messages)
    for w in words:
        assert w in text, (w, plant.messages)


def test_nan_input_is_refused(make_plant):
    plant = make_plant().setup()
    plant.fmu.doStep(0.0, 0.01)
    before = plant.get(STATE)
    plant.set(delta_e=float("nan"))
    _assert_discard(plant, 0.01, 0.01, "delta_e")
    assert plant.get(STATE) == before
    # A finite value again: the step goes through.
    plant.set(delta_e=0.28)
    plant.fmu.doStep(0.01, 0.01)


@pytest.mark.parametrize("reals, booleans, word", [
    ({"dt_max": 0.0}, None, "dt_max"),
    ({"dt_max": -1.0}, None, "dt_max"),
    ({"V0": float("nan")}, None, "V0"),
    ({"V0": -10.0}, None, "V0"),
    ({"dCL": -1.0}, None, "dCL"),
    ({"delta_e_min": 0.6}, {"limits": True}, "delta_e_min"),
    ({"delta_e_min": 0.5, "delta_e_max": 0.5}, {"limits": True}, "delta_e_max"),
    ({"Phi_max": 0.0}, {"limits": True}, "Phi_max"),
])
def test_bad_parameter_is_refused(make_plant, reals, booleans, word):
    plant = make_plant().setup(reals, booleans)
    _assert_discard(plant, 0.0, 0.01, word)


def test_zero_step_is_refused(make_plant):
    plant = make_plant().setup()
    _assert_discard(plant, 0.0, 0.0, "step size")
    plant.fmu.doStep(0.0, 0.01)  # the instance is still usable


def test_impossible_state_is_refused(make_plant):
    # Climbing vertically at 1 ft/s with Phi = 0 (T < 0 near alpha0): Vdot < -g, so V crosses zero
    # within a 0.1 s step, an impossible state (the model divides by V).
    plant = make_plant().setup({"V0": 1.0, "gamma0": math.pi / 2, "dt_max": 0.1})
    plant.set(Phi=0.0)
    before = plant.get(STATE)
    _assert_discard(plant, 0.0, 0.1, "V = ", "expected V > 0")
    assert plant.get(STATE) == before


def test_overflow_is_refused_not_fatal(make_plant):
    # 1 ft/s vertical climb over 1 s: the flight-path equation blows up; the step is refused
    # (fmi2Discard), the instance keeps its state.
    plant = make_plant().setup({"V0": 1.0, "gamma0": math.pi / 2, "dt_max": 0.01})
    before = plant.get(STATE)
    _assert_discard(plant, 0.0, 1.0, "refused")
    assert plant.get(STATE) == before
