"""HfvPlant FMU: the rigid longitudinal HFV of Xu, Yang, Pan (TNNLS 2015) as an FMI 2.0 slave.

A thin variable map over :mod:`fmus.hfv_plant.model`. The outputs at a communication point are the
state at that point (no direct feedthrough); ``doStep`` integrates equations (1)-(5) over
``[t, t + H]`` with the inputs held, by classical RK4 in ``ceil(H/dt_max)`` equal substeps.
The diagnostic outputs (thrust, drag, lift, pitch moment, dynamic pressure) are evaluated at the
current state and the current (clipped, if ``limits``) inputs, so ``T`` and ``Myy`` do depend
directly on the inputs.
"""
from .. import common  # noqa: F401  (first: checks the run-time requirements with a clear message)
import math
import operator

from ..common.slave import Bound, CoSimSlave, POSITIVE
from ..common.core import attr_setter
from .model import H_CRUISE, OUTPUTS, V_CRUISE, PlantParams, integrate, outputs, trim

#: Level-flight trim (alpha [rad], delta_e [rad], Phi [1]) at the paper's flight condition, nominal
#: model: the start values of the inputs.
TRIM_ALPHA, TRIM_DELTA_E, TRIM_PHI = trim(V_CRUISE, H_CRUISE)

PERTURBATION = Bound(-1.0, None, lo_strict=True)
PERTURBATIONS = ("dCL", "dCD", "dCM", "dCMde", "dT")
STATE = ("V", "h", "alpha", "gamma", "q")
_PERTURBATIONS_GET = operator.attrgetter(*PERTURBATIONS)
_OUTPUTS_SET = attr_setter(OUTPUTS)


class HfvPlant(CoSimSlave):
    description = ("Rigid longitudinal hypersonic flight vehicle (Parker et al. 2007 curve fits) "
                   "as in Xu, Yang, Pan, TNNLS 26(10), 2015, eqs. (1)-(5)")
    hidden_state = ("x_V", "x_h", "x_alpha", "x_gamma", "x_q")
    returned_outputs = OUTPUTS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        deg = math.pi / 180.0
        # inputs
        self.real("delta_e", "input", TRIM_DELTA_E, "rad", "elevator deflection delta_e")
        self.real("Phi", "input", TRIM_PHI, "1", "fuel equivalence ratio Phi")
        # state outputs: no direct feedthrough
        self.real("V", "output", V_CRUISE, "ft/s", "velocity V", depends_on=[], init_depends_on=["V0"])
        self.real("h", "output", H_CRUISE, "ft", "altitude h", depends_on=[], init_depends_on=["h0"])
        self.real("alpha", "output", 3.5 * deg, "rad", "angle of attack alpha",
                  depends_on=[], init_depends_on=["alpha0"])
        self.real("gamma", "output", 0.0, "rad", "flight-path angle gamma",
                  depends_on=[], init_depends_on=["gamma0"])
        self.real("theta", "output", 3.5 * deg, "rad", "pitch angle theta = alpha + gamma",
                  depends_on=[], init_depends_on=["alpha0", "gamma0"])
        self.real("q", "output", 0.0, "rad/s", "pitch rate q", depends_on=[], init_depends_on=["q0"])
        # diagnostic outputs at the current state and inputs
        lim_de = ["limits", "delta_e_min", "delta_e_max"]
        lim_phi = ["limits", "Phi_min", "Phi_max"]
        self.real("T", "output", 0.0, "lbf/ft", "thrust T (per unit span)", depends_on=["Phi"],
                  init_depends_on=["alpha0", "dT"] + lim_phi)
        self.real("D", "output", 0.0, "lbf/ft", "drag D (per unit span)", depends_on=[],
                  init_depends_on=["V0", "h0", "alpha0", "dCD"])
        self.real("L", "output", 0.0, "lbf/ft", "lift L (per unit span)", depends_on=[],
                  init_depends_on=["V0", "h0", "alpha0", "dCL"])
        self.real("Myy", "output", 0.0, "lbf", "pitch moment M_yy (lbf ft per ft of span)",
                  depends_on=["delta_e", "Phi"],
                  init_depends_on=["V0", "h0", "alpha0", "dT", "dCM", "dCMde"] + lim_de + lim_phi[1:])
        self.real("qbar", "output", 0.0, "lbf/ft2", "dynamic pressure qbar", depends_on=[],
                  init_depends_on=["V0", "h0"])
        # initial state
        self.real("V0", "parameter", V_CRUISE, "ft/s", "initial velocity V(0)", POSITIVE)
        self.real("h0", "parameter", H_CRUISE, "ft", "initial altitude h(0)")
        self.real("alpha0", "parameter", 3.5 * deg, "rad", "initial angle of attack alpha(0)")
        self.real("gamma0", "parameter", 0.0, "rad", "initial flight-path angle gamma(0)")
        self.real("q0", "parameter", 0.0, "rad/s", "initial pitch rate q(0)")
        # solver
        self.real("dt_max", "parameter", 0.005, "s", "largest internal RK4 substep", POSITIVE)
        # model perturbations
        self.real("dCL", "parameter", 0.0, "1", "relative perturbation of CL_0, CL_a", PERTURBATION)
        self.real("dCD", "parameter", 0.0, "1", "relative perturbation of CD_0, CD_a, CD_a2", PERTURBATION)
        self.real("dCM", "parameter", 0.0, "1", "relative perturbation of CM_0, CM_a, CM_a2", PERTURBATION)
        self.real("dCMde", "parameter", 0.0, "1", "relative perturbation of CM_de", PERTURBATION)
        self.real("dT", "parameter", 0.0, "1", "relative perturbation of the thrust fit b1..b8",
                  PERTURBATION)
        # actuator limits (off by default, as in the paper)
        self.boolean("limits", False, "clip delta_e and Phi to their limits before use")
        self.real("delta_e_min", "parameter", -0.5236, "rad", "lower elevator limit (if limits)")
        self.real("delta_e_max", "parameter", 0.5236, "rad", "upper elevator limit (if limits)")
        self.real("Phi_min", "parameter", 0.0, "1", "lower limit of Phi (if limits)")
        self.real("Phi_max", "parameter", 1.5, "1", "upper limit of Phi (if limits)")

        self.x_V, self.x_h, self.x_alpha, self.x_gamma, self.x_q = V_CRUISE, H_CRUISE, 3.5 * deg, 0.0, 0.0
        self._pkey = None
        self._praw = None
        self._plant = PlantParams().coefficients()

    # ---- helpers -------------------------------------------------------------------------------
    def _coefficients(self):
        """Effective plant coefficients for the current perturbation parameters (cached)."""
        if self._stepped and self._praw is not None:
            return self._plant  # parameters are fixed after initialization
        raw = _PERTURBATIONS_GET(self)
        if raw == self._praw:  # the same values as last time (cheaper than converting them again)
            return self._plant
        key = tuple(float(v) for v in raw)
        if key != self._pkey:
            self._plant = PlantParams(**dict(zip(PERTURBATIONS, key))).coefficients()
            self._pkey = key
        self._praw = raw
        return self._plant

    def _inputs(self):
        de, phi = float(self.delta_e), float(self.Phi)
        if self.limits:
            de = min(max(de, self.delta_e_min), self.delta_e_max)
            phi = min(max(phi, self.Phi_min), self.Phi_max)
        return de, phi

    # ---- CoSimSlave hooks ----------------------------------------------------------------------
    def check_parameters(self):
        problems = []
        if not self.delta_e_min < self.delta_e_max:
            problems.append(f"parameters delta_e_min = {self.delta_e_min}, delta_e_max = {self.delta_e_max}: "
                            "expected delta_e_min < delta_e_max")
        if not self.Phi_min < self.Phi_max:
            problems.append(f"parameters Phi_min = {self.Phi_min}, Phi_max = {self.Phi_max}: "
                            "expected Phi_min < Phi_max")
        return problems

    def initialize(self):
        self.x_V, self.x_h = float(self.V0), float(self.h0)
        self.x_alpha, self.x_gamma, self.x_q = float(self.alpha0), float(self.gamma0), float(self.q0)

    def update_outputs(self):
        de, phi = self._inputs()
        y = outputs(self.x_V, self.x_h, self.x_alpha, self.x_gamma, self.x_q, de, phi, self._coefficients())
        _OUTPUTS_SET(self, y)
        return y

    # step_check: the default (every output evaluated with the inputs held and checked; the master
    # reads the state outputs next, before it sets new inputs)

    def _state_restored(self):
        self._praw = None  # the coefficients are checked against the restored parameters

    def advance(self, t, h):
        de, phi = self._inputs()
        x0 = (self.x_V, self.x_h, self.x_alpha, self.x_gamma, self.x_q)
        try:
            x = integrate(x0, de, phi, h, self.dt_max, self._coefficients())
        except (OverflowError, ValueError, ZeroDivisionError) as e:
            return (f"integration from V = {x0[0]} ft/s, h = {x0[1]} ft, alpha = {x0[2]} rad failed "
                    f"({type(e).__name__}: {e})")
        total = sum(x)
        if total - total != 0.0:  # some state is inf or nan (or their sum overflows): find it
            for name, value in zip(STATE, x):
                if not math.isfinite(value):
                    return f"state {name} became {value}"
        if not x[0] > 0.0:
            return f"state V = {x[0]} ft/s: impossible (expected V > 0)"
        self.x_V, self.x_h, self.x_alpha, self.x_gamma, self.x_q = x
        return None
