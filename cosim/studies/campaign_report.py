"""Campaign report: the summary rows as CSV (written and read back), figures and summary lines."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from cosim.errors import CosimError


#: summary columns of a row, after ``run``, ``status``, ``attempts`` and the parameter columns
METRICS = ("t_end", "e_h_final", "e_V_final", "e_h_max_settled", "delta_e_peak", "Phi_peak",
           "m1_back", "m3_back", "bounded", "failure", "reason")
COLUMNS_DOC = {
    "run": "index of the run in the run list (0-based)",
    "status": "ok (the run reached the stop time) or failed",
    "attempts": "how many times the run was started (> 1 after a worker died and it was retried)",
    "INSTANCE.VAR": "one column per parameter set in the run (--set, --grid, sampled)",
    "t_end": "time reached [s]: the stop time, or the time of the failure when known",
    "e_h_final": "|e_h| = |h - h_r| at the end [ft]",
    "e_V_final": "|e_V| = |V_r - V| at the end [ft/s]",
    "e_h_max_settled": "max |e_h| over t >= settle [ft]",
    "delta_e_peak": "max |delta_e| over the run [rad]",
    "Phi_peak": "max |Phi| over the run [1]",
    "m1_back": "time from which gndsc.m1 >= 0.999 to the end [s] (the start time if it never dropped; "
               "empty if below at the end)",
    "m3_back": "the same for gndsc.m3 [s]",
    "bounded": "True if the run completed, every recorded signal stayed finite and the states stayed "
               "within STATE_BOUNDS",
    "failure": "empty, or the kind: out of bounds, fmu discard|error|fatal, killed worker, error",
    "reason": "why the run failed or is not bounded (the master's one-line error, the KilledWorker text, "
              "or the first state out of bounds)",
}


# ---- output ------------------------------------------------------------------------------------
def columns_of(rows: Sequence[dict]) -> List[str]:
    params = []
    for r in rows:
        for k in r:
            if k not in params and k not in ("run", "status", "attempts") and k not in METRICS:
                params.append(k)
    return ["run", "status", "attempts"] + params + list(METRICS)


def case_columns(cases: Sequence[dict]) -> List[str]:
    """The columns of a campaign over ``cases`` (what :func:`columns_of` gives for all its rows),
    known before any run: a partial CSV has the same header as the complete one."""
    return columns_of([c["set"] for c in cases])


def cell(v) -> str:
    """A value as written in the CSV (floats with repr precision, NaN as empty)."""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def _line(row: dict, cols: Sequence[str]) -> List[str]:
    return [cell(row.get(c, "")) for c in cols]


def write_csv(rows: Sequence[dict], path, columns: Optional[Sequence[str]] = None) -> Path:
    """One row per run, the columns of :func:`columns_of` (or ``columns``; numbers with repr
    precision; NaN as empty)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = list(columns) if columns is not None else columns_of(rows)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(_line(r, cols))
    return path


class CsvAppender:
    """The CSV written as the rows come (a header, then one flushed line per row, in arrival order):
    an interrupted campaign leaves the rows it completed."""

    def __init__(self, path, columns: Sequence[str], rows: Sequence[dict] = ()):
        self.path = Path(path)
        self.columns = list(columns)
        write_csv(rows, self.path, self.columns)

    def add(self, row: dict) -> None:
        buf = io.StringIO()
        csv.writer(buf).writerow(_line(row, self.columns))
        with open(self.path, "a", newline="") as f:
            f.write(buf.getvalue())
            f.flush()


def _typed(k: str, v: str):
    if k in ("status", "failure", "reason"):
        return v
    if k == "bounded":
        return v == "True"
    if v == "":
        return math.nan
    try:
        return int(v)
    except ValueError:
        return float(v) if v not in ("True", "False") else v == "True"


def read_csv(path) -> List[dict]:
    """Rows of :func:`write_csv` back, numbers as floats/ints, bounded as bool, empty as NaN."""
    with open(path, newline="") as f:
        return [{k: _typed(k, v) for k, v in r.items()} for r in csv.DictReader(f)]


def resume_rows(path, cases: Sequence[dict], stop: Optional[float] = None) -> List[dict]:
    """The rows of an interrupted campaign's CSV that belong to ``cases``, sorted by run, typed as
    :func:`read_csv` does. The header must be this campaign's (:func:`case_columns`) and every
    row's parameters the values of its case (and a completed run's ``t_end`` the ``stop`` time,
    when given); a line cut short (the process was killed while writing
    it) is dropped; a run present twice counts once."""
    cols = case_columns(cases)
    by_run = {c["run"]: c for c in cases}
    where = f"--resume: {path}"
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    if not lines or lines[0] != cols:
        raise CosimError(f"{where} has other columns than this campaign ({', '.join(lines[0]) if lines else 'empty'}); "
                         "same options as the interrupted campaign, or another --out")
    params = cols[3:len(cols) - len(METRICS)]
    rows: Dict[int, dict] = {}
    for n, line in enumerate(lines[1:], 2):
        if len(line) != len(cols):
            continue
        try:
            run = int(line[0])
        except ValueError:
            continue
        if run not in by_run:
            raise CosimError(f"{where} line {n}: run {run} is not in this campaign (runs 0 to {len(cases) - 1})")
        case = by_run[run]["set"]
        for c, text in zip(params, line[3:]):
            want = cell(case[c]) if c in case else ""
            if text != want:
                raise CosimError(f"{where} line {n}: run {run} has {c} = {text or 'nothing'}, this campaign's run "
                                 f"{run} has {want or 'nothing'} (other options? the same as the interrupted "
                                 "campaign, or another --out)")
        row = {k: _typed(k, v) for k, v in zip(cols, line)}
        if stop is not None and row["status"] == "ok" and row["t_end"] != stop:
            raise CosimError(f"{where} line {n}: run {run} ran to t = {line[cols.index('t_end')]} s, this campaign "
                             f"to --stop {stop:g} s (the same options as the interrupted campaign, or another --out)")
        rows.setdefault(run, row)
    return [rows[k] for k in sorted(rows)]


def varied(rows: Sequence[dict]) -> List[str]:
    """Parameter columns whose value differs between runs."""
    out = []
    for c in columns_of(rows)[3:-len(METRICS)]:
        vals = {repr(r.get(c)) for r in rows}
        if len(vals) > 1:
            out.append(c)
    return out


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_campaign(rows: Sequence[dict], out_dir, title: str = "") -> List[Path]:
    """``campaign.png``: final |e_h| and max settled |e_h| against each varied parameter (bounded runs
    as dots, unbounded as crosses, failed runs as ticks on the axis); ``histograms.png``: final |e_h|,
    |e_V|, peak |delta_e| of the completed runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    params = varied(rows)[:6]
    ok = [r for r in rows if r["status"] == "ok"]
    if params:
        metrics = [("e_h_final", "final |e_h| [ft]"), ("e_h_max_settled", "max |e_h|, t >= settle [ft]"),
                   ("e_V_final", "final |e_V| [ft/s]")]
        fig, axes = plt.subplots(len(metrics), len(params), figsize=(3.2 * len(params) + 1, 2.6 * len(metrics)),
                                 squeeze=False, sharex="col")
        for j, p in enumerate(params):
            for i, (m, label) in enumerate(metrics):
                ax = axes[i, j]
                for bounded, marker, color in ((True, "o", "tab:blue"), (False, "x", "tab:red")):
                    pts = [(float(r[p]), r[m]) for r in ok if r["bounded"] == bounded and isinstance(r.get(p), (int, float))
                           and r[m] == r[m]]
                    if pts:
                        ax.scatter(*zip(*pts), marker=marker, s=14, color=color,
                                   label="bounded" if bounded else "not bounded")
                bad = [float(r[p]) for r in rows if r["status"] != "ok" and isinstance(r.get(p), (int, float))]
                if bad:
                    ax.plot(bad, [0] * len(bad), "|", color="k", markersize=12, transform=ax.get_xaxis_transform(),
                            label="failed")
                if any(r[m] > 0 for r in ok if r[m] == r[m]):
                    ax.set_yscale("log")
                ax.grid(True, alpha=0.3)
                if j == 0:
                    ax.set_ylabel(label)
                if i == len(metrics) - 1:
                    ax.set_xlabel(p)
        axes[0, 0].legend(fontsize="small", loc="best")
        fig.suptitle(f"Campaign: {len(rows)} runs, {len(rows) - len(ok)} failed{' - ' + title if title else ''}")
        written.append(_save(plt, fig, out_dir / "campaign.png"))
    hist = [("e_h_final", "final |e_h| [ft]"), ("e_V_final", "final |e_V| [ft/s]"),
            ("delta_e_peak", "peak |delta_e| [rad]")]
    fig, axes = plt.subplots(1, len(hist), figsize=(11, 3.2), squeeze=False)
    for ax, (m, label) in zip(axes[0], hist):
        vals = [r[m] for r in ok if r[m] == r[m] and math.isfinite(r[m])]
        if vals:
            ax.hist(vals, bins=min(30, max(5, len(vals) // 3)))
        ax.set_xlabel(label)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("runs")
    fig.suptitle(f"Completed runs: {len(ok)} of {len(rows)}{' - ' + title if title else ''}")
    written.append(_save(plt, fig, out_dir / "histograms.png"))
    return written


def summary_lines(rows: Sequence[dict]) -> List[str]:
    """Counts (runs, completed, bounded, failed by kind with the first reason) and error ranges."""
    n = len(rows)
    ok = [r for r in rows if r["status"] == "ok"]
    bounded = sum(1 for r in rows if r["bounded"])
    lines = [f"{n} runs: {len(ok)} completed, {bounded} bounded, {n - len(ok)} failed"]
    kinds: Dict[str, List[dict]] = {}
    for r in rows:
        if r["failure"]:
            kinds.setdefault(r["failure"], []).append(r)
    for kind, rs in kinds.items():
        lines.append(f"  {kind}: {len(rs)} (runs {', '.join(str(r['run']) for r in rs[:10])}"
                     f"{', ...' if len(rs) > 10 else ''}); e.g. run {rs[0]['run']}: {rs[0]['reason']}")
    for m, unit in (("e_h_final", "ft"), ("e_V_final", "ft/s"), ("e_h_max_settled", "ft"), ("delta_e_peak", "rad")):
        vals = [r[m] for r in ok if r[m] == r[m]]
        if vals:
            lines.append(f"{m}: median {np.median(vals):.4g}, max {max(vals):.4g} {unit}")
    return lines
