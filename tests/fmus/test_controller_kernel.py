"""The controller's compiled elementwise steps (fmus/gndsc_controller/_arrays.c) against the numpy
statements they stand in for: the same bits, and clear errors for arrays of the wrong kind."""
import math

import numpy as np
import pytest

from fmus.gndsc_controller import gndsc as G
from fmus.gndsc_controller import rbf
from fmus.gndsc_controller.gndsc import Gndsc, GndscParams, Measurement

ARRAYS = rbf.ARRAYS
needs_kernel = pytest.mark.skipif(ARRAYS is None, reason="the optional C kernel is not built here")


@pytest.fixture
def numpy_only(monkeypatch):
    """Call it to run the numpy statements (the kernel switched off in both modules)."""
    def off():
        monkeypatch.setattr(rbf, "ARRAYS", None)
        monkeypatch.setattr(G, "ARRAYS", None)
    return off


def same_bits(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def _values(rng, k):
    # normalized NN inputs, inside and far outside the window, and the odd special value
    v = list(rng.uniform(-3.0, 3.0, k))
    if rng.random() < 0.2:
        v[int(rng.integers(k))] = float(rng.choice([0.0, -0.0, 1e300, -1e-300, 40.0]))
    return tuple(float(x) for x in v)


@needs_kernel
@pytest.mark.parametrize("design", [1, 2])
def test_rbf_basis_equals_numpy_bit_for_bit(design, numpy_only):
    c = Gndsc(GndscParams(design=design))
    k = 3 if design == 1 else 4
    rng = np.random.default_rng(design)
    cases = [_values(rng, k) for _ in range(400)]
    fast = [c._rbf.early(v) for v in cases]
    assert same_bits(fast[0], c._rbf.early(list(cases[0])))  # a list is taken as the tuple
    numpy_only()
    with np.errstate(all="ignore"):  # 1e300 overflows: inf and nan, the same in both
        for v, got in zip(cases, fast):
            assert same_bits(got, c._rbf.early(v)), v


@needs_kernel
@pytest.mark.parametrize("design", [1, 2])
def test_rates_equal_numpy_bit_for_bit(design, numpy_only):
    c = Gndsc(GndscParams(design=design))
    rng = np.random.default_rng(10 + design)
    n = c.size - c.W
    cases = [(rng.normal(0, 1e-3, n), rng.uniform(0, 0.5, n), float(rng.normal()), float(rng.normal()))
             for _ in range(200)]
    fast = [c._dw(w, th, k1, k3) for w, th, k1, k3 in cases]
    numpy_only()
    for (w, th, k1, k3), got in zip(cases, fast):
        assert same_bits(got, c._dw(w, th, k1, k3))


@needs_kernel
@pytest.mark.parametrize("design", [1, 2])
def test_closed_controller_loop_equals_numpy_bit_for_bit(design, numpy_only):
    # evaluate and advance over 300 samples on a wandering measurement: every state entry the same
    def run():
        c = Gndsc(GndscParams(design=design))
        y = Measurement(7850.0, 86000.0, 0.0, 0.0610865238198, 0.0, 87000.0)
        s = c.start(y)
        out = []
        for n in range(300):
            y = Measurement(7850.0 + n, 86000.0 + 3.0 * n, 1e-4 * math.sin(n / 7), 0.061 + 1e-3 * math.cos(n / 5),
                            1e-3 * math.sin(n / 3), 87000.0)
            ev = c.evaluate(s, y)
            s = c.advance(s, ev, y, 0.01)
            out.append(s)
            out.append(np.array([ev.delta_e, ev.u1N, ev.u3N]))
        return out
    fast = run()
    numpy_only()
    for a, b in zip(fast, run()):
        assert same_bits(a, b)


@needs_kernel
def test_wrong_arrays_get_clear_errors():
    d, e = np.zeros(4), np.ones(4)
    where = np.zeros(4, dtype=np.intp)
    with pytest.raises(TypeError, match="where: expected a contiguous intp array"):
        ARRAYS.factors((1.0,), np.zeros(4), d, d, np.empty(4))
    with pytest.raises(TypeError, match="out: expected a contiguous float64 array"):
        ARRAYS.factors((1.0,), where, d, d, np.empty(4, dtype=np.float32))
    with pytest.raises(IndexError, match="where is out of range"):
        ARRAYS.factors((1.0,), where + 1, d, d, np.empty(4))
    with pytest.raises(ValueError, match="one length"):
        ARRAYS.factors((1.0,), where, d, np.zeros(3), np.empty(4))
    with pytest.raises(IndexError, match="out of range"):
        ARRAYS.gather(np.empty(4), e, (where + 4,))
    with pytest.raises(ValueError, match="not C-contiguous"):  # numpy's own refusal of the buffer
        ARRAYS.gather(np.empty(2), e[::2], (where[:2],))
    with pytest.raises(ValueError):
        ARRAYS.rates(np.empty(4), e, e, e, e, 5, 1.0, 1.0)
    with pytest.raises(ValueError):
        ARRAYS.euler(np.empty(4), np.zeros(4), np.zeros(4), 0.01, (1.0,))
    with pytest.raises(ValueError, match="read-only"):  # numpy refuses a writable buffer of it
        ARRAYS.factors((1.0,), where, d, d, _read_only(4))


def _read_only(n):
    a = np.empty(n)
    a.setflags(write=False)
    return a
