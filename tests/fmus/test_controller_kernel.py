"""The controller's compiled elementwise steps (fmus/gndsc_controller/_arrays.c) against the numpy
statements they stand in for: the same bits, and clear errors for arrays of the wrong kind."""
import math

import numpy as np
import pytest

from helpers import value_bits

from fmus.common.kernels import numpy_blas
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


# ---- the indirect design's laws in C (indirect_pre / indirect_post) ---------------------------------
_FIELDS = ("delta_e", "h_r", "e_h", "gamma_d", "gammadot_d", "x1t", "x2c", "x2t", "x3c", "x3t", "xdot2d", "xdot3d",
           "m1", "m3", "u1N", "u3N", "u1r", "u3r", "dw1", "dw3", "dWg1", "dWg3", "dth1", "dth3", "freeze_int",
           "freeze_adapt", "dw")


def _outcome(c, s, y):
    """Every field of the evaluation (dw too, see value_bits), or the exception's type: what the laws give."""
    try:
        with np.errstate(all="ignore"):
            ev = c.evaluate(s, y)
    except (ArithmeticError, ValueError) as e:
        return type(e)
    return [value_bits(getattr(ev, f)) for f in _FIELDS]


def _law_cases(c, rng, n):
    """States and measurements around the paper's flight condition, inside and outside the NN windows,
    with the odd special value (zero, inf, nan, a zero estimate Wg1_hat)."""
    cases = []
    for _ in range(n):
        s = c.start(Measurement(7850.0, 86000.0, 0.0, 0.0611, 0.0, 87000.0))
        s[:3] = (86000.0 + rng.normal(0, 300), rng.normal(0, 20), rng.normal(0, 2))
        s[3:6] = rng.normal(0, [50.0, 0.05, 0.2])
        s[6:8] *= rng.uniform(0.5, 1.5, 2)
        s[c.W:] = rng.normal(0, 1e-2, len(s) - c.W)
        y = [7850.0 + rng.normal(0, 400), 86000.0 + rng.normal(0, 500), rng.normal(0, 0.05),
             0.0611 + rng.normal(0, 0.3), rng.normal(0, 0.5)]
        if rng.random() < 0.1:
            y[int(rng.integers(5))] = float(rng.choice([0.0, -0.0, math.inf, math.nan, 1e200]))
        if rng.random() < 0.05:
            s[int(rng.choice([6, 7]))] = 0.0  # a zero estimate: Python divides by zero
        cases.append((s, Measurement(*y, 87000.0)))
    return cases


@needs_kernel
@pytest.mark.parametrize("switching", [True, False])
def test_indirect_laws_in_c_equal_python_bit_for_bit(switching, numpy_only):
    c = Gndsc(GndscParams(design=1, switching=switching))
    assert c._law is not None
    cases = _law_cases(c, np.random.default_rng(20 + switching), 1500)
    compiled = sum(c._evaluate_compiled(s, y) is not None for s, y in cases)
    assert compiled > 0.8 * len(cases)  # the C laws ran, not the Python code they fall back to
    fast = [_outcome(c, s, y) for s, y in cases]
    norms = [c.norms(s) for s, _ in cases]
    numpy_only()
    for (s, y), got, n in zip(cases, fast, norms):
        assert got == _outcome(c, s, y), (s[:10], y)
        assert n == c.norms(s)


@needs_kernel
def test_indirect_advance_in_c_equals_python_bit_for_bit(numpy_only):
    # the state after a step from random states (the estimates inside, on and beyond their projection
    # bounds), rates and steps
    c = Gndsc(GndscParams(design=1, alpha3=0.03))  # the DSC filters' factors apart
    rng = np.random.default_rng(30)
    cases = []
    for s, y in _law_cases(c, rng, 600):
        try:
            with np.errstate(all="ignore"):
                ev = c.evaluate(s, y)
        except (ArithmeticError, ValueError):
            continue
        if not math.isfinite(ev.delta_e):
            continue
        (lo1, hi1), (lo3, hi3) = c.Wg1_bounds, c.Wg3_bounds
        s[6] = float(rng.choice([lo1, hi1, 0.5 * (lo1 + hi1), lo1 - 1e-3, hi1 * 1.01]))
        s[7] = float(rng.choice([lo3, hi3, 0.5 * (lo3 + hi3), lo3 * 1.01, hi3 + 1e-9]))
        ev.dWg1, ev.dWg3 = float(rng.normal(0, 1e-2)), float(rng.normal(0, 1e-4))
        cases.append((s, ev, y, float(rng.choice([0.01, 0.001, 0.02, 0.005]))))
    assert len(cases) > 400
    fast = [c.advance(s, ev, y, h) for s, ev, y, h in cases]
    numpy_only()
    for (s, ev, y, h), got in zip(cases, fast):
        assert same_bits(got, c.advance(s, ev, y, h))


def test_numpy_blas_is_numpys_dot():
    import ctypes
    blas = numpy_blas()
    if blas is None:
        pytest.skip("numpy's BLAS is not the wheels' ILP64 OpenBLAS here: the C laws are not used")
    i64, ptr, dbl = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
    ddot = ctypes.CFUNCTYPE(dbl, i64, ptr, i64, ptr, i64)(blas.ddot)
    dgemv = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_int, i64, i64, dbl, ptr, i64, ptr, i64, dbl, ptr,
                             i64)(blas.dgemv)
    rng = np.random.default_rng(7)
    naive_differs = 0
    for n in rng.integers(1, 400, 300):
        a, b = rng.normal(size=n) * 10.0 ** rng.uniform(-4, 4, n), rng.normal(size=n)
        assert float(a.dot(b)) == 0.0 + ddot(int(n), a.ctypes.data, 1, b.ctypes.data, 1)
        naive_differs += float(a.dot(b)) != math.fsum(a * b)
    assert naive_differs > 0  # the order of the sum matters: the check can tell one BLAS from another
    for _ in range(2000):  # the prefilter's 3x3 product, from a state vector's head as in Gndsc.advance
        A, s = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-5, 5, (3, 3)), rng.normal(size=13)
        y = np.zeros(3)
        dgemv(101, 111, 3, 3, 1.0, A.ctypes.data, 3, s.ctypes.data, 1, 0.0, y.ctypes.data, 1)
        assert A.dot(s[:3]).tobytes() == y.tobytes()


@needs_kernel
def test_indirect_laws_in_c_only_where_they_are_the_papers():
    assert Gndsc(GndscParams(design=2))._law is None  # the direct design stays Python
    assert Gndsc(GndscParams(design=1), switch=lambda x: 1.0)._law is None  # a switching function of one's own


@needs_kernel
def test_indirect_law_checks_its_arrays_once_with_clear_errors():
    c = Gndsc(GndscParams(design=1))
    law, d = c._law
    theta = np.empty(c.size - c.W)
    where, cc, nk = c._rbf._pass[True]
    K = np.array([float(c._cv[0])] * len(G.LAW_CONSTANTS))
    args = [K, where, cc, nk, c._rbf._early_idx_t, c.nn1.size, c._dw_d, c._dw_g, d, theta, *numpy_blas()]
    ARRAYS.indirect_law(*args)  # the arrays as the controller passes them
    for k, bad in ((0, K[:-1]), (1, where + 3), (5, len(theta) + 1), (8, d[:-1])):
        with pytest.raises(ValueError, match="expected 49 constants K"):
            ARRAYS.indirect_law(*args[:k], bad, *args[k + 1:])
    with pytest.raises(ValueError, match="index arrays"):
        ARRAYS.indirect_law(*args[:4], (c._rbf._early_idx_t[0] + len(d),), *args[5:])
    with pytest.raises(TypeError, match="where: expected a contiguous intp array"):
        ARRAYS.indirect_law(K, cc, *args[2:])
    with pytest.raises(ValueError, match="read-only"):
        ARRAYS.indirect_law(*args[:9], _read_only(len(theta)), *args[10:])
    with pytest.raises(ValueError, match="addresses of numpy's cblas_ddot and cblas_dgemv"):
        ARRAYS.indirect_law(*args[:11], 0)
    with pytest.raises(TypeError, match="tuple of 5 floats"):
        ARRAYS.indirect_pre(law, np.zeros(c.size), (1.0,) * 4)
    with pytest.raises(ValueError, match=f"s: expected {c.size} entries"):
        ARRAYS.indirect_pre(law, np.zeros(c.size - 1), (1.0,) * 5)
    with pytest.raises(ValueError, match="PyCapsule_GetPointer|capsule"):
        ARRAYS.indirect_norms(object(), np.zeros(c.size))
    assert ARRAYS.indirect_pre(law, np.zeros(c.size), (math.nan,) * 5) is False  # Python's turn
    with pytest.raises(RuntimeError, match="indirect_pre did not succeed"):
        ARRAYS.indirect_post(law, np.zeros(c.size), np.empty(len(theta)))
