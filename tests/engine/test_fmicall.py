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
    with pytest.raises(ValueError, match="vr and values"):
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
