"""The global claim on a quick subset of cosim.studies.global_claim.CASES (FMUs + master, H = 10 ms).

The paper claims (abstract; Remark 6) that the robust terms pull a state that starts outside the NN
windows back into them, so all signals stay bounded from any initial state. What is asserted:

* cases that hold (docs/results.md): bounded, the windows re-entered (|xbar_i| <= 1 for gamma, theta,
  q from some time on), the altitude error small at the end, for both designs with switching on;
* the documented failure: gamma0 = -3 half-widths (-0.024 rad) diverges within 2 s for both designs,
  with switching on *and* off, after the angle of attack leaves the fit's range; the analytic cause is
  the size of the first pitch command, dominated by k1 x1_tilde / g1 rather than by f1U; with k1 reduced
  (a parameter setting, not a default) the same initial state holds.
"""
import math

import numpy as np
import pytest

from cosim.studies.global_claim import CASES, case, reentry_time, run_case, xbar_max
from fmus.gndsc_controller.gndsc import Gndsc, GndscParams, Measurement

STOP = 25.0


def test_case_set_is_outside_the_windows():
    """Every documented case but the nominal one starts outside at least one window by >= 2x the half-width,
    and both signs of each state are present."""
    signs = {"gamma": set(), "theta": set(), "q": set()}
    for c in CASES[1:]:
        xb = float(xbar_max(c.gamma0, c.theta0, c.q0))
        assert xb >= 2.0 - 1e-9, c.name
        for key, k in (("gamma", c.k_gamma), ("theta", c.k_theta), ("q", c.k_q)):
            if k:
                signs[key].add(math.copysign(1, k))
    assert all(s == {-1.0, 1.0} for s in signs.values())


def test_reentry_time_definition():
    t = np.arange(5.0)
    inside = (0.0, 0.065, 0.0)
    g = np.array([0.02, 0.0, 0.02, 0.0, 0.0])   # outside at t = 0 and t = 2
    assert reentry_time(t, g, np.full(5, inside[1]), np.zeros(5)) == 3.0
    g[-1] = 0.02
    assert math.isinf(reentry_time(t, g, np.full(5, inside[1]), np.zeros(5)))


@pytest.mark.parametrize("design", ["indirect", "direct"])
@pytest.mark.parametrize("name", ["gamma +3", "theta -3", "q +5"])
def test_global_design_pulls_back(fmu_dir, name, design):
    """Measured (25 s, switching on): t_re 12.1-12.5 s (indirect), 12.1-12.9 s (direct) (docs: 11.6-15.6
    s over all holding cases), bound 14 s; |e_h(25 s)| 0.59-2.18 / 5.39-6.12 ft, bound 10 ft (1.6x);
    peak ||W1||, ||W3|| 0.0075, 0.148 (indirect) / 9.0e-5, 0.0055 (direct), bounds 2x."""
    r = run_case(case(name), design, "switching", stop=STOP, fmu_dir=fmu_dir)["row"]
    assert r["bounded"], r["failure"]
    assert r["t_re"] < 14.0                       # back inside every window, and staying there
    assert abs(r["e_h"]) < 10.0
    w1, w3 = (0.015, 0.3) if design == "indirect" else (1.8e-4, 0.011)
    assert r["peak_w1"] < w1 and r["peak_w3"] < w3


@pytest.mark.parametrize("design", ["indirect", "direct"])
@pytest.mark.parametrize("config", ["switching", "no switching"])
def test_negative_fpa_case_diverges_in_both_schemes(fmu_dir, design, config):
    """Measured: the plant refuses a step at 0.39 / 0.46 s (indirect, switching on / off), 0.95 / 1.04 s
    (direct), bound 1.5 s (docs: "within about 1 s"); peak alpha 43.5-55.1 deg, bound 35 deg."""
    r = run_case(case("gamma -3"), design, config, stop=5.0, fmu_dir=fmu_dir)["row"]
    assert not r["bounded"]
    assert r["t_fail"] < 1.5
    assert r["peak_alpha_deg"] > 35.0             # alpha has left the curve fit's range


def test_first_pitch_command_is_dominated_by_k1_not_f1U():
    """Indirect design at gamma0 = -0.024, theta0 = 3.5 deg: x2c(0) = (-k1 x1t + gdot_d + f1U)/g1_hat,
    m1 = 0. The k1 part alone asks for > 0.5 rad of pitch; f1U adds less than a fifth of it."""
    c = case("gamma -3")
    y = Measurement(7850.0, 86000.0, c.gamma0, c.theta0, 0.0, 87000.0)
    full = Gndsc(GndscParams()).start(y)
    x2c = Gndsc(GndscParams()).evaluate(full, y).x2c
    x2c0 = Gndsc(GndscParams(fU_margin=0.0)).evaluate(Gndsc(GndscParams(fU_margin=0.0)).start(y), y).x2c
    assert x2c0 > 0.5
    assert 0 < x2c - x2c0 < 0.2 * x2c0


@pytest.mark.parametrize("design,k1", [("indirect", {"gndsc.ind_k1": 0.5}), ("direct", {"gndsc.dir_k1": 10.0})])
def test_negative_fpa_case_holds_with_smaller_k1(fmu_dir, design, k1):
    """Measured: t_re 11.0 / 11.5 s, e_h(25 s) -3.1 / -12.2 ft (indirect / direct); bounds 13 s and
    20 ft (1.6x)."""
    r = run_case(case("gamma -3"), design, "switching", stop=STOP, fmu_dir=fmu_dir, extra=k1)["row"]
    assert r["bounded"], r["failure"]
    assert r["t_re"] < 13.0 and abs(r["e_h"]) < 20.0
