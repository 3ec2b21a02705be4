"""The velocity PID's compiled step (fmus/velocity_pid/_pid.c) against the Python code it stands in
for: the same bits, the Python code where it would raise, clear errors for arrays of the wrong kind."""
import math

import numpy as np
import pytest

from helpers import value_bits

from fmus.common.kernels import numpy_blas
from fmus.velocity_pid import pid
from fmus.velocity_pid.pid import PidGains, PidState, advance_and_prefilter

needs_kernel = pytest.mark.skipif(pid.KERNEL is None or numpy_blas() is None,
                                  reason="the optional C kernel or numpy's BLAS is not here")


def _cases(rng, n):
    out = []
    for _ in range(n):
        limits = bool(rng.random() < 0.5)
        g = PidGains(Kp=float(rng.uniform(0, 2)), Ki=float(rng.uniform(0, 0.01)), Kd=float(rng.uniform(0, 0.1)),
                     T_f=float(rng.choice([0.05, 0.01, 0.2])), limits=limits, Phi_min=0.0,
                     Phi_max=float(rng.choice([1.5, 0.3])))
        s = PidState(float(rng.normal(0, 100)), float(rng.normal(0, 50)))
        e = float(rng.normal(0, 50)) if rng.random() > 0.05 else float(rng.choice([0.0, -0.0, math.inf]))
        r = rng.normal(8000.0, 300.0, 3) * np.array([1.0, 1e-2, 1e-4])
        out.append((g, s, e, float(rng.choice([0.01, 0.001, 0.02])), r, float(rng.normal(8250, 100)),
                    float(rng.uniform(0.1, 1)), float(rng.uniform(0.1, 1)), float(rng.uniform(0.3, 1))))
    return out


def _bits(res):
    s, r = res
    return value_bits([s.I, s.x_f, *r])


@needs_kernel
def test_pid_step_equals_python_bit_for_bit(monkeypatch):
    cases = _cases(np.random.default_rng(40), 2000)
    with np.errstate(all="ignore"):
        fast = [_bits(advance_and_prefilter(*c)) for c in cases]
        monkeypatch.setattr(pid, "KERNEL", None)
        for c, got in zip(cases, fast):
            assert got == _bits(advance_and_prefilter(*c)), c


@needs_kernel
def test_pid_step_falls_back_where_python_raises_and_checks_its_arrays():
    g = PidGains(T_f=0.0)
    with pytest.raises(ZeroDivisionError):  # the Python code's own error, from its division by T_f
        advance_and_prefilter(g, PidState(), 1.0, 0.01, np.zeros(3), 1.0, 0.3, 0.2, 0.7)
    k, gains = pid.KERNEL, (0.5, 0.001, 0.01, 0.05, False, 0.0, 1.5)
    with pytest.raises(TypeError, match="r: expected a contiguous float64 array of 3 entries"):
        k.step(np.empty(3), np.zeros(4), np.zeros(12), 1.0, 0.0, 0.0, 1.0, 0.01, gains, numpy_blas().dgemv)
    with pytest.raises(TypeError, match="hold: expected a contiguous float64 array of 12 entries"):
        k.step(np.empty(3), np.zeros(3), np.zeros(9), 1.0, 0.0, 0.0, 1.0, 0.01, gains, numpy_blas().dgemv)
    with pytest.raises(ValueError, match="address of numpy's cblas_dgemv"):
        k.step(np.empty(3), np.zeros(3), np.zeros(12), 1.0, 0.0, 0.0, 1.0, 0.01, gains, 0)
    with pytest.raises(TypeError, match="gains: tuple of 7"):
        k.step(np.empty(3), np.zeros(3), np.zeros(12), 1.0, 0.0, 0.0, 1.0, 0.01, gains[:6], numpy_blas().dgemv)
