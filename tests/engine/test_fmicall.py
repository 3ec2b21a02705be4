"""The master's FMI 2.0 calls of a step made from C (cosim/_fmicall.c) against the same calls through
ctypes: the same results, the same errors."""
import filecmp

import pytest

import cosim
from cosim import fmu as cfmu
from cosim.errors import CosimError
from cosim.settings import RunSettings

needs_module = pytest.mark.skipif(cfmu._FMICALL is None, reason="cosim._fmicall is not built here")


@needs_module
def test_closed_loop_through_c_calls_equals_ctypes_calls_byte_for_byte(fmu_dir, tmp_path, monkeypatch):
    settings = RunSettings(stop=3.0, step=0.01)
    cosim.run(fmu_dir=fmu_dir, settings=settings, out=tmp_path / "c.csv")
    monkeypatch.setattr(cfmu, "_FMICALL", None)
    cosim.run(fmu_dir=fmu_dir, settings=settings, out=tmp_path / "ctypes.csv")
    assert filecmp.cmp(tmp_path / "c.csv", tmp_path / "ctypes.csv", shallow=False)


@needs_module
def test_bad_addresses_are_refused_with_a_clear_error():
    call = cfmu._FMICALL
    with pytest.raises(ValueError, match="fn and component: expected addresses"):
        call.get(0, 0, 0, 0, 0, False)
    with pytest.raises(ValueError, match="fn and component"):
        call.step(0, 1, 0.0, 0.01, False)
    with pytest.raises(ValueError, match=r"vr, values \(and base, src\): expected addresses"):
        call.set(1, 1, 0, 2, 0, False)
    with pytest.raises(TypeError, match=r"step\(fn, component, t, h, nogil\)"):
        call.step(1, 1, 0.0)


@needs_module
def test_a_refused_step_fails_the_run_as_through_ctypes(fmu_dir, monkeypatch):
    # an impossible input: the plant refuses the step (fmi2Discard), the master stops with the message
    settings = RunSettings(stop=1.0, step=0.01, start_values=("plant.V0=-5",))
    with pytest.raises(CosimError) as fast:
        cosim.run(fmu_dir=fmu_dir, settings=settings)
    monkeypatch.setattr(cfmu, "_FMICALL", None)
    with pytest.raises(CosimError) as slow:
        cosim.run(fmu_dir=fmu_dir, settings=settings)
    assert str(fast.value) == str(slow.value) and "V0" in str(fast.value)


@needs_module
def test_a_non_finite_output_is_named_as_through_ctypes(tmp_path_factory, tmp_path, monkeypatch):
    # MockNan's output y becomes nan at t_nan: the checked read made from C names it as the sum check does
    from mock_fmus.build import build_mocks, write_system

    mocks = build_mocks(tmp_path_factory.getbasetemp() / "mock_fmus")
    ssd = write_system(tmp_path / "n.ssd", {"nan": mocks / "MockNan.fmu", "gain": mocks / "MockGain.fmu"},
                       ["nan.y -> gain.u"], [("nan", "t_nan", 0.3, "Real")], stop=1.0, step=0.1)
    with pytest.raises(CosimError) as fast:
        cosim.run(ssd)
    monkeypatch.setattr(cfmu, "_FMICALL", None)
    with pytest.raises(CosimError) as slow:
        cosim.run(ssd)
    assert str(fast.value) == str(slow.value)
    assert "non-finite value nan.y = nan at t = 0.3 s" in str(fast.value)


@needs_module
def test_set_from_gathers_and_get_finite_flags():
    # C functions of the same signatures as fmi2SetReal / fmi2GetReal stand in for the FMU (_fakes)
    import ctypes

    import numpy as np

    store = np.zeros(3)
    (fn_set, fn_get, _), keep, _, _ = _fakes(store)
    vr = (ctypes.c_uint * 2)(2, 0)
    buf = (ctypes.c_double * 2)()
    base, src = np.array([10.0, 11.0, 12.0, 13.0]), np.array([3, 1], dtype=np.intp)
    call = cfmu._FMICALL
    assert call.set_from(fn_set, 1, ctypes.addressof(vr), 2, ctypes.addressof(buf), base.ctypes.data,
                         src.ctypes.data, False) == 0
    assert store.tolist() == [11.0, 0.0, 13.0]
    out = np.zeros(2)
    assert call.get_finite(fn_get, 1, ctypes.addressof(vr), 2, out.ctypes.data, False) == 0
    assert out.tolist() == [13.0, 11.0]
    store[0] = np.inf
    assert call.get_finite(fn_get, 1, ctypes.addressof(vr), 2, out.ctypes.data, False) == -1
    assert call.get(fn_get, 1, ctypes.addressof(vr), 2, out.ctypes.data, False) == 0  # unchecked


def _fakes(store, status=None):
    """fmi2GetReal / fmi2SetReal / fmi2DoStep stand-ins over ``store`` (ctypes callbacks); ``status``:
    a dict of the status each returns (0 by default), changeable between calls; ``log`` lists the calls."""
    import ctypes

    status = {} if status is None else status
    log = []
    vals = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                            ctypes.POINTER(ctypes.c_double))
    stp = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)

    @vals
    def fake_set(c, vr, n, values):
        log.append(("set", c, [values[i] for i in range(n)]))
        for i in range(n):
            store[vr[i]] = values[i]
        return status.get("set", 0)

    @vals
    def fake_get(c, vr, n, values):
        log.append(("get", c))
        for i in range(n):
            values[i] = store[vr[i]]
        return status.get("get", 0)

    @stp
    def fake_step(c, t, h, no_prior):
        log.append(("step", c, t, h, no_prior))
        store[0] += h  # a state that moves with the step
        return status.get("step", 0)

    keep = (fake_set, fake_get, fake_step)
    addr = [ctypes.cast(f, ctypes.c_void_p).value for f in keep]
    return addr, keep, log, status


@needs_module
def test_get_into_scatters_and_flags():
    import ctypes

    import numpy as np

    store = np.array([1.0, 2.0, 3.0])
    (_, fn_get, _), keep, _, _ = _fakes(store)
    vr = (ctypes.c_uint * 2)(2, 0)
    buf = (ctypes.c_double * 2)()
    base, dst = np.full(5, -1.0), np.array([4, 1], dtype=np.intp)
    call = cfmu._FMICALL
    assert call.get_into(fn_get, 1, ctypes.addressof(vr), 2, ctypes.addressof(buf), base.ctypes.data,
                         dst.ctypes.data, False) == 0
    assert base.tolist() == [-1.0, 1.0, -1.0, -1.0, 3.0]
    store[2] = np.nan
    assert call.get_into(fn_get, 1, ctypes.addressof(vr), 2, ctypes.addressof(buf), base.ctypes.data,
                         dst.ctypes.data, False) == -1
    assert np.isnan(base[4])  # scattered, then flagged (the master names the value from base)


@needs_module
def test_a_program_makes_its_calls_in_order_and_stops_at_the_first_that_fails():
    import ctypes

    import numpy as np

    store = np.array([0.5, 7.0, 8.0])
    (fn_set, fn_get, fn_step), keep, log, status = _fakes(store)
    vr_get, vr_set = (ctypes.c_uint * 2)(0, 2), (ctypes.c_uint * 1)(1)
    out, buf = np.zeros(2), (ctypes.c_double * 1)()
    base, src = np.array([5.0, 6.0, 9.0]), np.array([2], dtype=np.intp)
    call = cfmu._FMICALL
    ops = ((0, fn_step, 11, 0, 0, 0, 0, 0, 0),  # step component 11
           (1, fn_get, 12, ctypes.addressof(vr_get), 2, out.ctypes.data, 0, 0, 0),  # get_finite of vr 0, 2
           (3, fn_set, 13, ctypes.addressof(vr_set), 1, ctypes.addressof(buf), base.ctypes.data, src.ctypes.data, 0))
    prog = call.program(ops)
    assert call.run(prog, 2.0, 0.25) is None
    assert log == [("step", 11, 2.0, 0.25, 1), ("get", 12), ("set", 13, [9.0])]
    assert out.tolist() == [0.75, 8.0] and store.tolist() == [0.75, 9.0, 8.0]
    # a status worse than warning stops the program at that call; warning (1) does not
    log.clear()
    status["step"] = 1
    assert call.run(prog, 2.25, 0.25) is None and len(log) == 3
    log.clear()
    status["step"], status["get"] = 0, 2
    assert call.run(prog, 2.5, 0.25) == (1, 2) and [e[0] for e in log] == ["step", "get"]
    log.clear()
    status["get"] = 0
    store[2] = np.inf
    assert call.run(prog, 2.75, 0.25) == (1, -1) and [e[0] for e in log] == ["step", "get"]


@needs_module
def test_a_program_refuses_calls_it_cannot_make():
    call = cfmu._FMICALL
    with pytest.raises(TypeError, match="expected a tuple of calls"):
        call.program([(0, 1, 1, 0, 0, 0, 0, 0, 0)])
    with pytest.raises(TypeError, match="call 0: expected a tuple of 9 ints"):
        call.program(((0, 1, 1),))
    with pytest.raises(ValueError, match="call 1: kind: expected 0"):
        call.program(((0, 1, 1, 0, 0, 0, 0, 0, 0), (7, 1, 1, 0, 0, 0, 0, 0, 0)))
    with pytest.raises(ValueError, match="call 0: fn and component"):
        call.program(((0, 0, 1, 0, 0, 0, 0, 0, 0),))
    with pytest.raises(ValueError, match=r"call 0: vr, values \(and base, index\)"):
        call.program(((3, 1, 1, 8, 2, 8, 0, 0, 0),))
    with pytest.raises(TypeError, match=r"run\(program, t, h\)"):
        call.run(call.program(()), 0.0)


def _no_program(monkeypatch):
    from cosim.algorithm import Algorithm

    monkeypatch.setattr(Algorithm, "_compile_program", lambda self, compiled: False)


@needs_module
def test_the_step_as_one_program_equals_its_calls_one_by_one_byte_for_byte(fmu_dir, tmp_path, monkeypatch):
    from cosim.algorithm import Algorithm

    made = []
    orig = Algorithm._compile_program
    monkeypatch.setattr(Algorithm, "_compile_program", lambda self, c: made.append(orig(self, c)) or made[-1])
    settings = RunSettings(stop=3.0, step=0.01)
    r = cosim.run(fmu_dir=fmu_dir, settings=settings, out=tmp_path / "program.csv")
    assert made and made[0], "the uniform run did not go through a program"
    _no_program(monkeypatch)
    r1 = cosim.run(fmu_dir=fmu_dir, settings=settings, out=tmp_path / "calls.csv")
    assert filecmp.cmp(tmp_path / "program.csv", tmp_path / "calls.csv", shallow=False)
    assert r.stats["calls"] == r1.stats["calls"]


@needs_module
@pytest.mark.parametrize("case", ["first step refused", "second step refused", "non-finite output"])
def test_a_program_fails_as_its_calls_one_by_one(case, fmu_dir, tmp_path_factory, tmp_path, monkeypatch):
    from mock_fmus.build import build_mocks, write_system

    mocks = build_mocks(tmp_path_factory.getbasetemp() / "mock_fmus")
    if case == "first step refused":  # an altitude command of 1e9 ft: the plant (the first) refuses at 0.02 s
        def go():
            return cosim.run(fmu_dir=fmu_dir, settings=RunSettings(stop=1.0, step=0.01, start_values=("gndsc.h_cmd=1e9",)))
    elif case == "second step refused":  # the source (the second FMU) refuses from 0.3 s, the gain stepped
        ssd = write_system(tmp_path / "s.ssd", {"gain": mocks / "MockGain.fmu", "src": mocks / "MockSource.fmu"},
                           ["src.y -> gain.u"], [("src", "fail_at", 0.3, "Real")], stop=1.0, step=0.1)

        def go():
            return cosim.run(ssd)
    else:  # the first FMU's output y becomes nan at 0.3 s, read by the program's get after the steps
        ssd = write_system(tmp_path / "n.ssd", {"nan": mocks / "MockNan.fmu", "gain": mocks / "MockGain.fmu"},
                           ["nan.y -> gain.u"], [("nan", "t_nan", 0.3, "Real")], stop=1.0, step=0.1)

        def go():
            return cosim.run(ssd)
    from cosim.algorithm import Algorithm

    seen = []
    orig = Algorithm._program_failed
    monkeypatch.setattr(Algorithm, "_program_failed", lambda self, *a: seen.append(a[1]) or orig(self, *a))
    with pytest.raises(CosimError) as fast:
        go()
    assert len(seen) == 1, "the failure did not come from a program"
    _no_program(monkeypatch)
    with pytest.raises(CosimError) as slow:
        go()
    assert str(fast.value) == str(slow.value)
    assert (fast.value.instance, fast.value.time, fast.value.status) == (slow.value.instance, slow.value.time,
                                                                         slow.value.status)
    assert {"first step refused": "plant", "second step refused": "src", "non-finite output": "nan"}[case] \
        == fast.value.instance
