"""Mock written on plain pythonfmu (no checks of its own): y = 1 until t_nan, then NaN.

Its doStep never refuses, so only the master's own check can catch the non-finite output.
It also has an Integer output ``count`` (steps taken), for the connection type check.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class MockNan(Fmi2Slave):
    description = "mock output that becomes NaN"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 1.0
        self.t_nan = 0.5
        self.count = 0
        self.register_variable(Integer("count", causality=Fmi2Causality.output))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("t_nan", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        t = current_time + step_size
        self.count += 1
        self.y = float("nan") if t >= self.t_nan - 1e-12 else 1.0
        return True
