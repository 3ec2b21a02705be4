"""The fmpy execution on small mock FMUs with known answers, and every error a user can make."""
import math
import zipfile

import numpy as np
import pytest

import cosim
from cosim.errors import CosimError
from cosim.recorder import read_csv
from mock_fmus.build import build_mocks, write_system


@pytest.fixture(scope="session")
def mocks(tmp_path_factory):
    return build_mocks(tmp_path_factory.getbasetemp() / "mock_fmus")


@pytest.fixture
def loop_ssd(mocks, tmp_path):
    return write_system(tmp_path / "loop.ssd",
                        {"integ": mocks / "MockIntegrator.fmu", "gain": mocks / "MockGain.fmu"},
                        ["integ.x -> gain.u", "gain.y -> integ.u"],
                        [("gain", "k", -2.0, "Real")], stop=1.0, step=0.1)


def test_integrator_loop_dependency_order_exact(loop_ssd):
    r = cosim.run(loop_ssd)
    assert r.columns == ["integ.x", "gain.y"]
    assert list(r.time) == [n * 0.1 for n in range(11)]
    assert np.allclose(r["integ.x"], 0.8 ** np.arange(11), rtol=1e-13, atol=0)
    assert np.allclose(r["gain.y"], -2.0 * r["integ.x"], rtol=1e-13)


def test_integrator_loop_jacobi_one_step_delay(loop_ssd):
    r = cosim.run(loop_ssd, scheme="jacobi")
    ref = [1.0, 0.8]
    for n in range(1, 10):
        ref.append(ref[n] - 0.2 * ref[n - 1])
    assert np.allclose(r["integ.x"], ref, rtol=1e-13, atol=0)


def test_gauss_seidel_with_order(loop_ssd):
    r = cosim.run(loop_ssd, scheme="gauss-seidel", order=["integ", "gain"])
    assert np.allclose(r["integ.x"], 0.8 ** np.arange(11), rtol=1e-13)


def test_start_values_and_integer_boolean_parameters(loop_ssd):
    r = cosim.run(loop_ssd, set={"integ.x0": 2.0, "gain.mult": 2, "gain.negate": True, "gain.k": 1.0})
    # y = -2*x: x_n = 2 * 0.8^n
    assert np.allclose(r["integ.x"], 2.0 * 0.8 ** np.arange(11), rtol=1e-13)
    r = cosim.run(loop_ssd, set=["gain.k=-1", "integ.x0=3"])
    assert np.allclose(r["integ.x"], 3.0 * 0.9 ** np.arange(11), rtol=1e-13)


def test_initialization_exchange_starts_from_the_real_state(loop_ssd):
    # x0 = 5 is a parameter; the gain's output at t = 0 is already -k*x0, not -k*0
    r = cosim.run(loop_ssd, set={"integ.x0": 5.0})
    assert r["gain.y"][0] == -10.0
    assert r.stats["init_sweeps"] == 2


def test_multi_rate_schedule_seen_by_the_fmu(mocks, tmp_path):
    ssd = write_system(tmp_path / "src.ssd", {"fast": mocks / "MockSource.fmu", "slow": mocks / "MockSource.fmu"},
                       [], stop=1.0, step=0.1)
    r = cosim.run(ssd, fmu_steps={"slow": 0.3}, out=tmp_path / "r.csv")
    assert r.stats["decimations"] == {"fast": 1, "slow": 3}
    # slow steps at n = 0, 3, 6, 9 (the last cut to 0.1 s at the stop time)
    assert r["slow.n_steps"][-1] == 4 and r["fast.n_steps"][-1] == 10
    assert list(r["slow.t_last"][[0, 3, 6, 9, 10]]) == pytest.approx([-1.0, 0.0, 0.3, 0.6, 0.9], abs=1e-15)
    assert r["slow.h_last"][-1] == pytest.approx(0.1, abs=1e-15)
    assert r["slow.h_last"][9] == pytest.approx(0.3, abs=1e-15)
    # between its points the slow FMU's outputs are held (zero-order hold)
    assert list(r["slow.y"][:7]) == pytest.approx([0.0, 0.0, 0.0, 0.3, 0.3, 0.3, 0.6])
    cols, data = read_csv(tmp_path / "r.csv")
    assert cols[0] == "time" and data.shape == (11, 1 + len(r.columns))
    assert list(data[:, 0]) == [n * 0.1 for n in range(11)]  # exact grid, round-trip through the CSV


def test_record_option_and_output_interval(loop_ssd, tmp_path):
    r = cosim.run(loop_ssd, record=["gain.*"], output_interval=0.2, out=tmp_path / "r.csv")
    assert r.columns == ["gain.y"]
    assert list(r.time) == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    with pytest.raises(CosimError, match="--record plant.h: matches no output"):
        cosim.run(loop_ssd, record=["plant.h"])
    with pytest.raises(CosimError, match="output interval = 0.15 s is not a whole multiple"):
        cosim.run(loop_ssd, output_interval=0.15)


def test_csv_is_streamed_and_kept_when_an_fmu_discards(mocks, tmp_path):
    ssd = write_system(tmp_path / "f.ssd", {"src": mocks / "MockSource.fmu"}, [],
                       [("src", "fail_at", 0.45, "Real")], stop=1.0, step=0.1)
    out = tmp_path / "f.csv"
    with pytest.raises(CosimError) as e:
        cosim.run(ssd, out=out)
    msg = str(e.value)
    assert "src (MockSource.fmu): fmi2DoStep" in msg and "at t = 0.5 s returned discard" in msg
    assert "mock failure at t = 0.5" in msg and "\n" not in msg
    assert e.value.instance == "src" and e.value.time == pytest.approx(0.5) and e.value.status == "discard"
    cols, data = read_csv(out)
    assert list(data[:, 0]) == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])


def test_non_finite_output_stops_the_run(mocks, tmp_path):
    ssd = write_system(tmp_path / "n.ssd", {"nan": mocks / "MockNan.fmu"}, [], [("nan", "t_nan", 0.3, "Real")],
                       stop=1.0, step=0.1)
    out = tmp_path / "n.csv"
    with pytest.raises(CosimError, match=r"non-finite value nan\.y = nan at t = 0\.3 s"):
        cosim.run(ssd, out=out)
    cols, data = read_csv(out)
    assert list(data[:, 0]) == pytest.approx([0.0, 0.1, 0.2])


def test_missing_and_corrupt_fmu(mocks, tmp_path):
    ssd = write_system(tmp_path / "m.ssd", {"g": tmp_path / "Nope.fmu"}, [])
    with pytest.raises(CosimError, match=r"g: FMU file .*Nope\.fmu not found"):
        cosim.run(ssd)
    bad = tmp_path / "Bad.fmu"
    bad.write_bytes(b"this is not a zip")
    ssd = write_system(tmp_path / "b.ssd", {"g": bad}, [])
    with pytest.raises(CosimError, match=r"g: FMU file .*Bad\.fmu is corrupt"):
        cosim.run(ssd)
    empty = tmp_path / "Empty.fmu"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("hello.txt", "no model description")
    ssd = write_system(tmp_path / "e.ssd", {"g": empty}, [])
    with pytest.raises(CosimError, match=r"g: FMU file .*Empty\.fmu is corrupt"):
        cosim.run(ssd)


@pytest.mark.parametrize("conn, msg", [
    ("integ.x -> gain.nope", r"connection integ\.x -> gain\.nope: instance 'gain' has no variable 'nope'"),
    ("integ.x -> other.u", r"unknown instance 'other'"),
    ("integ.x -> gain.y", r"gain\.y is an output: an output cannot be connected to an output"),
    ("integ.u -> gain.u", r"integ\.u is an input, a connection must start at an output"),
    ("integ.x -> gain.k", r"gain\.k is parameter, a connection must end at an input"),
    ("gain.mult -> integ.u", r"gain\.mult is a parameter, a connection must start at an output"),
])
def test_bad_connections(mocks, tmp_path, conn, msg):
    ssd = write_system(tmp_path / "c.ssd", {"integ": mocks / "MockIntegrator.fmu", "gain": mocks / "MockGain.fmu"},
                       [conn])
    with pytest.raises(CosimError, match=msg):
        cosim.run(ssd)


def test_connection_types_must_match(mocks, tmp_path):
    ssd = write_system(tmp_path / "t.ssd", {"nan": mocks / "MockNan.fmu", "gain": mocks / "MockGain.fmu"},
                       ["nan.count -> gain.u"])
    with pytest.raises(CosimError, match=r"connection nan\.count -> gain\.u: types differ "
                                         r"\(nan\.count is Integer, gain\.u is Real\)"):
        cosim.run(ssd)


def test_integer_outputs_are_not_recorded_but_reals_are(mocks, tmp_path):
    ssd = write_system(tmp_path / "t.ssd", {"nan": mocks / "MockNan.fmu"}, [], [("nan", "t_nan", 10.0, "Real")])
    assert cosim.run(ssd, step=0.5).columns == ["nan.y"]


def test_progress_bar(loop_ssd, capsys):
    cosim.run(loop_ssd, progress=True)
    err = capsys.readouterr().err
    assert "t = 0 s" in err
    assert "t = ," not in err  # tqdm's postfix would put ", " before the time


def test_input_driven_twice(mocks, tmp_path):
    ssd = write_system(tmp_path / "c.ssd", {"integ": mocks / "MockIntegrator.fmu", "gain": mocks / "MockGain.fmu",
                                            "src": mocks / "MockSource.fmu"},
                       ["integ.x -> gain.u", "src.y -> gain.u"])
    with pytest.raises(CosimError, match=r"input gain\.u is already driven by integ\.x"):
        cosim.run(ssd)


@pytest.mark.parametrize("assignment, msg", [
    ("gain.nope=1", r"--set gain\.nope=1: instance 'gain' has no variable 'nope'"),
    ("plant.V0=1", r"--set plant\.V0=1: unknown instance 'plant'"),
    ("gain.k=abc", r"'abc' is not a valid Real value"),
    ("gain.mult=1.5", r"'1\.5' is not a valid Integer value"),
    ("gain.negate=maybe", r"'maybe' is not a valid Boolean value"),
    ("gain.y=1", r"gain\.y is an output: only parameters and inputs take a start value"),
    ("gain.u=1", r"gain\.u is connected to integ\.x: its value comes from the connection"),
    ("gaink=1", r"expected INSTANCE\.VAR=VALUE"),
])
def test_bad_set(loop_ssd, assignment, msg):
    with pytest.raises(CosimError, match=msg):
        cosim.run(loop_ssd, set=[assignment])


def test_bad_times(loop_ssd):
    with pytest.raises(CosimError, match="stop time 0.5 s is not after the start time 1.0 s"):
        cosim.run(loop_ssd, start=1.0, stop=0.5)
    with pytest.raises(CosimError, match="base step 0.0 s"):
        cosim.run(loop_ssd, step=0.0)
    with pytest.raises(CosimError, match="step of gain = 0.25 s is not a whole multiple of the base step 0.1 s"):
        cosim.run(loop_ssd, fmu_steps={"gain": 0.25})
    with pytest.raises(CosimError, match="unknown instance"):
        cosim.run(loop_ssd, fmu_steps={"nobody": 0.2})
    with pytest.raises(CosimError, match="scheme 'euler'"):
        cosim.run(loop_ssd, scheme="euler")


def test_parameter_refused_by_fmu_names_instance_time_status(loop_ssd):
    # T_f-like bounds are checked by the slave base at exitInitializationMode; here a NaN start value
    with pytest.raises(CosimError, match=r"gain \(MockGain\.fmu\): fmi2DoStep .* at t = 0 s returned discard: "
                                         r"parameter k = nan: expected a finite value"):
        cosim.run(loop_ssd, set={"gain.k": math.nan})


def test_system_description_errors(tmp_path):
    with pytest.raises(CosimError, match="no such file"):
        cosim.run(tmp_path / "missing.ssd")
    (tmp_path / "bad.ssd").write_text("<not xml")
    with pytest.raises(CosimError, match="not valid XML"):
        cosim.run(tmp_path / "bad.ssd")
    (tmp_path / "bad.ssp").write_text("zip?")
    with pytest.raises(CosimError, match="not a zip archive"):
        cosim.run(tmp_path / "bad.ssp")


def test_settings_record_is_the_keywords(loop_ssd):
    """cosim.run(settings=RunSettings(...)) gives the run of the same keywords; the record is frozen
    and resolved once (Execution.resolved), mixing both forms is refused."""
    import dataclasses

    from cosim import RunSettings

    kw = dict(stop=0.6, step=0.1, scheme="jacobi", set={"gain.k": -1.0}, record=["integ.x"], output_interval=0.2)
    a = cosim.run(loop_ssd, **kw)
    s = RunSettings(stop=0.6, step=0.1, scheme="jacobi", start_values={"gain.k": -1.0}, record=("integ.x",),
                    output_interval=0.2)
    b = cosim.run(loop_ssd, settings=s)
    assert a.columns == b.columns == ["integ.x"] and np.array_equal(a.data, b.data)
    # x_{n+1} = x_n - 0.1 x_{n-1} (Jacobi, k = -1), rows every 2 steps
    ref = [1.0, 0.9]  # u_0 = -x_0 from the initialization exchange
    for n in range(1, 6):
        ref.append(ref[n] - 0.1 * ref[n - 1])
    assert np.allclose(b["integ.x"], ref[::2], rtol=1e-13, atol=0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.stop = 1.0
    ex = cosim.Execution(loop_ssd, s)
    try:
        assert ex.resolved.n_steps == 6 and ex.resolved.rec_every == 2 and ex.resolved.columns == ["integ.x"]
        assert ex.h == 0.1 and ex.system.parameters[-1].value == -1.0
    finally:
        ex.close()
    with pytest.raises(CosimError, match="either settings"):
        cosim.run(loop_ssd, settings=s, stop=1.0)
    with pytest.raises(CosimError, match="scheme 'euler': expected one of"):
        RunSettings(scheme="euler")
