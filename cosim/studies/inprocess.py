"""The closed loop of the three cores called directly in process, without FMI.

The same maths and the same sampled-data order as the fmpy master's dependency-ordered exchange at
a uniform step H: at each point the controllers evaluate their laws on the current plant outputs,
then every part advances over H with its inputs held. It is the floor for the benchmark (what the
numbers cost without any coupling) and an independent check of the FMUs: the master must reproduce
it to rounding.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional

import numpy as np

from fmus.gndsc_controller.gndsc import Gndsc, GndscParams, Measurement
from fmus.hfv_plant.model import PlantParams, integrate
from fmus.velocity_pid.pid import PidGains, PidState, advance_and_prefilter, output as pid_output

COLUMNS = ("time", "V", "h", "alpha", "gamma", "theta", "q", "delta_e", "Phi", "h_r", "V_r",
           "m1", "m3", "u1r", "u3r", "norm_w1", "norm_w3")


def simulate(H: float = 0.01, stop: float = 100.0, gndsc: Optional[GndscParams] = None,
             plant: Optional[PlantParams] = None, x0=None, h_cmd: float = 87000.0,
             V_cmd: float = 8250.0, dt_max: float = 0.005, pid: Optional[PidGains] = None,
             prefilter_v=(0.3, 0.2, 0.7)) -> Dict[str, np.ndarray]:
    """Run the loop; return {column: array} on the grid n*H, n = 0..round(stop/H).

    ``x0`` is the plant state (V, h, alpha, gamma, q); default the paper's initial state. The run
    stops early (arrays cut there) if the plant state becomes non-finite.
    """
    gndsc = gndsc or GndscParams()
    plant = plant or PlantParams()
    pid = pid or PidGains()
    coeffs = plant.coefficients()
    x = tuple(x0) if x0 is not None else (7850.0, 86000.0, math.radians(3.5), 0.0, 0.0)
    ctrl = Gndsc(gndsc)
    N = int(round(stop / H))
    out = np.full((N + 1, len(COLUMNS)), np.nan)
    y = Measurement(x[0], x[1], x[3], x[2] + x[3], x[4], h_cmd)
    s = ctrl.start(y)
    r = np.array([x[0], 0.0, 0.0])
    ps = PidState(I=0.0, x_f=0.0)
    for n in range(N + 1):
        y = Measurement(x[0], x[1], x[3], x[2] + x[3], x[4], h_cmd)
        try:
            ev = ctrl.evaluate(s, y)
        except (OverflowError, ValueError, ZeroDivisionError):
            out = out[:n]
            break
        e = float(r[0]) - x[0]
        Phi = pid_output(pid, ps, e)[0]
        out[n] = (n * H, x[0], x[1], x[2], x[3], x[2] + x[3], x[4], ev.delta_e, Phi, ev.h_r,
                  r[0], ev.m1, ev.m3, ev.u1r, ev.u3r, *ctrl.norms(s))
        if n == N:
            break
        s = ctrl.advance(s, ev, y, H)
        ps, r = advance_and_prefilter(pid, ps, e, H, r, V_cmd, *prefilter_v)  # as the PID FMU steps
        try:
            x = integrate(x, ev.delta_e, Phi, H, dt_max, coeffs)
        except (OverflowError, ValueError, ZeroDivisionError):
            out = out[:n + 1]
            break
        if not all(map(math.isfinite, x)):
            out = out[:n + 1]
            break
    return {c: out[:, i] for i, c in enumerate(COLUMNS)}


def with_params(**kw) -> GndscParams:
    """GndscParams with the given fields replaced."""
    return dataclasses.replace(GndscParams(), **kw)
