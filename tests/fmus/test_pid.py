"""Velocity PID of Section VI (Kp = 0.5, Ki = 0.001, Kd = 0.01): closed-form response to a constant
error, anti-windup with limits, unbounded linear output without, and the VelocityPid prefilter."""
import math

import numpy as np
import pytest
from fmpy import simulate_fmu

from fmus.velocity_pid.pid import PidGains, PidState, advance, output


def run(g, e, h, n, s=None):
    s = s or PidState()
    out = []
    for _ in range(n + 1):
        out.append(output(g, s, e))
        s = advance(g, s, e, h)
    return out, s


def test_paper_gains_are_defaults():
    g = PidGains()
    assert (g.Kp, g.Ki, g.Kd) == (0.5, 0.001, 0.01)
    assert g.limits is False


@pytest.mark.parametrize("e", [3.0, -40.0])
@pytest.mark.parametrize("h", [0.01, 0.05])
def test_constant_error_closed_form(e, h):
    # Without derivative: Phi(t) = Kp e + Ki e t exactly (the integral of a held e is exact).
    g = PidGains(Kd=0.0)
    out, _ = run(g, e, h, 200)
    for k, (Phi, u, D) in enumerate(out):
        assert Phi == pytest.approx(g.Kp * e + g.Ki * e * k * h, rel=1e-12, abs=1e-14)
    # With the filtered derivative from x_f(0) = 0: D(t) = (e - x_f)/T_f, x_f(t) = e (1 - exp(-t/T_f)),
    # so D(t) = e exp(-t/T_f)/T_f decays with time constant T_f.
    g = PidGains(T_f=0.05)
    out, _ = run(g, e, h, 200)
    for k, (Phi, u, D) in enumerate(out):
        t = k * h
        assert D == pytest.approx(e * math.exp(-t / g.T_f) / g.T_f, rel=1e-10, abs=1e-12)
        assert Phi == pytest.approx(g.Kp * e + g.Ki * e * t + g.Kd * e * math.exp(-t / g.T_f) / g.T_f,
                                    rel=1e-10, abs=1e-12)


def test_antiwindup_holds_integrator_while_saturated():
    g = PidGains(limits=True, Phi_min=0.0, Phi_max=1.5)
    e = 400.0  # Kp e = 200 >> Phi_max
    out, s = run(g, e, 0.01, 1000)  # 10 s saturated
    assert all(Phi == 1.5 for Phi, _, _ in out)
    assert s.I == 0.0  # held: no windup
    # negative error, output saturated low: held too
    out, s2 = run(g, -400.0, 0.01, 100, PidState(I=50.0, x_f=-400.0))
    assert all(Phi == 0.0 for Phi, _, _ in out)
    assert s2.I == 50.0
    # saturated high but the error now drives it back: the integrator moves
    s3 = advance(g, PidState(I=1e4, x_f=0.0), -1.0, 0.01)  # u = 10 - 0.5 > Phi_max, e < 0
    assert s3.I == pytest.approx(1e4 - 0.01, rel=1e-15)
    # within the limits it integrates normally
    s4 = advance(g, PidState(I=0.0, x_f=1.0), 1.0, 0.01)
    assert s4.I == pytest.approx(0.01, rel=1e-15)


def test_no_limits_output_unbounded_linear():
    g = PidGains(Kd=0.0, limits=False)
    e = 400.0
    out, s = run(g, e, 0.1, 5000)  # 500 s
    Phi = np.array([o[0] for o in out])
    assert Phi[-1] == pytest.approx(g.Kp * e + g.Ki * e * 500.0, rel=1e-12)  # = 400, far above 1.5
    assert Phi[-1] > 100
    np.testing.assert_allclose(np.diff(Phi, 2), 0.0, atol=1e-9)  # straight line
    assert s.I == pytest.approx(e * 500.1, rel=1e-12)  # run() advances once past the last output


def test_filter_state_exact():
    g = PidGains(T_f=0.05)
    s = advance(g, PidState(I=0.0, x_f=2.0), 5.0, 0.02)
    assert s.x_f == pytest.approx(5.0 + (2.0 - 5.0) * math.exp(-0.02 / 0.05), rel=1e-15)


def test_velocity_pid_reference_settles_at_command(fmu_dir):
    # V held at 7850 (start value), V_cmd = 8250 (start value: +400 ft/s, Section VI)
    res = simulate_fmu(str(fmu_dir / "VelocityPid.fmu"), stop_time=150.0, step_size=0.1,
                       output_interval=0.1, output=["V_r", "e_V", "Phi"])
    assert res["V_r"][0] == 7850.0  # starts at the measured velocity
    assert res["e_V"][0] == 0.0
    assert res["V_r"][-1] == pytest.approx(8250.0, abs=1e-3)
    # the whole response against the analytic step response of the third-order prefilter
    # 0.3 * 0.2^2 / ((s + 0.3)(s^2 + 0.28 s + 0.04)) (scipy.signal): the FMU's exact zero-order-hold
    # discretization of a held command equals it to rounding (1e-6 ft/s on 400 ft/s)
    from scipy import signal
    from scipy.optimize import brentq
    t = res["time"]
    sys_ = signal.lti([0.3 * 0.2 ** 2], np.polymul([1.0, 0.3], [1.0, 2 * 0.7 * 0.2, 0.2 ** 2]))
    np.testing.assert_allclose(res["V_r"], 7850.0 + 400.0 * signal.step(sys_, T=t)[1], rtol=0, atol=1e-6)
    # halfway (50 %) at the analytic t50 = 10.33 s: the first 0.1 s sample at or above it is 10.4 s
    t50 = brentq(lambda x: signal.step(sys_, T=[0.0, x])[1][-1] - 0.5, 1.0, 30.0)
    assert abs(t50 - 10.33) < 0.005
    assert t[np.argmax(res["V_r"] >= 8050.0)] == pytest.approx(math.ceil(t50 * 10) / 10, abs=1e-9)
