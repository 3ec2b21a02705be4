"""The compiled RK4 kernel of the plant (fmus/hfv_plant/_rk4.c) against the Python code it repeats.

The kernel is optional (built by ``pip install`` where a C compiler is found); where it runs, every
result must be the Python code's to the bit, and wherever the Python code raises, the kernel must
step aside so that the same exception is raised.
"""
import math
import os
import random
import subprocess
import sys

import pytest

from fmus.hfv_plant import model as M

KERNEL = M.KERNEL
needs_kernel = pytest.mark.skipif(KERNEL is None, reason="the optional C kernel is not built here")


def _python(state, de, phi, H, dt_max, c):
    n = M.substeps(H, dt_max)
    return M._rk4_steps(*(float(v) for v in state), de, phi, H / n, n, c)


@needs_kernel
def test_kernel_equals_python_bit_for_bit_over_the_envelope():
    rng = random.Random(20151001)
    for _ in range(5000):
        p = M.PlantParams(dCL=rng.uniform(-0.3, 0.3), dCD=rng.uniform(-0.3, 0.3), dCM=rng.uniform(-0.3, 0.3),
                          dCMde=rng.uniform(-0.3, 0.3), dT=rng.uniform(-0.3, 0.3))
        c = p.coefficients()
        x = (rng.uniform(5000.0, 12000.0), rng.uniform(60000.0, 120000.0), rng.uniform(-0.3, 0.5),
             rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5))
        de, phi = rng.uniform(-0.5, 0.5), rng.uniform(0.0, 1.5)
        H, dt_max = rng.choice([(0.01, 0.005), (0.001, 0.005), (0.01, 0.001), (0.02, 0.003), (1e-4, 1e-4)])
        got = M.integrate(x, de, phi, H, dt_max, c)
        assert got == _python(x, de, phi, H, dt_max, c), (x, de, phi, H, dt_max, p)
        assert all(type(v) is float for v in got)


@needs_kernel
def test_kernel_agrees_with_the_reference_rk4_step():
    # the unrolled horizon against the documented one-step function, through the kernel
    c = M.NOMINAL.coefficients()
    x = (7850.0, 86000.0, 0.03, 0.001, -0.002)
    ref = x
    for _ in range(4):
        ref = M.rk4_step(ref, 0.12, 0.2, 0.0025, c)
    assert KERNEL(*x, 0.12, 0.2, 0.0025, 4, c) == ref


@needs_kernel
@pytest.mark.parametrize("state, exc", [
    ((7850.0, -2.0e7, 0.03, 0.0, 0.0), OverflowError),      # exp of the density law overflows
    ((0.0, 86000.0, 0.03, 0.0, 0.0), ZeroDivisionError),     # V = 0 in the flight-path equation
    ((7850.0, 86000.0, math.inf, 0.0, 0.0), ValueError),     # sin of an infinite alpha
])
def test_where_python_raises_the_kernel_steps_aside(state, exc):
    c = M.NOMINAL.coefficients()
    assert KERNEL(*state, 0.1, 0.2, 0.005, 2, c) is None
    with pytest.raises(exc):
        M.integrate(state, 0.1, 0.2, 0.01, 0.005, c)


@needs_kernel
def test_non_finite_values_take_the_python_path():
    c = M.NOMINAL.coefficients()
    state = (7850.0, 86000.0, math.nan, 0.0, 0.0)
    assert KERNEL(*state, 0.1, 0.2, 0.005, 2, c) is None
    got = M.integrate(state, 0.1, 0.2, 0.01, 0.005, c)
    assert all(math.isnan(v) for v in got) and len(got) == 5


@needs_kernel
def test_kernel_rejects_wrong_arguments_with_a_message():
    c = M.NOMINAL.coefficients()
    with pytest.raises(TypeError, match="10 arguments"):
        KERNEL(1.0, 2.0)
    with pytest.raises(TypeError, match="26 floats"):
        KERNEL(7850.0, 86000.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.005, 1, c[:5])
    with pytest.raises(TypeError):
        KERNEL("V", 86000.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.005, 1, c)


@needs_kernel
@pytest.mark.slow
def test_fmus_with_and_without_the_kernels_write_the_same_bytes(fmu_dir, tmp_path):
    # the whole closed loop through the FMUs, once with both kernels (plant, controller) and once
    # with the Python code
    out = {}
    for label, env in (("kernel", {}), ("python", {"HFV_COSIM_PURE_PYTHON": "1"})):
        csv = tmp_path / f"{label}.csv"
        code = ("import sys; from pathlib import Path; from cosim import execution; "
                f"execution.run(fmu_dir=Path({str(fmu_dir)!r}), step=0.01, stop=5.0, build=False, "
                f"out={str(csv)!r}, keep=False); "
                "print(sorted({m.KERNEL is not None for n, m in sys.modules.items() if n.endswith('hfv_plant.model')}"
                " | {m.ARRAYS is not None for n, m in sys.modules.items() if n.endswith('gndsc_controller.rbf')}))")
        r = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split()[-1] == ("[True]" if label == "kernel" else "[False]"), r.stdout
        out[label] = csv.read_bytes()
    assert out["kernel"] == out["python"]


def _outputs_python(x, de, phi, c):
    V, h, alpha, gamma, q = x
    qbar, D, L, a2, qSc, M0 = M.state_forces(V, h, alpha, c)
    T, Myy = M.input_forces(alpha, a2, qSc, M0, de, phi, c)
    return (V, h, alpha, gamma, alpha + gamma, q, T, D, L, Myy, qbar)


@needs_kernel
def test_outputs_kernel_equals_python_bit_for_bit_over_the_envelope():
    rng = random.Random(20151002)
    for _ in range(5000):
        c = M.PlantParams(dCL=rng.uniform(-0.3, 0.3), dCD=rng.uniform(-0.3, 0.3), dCM=rng.uniform(-0.3, 0.3),
                          dCMde=rng.uniform(-0.3, 0.3), dT=rng.uniform(-0.3, 0.3)).coefficients()
        x = (rng.uniform(5000.0, 12000.0), rng.uniform(60000.0, 120000.0), rng.uniform(-0.3, 0.5),
             rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5))
        de, phi = rng.uniform(-0.5, 0.5), rng.uniform(0.0, 1.5)
        got = M.OUTPUTS_KERNEL(*x, de, phi, c)
        assert got == _outputs_python(x, de, phi, c), (x, de, phi)
        assert all(type(v) is float for v in got) and len(got) == len(M.OUTPUTS)


def test_outputs_are_forces_and_the_state_in_the_declared_order():
    # the documented forces() and the state, named as the FMU declares its outputs
    c = M.NOMINAL.coefficients()
    x = (7900.0, 86500.0, 0.04, 0.002, -0.001)
    y = dict(zip(M.OUTPUTS, M.outputs(*x, 0.1, 0.3, c)))
    T, D, L, Myy, qbar = M.forces(x[0], x[1], x[2], 0.1, 0.3, c)
    assert (y["T"], y["D"], y["L"], y["Myy"], y["qbar"]) == (T, D, L, Myy, qbar)
    assert (y["V"], y["h"], y["alpha"], y["gamma"], y["q"]) == x and y["theta"] == x[2] + x[3]
    from fmus.hfv_plant.HfvPlant import HfvPlant

    declared = [v.name for v in HfvPlant(instance_name="p", resources="").vars.values()
                if v.causality.name == "output"]
    assert declared == list(M.OUTPUTS)


@needs_kernel
def test_where_python_raises_the_outputs_kernel_steps_aside():
    c = M.NOMINAL.coefficients()
    x = (7850.0, -2.0e7, 0.03, 0.0, 0.0)  # exp of the density law overflows
    assert M.OUTPUTS_KERNEL(*x, 0.1, 0.2, c) is None
    with pytest.raises(OverflowError):
        M.outputs(*x, 0.1, 0.2, c)
    nan = (7850.0, math.nan, 0.03, 0.0, 0.0)
    assert M.OUTPUTS_KERNEL(*nan, 0.1, 0.2, c) is None
    assert math.isnan(M.outputs(*nan, 0.1, 0.2, c)[-1])
    with pytest.raises(TypeError, match="8 arguments"):
        M.OUTPUTS_KERNEL(1.0, 2.0)
    with pytest.raises(TypeError, match="26 floats"):
        M.OUTPUTS_KERNEL(*x, 0.1, 0.2, c[:5])
