"""Rigid longitudinal HFV plant: the curve-fit model printed by Xu, Yang and Pan (TNNLS 2015).

Plain maths, no FMI. Equations (1)-(5) of the paper, as fixed in ``docs/model.md``
(flat earth, thrust line through the centre of gravity for the force equations, ``T sin(alpha)``
kept in the flight-path equation)::

    Vdot     = (T cos(alpha) - D)/m - g sin(gamma)
    hdot     = V sin(gamma)
    gammadot = (L + T sin(alpha))/(m V) - g cos(gamma)/V
    alphadot = q - gammadot
    qdot     = Myy/Iyy

    T    = (b1 Phi + b2) alpha^3 + (b3 Phi + b4) alpha^2 + (b5 Phi + b6) alpha + (b7 Phi + b8)
    D    = qbar S (CD_a2 alpha^2 + CD_a alpha + CD_0)
    L    = qbar S (CL_0 + CL_a alpha)
    Myy  = zT T + qbar S cbar (CM_a2 alpha^2 + CM_a alpha + CM_0 + CM_de delta_e)
    qbar = rho V^2 / 2,   rho = rho0 exp(-(h - h0_ref)/hs)

The state is the tuple ``(V, h, alpha, gamma, q)`` in ft/s, ft, rad, rad, rad/s; the inputs are
``delta_e`` (rad) and ``Phi`` (1). Forces are per unit span (lbf/ft), moments in lbf ft/ft.

The derivative function is the hot path of every co-simulation step: it uses plain Python floats
and :mod:`math`, and reads the (perturbed) coefficients from a precomputed :class:`PlantCoeffs`
tuple, never from the dataclass fields.

References
----------
B. Xu, C. Yang, Y. Pan, "Global Neural Dynamic Surface Tracking Control of Strict-Feedback Systems
With Application to Hypersonic Flight Vehicle", IEEE TNNLS 26(10), 2015, Section II, eqs. (1)-(5).
J. T. Parker, A. Serrani, S. Yurkovich, M. A. Bolender, D. B. Doman, "Control-oriented modeling of
an air-breathing hypersonic vehicle", J. Guid. Control Dyn. 30(3), 2007.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence, Tuple, Union

State = Tuple[float, float, float, float, float]

#: Flight condition of the paper's simulations (Section VI): velocity [ft/s] and altitude [ft].
V_CRUISE = 7850.0
H_CRUISE = 86000.0


class PlantCoeffs(NamedTuple):
    """Effective (perturbed) constants of the plant, in the order the derivative function unpacks them.

    Built by :meth:`PlantParams.coefficients`; every aerodynamic and thrust coefficient here already
    includes its relative perturbation. Units as in :class:`PlantParams`.
    """

    m: float
    Iyy: float
    S: float
    cbar: float
    zT: float
    rho0: float
    h0_ref: float
    hs: float
    g: float
    CL_0: float
    CL_a: float
    CD_0: float
    CD_a: float
    CD_a2: float
    CM_0: float
    CM_a: float
    CM_a2: float
    CM_de: float
    b1: float
    b2: float
    b3: float
    b4: float
    b5: float
    b6: float
    b7: float
    b8: float


@dataclass(frozen=True)
class PlantParams:
    """Constants of the rigid HFV model (docs/model.md table) and relative model perturbations.

    Parameters
    ----------
    m : float
        Mass per unit span [slug/ft].
    Iyy : float
        Pitch moment of inertia per unit span [slug ft^2/ft].
    S : float
        Reference area per unit span [ft^2/ft].
    cbar : float
        Mean aerodynamic chord [ft].
    zT : float
        Thrust moment arm [ft].
    rho0 : float
        Air density at the reference altitude ``h0_ref`` [slug/ft^3].
    h0_ref : float
        Reference altitude of the density law [ft] (not the initial altitude).
    hs : float
        Density scale height [ft].
    g : float
        Gravitational acceleration [ft/s^2].
    CL_0, CL_a : float
        Lift coefficient fit: ``C_L = CL_0 + CL_a alpha`` [1, 1/rad].
    CD_0, CD_a, CD_a2 : float
        Drag coefficient fit: ``C_D = CD_a2 alpha^2 + CD_a alpha + CD_0`` [1, 1/rad, 1/rad^2].
    CM_0, CM_a, CM_a2, CM_de : float
        Pitch moment coefficient fit:
        ``C_M = CM_a2 alpha^2 + CM_a alpha + CM_0 + CM_de delta_e`` [1, 1/rad, 1/rad^2, 1/rad].
    b1, b2, b3, b4, b5, b6, b7, b8 : float
        Thrust fit coefficients [lbf/ft per rad^k, k = 3, 3, 2, 2, 1, 1, 0, 0].
    dCL, dCD, dCM, dCMde, dT : float
        Relative perturbations [1] (0 = nominal). ``dCL`` scales ``CL_0, CL_a``; ``dCD`` scales
        ``CD_0, CD_a, CD_a2``; ``dCM`` scales ``CM_0, CM_a, CM_a2``; ``dCMde`` scales ``CM_de``;
        ``dT`` scales ``b1 .. b8``. A coefficient ``c`` becomes ``c (1 + d)``.

    Notes
    -----
    The instance is frozen: use :func:`dataclasses.replace` for a variant. The effective
    coefficients are computed once per instance by :meth:`coefficients`.
    """

    m: float = 300.0
    Iyy: float = 5.0e5
    S: float = 17.0
    cbar: float = 17.0
    zT: float = 8.36
    rho0: float = 6.7429e-5
    h0_ref: float = 85000.0
    hs: float = 21358.8
    g: float = 32.174
    CL_0: float = -1.8714e-2
    CL_a: float = 4.6773
    CD_0: float = 1.0131e-2
    CD_a: float = -4.5315e-2
    CD_a2: float = 5.8224
    CM_0: float = 0.18979
    CM_a: float = 2.1335
    CM_a2: float = 6.2926
    CM_de: float = -1.2897
    b1: float = -3.7693e5
    b2: float = -3.7225e4
    b3: float = 2.6814e4
    b4: float = -1.7277e4
    b5: float = 3.5542e4
    b6: float = -2.4216e3
    b7: float = 6.3785e3
    b8: float = -1.0090e2
    dCL: float = 0.0
    dCD: float = 0.0
    dCM: float = 0.0
    dCMde: float = 0.0
    dT: float = 0.0

    def __post_init__(self):
        kL, kD, kM, kMde, kT = (1.0 + self.dCL, 1.0 + self.dCD, 1.0 + self.dCM,
                                1.0 + self.dCMde, 1.0 + self.dT)
        c = (
            float(self.m), float(self.Iyy), float(self.S), float(self.cbar), float(self.zT),
            float(self.rho0), float(self.h0_ref), float(self.hs), float(self.g),
            self.CL_0 * kL, self.CL_a * kL,
            self.CD_0 * kD, self.CD_a * kD, self.CD_a2 * kD,
            self.CM_0 * kM, self.CM_a * kM, self.CM_a2 * kM,
            self.CM_de * kMde,
            self.b1 * kT, self.b2 * kT, self.b3 * kT, self.b4 * kT,
            self.b5 * kT, self.b6 * kT, self.b7 * kT, self.b8 * kT,
        )
        # Derived data, not a dataclass field: kept out of repr, eq and replace().
        object.__setattr__(self, "_coeffs", PlantCoeffs(*(float(x) for x in c)))

    def coefficients(self) -> PlantCoeffs:
        """Effective (perturbed) constants, computed once when the instance was made.

        Returns
        -------
        PlantCoeffs
            All constants with the relative perturbations applied.
        """
        return self._coeffs


Params = Union[PlantParams, PlantCoeffs]

NOMINAL = PlantParams()


def _coeffs(p: Params) -> PlantCoeffs:
    return p if isinstance(p, PlantCoeffs) else p.coefficients()


def forces(V: float, h: float, alpha: float, delta_e: float, Phi: float,
           p: Params = NOMINAL) -> Tuple[float, float, float, float, float]:
    """Thrust, drag, lift, pitch moment and dynamic pressure.

    Parameters
    ----------
    V : float
        Velocity [ft/s].
    h : float
        Altitude [ft].
    alpha : float
        Angle of attack [rad].
    delta_e : float
        Elevator deflection [rad].
    Phi : float
        Fuel equivalence ratio [1].
    p : PlantParams or PlantCoeffs
        Plant constants (perturbations included).

    Returns
    -------
    T : float
        Thrust [lbf/ft].
    D : float
        Drag [lbf/ft].
    L : float
        Lift [lbf/ft].
    Myy : float
        Pitch moment about the centre of gravity [lbf ft/ft].
    qbar : float
        Dynamic pressure ``rho V^2/2`` [lbf/ft^2].
    """
    c = _coeffs(p)
    qbar, D, L, a2, qSc, M0 = state_forces(V, h, alpha, c)
    T, Myy = input_forces(alpha, a2, qSc, M0, delta_e, Phi, c)
    return T, D, L, Myy, qbar


def state_forces(V: float, h: float, alpha: float, c: PlantCoeffs):
    """The part of :func:`forces` that depends on the state only.

    Returns
    -------
    tuple of floats
        ``(qbar, D, L, a2, qSc, M0)``: dynamic pressure, drag, lift, ``alpha^2``, ``qbar S cbar``
        and the moment coefficient without the elevator term, ``CM_a2 alpha^2 + CM_a alpha + CM_0``
        (the sum :func:`input_forces` adds ``CM_de delta_e`` to, in the order of :func:`forces`).
    """
    (m, Iyy, S, cbar, zT, rho0, h0r, hs, g, CL_0, CL_a, CD_0, CD_a, CD_a2,
     CM_0, CM_a, CM_a2, CM_de, b1, b2, b3, b4, b5, b6, b7, b8) = c
    qbar = 0.5 * rho0 * math.exp(-(h - h0r) / hs) * V * V
    qS = qbar * S
    a2 = alpha * alpha
    D = qS * (CD_a2 * a2 + CD_a * alpha + CD_0)
    L = qS * (CL_0 + CL_a * alpha)
    return qbar, D, L, a2, qS * cbar, CM_a2 * a2 + CM_a * alpha + CM_0


def input_forces(alpha: float, a2: float, qSc: float, M0: float, delta_e: float, Phi: float,
                 c: PlantCoeffs) -> Tuple[float, float]:
    """Thrust and pitch moment from the state part of :func:`state_forces` and the inputs."""
    T = ((c.b1 * Phi + c.b2) * a2 * alpha + (c.b3 * Phi + c.b4) * a2
         + (c.b5 * Phi + c.b6) * alpha + (c.b7 * Phi + c.b8))
    return T, c.zT * T + qSc * (M0 + c.CM_de * delta_e)


#: The plant's outputs, in the order :func:`outputs` returns them (and the FMU declares them).
OUTPUTS = ("V", "h", "alpha", "gamma", "theta", "q", "T", "D", "L", "Myy", "qbar")


def outputs(V: float, h: float, alpha: float, gamma: float, q: float, delta_e: float, Phi: float,
            c: PlantCoeffs) -> Tuple[float, ...]:
    """The outputs :data:`OUTPUTS` at a state and the inputs: the state, ``theta = alpha + gamma``
    and the :func:`forces` ``T, D, L, Myy, qbar``. Computed in the compiled :data:`OUTPUTS_KERNEL`
    where it is built (the same operations, the same bits), else :func:`forces`; raises as
    :func:`state_forces` does (``OverflowError`` where the density law's exp overflows)."""
    if OUTPUTS_KERNEL is not None:
        y = OUTPUTS_KERNEL(V, h, alpha, gamma, q, delta_e, Phi, c)
        if y is not None:
            return y
    T, D, L, Myy, qbar = forces(V, h, alpha, delta_e, Phi, c)
    return (V, h, alpha, gamma, alpha + gamma, q, T, D, L, Myy, qbar)


def derivatives(state: Sequence[float], delta_e: float, Phi: float,
                p: Params = NOMINAL) -> State:
    """Right-hand side of equations (1)-(5).

    Parameters
    ----------
    state : sequence of 5 floats
        ``(V, h, alpha, gamma, q)``: velocity [ft/s], altitude [ft], angle of attack [rad],
        flight-path angle [rad], pitch rate [rad/s].
    delta_e : float
        Elevator deflection [rad].
    Phi : float
        Fuel equivalence ratio [1].
    p : PlantParams or PlantCoeffs
        Plant constants (perturbations included).

    Returns
    -------
    tuple of 5 floats
        ``(Vdot, hdot, alphadot, gammadot, qdot)`` in ft/s^2, ft/s, rad/s, rad/s, rad/s^2.
    """
    V, h, alpha, gamma, q = state
    c = _coeffs(p)
    m, Iyy, g = c.m, c.Iyy, c.g
    T, D, L, Myy, _ = forces(V, h, alpha, delta_e, Phi, c)
    sa, ca = math.sin(alpha), math.cos(alpha)
    sg, cg = math.sin(gamma), math.cos(gamma)
    Vdot = (T * ca - D) / m - g * sg
    hdot = V * sg
    gammadot = (L + T * sa) / (m * V) - g * cg / V
    return (Vdot, hdot, q - gammadot, gammadot, Myy / Iyy)


def rk4_step(state: Sequence[float], delta_e: float, Phi: float, dt: float,
             p: Params = NOMINAL) -> State:
    """One classical fourth-order Runge-Kutta step with the inputs held.

    Parameters
    ----------
    state : sequence of 5 floats
        ``(V, h, alpha, gamma, q)`` at the start of the step [ft/s, ft, rad, rad, rad/s].
    delta_e : float
        Elevator deflection held over the step [rad].
    Phi : float
        Fuel equivalence ratio held over the step [1].
    dt : float
        Step length [s].
    p : PlantParams or PlantCoeffs
        Plant constants.

    Returns
    -------
    tuple of 5 floats
        State after ``dt`` seconds.
    """
    c = _coeffs(p)
    x0, x1, x2, x3, x4 = state
    h2 = 0.5 * dt
    k1 = derivatives((x0, x1, x2, x3, x4), delta_e, Phi, c)
    k2 = derivatives((x0 + h2 * k1[0], x1 + h2 * k1[1], x2 + h2 * k1[2], x3 + h2 * k1[3],
                      x4 + h2 * k1[4]), delta_e, Phi, c)
    k3 = derivatives((x0 + h2 * k2[0], x1 + h2 * k2[1], x2 + h2 * k2[2], x3 + h2 * k2[3],
                      x4 + h2 * k2[4]), delta_e, Phi, c)
    k4 = derivatives((x0 + dt * k3[0], x1 + dt * k3[1], x2 + dt * k3[2], x3 + dt * k3[3],
                      x4 + dt * k3[4]), delta_e, Phi, c)
    s = dt / 6.0
    return (x0 + s * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            x1 + s * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            x2 + s * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            x3 + s * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            x4 + s * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]))


def substeps(H: float, dt_max: float) -> int:
    """Number of equal RK4 substeps used by :func:`integrate`: ``ceil(H/dt_max - 1e-9)``, at least 1.

    Parameters
    ----------
    H : float
        Horizon [s], > 0.
    dt_max : float
        Largest admissible substep [s], > 0.

    Returns
    -------
    int
        ``n`` such that ``H/n <= dt_max`` (up to a relative 1e-9 slack that keeps ``H = k dt_max``
        from taking ``k + 1`` substeps because of rounding).
    """
    return max(1, math.ceil(H / dt_max - 1e-9))


def integrate(state: Sequence[float], delta_e: float, Phi: float, H: float, dt_max: float,
              p: Params = NOMINAL) -> State:
    """Integrate over a horizon ``H`` with the inputs held (zero-order hold).

    Takes ``n = substeps(H, dt_max)`` classical RK4 steps of exactly ``H/n``, so the result is the
    state at ``t + H`` (no partial last step, no accumulated time). The steps run in the compiled
    :data:`KERNEL` where it is built, with the same result to the bit, else in Python.

    Parameters
    ----------
    state : sequence of 5 floats
        ``(V, h, alpha, gamma, q)`` at ``t`` [ft/s, ft, rad, rad, rad/s].
    delta_e : float
        Elevator deflection held over the horizon [rad].
    Phi : float
        Fuel equivalence ratio held over the horizon [1].
    H : float
        Horizon [s], > 0.
    dt_max : float
        Largest RK4 substep [s], > 0.
    p : PlantParams or PlantCoeffs
        Plant constants.

    Returns
    -------
    tuple of 5 floats
        State at ``t + H``.
    """
    c = _coeffs(p)
    n = substeps(H, dt_max)
    dt = H / n
    if KERNEL is not None and len(state) == 5:
        x = KERNEL(*state, delta_e, Phi, dt, n, c)
        if x is not None:
            return x
    x0, x1, x2, x3, x4 = (float(v) for v in state)
    return _rk4_steps(x0, x1, x2, x3, x4, delta_e, Phi, dt, n, c)


def _rk4_steps(x0: float, x1: float, x2: float, x3: float, x4: float, delta_e: float, Phi: float,
               dt: float, n: int, c: PlantCoeffs) -> State:
    """``n`` calls of :func:`rk4_step` with :func:`derivatives` inlined: the same operations in the
    same order (so the same rounding), without the per-stage calls, tuples and coefficient unpacking.
    Only the factors that are constant over the horizon are hoisted, each computed as before."""
    (m, Iyy, S, cbar, zT, rho0, h0r, hs, g, CL_0, CL_a, CD_0, CD_a, CD_a2,
     CM_0, CM_a, CM_a2, CM_de, b1, b2, b3, b4, b5, b6, b7, b8) = c
    exp, sin, cos = math.exp, math.sin, math.cos
    half_rho0 = 0.5 * rho0
    tp1, tp2, tp3, tp4 = b1 * Phi + b2, b3 * Phi + b4, b5 * Phi + b6, b7 * Phi + b8
    m_de = CM_de * delta_e
    h2 = 0.5 * dt
    s6 = dt / 6.0

    def f(V, h, alpha, gamma, q):
        qS = half_rho0 * exp(-(h - h0r) / hs) * V * V * S
        a2 = alpha * alpha
        T = tp1 * a2 * alpha + tp2 * a2 + tp3 * alpha + tp4
        L = qS * (CL_0 + CL_a * alpha)
        sa, ca = sin(alpha), cos(alpha)
        sg = sin(gamma)
        gd = (L + T * sa) / (m * V) - g * cos(gamma) / V
        return ((T * ca - qS * (CD_a2 * a2 + CD_a * alpha + CD_0)) / m - g * sg, V * sg, q - gd, gd,
                (zT * T + qS * cbar * (CM_a2 * a2 + CM_a * alpha + CM_0 + m_de)) / Iyy)

    for _ in range(n):
        k10, k11, k12, k13, k14 = f(x0, x1, x2, x3, x4)
        k20, k21, k22, k23, k24 = f(x0 + h2 * k10, x1 + h2 * k11, x2 + h2 * k12, x3 + h2 * k13, x4 + h2 * k14)
        k30, k31, k32, k33, k34 = f(x0 + h2 * k20, x1 + h2 * k21, x2 + h2 * k22, x3 + h2 * k23, x4 + h2 * k24)
        k40, k41, k42, k43, k44 = f(x0 + dt * k30, x1 + dt * k31, x2 + dt * k32, x3 + dt * k33, x4 + dt * k34)
        x0, x1, x2, x3, x4 = (x0 + s6 * (k10 + 2.0 * (k20 + k30) + k40),
                              x1 + s6 * (k11 + 2.0 * (k21 + k31) + k41),
                              x2 + s6 * (k12 + 2.0 * (k22 + k32) + k42),
                              x3 + s6 * (k13 + 2.0 * (k23 + k33) + k43),
                              x4 + s6 * (k14 + 2.0 * (k24 + k34) + k44))
    return (x0, x1, x2, x3, x4)


def _load_kernel():
    """``steps`` and ``outputs`` of the compiled kernel ``_rk4`` (``_rk4.c``: :func:`_rk4_steps`
    and :func:`outputs` in C, the same operations in the same order, so the same bits), or None
    (see :mod:`fmus.common.kernels`). The kernel returns None wherever the Python code would raise
    or meet a non-finite value; :func:`integrate` and :func:`outputs` then run the Python code,
    which raises or returns as it always did."""
    from ..common.kernels import load

    k = load("_rk4", __package__)
    return (None, None) if k is None else (k.steps, getattr(k, "outputs", None))


#: The compiled RK4 horizon in use, or None (the Python code of :func:`_rk4_steps`); the compiled
#: :func:`outputs`, or None.
KERNEL, OUTPUTS_KERNEL = _load_kernel()


def trim(V: float = V_CRUISE, h: float = H_CRUISE, p: Params = NOMINAL,
         guess: Tuple[float, float, float] = (0.065, 0.28, 0.16)) -> Tuple[float, float, float]:
    """Level-flight trim: ``gamma = q = 0`` and ``Vdot = gammadot = qdot = 0``.

    Solves the three equations for ``(alpha, delta_e, Phi)`` by Newton's method (central-difference
    Jacobian, plain Python: the FMUs need no scipy) from ``guess`` (the default is near the cruise
    trim), using the full model, ``T sin(alpha)`` included.

    Parameters
    ----------
    V : float
        Velocity [ft/s].
    h : float
        Altitude [ft].
    p : PlantParams or PlantCoeffs
        Plant constants.
    guess : tuple of 3 floats
        Starting point ``(alpha [rad], delta_e [rad], Phi [1])``.

    Returns
    -------
    alpha : float
        Trim angle of attack [rad].
    delta_e : float
        Trim elevator deflection [rad].
    Phi : float
        Trim fuel equivalence ratio [1].

    Raises
    ------
    RuntimeError
        If the solver does not converge to a residual below 1e-9 (scaled).
    """
    c = _coeffs(p)
    V, h = float(V), float(h)

    def residual(z):
        a, de, phi = (float(v) for v in z)
        Vdot, _, _, gdot, qdot = derivatives((V, h, a, 0.0, 0.0), de, phi, c)
        # Scale to comparable magnitudes: accelerations by g, rates by g/V.
        return [Vdot / c.g, gdot * V / c.g, qdot * c.Iyy / (c.m * c.g * c.cbar)]

    z = [float(v) for v in guess]
    msg = "no convergence in 50 Newton steps"
    try:
        for _ in range(50):
            r = residual(z)
            J = [[0.0] * 3 for _ in range(3)]
            for j in range(3):
                d = 1e-7 * max(1.0, abs(z[j]))
                zp, zm = list(z), list(z)
                zp[j] += d
                zm[j] -= d
                rp, rm = residual(zp), residual(zm)
                for i in range(3):
                    J[i][j] = (rp[i] - rm[i]) / (2.0 * d)
            dz = _solve3(J, [-v for v in r])
            z = [a + b for a, b in zip(z, dz)]
            if all(abs(b) <= 1e-15 * max(1.0, abs(a)) for a, b in zip(z, dz)):
                msg = ""
                break
    except (ArithmeticError, ValueError) as e:
        msg = f"{type(e).__name__}: {e}"
    if not all(math.isfinite(v) for v in z) or max(abs(v) for v in residual(z)) > 1e-9:
        raise RuntimeError(f"trim at V = {V} ft/s, h = {h} ft did not converge: {msg or 'residual too large'}")
    return float(z[0]), float(z[1]), float(z[2])


def _solve3(A, b):
    """x with A x = b for a 3x3 A (Gaussian elimination with partial pivoting)."""
    M = [list(row) + [v] for row, v in zip(A, b)]
    for k in range(3):
        p = max(range(k, 3), key=lambda i: abs(M[i][k]))
        if M[p][k] == 0.0:
            raise ZeroDivisionError("singular trim Jacobian")
        M[k], M[p] = M[p], M[k]
        for i in range(k + 1, 3):
            f = M[i][k] / M[k][k]
            for j in range(k, 4):
                M[i][j] -= f * M[k][j]
    x = [0.0] * 3
    for i in (2, 1, 0):
        x[i] = (M[i][3] - sum(M[i][j] * x[j] for j in range(i + 1, 3))) / M[i][i]
    return x
