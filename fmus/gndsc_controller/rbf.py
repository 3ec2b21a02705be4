"""Gaussian RBF network of Section III-A, eq. (13), on a tensor grid over normalized inputs.

Centres are evenly spaced in [-1, 1] along each input (Section VI: "evenly spaced in the
normalization region"). The widths are not given in the paper (docs/model.md, gap 3): sigma_d is the
grid spacing along input d (1 for a single node), and the prefactor 1/(sqrt(2 pi) sigma) of (13)
uses the geometric mean of the sigma_d. The Gaussian is separable, so the basis vector is the outer
product of one 1-D factor per input (cheap even for 7x7x3x3 = 441 nodes).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np


class RbfGrid:
    """theta(xbar) for a tensor grid with ``nodes[d]`` centres along normalized input d."""

    def __init__(self, nodes: Sequence[int], width: float = 1.0, prefactor: bool = True):
        self.nodes = tuple(int(n) for n in nodes)
        if any(n < 1 for n in self.nodes):
            raise ValueError(f"RBF node counts {self.nodes}: expected each >= 1")
        self.centres = [np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1) for n in self.nodes]
        self.sigma = width * np.array([2.0 / (n - 1) if n > 1 else 1.0 for n in self.nodes])
        self.size = int(np.prod(self.nodes))
        self.scale = (1.0 / (math.sqrt(2.0 * math.pi) * float(np.exp(np.mean(np.log(self.sigma)))))
                      if prefactor else 1.0)
        self._inv2s2 = [1.0 / (2.0 * s * s) for s in self.sigma]
        # every 1-D factor in one pass: exp(-k_d (x_d - c_d)^2) over the concatenated centres
        self._dim = np.repeat(np.arange(len(self.nodes)), self.nodes)
        self._c = np.concatenate(self.centres)
        self._nk = np.concatenate([np.full(n, -k) for n, k in zip(self.nodes, self._inv2s2)])
        ends = np.cumsum(self.nodes).tolist()
        self._parts = [slice(a, b) for a, b in zip([0] + ends[:-1], ends)]
        # node k of the grid takes factor idx[d][k] of the concatenated 1-D factors along input d
        # (C order, as the ravelled outer product of the factors)
        starts = [0] + ends[:-1]
        self._idx = [np.ascontiguousarray(ix + a, dtype=np.intp)
                     for ix, a in zip(np.indices(self.nodes).reshape(len(self.nodes), -1), starts)]

    def __call__(self, xbar: Sequence[float]) -> np.ndarray:
        # The same elementwise operations as exp(-k * (x - c) ** 2) per input, in one array.
        if len(self._parts) == 1:
            (x,) = xbar
            d = float(x) - self._c
        else:
            d = np.array(xbar, dtype=float)[self._dim]
            d -= self._c
        d *= d
        d *= self._nk
        e = np.exp(d)
        idx = self._idx
        if len(idx) == 1:
            theta = e
        else:
            # the outer product of the factors, ((e_0 e_1) e_2) ..., one gather per input
            theta = e[idx[0]]
            for ix in idx[1:]:
                theta *= e[ix]
        return theta if self.scale == 1.0 else self.scale * theta

    def centre(self, i: int) -> np.ndarray:
        """Centre of node i in normalized coordinates (same ordering as the basis vector)."""
        idx = np.unravel_index(i, self.nodes)
        return np.array([c[j] for c, j in zip(self.centres, idx)])
