"""Mock gain with direct feedthrough: y = (-1 if negate else 1) * k * mult * u.

Declares ``y`` as depending on ``u`` (ModelStructure/Outputs dependencies), so a master that
exchanges values in dependency order reads ``y`` only after it has set ``u``.
"""
from fmus.common.slave import CoSimSlave


class MockGain(CoSimSlave):
    description = "mock gain y = k*u (direct feedthrough)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.real("u", "input", 0.0, description="input")
        self.real("y", "output", description="k*u", depends_on=["u"])
        self.real("k", "parameter", 1.0, description="gain")
        self.integer("mult", 1, "integer multiplier")
        self.boolean("negate", False, "negate the output")

    def update_outputs(self):
        self.y = (-1.0 if self.negate else 1.0) * self.k * self.mult * self.u
