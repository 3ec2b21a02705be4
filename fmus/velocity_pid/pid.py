"""Velocity loop of Section VI: PID on e = V_r - V, output the fuel equivalence ratio Phi.

A sampled PID with a first-order derivative filter and optional output limits with conditional
integration (the integrator holds while the output is saturated and the error drives it further).

    Phi = sat(Kp*e + Ki*I + Kd*D),   D = (e - x_f)/T_f   (filtered derivative, x_f' = (e - x_f)/T_f)
    I' = e                            (held while saturated in the direction of e)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import numpy as np

from ..common import prefilter
from ..common.kernels import load, numpy_blas

KERNEL = load("_pid", __package__)  # advance_and_prefilter in C (optional: _pid.c)


@dataclass
class PidGains:
    Kp: float = 0.5       # 1/(ft/s)
    Ki: float = 0.001     # 1/(ft)
    Kd: float = 0.01      # s/(ft/s)
    T_f: float = 0.05     # derivative filter time constant [s]
    limits: bool = False  # output limits on/off (the paper has none)
    Phi_min: float = 0.0
    Phi_max: float = 1.5


@dataclass
class PidState:
    I: float = 0.0    # integral of e [ft]
    x_f: float = 0.0  # derivative filter state [ft/s]


def output(g: PidGains, s: PidState, e: float):
    """The PID output for the error ``e`` in the state ``s``.

    Parameters
    ----------
    g : PidGains
        Gains, filter time constant and limits.
    s : PidState
        Integral and derivative-filter state.
    e : float
        Velocity error ``V_r - V`` [ft/s].

    Returns
    -------
    Phi : float
        The output (limited when ``g.limits``).
    u : float
        The unlimited output.
    D : float
        The filtered derivative of ``e`` [ft/s^2].
    """
    D = (e - s.x_f) / g.T_f
    u = g.Kp * e + g.Ki * s.I + g.Kd * D
    Phi = min(max(u, g.Phi_min), g.Phi_max) if g.limits else u
    return Phi, u, D


def advance(g: PidGains, s: PidState, e: float, h: float) -> PidState:
    """The PID state after one step with ``e`` held.

    Parameters
    ----------
    g : PidGains
        Gains, filter time constant and limits.
    s : PidState
        The state now.
    e : float
        Velocity error, held over the step [ft/s].
    h : float
        Step [s].

    Returns
    -------
    PidState
        The integral by one Euler step (held while saturated in the direction of ``e``) and the
        derivative filter by its exact solution.
    """
    saturated = False
    if g.limits:  # the unlimited output decides (without limits nothing is held)
        _, u, _ = output(g, s, e)
        saturated = (u > g.Phi_max and e > 0.0) or (u < g.Phi_min and e < 0.0)
    I = s.I if saturated else s.I + e * h
    x_f = e + (s.x_f - e) * math.exp(-h / g.T_f)
    return PidState(I=I, x_f=x_f)



def advance_and_prefilter(g: PidGains, s: PidState, e: float, h: float, r: np.ndarray, r_c: float,
                          wn1: float, wn2: float, z: float) -> Tuple[PidState, np.ndarray]:
    """One step of the velocity loop: :func:`advance` and the command prefilter's step
    (:func:`fmus.common.prefilter.step` of ``r`` towards ``r_c``), in C where ``_pid.c`` is built and
    numpy's BLAS is found (the same operations, the same bits), else these two calls."""
    blas = numpy_blas() if KERNEL is not None else None
    if blas is not None:
        out = np.empty(3)
        res = KERNEL.step(out, r, prefilter.held_flat(wn1, wn2, z, h), r_c, s.I, s.x_f, e, h,
                          (g.Kp, g.Ki, g.Kd, g.T_f, g.limits, g.Phi_min, g.Phi_max), blas.dgemv)
        if res is not None:
            return PidState(*res), out
    return advance(g, s, e, h), prefilter.step(r, r_c, h, wn1, wn2, z)
