"""The claims of Section VI of Xu, Yang, Pan (TNNLS 2015), through the FMUs and the master.

One 50 s run per design at H = 10 ms (the 100 s runs live in test_closed_loop_simple.py). Each test is
one claim of Section VI; each tolerance is derived in its docstring from the measured value
(docs/results.md). Claims and references:

* "the altitude and velocity are controlled to follow the command references very well" (Figs. 3, 6):
  final |h - h_r| and |V_r - V| small against the 1000 ft and 400 ft/s steps;
* "the states converge to new trim values": at 50 s the state is the level-flight trim at the commanded
  V = 8250 ft/s, h = 87000 ft (fmus.hfv_plant.model.trim, an analytic fact of the plant);
* "initially m3 is zero ... in about 15 s, the signals m1 and m3 achieve one" (Fig. 5);
* "the NN weights ... converge to some constant", "the NN weights adaption and the estimation of the
  robust item ... are bounded" (Figs. 5, 8); the projection keeps Wg_hat in its window (16).
"""

import numpy as np
import pytest

import cosim
from fmus.gndsc_controller.gndsc import Gndsc, GndscParams
from fmus.hfv_plant.model import trim

pytestmark = pytest.mark.slow  # closed-loop runs of 50-100 s

H, STOP = 0.01, 50.0


@pytest.fixture(scope="module", params=[1, 2], ids=["indirect", "direct"])
def res(request, fmu_dir):
    r = cosim.run(step=H, stop=STOP, set={"gndsc.design": request.param}, fmu_dir=str(fmu_dir))
    r.design = request.param
    return r


def _after(res, t0):
    return res.time >= t0 - 1e-9


# measured at H = 10 ms, 50 s (the source maths give the same bits: test_shipped_fmus.py)
MEASURED = {
    1: dict(e_h_max=9.32, e_h_end=-0.124, m1_back=20.15, m3_back=27.58, w1=0.00528, w3=0.148),
    2: dict(e_h_max=19.86, e_h_end=0.192, m1_back=19.69, m3_back=26.47, w1=7.81e-5, w3=0.0066),
}


def _analytic_step(wn1, wn2, z, t):
    """Unit step response of wn1 wn2^2 / ((s + wn1)(s^2 + 2 z wn2 s + wn2^2)) (scipy.signal) on an
    even grid t starting at 0."""
    from scipy import signal
    sys_ = signal.lti([wn1 * wn2 ** 2], np.polymul([1.0, wn1], [1.0, 2 * z * wn2, wn2 ** 2]))
    return signal.step(sys_, T=t)[1]


def test_altitude_and_velocity_follow_the_prefiltered_steps(res):
    """The references are the analytic prefilter step responses (h_r(50 s) = 87000 - 1.577 ft,
    V_r(50 s) = 8250 - 0.571 ft/s; exact ZOH discretization, so 1e-6 is rounding). Tracking, measured:
    max |e_h| 9.32 / 19.86 ft (indirect / direct), bounds 10.5 / 21 ft (the README's sensitivity
    tables give 8.9-9.8 / 17.6-20.5 ft over H = 1-50 ms); e_h(50 s) -0.124 / 0.192 ft, bound 0.4 ft
    (2x the larger); e_V(50 s) 0.238 ft/s for both, bound 0.35 (1.5x); max |e_h| over 40-50 s 0.226 /
    0.238 ft, bound 0.5 ft (2x)."""
    e_h = res["plant.h"] - res["gndsc.h_r"]
    e_V = res["pid.V_r"] - res["plant.V"]
    t = res.time[::500]
    np.testing.assert_allclose(res["gndsc.h_r"][::500], 86000.0 + 1000.0 * _analytic_step(0.5, 0.2, 0.7, t),
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(res["pid.V_r"][::500], 7850.0 + 400.0 * _analytic_step(0.3, 0.2, 0.7, t),
                               rtol=0, atol=1e-6)
    assert np.max(np.abs(e_h)) < (10.5 if res.design == 1 else 21.0)
    assert abs(e_h[-1]) < 0.4 and abs(e_V[-1]) < 0.35
    assert np.max(np.abs(e_h[_after(res, 40.0)])) < 0.5


def test_states_settle_at_the_new_trim(res):
    """Over 45-50 s against trim(8250, 87000), measured max deviation (indirect / direct): gamma 2.1e-5
    / 1.6e-5 rad, q 2.0e-4 / 3.2e-5 rad/s, alpha 2.9e-4 / 1.9e-4 rad, delta_e 3.2e-4 / 1.5e-4 rad, Phi
    4.9e-3 / 5.2e-3 (the velocity loop is still settling). Bounds 2-2.5x the larger value."""
    alpha_t, de_t, phi_t = trim(8250.0, 87000.0)
    late = _after(res, 45.0)
    assert np.max(np.abs(res["plant.gamma"][late])) < 5e-5          # level flight
    assert np.max(np.abs(res["plant.q"][late])) < 5e-4
    assert np.max(np.abs(res["plant.alpha"][late] - alpha_t)) < 7e-4
    assert np.max(np.abs(res["gndsc.delta_e"][late] - de_t)) < 8e-4
    assert np.max(np.abs(res["pid.Phi"][late] - phi_t)) < 1.2e-2


def _back_at_one(t, m):
    below = np.nonzero(m < 0.999)[0]
    assert len(below) and below[-1] + 1 < len(t)
    return t[below[-1] + 1]


def test_m3_starts_at_zero_and_m1_m3_reach_one(res):
    """"Initially m3 is zero": within the first second the pitch-rate transient leaves its window.
    m1, m3 >= 0.999 from (measured) 20.15 / 27.58 s (indirect), 19.69 / 26.47 s (direct): the
    project's values are pinned to +-1 s (the return is set by the end of the climb, gamma_d ~ 0.0105
    rad outside the x1 window, and moves by a few samples with H; 1 s is 5 % of it). The paper's
    "about 15 s" is test_m1_m3_reach_one_in_about_15_s, an expected failure."""
    t, m1, m3 = res.time, res["gndsc.m1"], res["gndsc.m3"]
    assert np.min(m3[t <= 1.0]) < 0.01
    meas = MEASURED[res.design]
    assert abs(_back_at_one(t, m1) - meas["m1_back"]) < 1.0
    assert abs(_back_at_one(t, m3) - meas["m3_back"]) < 1.0


@pytest.mark.xfail(strict=True, reason="the project's m1, m3 come back at 20-28 s, not the paper's "
                   "~15 s: the climb needs gamma ~ 0.0105 rad, outside the x1 window [-0.008, 0.008], "
                   "until it ends (docs/results.md)")
def test_m1_m3_reach_one_in_about_15_s(res):
    """The paper (Section VI, Fig. 5): "in about 15 s, the signals m1 and m3 achieve one"; read as
    12-18 s."""
    for m in (res["gndsc.m1"], res["gndsc.m3"]):
        assert 12.0 <= _back_at_one(res.time, m) <= 18.0


def test_weights_and_robust_estimates_bounded(res):
    """Measured peak weight norms (indirect / direct): ||W1|| 0.00528 / 7.81e-5, ||W3|| 0.148 /
    0.0066; asserted within [0.5, 2] x measured (bounded, and the NN adapts: a frozen NN or a 2x
    change of the adaptation fails). "Converge to some constant": over 40-50 s the norm drifts by at
    most 0.93 % of its peak per second (measured 0.13-0.93 %), bound 2 %. Wg_hat inside its projection
    window (16) (Wg3_hat measured to span the whole window, Wg1_hat moves by 2e-8). Direct:
    vartheta1 <= 6.8e-7, vartheta3 <= 4.59e-3 measured, >= 0 by (65)/(81); bounds 2x."""
    late = _after(res, 40.0)
    meas = MEASURED[res.design]
    for col, key in (("gndsc.norm_w1", "w1"), ("gndsc.norm_w3", "w3")):
        w = res[col]
        assert np.all(np.isfinite(w))
        assert 0.5 * meas[key] < np.max(w) < 2.0 * meas[key], (col, np.max(w))
        assert np.ptp(w[late]) / 10.0 <= 0.02 * np.max(w)
    if res.design == 1:
        ctrl = Gndsc(GndscParams())
        for col, (lo, hi) in (("gndsc.Wg1_hat", ctrl.Wg1_bounds), ("gndsc.Wg3_hat", ctrl.Wg3_bounds)):
            assert np.all(res[col] >= lo - 1e-15) and np.all(res[col] <= hi + 1e-15)
    else:
        for col, top in (("gndsc.vartheta1", 1.4e-6), ("gndsc.vartheta3", 9.2e-3)):
            v = res[col]
            assert np.all(np.isfinite(v)) and np.min(v) >= -1e-12 and 0.0 < np.max(v) < top
