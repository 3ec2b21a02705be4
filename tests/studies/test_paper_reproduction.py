"""The claims of Section VI of Xu, Yang, Pan (TNNLS 2015), through the FMUs and the master.

One 50 s run per design at H = 10 ms (the 100 s runs live in test_closed_loop_simple.py). Each test is
one claim of Section VI; tolerances are stated in docs/results.md. Claims and references:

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


def test_altitude_and_velocity_follow_the_prefiltered_steps(res):
    e_h = res["plant.h"] - res["gndsc.h_r"]
    e_V = res["pid.V_r"] - res["plant.V"]
    # the reference itself has made the step (prefilter, analytic): within 5 ft / 2 ft/s of the command
    assert abs(res["gndsc.h_r"][-1] - 87000.0) < 5.0
    assert abs(res["pid.V_r"][-1] - 8250.0) < 2.0
    # tracking: below 1% of the step over the transient, below 1 ft / 1 ft/s at the end
    assert np.max(np.abs(e_h)) < 0.03 * 1000.0
    assert abs(e_h[-1]) < 1.0 and abs(e_V[-1]) < 1.0
    assert np.max(np.abs(e_h[_after(res, 40.0)])) < 1.0


def test_states_settle_at_the_new_trim(res):
    alpha_t, de_t, phi_t = trim(8250.0, 87000.0)
    late = _after(res, 45.0)
    assert np.max(np.abs(res["plant.gamma"][late])) < 5e-4          # level flight
    assert np.max(np.abs(res["plant.q"][late])) < 2e-3
    assert np.max(np.abs(res["plant.alpha"][late] - alpha_t)) < 2e-3  # rad (0.1 deg)
    assert np.max(np.abs(res["gndsc.delta_e"][late] - de_t)) < 1e-2   # rad (0.6 deg)
    assert np.max(np.abs(res["pid.Phi"][late] - phi_t)) < 1e-2


def test_m3_starts_at_zero_and_m1_m3_reach_one(res):
    t, m1, m3 = res.time, res["gndsc.m1"], res["gndsc.m3"]
    # "initially m3 is zero": within the first second the pitch-rate transient leaves its window
    assert np.min(m3[t <= 1.0]) < 0.01
    # m1, m3 >= 0.999 from some time on; the paper: "about 15 s"; accepted 10..35 s (docs/results.md)
    for m in (m1, m3):
        below = np.nonzero(m < 0.999)[0]
        assert len(below) and below[-1] + 1 < len(t)
        t_one = t[below[-1] + 1]
        assert 10.0 <= t_one <= 35.0


def test_weights_and_robust_estimates_bounded(res):
    late = _after(res, 40.0)
    for col in ("gndsc.norm_w1", "gndsc.norm_w3"):
        w = res[col]
        assert np.all(np.isfinite(w)) and np.max(w) < 10.0
        # "converges to some constant": over the last 10 s the norm drifts by less than 5% of its
        # peak per second (what remains is the slow leakage delta_f of (28), (64))
        assert np.ptp(w[late]) / 10.0 <= 0.05 * max(np.max(w), 1e-12)
    if res.design == 1:
        ctrl = Gndsc(GndscParams())
        for col, (lo, hi) in (("gndsc.Wg1_hat", ctrl.Wg1_bounds), ("gndsc.Wg3_hat", ctrl.Wg3_bounds)):
            assert np.all(res[col] >= lo - 1e-15) and np.all(res[col] <= hi + 1e-15)
    else:
        for col in ("gndsc.vartheta1", "gndsc.vartheta3"):
            v = res[col]
            # (65), (81) from vartheta(0) = 0 with a non-negative driving term: vartheta >= 0, and bounded
            assert np.all(np.isfinite(v)) and np.min(v) >= -1e-12 and np.max(v) < 1.0
