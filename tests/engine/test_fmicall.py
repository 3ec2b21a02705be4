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
    # a C function of the same signature as fmi2SetReal / fmi2GetReal stands in for the FMU: memcpy-like
    # round trip through a ctypes callback that copies the values it is given into a store
    import ctypes

    import numpy as np

    store = np.zeros(3)
    proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                             ctypes.POINTER(ctypes.c_double))

    @proto
    def fake_set(c, vr, n, values):
        for i in range(n):
            store[vr[i]] = values[i]
        return 0

    @proto
    def fake_get(c, vr, n, values):
        for i in range(n):
            values[i] = store[vr[i]]
        return 0

    fn_set, fn_get = (ctypes.cast(f, ctypes.c_void_p).value for f in (fake_set, fake_get))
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
