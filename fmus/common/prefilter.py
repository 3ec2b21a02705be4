"""Third-order command prefilter of Section VI.

    r/r_c = wn1*wn2^2 / ((s + wn1)(s^2 + 2*z*wn2*s + wn2^2))

in phase-variable form with state (r, rdot, rddot), so the filter gives the reference and its
first two derivatives. The controllers are sampled: the command is held over a step (zero-order
hold) and the state is advanced by the exact discretization of that hold.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Tuple

import numpy as np


def coefficients(wn1: float, wn2: float, z: float):
    """Denominator coefficients of the prefilter.

    Parameters
    ----------
    wn1 : float
        Real pole [1/s].
    wn2 : float
        Natural frequency of the complex pair [1/s].
    z : float
        Damping of the complex pair.

    Returns
    -------
    tuple of float
        ``(a0, a1, a2)`` of ``s^3 + a2 s^2 + a1 s + a0``.
    """
    a2 = wn1 + 2.0 * z * wn2
    a1 = wn2 ** 2 + 2.0 * z * wn2 * wn1
    a0 = wn1 * wn2 ** 2
    return a0, a1, a2


def continuous(wn1: float, wn2: float, z: float):
    """Phase-variable state-space form ``x' = A x + B r_c`` with ``x = (r, rdot, rddot)``.

    Parameters
    ----------
    wn1, wn2, z : float
        As in :func:`coefficients`.

    Returns
    -------
    A : ndarray, shape (3, 3)
    B : ndarray, shape (3,)
    """
    a0, a1, a2 = coefficients(wn1, wn2, z)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-a0, -a1, -a2]])
    B = np.array([0.0, 0.0, a0])
    return A, B


def expm(M: np.ndarray) -> np.ndarray:
    """exp(M) of a small square matrix, numpy only (the FMUs do not need scipy): scaling and
    squaring with the Taylor series summed in long double until the terms stop changing the sum,
    rounded to float64 at the end."""
    X = np.asarray(M, dtype=np.longdouble)
    norm = float(np.max(np.sum(np.abs(X), axis=0))) if X.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    X = X / (2 ** s)
    E = np.eye(X.shape[0], dtype=np.longdouble)
    term = E.copy()
    for k in range(1, 40):
        term = term @ X / k
        new = E + term
        if np.array_equal(new, E):
            break
        E = new
    for _ in range(s):
        E = E @ E
    return E.astype(float)


@lru_cache(maxsize=64)
def discrete(wn1: float, wn2: float, z: float, h: float):
    """Exact zero-order-hold discretization of :func:`continuous` over a step.

    Parameters
    ----------
    wn1, wn2, z : float
        As in :func:`coefficients`.
    h : float
        Step [s].

    Returns
    -------
    Ad : ndarray, shape (3, 3)
    Bd : ndarray, shape (3,)
        ``x(t + h) = Ad x(t) + Bd r_c`` with ``r_c`` held over the step.
    """
    A, B = continuous(wn1, wn2, z)
    M = np.zeros((4, 4))
    M[:3, :3] = A
    M[:3, 3] = B
    E = expm(M * h)
    return E[:3, :3].copy(), E[:3, 3].copy()


def step(state: np.ndarray, command: float, h: float, wn1: float, wn2: float, z: float) -> np.ndarray:
    """Advance the prefilter state over one step with the command held.

    Parameters
    ----------
    state : ndarray, shape (3,)
        ``(r, rdot, rddot)`` now.
    command : float
        The command ``r_c``, held over the step.
    h : float
        Step [s].
    wn1, wn2, z : float
        As in :func:`coefficients`.

    Returns
    -------
    ndarray, shape (3,)
        The state after ``h`` seconds.
    """
    return np.array(held_step(held(wn1, wn2, z, h), state, command))


def held(wn1: float, wn2: float, z: float, h: float) -> tuple:
    """``(Ad, (b0, b1, b2))``: :func:`discrete` with ``Bd`` as floats, for :func:`held_step`."""
    key = (wn1, wn2, z, h)
    hold = _HOLD.get(key)
    if hold is None:
        Ad, Bd = discrete(float(wn1), float(wn2), float(z), float(h))
        hold = (Ad, tuple(Bd.tolist()))
        if len(_HOLD) < 64:
            _HOLD[key] = hold
    return hold


def held_flat(wn1: float, wn2: float, z: float, h: float) -> np.ndarray:
    """:func:`held` as one float64 array of 12 entries, ``Ad`` row by row then ``Bd``: what the C
    kernels take for :func:`held_step` (cached as :func:`held`)."""
    key = (wn1, wn2, z, h)
    flat = _FLAT.get(key)
    if flat is None:
        Ad, Bd = held(wn1, wn2, z, h)
        flat = np.array([*Ad.ravel().tolist(), *Bd])
        if len(_FLAT) < 64:
            _FLAT[key] = flat
    return flat


def held_step(hold: tuple, state: np.ndarray, command: float) -> Tuple[float, float, float]:
    """:func:`step` as three floats, with the discretization ``hold`` of :func:`held` (a caller
    that keeps it and writes the state into an array of its own)."""
    Ad, (b0, b1, b2) = hold
    # Ad @ state + Bd * command: the product by BLAS (Ad @ state rounds as Ad.dot(state)), the
    # elementwise products and sums in floats (the same IEEE operations numpy does), fewer calls
    a0, a1, a2 = Ad.dot(state).tolist()
    return a0 + b0 * command, a1 + b1 * command, a2 + b2 * command


#: (wn1, wn2, z, h) as given -> discrete(...): one dict look-up per step instead of four float
#: conversions and the cache of :func:`discrete`
_HOLD: dict = {}
_FLAT: dict = {}  # the same, for held_flat
