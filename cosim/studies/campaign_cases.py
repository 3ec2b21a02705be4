"""Campaign run list: ``--set``, ``--grid`` and ``--range`` parsed, Monte Carlo and grid cases made,
and each case's settings typed and checked against the FMUs.

Monte Carlo draws ``samples`` cases with a seeded ``numpy.random.default_rng``: each of the
perturbations ``plant.dCL, dCD, dCM, dCMde, dT`` uniform in ``[-spread, spread]``, each ``--range``
parameter uniform in ``[lo, hi]``; the grid is the cartesian product of its axes; with both, every
grid point gets the same ``samples`` draws (common random numbers). ``--set`` values go into every run.
"""
from __future__ import annotations

import itertools
import math
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from cosim.errors import CosimError
from cosim.settings import split_assignment
from cosim.structure import format_value

#: plant coefficient perturbations sampled by the Monte Carlo (relative, uniform +-spread)
PERTURBATIONS = ("plant.dCL", "plant.dCD", "plant.dCM", "plant.dCMde", "plant.dT")
#: initial-state parameters of the plant (for ``--range``)
INITIAL_STATES = ("plant.V0", "plant.h0", "plant.alpha0", "plant.gamma0", "plant.q0")


# ---- the run list ------------------------------------------------------------------------------
def _number(text: str, where: str):
    t = text.strip()
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        raise CosimError(f"{where}: '{t}' is not a number") from None


def _name_value(text: str, what: str) -> Tuple[str, str]:
    return split_assignment(text, what, dotted=True)


def parse_set(text: str) -> Tuple[str, object]:
    """``plant.dCL=0.1`` -> ("plant.dCL", 0.1)."""
    name, value = _name_value(text, "--set")
    return name, _number(value, f"--set {text}")


def parse_grid(text: str) -> Tuple[str, list]:
    """A grid axis: ``plant.dCL=-0.2:0.2:5`` (5 points from -0.2 to 0.2, ends included) or
    ``gndsc.ind_k1=1,2,3`` (a list) or ``x.y=3`` (one value)."""
    name, spec = _name_value(text, "--grid")
    where = f"--grid {text}"
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise CosimError(f"{where}: expected LO:HI:N")
        lo, hi, n = (_number(p, where) for p in parts)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise CosimError(f"{where}: N = {parts[2]} must be a whole number >= 1")
        if n == 1:
            values = [lo]
        else:
            # 12 significant digits: 0.1 rather than linspace's 0.10000000000000003
            values = [float(f"{v:.12g}") for v in np.linspace(float(lo), float(hi), n)]
            if isinstance(lo, int) and isinstance(hi, int) and all(v == round(v) for v in values):
                values = [int(round(v)) for v in values]
    else:
        values = [_number(p, where) for p in spec.split(",") if p.strip()]
        if not values:
            raise CosimError(f"{where}: no values")
    return name, values


def parse_range(text: str) -> Tuple[str, Tuple[float, float]]:
    """A sampled parameter: ``plant.h0=84500:85500`` (uniform between the two)."""
    name, spec = _name_value(text, "--range")
    where = f"--range {text}"
    parts = spec.split(":")
    if len(parts) != 2:
        raise CosimError(f"{where}: expected LO:HI")
    lo, hi = (float(_number(p, where)) for p in parts)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise CosimError(f"{where}: expected finite LO <= HI")
    return name, (lo, hi)


def make_cases(samples: int = 0, seed: int = 0, spread: float = 0.2,
               perturb: Sequence[str] = PERTURBATIONS, ranges: Optional[Mapping[str, Tuple[float, float]]] = None,
               grid: Optional[Mapping[str, Sequence]] = None, fixed: Optional[Mapping[str, object]] = None
               ) -> List[dict]:
    """The run list: ``[{"run": k, "set": {"inst.var": value, ...}}, ...]``.

    ``samples`` Monte Carlo draws (0: none) from ``numpy.random.default_rng(seed)``: a matrix of
    uniform numbers in [0, 1), one row per sample and one column per sampled parameter in the order
    ``perturb`` (each mapped to [-spread, spread]; ``spread = 0`` samples none), then ``ranges``
    (mapped to [lo, hi]). The grid is the cartesian product of its axes in the given order (the last
    axis varies fastest); each grid point is combined with every draw (the same draws at every point).
    ``fixed`` values go into every run. A parameter may appear in only one of fixed, grid and sampled.
    No samples and no grid: one run with the fixed values.
    """
    ranges = dict(ranges or {})
    grid = dict(grid or {})
    fixed = dict(fixed or {})
    if samples < 0:
        raise CosimError(f"--samples {samples}: expected a number >= 0")
    if not (math.isfinite(spread) and 0.0 <= spread < 1.0):
        raise CosimError(f"--spread {spread}: expected 0 <= spread < 1 (a relative perturbation above -1)")
    sampled: List[Tuple[str, float, float]] = []
    if samples:
        if spread > 0:
            sampled += [(p if "." in p else f"plant.{p}", -spread, spread) for p in perturb]
        sampled += [(n, lo, hi) for n, (lo, hi) in ranges.items()]
    elif ranges:
        raise CosimError("--range needs --samples N (the number of Monte Carlo draws)")
    owner: Dict[str, str] = {}
    for kind, names in (("--set", fixed), ("--grid", grid), ("sampled", [n for n, _, _ in sampled])):
        for n in names:
            if n in owner:
                hint = " (choose the sampled coefficients with --perturb)" if "sampled" in (kind, owner[n]) else ""
                raise CosimError(f"{n} is both {owner[n]} and {kind}{hint}")
            owner[n] = kind
    if samples and sampled:
        u = np.random.default_rng(seed).random((samples, len(sampled)))
        draws = [{n: float(lo + (hi - lo) * u[k, j]) for j, (n, lo, hi) in enumerate(sampled)}
                 for k in range(samples)]
    else:
        draws = [{} for _ in range(samples)] or [{}]
    axes = list(grid.items())
    points = [dict(zip([a for a, _ in axes], combo)) for combo in itertools.product(*[v for _, v in axes])]
    cases = []
    for point in points:
        for draw in draws:
            s = dict(fixed)
            s.update(point)
            s.update(draw)
            cases.append({"run": len(cases), "set": s})
    return cases


def typed_cases(cases: List[dict], fmu_dir, stop: float, step: float) -> List[dict]:
    """Check every case's settings against the FMUs (names, types, what may be set) and give each
    value its FMU type (e.g. 2.0 -> 2 for an Integer); a mistake is a :class:`CosimError` naming the
    setting. The master's own check (:class:`cosim.execution.Execution`) runs once per distinct set of
    names."""
    from cosim.execution import Execution
    from cosim.structure import binding_from_text, variables

    ex = Execution(None, fmu_dir=fmu_dir, stop=stop, step=step, build=False)
    try:
        out = []
        for c in cases:
            s = {}
            for k, v in c["set"].items():
                inst, var = k.split(".", 1) if "." in k else (k, "")
                info = variables(ex.descriptions[inst]).get(var) if inst in ex.descriptions else None
                if (info is not None and info.type == "Integer" and isinstance(v, float) and math.isfinite(v)
                        and v == int(v)):
                    v = int(v)  # an integral float for an Integer (a grid axis 1:3:3) is fine
                text = f"{k}={format_value(v)}"
                s[k] = binding_from_text(ex.system, ex.descriptions, text).value
            out.append({**c, "set": s})
    finally:
        ex.close()
    seen = set()
    for c in out:
        names = tuple(sorted(c["set"]))
        if names not in seen:
            seen.add(names)
            Execution(None, fmu_dir=fmu_dir, stop=stop, step=step, set=c["set"], build=False).close()
    return out
