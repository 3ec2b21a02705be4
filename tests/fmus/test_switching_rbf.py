"""Switching function B of (17)-(18) as read in docs/model.md (gap 1), the window map (gap 2), and the
Gaussian RBF grid of (13).

Every expected value is an analytic fact or is recomputed here from the printed formula.
"""
import math

import numpy as np
import pytest

from fmus.gndsc_controller.rbf import RbfGrid, RbfStack
from fmus.gndsc_controller.switching import normalize, smooth_switch

R1, R2 = 0.1, 1.0  # Section VI: r_i1 = 0.1, r_i2 = 1


# ---- smooth_switch --------------------------------------------------------------------------

@pytest.mark.parametrize("x", [0.0, 0.05, -0.05, R1, -R1])
def test_switch_is_one_inside_r1(x):
    assert smooth_switch(x, R1, R2, 1.0, 2.0) == 1.0


@pytest.mark.parametrize("x", [R2, -R2, 1.5, -3.0, 1e6])
def test_switch_is_zero_outside_r2(x):
    assert smooth_switch(x, R1, R2, 1.0, 2.0) == 0.0


def test_switch_strictly_between_zero_and_one_in_the_band():
    xs = np.linspace(R1, R2, 2001)[1:-1]
    # Close to r2 the value underflows towards 0 (C^inf flat); stay where it is representable.
    xs = xs[xs < 0.95]
    for x in xs:
        v = smooth_switch(float(x), R1, R2, 1.0, 2.0)
        assert 0.0 < v < 1.0, x


def test_switch_even():
    rng = np.random.default_rng(1)
    for x in rng.uniform(-1.5, 1.5, 200):
        assert smooth_switch(float(x), R1, R2) == smooth_switch(float(-x), R1, R2)


def test_switch_monotone_decreasing_in_band():
    xs = np.linspace(R1, R2, 501)[1:-1]
    v = np.array([smooth_switch(float(x), R1, R2, 1.0, 2.0) for x in xs])
    d = np.diff(v)
    # Strictly decreasing wherever the values are not both underflowed to 0.
    nz = (v[:-1] > 0.0)
    assert np.all(d[nz] < 0.0)
    assert np.all(d <= 0.0)


def test_switch_continuous_at_r1_and_r2():
    for eps in (1e-4, 1e-6, 1e-8):
        assert smooth_switch(R1 + eps, R1, R2) == pytest.approx(1.0, abs=10 * eps)
        assert smooth_switch(-(R1 + eps), R1, R2) == pytest.approx(1.0, abs=10 * eps)
    # At r2 the exponent -(r2^2 - r1^2)^b / (r2^2 - x^2)^b -> -inf: B -> 0 (faster than any power).
    for eps in (1e-2, 1e-3):
        assert smooth_switch(R2 - eps, R1, R2) < 1e-40
        assert smooth_switch(-(R2 - eps), R1, R2) < 1e-40
    # ... and a little further inside it is clearly non-zero, so the limit is approached, not jumped.
    assert smooth_switch(R2 - 0.2, R1, R2) > 1e-3


def test_switch_C1_at_r1_for_b2_but_not_b1():
    # b = 2: near r1, 1 - B ~ (2 r1 eps)^2 / (r2^2 - r1^2)^2, so (1 - B)/eps ~ 4 r1^2 eps/(r2^2-r1^2)^2 -> 0.
    c2 = 4 * R1 ** 2 / (R2 ** 2 - R1 ** 2) ** 2
    for eps in (1e-3, 1e-4, 1e-5):
        slope = (smooth_switch(R1 + eps, R1, R2, 1.0, 2.0) - 1.0) / eps
        assert abs(slope) < 1.2 * c2 * eps
        assert abs(slope) > 0.8 * c2 * eps  # and not identically flat
    # b = 1 (C^0 only): the one-sided slope tends to -2 r1 / (r2^2 - r1^2), not 0.
    c1 = 2 * R1 / (R2 ** 2 - R1 ** 2)
    slope1 = (smooth_switch(R1 + 1e-7, R1, R2, 1.0, 1.0) - 1.0) / 1e-7
    assert slope1 == pytest.approx(-c1, rel=1e-4)


def test_switch_hand_value():
    # docs/model.md: B(x) = exp(-(x^2 - r1^2)^b / (spread (r2^2 - x^2)^b)), x = 0.5, r1 = 0.1, r2 = 1, b = 2:
    # (0.25 - 0.01)^2 = 0.0576, (1 - 0.25)^2 = 0.5625, ratio 0.1024 -> exp(-0.1024).
    assert smooth_switch(0.5, 0.1, 1.0, 1.0, 2.0) == pytest.approx(math.exp(-0.1024), rel=1e-14)
    # spread = 2 halves the exponent.
    assert smooth_switch(-0.5, 0.1, 1.0, 2.0, 2.0) == pytest.approx(math.exp(-0.0512), rel=1e-14)
    assert math.exp(-0.1024) == pytest.approx(0.90267, abs=1e-5)


def test_normalize_window():
    lo, hi = 0.04, 0.09  # x2 window of Section VI
    assert normalize(lo, lo, hi) == pytest.approx(-1.0, abs=1e-15)
    assert normalize(hi, lo, hi) == pytest.approx(1.0, abs=1e-15)
    assert normalize(0.065, lo, hi) == pytest.approx(0.0, abs=1e-14)
    assert normalize(0.0775, lo, hi) == pytest.approx(0.5, abs=1e-13)
    assert normalize(0.008, -0.008, 0.008) == 1.0 and normalize(-0.008, -0.008, 0.008) == -1.0


# ---- RbfGrid --------------------------------------------------------------------------------

@pytest.mark.parametrize("nodes", [(21,), (7, 7, 3), (7, 3), (7, 7, 3, 3), (1, 5)])
def test_grid_size_and_centres(nodes):
    g = RbfGrid(nodes)
    assert g.size == int(np.prod(nodes))
    assert g(np.zeros(len(nodes))).shape == (g.size,)
    for d, n in enumerate(nodes):
        c = np.asarray(g.centres[d])
        assert len(c) == n
        if n > 1:
            assert c[0] == -1.0 and c[-1] == 1.0
            np.testing.assert_allclose(np.diff(c), 2.0 / (n - 1), rtol=1e-12)
        else:
            assert c[0] == 0.0


@pytest.mark.parametrize("prefactor", [True, False])
@pytest.mark.parametrize("nodes", [(21,), (7, 7, 3), (7, 7, 3, 3)])
def test_basis_at_centre_equals_scale(nodes, prefactor):
    g = RbfGrid(nodes, prefactor=prefactor)
    rng = np.random.default_rng(0)
    for i in rng.integers(0, g.size, 10):
        theta = g(g.centre(int(i)))
        assert theta[i] == pytest.approx(g.scale, rel=1e-14)
        assert np.max(theta) == pytest.approx(g.scale, rel=1e-14)


def _direct_gaussian(x, nodes, width, prefactor):
    """Eq. (13) node by node: exp(-sum_d (x_d - xi_d)^2 / (2 sigma_d^2)), sigma_d = width*spacing_d,
    times 1/(sqrt(2 pi) sigma) with sigma the geometric mean of sigma_d (rbf.py docstring)."""
    axes = [np.linspace(-1, 1, n) if n > 1 else np.array([0.0]) for n in nodes]
    sig = np.array([width * (2.0 / (n - 1) if n > 1 else 1.0) for n in nodes])
    pref = 1.0 / (math.sqrt(2 * math.pi) * np.prod(sig) ** (1.0 / len(nodes))) if prefactor else 1.0
    out = []
    for idx in np.ndindex(*nodes):  # C order, last index fastest
        xi = np.array([axes[d][j] for d, j in enumerate(idx)])
        out.append(pref * math.exp(-float(np.sum((x - xi) ** 2 / (2 * sig ** 2)))))
    return np.array(out), [np.array([axes[d][j] for d, j in enumerate(idx)]) for idx in np.ndindex(*nodes)]


@pytest.mark.parametrize("prefactor", [True, False])
@pytest.mark.parametrize("nodes, width", [((21,), 1.0), ((7, 7, 3), 1.0), ((7, 3), 0.7),
                                          ((7, 7, 3, 3), 1.3)])
def test_separable_equals_direct_gaussian(nodes, width, prefactor):
    rng = np.random.default_rng(42)
    g = RbfGrid(nodes, width=width, prefactor=prefactor)
    for _ in range(3):
        x = rng.uniform(-1.3, 1.3, len(nodes))
        expect, centres = _direct_gaussian(x, nodes, width, prefactor)
        np.testing.assert_allclose(g(x), expect, rtol=1e-12, atol=1e-300)
    # Ordering of the basis vector matches .centre(i).
    for i in range(0, g.size, max(1, g.size // 37)):
        np.testing.assert_allclose(g.centre(i), centres[i], rtol=0, atol=1e-15)


def test_prefactor_value_one_dimension():
    # 1-D, 21 nodes: sigma = 2/20 = 0.1, prefactor 1/(sqrt(2 pi) 0.1).
    g = RbfGrid([21], prefactor=True)
    assert g.scale == pytest.approx(1.0 / (math.sqrt(2 * math.pi) * 0.1), rel=1e-14)
    assert RbfGrid([21], prefactor=False).scale == 1.0


@pytest.mark.parametrize("prefactor", [True, False])
@pytest.mark.parametrize("nodes, inputs, n_early", [
    (((21,), (7, 7, 3)), ([0], [0, 1, 2]), 3),           # the indirect design's two networks
    (((7, 3), (7, 7, 3, 3)), ([0, 1], [0, 2, 3, 4]), 4),  # the direct design's: xbar_3d comes later
    (((5,), (4, 2)), ([0], [1, 0]), 2)])
def test_stack_equals_each_grid_bit_for_bit(nodes, inputs, n_early, prefactor):
    """The stacked basis is each grid's own basis, the same floating-point numbers (the same
    operations in another arrangement), whether every input is known at once or the late ones
    are multiplied in afterwards."""
    rng = np.random.default_rng(7)
    grids = [RbfGrid(n, width=0.9, prefactor=prefactor) for n in nodes]
    stack = RbfStack(grids, inputs, n_early)
    for _ in range(5):
        x = rng.uniform(-1.3, 1.3, max(max(i) for i in inputs) + 1).tolist()
        theta = stack.early(x[:n_early])
        if n_early < len(x):
            theta = stack.late(theta, x[n_early:])
        expect = np.concatenate([g([x[i] for i in ins]) for g, ins in zip(grids, inputs)])
        assert theta.shape == expect.shape and np.array_equal(theta, expect)


def test_stack_refuses_a_late_input_before_an_early_one():
    with pytest.raises(ValueError, match="trailing"):
        RbfStack([RbfGrid([3, 3])], [[1, 0]], 1)


def test_bad_node_count_rejected():
    with pytest.raises(ValueError):
        RbfGrid([7, 0])
