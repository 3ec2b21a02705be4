"""The GNDSC core maths (no FMI): projection (16), parameter checks, start values, every control
and adaptation law of the indirect (Section IV) and direct (Section V) designs, robust-term
directions, the third-order prefilter and the sampled state update.

The laws are re-written here from the paper's printed equations (and the docs/model.md readings of
its gaps); only the RBF basis and the switching function B are taken from the package.
"""
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from scipy.signal import cont2discrete

from fmus.common import prefilter
from fmus.gndsc_controller.gndsc import DIRECT, INDIRECT, Gndsc, GndscParams, Measurement, proj, project
from fmus.gndsc_controller.rbf import RbfGrid
from fmus.gndsc_controller.switching import smooth_switch
from fmus.hfv_plant.model import forces

# docs/model.md table, written out again (not taken from the package)
M, IYY, S, CBAR, ZT = 300.0, 5.0e5, 17.0, 17.0, 8.36
RHO0, H0, HS, G = 6.7429e-5, 85000.0, 21358.8, 32.174
CL0, CLA = -1.8714e-2, 4.6773
CM0, CMA, CMA2, CMDE = 0.18979, 2.1335, 6.2926, -1.2897
BT = (-3.7693e5, -3.7225e4, 2.6814e4, -1.7277e4, 3.5542e4, -2.4216e3, 6.3785e3, -1.0090e2)
WG1_NOM = CLA / M                 # Remark 2
WG3_NOM = CBAR * CMDE / IYY       # Remark 2 (negative)


def nrm(x, lo, hi):
    return (2 * x - (lo + hi)) / (hi - lo)


def B(x, p):
    return smooth_switch(x, p.r_i1, p.r_i2, p.spread, p.b_order)


def qbar_of(V, h):
    return 0.5 * RHO0 * math.exp(-(h - H0) / HS) * V * V


def f1U_of(V, qbar, gamma, p):
    """docs/model.md gap 4 as documented in gndsc.py: margin*(qbar S (|CL0| + |CLa||gamma|)/(m V) + g/V)."""
    return p.fU_margin * (qbar * S * (abs(CL0) + abs(CLA) * abs(gamma)) / (M * V) + G / V)


def f3U_of(qbar, alpha, p):
    """margin*(|zT| T_bound + qbar S cbar (|CMa2| a^2 + |CMa| a + |CM0|)) / Iyy, thrust bound from |b_k|."""
    a, P = abs(alpha), p.Phi_bound
    b = [abs(v) for v in BT]
    Tb = (b[0] * P + b[1]) * a ** 3 + (b[2] * P + b[3]) * a ** 2 + (b[4] * P + b[5]) * a + (b[6] * P + b[7])
    m0 = qbar * S * CBAR * (CMA2 * a * a + CMA * a + abs(CM0))
    return p.fU_margin * (ZT * Tb + m0) / IYY


def reference_law(p, s, y):
    """Every signal of one evaluation, re-computed from the printed equations."""
    h_r, hdot_r, hddot_r, I_h, x2d, x3d, Wg1, Wg3, th1h, th3h = s[:10]
    V = y.V
    qbar = qbar_of(V, y.h)
    e_h = y.h - h_r
    # (7): gamma_d = (-kh e_h - ki int e_h + hdot_r) / V
    gamma_d = (-p.kh * e_h - p.ki * I_h + hdot_r) / V
    # (10): gammadot_d = (-ki e_h - kh (V sin gamma - hdot_r) + hddot_r) / V
    gammadot_d = (-p.ki * e_h - p.kh * (V * math.sin(y.gamma) - hdot_r) + hddot_r) / V
    x1, x2, x3 = y.gamma, y.theta, y.q
    b1, b2, b3 = nrm(x1, p.x1_lo, p.x1_hi), nrm(x2, p.x2_lo, p.x2_hi), nrm(x3, p.x3_lo, p.x3_hi)
    x1t = x1 - gamma_d
    f1U = f1U_of(V, qbar, x1, p)
    f3U = f3U_of(qbar, x2 - x1, p)
    r = dict(e_h=e_h, gamma_d=gamma_d, gammadot_d=gammadot_d, x1t=x1t)
    if p.design == INDIRECT:
        k1, k2, k3 = p.ind_k1, p.ind_k2, p.ind_k3
        n1 = p.ind_N1
        w1, w3 = s[10:10 + n1], s[10 + n1:]
        m1 = B(b1, p) if p.switching else 1.0
        th1 = RbfGrid([p.ind_N1], p.rbf_width, p.rbf_prefactor)([b1])
        u1N = float(w1 @ th1)                                         # (24)
        u1r = f1U * math.tanh(x1t * f1U / p.w1)                       # (25)
        theta_g1 = qbar * S / V                                       # Remark 2
        x2c = (-k1 * x1t + gammadot_d - m1 * u1N - (1 - m1) * u1r) / (Wg1 * theta_g1)   # (23)
        dw1 = p.ind_Gamma_f * (th1 * x1t * m1 - p.ind_delta_f * w1)  # (28)
        dWg1 = p.ind_gamma_g * (theta_g1 * x1t * x2c - p.ind_delta_g * Wg1)  # (29), interior
        xdot2d = (x2c - x2d) / p.alpha2                               # (26)
        x2t = x2 - x2d
        x3c = -k2 * x2t + xdot2d                                      # (31)
        xdot3d = (x3c - x3d) / p.alpha3                               # (32)
        x3t = x3 - x3d
        m3 = B(b1, p) * B(b2, p) * B(b3, p) if p.switching else 1.0
        th3 = RbfGrid([p.ind_N3_x1, p.ind_N3_x2, p.ind_N3_x3], p.rbf_width, p.rbf_prefactor)([b1, b2, b3])
        u3N = float(w3 @ th3)                                         # (37)
        u3r = f3U * math.tanh(x3t * f3U / p.w3)                       # (38)
        theta_g3 = qbar * S
        u = (-k3 * x3t + xdot3d - m3 * u3N - (1 - m3) * u3r) / (Wg3 * theta_g3)  # (36)
        dw3 = p.ind_Gamma_f * (th3 * x3t * m3 - p.ind_delta_f * w3)  # (40)
        dWg3 = p.ind_gamma_g * (theta_g3 * x3t * u - p.ind_delta_g * Wg3)  # (41), interior
        r.update(dth1=0.0, dth3=0.0)
    else:
        k1, k2, k3 = p.dir_k1, p.dir_k2, p.dir_k3
        n1 = p.dir_N1_x1 * p.dir_N1_xdot1d
        w1, w3 = s[10:10 + n1], s[10 + n1:]
        b1d = nrm(gammadot_d, p.xdot1d_lo, p.xdot1d_hi)
        m1 = B(b1, p) * B(b1d, p) if p.switching else 1.0            # z1 = [x1, xdot1d]
        th1 = RbfGrid([p.dir_N1_x1, p.dir_N1_xdot1d], p.rbf_width, p.rbf_prefactor)([b1, b1d])
        u1N = float(w1 @ th1)                                         # (60)
        H1 = f1U + abs(gammadot_d)
        chi1 = H1 * x1t
        u1r = th1h * H1 * math.tanh(chi1 / p.w1)                      # (61)
        x2c = -k1 * x1t - m1 * u1N - (1 - m1) * u1r                   # (59)
        dw1 = p.dir_Gamma * (m1 * th1 * x1t - p.dir_delta_f * w1)     # (64)
        dth1 = p.dir_rho * ((1 - m1) * chi1 * math.tanh(chi1 / p.w1) - p.dir_delta * th1h)  # (65)
        xdot2d = (x2c - x2d) / p.alpha2                               # (62)
        x2t = x2 - x2d
        x3c = -k2 * x2t + xdot2d - x1t                                # (69)
        xdot3d = (x3c - x3d) / p.alpha3                               # (70)
        x3t = x3 - x3d
        b3d = nrm(xdot3d, p.xdot3d_lo, p.xdot3d_hi)
        m3 = B(b1, p) * B(b2, p) * B(b3, p) * B(b3d, p) if p.switching else 1.0
        th3 = RbfGrid([p.dir_N3_x1, p.dir_N3_x2, p.dir_N3_x3, p.dir_N3_xdot3d],
                      p.rbf_width, p.rbf_prefactor)([b1, b2, b3, b3d])
        u3N = float(w3 @ th3)                                         # (78)
        H3 = f3U + abs(xdot3d)
        chi3 = H3 * x3t
        u3r = th3h * H3 * math.tanh(chi3 / p.w3)                      # (79)
        u = k3 * x3t + x2t - m3 * u3N + (1 - m3) * u3r                # (77)
        dw3 = -p.dir_Gamma * (m3 * th3 * x3t + p.dir_delta_f * w3)    # (80)
        dth3 = p.dir_rho * ((1 - m3) * chi3 * math.tanh(chi3 / p.w3) - p.dir_delta * th3h)  # (81)
        dWg1 = dWg3 = 0.0
        r.update(dth1=dth1, dth3=dth3)
    r.update(x2c=x2c, x2t=x2t, xdot2d=xdot2d, x3c=x3c, x3t=x3t, xdot3d=xdot3d, m1=m1, m3=m3,
             u1N=u1N, u3N=u3N, u1r=u1r, u3r=u3r, delta_e=u, dw1=dw1, dw3=dw3, dWg1=dWg1, dWg3=dWg3)
    return r


# In the windows' transition band: normalized gamma = 0.5, theta = 0.42, q = -0.5 (0.1 < |.| < 1).
Y_BAND = Measurement(V=7900.0, h=86050.0, gamma=0.004, theta=0.0755, q=-0.04, h_cmd=87000.0)


def banded_state(design, seed=3, switching=True):
    """A non-trivial controller state: random weights, off-nominal Wg, non-zero vartheta, prefilter
    state giving |gammadot_d| in the band of its window, and x3d giving xdot3d = -0.004 (band)."""
    p = GndscParams(design=design, switching=switching)
    c = Gndsc(p)
    rng = np.random.default_rng(seed)
    s = np.zeros(c.size)
    s[0:3] = (86000.0, 100.0, 0.5)  # h_r, hdot_r, hddot_r
    s[3] = 12.0                     # int e_h
    s[4] = 0.07                     # x2d
    s[6] = 1.1 * WG1_NOM
    s[7] = 0.9 * WG3_NOM
    s[8], s[9] = 0.3, 0.7
    s[10:] = rng.normal(0.0, 0.01, c.size - 10)
    ref = reference_law(p, s, Y_BAND)
    s[5] = ref["x3c"] - p.alpha3 * (-0.004)
    return p, c, s


@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
def test_laws_match_printed_equations(design):
    p, c, s = banded_state(design)
    ref = reference_law(p, s, Y_BAND)
    # preconditions: the point is in the switching band, so neither term vanishes
    assert 0.0 < ref["m1"] < 1.0 and 0.0 < ref["m3"] < 1.0, ref
    assert abs(ref["u1N"]) > 0 and abs(ref["u3N"]) > 0 and abs(ref["u1r"]) > 0 and abs(ref["u3r"]) > 0
    ev = c.evaluate(s, Y_BAND)
    for name in ("e_h", "gamma_d", "gammadot_d", "x1t", "x2c", "x2t", "xdot2d", "x3c", "x3t", "xdot3d",
                 "m1", "m3", "u1N", "u3N", "u1r", "u3r", "delta_e", "dWg1", "dWg3", "dth1", "dth3"):
        assert getattr(ev, name) == pytest.approx(ref[name], rel=1e-10, abs=1e-300), name
    np.testing.assert_allclose(ev.dw1, ref["dw1"], rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(ev.dw3, ref["dw3"], rtol=1e-10, atol=1e-300)
    assert ref["xdot3d"] == pytest.approx(-0.004, rel=1e-9)


def test_state_sizes_from_node_counts():
    # 10 scalar states, then N1 and N3 weights (docs/model.md: 21 and 7x7x3; 7x3 and 7x7x3x3)
    assert Gndsc(GndscParams(design=INDIRECT)).size == 10 + 21 + 147
    assert Gndsc(GndscParams(design=DIRECT)).size == 10 + 21 + 441


@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
def test_no_switching_means_neural_term_everywhere(design):
    p, c, s = banded_state(design, switching=False)
    far = Measurement(V=7900.0, h=86050.0, gamma=0.2, theta=0.5, q=1.0, h_cmd=87000.0)
    ev = c.evaluate(s, far)
    assert ev.m1 == 1.0 and ev.m3 == 1.0
    ref = reference_law(p, s, far)
    assert ev.delta_e == pytest.approx(ref["delta_e"], rel=1e-10)
    # and with switching on, the same far point is fully robust
    p_on = dataclasses.replace(p, switching=True)
    ev_on = Gndsc(p_on).evaluate(s, far)
    assert ev_on.m1 == 0.0 and ev_on.m3 == 0.0


@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_robust_terms_oppose_the_error(design, sign):
    p = GndscParams(design=design)
    c = Gndsc(p)
    s = np.zeros(c.size)
    s[0:3] = (86000.0, 0.0, 0.0)
    s[6], s[7] = WG1_NOM, WG3_NOM
    s[8] = s[9] = 0.5  # vartheta > 0 (it starts at 0 and (65)/(81) drive it up while m < 1)
    y = Measurement(V=7850.0, h=86000.0, gamma=sign * 0.05, theta=0.065 + sign * 0.3, q=sign * 0.5,
                    h_cmd=86000.0)
    s[4] = 0.065  # x2d
    s[5] = -sign * 0.2  # x3d: x3t = q - x3d has the sign of `sign`
    ev = c.evaluate(s, y)
    assert ev.m1 == 0.0 and ev.m3 == 0.0 and ev.u1N == 0.0 and ev.u3N == 0.0
    assert np.sign(ev.x1t) == sign and np.sign(ev.x3t) == sign
    # (25)/(61): u1r has the sign of x1_tilde, (38)/(79): u3r has the sign of x3_tilde
    assert np.sign(ev.u1r) == sign and np.sign(ev.u3r) == sign
    g1 = CLA * qbar_of(y.V, y.h) * S / (M * y.V)       # > 0
    g3 = CMDE * qbar_of(y.V, y.h) * S * CBAR / IYY     # < 0 (Assumption 6, remark 9)
    if design == INDIRECT:
        robust_x2c = -(1 - ev.m1) * ev.u1r / (s[6] * qbar_of(y.V, y.h) * S / y.V)
        robust_u = -(1 - ev.m3) * ev.u3r / (s[7] * qbar_of(y.V, y.h) * S)
        # saturated tanh: |u_ir| = f_iU
        assert abs(ev.u1r) == pytest.approx(f1U_of(y.V, qbar_of(y.V, y.h), y.gamma, p), rel=1e-12)
        assert abs(ev.u3r) == pytest.approx(f3U_of(qbar_of(y.V, y.h), y.theta - y.gamma, p), rel=1e-12)
    else:
        robust_x2c = -(1 - ev.m1) * ev.u1r
        robust_u = (1 - ev.m3) * ev.u3r
    # the robust contribution to xdot1 = g1 x2 + ..., xdot3 = g3 u + ... opposes the error
    assert np.sign(g1 * robust_x2c) == -sign
    assert np.sign(g3 * robust_u) == -sign


def test_vartheta_adaptation_grows_from_zero_when_robust():
    p = GndscParams(design=DIRECT)
    c = Gndsc(p)
    y = Measurement(V=7850.0, h=86000.0, gamma=0.05, theta=0.3, q=0.5, h_cmd=86000.0)
    s = c.start(y)
    assert s[8] == 0.0 and s[9] == 0.0  # vartheta(0) = 0 (docs/model.md)
    ev = c.evaluate(s, y)
    assert ev.m1 == 0.0
    # (65) at vartheta = 0: rho * chi1 tanh(chi1/w1) >= 0, > 0 for x1_tilde != 0
    assert ev.dth1 > 0.0
    s2 = c.advance(s, ev, y, 0.01)
    assert s2[8] > 0.0


def test_fU_bounds_cover_true_f_over_envelope():
    """Assumption 3 with the nominal-model bounds (gap 4): |f_1| <= f_1U and |f_3| <= f_3U for the
    true plant (T sin(alpha) included) over a wide envelope, Phi within Phi_bound."""
    p = GndscParams()
    c = Gndsc(p)
    rng = np.random.default_rng(7)
    for _ in range(2000):
        V = rng.uniform(5000, 11000)
        h = rng.uniform(60000, 110000)
        a = rng.uniform(-0.3, 0.3)
        gam = rng.uniform(-0.5, 0.5)
        Phi = rng.uniform(0.0, p.Phi_bound)
        de = rng.uniform(-0.5, 0.5)
        T, D, L, Myy, qb = forces(V, h, a, de, Phi)
        # f1 = gammadot - g1 x2, g1 = qbar S CLa/(m V), x2 = alpha + gamma
        gammadot = (L + T * math.sin(a)) / (M * V) - G * math.cos(gam) / V
        f1 = gammadot - qb * S * CLA / (M * V) * (a + gam)
        # f3 = qdot - g3 u, g3 = qbar S cbar CM_de / Iyy
        f3 = Myy / IYY - qb * S * CBAR * CMDE / IYY * de
        assert abs(f1) <= c.f1U(V, qb, gam), (V, h, a, gam)
        assert abs(f3) <= c.f3U(qb, a), (V, h, a, gam)


# ---- projection (16) ------------------------------------------------------------------------

def test_proj_cases():
    lo, hi = 1.0, 2.0
    assert proj(1.5, 0.7, lo, hi) == 0.7 and proj(1.5, -0.7, lo, hi) == -0.7  # interior
    assert proj(lo, -0.3, lo, hi) == 0.0       # at lower bound pushing out
    assert proj(lo, 0.3, lo, hi) == 0.3        # at lower bound pointing in
    assert proj(lo, 0.0, lo, hi) == 0.0
    assert proj(hi, 0.3, lo, hi) == 0.0        # at upper bound pushing out
    assert proj(hi, -0.3, lo, hi) == -0.3      # at upper bound pointing in
    assert project(1.5, 0.1, 0.5, lo, hi) == pytest.approx(1.55, abs=1e-15)  # interior Euler step
    assert project(lo, -5.0, 0.1, lo, hi) == lo and project(hi, 5.0, 0.1, lo, hi) == hi
    assert project(1.99, 5.0, 0.1, lo, hi) == hi  # would overshoot: held at the bound


def test_project_never_leaves_bounds():
    rng = np.random.default_rng(11)
    lo, hi = 1.4 * WG3_NOM, 0.6 * WG3_NOM  # the Wg3 window (negative numbers)
    x = WG3_NOM
    hit_lo = hit_hi = False
    for _ in range(20000):
        x = project(x, rng.normal(0.0, 2e-4), 0.01, lo, hi)
        assert lo <= x <= hi
        hit_lo |= x == lo
        hit_hi |= x == hi
    assert hit_lo and hit_hi  # the walk did reach both bounds


def test_advance_projects_Wg_at_bound():
    p, c, s = banded_state(INDIRECT)
    ev = c.evaluate(s, Y_BAND)
    s[6] = c.Wg1_bounds[1] if ev.dWg1 > 0 else c.Wg1_bounds[0]
    ev = c.evaluate(s, Y_BAND)
    n = c.advance(s, ev, Y_BAND, 0.01)
    assert n[6] == s[6]  # pushing outwards at the bound: held
    assert c.Wg1_bounds == pytest.approx(tuple(sorted((0.6 * WG1_NOM, 1.4 * WG1_NOM))), rel=1e-14)
    assert c.Wg3_bounds == pytest.approx((1.4 * WG3_NOM, 0.6 * WG3_NOM), rel=1e-14)


# ---- parameter checks -----------------------------------------------------------------------

def test_default_params_have_no_problems():
    assert GndscParams().problems() == []
    assert GndscParams(design=DIRECT).problems() == []


@pytest.mark.parametrize("change, words", [
    ({"r_i1": 1.0}, ["r_i1", "r_i2"]),
    ({"r_i1": 1.5}, ["r_i1", "r_i2"]),
    ({"x1_lo": 0.008}, ["x1_lo", "x1_hi"]),
    ({"x2_lo": 0.1}, ["x2_lo", "x2_hi"]),
    ({"x3_lo": 0.08}, ["x3_lo", "x3_hi"]),
    ({"xdot1d_lo": 0.02}, ["xdot1d_lo", "xdot1d_hi"]),
    ({"xdot3d_hi": -0.01}, ["xdot3d_lo", "xdot3d_hi"]),
    ({"Wg_lo": 1.4, "Wg_hi": 1.4}, ["Wg_lo", "Wg_hi"]),
    ({"Wg_lo": 2.0}, ["Wg_lo", "Wg_hi"]),
    ({"design": 3}, ["design"]),
])
def test_param_problems_flagged(change, words):
    probs = GndscParams(**change).problems()
    assert len(probs) == 1, probs
    for w in words:
        assert w in probs[0]


# ---- start ----------------------------------------------------------------------------------

@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
def test_start_values(design):
    p = GndscParams(design=design)
    c = Gndsc(p)
    y = Measurement(V=7850.0, h=86000.0, gamma=0.001, theta=0.0610865238198, q=0.01, h_cmd=87000.0)
    s = c.start(y)
    np.testing.assert_array_equal(s[0:3], [86000.0, 0.0, 0.0])  # prefilter at measured altitude
    assert s[3] == 0.0
    assert np.all(s[10:] == 0.0)  # NN weights zero
    assert s[6] == pytest.approx(4.6773 / 300.0, rel=1e-14)        # CL_a/m
    assert s[7] == pytest.approx(17.0 * -1.2897 / 5.0e5, rel=1e-14)  # cbar CM_de / Iyy
    assert s[8] == 0.0 and s[9] == 0.0
    ev = c.evaluate(s, y)
    # x2d(0) = x2c(0), x3d(0) = x3c(0) (26), (32), (62), (70)
    assert s[4] == pytest.approx(ev.x2c, rel=1e-14, abs=1e-300)
    assert s[5] == pytest.approx(ev.x3c, rel=1e-14, abs=1e-300)
    assert ev.xdot2d == pytest.approx(0.0, abs=1e-12) and ev.xdot3d == pytest.approx(0.0, abs=1e-12)
    assert ev.h_r == 86000.0 and ev.e_h == 0.0


# ---- prefilter ------------------------------------------------------------------------------

@pytest.mark.parametrize("wn1, wn2, z", [(0.5, 0.2, 0.7), (0.3, 0.2, 0.7)])
def test_prefilter_poles_and_dc_gain(wn1, wn2, z):
    A, Bv = prefilter.continuous(wn1, wn2, z)
    poles = np.sort_complex(np.linalg.eigvals(A))
    expect = np.sort_complex(np.concatenate([[-wn1], np.roots([1.0, 2 * z * wn2, wn2 ** 2])]))
    np.testing.assert_allclose(poles, expect, rtol=1e-10, atol=1e-12)
    # transfer function to r = x[0]: DC gain = -C A^-1 B = 1
    C = np.array([1.0, 0.0, 0.0])
    assert float(-C @ np.linalg.solve(A, Bv)) == pytest.approx(1.0, rel=1e-12)
    # numerator wn1 wn2^2: the high-frequency behaviour of r is wn1 wn2^2 / s^3 (B only on the 3rd state)
    assert Bv[2] == pytest.approx(wn1 * wn2 ** 2, rel=1e-14) and Bv[0] == 0 and Bv[1] == 0
    # step response settles at the command
    x = np.array([86000.0, 0.0, 0.0])
    for _ in range(3000):  # 300 s
        x = prefilter.step(x, 87000.0, 0.1, wn1, wn2, z)
    assert x[0] == pytest.approx(87000.0, abs=1e-6)
    assert abs(x[1]) < 1e-6 and abs(x[2]) < 1e-6


@pytest.mark.parametrize("h", [0.01, 0.05, 0.2])
def test_prefilter_discretization_is_exact_zoh(h):
    wn1, wn2, z = 0.5, 0.2, 0.7
    A, Bv = prefilter.continuous(wn1, wn2, z)
    Ad, Bd = prefilter.discrete(wn1, wn2, z, h)
    Ad2, Bd2, *_ = cont2discrete((A, Bv.reshape(3, 1), np.eye(3), np.zeros((3, 1))), h, method="zoh")
    np.testing.assert_allclose(Ad, Ad2, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Bd, Bd2.ravel(), rtol=1e-12, atol=1e-15)
    # and the closed form Bd = A^-1 (e^{Ah} - I) B
    np.testing.assert_allclose(Bd, np.linalg.solve(A, (expm(A * h) - np.eye(3)) @ Bv), rtol=1e-9, atol=1e-15)


def test_prefilter_state_is_phase_variable():
    # state = (r, rdot, rddot): the second component is the derivative of the first
    x0 = np.array([0.0, 0.0, 0.0])
    sol = solve_ivp(lambda t, x: prefilter.continuous(0.5, 0.2, 0.7)[0] @ x
                    + prefilter.continuous(0.5, 0.2, 0.7)[1] * 1000.0,
                    (0, 7.0), x0, rtol=1e-11, atol=1e-11)
    x = x0
    for _ in range(700):
        x = prefilter.step(x, 1000.0, 0.01, 0.5, 0.2, 0.7)
    np.testing.assert_allclose(x, sol.y[:, -1], rtol=1e-8, atol=1e-7)
    xa = prefilter.step(x, 1000.0, 1e-4, 0.5, 0.2, 0.7)
    assert (xa[0] - x[0]) / 1e-4 == pytest.approx(x[1], rel=1e-3)
    assert (xa[1] - x[1]) / 1e-4 == pytest.approx(x[2], rel=1e-3)


# ---- advance --------------------------------------------------------------------------------

@pytest.mark.parametrize("design", [INDIRECT, DIRECT])
@pytest.mark.parametrize("h", [0.01, 0.003])
def test_advance_updates(design, h):
    p, c, s = banded_state(design)
    ref = reference_law(p, s, Y_BAND)
    ev = c.evaluate(s, Y_BAND)
    n = c.advance(s, ev, Y_BAND, h)
    # DSC filters alpha xdot + x = x_c with x_c held: exact solution
    assert n[4] == pytest.approx(ref["x2c"] + (s[4] - ref["x2c"]) * math.exp(-h / p.alpha2), rel=1e-12)
    assert n[5] == pytest.approx(ref["x3c"] + (s[5] - ref["x3c"]) * math.exp(-h / p.alpha3), rel=1e-12)
    # the same by numerical integration of the filter ODE
    sol = solve_ivp(lambda t, x: (ref["x2c"] - x) / p.alpha2, (0, h), [s[4]], rtol=1e-12, atol=1e-14)
    assert n[4] == pytest.approx(sol.y[0, -1], rel=1e-9)
    # prefilter by its exact discretization with h_cmd held
    Ad = expm(prefilter.continuous(p.wn1, p.wn2, p.zeta)[0] * h)
    A, Bv = prefilter.continuous(p.wn1, p.wn2, p.zeta)
    Bd = np.linalg.solve(A, (Ad - np.eye(3)) @ Bv)
    np.testing.assert_allclose(n[0:3], Ad @ s[0:3] + Bd * Y_BAND.h_cmd, rtol=1e-11)
    # integral of e_h, weights, Wg / vartheta by one Euler step
    assert n[3] == pytest.approx(s[3] + h * ref["e_h"], rel=1e-14)
    n1 = 21
    np.testing.assert_allclose(n[10:10 + n1], s[10:10 + n1] + h * ref["dw1"], rtol=1e-12)
    np.testing.assert_allclose(n[10 + n1:], s[10 + n1:] + h * ref["dw3"], rtol=1e-12)
    if design == INDIRECT:
        # (29), (41) with the projection (16): the Euler step is clipped to the window
        lo1, hi1 = sorted((0.6 * WG1_NOM, 1.4 * WG1_NOM))
        lo3, hi3 = 1.4 * WG3_NOM, 0.6 * WG3_NOM
        assert n[6] == pytest.approx(min(max(s[6] + h * ref["dWg1"], lo1), hi1), rel=1e-14)
        assert n[7] == pytest.approx(min(max(s[7] + h * ref["dWg3"], lo3), hi3), rel=1e-14)
    else:
        assert n[8] == pytest.approx(s[8] + h * ref["dth1"], rel=1e-14)
        assert n[9] == pytest.approx(s[9] + h * ref["dth3"], rel=1e-14)
    assert n is not s and not np.shares_memory(n, s)
