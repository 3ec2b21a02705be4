"""Which base steps hold under each scheme: ``python -m cosim.studies.scheme_study [STOP] [FMU_DIR]``.

Runs the closed loop (both designs; schemes dependency, gauss-seidel, jacobi; H = 2, 5, 10, 20 ms)
and prints one JSON line per run: peak |delta_e| (all, after 10 s), total variation of delta_e over
the last 10 s (chatter: a limit cycle shows as a large value), peak |e_h| after 20 s, final e_h.
The numbers in the README were measured with STOP = 40.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from cosim.studies.scenario import DESIGNS


def _one(item, attempt: int = 1, stop: float = 40.0, fmu_dir=None) -> dict:
    """One run of the study: ``item = (design, scheme, h)``."""
    import cosim
    from cosim.errors import CosimError

    design, scheme, h = item
    try:
        r = cosim.run(stop=stop, step=h, scheme=scheme, set={"gndsc.design": design}, fmu_dir=fmu_dir,
                      record=["gndsc.e_h", "gndsc.delta_e"], output_interval=0.01 if h <= 0.01 else h)
        de, t = r["gndsc.delta_e"], r.time
        res = dict(ok=True, de_peak=float(np.max(np.abs(de))),
                   de_peak_after_10s=float(np.max(np.abs(de[t >= 10]))),
                   tv_last_10s=float(np.sum(np.abs(np.diff(de[t >= stop - 10])))),
                   eh_peak_after_20s=float(np.max(np.abs(r["gndsc.e_h"][t >= 20]))),
                   eh_end=float(r["gndsc.e_h"][-1]))
    except CosimError as e:
        res = dict(ok=False, error=str(e))
    res.update(design=design, scheme=scheme, h=h)
    return res


def study(stop: float = 40.0, fmu_dir=None, steps=(0.002, 0.005, 0.01, 0.02), progress=None, jobs: int = 1):
    """Every (design, scheme, step) run through :func:`cosim.studies.runner.run_all`; one dict each.

    ``progress(done, total, result)`` is called after each run (the command line prints it).
    """
    from functools import partial

    from cosim.studies.runner import run_all

    if stop <= 20.0:
        raise ValueError(f"stop {stop:g} s: the study measures after 20 s, give a longer run")
    items = [(d, scheme, h) for d in DESIGNS.values() for scheme in ("dependency", "gauss-seidel", "jacobi")
             for h in steps]
    return run_all(partial(_one, stop=stop, fmu_dir=fmu_dir), items, backend="processes", jobs=jobs,
                   progress=progress)


if __name__ == "__main__":
    stop = float(sys.argv[1]) if len(sys.argv) > 1 else 40.0
    fmu_dir = sys.argv[2] if len(sys.argv) > 2 else None
    try:
        study(stop, fmu_dir, progress=lambda done, total, res: print(json.dumps(res), flush=True))
    except ValueError as e:
        sys.exit(f"python -m cosim.studies.scheme_study: error: {e}")
