"""The neural network's share: adaptation on against frozen, both designs, nominal and +-20 %.

In-process loop (``cosim.studies.inprocess.simulate``: the source maths, bit-identical to the FMU run, see
test_shipped_fmus.py), 60 s at H = 10 ms. "Frozen" sets the adaptation gains to 1e-12 (the laws'
parameters must stay > 0): indirect ``ind_Gamma_f = ind_gamma_g = 1e-12``, direct
``dir_Gamma = dir_rho = 1e-12``; the weights then stay below 1e-11 and the estimates at their start
values. The figure of merit is max |e_h| after 20 s (after the climb: m1 is back at 1 from ~20 s, m3 from
~27 s). Numbers are in docs/results.md, section "The neural network's share".

Perturbations: "+" is dCL = dCD = +0.2, dT = -0.2 (the harder case for the frozen indirect
design), "-" is the opposite signs.
"""
import math

import numpy as np
import pytest

from cosim.studies.inprocess import simulate, with_params
from fmus.gndsc_controller.gndsc import Gndsc, Measurement
from fmus.hfv_plant.model import PlantParams, integrate
from fmus.common import prefilter
from fmus.velocity_pid.pid import PidGains, PidState, advance as pid_advance, output as pid_output

H, STOP = 0.01, 60.0
PERTURBATIONS = {"nominal": {}, "plus20": dict(dCL=0.2, dCD=0.2, dT=-0.2),
                 "minus20": dict(dCL=-0.2, dCD=-0.2, dT=0.2)}
FROZEN = {1: dict(ind_Gamma_f=1e-12, ind_gamma_g=1e-12), 2: dict(dir_Gamma=1e-12, dir_rho=1e-12)}


def eh_after_20(design, frozen, pert, **kw):
    p = dict(design=design, **(FROZEN[design] if frozen else {}), **kw)
    r = simulate(H=H, stop=STOP, gndsc=with_params(**p), plant=PlantParams(**PERTURBATIONS[pert]))
    assert len(r["time"]) == round(STOP / H) + 1  # the run completed
    e = r["h"] - r["h_r"]
    return float(np.max(np.abs(e[r["time"] >= 20.0]))), float(np.max(r["norm_w3"])), float(e[-1])


@pytest.fixture(scope="module")
def table():
    return {(d, f, p): eh_after_20(d, f, p) for d in (1, 2) for f in (False, True) for p in PERTURBATIONS}


@pytest.mark.parametrize("pert", list(PERTURBATIONS))
def test_indirect_adaptation_reduces_the_altitude_error(table, pert):
    """Indirect design: measured max |e_h| after 20 s 1.28 / 1.33 / 1.66 ft adapting against
    10.96 / 13.04 / 6.14 ft frozen (nominal / plus20 / minus20): ratio 0.10-0.27. Asserted: the
    adapting error below half the frozen one (about 2x margin on the worst measured ratio) and below
    2.5 ft (1.5x the largest measured value); the frozen one above 5 ft (so a broken freeze, which
    would make both equal, fails)."""
    on, w_on, _ = table[(1, False, pert)]
    off, w_off, _ = table[(1, True, pert)]
    assert on < 0.5 * off, (on, off)
    assert on < 2.5 and off > 5.0, (on, off)
    assert w_on > 0.05 and w_off < 1e-10  # the NN adapted / stayed frozen (measured 0.14-0.15 / ~1e-11)


@pytest.mark.parametrize("pert", list(PERTURBATIONS))
def test_direct_adaptation_gives_no_benefit_with_the_papers_leakage(table, pert):
    """Direct design with the paper's delta_f = 20, Gamma = 0.01: measured max |e_h| after 20 s
    6.08 / 4.96 / 6.87 ft adapting against 5.19 / 4.69 / 5.94 ft frozen: ratio 1.06-1.17, the NN does
    not help (it slightly hurts). Asserted: the ratio in [0.95, 1.4] (no benefit of more than 5 %;
    1.2x margin above the largest measured ratio), weight norm below 0.02 (measured <= 0.0071)."""
    on, w_on, _ = table[(2, False, pert)]
    off, _, _ = table[(2, True, pert)]
    assert 0.95 <= on / off <= 1.4, (on, off)
    assert 1e-4 < w_on < 0.02


def test_direct_weights_sit_at_the_leakage_equilibrium():
    """Why the direct NN does nothing: (64)/(80) read w' = Gamma (theta m x~ - delta_f w), so w tracks
    w* = theta m x~ / delta_f with time constant 1/(Gamma delta_f) = 5 s, and x~ is small (x3~ of
    order 1e-2 rad/s at most), so |w*| <= |theta| |x~| / 20 is of order 1e-3. Measured on this loop
    (nominal, 60 s): ||w3|| peaks at 0.0066 and the distance ||w3 - w3*|| after 30 s stays below
    5 % of ||w3*|| peak... asserted with the bound 0.25 ||w3*|| (loose: only "at equilibrium")."""
    p = with_params(design=2)
    ctrl = Gndsc(p)
    coeffs = PlantParams().coefficients()
    pid = PidGains()
    x = (7850.0, 86000.0, math.radians(3.5), 0.0, 0.0)
    y = Measurement(x[0], x[1], x[3], x[2] + x[3], x[4], 87000.0)
    s = ctrl.start(y)
    r = np.array([x[0], 0.0, 0.0])
    ps = PidState(I=0.0, x_f=0.0)
    n1 = ctrl.nn1.size
    gap, eq = [], []
    for n in range(int(round(STOP / H))):
        y = Measurement(x[0], x[1], x[3], x[2] + x[3], x[4], 87000.0)
        ev = ctrl.evaluate(s, y)
        w3 = s[ctrl.W + n1:]
        w3_eq = w3 + ev.dw3 / (p.dir_Gamma * p.dir_delta_f)  # = -theta3 m3 x3~ / delta_f
        if n * H >= 30.0:
            gap.append(np.linalg.norm(w3 - w3_eq))
            eq.append(np.linalg.norm(w3_eq))
        e = float(r[0]) - x[0]
        Phi = pid_output(pid, ps, e)[0]
        s = ctrl.advance(s, ev, y, H)
        ps = pid_advance(pid, ps, e, H)
        r = prefilter.step(r, 8250.0, H, 0.3, 0.2, 0.7)
        x = integrate(x, ev.delta_e, Phi, H, 0.005, coeffs)
    gap, eq = np.array(gap), np.array(eq)
    assert np.max(eq) < 0.02  # the equilibrium itself is tiny
    rel = np.median(gap / np.maximum(eq, 1e-300))
    assert rel < 0.1, rel


@pytest.mark.parametrize("pert", ["nominal", "plus20"])
def test_direct_smaller_leakage_still_no_benefit(pert):
    """Leakage delta_f = 2 (ten times smaller than the paper's; delta = 20 kept): the weights grow
    about 5x (measured max ||w3|| 0.031 nominal, 0.026 plus20) but the NN still does not help:
    max |e_h| after 20 s 6.86 / 5.17 ft against 5.19 / 4.69 ft frozen, and the final error grows to
    -0.68 / -0.64 ft (frozen 0.022 / 0.021 ft). Asserted: weights above 2x the paper-leakage run's
    (measured 4.7x), error ratio >= 0.95 (no benefit), |e_h(60 s)| > 0.2 ft (measured 0.64-0.68:
    3x margin), all of which would fail if a smaller leakage made the NN useful."""
    on, w_on, e_end = eh_after_20(2, False, pert, dir_delta_f=2.0)
    off, _, _ = eh_after_20(2, True, pert, dir_delta_f=2.0)
    _, w_paper, _ = eh_after_20(2, False, pert)
    assert w_on > 2.0 * w_paper
    assert on / off >= 0.95, (on, off)
    assert abs(e_end) > 0.2
