"""Paper laws vs practical variant: the target cases through the FMUs and the master.

Every run goes through ``cosim.run`` with the plant's actuator limits on (|delta_e| <= 30 deg,
Phi in [0, 1.5]). "paper" is the paper's laws (``gndsc.variant = 0``, PID without limits);
"practical" is ``cosim.run(practical=True)`` (``gndsc.variant = 1``, PID limited to Phi <= 1.0
with anti-windup). Per run: bounded (reaches the stop time, |alpha| < 90 deg), windows re-entered,
final e_h and e_V, peak |delta_e| (commanded), total variation of delta_e (sum of |delta_e(k+1) -
delta_e(k)|, rad), and whether the case's target holds.

Targets: nominal 100 s: |delta_e| <= 30 deg throughout, |e_h(T)| <= 0.1 ft,
|e_V(T)| <= 0.5 ft/s; recovery (60 s): bounded, windows re-entered, |e_h(T)| <= 5 ft; gamma0 = -0.05,
-0.08: bounded for 90 s, |e_h(90 s)| <= 5 ft.

Beside the target table: the total variation of delta_e on the nominal case over the paper's direct
design's (aim <= 3x); the robustness runs, every target case with one band or cap of the design's set
(:data:`MOVED`, the PID's cap on Phi included) moved by -20 % and +20 % (:func:`moved_options`); a scan of the alpha-protection
level with the x2c band top opened (:data:`ALPHA_SCAN`), which shows the window of levels that meet the
recovery targets; and a scan of the altitude-loop gains kh, ki of (7) of the indirect set with its
alpha protection lowered by 20 % (:data:`KH_SCAN`), the setting that missed with the gains of round 2.
:func:`run_inprocess` is the same practical run on the in-process maths, for fast searches and the
cheap +-20 % test.

:func:`pitch_rate_bound` is the physical bound: the largest nose-up q0 from which the plant alone,
with the elevator held at full nose-down from t = 0, brings q back below 0 before alpha leaves the
trimmable range (any controller with 30 deg of elevator can do no better).

Run ``python -m cosim.studies.practical_study --out docs/practical`` (``--jobs 2``; ``--quick`` for the
nominal and recovery cases only; ``--from-csv docs/practical/practical_study.csv`` re-renders the
tables without running).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from cosim.studies.global_claim import format_cell
from cosim.studies.scenario import PRACTICAL_SETTINGS

DEG = math.pi / 180.0
THETA0 = 3.5 * DEG
DE_MAX = 0.5236                   # rad: the plant's elevator limit
EH_NOMINAL, EV_NOMINAL = 0.1, 0.5   # ft, ft/s: nominal targets
EH_RECOVERY = 5.0                 # ft: recovery targets
TUMBLE = math.pi / 2
TRIM_PHI = 0.162                  # trim Phi at the initial flight condition (fmus.hfv_plant.model.trim)


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    gamma0: float = 0.0
    q0: float = 0.0
    stop: float = 60.0
    kind: str = "recovery"        # "nominal" | "recovery" | "long"
    theta0: float = THETA0

    def settings(self) -> Dict[str, float]:
        return {"plant.alpha0": self.theta0 - self.gamma0, "plant.gamma0": self.gamma0, "plant.q0": self.q0}


NOMINAL = Case("nominal", stop=100.0, kind="nominal")
RECOVERY = [Case("gamma0 = -0.024", -0.024), Case("gamma0 = -0.04", -0.04),
            Case("gamma0 = -0.03, q0 = -0.3", -0.03, -0.3), Case("q0 = +0.15", q0=0.15),
            Case("q0 = -0.4", q0=-0.4)]
LONG = [Case("gamma0 = -0.05", -0.05, stop=90.0, kind="long"), Case("gamma0 = -0.08", -0.08, stop=90.0, kind="long")]
DESIGNS = {"indirect": 1, "direct": 2}
VARIANTS = ("paper", "practical")
#: the bands and caps moved by +-20 % in the robustness runs (Phi_max: the PID's cap on Phi, 1.0 in the set)
MOVED = ("bl_tau", "bl_tau1", "gamma_d_max", "x2c_band", "x3c_max", "alpha_max", "Phi_max")
PHI_MAX = PRACTICAL_SETTINGS["pid.Phi_max"]
#: alpha ceiling scan: alpha_max [rad] with the x2c band top opened (0.3 rad), on the recovery cases it binds
ALPHA_SCAN = tuple(round(0.07 + 0.005 * i, 3) for i in range(12))
SCAN_CASES = (RECOVERY[0], RECOVERY[1], RECOVERY[2], LONG[1])
#: altitude-loop scan (indirect): (kh [1/s], ki [1/s^2]) of (7), alpha_max x 0.8, on SCAN_CASES
KH_SCAN = tuple((kh, ki) for kh in (0.5, 0.6, 0.75, 0.9) for ki in (0.1, 0.15, 0.2))


def run_one(case: Case, design: str, variant: str, step: float = 0.01, fmu_dir=None,
            options: Optional[Dict[str, object]] = None, keep_series: bool = False) -> Dict[str, object]:
    """One run through the FMUs and the master; the report row (and the series if asked)."""
    import cosim
    from cosim.errors import CosimError
    from cosim.recorder import MemoryRecorder

    settings = {"gndsc.design": DESIGNS[design], "plant.limits": True, **case.settings()}
    practical = variant == "practical"
    if options:  # explicit options: variant 0 with the options set one by one (robustness runs)
        gndsc, Phi_max = _split_pid_cap(options)
        settings.update({f"gndsc.{k}": v for k, v in gndsc.items()})
        settings.update({"pid.limits": True, "pid.Phi_max": Phi_max})
        practical = False
    rec = MemoryRecorder()
    rec.wants_all = True
    failure = None
    kw = {"fmu_dir": str(fmu_dir)} if fmu_dir is not None else {}
    try:
        cosim.run(step=step, stop=case.stop, set=settings, observers=[rec], keep=False, practical=practical, **kw)
    except CosimError as e:
        failure = str(e)
    data = rec.arrays()
    cols = {n.split(".", 1)[1]: data[:, 1 + i] for i, n in enumerate(rec.columns)
            if n in ("plant.alpha", "plant.gamma", "plant.theta", "plant.q", "plant.h", "plant.V",
                     "gndsc.delta_e", "gndsc.h_r", "pid.V_r")}
    t = data[:, 0]
    n = len(t)
    judged = _judge(case, step, t, cols, failure is None and bool(np.all(np.isfinite(data))))
    peak_alpha_deg = judged.pop("peak_alpha_deg")    # the row's column order: after min_h_loss
    row = dict(case=case.name, design=design, variant=variant, step=step, stop=case.stop,
               gamma0=case.gamma0, q0=case.q0, **judged,
               min_h_loss=float(case_h0() - np.min(cols["h"])) if n else math.nan,
               peak_alpha_deg=peak_alpha_deg, t_end=float(t[-1]) if n else 0.0,
               options=json.dumps(options) if options else "")
    out = {"row": row}
    if keep_series:
        out["series"] = {"t": t, "delta_e": cols["delta_e"] if n else np.zeros(1), "h": cols["h"],
                         "h_r": cols["h_r"]}
    return out


def _judge(case: Case, step: float, t, cols: Dict[str, np.ndarray], finite: bool) -> Dict[str, object]:
    """The targets of a run from its series (``cols``: alpha, gamma, theta, q, h, V, delta_e, h_r, V_r
    on the grid ``t``); ``finite``: the run ended without error and every recorded value is finite."""
    from cosim.studies.global_claim import reentry_time

    n = len(t)
    completed = n > 0 and abs(t[-1] - case.stop) < 0.5 * step
    peak_alpha = float(np.max(np.abs(cols["alpha"]))) if n else math.nan
    bounded = bool(completed and finite and peak_alpha < TUMBLE)
    t_re = reentry_time(t, cols["gamma"], cols["theta"], cols["q"]) if bounded else math.inf
    de = cols["delta_e"] if n else np.zeros(1)
    e_h = float(cols["h"][-1] - cols["h_r"][-1]) if n else math.nan
    e_V = float(cols["V_r"][-1] - cols["V"][-1]) if n else math.nan
    peak_de = float(np.max(np.abs(de)))
    if case.kind == "nominal":
        target = bool(bounded and peak_de <= DE_MAX + 1e-12 and abs(e_h) <= EH_NOMINAL and abs(e_V) <= EV_NOMINAL)
    elif case.kind == "long":
        target = bool(bounded and abs(e_h) <= EH_RECOVERY)
    else:
        target = bool(bounded and math.isfinite(t_re) and abs(e_h) <= EH_RECOVERY)
    return dict(bounded=bounded, target=target, t_re=t_re, e_h=e_h, e_V=e_V, peak_de_deg=peak_de / DEG,
                tv_de=float(np.sum(np.abs(np.diff(de)))), peak_alpha_deg=peak_alpha / DEG)


def run_inprocess(case: Case, design: str, options: Dict[str, object], step: float = 0.01) -> Dict[str, object]:
    """The practical run of :func:`run_one` on the in-process maths (:mod:`cosim.studies.inprocess`,
    no FMI; the master reproduces it to rounding): variant 0 with ``options`` set, PID limited to
    Phi <= ``options["Phi_max"]`` (default 1.0) with anti-windup. The plant's actuator limits are not
    needed there: the options clip delta_e to +-0.5236 rad inside the controller and the PID keeps Phi
    in [0, Phi_max]. For fast searches and the cheap +-20 % test; the row has the keys of
    :func:`run_one` that the targets use."""
    from cosim.studies.inprocess import simulate, with_params
    from fmus.velocity_pid.pid import PidGains

    gndsc, Phi_max = _split_pid_cap(options)
    g = with_params(design=DESIGNS[design], **gndsc)
    x0 = (7850.0, case_h0(), case.theta0 - case.gamma0, case.gamma0, case.q0)
    o = simulate(H=step, stop=case.stop, gndsc=g, x0=x0, pid=PidGains(limits=True, Phi_max=Phi_max))
    finite = all(np.all(np.isfinite(v)) for v in o.values())
    return dict(case=case.name, design=design, **_judge(case, step, o["time"], o, finite))


def _split_pid_cap(options: Dict[str, object]):
    """(the controller's options, the PID's cap on Phi): ``options`` without and its ``Phi_max``
    (default: the practical set's)."""
    gndsc = dict(options)
    return gndsc, gndsc.pop("Phi_max", PHI_MAX)


def case_h0() -> float:
    return 86000.0


def PRACTICAL_OPTIONS(design: str) -> Dict[str, object]:
    from fmus.gndsc_controller.gndsc import PRACTICAL

    return PRACTICAL[DESIGNS[design]]


def moved_names(design: str) -> List[str]:
    """The bands and caps of :data:`MOVED` in the design's practical set (the x2c band and the PID's
    cap on Phi always; the others where the set has them on)."""
    return [m for m in MOVED if m in ("x2c_band", "Phi_max") or PRACTICAL_OPTIONS(design).get(m)]


def moved_options(design: str, name: str, factor: float) -> Dict[str, object]:
    """The practical set of the design with one band or cap scaled by ``factor``."""
    from fmus.gndsc_controller.gndsc import PRACTICAL

    o = dict(PRACTICAL[DESIGNS[design]])
    if name == "Phi_max":  # the PID's cap (a setting of the set, not a controller option)
        o["Phi_max"] = PHI_MAX * factor
    elif name == "x2c_band":  # the band scaled about its centre-independent ends: both ends times factor
        o["x2c_band_lo"] *= factor
        o["x2c_band_hi"] *= factor
    else:
        o[name] *= factor
    return o


def pitch_rate_bound(Phi: float, gamma0: float = 0.0, tol: float = 1e-3) -> float:
    """Largest nose-up q0 [rad/s] from the paper's initial attitude (theta0 = 3.5 deg) that full
    nose-down elevator (+30 deg) held from t = 0, with Phi held, still recovers (:func:`recoverable`),
    by bisection on the plant model alone: no controller with 30 deg of elevator can do better."""
    def ok(q0):
        return recoverable(THETA0 - gamma0, gamma0, q0, Phi)

    lo, hi = 0.0, 2.0
    if not ok(1e-9):
        return 0.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def recoverable(alpha0: float, gamma0: float, q0: float, Phi: float = 0.162, H: float = 0.01,
                T: float = 20.0) -> bool:
    """Whether full nose-down elevator held from t = 0 (Phi held) recovers this initial state.

    Above ``a_max`` = :func:`max_trim_alpha` the pitch moment at full nose-down elevator is nose-up
    and grows with alpha, so ``alpha > a_max`` with ``q > 0`` is a runaway (failure); ``alpha <= a_max``
    with ``q <= 0`` is recovered (the moment is nose-down there)."""
    from fmus.hfv_plant.model import PlantParams, integrate

    coeffs = PlantParams().coefficients()
    a_max = max_trim_alpha(Phi)
    x = (7850.0, 86000.0, alpha0, gamma0, q0)
    for _ in range(int(round(T / H)) + 1):
        if x[2] > a_max and x[4] > 0.0:
            return False
        if x[2] <= a_max and x[4] <= 0.0:
            return True
        x = integrate(x, DE_MAX, Phi, H, 0.005, coeffs)
    return False


def feasibility_table() -> List[str]:
    """The global-claim cases with the physical test at the trim Phi and at Phi = 1.0."""
    from cosim.studies.global_claim import CASES

    out = ["| global-claim case | alpha0 [rad] | q0 [rad/s] | recoverable at trim Phi | at Phi = 1.0 |",
           "|---|---|---|---|---|"]
    for c in CASES:
        r0, r1 = recoverable(c.alpha0, c.gamma0, c.q0, TRIM_PHI), recoverable(c.alpha0, c.gamma0, c.q0, 1.0)
        out.append(f"| {c.name} | {c.alpha0:+.3f} | {c.q0:+.2f} | {'yes' if r0 else '**no**'} | "
                   f"{'yes' if r1 else '**no**'} |")
    return out + [""]


def max_trim_alpha(Phi: float) -> float:
    """Largest alpha whose pitch moment full nose-down elevator still cancels: Myy(alpha, +30 deg, Phi)
    = 0 on the initial flight condition (V = 7850 ft/s, h = 86000 ft), by bisection."""
    from fmus.hfv_plant.model import PlantParams, forces

    c = PlantParams().coefficients()

    def M(a):
        return forces(7850.0, 86000.0, a, DE_MAX, Phi, c)[3]

    lo, hi = 0.0, 0.5
    if M(lo) * M(hi) > 0:
        return math.nan
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if M(lo) * M(mid) <= 0 else (mid, hi)
    return 0.5 * (lo + hi)


def read_rows(path) -> List[Dict[str, object]]:
    """Rows of a practical_study.csv, typed as :func:`run_one` makes them."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    keys = lines[0].split(",")
    text = {"case", "design", "variant", "options", "moved"}
    rows = []
    for line in lines[1:]:
        r = {}
        for k, v in zip(keys, line.split(",")):
            if k in text:
                r[k] = v.replace(";", ",")
            elif v in ("True", "False"):
                r[k] = v == "True"
            elif v == "":
                r[k] = ""
            else:
                r[k] = float(v)
        rows.append(r)
    return rows


def campaign_table(runs: Dict[str, str]) -> List[str]:
    """Markdown rows comparing ``hfv-cosim campaign`` CSVs: {label: path of campaign.csv}."""
    from cosim.studies.campaign_report import read_csv

    out = ["| variant | runs | bounded | median e_h_max_settled [ft] (bounded runs) | max e_h_max_settled [ft] "
           "(bounded runs) | median e_h_final [ft] (bounded runs) |", "|---|---|---|---|---|---|"]
    for label, path in runs.items():
        rows = read_csv(path)
        b = [r for r in rows if r["bounded"] in (True, "True")]
        st = [float(r["e_h_max_settled"]) for r in b]
        fin = [float(r["e_h_final"]) for r in b]
        med = lambda v: f"{np.median(v):.3g}" if v else "-"  # noqa: E731
        out.append(f"| {label} | {len(rows)} | {len(b)} ({100.0 * len(b) / len(rows):.1f} %) | {med(st)} | "
                   f"{max(st):.3g} | {med(fin)} |" if st else f"| {label} | {len(rows)} | 0 | - | - | - |")
    return out + [""]


def _job(a, attempt=0):
    case, design, variant, step, fmu_dir, options = a
    return run_one(case, design, variant, step, fmu_dir, options)["row"]


def run_jobs(todo, jobs: int = 1) -> List[Dict[str, object]]:
    from cosim.studies.runner import run_all

    return run_all(_job, todo, backend="processes", jobs=jobs)


def cell(r) -> str:
    if not r["bounded"]:
        if r["t_end"] >= r["stop"] - 1e-9:
            return f"**tumbles** (peak alpha {format_cell(r['peak_alpha_deg'], 0)} deg, peak command {format_cell(r['peak_de_deg'], 0)} deg)"
        return f"**diverges** at {r['t_end']:.2f} s (the plant refused a step)"
    ev = f", e_V {format_cell(r['e_V'])} ft/s" if r.get("kind", "") == "nominal" or r["case"] == "nominal" else ""
    return (f"{'**meets**' if r['target'] else 'misses'}: e_h {format_cell(r['e_h'], 3)} ft{ev}, t_re {format_cell(r['t_re'], 1)} s, "
            f"peak {format_cell(r['peak_de_deg'], 1)} deg, TV {format_cell(r['tv_de'])} rad, h loss {format_cell(r['min_h_loss'], 0)} ft")


def table(rows, title: str) -> List[str]:
    out = [f"#### {title}", "", "| case | design | paper laws | practical variant |", "|---|---|---|---|"]
    for name in dict.fromkeys(r["case"] for r in rows):
        for d in DESIGNS:
            cs = {r["variant"]: r for r in rows if r["case"] == name and r["design"] == d}
            if not cs:
                continue
            out.append(f"| {name} | {d} | " + " | ".join(cell(cs[v]) if v in cs else "" for v in VARIANTS) + " |")
    return out + [""]


def robustness_table(rows) -> List[str]:
    out = ["| design | moved | factor | " + " | ".join(c.name for c in [NOMINAL] + RECOVERY + LONG) + " |",
           "|---|---|---|" + "---|" * (1 + len(RECOVERY) + len(LONG))]
    keys = dict.fromkeys((r["design"], r["moved"], r["factor"]) for r in rows)
    for d, m, f in keys:
        cells = []
        for c in [NOMINAL] + RECOVERY + LONG:
            r = next((r for r in rows if (r["design"], r["moved"], r["factor"], r["case"]) == (d, m, f, c.name)), None)
            cells.append("" if r is None else ("meets" if r["target"] else
                                               ("**misses**" if r["bounded"] else "**tumbles**")))
        out.append(f"| {d} | {m} | {f:g} | " + " | ".join(cells) + " |")
    return out + [""]


def tv_table(rows) -> List[str]:
    """Total variation of delta_e on the nominal case, each run beside the paper's direct design."""
    nom = {(r["design"], r["variant"]): r for r in rows if r["case"] == NOMINAL.name}
    ref = nom.get(("direct", "paper"))
    if ref is None or not ref["bounded"]:
        return []
    out = ["| nominal, H = 10 ms | TV of delta_e [rad] | / paper's direct design (aim <= 3) |", "|---|---|---|"]
    for (d, v), r in nom.items():
        tv = f"{r['tv_de']:.3g}" if r["bounded"] else "(tumbles)"
        ratio = f"{r['tv_de'] / ref['tv_de']:.2f}" if r["bounded"] else "-"
        out.append(f"| {d}, {v} | {tv} | {ratio} |")
    return out + [""]


def scan_options(design: str, alpha_max: float) -> Dict[str, object]:
    """The practical set with the alpha protection at ``alpha_max`` and the x2c band top opened."""
    return {**PRACTICAL_OPTIONS(design), "alpha_max": alpha_max, "x2c_band_hi": 0.3}


def kh_options(kh: float, ki: float) -> Dict[str, object]:
    """The indirect practical set with the altitude-loop gains of (7) at ``kh``, ``ki`` and the alpha
    protection lowered by 20 %."""
    o = PRACTICAL_OPTIONS("indirect")
    return {**o, "kh": kh, "ki": ki, "alpha_max": 0.8 * o["alpha_max"]}


def kh_table(rk) -> List[str]:
    """The altitude-loop scan: per (kh, ki), each case's final e_h."""
    out = ["| kh [1/s] | ki [1/s^2] | " + " | ".join(c.name for c in SCAN_CASES) + " |",
           "|---|---|" + "---|" * len(SCAN_CASES)]
    for kh, ki in KH_SCAN:
        cells = []
        for c in SCAN_CASES:
            r = next((r for r in rk if (r["kh"], r["ki"], r["case"]) == (kh, ki, c.name)), None)
            cells.append("" if r is None else "**tumbles**" if not r["bounded"] else
                         f"{'meets' if r['target'] else '**misses**'}: e_h {format_cell(r['e_h'], 1)} ft")
        if any(cells):
            out.append(f"| {kh:g} | {ki:g} | " + " | ".join(cells) + " |")
    return out + [""]


def scan_table(rs) -> List[str]:
    """The alpha-ceiling scan: per design and protection level, each case's final e_h and peak alpha."""
    out = ["| design | alpha_max [rad] | " + " | ".join(c.name for c in SCAN_CASES) + " |",
           "|---|---|" + "---|" * len(SCAN_CASES)]
    for d in DESIGNS:
        for a in ALPHA_SCAN:
            cells = []
            for c in SCAN_CASES:
                r = next((r for r in rs if (r["design"], r["scan"], r["case"]) == (d, a, c.name)), None)
                if r is None:
                    cells.append("")
                elif not r["bounded"]:
                    cells.append("**tumbles**")
                else:
                    cells.append(f"{'meets' if r['target'] else '**misses**'}: e_h {format_cell(r['e_h'], 1)} ft, "
                                 f"peak alpha {r['peak_alpha_deg'] * DEG:.3f} rad")
            if any(cells):
                out.append(f"| {d} | {a:.3f} | " + " | ".join(cells) + " |")
    return out + [""]


def robustness_summary(rr) -> List[str]:
    """One line per design: moved runs whose target holds, out of all, and which ones miss."""
    out = []
    for d in DESIGNS:
        rs = [r for r in rr if r["design"] == d]
        if not rs:
            continue
        bad = [f"{r['moved']} x {r['factor']:g}: {r['case']} ({'e_h ' + format_cell(r['e_h'], 1) + ' ft' if r['bounded'] else 'not bounded'})"
               for r in rs if not r["target"]]
        out.append(f"* {d}: {len(rs) - len(bad)} of {len(rs)} moved runs meet their target"
                   + (" (misses: " + "; ".join(bad) + ")" if bad else "") + ".")
    return out + [""]


def figure(out_dir: Path, design: str, case: Case = NOMINAL, fmu_dir=None) -> Path:
    """Elevator and altitude of both variants on one plot (limits on)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    h_lo = 85000.0
    for variant, style in (("paper", "-"), ("practical", "-")):
        s = run_one(case, design, variant, fmu_dir=fmu_dir, keep_series=True)["series"]
        if variant == "practical":
            h_lo = min(h_lo, float(np.min(s["h"])) - 200.0)
        a1.plot(s["t"], np.clip(s["delta_e"], -2, 2) / DEG, style, label=f"{variant} (commanded, clipped at +-115 deg in the plot)"
                if variant == "paper" else variant, lw=0.8)
        a2.plot(s["t"], s["h"], style, label=variant, lw=1.0)
    a2.plot(s["t"], s["h_r"], "k--", lw=0.8, label="h_r")
    for y in (-30, 30):
        a1.axhline(y, color="grey", lw=0.5, ls=":")
    a1.set_ylabel("delta_e [deg]")
    a1.legend(fontsize=8)
    a2.set_ylabel("h [ft]")
    a2.set_xlabel("t [s]")
    a2.set_ylim(h_lo, 87600)  # the paper's laws leave the plot when the vehicle tumbles
    a2.legend(fontsize=8)
    fig.suptitle(f"{design} design, {case.name}, plant actuator limits on, H = 10 ms")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"paper_vs_practical_{design}_{case.name.replace(' ', '').replace('=', '').replace(',', '_')}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim.studies.practical_study", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/practical", help="folder for practical_study.md, the CSV rows and figures")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--fmus", default=None)
    ap.add_argument("--quick", action="store_true", help="nominal and recovery cases at 10 ms only")
    ap.add_argument("--from-csv", default=None, help="re-render practical_study.md from a practical_study.csv")
    ap.add_argument("--figures", action="store_true", help="only the figures")
    a = ap.parse_args(argv)
    if a.fmus is None:  # the default FMU folder, rebuilt when older than fmus/ (as hfv-cosim run does)
        from cosim.build import DEFAULT_OUT
        from cosim.build import ensure_fmus
        from cosim.structure import load_system

        system, tmp = load_system(None)
        ensure_fmus(system, Path(DEFAULT_OUT), check_stale=True)
        if tmp is not None:
            tmp.cleanup()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.figures:
        for d in DESIGNS:
            print(figure(out, d, NOMINAL, a.fmus), file=sys.stderr)
        print(figure(out, "indirect", RECOVERY[1], a.fmus), file=sys.stderr)
        return 0
    md = ["# Paper laws vs practical variant (generated)", "",
          "Generated by `python -m cosim.studies.practical_study`; see `docs/results.md`. Plant actuator limits on in "
          "every run; `paper`: gndsc.variant = 0, PID unlimited; `practical`: `cosim.run(practical=True)`.", ""]
    bound = {P: pitch_rate_bound(P) for P in (TRIM_PHI, 0.5, 1.0, 1.5)}
    md += ["#### Physical pitch-rate bound (full nose-down elevator from t = 0, Phi held)", "",
           "| Phi | largest trimmable alpha at +30 deg [rad] | largest recoverable nose-up q0 [rad/s] |", "|---|---|---|"]
    md += [f"| {P:.3g} | {max_trim_alpha(P):.3f} | {b:.3f} |" for P, b in bound.items()] + [""]
    md += ["#### The global-claim cases against the same test (full nose-down from t = 0, Phi held)", ""]
    md += feasibility_table()
    if a.from_csv:
        all_rows = read_rows(a.from_csv)
        rows = [r for r in all_rows if r["step"] == 0.01 and not r.get("moved")]
        r20 = [r for r in all_rows if r["step"] == 0.02]
        rr = [r for r in all_rows if r.get("moved")]
        rows = [r for r in rows if r.get("scan", "") == "" and r.get("kh_scan", "") == ""]
        rs = [r for r in all_rows if r.get("scan", "") != ""]
        rk = [r for r in all_rows if r.get("kh_scan", "") != ""]
    else:
        cases10 = [NOMINAL] + RECOVERY + ([] if a.quick else LONG)
        todo = [(c, d, v, 0.01, a.fmus, None) for c in cases10 for d in DESIGNS for v in VARIANTS]
        rows = run_jobs(todo, a.jobs)
        all_rows, r20, rr, rs, rk = list(rows), [], [], [], []
        if not a.quick:
            todo = [(c, d, "practical", 0.02, a.fmus, None) for c in [NOMINAL] + RECOVERY for d in DESIGNS]
            r20 = run_jobs(todo, a.jobs)
            todo, tags = [], []
            for d in DESIGNS:
                for m in moved_names(d):
                    for f in (0.8, 1.2):
                        for c in [NOMINAL] + RECOVERY + LONG:
                            todo.append((c, d, "practical", 0.01, a.fmus, moved_options(d, m, f)))
                            tags.append((m, f))
            rr = run_jobs(todo, a.jobs)
            for r, (m, f) in zip(rr, tags):
                r["moved"], r["factor"] = m, f
            todo = [(c, d, "practical", 0.01, a.fmus, scan_options(d, x)) for d in DESIGNS for x in ALPHA_SCAN
                    for c in SCAN_CASES]
            rs = run_jobs(todo, a.jobs)
            for r, (_, d, _, _, _, o) in zip(rs, todo):
                r["scan"] = o["alpha_max"]
            todo = [(c, "indirect", "practical", 0.01, a.fmus, kh_options(kh, ki)) for kh, ki in KH_SCAN
                    for c in SCAN_CASES]
            rk = run_jobs(todo, a.jobs)
            for r, (kh, ki) in zip(rk, [g for g in KH_SCAN for _ in SCAN_CASES]):
                r["kh_scan"], r["kh"], r["ki"] = True, kh, ki
            all_rows += r20 + rr + rs + rk
    md += table(rows, "H = 10 ms")
    tv = tv_table(rows)
    if tv:
        md += ["#### Elevator activity (total variation of delta_e, sum |delta_e(k+1) - delta_e(k)|)", ""] + tv
    if r20:
        md += table(r20, "H = 20 ms (practical variant only; margin)")
    if rr:
        md += ["#### Robustness: each band / cap of the practical set moved by -20 % / +20 % (H = 10 ms)", "",
               f"`x2c_band`: both ends of the band times the factor; `Phi_max`: the PID's cap on Phi ({PHI_MAX} in the set). "
               "Each cell: the case's target met, "
               "missed (bounded) or not bounded.", ""]
        md += robustness_table(rr)
        md += robustness_summary(rr)
    if rs:
        md += ["#### The alpha ceiling: protection level alpha_max scanned, x2c band top opened to 0.3 rad (H = 10 ms)", "",
               "Each cell: the case's target (bounded, windows re-entered, |e_h(T)| <= 5 ft) and the peak alpha. "
               "The largest alpha full nose-down elevator trims is 0.119 rad at Phi = 1.0.", ""]
        md += scan_table(rs)
    if rk:
        md += ["#### Altitude-loop gains of (7), indirect set with alpha_max x 0.8 (H = 10 ms)", "",
               "kh, ki of (7) scanned (the paper's: 0.5, 0.1; the set's: "
               f"{PRACTICAL_OPTIONS('indirect')['kh']:g}, {PRACTICAL_OPTIONS('indirect')['ki']:g}) with the alpha "
               "protection lowered by 20 %. Each cell: the case's target and the final e_h.", ""]
        md += kh_table(rk)
    if a.from_csv:
        (out / "practical_study.md").write_text("\n".join(md) + "\n", encoding="utf-8")
        print("\n".join(md))
        return 0
    keys = list(dict.fromkeys(k for r in all_rows for k in r))
    with open(out / "practical_study.csv", "w", encoding="utf-8") as f:
        f.write(",".join(keys) + "\n")
        for r in all_rows:
            f.write(",".join(str(r.get(k, "")).replace(",", ";") for k in keys) + "\n")
    (out / "practical_study.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    for d in DESIGNS:
        print(figure(out, d, NOMINAL, a.fmus), file=sys.stderr)
    print(figure(out, "indirect", RECOVERY[1], a.fmus), file=sys.stderr)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
