"""Mock integrator without direct feedthrough: x' = u with u held over a step (x += u*h, exact)."""
from fmus.common.slave import CoSimSlave


class MockIntegrator(CoSimSlave):
    description = "mock integrator x' = u (no direct feedthrough)"
    hidden_state = ("xs",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.real("u", "input", 0.0, description="input")
        self.real("x", "output", description="integral of u", init_depends_on=["x0"])
        self.real("x0", "parameter", 1.0, description="initial value")
        self.xs = 0.0

    def initialize(self):
        self.xs = self.x0

    def update_outputs(self):
        self.x = self.xs

    def advance(self, t, h):
        self.xs = self.xs + self.u * h
        return None
