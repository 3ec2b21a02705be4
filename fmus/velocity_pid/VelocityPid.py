"""VelocityPid FMU: the velocity PID of Section VI as an FMI 2.0 co-simulation slave."""
from .. import common  # noqa: F401  (first: checks the run-time requirements with a clear message)
import math

import numpy as np

from ..common.slave import CoSimSlave, POSITIVE, NONNEGATIVE
from .pid import PidGains, PidState, advance_and_prefilter, output


class VelocityPid(CoSimSlave):
    description = "Velocity PID of Xu, Yang, Pan (TNNLS 2015) on the prefiltered velocity command"
    hidden_state = ("r", "I", "x_f")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        g = PidGains()
        self.real("V", "input", 7850.0, "ft/s", "measured velocity V")
        self.real("V_cmd", "input", 7850.0 + 400.0, "ft/s", "velocity command V_c (step)")
        self.real("Phi", "output", unit="1", description="fuel equivalence ratio command Phi",
                  depends_on=["V"])
        self.real("V_r", "output", unit="ft/s", description="prefiltered velocity reference V_r",
                  init_depends_on=["V"])
        self.real("e_V", "output", unit="ft/s", description="velocity error e = V_r - V",
                  depends_on=["V"])
        self.real("Kp", "parameter", g.Kp, "1", "proportional gain K_pv [1/(ft/s)]", NONNEGATIVE)
        self.real("Ki", "parameter", g.Ki, "1", "integral gain K_iv [1/ft]", NONNEGATIVE)
        self.real("Kd", "parameter", g.Kd, "1", "derivative gain K_dv [s/(ft/s)]", NONNEGATIVE)
        self.real("T_f", "parameter", g.T_f, "s", "derivative filter time constant", POSITIVE)
        self.boolean("limits", g.limits, "limit Phi to [Phi_min, Phi_max] with anti-windup")
        self.real("Phi_min", "parameter", g.Phi_min, "1", "lower limit of Phi")
        self.real("Phi_max", "parameter", g.Phi_max, "1", "upper limit of Phi")
        self.real("wv1", "parameter", 0.3, "1/s", "velocity prefilter real pole omega_v1", POSITIVE)
        self.real("wv2", "parameter", 0.2, "1/s", "velocity prefilter natural frequency omega_v2", POSITIVE)
        self.real("zeta_v", "parameter", 0.7, "1", "velocity prefilter damping epsilon_c", POSITIVE)
        self.r = np.zeros(3)
        self.I = 0.0
        self.x_f = 0.0
        self._gains_cache = self._gains_key = None

    def _state_restored(self):
        self._gains_cache = self._gains_key = None  # rebuilt from the restored parameters

    def check_parameters(self):
        if self.Phi_min >= self.Phi_max:
            return [f"parameters Phi_min = {self.Phi_min}, Phi_max = {self.Phi_max}: expected Phi_min < Phi_max"]
        return []

    def _gains(self):
        if self._stepped and self._gains_cache is not None:
            return self._gains_cache  # parameters are fixed after initialization
        key = (self.Kp, self.Ki, self.Kd, self.T_f, bool(self.limits), self.Phi_min, self.Phi_max)
        if key != self._gains_key:  # built once per parameter set, not twice a step
            self._gains_cache, self._gains_key = PidGains(*key), key
        return self._gains_cache

    def initialize(self):
        self.r = np.array([self.V, 0.0, 0.0])
        self.I = 0.0
        self.x_f = 0.0
        self.x_f = float(self.r[0]) - self.V  # no derivative kick at t = 0 (a Python float, as I)

    def update_outputs(self):
        V_r = float(self.r[0])
        e_V = V_r - self.V
        self.Phi, self.V_r, self.e_V = y = (output(self._gains(), PidState(self.I, self.x_f), e_V)[0], V_r, e_V)
        return y  # in the order of declaration

    def step_check(self):
        # the states; the outputs V_r = r[0] and, with the input V, e_V and Phi are evaluated when read
        r = self.r.tolist()
        total = self.I + self.x_f + r[0] + r[1] + r[2]
        if total - total == 0.0:
            return None
        for name, value in (("I", self.I), ("x_f", self.x_f), ("r", r[0]), ("rdot", r[1]), ("rddot", r[2])):
            if not math.isfinite(value):
                return f"state {name} became {value}"
        return None

    def advance(self, t, h):
        s, self.r = advance_and_prefilter(self._gains(), PidState(self.I, self.x_f), self.e_V, h,
                                          self.r, self.V_cmd, self.wv1, self.wv2, self.zeta_v)
        self.I, self.x_f = s.I, s.x_f
        return None
