"""Summary of a closed-loop run, gathered as the run goes (an observer: memory stays flat)."""
from __future__ import annotations

import math
from typing import Dict, List, Optional

import numpy as np

from cosim.recorder import Observer
from cosim.studies.scenario import BACK_AT_ONE

WATCH = ("gndsc.e_h", "pid.e_V", "gndsc.delta_e", "pid.Phi", "gndsc.m1", "gndsc.m3", "plant.h", "plant.V")


class SummaryObserver(Observer):
    """Final tracking errors, peak control inputs, and when m1 and m3 came back to 1.

    "Reached 1" is the paper's sense (Section VI: "in about 15 s, the signals m1 and m3 achieve one"):
    the time from which the signal stays >= 0.999 to the end of the run, after it had dropped.

    Sees every output (``wants_all``), whatever ``--record`` keeps.
    """

    wants_all = True

    def __init__(self):
        self.idx: Dict[str, int] = {}
        self.last: Optional[np.ndarray] = None
        self.t_last = math.nan
        self.peak: Dict[str, float] = {}
        self.low: Dict[str, float] = {}
        self.reached: Dict[str, Optional[float]] = {"gndsc.m1": None, "gndsc.m3": None}
        self.dropped: Dict[str, bool] = {"gndsc.m1": False, "gndsc.m3": False}

    def start(self, columns):
        self.idx = {c: k for k, c in enumerate(columns) if c in WATCH}

    def observe(self, t, row):
        self.last = row
        self.t_last = t
        for name in ("gndsc.delta_e", "pid.Phi"):
            k = self.idx.get(name)
            if k is not None:
                v = row[k]
                self.peak[name] = max(self.peak.get(name, -math.inf), v)
                self.low[name] = min(self.low.get(name, math.inf), v)
        for name in self.reached:
            k = self.idx.get(name)
            if k is None:
                continue
            if row[k] >= BACK_AT_ONE:
                if self.reached[name] is None:
                    self.reached[name] = t
            else:
                self.dropped[name] = True
                self.reached[name] = None

    def value(self, name: str) -> float:
        k = self.idx.get(name)
        return float(self.last[k]) if (k is not None and self.last is not None) else math.nan

    def lines(self) -> List[str]:
        out = [f"t = {self.t_last:g} s"]
        if "gndsc.e_h" in self.idx:
            out.append(f"altitude: h = {self.value('plant.h'):.3f} ft, e_h = h - h_r = {self.value('gndsc.e_h'):.4g} ft")
        if "pid.e_V" in self.idx:
            out.append(f"velocity: V = {self.value('plant.V'):.3f} ft/s, e_V = V_r - V = {self.value('pid.e_V'):.4g} ft/s")
        if "gndsc.delta_e" in self.peak:
            lo, hi = self.low["gndsc.delta_e"], self.peak["gndsc.delta_e"]
            out.append(f"delta_e in [{lo:.4g}, {hi:.4g}] rad = [{math.degrees(lo):.3g}, {math.degrees(hi):.3g}] deg")
        if "pid.Phi" in self.peak:
            out.append(f"Phi in [{self.low['pid.Phi']:.4g}, {self.peak['pid.Phi']:.4g}]")
        for name, t in self.reached.items():
            if name in self.idx:
                label = name.split(".")[1]
                if t is None:
                    out.append(f"{label} is below 1 at the end of the run")
                elif self.dropped[name]:
                    out.append(f"{label} back at 1 (>= 0.999 from then on) at t = {t:g} s")
                else:
                    out.append(f"{label} stayed at 1 throughout")
        return out
