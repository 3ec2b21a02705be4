"""Global neural dynamic surface control of the HFV attitude subsystem (Xu, Yang, Pan, 2015).

Plain maths, no FMI. Section IV (indirect design, eqs. (23)-(41)) and Section V (direct design,
eqs. (59)-(81)), the FPA command (7) with its derivative (10), the switching (17)-(18) and the
third-order altitude prefilter of Section VI.

Attitude states: x1 = gamma, x2 = theta = alpha + gamma, x3 = q; control u = delta_e.

The controller is a sampled digital controller. :meth:`Gndsc.evaluate` gives the control law and
the right-hand sides of every controller state at the current sample; :meth:`Gndsc.advance` moves
the states over one sample time h with the measurement held: the prefilter and the first-order DSC
filters (26), (32) by their exact zero-order-hold solutions, the integral of the altitude error and
the adaptation laws by one explicit Euler step, the projection (16) by clipping to its bounds.

The controller uses only its measurements (V, h, gamma, theta, q) and nominal constants of the
model (docs/model.md, gap 5): the density law, S, cbar, m, Iyy and the nominal coefficients that enter
theta_g1, theta_g3, the projection bounds of Wg1, Wg3 and the bounds f_iU.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Optional, Tuple

import numpy as np

from ..common import prefilter
from ..common.kernels import numpy_blas
from .rbf import ARRAYS, RbfGrid, RbfStack
from .switching import switch_function
from ..hfv_plant.model import PlantParams

INDIRECT, DIRECT = 1, 2

#: the constants of the indirect laws in C (``_arrays.c``, enum K: the same order)
LAW_CONSTANTS = ("half_rho0", "h0_ref", "hs", "S", "m", "g", "cbar", "Iyy", "abs_zT", "abs_CL_0", "abs_CL_a",
                 "abs_CM_a2", "abs_CM_a", "abs_CM_0", "tb3", "tb2", "tb1", "tb0", "margin", "neg_kh", "kh",
                 "neg_ki", "ki", "w1s", "w1d", "w2s", "w2d", "w3s", "w3d", "k1", "k2", "k3", "w1", "w3",
                 "gamma_g", "delta_g", "alpha2", "alpha3", "switching", "r1", "r2", "r1s", "r2s", "spread", "b",
                 "Wg1_lo", "Wg1_hi", "Wg3_lo", "Wg3_hi")


@dataclass
class GndscParams:
    """Every gain and constant of Section VI, with the paper's values as defaults."""

    design: int = INDIRECT          # 1: indirect (Section IV), 2: direct (Section V)
    switching: bool = True          # False: m1 = m3 = 1 (conventional semiglobal neural DSC)
    # altitude command: prefilter of Section VI and FPA command (7)
    wn1: float = 0.5                # 1/s
    wn2: float = 0.2                # 1/s
    zeta: float = 0.7               # 1
    kh: float = 0.5                 # 1/s
    ki: float = 0.1                 # 1/s^2
    # DSC filters (26), (32)
    alpha2: float = 0.05            # s
    alpha3: float = 0.05            # s
    # switching (17)-(18) and robust terms (25), (38), (61), (79)
    spread: float = 1.0
    b_order: float = 2.0
    r_i1: float = 0.1
    r_i2: float = 1.0
    w1: float = 2e-6
    w3: float = 1e-3
    # NN input windows ("normalization parameters")
    x1_lo: float = -0.008
    x1_hi: float = 0.008
    x2_lo: float = 0.04
    x2_hi: float = 0.09
    x3_lo: float = -0.08
    x3_hi: float = 0.08
    xdot1d_lo: float = -0.01
    xdot1d_hi: float = 0.01
    xdot3d_lo: float = -0.01
    xdot3d_hi: float = 0.01
    # Example 1: indirect design
    ind_k1: float = 2.0
    ind_k2: float = 2.0
    ind_k3: float = 5.0
    ind_Gamma_f: float = 2.0        # Gamma_fi = 2 I
    ind_gamma_g: float = 1e-6
    ind_delta_f: float = 0.01
    ind_delta_g: float = 0.02
    ind_N1: int = 21                # nodes over x1
    ind_N3_x1: int = 7              # N3 = 7 x 7 x 3 over (x1, x2, x3)
    ind_N3_x2: int = 7
    ind_N3_x3: int = 3
    Wg_lo: float = 0.6              # projection window of Wg1, Wg3 as multiples of the nominal value
    Wg_hi: float = 1.4
    # Example 2: direct design
    dir_k1: float = 20.0
    dir_k2: float = 1.0
    dir_k3: float = 5.0
    dir_Gamma: float = 0.01         # Gamma_i = 0.01 I
    dir_rho: float = 0.2
    dir_delta_f: float = 20.0
    dir_delta: float = 20.0
    dir_N1_x1: int = 7              # N1 = 7 x 3 over (x1, xdot1d)
    dir_N1_xdot1d: int = 3
    dir_N3_x1: int = 7              # N3 = 7 x 7 x 3 x 3 over (x1, x2, x3, xdot3d)
    dir_N3_x2: int = 7
    dir_N3_x3: int = 3
    dir_N3_xdot3d: int = 3
    # RBF basis (13): widths in grid spacings of the normalized inputs (docs/model.md, gap 3)
    rbf_width: float = 1.0
    rbf_prefactor: bool = False     # the 1/(sqrt(2 pi) sigma) factor of (13): off, see README
    # robust bounds f_iU (docs/model.md, gap 4): nominal magnitudes times a margin
    fU_margin: float = 1.5
    Phi_bound: float = 1.0          # largest fuel equivalence ratio assumed in the thrust bound
    # ---- beyond the paper: options for a real actuator, every one off by default ----
    variant: int = 0                # 0: the paper's laws; 1: the practical set (PRACTICAL)
    bl_tau: float = 0.0             # s: boundary layer of the robust terms (0: off, the paper's tanh)
    bl_tau1: float = 0.0            # s: boundary layer of the step-1 robust term alone (0: bl_tau)
    gamma_d_max: float = 0.0        # rad: smooth cap of gamma_d (0: off)
    x2c_band_lo: float = 0.0        # rad: band of x2c - x1 (a commanded alpha), used when lo < hi
    x2c_band_hi: float = 0.0        # rad
    x3c_max: float = 0.0            # rad/s: cap of |x3c| (0: off)
    int_hold: bool = False          # the integral of (7) also holds while the x2c band or an x3c limit acts
    de_limits: bool = False         # clip delta_e to [de_min, de_max] with anti-windup
    alpha_max: float = 0.0          # rad: alpha protection, x3c <= k_alpha (alpha_max - alpha) (0: off)
    k_alpha: float = 1.0            # 1/s: gain of the alpha protection
    de_min: float = -0.5236         # rad
    de_max: float = 0.5236          # rad

    def problems(self) -> list:
        """Impossible combinations, each naming the variables and the expected relation."""
        out = []
        if self.design not in (INDIRECT, DIRECT):
            out.append(f"parameter design = {self.design}: expected 1 (indirect) or 2 (direct)")
        if not self.r_i1 < self.r_i2:
            out.append(f"parameters r_i1 = {self.r_i1}, r_i2 = {self.r_i2}: expected 0 < r_i1 < r_i2")
        for w in ("x1", "x2", "x3", "xdot1d", "xdot3d"):
            lo, hi = getattr(self, w + "_lo"), getattr(self, w + "_hi")
            if not lo < hi:
                out.append(f"parameters {w}_lo = {lo}, {w}_hi = {hi}: expected {w}_lo < {w}_hi")
        if not self.Wg_lo < self.Wg_hi:
            out.append(f"parameters Wg_lo = {self.Wg_lo}, Wg_hi = {self.Wg_hi}: expected Wg_lo < Wg_hi")
        if self.variant not in (0, 1):
            out.append(f"parameter variant = {self.variant}: expected 0 (paper) or 1 (practical)")
        if not self.k_alpha > 0.0:
            out.append(f"parameter k_alpha = {self.k_alpha}: expected > 0")
        for n in ("bl_tau", "bl_tau1", "gamma_d_max", "x3c_max", "alpha_max"):
            if getattr(self, n) < 0.0:
                out.append(f"parameter {n} = {getattr(self, n)}: expected >= 0 (0: off)")
        if self.x2c_band_lo > self.x2c_band_hi:
            out.append(f"parameters x2c_band_lo = {self.x2c_band_lo}, x2c_band_hi = {self.x2c_band_hi}: "
                       "expected x2c_band_lo <= x2c_band_hi (equal: off)")
        if not self.de_min < self.de_max:
            out.append(f"parameters de_min = {self.de_min}, de_max = {self.de_max}: expected de_min < de_max")
        return out

    def resolved(self) -> "GndscParams":
        """The parameters in effect: with ``variant = 1`` the options (and the one gain each set
        changes) take the practical values of :data:`PRACTICAL` for the design; the values given to
        those parameters are then ignored (to tune them, keep ``variant = 0`` and set each one)."""
        if self.variant != 1:
            return self
        return replace(self, **PRACTICAL[self.design])


#: The practical set (``variant = 1``) per design; beyond the paper, see README "Practical variant".
PRACTICAL = {
    # the step-1 robust term gets its own wide layer (bl_tau1 = 1 s, linear gain 1 /s) while step 3
    # gets a stiff one (bl_tau = 0.05 s, gain 20 /s): outside the windows (NN off) the pitch-rate loop
    # must hold the unstable airframe without a trim term, and a soft step-3 layer let q lag x3c by
    # 0.04-0.07 rad/s, so alpha ran past the protection
    # alpha protection at 0.095 rad (alpha settles ~0.015 rad above it) and the band top at 0.11 rad
    # both sit below the 0.119 rad that full elevator trims at Phi = 1, so that either one moved by
    # +20 % is still caught by the other; 0.10 rad tumbled with the PID's Phi cap at 1.2 (the vehicle
    # trims less alpha with more thrust), 0.09 rad missed the recovery targets with it lowered by 20 %;
    # int_hold: the integral of (7) holds while the band or a cap acts (else it winds up in the
    # pull-out and the altitude overshoots); band bottom -0.015 rad: with 0 (alpha command >= 0) a
    # climbing start (gamma0 = +0.04) could not push over in time (e_h(60 s) = -88 ft)
    # ind_Gamma_f 2 -> 0.5: with the paper's rate the step-1 weights, which carry the trim alpha,
    # overshoot it in the first seconds (x2c 0.113 rad, alpha 0.105 rad on the nominal case): most of
    # the elevator's total variation; kh 0.5 -> 0.75, ki 0.1 -> 0.15 /s^2: the capture after a
    # pull-out (a lightly damped altitude loop left tens of ft at 60 s); ind_k1 stays the paper's 2
    INDIRECT: dict(bl_tau=0.05, bl_tau1=1.0, gamma_d_max=0.025, x2c_band_lo=-0.015, x2c_band_hi=0.11,
                   x3c_max=0.12, de_limits=True, alpha_max=0.095, k_alpha=1.0, int_hold=True,
                   ind_Gamma_f=0.5, kh=0.75, ki=0.15),
    # the direct design's x2c carries no trim alpha (x2 settles about 0.05 rad above x2d): band
    # offset; dir_k3 5 -> 20: outside the windows its delta_e has no trim term (NN off, vartheta3
    # near 0), so the pitch-rate loop must hold the unstable airframe by its own gain
    # alpha protection (0.09 rad, 2 /s, below the 0.119 rad full elevator trims at Phi = 1): the band on
    # x2c does not bound alpha in the direct design (x2t does not settle at 0); gamma_d_max 0.033 rad:
    # the climb back after a deep pull-out (gamma0 = -0.08 loses up to 9,800 ft with alpha_max - 20 %)
    # must end within the 90 s (round 2, 0.022 rad: missed by 21-42 ft)
    DIRECT: dict(bl_tau=0.1, gamma_d_max=0.033, x2c_band_lo=-0.07, x2c_band_hi=0.065, x3c_max=0.1,
                 de_limits=True, dir_k3=20.0, alpha_max=0.09, k_alpha=2.0, int_hold=True),
}


@dataclass
class Measurement:
    V: float      # ft/s
    h: float      # ft
    gamma: float  # rad
    theta: float  # rad
    q: float      # rad/s
    h_cmd: float  # ft


@dataclass
class Evaluation:
    """The control law at one sample, with every intermediate signal and state derivative."""

    delta_e: float
    h_r: float
    e_h: float
    gamma_d: float
    gammadot_d: float
    x1t: float
    x2c: float
    x2t: float
    x3c: float
    x3t: float
    xdot2d: float
    xdot3d: float
    m1: float
    m3: float
    u1N: float
    u3N: float
    u1r: float
    u3r: float
    dw1: np.ndarray = field(repr=False)
    dw3: np.ndarray = field(repr=False)
    dWg1: float = 0.0
    dWg3: float = 0.0
    dth1: float = 0.0
    dth3: float = 0.0
    # practical variant: True while a limit holds the integral of (7) or the adaptation laws
    freeze_int: bool = False
    freeze_adapt: bool = False
    #: not a field: [dw1, dw3] in one array (dw1, dw3 are views of it) where evaluate sets it, else
    #: None and advance adds them apart
    dw = None


class Gndsc:
    """Global neural DSC for one parameter set.

    The controller state is one flat vector (so an FMU can save and restore it in one copy):
    ``[h_r, hdot_r, hddot_r, int_e_h, x2d, x3d, Wg1_hat, Wg3_hat, vartheta1, vartheta3, w1..., w3...]``
    where w1, w3 are the NN weights of steps 1 and 3 (omega_f1, omega_f3 for the indirect design,
    omega_1, omega_3 for the direct one).
    """

    R, IH, X2D, X3D, WG1, WG3, TH1, TH3, W = slice(0, 3), 3, 4, 5, 6, 7, 8, 9, 10

    def __init__(self, params: GndscParams, plant: Optional[PlantParams] = None,
                 switch: Callable[[float], float] = None):
        params = params.resolved()  # variant 1: the practical set in effect (variant 0: unchanged)
        self.p = self.opt = params
        o = self.opt
        self.practical = bool(o.bl_tau > 0.0 or o.bl_tau1 > 0.0 or o.gamma_d_max > 0.0
                              or o.x2c_band_lo < o.x2c_band_hi or o.x3c_max > 0.0 or o.de_limits
                              or o.alpha_max > 0.0)
        self.plant = plant or PlantParams()
        self._default_B = switch_function(params.r_i1, params.r_i2, params.spread, params.b_order)
        self.B = switch or self._default_B
        pp = self.plant
        if params.design == INDIRECT:
            self.nn1 = RbfGrid([params.ind_N1], params.rbf_width, params.rbf_prefactor)
            self.nn3 = RbfGrid([params.ind_N3_x1, params.ind_N3_x2, params.ind_N3_x3],
                               params.rbf_width, params.rbf_prefactor)
            self.k = (params.ind_k1, params.ind_k2, params.ind_k3)
        else:
            self.nn1 = RbfGrid([params.dir_N1_x1, params.dir_N1_xdot1d], params.rbf_width, params.rbf_prefactor)
            self.nn3 = RbfGrid([params.dir_N3_x1, params.dir_N3_x2, params.dir_N3_x3, params.dir_N3_xdot3d],
                               params.rbf_width, params.rbf_prefactor)
            self.k = (params.dir_k1, params.dir_k2, params.dir_k3)
        self.size = self.W + self.nn1.size + self.nn3.size
        # Remark 2: nominal Wg1 = CL_a/m, Wg3 = cbar*CM_de/Iyy (negative); projection windows
        self.Wg1_nom = pp.CL_a / pp.m
        self.Wg3_nom = pp.cbar * pp.CM_de / pp.Iyy
        self.Wg1_bounds = tuple(sorted((params.Wg_lo * self.Wg1_nom, params.Wg_hi * self.Wg1_nom)))
        self.Wg3_bounds = tuple(sorted((params.Wg_lo * self.Wg3_nom, params.Wg_hi * self.Wg3_nom)))
        self._constants()
        self._stacked()

    def _constants(self):
        """Factors of :meth:`evaluate` that depend only on the parameters, each computed by the same
        operations as in the methods it comes from (so the laws round exactly as they do)."""
        p, pp = self.p, self.plant
        P = p.Phi_bound
        b = (pp.b1, pp.b2, pp.b3, pp.b4, pp.b5, pp.b6, pp.b7, pp.b8)
        self._c = dict(
            half_rho0=0.5 * pp.rho0, h0_ref=pp.h0_ref, hs=pp.hs, S=pp.S, m=pp.m, g=pp.g, cbar=pp.cbar,
            Iyy=pp.Iyy, abs_zT=abs(pp.zT), abs_CL_0=abs(pp.CL_0), abs_CL_a=abs(pp.CL_a),
            abs_CM_a2=abs(pp.CM_a2), abs_CM_a=abs(pp.CM_a), abs_CM_0=abs(pp.CM_0),
            tb3=abs(b[0]) * P + abs(b[1]), tb2=abs(b[2]) * P + abs(b[3]),
            tb1=abs(b[4]) * P + abs(b[5]), tb0=abs(b[6]) * P + abs(b[7]),
            margin=p.fU_margin, neg_kh=-p.kh, kh=p.kh, neg_ki=-p.ki, ki=p.ki,
            win=tuple((lo + hi, hi - lo) for lo, hi in ((p.x1_lo, p.x1_hi), (p.x2_lo, p.x2_hi),
                                                        (p.x3_lo, p.x3_hi), (p.xdot1d_lo, p.xdot1d_hi),
                                                        (p.xdot3d_lo, p.xdot3d_hi))),
        )
        self._hold = {}  # h -> (prefilter.held(...), exp(-h/alpha2), exp(-h/alpha3), h as a 0-d array, the
        # same as one array for _arrays.c: held_flat, then the two exponentials)

    def _stacked(self):
        """What :meth:`evaluate` needs to treat both networks as one array: theta = [theta1, theta3]
        from one RBF pass (the direct design's xbar_3d comes later), and per element the factors of
        the adaptation laws, dw = g * (theta * coef + d * w). These are the laws' own products:
        ``Gamma (theta (x~ m) - delta w)`` with d = -delta (a - b is a + (-b) exactly), and for the
        direct step 3 ``-Gamma (theta (m x~) + delta w)``."""
        p, n1 = self.p, self.nn1.size
        self._cv = tuple(self._c[k] for k in (
            "half_rho0", "h0_ref", "hs", "S", "m", "g", "cbar", "Iyy", "abs_zT", "abs_CL_0", "abs_CL_a",
            "abs_CM_a2", "abs_CM_a", "abs_CM_0", "tb3", "tb2", "tb1", "tb0", "margin", "neg_kh", "kh", "neg_ki",
            "ki", "win"))  # the constants of evaluate, unpacked at once
        if p.design == INDIRECT:
            self._rbf = RbfStack([self.nn1, self.nn3], [[0], [0, 1, 2]], 3)
            g = (p.ind_Gamma_f, p.ind_Gamma_f)
            d = (-p.ind_delta_f, -p.ind_delta_f)
        else:
            self._rbf = RbfStack([self.nn1, self.nn3], [[0, 1], [0, 2, 3, 4]], 4)
            g = (p.dir_Gamma, -p.dir_Gamma)
            d = (-p.dir_delta_f, p.dir_delta_f)
        n = self.size - self.W
        self._dw_g = np.concatenate([np.full(n1, g[0]), np.full(n - n1, g[1])])
        self._dw_d = np.concatenate([np.full(n1, d[0]), np.full(n - n1, d[1])])
        self._dw_coef = np.empty(n)
        self._dw_coef1, self._dw_coef3 = self._dw_coef[:n1], self._dw_coef[n1:]
        # the indirect laws of evaluate in C (the paper's design, the default switching function)
        self._law = None
        if (p.design == INDIRECT and ARRAYS is not None and hasattr(ARRAYS, "indirect_law")
                and self.B is self._default_B and not self._rbf._scaled and numpy_blas() is not None):
            r1, r2 = p.r_i1, p.r_i2
            law = dict(self._c)  # evaluate's constants (_constants), then the laws' parameters
            (law["w1s"], law["w1d"]), (law["w2s"], law["w2d"]), (law["w3s"], law["w3d"]) = law["win"][:3]
            law.update(k1=p.ind_k1, k2=p.ind_k2, k3=p.ind_k3, w1=p.w1, w3=p.w3, gamma_g=p.ind_gamma_g,
                       delta_g=p.ind_delta_g, alpha2=p.alpha2, alpha3=p.alpha3, switching=float(bool(p.switching)),
                       r1=r1, r2=r2, r1s=r1 * r1, r2s=r2 * r2, spread=p.spread, b=p.b_order)
            (law["Wg1_lo"], law["Wg1_hi"]), (law["Wg3_lo"], law["Wg3_hi"]) = self.Wg1_bounds, self.Wg3_bounds
            where, c, nk = self._rbf._pass[True]
            d, theta = np.empty(len(where)), np.empty(n)  # scratch of every evaluation (see _evaluate_compiled)
            self._law = (ARRAYS.indirect_law(np.array([float(law[k]) for k in LAW_CONSTANTS]), where, c, nk,
                                             self._rbf._early_idx_t, n1, self._dw_d, self._dw_g, d, theta,
                                             *numpy_blas()), d)

    def _dw(self, w: np.ndarray, theta: np.ndarray, coef1: float, coef3: float) -> np.ndarray:
        if ARRAYS is not None:  # the statements below, element by element in C
            dw = np.empty(len(theta))
            ARRAYS.rates(dw, theta, w, self._dw_d, self._dw_g, self.nn1.size, coef1, coef3)
            return dw
        self._dw_coef1.fill(coef1)
        self._dw_coef3.fill(coef3)
        dw = theta * self._dw_coef
        dw += self._dw_d * w
        dw *= self._dw_g
        return dw

    # ---- pieces -------------------------------------------------------------------------------
    def qbar(self, V: float, h: float) -> float:
        pp = self.plant
        return 0.5 * pp.rho0 * math.exp(-(h - pp.h0_ref) / pp.hs) * V * V

    def f1U(self, V: float, qbar: float, gamma: float) -> float:
        """Bound of |f1| (Assumption 3) from the nominal model: f1 = (L0 - L_a*gamma)/(mV) - g cos(gamma)/V,
        plus the neglected T sin(alpha)/(mV), times the margin."""
        pp = self.plant
        lift = qbar * pp.S * (abs(pp.CL_0) + abs(pp.CL_a) * abs(gamma))
        return self.p.fU_margin * (lift / (pp.m * V) + pp.g / V)

    def thrust_bound(self, alpha: float) -> float:
        pp, P = self.plant, self.p.Phi_bound
        a = abs(alpha)
        b = (pp.b1, pp.b2, pp.b3, pp.b4, pp.b5, pp.b6, pp.b7, pp.b8)
        return ((abs(b[0]) * P + abs(b[1])) * a ** 3 + (abs(b[2]) * P + abs(b[3])) * a ** 2
                + (abs(b[4]) * P + abs(b[5])) * a + (abs(b[6]) * P + abs(b[7])))

    def f3U(self, qbar: float, alpha: float) -> float:
        """Bound of |f3| = |MT + M0(alpha)|/Iyy from the nominal model, times the margin."""
        pp = self.plant
        a = abs(alpha)
        m0 = qbar * pp.S * pp.cbar * (abs(pp.CM_a2) * a * a + abs(pp.CM_a) * a + abs(pp.CM_0))
        return self.p.fU_margin * (abs(pp.zT) * self.thrust_bound(alpha) + m0) / pp.Iyy

    def m(self, *xbar: float) -> float:
        """Switching signal: product of B over the normalized NN inputs (17); 1 without switching."""
        if not self.p.switching:
            return 1.0
        out = 1.0
        for x in xbar:
            out *= self.B(x)
        return out

    # ---- state ----------------------------------------------------------------------------------
    def start(self, y: Measurement) -> np.ndarray:
        """Initial state: prefilter at the measured altitude, weights at 0, Wg at their nominal
        values, vartheta(0) = 0, and the DSC filters x2d(0) = x2c(0), x3d(0) = x3c(0)."""
        s = np.zeros(self.size)
        s[self.R] = (y.h, 0.0, 0.0)
        s[self.WG1] = self.Wg1_nom
        s[self.WG3] = self.Wg3_nom
        s[self.X2D] = self.evaluate(s, y).x2c
        s[self.X3D] = self.evaluate(s, y).x3c
        return s

    def evaluate(self, s: np.ndarray, y: Measurement) -> Evaluation:
        if self.practical:
            return self._evaluate_practical(s, y)
        if self._law is not None and ARRAYS is not None:
            ev = self._evaluate_compiled(s, y)
            if ev is not None:
                return ev
        # The laws below are those of f1U, f3U, thrust_bound, qbar, m and normalize, inlined with the
        # parameter-only factors precomputed (_constants): the same operations in the same order.
        p = self.p
        (half_rho0, h0_ref, hs, S, m_, g_, cbar, Iyy, abs_zT, abs_CL_0, abs_CL_a, abs_CM_a2, abs_CM_a, abs_CM_0,
         tb3, tb2, tb1, tb0, margin, neg_kh, kh, neg_ki, ki, win) = self._cv
        k1, k2, k3 = self.k
        h_r, hdot_r, hddot_r, int_e_h, x2d, x3d, Wg1, Wg3, th1_hat, th3_hat = s[:self.W].tolist()
        V, h = y.V, y.h
        qbar = half_rho0 * math.exp(-(h - h0_ref) / hs) * V * V
        qS = qbar * S
        # FPA command (7) and its derivative (10)
        e_h = h - h_r
        gamma_d = (neg_kh * e_h - ki * int_e_h + hdot_r) / V
        gammadot_d = (neg_ki * e_h - kh * (V * math.sin(y.gamma) - hdot_r) + hddot_r) / V
        x1, x2, x3 = y.gamma, y.theta, y.q
        (w1s, w1d), (w2s, w2d), (w3s, w3d), (w4s, w4d), (w5s, w5d) = win
        xb1 = (2.0 * x1 - w1s) / w1d
        xb2 = (2.0 * x2 - w2s) / w2d
        xb3 = (2.0 * x3 - w3s) / w3d
        x1t = x1 - gamma_d
        n1 = self.nn1.size
        w1 = s[self.W:self.W + n1]
        w3 = s[self.W + n1:]
        alpha = x2 - x1
        # bounds f1U (Assumption 3) and f3U
        f1U = margin * (qS * (abs_CL_0 + abs_CL_a * abs(x1)) / (m_ * V) + g_ / V)
        a = abs(alpha)
        tb = tb3 * a ** 3 + tb2 * a ** 2 + tb1 * a + tb0
        m0 = qS * cbar * (abs_CM_a2 * a * a + abs_CM_a * a + abs_CM_0)
        f3U = margin * (abs_zT * tb + m0) / Iyy
        B = self.B if p.switching else None
        tanh = math.tanh

        if p.design == INDIRECT:
            # Step 1: (23)-(25), adaptation (28)-(29)
            B1 = B(xb1) if B else 1.0  # B(xb1) of m1 and m3, evaluated once
            m1 = 1.0 * B1 if B else 1.0
            theta = self._rbf.early((xb1, xb2, xb3))
            th1, th3 = theta[:n1], theta[n1:]
            u1N = float(w1.dot(th1))
            u1r = f1U * tanh(x1t * f1U / p.w1)
            theta_g1 = qS / V
            g1_hat = Wg1 * theta_g1
            x2c = (-k1 * x1t + gammadot_d - m1 * u1N - (1.0 - m1) * u1r) / g1_hat
            dWg1 = p.ind_gamma_g * (theta_g1 * x1t * x2c - p.ind_delta_g * Wg1)
            # Step 2: (31)
            xdot2d = (x2c - x2d) / p.alpha2
            x2t = x2 - x2d
            x3c = -k2 * x2t + xdot2d
            # Step 3: (36)-(38), adaptation (40)-(41)
            xdot3d = (x3c - x3d) / p.alpha3
            x3t = x3 - x3d
            m3 = 1.0 * B1 * B(xb2) * B(xb3) if B else 1.0
            u3N = float(w3.dot(th3))
            u3r = f3U * tanh(x3t * f3U / p.w3)
            theta_g3 = qS
            g3_hat = Wg3 * theta_g3
            u = (-k3 * x3t + xdot3d - m3 * u3N - (1.0 - m3) * u3r) / g3_hat
            # (28), (40): p.ind_Gamma_f * (th_i * (x_it * m_i) - p.ind_delta_f * w_i), both at once
            dw = self._dw(s[self.W:], theta, x1t * m1, x3t * m3)
            dWg3 = p.ind_gamma_g * (theta_g3 * x3t * u - p.ind_delta_g * Wg3)
            dth1 = dth3 = 0.0
        else:
            # Step 1: (59)-(61), adaptation (64)-(65)
            xb1d = (2.0 * gammadot_d - w4s) / w4d
            B1 = B(xb1) if B else 1.0  # B(xb1) of m1 and m3, evaluated once
            m1 = 1.0 * B1 * B(xb1d) if B else 1.0
            theta = self._rbf.early((xb1, xb1d, xb2, xb3))  # theta3 still without xbar_3d
            th1 = theta[:n1]
            u1N = float(w1.dot(th1))
            H1 = f1U + abs(gammadot_d)
            chi1 = H1 * x1t
            t1 = tanh(chi1 / p.w1)
            u1r = th1_hat * H1 * t1
            x2c = -k1 * x1t - m1 * u1N - (1.0 - m1) * u1r
            dth1 = p.dir_rho * ((1.0 - m1) * chi1 * t1 - p.dir_delta * th1_hat)
            # Step 2: (69)
            xdot2d = (x2c - x2d) / p.alpha2
            x2t = x2 - x2d
            x3c = -k2 * x2t + xdot2d - x1t
            # Step 3: (77)-(79), adaptation (80)-(81)
            xdot3d = (x3c - x3d) / p.alpha3
            x3t = x3 - x3d
            xb3d = (2.0 * xdot3d - w5s) / w5d
            m3 = 1.0 * B1 * B(xb2) * B(xb3) * B(xb3d) if B else 1.0
            th3 = self._rbf.late(theta, (xb3d,))[n1:]
            u3N = float(w3.dot(th3))
            H3 = f3U + abs(xdot3d)
            chi3 = H3 * x3t
            t3 = tanh(chi3 / p.w3)
            u3r = th3_hat * H3 * t3
            u = k3 * x3t + x2t - m3 * u3N + (1.0 - m3) * u3r
            # (64), (80): p.dir_Gamma * (th1 * (m1 * x1t) - p.dir_delta_f * w1) and
            # -p.dir_Gamma * (th3 * (m3 * x3t) + p.dir_delta_f * w3), both at once
            dw = self._dw(s[self.W:], theta, m1 * x1t, m3 * x3t)
            dth3 = p.dir_rho * ((1.0 - m3) * chi3 * t3 - p.dir_delta * th3_hat)
            dWg1 = dWg3 = 0.0

        ev = Evaluation(u, h_r, e_h, gamma_d, gammadot_d, x1t, x2c, x2t, x3c, x3t, xdot2d, xdot3d,
                        m1, m3, u1N, u3N, u1r, u3r, dw[:n1], dw[n1:], dWg1, dWg3, dth1, dth3)
        ev.dw = dw
        return ev

    def _evaluate_compiled(self, s: np.ndarray, y: Measurement) -> Optional[Evaluation]:
        """The indirect design of :meth:`evaluate` in C (``_arrays.c``: the same operations in the
        same order, numpy's BLAS for the dot products) around numpy's exp: the same bits. None where
        the Python code would raise or meet a value that is not finite: it runs then. ``d`` is
        scratch, rewritten by every call."""
        law, d = self._law
        if not ARRAYS.indirect_pre(law, s, (y.V, y.h, y.gamma, y.theta, y.q)):
            return None
        np.exp(d, out=d)  # the early RBF factors (RbfStack.early: exp of the exponents, then products)
        dw = np.empty(self.size - self.W)
        r = ARRAYS.indirect_post(law, s, dw)
        if r is None:
            return None
        n1 = self.nn1.size
        ev = Evaluation(*r[:18], dw[:n1], dw[n1:], r[18], r[19])
        ev.dw = dw
        return ev

    def _evaluate_practical(self, s: np.ndarray, y: Measurement) -> Evaluation:
        """The laws of :meth:`evaluate` with the options beyond the paper. Each change is
        marked BEYOND THE PAPER; with every option off the result equals :meth:`evaluate`'s.

        * boundary layer (robust terms): ``tanh(x~ f_U / w)`` becomes ``tanh(x~ / (f_U bl_tau))`` when
          that is wider, i.e. ``w_eff = max(w, f_U^2 bl_tau)``: inside the layer the robust term is a
          linear gain ``1/bl_tau`` instead of a near-sign function (sliding-mode boundary layer,
          Slotine & Li, Applied Nonlinear Control, 1991, ch. 7); ``bl_tau1 > 0`` gives the step-1 term
          its own layer (the flight-path loop wide, the pitch-rate loop stiff);
        * ``gamma_d = gamma_max tanh(gamma_d,raw / gamma_max)`` and its derivative by the chain rule;
          the integral of (7) holds while ``|gamma_d,raw| > gamma_max`` (conditional integration);
        * alpha protection ``x3c <= k_alpha (alpha_max - alpha)``: the pitch-rate command cannot raise
          alpha past ``alpha_max`` (angle-of-attack envelope protection; e.g. Stevens, Lewis, Johnson,
          Aircraft Control and Simulation, 3rd ed., Wiley 2016);
        * ``x2c`` clipped to ``x1 + [x2c_band_lo, x2c_band_hi]`` and ``|x3c| <= x3c_max``: saturated
          virtual controls ahead of the DSC filters (command filtering: Farrell, Polycarpou, Sharma,
          Dong, IEEE TAC 54(6), 2009; saturated DSC: Swaroop, Hedrick, Yip, Gerdes, IEEE TAC 45(10), 2000);
          with ``int_hold`` the integral of (7) holds while one of them changes its command
          (conditional integration over the whole cascade, Astrom & Hagglund 2006, ch. 3);
        * ``delta_e`` clipped to ``[de_min, de_max]``; while it is clipped the integral of (7), the NN
          weights and the ``Wg`` / ``vartheta`` estimates hold (anti-windup by conditional
          integration / stopped adaptation: Astrom & Hagglund, Advanced PID Control, 2006, ch. 3;
          Farrell et al. 2009).
        """
        p, c, o = self.p, self._c, self.opt
        k1, k2, k3 = self.k
        h_r, hdot_r, hddot_r, int_e_h, x2d, x3d, Wg1, Wg3, th1_hat, th3_hat = s[:self.W].tolist()
        V, h = y.V, y.h
        qbar = c["half_rho0"] * math.exp(-(h - c["h0_ref"]) / c["hs"]) * V * V
        qS = qbar * c["S"]
        e_h = h - h_r
        gamma_d = (c["neg_kh"] * e_h - c["ki"] * int_e_h + hdot_r) / V
        gammadot_d = (c["neg_ki"] * e_h - c["kh"] * (V * math.sin(y.gamma) - hdot_r) + hddot_r) / V
        freeze_int = False
        if o.gamma_d_max > 0.0:  # BEYOND THE PAPER: smooth cap of gamma_d
            gm = o.gamma_d_max
            tg = math.tanh(gamma_d / gm)
            freeze_int = abs(gamma_d) > gm
            gamma_d, gammadot_d = gm * tg, (1.0 - tg * tg) * gammadot_d
        x1, x2, x3 = y.gamma, y.theta, y.q
        (w1s, w1d), (w2s, w2d), (w3s, w3d), (w4s, w4d), (w5s, w5d) = c["win"]
        xb1 = (2.0 * x1 - w1s) / w1d
        xb2 = (2.0 * x2 - w2s) / w2d
        xb3 = (2.0 * x3 - w3s) / w3d
        x1t = x1 - gamma_d
        n1 = self.nn1.size
        w1 = s[self.W:self.W + n1]
        w3 = s[self.W + n1:]
        alpha = x2 - x1
        m_ = c["m"]
        f1U = c["margin"] * (qS * (c["abs_CL_0"] + c["abs_CL_a"] * abs(x1)) / (m_ * V) + c["g"] / V)
        a = abs(alpha)
        tb = c["tb3"] * a ** 3 + c["tb2"] * a ** 2 + c["tb1"] * a + c["tb0"]
        m0 = qS * c["cbar"] * (c["abs_CM_a2"] * a * a + c["abs_CM_a"] * a + c["abs_CM_0"])
        f3U = c["margin"] * (c["abs_zT"] * tb + m0) / c["Iyy"]
        B = self.B if p.switching else None
        tanh = math.tanh
        tau3 = o.bl_tau
        tau1 = o.bl_tau1 if o.bl_tau1 > 0.0 else tau3
        band = o.x2c_band_lo < o.x2c_band_hi

        def w_eff(w, f, tau):  # BEYOND THE PAPER: boundary layer of the robust terms
            return max(w, f * f * tau) if tau > 0.0 else w

        held = []  # a band or cap that changed its command (int_hold: the integral of (7) holds)

        def x2c_sat(x2c):  # BEYOND THE PAPER: band of the virtual control x2c
            if not band:
                return x2c
            out = min(max(x2c, x1 + o.x2c_band_lo), x1 + o.x2c_band_hi)
            if out != x2c:
                held.append(2)
            return out

        def x3c_sat(x3c):  # BEYOND THE PAPER: cap of the virtual control x3c, alpha protection
            raw = x3c
            if o.x3c_max > 0.0:
                x3c = min(max(x3c, -o.x3c_max), o.x3c_max)
            if o.alpha_max > 0.0:
                x3c = min(x3c, o.k_alpha * (o.alpha_max - alpha))
            if x3c != raw:
                held.append(3)
            return x3c

        if p.design == INDIRECT:
            m1 = 1.0 * B(xb1) if B else 1.0
            th1 = self.nn1([xb1])
            u1N = float(w1 @ th1)
            u1r = f1U * tanh(x1t * f1U / w_eff(p.w1, f1U, tau1))
            theta_g1 = qS / V
            g1_hat = Wg1 * theta_g1
            x2c = x2c_sat((-k1 * x1t + gammadot_d - m1 * u1N - (1.0 - m1) * u1r) / g1_hat)
            dw1 = p.ind_Gamma_f * (th1 * (x1t * m1) - p.ind_delta_f * w1)
            dWg1 = p.ind_gamma_g * (theta_g1 * x1t * x2c - p.ind_delta_g * Wg1)
            xdot2d = (x2c - x2d) / p.alpha2
            x2t = x2 - x2d
            x3c = x3c_sat(-k2 * x2t + xdot2d)
            xdot3d = (x3c - x3d) / p.alpha3
            x3t = x3 - x3d
            m3 = 1.0 * B(xb1) * B(xb2) * B(xb3) if B else 1.0
            th3 = self.nn3([xb1, xb2, xb3])
            u3N = float(w3 @ th3)
            u3r = f3U * tanh(x3t * f3U / w_eff(p.w3, f3U, tau3))
            theta_g3 = qS
            g3_hat = Wg3 * theta_g3
            u = (-k3 * x3t + xdot3d - m3 * u3N - (1.0 - m3) * u3r) / g3_hat
            dw3 = p.ind_Gamma_f * (th3 * (x3t * m3) - p.ind_delta_f * w3)
            dWg3 = p.ind_gamma_g * (theta_g3 * x3t * u - p.ind_delta_g * Wg3)
            dth1 = dth3 = 0.0
        else:
            xb1d = (2.0 * gammadot_d - w4s) / w4d
            m1 = 1.0 * B(xb1) * B(xb1d) if B else 1.0
            th1 = self.nn1([xb1, xb1d])
            u1N = float(w1 @ th1)
            H1 = f1U + abs(gammadot_d)
            chi1 = H1 * x1t
            t1 = tanh(chi1 / w_eff(p.w1, H1, tau1))
            u1r = th1_hat * H1 * t1
            x2c = x2c_sat(-k1 * x1t - m1 * u1N - (1.0 - m1) * u1r)
            dw1 = p.dir_Gamma * (th1 * (m1 * x1t) - p.dir_delta_f * w1)
            dth1 = p.dir_rho * ((1.0 - m1) * chi1 * t1 - p.dir_delta * th1_hat)
            xdot2d = (x2c - x2d) / p.alpha2
            x2t = x2 - x2d
            x3c = x3c_sat(-k2 * x2t + xdot2d - x1t)
            xdot3d = (x3c - x3d) / p.alpha3
            x3t = x3 - x3d
            xb3d = (2.0 * xdot3d - w5s) / w5d
            m3 = 1.0 * B(xb1) * B(xb2) * B(xb3) * B(xb3d) if B else 1.0
            th3 = self.nn3([xb1, xb2, xb3, xb3d])
            u3N = float(w3 @ th3)
            H3 = f3U + abs(xdot3d)
            chi3 = H3 * x3t
            t3 = tanh(chi3 / w_eff(p.w3, H3, tau3))
            u3r = th3_hat * H3 * t3
            u = k3 * x3t + x2t - m3 * u3N + (1.0 - m3) * u3r
            dw3 = -p.dir_Gamma * (th3 * (m3 * x3t) + p.dir_delta_f * w3)
            dth3 = p.dir_rho * ((1.0 - m3) * chi3 * t3 - p.dir_delta * th3_hat)
            dWg1 = dWg3 = 0.0

        freeze_adapt = False
        if o.de_limits:  # BEYOND THE PAPER: actuator limits inside the controller, with anti-windup
            freeze_adapt = not (o.de_min <= u <= o.de_max)
            u = min(max(u, o.de_min), o.de_max)
        if o.int_hold and held:  # BEYOND THE PAPER: the integral of (7) holds while a command is limited
            freeze_int = True
        return Evaluation(u, h_r, e_h, gamma_d, gammadot_d, x1t, x2c, x2t, x3c, x3t, xdot2d, xdot3d,
                          m1, m3, u1N, u3N, u1r, u3r, dw1, dw3, dWg1, dWg3, dth1, dth3,
                          freeze_int or freeze_adapt, freeze_adapt)

    def advance(self, s: np.ndarray, ev: Evaluation, y: Measurement, h: float) -> np.ndarray:
        """State after one sample time h with the measurement y held."""
        p = self.p
        hold = self._hold.get(h)
        if hold is None:
            # h also as a 0-d array: numpy multiplies by it as by the float, without converting a
            # Python scalar on every call (~0.5 us)
            zoh = prefilter.held(p.wn1, p.wn2, p.zeta, h)
            e2, e3 = math.exp(-h / p.alpha2), math.exp(-h / p.alpha3)
            flat = np.array([*prefilter.held_flat(p.wn1, p.wn2, p.zeta, h).tolist(), e2, e3])  # for _arrays.c
            hold = (zoh, e2, e3, np.array(h), flat)
            if len(self._hold) < 64:
                self._hold[h] = hold
        zoh, e2, e3, h_arr, flat = hold
        if (self._law is not None and ev.dw is not None and not (ev.freeze_int or ev.freeze_adapt)
                and ARRAYS is not None):  # the lines below for this case, in C (numpy's BLAS for Ad @ r)
            n = np.empty(len(s))
            ARRAYS.indirect_advance(self._law[0], n, s, ev.dw, h, y.h_cmd, flat, ev.e_h, ev.x2c, ev.x3c,
                                    ev.dWg1, ev.dWg3)
            return n
        _, _, _, int_e_h, x2d, x3d, Wg1, Wg3, th1_hat, th3_hat = s[:self.W].tolist()
        r0, r1, r2 = prefilter.held_step(zoh, s[self.R], y.h_cmd)
        if ev.freeze_int or ev.freeze_adapt:  # BEYOND THE PAPER: anti-windup of the practical variant
            n = s.copy()
            n[self.R] = (r0, r1, r2)
            return self._advance_frozen(n, s, ev, h, e2, e3)
        if p.design == INDIRECT:
            Wg1 = project(Wg1, ev.dWg1, h, *self.Wg1_bounds)
            Wg3 = project(Wg3, ev.dWg3, h, *self.Wg3_bounds)
        else:
            th1_hat = th1_hat + h * ev.dth1
            th3_hat = th3_hat + h * ev.dth3
        head = (r0, r1, r2, int_e_h + h * ev.e_h, ev.x2c + (x2d - ev.x2c) * e2,
                ev.x3c + (x3d - ev.x3c) * e3, Wg1, Wg3, th1_hat, th3_hat)
        if ev.dw is not None and ARRAYS is not None:  # the statements below, element by element in C
            n = np.empty(len(s))
            ARRAYS.euler(n, s, ev.dw, h, head)
            return n
        n = s.copy()
        n[:self.W] = head
        if ev.dw is not None:
            n[self.W:] += h_arr * ev.dw  # the sums of dw1 and dw3 apart, in one array
            return n
        n1 = self.nn1.size
        n[self.W:self.W + n1] += h * ev.dw1
        n[self.W + n1:] += h * ev.dw3
        return n

    def _advance_frozen(self, n, s, ev, h, e2, e3) -> np.ndarray:
        """:meth:`advance` while a limit is active: the DSC filters move; the integral of (7) holds
        (``freeze_int``) and so do the NN weights and the Wg / vartheta estimates (``freeze_adapt``)."""
        p = self.p
        _, _, _, int_e_h, x2d, x3d, Wg1, Wg3, th1_hat, th3_hat = s[:self.W].tolist()
        if not ev.freeze_int:
            int_e_h = int_e_h + h * ev.e_h
        if not ev.freeze_adapt:
            if p.design == INDIRECT:
                Wg1 = project(Wg1, ev.dWg1, h, *self.Wg1_bounds)
                Wg3 = project(Wg3, ev.dWg3, h, *self.Wg3_bounds)
            else:
                th1_hat = th1_hat + h * ev.dth1
                th3_hat = th3_hat + h * ev.dth3
            n1 = self.nn1.size
            n[self.W:self.W + n1] += h * ev.dw1
            n[self.W + n1:] += h * ev.dw3
        n[self.IH:self.W] = (int_e_h, ev.x2c + (x2d - ev.x2c) * e2, ev.x3c + (x3d - ev.x3c) * e3,
                             Wg1, Wg3, th1_hat, th3_hat)
        return n

    def norms(self, s: np.ndarray) -> Tuple[float, float]:
        if self._law is not None and ARRAYS is not None:  # the lines below in C, numpy's BLAS dot
            return ARRAYS.indirect_norms(self._law[0], s)
        # np.linalg.norm of a 1-D float array is sqrt(x.dot(x)): the same, without its dispatch
        n1 = self.nn1.size
        w1, w3 = s[self.W:self.W + n1], s[self.W + n1:]
        return math.sqrt(w1.dot(w1)), math.sqrt(w3.dot(w3))


def proj(p_hat: float, tau: float, lo: float, hi: float) -> float:
    """The projection operator of (16).

    Parameters
    ----------
    p_hat : float
        The estimate now.
    tau : float
        The unprojected adaptation rate.
    lo, hi : float
        The bounds of the estimate.

    Returns
    -------
    float
        ``tau`` inside ``(lo, hi)`` or where it points inwards at a bound, else 0.
    """
    if lo < p_hat < hi or (p_hat <= lo and tau >= 0.0) or (p_hat >= hi and tau <= 0.0):
        return tau
    return 0.0


def project(p_hat: float, tau: float, h: float, lo: float, hi: float) -> float:
    """One Euler step of ``p_hat' = Proj(tau)``, kept in ``[lo, hi]`` (the sampled form of (16)).

    Parameters
    ----------
    p_hat, tau, lo, hi : float
        As in :func:`proj`.
    h : float
        Step [s].

    Returns
    -------
    float
        The estimate after the step.
    """
    return min(max(p_hat + h * proj(p_hat, tau, lo, hi), lo), hi)


def param_names() -> list:
    return [f.name for f in fields(GndscParams)]
