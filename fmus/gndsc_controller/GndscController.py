"""GndscController FMU: the attitude global neural DSC of Xu, Yang, Pan (TNNLS 2015).

A thin variable map over :mod:`fmus.gndsc_controller.gndsc`. A sampled digital controller: the
outputs at a communication point are the control law evaluated on the current inputs and internal
states (direct feedthrough, declared in the model structure); ``doStep`` then advances the internal
states over the step with the inputs held.
"""
from .. import common  # noqa: F401  (first: checks the run-time requirements with a clear message)
import dataclasses
import math
import operator

import numpy as np

from ..common.core import attr_setter
from ..common.slave import Bound, CoSimSlave, NONNEGATIVE, POSITIVE
from .gndsc import Evaluation, Gndsc, GndscParams, Measurement

_INT1 = Bound(1, None)

#: name -> (unit, description, bound) of every parameter; defaults come from GndscParams.
PARAMETERS = {
    "design": (None, "1: indirect design (Section IV), 2: direct design (Section V)", Bound(1, 2)),
    "switching": (None, "smooth switching (17)-(18); false gives m1 = m3 = 1 (semiglobal neural DSC)", None),
    "wn1": ("1/s", "altitude prefilter real pole omega_n1", POSITIVE),
    "wn2": ("1/s", "altitude prefilter natural frequency omega_n2", POSITIVE),
    "zeta": ("1", "altitude prefilter damping epsilon_c", POSITIVE),
    "kh": ("1/s", "FPA command gain k_h of (7)", POSITIVE),
    "ki": ("1/s2", "FPA command integral gain k_i of (7)", POSITIVE),
    "alpha2": ("s", "DSC filter time constant alpha_2 of (26)/(62)", POSITIVE),
    "alpha3": ("s", "DSC filter time constant alpha_3 of (32)/(70)", POSITIVE),
    "spread": ("1", "spread of the switching function B_k (18)", POSITIVE),
    "b_order": ("1", "order b of the switching function B_k (18)", Bound(1.0, None)),
    "r_i1": ("1", "inner radius r_i1 of B_k in normalized window units (< r_i2)", POSITIVE),
    "r_i2": ("1", "outer radius r_i2 of B_k in normalized window units", POSITIVE),
    "w1": ("1", "robust term parameter w_1 of (25)/(61)", POSITIVE),
    "w3": ("1", "robust term parameter w_3 of (38)/(79)", POSITIVE),
    "x1_lo": ("rad", "NN window of x1 = gamma, lower end", None),
    "x1_hi": ("rad", "NN window of x1 = gamma, upper end", None),
    "x2_lo": ("rad", "NN window of x2 = theta, lower end", None),
    "x2_hi": ("rad", "NN window of x2 = theta, upper end", None),
    "x3_lo": ("rad/s", "NN window of x3 = q, lower end", None),
    "x3_hi": ("rad/s", "NN window of x3 = q, upper end", None),
    "xdot1d_lo": ("rad/s", "NN window of xdot_1d (direct design), lower end", None),
    "xdot1d_hi": ("rad/s", "NN window of xdot_1d (direct design), upper end", None),
    "xdot3d_lo": ("rad/s2", "NN window of xdot_3d (direct design), lower end", None),
    "xdot3d_hi": ("rad/s2", "NN window of xdot_3d (direct design), upper end", None),
    "ind_k1": ("1/s", "indirect: gain k_1 of (23)", POSITIVE),
    "ind_k2": ("1/s", "indirect: gain k_2 of (31)", POSITIVE),
    "ind_k3": ("1/s", "indirect: gain k_3 of (36)", POSITIVE),
    "ind_Gamma_f": ("1", "indirect: adaptation gain Gamma_fi (times I) of (28)/(40)", POSITIVE),
    "ind_gamma_g": ("1", "indirect: adaptation gain gamma_gi of (29)/(41)", POSITIVE),
    "ind_delta_f": ("1", "indirect: leakage delta_fi of (28)/(40)", POSITIVE),
    "ind_delta_g": ("1", "indirect: leakage delta_gi of (29)/(41)", POSITIVE),
    "ind_N1": (None, "indirect: RBF nodes over x1 (N1)", _INT1),
    "ind_N3_x1": (None, "indirect: RBF nodes of N3 along x1", _INT1),
    "ind_N3_x2": (None, "indirect: RBF nodes of N3 along x2", _INT1),
    "ind_N3_x3": (None, "indirect: RBF nodes of N3 along x3", _INT1),
    "Wg_lo": ("1", "indirect: projection window of Wg1, Wg3, lower factor of the nominal value", POSITIVE),
    "Wg_hi": ("1", "indirect: projection window of Wg1, Wg3, upper factor of the nominal value", POSITIVE),
    "dir_k1": ("1/s", "direct: gain k_1 of (59)", POSITIVE),
    "dir_k2": ("1/s", "direct: gain k_2 of (69)", POSITIVE),
    "dir_k3": ("1", "direct: gain k_3 of (77)", POSITIVE),
    "dir_Gamma": ("1", "direct: adaptation gain Gamma_i (times I) of (64)/(80)", POSITIVE),
    "dir_rho": ("1", "direct: adaptation gain rho_i of (65)/(81)", POSITIVE),
    "dir_delta_f": ("1", "direct: leakage delta_fi of (64)/(80)", POSITIVE),
    "dir_delta": ("1", "direct: leakage delta_i of (65)/(81)", POSITIVE),
    "dir_N1_x1": (None, "direct: RBF nodes of N1 along x1", _INT1),
    "dir_N1_xdot1d": (None, "direct: RBF nodes of N1 along xdot_1d", _INT1),
    "dir_N3_x1": (None, "direct: RBF nodes of N3 along x1", _INT1),
    "dir_N3_x2": (None, "direct: RBF nodes of N3 along x2", _INT1),
    "dir_N3_x3": (None, "direct: RBF nodes of N3 along x3", _INT1),
    "dir_N3_xdot3d": (None, "direct: RBF nodes of N3 along xdot_3d", _INT1),
    "rbf_width": ("1", "RBF width sigma in grid spacings of the normalized inputs", POSITIVE),
    "rbf_prefactor": (None, "apply the 1/(sqrt(2 pi) sigma) factor of (13) to the RBF basis", None),
    "fU_margin": ("1", "margin on the nominal-model bounds f_1U, f_3U (Assumption 3)", POSITIVE),
    "Phi_bound": ("1", "largest Phi assumed in the thrust part of f_3U", NONNEGATIVE),
    # beyond the paper: every option off by default; variant = 1 switches on the set
    "variant": (None, "0: the paper's laws (with the options below, each off by default); 1: the "
                "practical set of the design (the options below, and ind_Gamma_f, kh, ki or dir_k3, then take the values of "
                "gndsc.PRACTICAL)", Bound(0, 1)),
    "bl_tau": ("s", "boundary layer of the robust terms: linear gain 1/bl_tau inside it (0: off)", NONNEGATIVE),
    "bl_tau1": ("s", "boundary layer of the step-1 robust term alone: linear gain 1/bl_tau1 (0: bl_tau)",
                NONNEGATIVE),
    "gamma_d_max": ("rad", "smooth cap of gamma_d, integral of (7) held beyond it (0: off)", NONNEGATIVE),
    "x2c_band_lo": ("rad", "band of x2c - gamma, lower end (off when not below x2c_band_hi)", None),
    "x2c_band_hi": ("rad", "band of x2c - gamma, upper end", None),
    "x3c_max": ("rad/s", "cap of the magnitude of x3c (0: off)", NONNEGATIVE),
    "int_hold": (None, "the integral of (7) also holds while the x2c band, the x3c cap or the alpha "
                 "protection changes its command", None),
    "de_limits": (None, "clip delta_e to [de_min, de_max]; integral, NN weights, Wg and vartheta held "
                  "while clipped (anti-windup)", None),
    "alpha_max": ("rad", "alpha protection: x3c <= k_alpha (alpha_max - alpha) (0: off)", NONNEGATIVE),
    "k_alpha": ("1/s", "gain of the alpha protection", POSITIVE),
    "de_min": ("rad", "lower elevator limit of de_limits", None),
    "de_max": ("rad", "upper elevator limit of de_limits", None),
}

INPUTS = ("V", "h", "gamma", "theta", "q")
#: output -> (unit, description, inputs it depends on directly, is a state)
OUTPUTS = {
    "delta_e": ("rad", "elevator deflection command delta_e (36)/(77)", INPUTS, False),
    "h_r": ("ft", "prefiltered altitude reference h_r", (), True),
    "e_h": ("ft", "altitude tracking error h - h_r", ("h",), False),
    "gamma_d": ("rad", "FPA command gamma_d (7)", ("V", "h"), False),
    "gammadot_d": ("rad/s", "FPA command derivative (10)", ("V", "h", "gamma"), False),
    "x2c": ("rad", "virtual control x_2c (23)/(59)", ("V", "h", "gamma"), False),
    "x2d": ("rad", "DSC filter state x_2d", (), True),
    "x3c": ("rad/s", "virtual control x_3c (31)/(69)", ("V", "h", "gamma", "theta"), False),
    "x3d": ("rad/s", "DSC filter state x_3d", (), True),
    "m1": ("1", "switching signal m_1", ("V", "h", "gamma"), False),
    "m3": ("1", "switching signal m_3", INPUTS, False),
    "u1N": ("1", "NN term u_1N (24)/(60)", ("V", "h", "gamma"), False),
    "u3N": ("1", "NN term u_3N (37)/(78)", INPUTS, False),
    "u1r": ("1", "robust term u_1r (25)/(61)", ("V", "h", "gamma"), False),
    "u3r": ("1", "robust term u_3r (38)/(79)", INPUTS, False),
    "norm_w1": ("1", "norm of the step-1 NN weights (omega_f1 or omega_1)", (), True),
    "norm_w3": ("1", "norm of the step-3 NN weights (omega_f3 or omega_3)", (), True),
    "Wg1_hat": ("1", "estimate of Wg1 = CL_a/m (indirect) [1/(rad slug/ft)]", (), True),
    "Wg3_hat": ("1", "estimate of Wg3 = cbar CM_de/Iyy (indirect) [1/(rad slug ft)]", (), True),
    "vartheta1": ("1", "robust gain estimate vartheta_1 (direct)", (), True),
    "vartheta3": ("1", "robust gain estimate vartheta_3 (direct)", (), True),
}

#: the outputs that are fields of the evaluation, one getter for all of them
_EV_OUTPUTS = tuple(n for n in OUTPUTS if n in {f.name for f in dataclasses.fields(Evaluation)})
_EV_GET = operator.attrgetter(*_EV_OUTPUTS)
#: the parameters, as GndscParams names them, and one getter of their values
_PARAM_NAMES = tuple(f.name for f in dataclasses.fields(GndscParams))
_PARAMS_GET = operator.attrgetter(*_PARAM_NAMES)
#: the outputs of the controller state alone (the DSC filters, weight norms and estimates)
_STATES = ("x2d", "x3d", "norm_w1", "norm_w3", "Wg1_hat", "Wg3_hat", "vartheta1", "vartheta3")
#: every output, in the order update_outputs returns them (one setter)
_RETURNED = _EV_OUTPUTS + _STATES
_OUTPUTS_SET = attr_setter(_RETURNED)


class GndscController(CoSimSlave):
    description = ("Global neural dynamic surface controller of the HFV attitude (Xu, Yang, Pan, "
                   "TNNLS 26(10), 2015): indirect (Section IV) and direct (Section V) designs")
    hidden_state = ("xc",)
    returned_outputs = _RETURNED

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, unit, desc in (("V", "ft/s", "measured velocity V"), ("h", "ft", "measured altitude h"),
                                 ("gamma", "rad", "measured flight-path angle x1 = gamma"),
                                 ("theta", "rad", "measured pitch angle x2 = theta"),
                                 ("q", "rad/s", "measured pitch rate x3 = q")):
            self.real(name, "input", {"V": 7850.0, "h": 86000.0, "theta": 0.0610865238198}.get(name, 0.0),
                      unit, desc)
        self.real("h_cmd", "input", 87000.0, "ft", "altitude command h_c (step)")
        for name, (unit, desc, deps, is_state) in OUTPUTS.items():
            self.real(name, "output", 0.0, unit, desc, depends_on=list(deps),
                      init_depends_on=list(INPUTS) if is_state else [])
        defaults = GndscParams()
        for f in dataclasses.fields(GndscParams):
            unit, desc, bound = PARAMETERS[f.name]
            value = getattr(defaults, f.name)
            if isinstance(value, bool):
                self.boolean(f.name, value, desc)
            elif isinstance(value, int):
                self.integer(f.name, value, desc, bound)
            else:
                self.real(f.name, "parameter", value, unit, desc, bound)
        self.xc = np.zeros(0)
        self._core = None
        self._core_key = None
        self._xc_outputs = (None, (), 0.0)

    def _params(self) -> GndscParams:
        return GndscParams(**dict(zip(_PARAM_NAMES, _PARAMS_GET(self))))

    def check_parameters(self):
        return self._params().problems()

    def core(self) -> Gndsc:
        """The control law for the current parameters (fixed after initialization)."""
        if self._core is None or not self._stepped:
            key = _PARAMS_GET(self)  # the parameters' values, which make the GndscParams
            if key != self._core_key:
                self._core, self._core_key = Gndsc(self._params()), key
        return self._core

    def _state_restored(self):
        self._core = self._core_key = None  # rebuilt from the restored parameters

    def _measurement(self) -> Measurement:
        return Measurement(self.V, self.h, self.gamma, self.theta, self.q, self.h_cmd)

    def initialize(self):
        self.xc = self.core().start(self._measurement())

    def update_outputs(self):
        c = self.core()
        y = self._measurement()
        ev = c.evaluate(self.xc, y)
        self._ev, self._ev_y = ev, y  # advance uses both (doStep evaluates first if an input changed)
        y = _EV_GET(ev) + self._of_xc(c)[1]  # Python floats
        _OUTPUTS_SET(self, y)  # plain attributes (core)
        return y

    def _of_xc(self, c):
        """``(xc, outputs of xc alone, sum of the entries before the weights)`` for the current ``xc``,
        computed once per array (``xc`` is replaced, never written into, so the cached array being
        ``xc`` means the values are its own). The outputs are those of :data:`_STATES`."""
        cached = self._xc_outputs
        if cached[0] is not self.xc:
            head = self.xc[:c.W].tolist()
            n1, n3 = c.norms(self.xc)
            if c.p.design == 1:
                states = (head[c.X2D], head[c.X3D], n1, n3, head[c.WG1], head[c.WG3], 0.0, 0.0)
            else:
                states = (head[c.X2D], head[c.X3D], n1, n3, 0.0, 0.0, head[c.TH1], head[c.TH3])
            cached = self._xc_outputs = (self.xc, states, sum(head))
        return cached

    def step_check(self):
        # the states and the outputs of the states alone: the entries of xc before the weights and
        # the two weight norms (finite norms: finite weights, no overflow of the sum of squares);
        # the rest is evaluated when read
        _, (_, _, n1, n3, _, _, _, _), head = self._of_xc(self.core())
        total = head + n1 + n3
        if total - total == 0.0:
            return None
        if not np.isfinite(self.xc).all():
            return "a controller state became non-finite"
        if not (math.isfinite(n1) and math.isfinite(n3)):
            return f"output norm_w1 or norm_w3 became {n1 if not math.isfinite(n1) else n3}"
        return None  # finite values whose sum overflows

    def advance(self, t, h):
        # the new state is checked by step_check (a refused step restores the old one)
        self.xc = self.core().advance(self.xc, self._ev, self._ev_y, h)
        return None
