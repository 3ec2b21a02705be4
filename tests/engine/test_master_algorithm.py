"""The stepping algorithm on plain-Python mock slaves (no FMU): schedules, delays, time grid.

Known answers: a decimated slave steps exactly at n % d == 0 by d*h; under Jacobi each link
through a direct-feedthrough output adds one step of delay; under dependency-ordered exchange an
integrator closed by a gain k gives x_n = (1 - k h)^n x_0 exactly (forward Euler with no delay).
"""
import math

import numpy as np
import pytest

from cosim.algorithm import Algorithm, Link, Scheme, count_steps, decimation
from cosim.errors import CosimError


class _OneInput:
    """A plain-Python slave with one input ``u`` and one output, logging every call."""

    def __init__(self, name, out, deps, log=None):
        self.name, self.u = name, 0.0
        self.output_names, self.input_names, self.deps = [out], ["u"], [deps]
        self.steps = []
        self.log = log if log is not None else []

    def get(self, idx):
        self.log.append(("get", self.name))
        return [self.output()]

    def set(self, idx, values):
        self.log.append(("set", self.name))
        self.u = values[0]

    def do_step(self, t, h):
        self.log.append(("step", self.name))
        self.steps.append((t, h))
        self.advance(h)


class Integrator(_OneInput):
    """x' = u with u held: x += u*h; output x has no direct feedthrough."""

    def __init__(self, name, x0=1.0, log=None):
        super().__init__(name, "x", (), log)
        self.x = x0

    def output(self):
        return self.x

    def advance(self, h):
        self.x += self.u * h


class Gain(_OneInput):
    """y = k*u, direct feedthrough."""

    def __init__(self, name, k, log=None):
        super().__init__(name, "y", (0,), log)
        self.k = k

    def output(self):
        return self.k * self.u

    def advance(self, h):
        pass


class Clock:
    """Source y = its own time (no inputs)."""

    def __init__(self, name):
        self.name, self.t = name, 0.0
        self.output_names, self.input_names, self.deps = ["y"], [], [()]
        self.steps = []

    def get(self, idx):
        return [self.t]

    def set(self, idx, values):
        raise AssertionError("a source has no inputs")

    def do_step(self, t, h):
        self.steps.append((t, h))
        self.t = t + h


def drive(algo, n_total, h, start=0.0, record=None):
    """The execution's loop: exchange, record, step."""
    rows = []
    for n in range(n_total + 1):
        t = start + n * h
        algo.exchange(n, t, n == n_total)
        rows.append((t, [v.copy() for v in algo.values]))
        if n == n_total:
            break
        algo.step(n, n_total, start, h)
    return rows


def loop(scheme, k=2.0, h=0.1, order=None):
    integ, gain = Integrator("integ"), Gain("gain", -k)
    algo = Algorithm([integ, gain], [Link(0, 0, 1, 0), Link(1, 0, 0, 0)], [1, 1], scheme, order)
    algo.initialize(0.0)
    return algo, integ, gain


def test_dependency_order_has_no_delay():
    k, h, N = 2.0, 0.1, 20
    algo, integ, gain = loop(Scheme.DEPENDENCY, k, h)
    rows = drive(algo, N, h)
    x = np.array([r[1][0][0] for r in rows])
    assert np.allclose(x, (1 - k * h) ** np.arange(N + 1), rtol=1e-13, atol=0)
    y = np.array([r[1][1][0] for r in rows])
    assert np.allclose(y, -k * x, rtol=1e-13)  # the recorded gain output is consistent with x at t_n


def test_jacobi_adds_one_step_delay_per_feedthrough_link():
    k, h, N = 2.0, 0.1, 20
    algo, integ, gain = loop(Scheme.JACOBI, k, h)
    rows = drive(algo, N, h)
    x = [r[1][0][0] for r in rows]
    # x_{n+1} = x_n - k h x_{n-1}, with u_0 = -k x_0 from the initialization exchange
    ref = [1.0, 1.0 - k * h]
    for n in range(1, N):
        ref.append(ref[n] - k * h * ref[n - 1])
    assert np.allclose(x, ref, rtol=1e-13, atol=0)


def test_gauss_seidel_order_decides_who_sees_new_values():
    k, h, N = 2.0, 0.1, 10
    # integrator first: the gain sees x_{n+1} at once, the integrator gets -k x_n: no delay
    algo, *_ = loop(Scheme.GAUSS_SEIDEL, k, h, order=[0, 1])
    x = [r[1][0][0] for r in drive(algo, N, h)]
    assert np.allclose(x, (1 - k * h) ** np.arange(N + 1), rtol=1e-13)
    # gain first: it reads x_n before the integrator steps: same as no delay for this loop too,
    # since the gain has no state; check instead that the call order follows the stated order
    log = []
    integ, gain = Integrator("integ", log=log), Gain("gain", -k, log=log)
    algo = Algorithm([integ, gain], [Link(0, 0, 1, 0), Link(1, 0, 0, 0)], [1, 1], Scheme.GAUSS_SEIDEL, [1, 0])
    algo.step(0, 1, 0.0, h)
    assert log == [("set", "gain"), ("step", "gain"), ("get", "gain"),
                   ("set", "integ"), ("step", "integ"), ("get", "integ")]


def test_two_gains_in_a_chain_delay_two_steps_under_jacobi():
    # clock -> gain a -> gain b: under Jacobi b's output lags the clock by two steps
    h, N = 0.5, 8
    clock, a, b = Clock("clock"), Gain("a", 1.0), Gain("b", 1.0)
    links = [Link(0, 0, 1, 0), Link(1, 0, 2, 0)]
    for scheme, lag in ((Scheme.JACOBI, 2), (Scheme.DEPENDENCY, 0)):
        clock, a, b = Clock("clock"), Gain("a", 1.0), Gain("b", 1.0)
        algo = Algorithm([clock, a, b], links, [1, 1, 1], scheme)
        algo.initialize(0.0)
        rows = drive(algo, N, h)
        yb = [r[1][2][0] for r in rows]
        expect = [max(0.0, (n - lag) * h) for n in range(N + 1)]
        assert yb == pytest.approx(expect, abs=1e-15), scheme


def test_multi_rate_schedule_and_exact_time_grid():
    h, N = 0.1, 10
    fast, slow, odd = Clock("fast"), Clock("slow"), Clock("odd")
    algo = Algorithm([fast, slow, odd], [], [1, 2, 3], Scheme.DEPENDENCY)
    rows = drive(algo, N, h, start=1.0)
    assert [t for t, _ in rows] == [1.0 + n * h for n in range(N + 1)]  # n*h, never a running sum
    assert fast.steps == [(1.0 + n * h, h) for n in range(N)]
    assert slow.steps == [(1.0 + n * h, 2 * h) for n in range(0, N, 2)]
    # decimation 3 over 10 steps: at n = 0, 3, 6, 9; the last step is cut at the stop point
    assert odd.steps == [(1.0 + 0 * h, 3 * h), (1.0 + 3 * h, 3 * h), (1.0 + 6 * h, 3 * h), (1.0 + 9 * h, 1 * h)]


def test_decimated_slave_is_read_and_set_only_at_its_points():
    h, N = 0.1, 6
    log = []
    integ = Integrator("integ", log=log)
    clock = Clock("clock")
    algo = Algorithm([clock, integ], [Link(0, 0, 1, 0)], [1, 3], Scheme.DEPENDENCY)
    drive(algo, N, h)
    # the integrator holds the clock value sampled at its points 0 and 3: x = 1 + 0*0.3 + 0.3*0.3
    assert integ.steps == [(0.0, 3 * h), (3 * h, 3 * h)]
    assert integ.x == pytest.approx(1.0 + 0.3 * 0.3, rel=1e-14)
    sets = [e for e in log if e == ("set", "integ")]
    assert len(sets) == 3  # n = 0, 3, 6


def test_algebraic_loop_is_refused_under_dependency_order():
    a, b = Gain("a", 0.5), Gain("b", 0.5)
    links = [Link(0, 0, 1, 0), Link(1, 0, 0, 0)]
    with pytest.raises(CosimError, match=r"algebraic loop.*a\.u.*b\.u"):
        Algorithm([a, b], links, [1, 1], Scheme.DEPENDENCY)
    Algorithm([a, b], links, [1, 1], Scheme.JACOBI)  # fine: the delay breaks the loop


def test_batched_calls_one_get_and_one_set_per_slave_per_exchange():
    algo, integ, gain = loop(Scheme.DEPENDENCY)
    before = dict(algo.calls)
    algo.exchange(1, 0.1)
    assert algo.calls["get"] - before["get"] == 2 and algo.calls["set"] - before["set"] == 2


def test_initialization_reaches_consistent_values():
    # a chain source -> gain -> gain: one dependency sweep makes it consistent, the next confirms
    clock, a, b = Clock("clock"), Gain("a", 2.0), Gain("b", 3.0)
    clock.t = 1.5
    algo = Algorithm([clock, a, b], [Link(0, 0, 1, 0), Link(1, 0, 2, 0)], [1, 1, 1], Scheme.JACOBI)
    sweeps = algo.initialize(0.0)
    assert sweeps == 2
    assert algo.values[2][0] == 9.0


@pytest.mark.parametrize("base, steps, msg", [
    (0.0, {}, "base step 0.0 s: expected a finite value > 0"),
    (-0.01, {}, "base step -0.01 s"),
    (math.nan, {}, "base step nan s"),
    (0.01, {"a": 0.015}, "step of a = 0.015 s is not a whole multiple of the base step 0.01 s"),
    (0.01, {"a": 0.005}, "not a whole multiple"),
    (0.01, {"a": -0.02}, "step of a = -0.02 s: expected a finite value > 0"),
    (0.01, {"zz": 0.02}, "unknown instance"),
])
def test_bad_steps_are_errors_never_rounded(base, steps, msg):
    with pytest.raises(CosimError, match=msg.replace("(", r"\(").replace(".", r"\.")):
        decimation(base, steps, ["a"])


def test_decimation_of_exact_multiples():
    assert decimation(0.01, {"a": 0.02, "b": 0.03, "c": 0.01}, ["a", "b", "c", "d"]) == [2, 3, 1, 1]
    assert decimation(1e-3, {"a": 0.1}, ["a"]) == [100]


def test_step_counts():
    assert count_steps(0.0, 100.0, 0.01) == 10000
    assert count_steps(0.0, 0.3, 0.1) == 3
    with pytest.raises(CosimError, match="stop time 1.0 s is not after the start time 2.0 s"):
        count_steps(2.0, 1.0, 0.1)
    with pytest.raises(CosimError, match="not a whole number of base steps"):
        count_steps(0.0, 1.0, 0.3)
