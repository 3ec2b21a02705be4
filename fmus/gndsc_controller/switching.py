"""Smooth switching of Definition 2, eqs. (17)-(18), as read in docs/model.md (gap 1).

    B(x) = 1                                                   |x| <= r1
         = exp(-(x^2 - r1^2)^b / (spread * (r2^2 - x^2)^b))     r1 < |x| < r2
         = 0                                                   |x| >= r2

x is the state mapped to its NN window (gap 2): xbar = (2x - (lo + hi)) / (hi - lo), so |xbar| <= 1
is the NN grid. B is C^(b-1) at r1 and C^infinity at r2. The function is replaceable: the
controller takes any callable B(xbar) -> [0, 1].
"""
from __future__ import annotations

import math
from typing import Callable


def normalize(x: float, lo: float, hi: float) -> float:
    """Map ``x`` from its window ``[lo, hi]`` to ``[-1, 1]`` (gap 2 of docs/model.md).

    Parameters
    ----------
    x : float
        The state.
    lo, hi : float
        The NN window (``lo < hi``).

    Returns
    -------
    float
        ``xbar = (2x - (lo + hi)) / (hi - lo)``; ``|xbar| <= 1`` inside the window.
    """
    return (2.0 * x - (lo + hi)) / (hi - lo)


def smooth_switch(x: float, r1: float = 0.1, r2: float = 1.0, spread: float = 1.0, b: float = 2.0) -> float:
    """The switching function B of (18): 1 inside ``r1``, 0 outside ``r2``, a smooth bump between.

    Parameters
    ----------
    x : float
        The normalized state ``xbar`` (see :func:`normalize`).
    r1, r2 : float
        Inner and outer radius, ``0 <= r1 < r2``.
    spread : float
        Spread of the bump (> 0).
    b : float
        Order: B is C^(b-1) at ``r1``.

    Returns
    -------
    float
        ``B(x)`` in ``[0, 1]``.
    """
    return switch_function(r1, r2, spread, b)(x)


def switch_function(r1: float = 0.1, r2: float = 1.0, spread: float = 1.0, b: float = 2.0) -> Callable[[float], float]:
    """:func:`smooth_switch` for fixed parameters, as a function of ``x`` alone (the controller calls
    it a few times per sample): the same operations, with ``r1 * r1`` and ``r2 * r2`` computed once."""
    r1s, r2s, exp = r1 * r1, r2 * r2, math.exp

    def B(x: float) -> float:
        ax = abs(x)
        if ax <= r1:
            return 1.0
        if ax >= r2:
            return 0.0
        return exp(-((x * x - r1s) ** b) / (spread * (r2s - x * x) ** b))
    return B
