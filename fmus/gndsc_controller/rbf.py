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

from ..common.kernels import load

#: the compiled elementwise steps (``_arrays.c``), or None: the numpy statements below
ARRAYS = load("_arrays", __package__)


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


class RbfStack:
    """The basis vectors of several grids stacked in one array, ``[theta_a, theta_b, ...]``, by the
    same elementwise operations as each grid's :meth:`RbfGrid.__call__` (so the same rounding),
    with the 1-D factors of every grid in one pass and each gather-multiply over every grid at once.

    ``inputs[g][d]`` is the position of grid g's input d in the value list. Positions below
    ``n_early`` are given to :meth:`early`; the rest, known later, to :meth:`late`, which
    multiplies their factors in last (they must be the trailing inputs of their grids).
    """

    def __init__(self, grids: Sequence[RbfGrid], inputs: Sequence[Sequence[int]], n_early: int):
        self.grids = list(grids)
        self.size = sum(g.size for g in self.grids)
        starts = np.cumsum([0] + [g.size for g in self.grids]).tolist()
        self.parts = [slice(a, b) for a, b in zip(starts[:-1], starts[1:])]
        seg = {True: [], False: []}  # early/late: (input, centres, -k, g, d) per 1-D factor
        for g, (grid, ins) in enumerate(zip(self.grids, inputs)):
            if len(ins) != len(grid.nodes):
                raise ValueError(f"grid {g}: {len(grid.nodes)} inputs, {len(ins)} positions given")
            if any(a >= n_early > b for a, b in zip(ins, ins[1:])) or ins[0] >= n_early:
                raise ValueError(f"grid {g}: the late inputs must be its trailing ones")
            for d, i in enumerate(ins):
                seg[i < n_early].append((i if i < n_early else i - n_early, grid.centres[d],
                                         -grid._inv2s2[d], g, d))
        self._pass = {}
        offset = {}
        for early, segs in seg.items():
            if not segs:
                self._pass[early] = None
                continue
            where = np.concatenate([np.full(len(c), i, dtype=np.intp) for i, c, _, _, _ in segs])
            c = np.concatenate([c for _, c, _, _, _ in segs])
            nk = np.concatenate([np.full(len(c), k) for _, c, k, _, _ in segs])
            a = 0
            for _, cc, _, g, d in segs:
                offset[g, d] = (early, a)
                a += len(cc)
            self._pass[early] = (where, c, nk)
        # gathers: factor d of every grid that has an input d, in one index array over the grids
        # that have it (contiguous: the grids are in order and every one has input 0)
        self._gathers = {True: [], False: []}
        for d in range(max(len(g.nodes) for g in self.grids)):
            for early in (True, False):
                gs = [g for g, grid in enumerate(self.grids)
                      if d < len(grid.nodes) and offset[g, d][0] == early]
                if not gs:
                    continue
                runs = [[gs[0]]]
                for g in gs[1:]:
                    (runs[-1].append(g) if g == runs[-1][-1] + 1 else runs.append([g]))
                for run in runs:
                    idx = np.concatenate([self._local(g, d) + offset[g, d][1] for g in run])
                    sl = slice(self.parts[run[0]].start, self.parts[run[-1]].stop)
                    self._gathers[early].append((d == 0, sl, idx))
        self._scaled = [(self.parts[g], grid.scale) for g, grid in enumerate(self.grids) if grid.scale != 1.0]
        # the early gathers over the whole stack: a grid without that input takes the extra factor
        # e[m] = 1.0 (x * 1.0 is x exactly), so no slice of theta is taken
        m = len(self._pass[True][1])
        self._one = m
        self._pass[True] = tuple(np.append(a, v) for a, v in zip(self._pass[True], (0, 0.0, 0.0)))
        full = []
        for first, sl, idx in self._gathers.pop(True):  # (early() uses only _early_idx)
            if first:
                full.append(idx)
                continue
            row = np.full(self.size, m, dtype=np.intp)
            row[sl] = idx
            full.append(row)
        self._early_idx = full
        self._early_idx_t = tuple(full)

    def _local(self, g: int, d: int) -> np.ndarray:
        """Grid g's gather index of its input d, relative to that input's own 1-D factors."""
        grid = self.grids[g]
        return grid._idx[d] - grid._parts[d].start

    @staticmethod
    def _factors(values, where, c, nk) -> np.ndarray:
        d = np.array(values, dtype=float)[where]
        d -= c
        d *= d
        d *= nk
        return np.exp(d)

    def early(self, values: Sequence[float]) -> np.ndarray:
        """The stacked basis from the early inputs (complete when every input is early)."""
        where, c, nk = self._pass[True]
        if ARRAYS is not None:  # the statements below, element by element in C
            d = np.empty(len(where))
            ARRAYS.factors(values if type(values) is tuple else tuple(values), where, c, nk, d)
            return self.basis(d)
        d = np.array(values, dtype=float)[where]  # as _factors, inlined
        d -= c
        d *= d
        d *= nk
        e = np.exp(d)
        e[self._one] = 1.0  # the extra factor, whatever the inputs
        idx, *rest = self._early_idx  # the first gather is input 0 of every grid
        theta = e[idx]
        for idx in rest:
            theta *= e[idx]
        if self._scaled and self._pass[False] is None:
            self._scale(theta)
        return theta

    def basis(self, d: np.ndarray) -> np.ndarray:
        """:meth:`early` from the early factors' exponents ``d`` (the C kernel's part after its factors)."""
        e = np.exp(d)
        e[self._one] = 1.0
        theta = np.empty(self.size)
        ARRAYS.gather(theta, e, self._early_idx_t)
        if self._scaled and self._pass[False] is None:
            self._scale(theta)
        return theta

    def late(self, theta: np.ndarray, values: Sequence[float]) -> np.ndarray:
        """Multiply the factors of the late inputs into ``theta`` (in place) and return it."""
        e = self._factors(values, *self._pass[False])
        for _, sl, idx in self._gathers[False]:
            theta[sl] *= e[idx]
        self._scale(theta)
        return theta

    def _scale(self, theta):
        for sl, scale in self._scaled:
            theta[sl] *= scale
