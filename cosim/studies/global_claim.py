"""The global claim of Xu, Yang, Pan (TNNLS 2015) tested on initial states outside the NN windows.

The paper claims (abstract, Remarks 1 and 3) that the switching between the NN
terms and the robust terms makes the neural DSC *global*: a state that starts outside the NN
approximation domain is pulled back into it by the robust terms, and then the NNs take over. This
module runs a documented set of initial states through the FMUs and the master (``cosim.run``),
for both designs, with switching on (the global design), switching off (the conventional
semiglobal neural DSC) and switching on with the plant's actuator limits, and reports per case:

* **bounded**: the run reaches the stop time (the plant never refuses a step, e.g. for V <= 0) and
  ``|alpha|`` stays below 90 deg (the vehicle does not tumble);
* **holds**: bounded, the windows are re-entered and the final altitude error is below
  :data:`EH_TOL` ft;
* **t_re** (time to re-enter the windows): the first time after which ``|xbar_i| <= 1`` for
  gamma, theta and q at every later sample, ``xbar = (2x - (lo + hi))/(hi - lo)`` (docs/model.md, gap 2);
  ``inf`` when the states are outside at the last sample. It is measured on the states, not on
  m1, m3, so it means the same with switching off (m = 1);
* **e_h(T)**, **e_V(T)**: final tracking errors ``h - h_r`` and ``V_r - V``;
* **peak |delta_e|**: the largest *commanded* elevator (with ``limits`` the plant applies it clipped
  to +-30 deg); **peak |alpha|**; **t_fail** the time the plant refused a step (diverged runs).

The windows are x1 = gamma in [-0.008, 0.008] rad, x2 = theta in [0.04, 0.09] rad,
x3 = q in [-0.08, 0.08] rad/s (half-widths 0.008, 0.025, 0.08). "Well outside" is 2, 3 and 5 times
the half-width from the window centre, both signs, alone and combined. "Alone" keeps the other two
states where the paper's initial state has them (theta0 = 3.5 deg, inside its window; gamma0 = q0 = 0),
so a flight-path angle offset is set with alpha0 = theta0 - gamma0.

Run ``python -m cosim.studies.global_claim --out docs/`` to write ``docs/global_claim.md`` (and a CSV of
the table); ``--jobs 2`` runs cases in two processes. ``--practical`` runs the configurations
"switching + limits" and "practical" (the practical variant, beyond the paper: ``gndsc.variant = 1``,
PID limited to Phi <= 1.0, plant limits on) into ``global_claim_practical.md`` / ``.csv``.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from cosim.studies.scenario import DESIGNS, PRACTICAL_SETTINGS

DEG = math.pi / 180.0
THETA0 = 3.5 * DEG                 # the paper's initial pitch angle (alpha0 = 3.5 deg, gamma0 = 0)
# NN windows (GndscParams defaults): centre and half-width of gamma, theta, q
WINDOWS = {"gamma": (0.0, 0.008), "theta": (0.065, 0.025), "q": (0.0, 0.08)}
EH_TOL = 5.0                       # ft: final altitude error for "holds" (the step is 1000 ft)
TUMBLE = math.pi / 2               # rad: |alpha| beyond this is a tumble ("not bounded")


@dataclass(frozen=True)
class Case:
    """An initial state: offsets of gamma, theta, q in multiples of their window half-widths."""

    name: str
    k_gamma: float = 0.0
    k_theta: float = 0.0
    k_q: float = 0.0

    @property
    def gamma0(self) -> float:
        return WINDOWS["gamma"][0] + self.k_gamma * WINDOWS["gamma"][1]

    @property
    def theta0(self) -> float:
        c, hw = WINDOWS["theta"]
        return THETA0 if self.k_theta == 0 else c + self.k_theta * hw

    @property
    def q0(self) -> float:
        return WINDOWS["q"][0] + self.k_q * WINDOWS["q"][1]

    @property
    def alpha0(self) -> float:
        return self.theta0 - self.gamma0

    def settings(self) -> Dict[str, float]:
        return {"plant.alpha0": self.alpha0, "plant.gamma0": self.gamma0, "plant.q0": self.q0}


#: The documented case set (multiples of the half-widths; sign = side of the window).
CASES: List[Case] = [
    Case("nominal (paper)"),
    Case("gamma +2", k_gamma=2), Case("gamma -2", k_gamma=-2),
    Case("gamma +3", k_gamma=3), Case("gamma -3", k_gamma=-3),
    Case("gamma +5", k_gamma=5), Case("gamma -5", k_gamma=-5),
    Case("theta +3", k_theta=3), Case("theta -3", k_theta=-3),
    Case("q +3", k_q=3), Case("q -3", k_q=-3),
    Case("q +5", k_q=5), Case("q -5", k_q=-5),
    Case("all +3", 3, 3, 3), Case("all -3", -3, -3, -3),
    Case("gamma+3 theta-3 q+3", 3, -3, 3), Case("gamma-3 theta+3 q-3", -3, 3, -3),
    Case("all +2", 2, 2, 2), Case("all -2", -2, -2, -2),
]

#: Controller / plant configurations: (label, set-dict without the design).
CONFIGS = {
    "switching": {"gndsc.switching": True},
    "no switching": {"gndsc.switching": False},
    "switching + limits": {"gndsc.switching": True, "plant.limits": True},
}
#: ``--practical``: the practical variant (beyond the paper) beside the paper's laws with limits.
PRACTICAL_CONFIGS = {"practical": {"gndsc.switching": True, **PRACTICAL_SETTINGS}}


def case(name: str) -> Case:
    for c in CASES:
        if c.name == name:
            return c
    raise KeyError(name)


def xbar_max(gamma, theta, q) -> np.ndarray:
    """max_i |xbar_i| over gamma, theta, q at each sample (<= 1: inside every window)."""
    out = None
    for x, key in ((gamma, "gamma"), (theta, "theta"), (q, "q")):
        c, hw = WINDOWS[key]
        v = np.abs((np.asarray(x) - c) / hw)
        out = v if out is None else np.maximum(out, v)
    return out


def reentry_time(t, gamma, theta, q) -> float:
    """First time after which all three states stay inside their windows; inf if outside at the end."""
    xb = xbar_max(gamma, theta, q)
    outside = np.nonzero(~(xb <= 1.0))[0]
    if len(outside) == 0:
        return float(t[0])
    k = outside[-1] + 1
    return float(t[k]) if k < len(t) else math.inf


def run_case(c: Case, design: str, config: str, step: float = 0.01, stop: float = 60.0,
             fmu_dir=None, extra: Optional[Dict[str, object]] = None) -> Dict[str, object]:
    """One closed-loop run through the FMUs and the master; the report row and the trajectories."""
    import cosim
    from cosim.errors import CosimError
    from cosim.recorder import MemoryRecorder

    settings = {"gndsc.design": DESIGNS[design], **{**CONFIGS, **PRACTICAL_CONFIGS}[config], **c.settings(),
                **(extra or {})}
    rec = MemoryRecorder()
    rec.wants_all = True
    failure = None
    kw = {"fmu_dir": str(fmu_dir)} if fmu_dir is not None else {}
    try:
        cosim.run(step=step, stop=stop, set=settings, observers=[rec], keep=False, **kw)
    except CosimError as e:
        failure = str(e)
    data = rec.arrays()
    cols = {n: data[:, 1 + i] for i, n in enumerate(rec.columns)}
    t = data[:, 0]
    completed = failure is None and len(t) > 0 and abs(t[-1] - stop) < 0.5 * step
    finite = bool(np.all(np.isfinite(data)))
    peak_alpha = float(np.max(np.abs(cols["plant.alpha"]))) if len(t) else math.nan
    bounded = completed and finite and peak_alpha < TUMBLE
    t_re = reentry_time(t, cols["plant.gamma"], cols["plant.theta"], cols["plant.q"]) if bounded else math.inf
    e_h = float(cols["plant.h"][-1] - cols["gndsc.h_r"][-1]) if len(t) else math.nan
    e_V = float(cols["pid.V_r"][-1] - cols["plant.V"][-1]) if len(t) else math.nan
    holds = bool(bounded and math.isfinite(t_re) and abs(e_h) <= EH_TOL)
    row = dict(case=c.name, design=design, config=config, gamma0=c.gamma0, theta0=c.theta0, q0=c.q0,
               bounded=bool(bounded), holds=holds, t_re=t_re, e_h=e_h, e_V=e_V,
               peak_de_deg=float(np.max(np.abs(cols["gndsc.delta_e"]))) / DEG if len(t) else math.nan,
               peak_alpha_deg=peak_alpha / DEG,
               peak_w1=float(np.max(cols["gndsc.norm_w1"])) if len(t) else math.nan,
               peak_w3=float(np.max(cols["gndsc.norm_w3"])) if len(t) else math.nan,
               t_fail=math.nan if completed else (float(t[-1]) if len(t) else 0.0),
               failure=failure or "")
    return {"row": row, "t": t, "cols": cols}


def _job(args, attempt: int = 1):
    c, design, config, step, stop, fmu_dir = args
    return run_case(c, design, config, step, stop, fmu_dir)["row"]


def run_all(cases: Sequence[Case] = CASES, designs: Sequence[str] = tuple(DESIGNS),
            configs: Sequence[str] = tuple(CONFIGS), step: float = 0.01, stop: float = 60.0,
            fmu_dir=None, jobs: int = 1) -> List[Dict[str, object]]:
    todo = [(c, d, k, step, stop, fmu_dir) for c in cases for d in designs for k in configs]
    from cosim.studies.runner import run_all

    return run_all(_job, todo, backend="processes", jobs=jobs)


def format_cell(v, nd=2) -> str:
    """A table cell: yes/**no**, - for nan, never for inf, ``nd`` decimals (exponent form from 1e5)."""
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if math.isinf(v):
            return "never"
        return f"{v:.{nd}f}" if abs(v) < 1e5 else f"{v:.2e}"
    return str(v)


def markdown(rows: Sequence[Dict[str, object]], step: float, stop: float) -> str:
    """One table per design: a line per case, the configurations side by side."""
    out = [f"Step {step:g} s, {stop:g} s, through the FMUs and the master (`cosim.run`). "
           f"Columns per configuration: bounded / t_re [s] / e_h(T) [ft] / peak |delta_e| [deg]; "
           f"a diverged run shows `t_fail` (the plant refused a step) instead of t_re. "
           f"**holds** = bounded, windows re-entered and |e_h(T)| <= {EH_TOL:g} ft.", ""]
    configs = list(dict.fromkeys(r["config"] for r in rows))
    for design in dict.fromkeys(r["design"] for r in rows):
        out += [f"#### {design} design", "",
                "| case | gamma0 [rad] | theta0 [rad] | q0 [rad/s] | " + " | ".join(configs) + " |",
                "|---|---|---|---|" + "---|" * len(configs)]
        for name in dict.fromkeys(r["case"] for r in rows):
            cells = []
            first = None
            for k in configs:
                r = next((r for r in rows if r["design"] == design and r["case"] == name and r["config"] == k), None)
                if r is None:
                    cells.append("")
                    continue
                first = first or r
                if r["bounded"]:
                    tag = "holds" if r["holds"] else "bounded, not holding"
                    cells.append(f"{tag} / {format_cell(r['t_re'], 1)} / {format_cell(r['e_h'])} / {format_cell(r['peak_de_deg'], 0)}")
                elif isinstance(r["t_fail"], float) and math.isnan(r["t_fail"]):
                    cells.append(f"**tumbles** (|alpha| > 90 deg) / peak alpha {format_cell(r['peak_alpha_deg'], 0)} deg"
                                 f" / {format_cell(r['peak_de_deg'], 0)}")
                else:
                    cells.append(f"**diverges** at {format_cell(r['t_fail'])} s / peak alpha "
                                 f"{format_cell(r['peak_alpha_deg'], 0)} deg / {format_cell(r['peak_de_deg'], 0)}")
            out.append(f"| {name} | {first['gamma0']:+.3f} | {first['theta0']:+.3f} | {first['q0']:+.2f} | "
                       + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def read_rows(path) -> List[Dict[str, object]]:
    """Rows of a global_claim.csv, typed as run_case makes them."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    keys = lines[0].split(",")
    rows = []
    for line in lines[1:]:
        r = {}
        for k, v in zip(keys, line.split(",")):
            r[k] = (v == "True") if v in ("True", "False") else (v if k in ("case", "design", "config") else float(v))
        rows.append(r)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim.studies.global_claim", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs", help="folder for global_claim.md and global_claim.csv")
    ap.add_argument("--step", type=float, default=0.01)
    ap.add_argument("--stop", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--fmus", default=None, help="FMU folder (default build/fmus, built when stale)")
    ap.add_argument("--from-csv", default=None, help="re-render the tables from a global_claim.csv")
    ap.add_argument("--practical", action="store_true", help="configurations 'switching + limits' and 'practical' "
                    "(the practical variant, beyond the paper) instead of the paper's three; writes "
                    "global_claim_practical.md / .csv")
    a = ap.parse_args(argv)
    configs = ("switching + limits", "practical") if a.practical else tuple(CONFIGS)
    rows = read_rows(a.from_csv) if a.from_csv else run_all(configs=configs, step=a.step, stop=a.stop,
                                                           fmu_dir=a.fmus, jobs=a.jobs)
    stem = "global_claim_practical" if a.practical else "global_claim"
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    md = markdown(rows, a.step, a.stop)
    (out / f"{stem}.md").write_text("# Global claim: case table (generated)\n\n"
                                          "Generated by `python -m cosim.studies.global_claim`; see `results.md`.\n\n"
                                          + md + "\n", encoding="utf-8")
    keys = [k for k in rows[0] if k != "failure"]
    with open(out / f"{stem}.csv", "w", encoding="utf-8") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(str(r[k]) for k in keys) + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
