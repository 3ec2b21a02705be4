"""Step-size sensitivity of the closed loop: how far the results depend on the steps.

Three ladders, each run through the fmpy master (:func:`cosim.run`) on the nominal scenario:

* ``communication``: every FMU at the communication step ``H`` (per-FMU steps as multiples of
  ``H`` or fixed), for each ``H`` of the ladder;
* ``controller``: the GNDSC controller's step alone (its sample time), the plant and the PID at the
  finest step of the ladder;
* ``plant``: the plant's internal RK4 substep ``dt_max`` at a fixed communication step.

Each run is recorded on one common output grid (multiples of the least common multiple of all the
steps, plus the stop time), and compared with the finest run of its ladder: max and RMS over time
of the difference of altitude, velocity, flight-path angle and elevator, over the whole run and
over the settled part (``t >= settle``). The observed order at a step uses that step and its two
neighbours (Richardson triple ``H_a < H_b < H_c``: ``|y_c - y_b| / |y_b - y_a| =
(H_c^p - H_b^p) / (H_b^p - H_a^p)`` solved for ``p``), which needs no exact solution; the error of
the finest run is then estimated as ``|y_1 - y_0| / ((H_1/H_0)^p - 1)``. A run *tracks* when it
completes, its states stay bounded (:data:`STATE_BOUNDS`) and the altitude tracking error
``|h - h_r|`` stays within ``track_bound`` (default :data:`TRACK_BOUND` ft) over the whole run.
"""
from __future__ import annotations

import csv
import math
import sys
import time as _time
from dataclasses import dataclass, field
from fractions import Fraction
from functools import partial
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from cosim.studies.runner import run_all
from cosim.studies.scenario import DESIGNS, SETTLE, STATE_BOUNDS

#: (name, column, unit, scale applied before reporting)
VARIABLES: Tuple[Tuple[str, str, str, float], ...] = (
    ("h", "plant.h", "ft", 1.0),
    ("V", "plant.V", "ft/s", 1.0),
    ("gamma", "plant.gamma", "rad", 1.0),
    ("delta_e", "gndsc.delta_e", "deg", 180.0 / math.pi),
)
RECORD = ["plant.h", "plant.V", "plant.gamma", "plant.alpha", "plant.q", "gndsc.delta_e", "gndsc.e_h"]
DEFAULT_STEPS = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05)
DEFAULT_DT_MAX = (0.0005, 0.001, 0.002, 0.005, 0.01)
DEFAULT_PLANT_STEP = 0.01  # the master's default communication step
DEFAULT_DT = 0.005  # the plant's default dt_max
TRACK_BOUND = 50.0  # ft, bound on |h - h_r| over the whole run
KINDS = ("communication", "controller", "plant")


# ---- one run -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One closed-loop run: base step, per-FMU steps, parameter settings."""

    step: float
    fmu_steps: Tuple[Tuple[str, float], ...]
    sets: Tuple[Tuple[str, object], ...]
    scheme: str
    stop: float
    output_interval: float

    def steps(self) -> int:
        return int(round(self.stop / self.step))


@dataclass
class Outcome:
    case: Case
    ok: bool
    message: str = ""
    time: Optional[np.ndarray] = None
    data: Dict[str, np.ndarray] = field(default_factory=dict)
    wall: float = 0.0
    bounded: bool = False
    max_e_h: float = math.nan
    tracks: bool = False


def run_case(case: Case, fmu_dir=None, track_bound: float = TRACK_BOUND) -> Outcome:
    """Run one case through the master; a failure (divergence, refused step) is an outcome, not an error."""
    import cosim
    from cosim.errors import CosimError

    t0 = _time.perf_counter()
    try:
        res = cosim.run(step=case.step, fmu_steps=dict(case.fmu_steps), scheme=case.scheme, stop=case.stop,
                        output_interval=case.output_interval, set=dict(case.sets), record=RECORD,
                        fmu_dir=fmu_dir)
    except CosimError as e:
        return Outcome(case, False, str(e), wall=_time.perf_counter() - t0)
    out = Outcome(case, True, wall=_time.perf_counter() - t0, time=np.array(res.time),
                  data={c: np.array(res[c]) for c in RECORD})
    finite = all(np.all(np.isfinite(v)) for v in out.data.values())
    out.bounded = finite and all(lo <= np.min(out.data[c]) and np.max(out.data[c]) <= hi
                                 for c, (lo, hi) in STATE_BOUNDS.items())
    out.max_e_h = float(np.max(np.abs(out.data["gndsc.e_h"]))) if finite else math.inf
    out.tracks = out.bounded and out.max_e_h <= track_bound
    if not out.bounded:
        out.message = "states left their bounds"
    elif not out.tracks:
        out.message = f"|h - h_r| up to {out.max_e_h:.3g} ft > {track_bound:g} ft"
    return out


def _run_one(case: Case, attempt: int, fmu_dir=None, track_bound: float = TRACK_BOUND) -> Outcome:
    """:func:`run_case` as a job of :func:`cosim.studies.runner.run_all`."""
    return run_case(case, fmu_dir, track_bound)


def _lcm(values: Sequence[float]) -> float:
    """Least common multiple of steps given in seconds (exact on a 1 ns grid)."""
    q = [Fraction(v).limit_denominator(10 ** 9) for v in values]
    # lcm of fractions a/b: lcm(a)/gcd(b)
    dens = [f.denominator for f in q]
    g = dens[0]
    for d in dens[1:]:
        g = math.gcd(g, d)
    nums = [f.numerator for f in q]
    m = nums[0]
    for n in nums[1:]:
        m = m * n // math.gcd(m, n)
    return float(Fraction(m, g))


# ---- ladders -----------------------------------------------------------------------------------
@dataclass
class Ladder:
    kind: str  # communication | controller | plant
    values: List[float]  # the step varied [s]
    cases: List[Case]
    outcomes: List[Optional[Outcome]] = field(default_factory=list)
    rows: List[dict] = field(default_factory=list)
    finest: Dict[str, Tuple[float, float, float]] = field(default_factory=dict)  # var: (max, rms, p used)
    largest_tracking: Optional[float] = None
    note: str = ""

    @property
    def label(self) -> str:
        return {"communication": "communication step H", "controller": "controller sample time",
                "plant": "plant dt_max"}[self.kind]


def _fmu_steps(spec: Mapping[str, str], H: float) -> Tuple[Tuple[str, float], ...]:
    """``{"gndsc": "2x"}`` -> 2*H; ``{"gndsc": "0.02"}`` -> 0.02 s."""
    out = []
    for name, text in spec.items():
        t = str(text).strip()
        out.append((name, float(t[:-1]) * H if t.endswith("x") else float(t)))
    return tuple(sorted(out))


def build_ladders(design: str = "indirect", steps: Sequence[float] = DEFAULT_STEPS,
                  controller_steps: Optional[Sequence[float]] = None,
                  dt_max: Sequence[float] = DEFAULT_DT_MAX, plant_step: float = DEFAULT_PLANT_STEP,
                  stop: float = 100.0, scheme: str = "dependency", fmu_steps: Mapping[str, str] = (),
                  switching: bool = True, kinds: Sequence[str] = KINDS, sets: Mapping[str, object] = (),
                  plant_dt: float = DEFAULT_DT) -> List[Ladder]:
    """The cases of each ladder, all on one common output grid."""
    steps = sorted(float(s) for s in steps)
    controller_steps = sorted(float(s) for s in (controller_steps or steps))
    dt_max = sorted(float(s) for s in dt_max)
    base = steps[0]
    common = {"gndsc.design": DESIGNS[design], **dict(sets or {})}
    if not switching:
        common["gndsc.switching"] = False
    grid_steps = []
    if "communication" in kinds:
        grid_steps += steps
    if "controller" in kinds:
        grid_steps += controller_steps + [base]
    if "plant" in kinds:
        grid_steps += [plant_step]
    interval = _lcm(grid_steps)
    fmu_steps = dict(fmu_steps or {})

    def case(H, fs=(), extra=None):
        s = dict(common)
        s.setdefault("plant.dt_max", plant_dt)
        s.update(extra or {})
        return Case(H, tuple(sorted(fs)), tuple(sorted(s.items())), scheme, float(stop), interval)

    ladders = []
    if "communication" in kinds:
        ladders.append(Ladder("communication", steps, [case(H, _fmu_steps(fmu_steps, H)) for H in steps]))
    if "controller" in kinds:
        ladders.append(Ladder("controller", controller_steps,
                              [case(base, () if c == base else (("gndsc", c),)) for c in controller_steps]))
    if "plant" in kinds:
        ladders.append(Ladder("plant", dt_max, [case(plant_step, (), {"plant.dt_max": d}) for d in dt_max]))
    return ladders


def run_ladders(ladders: Sequence[Ladder], fmu_dir=None, jobs: int = 1, progress: bool = False,
                track_bound: float = TRACK_BOUND, settle: float = SETTLE) -> List[Ladder]:
    """Run every distinct case once (in ``jobs`` processes), then analyse each ladder."""
    unique: List[Case] = []
    for lad in ladders:
        for c in lad.cases:
            if c not in unique:
                unique.append(c)
    # the longest runs first, so that two workers finish together
    unique.sort(key=lambda c: -c.steps())
    done: Dict[Case, Outcome] = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(c.steps() for c in unique), unit="step", unit_scale=True, file=sys.stderr,
                   desc=f"{len(unique)} runs", leave=False)
    def tick(done, total, outcome):
        if bar is not None:
            bar.update(outcome.case.steps())

    try:
        outcomes = run_all(partial(_run_one, fmu_dir=str(fmu_dir) if fmu_dir else None, track_bound=track_bound),
                           unique, backend="processes", jobs=jobs, progress=tick)
        done.update(zip(unique, outcomes))
    finally:
        if bar is not None:
            bar.close()
    for lad in ladders:
        lad.outcomes = [done[c] for c in lad.cases]
        analyse(lad, settle)
    return ladders


# ---- analysis ----------------------------------------------------------------------------------
def triple_order(d01: float, d12: float, h0: float, h1: float, h2: float) -> float:
    """Order p with ``d12/d01 = (h2^p - h1^p)/(h1^p - h0^p)`` (NaN when none in (0.01, 10))."""
    if not (d01 > 0 and d12 > 0 and math.isfinite(d01) and math.isfinite(d12)):
        return math.nan
    target = math.log(d12 / d01)

    def g(p):
        return math.log((h2 ** p - h1 ** p) / (h1 ** p - h0 ** p)) - target

    lo, hi = 0.01, 10.0
    glo, ghi = g(lo), g(hi)
    if glo * ghi > 0:
        return math.nan
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        gm = g(mid)
        if gm * glo > 0:
            lo, glo = mid, gm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _norms(d: np.ndarray) -> Tuple[float, float]:
    if d.size == 0:
        return math.nan, math.nan
    return float(np.max(np.abs(d))), float(np.sqrt(np.mean(d * d)))


def analyse(lad: Ladder, settle: float = SETTLE) -> Ladder:
    """Fill ``rows``, ``finest`` and ``largest_tracking`` of a ladder whose outcomes are in."""
    outs = lad.outcomes
    ref = outs[0]
    rows = []
    usable = [o is not None and o.ok and o.bounded for o in outs]
    t = ref.time if usable[0] else None
    # the settled window t >= settle; empty when the run stops before it (the settled columns then
    # stay empty, never the whole-run values again)
    settled = (t >= settle - 1e-9) if t is not None else None
    any_settled = settled is not None and bool(np.any(settled))

    def series(o, col, scale):
        return o.data[col] * scale

    for k, (v, o) in enumerate(zip(lad.values, outs)):
        row = {"kind": lad.kind, "step": v, "ok": bool(o.ok), "bounded": bool(o.bounded), "tracks": bool(o.tracks),
               "max_e_h": o.max_e_h, "wall_s": o.wall, "message": o.message}
        for name, col, unit, scale in VARIABLES:
            if usable[0] and usable[k] and len(o.time) == len(t) and np.allclose(o.time, t, atol=1e-9):
                d = series(o, col, scale) - series(ref, col, scale)
                row[f"{name}_max"], row[f"{name}_rms"] = _norms(d)
                row[f"{name}_max_settled"], row[f"{name}_rms_settled"] = _norms(d[settled])
            else:
                for s in ("max", "rms", "max_settled", "rms_settled"):
                    row[f"{name}_{s}"] = math.nan
            row[f"{name}_p"] = math.nan
            row[f"{name}_p_settled"] = math.nan
        rows.append(row)
    # orders from neighbouring triples, on the max norm of the neighbour differences
    for k in range(1, len(outs) - 1):
        if not (usable[k - 1] and usable[k] and usable[k + 1]):
            continue
        h0, h1, h2 = lad.values[k - 1], lad.values[k], lad.values[k + 1]
        for name, col, unit, scale in VARIABLES:
            a, b, c = (series(outs[j], col, scale) for j in (k - 1, k, k + 1))
            rows[k][f"{name}_p"] = triple_order(np.max(np.abs(b - a)), np.max(np.abs(c - b)), h0, h1, h2)
            if any_settled:
                rows[k][f"{name}_p_settled"] = triple_order(np.max(np.abs((b - a)[settled])),
                                                            np.max(np.abs((c - b)[settled])), h0, h1, h2)
    # Richardson estimate of the error of the finest run
    lad.finest = {}
    if len(outs) >= 2 and usable[0] and usable[1]:
        r = lad.values[1] / lad.values[0]
        for name, col, unit, scale in VARIABLES:
            p = rows[1][f"{name}_p"] if len(rows) > 2 else math.nan
            p_used = p if (math.isfinite(p) and 0.3 <= p <= 4.0) else 1.0
            d = series(outs[1], col, scale) - series(ref, col, scale)
            mx, rms = _norms(d)
            f = r ** p_used - 1.0
            lad.finest[name] = (mx / f, rms / f, p_used)
    # largest step up to which every run tracks
    lad.largest_tracking = None
    for v, o in zip(lad.values, outs):
        if not o.tracks:
            break
        lad.largest_tracking = v
    lad.rows = rows
    return lad


# ---- reporting ---------------------------------------------------------------------------------
def _g(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def _ms(x: float) -> str:
    return f"{x * 1e3:g}"


def table(lad: Ladder, markdown: bool = False) -> str:
    """The ladder's table: errors against the finest run, orders, tracking."""
    head = [f"{lad.label} [ms]"]
    for name, col, unit, scale in VARIABLES:
        head += [f"{name} max [{unit}]", f"{name} rms"]
    head += ["delta_e max t>=settle", "p(h)", "p(V)", "p(gamma)", "p(delta_e)", "max|h-h_r| [ft]", "tracks"]
    lines = []
    for row in lad.rows:
        if not row["ok"]:
            cells = [_ms(row["step"])] + ["-"] * (len(head) - 3) + ["-", "failed"]
        else:
            cells = [_ms(row["step"]) + (" (ref)" if row is lad.rows[0] else "")]
            for name, *_ in VARIABLES:
                cells += [_g(row[f"{name}_max"]), _g(row[f"{name}_rms"])]
            cells += [_g(row["delta_e_max_settled"])]
            cells += [_g(row[f"{n}_p"], 2) for n in ("h", "V", "gamma", "delta_e")]
            cells += [_g(row["max_e_h"]), "yes" if row["tracks"] else "no"]
        lines.append(cells)
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(c) + " |" for c in lines]
        return "\n".join(out)
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(head)]
    fmt = "  ".join("{:>%d}" % w for w in widths)
    return "\n".join([fmt.format(*head)] + [fmt.format(*c) for c in lines])


def summary_lines(lad: Ladder) -> List[str]:
    out = []
    if lad.finest:
        parts = []
        for name, col, unit, scale in VARIABLES:
            mx, rms, p = lad.finest[name]
            parts.append(f"{name} {_g(mx)} {unit} (rms {_g(rms)}, p = {p:.2f})")
        out.append(f"Richardson estimate of the error of the finest run ({_ms(lad.values[0])} ms): " + "; ".join(parts))
    if lad.largest_tracking is None:
        out.append("the loop does not track at any step of the ladder")
    else:
        out.append(f"largest {lad.label} at which the loop still tracks: {_ms(lad.largest_tracking)} ms"
                   + ("" if lad.largest_tracking == lad.values[-1] else
                      f" (next: {_ms(lad.values[lad.values.index(lad.largest_tracking) + 1])} ms, "
                      f"{lad.outcomes[lad.values.index(lad.largest_tracking) + 1].message or 'failed'})"))
    for row, o in zip(lad.rows, lad.outcomes):
        if not o.ok:
            out.append(f"  {_ms(row['step'])} ms: {o.message.splitlines()[0][:200]}")
    return out


def dominance(ladders: Sequence[Ladder], H: float = DEFAULT_PLANT_STEP, dt: float = DEFAULT_DT) -> List[str]:
    """Which of the three errors dominates at the default settings (H, controller at H, dt_max = dt)."""
    by = {lad.kind: lad for lad in ladders}
    picks = []
    for kind, v in (("communication", H), ("controller", H), ("plant", dt)):
        lad = by.get(kind)
        if lad is None:
            continue
        idx = [k for k, x in enumerate(lad.values) if abs(x - v) <= 1e-12]
        if not idx:
            continue
        picks.append((kind, v, lad.rows[idx[0]]))
    if not picks:
        return []
    out = [f"error at the default settings (communication and controller at {_ms(H)} ms, plant dt_max {_ms(dt)} ms), "
           "max over the run against the finest run of each ladder:"]
    for name, col, unit, scale in VARIABLES:
        vals = [(kind, row[f"{name}_max"]) for kind, v, row in picks]
        finite = [x for x in vals if math.isfinite(x[1])]
        top = max(finite, key=lambda x: x[1])[0] if finite else "-"
        out.append(f"  {name} [{unit}]: " + ", ".join(f"{k} {_g(x)}" for k, x in vals) + f" -> {top} dominates")
    return out


def write_csv(ladders: Sequence[Ladder], path, design: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(ladders[0].rows[0].keys())
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["design"] + keys)
        for lad in ladders:
            for row in lad.rows:  # a settled column without a settled window is empty
                w.writerow([design] + ["" if k.endswith("_settled") and isinstance(row[k], float)
                                       and math.isnan(row[k]) else row[k] for k in keys])
    return path


def plot(ladders: Sequence[Ladder], path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 2, figsize=(10, 8))
    styles = {"communication": ("o-", "C0"), "controller": ("s-", "C1"), "plant": ("^-", "C2")}
    for ax, (name, col, unit, scale) in zip(axes.flat, VARIABLES):
        for lad in ladders:
            xs = np.array(lad.values[1:])
            ys = np.array([row[f"{name}_max"] for row in lad.rows[1:]])
            m = np.isfinite(ys) & (ys > 0)
            if np.any(m):
                ax.loglog(xs[m] * 1e3, ys[m], styles[lad.kind][0], color=styles[lad.kind][1], label=lad.label)
            if name == "delta_e":
                ys2 = np.array([row["delta_e_max_settled"] for row in lad.rows[1:]])
                m2 = np.isfinite(ys2) & (ys2 > 0)
                if np.any(m2):
                    ax.loglog(xs[m2] * 1e3, ys2[m2], styles[lad.kind][0].replace("-", "--"),
                              color=styles[lad.kind][1], alpha=0.6, label=f"{lad.label}, t >= settle")
        # slope-one guide through the first communication point
        com = [lad for lad in ladders if lad.kind == "communication"]
        if com and len(com[0].rows) > 1 and math.isfinite(com[0].rows[1][f"{name}_max"]):
            x0, y0 = com[0].values[1], com[0].rows[1][f"{name}_max"]
            xs = np.array([com[0].values[1], com[0].values[-1]])
            ax.loglog(xs * 1e3, y0 * xs / x0, ":", color="gray", label="slope 1")
        ax.set_xlabel("step [ms]")
        ax.set_ylabel(f"max |{name} - {name}_finest| [{unit}]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"step-size sensitivity{': ' + title if title else ''}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sensitivity(design: str = "indirect", *, fmu_dir=None, jobs: int = 1, progress: bool = False,
                track_bound: float = TRACK_BOUND, settle: float = SETTLE, **kw) -> List[Ladder]:
    """Build and run the ladders of one design; see :func:`build_ladders` for the settings."""
    return run_ladders(build_ladders(design, **kw), fmu_dir=fmu_dir, jobs=jobs, progress=progress,
                       track_bound=track_bound, settle=settle)


# ---- command line: hfv-cosim sensitivity ---------------------------------------------------------
def _floats(text: str) -> List[float]:
    return [float(x) for x in text.replace(" ", "").split(",") if x]


def add_subcommand(sub) -> None:
    """Add ``sensitivity`` to the subparsers of ``hfv-cosim``."""
    p = sub.add_parser("sensitivity", help="step-size sensitivity over communication, controller and plant steps",
                       description="Run the nominal closed loop over ladders of steps and report, for each step, "
                       "the error of h, V, gamma and delta_e against the finest run (max and RMS over time), the "
                       "observed order (Richardson triple of neighbouring steps), a Richardson estimate of the "
                       "finest run's error and the largest step at which the loop still tracks.")
    p.add_argument("--design", choices=("indirect", "direct", "both"), default="both", help="GNDSC design (default both)")
    p.add_argument("--no-switching", action="store_true", help="gndsc.switching = false (NN always on)")
    p.add_argument("--steps", type=_floats, default=list(DEFAULT_STEPS), metavar="H1,H2,...",
                   help="communication steps [s] (default 0.001,0.002,0.005,0.01,0.02,0.05)")
    p.add_argument("--controller-steps", type=_floats, metavar="H1,H2,...",
                   help="controller sample times [s], multiples of the finest --steps (default: --steps)")
    p.add_argument("--dt-max", type=_floats, default=list(DEFAULT_DT_MAX), metavar="D1,D2,...",
                   help="plant RK4 substeps [s] (default 0.0005,0.001,0.002,0.005,0.01)")
    p.add_argument("--plant-step", type=float, default=DEFAULT_PLANT_STEP, metavar="H",
                   help="communication step of the dt_max ladder [s] (default 0.01)")
    p.add_argument("--stop", type=float, default=100.0, metavar="T", help="stop time [s] (default 100)")
    p.add_argument("--scheme", choices=("dependency", "jacobi", "gauss-seidel"), default="dependency",
                   help="master scheme for every run (default dependency)")
    p.add_argument("--fmu-step", action="append", metavar="INSTANCE=K x|H",
                   help="step of one instance in the communication ladder: 'gndsc=2x' (2 x each H) or "
                   "'gndsc=0.02' (fixed, seconds); repeatable")
    p.add_argument("--only", metavar="KINDS", default=",".join(KINDS),
                   help="ladders to run, comma list of communication, controller, plant (default all)")
    p.add_argument("--set", action="append", metavar="INSTANCE.VAR=VALUE", help="parameter value for every run")
    p.add_argument("--track-bound", type=float, default=TRACK_BOUND, metavar="FT",
                   help=f"bound on |h - h_r| for 'tracks' [ft] (default {TRACK_BOUND:g})")
    p.add_argument("--settle", type=float, default=SETTLE, metavar="T",
                   help=f"start of the settled window for the t >= T errors [s] (default {SETTLE:g})")
    p.add_argument("--fmus", metavar="DIR", help="folder with the FMU files (default build/fmus, built when missing)")
    p.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="without --fmus: 3 runs the FMI 3.0 set in build/fmus3 (default 2: build/fmus)")
    p.add_argument("--jobs", type=int, default=2, metavar="N", help="runs in parallel processes (default 2)")
    p.add_argument("--out", default="out/sensitivity", metavar="DIR", help="CSV and PNG folder (default out/sensitivity)")
    p.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=command)


def command(args) -> int:
    from cosim.errors import CosimError
    from cosim.settings import split_assignment

    kinds = [k.strip() for k in args.only.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    try:
        fmu_steps = dict(split_assignment(t, "--fmu-step", expected="INSTANCE=Kx or INSTANCE=H")
                         for t in args.fmu_step or [])
        sets = dict(split_assignment(t, "--set", dotted=True) for t in args.set or [])
    except CosimError as e:
        print(f"hfv-cosim sensitivity: error: {e}", file=sys.stderr)
        return 2
    if bad or not kinds:
        print(f"hfv-cosim sensitivity: error: --only {args.only}: expected some of {', '.join(KINDS)}", file=sys.stderr)
        return 2
    if len(args.steps) < 2 or any(not (s > 0 and math.isfinite(s)) for s in args.steps + args.dt_max):
        print("hfv-cosim sensitivity: error: --steps needs at least two steps > 0", file=sys.stderr)
        return 2
    fmu_dir = args.fmus
    try:
        if fmu_dir is None:
            from cosim.build import ensure_default_fmus

            fmu_dir = ensure_default_fmus(args.fmi_version)
        else:
            from cosim.build import check_fmu_dir
            from cosim.structure import load_system

            check_fmu_dir(load_system(None)[0], Path(fmu_dir))
    except CosimError as e:
        print(f"hfv-cosim sensitivity: error: {e}", file=sys.stderr)
        return 2
    designs = ["indirect", "direct"] if args.design == "both" else [args.design]
    out = Path(args.out)
    progress = not args.quiet and sys.stderr.isatty()
    for design in designs:
        label = design + ("" if not args.no_switching else ", no switching")
        t0 = _time.perf_counter()
        try:
            lads = build_ladders(design, steps=args.steps, controller_steps=args.controller_steps, dt_max=args.dt_max,
                                 plant_step=args.plant_step, stop=args.stop, scheme=args.scheme, fmu_steps=fmu_steps,
                                 switching=not args.no_switching, kinds=kinds, sets=sets)
            print(f"hfv-cosim sensitivity: {label} design, {args.stop:g} s, scheme {args.scheme}, "
                  f"common grid {lads[0].cases[0].output_interval:g} s", file=sys.stderr)
            run_ladders(lads, fmu_dir=fmu_dir, jobs=args.jobs, progress=progress, track_bound=args.track_bound,
                        settle=args.settle)
        except (CosimError, ValueError) as e:
            print(f"hfv-cosim sensitivity: error: {e}", file=sys.stderr)
            return 2
        print(f"\n## {label} design, {args.stop:g} s, scheme {args.scheme} "
              f"({_time.perf_counter() - t0:.0f} s wall time)")
        for lad in lads:
            print(f"\n{lad.label} ladder"
                  + {"communication": "" + (f" (per-FMU: {fmu_steps})" if fmu_steps else ""),
                     "controller": f" (plant and PID at {_ms(lad.cases[0].step)} ms)",
                     "plant": f" (communication step {_ms(lad.cases[0].step)} ms)"}[lad.kind]
                  + "; errors against the finest run, max and rms over time; "
                  f"delta_e also over t >= {args.settle:g} s:\n")
            print(table(lad, markdown=args.markdown))
            print()
            for line in summary_lines(lad):
                print(line)
        lines = dominance(lads)
        if lines:
            print()
            print("\n".join(lines))
        stem = f"sensitivity_{design}{'_noswitch' if args.no_switching else ''}"
        c = write_csv(lads, out / f"{stem}.csv", design)
        f = plot(lads, out / f"{stem}.png", title=label + " design")
        print(f"\nwritten: {c}, {f}")
    return 0
