"""Mock source: output y = offset + slope * t at the FMU's own time, and its step log.

Outputs ``n_steps`` (doStep calls so far), ``t_last`` (currentCommunicationPoint of the last
doStep) and ``h_last`` (its step size), so a test can read back the schedule the master ran.
A step from a time >= ``fail_at`` is refused (fmi2Discard) with a logged reason.
"""
from fmus.common.slave import CoSimSlave


class MockSource(CoSimSlave):
    description = "mock source y = offset + slope*t"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.real("y", "output", description="offset + slope*t")
        self.real("n_steps", "output", description="number of doStep calls")
        self.real("t_last", "output", unit="s", description="start of the last step")
        self.real("h_last", "output", unit="s", description="size of the last step")
        self.real("offset", "parameter", 0.0, description="value at t = 0")
        self.real("slope", "parameter", 1.0, description="slope [1/s]")
        self.real("fail_at", "parameter", 1e300, "s", "refuse steps starting at or after this time")
        self.count = 0
        self.t_last = -1.0
        self.h_last = 0.0

    hidden_state = ("count", "t_last", "h_last")

    def update_outputs(self):
        self.y = self.offset + self.slope * self.time
        self.n_steps = float(self.count)

    def advance(self, t, h):
        if t >= self.fail_at:
            return f"mock failure at t = {t}"
        self.count += 1
        self.t_last = t
        self.h_last = h
        self.time = t + h
        return None
