"""Campaigns: Monte Carlo over plant perturbations and initial states, grid sweeps over parameters.

Every run is an independent closed-loop co-simulation (:func:`cosim.run`) and gives one summary
row (:data:`COLUMNS`): final tracking errors, the largest altitude error after a settling time,
the peak elevator and throttle commands, when ``m1`` and ``m3`` came back to 1, whether the run
stayed bounded, and why it failed if it did.

The pieces are plain functions:

* the run list (:mod:`cosim.studies.campaign_cases`): :func:`parse_grid`, :func:`parse_range`,
  :func:`make_cases`, :func:`typed_cases`.
* :func:`run_case`: one case through ``cosim.run(keep=True)`` -> one summary dict (never raises).
* :func:`run_campaign`: all cases, serially or on dask.distributed (a ``LocalCluster`` with one
  thread per worker process by default, or an existing scheduler), with the FMU files uploaded to
  the workers (no shared disk needed), results collected with ``as_completed``; a run whose worker
  died (``KilledWorker``) is retried ``retries`` times, then reported as failed.
* the report (:mod:`cosim.studies.campaign_report`): :func:`write_csv`, :func:`read_csv`,
  :func:`plot_campaign`, :func:`summary_lines`.

This module runs the cases and holds the command line; the names of the other two are
re-exported here.
"""
from __future__ import annotations

import hashlib
import math
import os
import shutil
import sys
import tempfile
import time as _time
import uuid
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np

from cosim.errors import CosimError
from cosim.studies.scenario import BACK_AT_ONE, DESIGNS, SETTLE, STATE_BOUNDS

from cosim.studies.campaign_cases import (INITIAL_STATES, PERTURBATIONS, make_cases, parse_grid,  # noqa: F401
                                          parse_range, parse_set, typed_cases)
from cosim.studies.campaign_report import (COLUMNS_DOC, METRICS, CsvAppender, case_columns, cell, columns_of,  # noqa: F401
                                           plot_campaign, read_csv, resume_rows, summary_lines, varied, write_csv)

RECORD = ["plant.V", "plant.h", "plant.alpha", "plant.gamma", "plant.q", "gndsc.e_h", "pid.e_V",
          "gndsc.delta_e", "pid.Phi", "gndsc.m1", "gndsc.m3"]


# ---- one run -----------------------------------------------------------------------------------
def _back_at_one(t: np.ndarray, m: np.ndarray) -> float:
    below = np.nonzero(~(m >= BACK_AT_ONE))[0]
    if below.size == 0:
        return float(t[0])
    k = int(below[-1])
    return math.nan if k == len(t) - 1 else float(t[k + 1])


def summarize(res, settle: float) -> dict:
    """The metrics of a completed :class:`cosim.execution.Result` recorded with :data:`RECORD`."""
    t = res.time
    row = {"t_end": float(t[-1])}
    absmax = lambda x: float(np.max(np.abs(x))) if x.size else math.nan  # noqa: E731
    row["e_h_final"] = float(abs(res["gndsc.e_h"][-1]))
    row["e_V_final"] = float(abs(res["pid.e_V"][-1]))
    row["e_h_max_settled"] = absmax(res["gndsc.e_h"][t >= settle])
    row["delta_e_peak"] = absmax(res["gndsc.delta_e"])
    row["Phi_peak"] = absmax(res["pid.Phi"])
    row["m1_back"] = _back_at_one(t, res["gndsc.m1"])
    row["m3_back"] = _back_at_one(t, res["gndsc.m3"])
    reason = ""
    for c in res.columns:
        bad = np.nonzero(~np.isfinite(res[c]))[0]
        if bad.size:
            reason = f"{c} = {res[c][bad[0]]} at t = {t[bad[0]]:g} s"
            break
    if not reason:
        first = None
        for c, (lo, hi) in STATE_BOUNDS.items():
            if c not in res:
                continue
            x = res[c]
            bad = np.nonzero((x < lo) | (x > hi))[0]
            if bad.size and (first is None or bad[0] < first[0]):
                first = (int(bad[0]), f"{c} = {x[bad[0]]:.6g} outside [{lo:g}, {hi:g}] at t = {t[bad[0]]:g} s")
        if first is not None:
            reason = first[1]
    row["bounded"] = not reason
    row["failure"] = "out of bounds" if reason else ""
    row["reason"] = reason
    return row


def _failed(reason: str, failure: str, t_end: float = math.nan) -> dict:
    row = {m: math.nan for m in METRICS}
    row.update(t_end=t_end, bounded=False, failure=failure, reason=reason)
    return row


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _scratch(tag: str) -> Path:
    """This process's extract folder of campaign ``tag``; removes the folders of dead processes
    (fmpy's extract folders of a worker that died mid-run)."""
    root = Path(tempfile.gettempdir()) / f"hfv-campaign-{tag}"
    mine = root / str(os.getpid())
    mine.mkdir(parents=True, exist_ok=True)
    for d in root.iterdir():
        if d.name != mine.name and d.name.isdigit() and not _alive(int(d.name)):
            shutil.rmtree(d, ignore_errors=True)
    return mine


def run_case(case: dict, fmu_dir, stop: float, step: float = 0.01, settle: Optional[float] = None,
             tag: str = "serial", attempt: int = 1, hook: Optional[Callable] = None) -> dict:
    """Run one case; return its summary row (see :data:`COLUMNS_DOC`). Never raises: a failure of
    the run is a row with ``status = failed``, its kind and its reason.

    ``hook(case, attempt)``, if given, is called first (tests use it to kill the worker).
    fmpy's extract folders go into a per-process folder under the temporary directory, and the
    ``sys.path`` entries the FMUs add inside them are removed afterwards (a worker runs many cases).
    """
    import cosim

    settle = default_settle(stop) if settle is None else settle
    row = {"run": case["run"], "status": "ok", "attempts": attempt}
    row.update(case["set"])
    scratch = _scratch(tag)
    before = set(sys.path)
    old_tmp = tempfile.tempdir
    tempfile.tempdir = str(scratch)
    try:
        if hook is not None:
            hook(case, attempt)
        res = cosim.run(None, fmu_dir=fmu_dir, stop=stop, step=step, set=case["set"], record=RECORD,
                        keep=True, build=False)
        row.update(summarize(res, settle))
    except CosimError as e:
        kind = f"fmu {e.status}" if e.status else "error"
        row.update(_failed(str(e), kind, e.time if e.time is not None else math.nan))
        row["status"] = "failed"
    except Exception as e:  # a bug or an environment problem: reported, not raised
        row.update(_failed(f"{type(e).__name__}: {e}", "error"))
        row["status"] = "failed"
    finally:
        tempfile.tempdir = old_tmp
        sys.path[:] = [p for p in sys.path if p in before or not p.startswith(str(scratch))]
    return row


def default_settle(stop: float) -> float:
    return SETTLE if stop > SETTLE else stop / 2.0


# ---- on a Dask worker --------------------------------------------------------------------------
_BUILDS: Dict[str, str] = {}  # FMU file name -> sha256 of the build this process has loaded


def _sha(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _remote(case: dict, attempt: int, builds: Dict[str, str], settings: dict, hook=None) -> dict:
    """``run_case`` on a worker, with the FMUs from the worker's ``local_directory`` (upload_file)."""
    from distributed import get_worker

    d = Path(get_worker().local_directory)
    for name, sha in builds.items():
        problem = None
        if not (d / name).is_file():
            problem = f"{name} is not in the worker's folder {d} (upload failed?)"
        elif _BUILDS.get(name) != sha:
            if name in _BUILDS:
                problem = (f"this worker process already ran another build of {name}; pythonfmu keeps the "
                           "first build's code: restart the workers")
            elif _sha(d / name) != sha:
                problem = f"{name} in the worker's folder differs from the one uploaded (another campaign?)"
            else:
                _BUILDS[name] = sha
        if problem:
            row = {"run": case["run"], "status": "failed", "attempts": attempt}
            row.update(case["set"])
            row.update(_failed(problem, "error"))
            return row
    return run_case(case, d, attempt=attempt, hook=hook, **settings)


def _local(case: dict, attempt: int, fmu_dir, settings: dict, hook=None) -> dict:
    """``run_case`` in this process."""
    return run_case(case, fmu_dir, attempt=attempt, hook=hook, **settings)


# ---- the campaign ------------------------------------------------------------------------------
#: what a Dask worker needs besides the project's own code (which the campaign sends): distribution
#: -> version; dask and distributed must be the client's versions (filled in by worker_requirements)
WORKER_PACKAGES = {"numpy": ">=1.26", "scipy": ">=1.11", "fmpy": "==0.3.32", "pythonfmu": "==0.7.0"}


def worker_requirements() -> Dict[str, str]:
    """Distribution -> version specifier every Dask worker must have (with this client's Python
    minor version): dask and distributed as here, then :data:`WORKER_PACKAGES`."""
    import dask
    import distributed

    return {"dask": f"=={dask.__version__}", "distributed": f"=={distributed.__version__}", **WORKER_PACKAGES}


def worker_install_line() -> str:
    """The pip line that makes a worker's environment (Python of the client's minor version)."""
    req = worker_requirements()
    pkgs = [f'"dask[distributed]{req.pop("dask")}"'] + [f'"{n}{v}"' for n, v in req.items() if n != "distributed"]
    return "python%d.%d -m pip install " % sys.version_info[:2] + " ".join(pkgs)


def project_packages() -> List[Path]:
    """The project's own packages a worker gets from the campaign: cosim (the master) and fmus (the
    FMUs' source, which ``cosim.build`` imports)."""
    import cosim
    import fmus

    return [Path(cosim.__file__).resolve().parent, Path(fmus.__file__).resolve().parent]


def _fmu_files(fmu_dir) -> List[Path]:
    from cosim.build import check_fmu_dir
    from cosim.structure import load_system

    system, _ = load_system(None)  # an .ssd: no folder to clean up
    check_fmu_dir(system, Path(fmu_dir))
    return list(dict.fromkeys(Path(fmu_dir) / Path(c.source).name for c in system.components))


def _killed_row(case: dict, attempt: int, e: BaseException) -> dict:
    row = {"run": case["run"], "status": "failed", "attempts": attempt}
    row.update(case["set"])
    name = type(e).__name__
    kind = "killed worker" if name == "KilledWorker" else "error"
    row.update(_failed(f"{name}: {e}", kind))
    return row


def run_campaign(cases: List[dict], fmu_dir, stop: float, step: float = 0.01, settle: Optional[float] = None,
                 serial: bool = False, scheduler: Optional[str] = None, workers: Optional[int] = None,
                 retries: int = 1, hook: Optional[Callable] = None, progress: Optional[Callable] = None,
                 info: Optional[dict] = None, worker_timeout: float = 60.0, waiting: Optional[Callable] = None,
                 on_row: Optional[Callable] = None) -> List[dict]:
    """Run every case (:func:`cosim.studies.runner.run_all`); return the rows in run order.

    ``serial``: in this process, one after the other. Otherwise on dask.distributed: an existing
    scheduler at ``scheduler`` or a ``LocalCluster(n_workers=workers or os.cpu_count(),
    threads_per_worker=1, processes=True)`` with ``allowed-failures = 0`` and ``worker-saturation = 1.0``
    (a worker that dies loses only the run it was doing). The FMU files are sent with
    ``client.upload_file(load=False)``. A run whose worker died is submitted again up to ``retries``
    times, then reported with its ``KilledWorker`` reason. ``progress(done, total, failed)`` is called
    after each run and ``on_row(row)`` before it; ``info`` (a dict) receives ``workers``, ``wall_s``
    and ``scheduler``.

    On Dask every worker is first checked for :func:`worker_requirements` (a worker that lacks one
    is a :class:`CosimError` naming it, the package and :func:`worker_install_line`) and gets the
    project's code (:func:`project_packages`) from the client. Without any worker for
    ``worker_timeout`` seconds: before the first run a :class:`CosimError`; later the campaign stops,
    returns the rows done and lists the runs not done in ``info["missing"]`` (run numbers) with the
    reason in ``info["missing_why"]``. ``waiting(seconds, timeout)`` is called while no worker is
    connected (``seconds`` None once one is).
    """
    from functools import partial

    from cosim.studies.runner import run_all

    files = _fmu_files(fmu_dir)
    tag = uuid.uuid4().hex[:12]
    settings = dict(stop=stop, step=step, settle=default_settle(stop) if settle is None else settle, tag=tag)
    info = {} if info is None else info
    info["scratch"] = str(Path(tempfile.gettempdir()) / f"hfv-campaign-{tag}")   # removed at the end
    t0 = _time.perf_counter()
    failed = 0

    def counted(done, total, row):
        nonlocal failed
        failed += row["status"] != "ok"
        if on_row:
            on_row(row)
        if progress:
            progress(done, total, failed)

    try:
        if serial:
            rows = run_all(partial(_local, fmu_dir=fmu_dir, settings=settings, hook=hook), cases,
                           progress=counted, info=info)
        else:
            builds = {f.name: _sha(f) for f in files}
            rows = run_all(partial(_remote, builds=builds, settings=settings, hook=hook), cases, backend="dask",
                           scheduler=scheduler, workers=workers, retries=retries, upload=files,
                           on_killed=_killed_row, progress=counted, info=info, requires=worker_requirements(),
                           install=worker_install_line(), code=project_packages(), worker_timeout=worker_timeout,
                           waiting=waiting)
            for k, attempt, e in info.get("retried", []):
                info.setdefault("notes", []).append(f"run {cases[k]['run']}: its worker died during attempt {attempt} "
                                                    f"({e.splitlines()[0]}); run again")
            if info.get("missing"):
                info["missing"] = [cases[k]["run"] for k in info["missing"]]
                rows = [r for r in rows if r is not None]
    finally:
        shutil.rmtree(info["scratch"], ignore_errors=True)
    info["wall_s"] = _time.perf_counter() - t0
    return rows


# ---- command line ------------------------------------------------------------------------------
def add_subcommand(sub) -> None:
    """Add ``campaign`` to the subparsers of ``hfv-cosim``."""
    p = sub.add_parser("campaign", help="Monte Carlo or grid campaign of closed-loop runs, one summary row each",
                       description="Run many independent closed-loop cases (Monte Carlo draws and/or a grid) on "
                       "a Dask cluster and write one summary row per run. Columns: "
                       + "; ".join(f"{k}: {v}" for k, v in COLUMNS_DOC.items()))
    p.add_argument("--design", choices=tuple(DESIGNS), help="gndsc.design = 1 | 2 (default: the system's, indirect)")
    p.add_argument("--samples", type=int, default=0, metavar="N", help="Monte Carlo draws (default 0: grid or one run)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the draws (default 0)")
    p.add_argument("--spread", type=float, default=0.2, metavar="F",
                   help="relative perturbations uniform in [-F, F] (default 0.2 = +-20 %%)")
    p.add_argument("--perturb", default=",".join(x.split(".")[1] for x in PERTURBATIONS), metavar="dCL,dCD,...",
                   help="plant coefficients the Monte Carlo perturbs (default dCL,dCD,dCM,dCMde,dT)")
    p.add_argument("--range", action="append", metavar="INSTANCE.VAR=LO:HI",
                   help="also draw this parameter uniform in [LO, HI], e.g. plant.h0=84500:85500 (repeatable)")
    p.add_argument("--grid", action="append", metavar="INSTANCE.VAR=LO:HI:N|V1,V2,...",
                   help="grid axis (repeatable; cartesian product): N points from LO to HI, or a list")
    p.add_argument("--set", action="append", metavar="INSTANCE.VAR=VALUE", help="value for every run (repeatable)")
    p.add_argument("--practical", action="store_true", help="beyond the paper: every run with gndsc.variant = 1, "
                   "pid.limits = true, pid.Phi_max = 1.0, plant.limits = true (--set values still win)")
    p.add_argument("--stop", type=float, default=100.0, metavar="T", help="stop time [s] (default 100)")
    p.add_argument("--step", type=float, default=0.01, metavar="H", help="communication step [s] (default 0.01)")
    p.add_argument("--settle", type=float, metavar="T",
                   help=f"start of the window of e_h_max_settled [s] (default {SETTLE:g}, or half a shorter run)")
    p.add_argument("--scheduler", metavar="ADDR", help="address of an existing Dask scheduler "
                   "(default: a local cluster, one single-threaded worker process per core)")
    p.add_argument("--workers", type=int, metavar="N", help="workers of the local cluster (default: the cores)")
    p.add_argument("--retries", type=int, default=1, metavar="K",
                   help="times a run whose worker died is run again before it is reported (default 1)")
    p.add_argument("--worker-timeout", type=float, default=60.0, metavar="S",
                   help="seconds to wait while no Dask worker is connected before giving up (default 60): at the "
                   "start an error, later the runs not done are reported missing (exit status 1)")
    p.add_argument("--resume", action="store_true", help="continue the campaign in OUT/campaign.csv: the runs "
                   "already there are kept, the others run (the same runs, same draws, as without interruption)")
    p.add_argument("--serial", action="store_true", help="run in this process, one case after another (no Dask)")
    p.add_argument("--fmus", metavar="DIR", help="folder with the FMU files (default build/fmus, built when missing "
                   "or older than fmus/)")
    p.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="without --fmus: 3 runs the FMI 3.0 set in build/fmus3 (default 2: build/fmus)")
    p.add_argument("--out", default="out/campaign", metavar="DIR",
                   help="output folder: campaign.csv, campaign.png, histograms.png (default out/campaign)")
    p.add_argument("--no-plot", action="store_true", help="no figures")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=command)


def command(args) -> int:
    prog = "hfv-cosim campaign"
    try:
        fixed = dict(parse_set(s) for s in (args.set or []))
        if getattr(args, "practical", False):
            from cosim.studies.scenario import PRACTICAL_SETTINGS

            fixed = {**PRACTICAL_SETTINGS, **fixed}
        if args.design is not None:
            if "gndsc.design" in fixed:
                raise CosimError("--design and --set gndsc.design: give one of them")
            fixed["gndsc.design"] = DESIGNS[args.design]
        grid = dict(parse_grid(g) for g in (args.grid or []))
        ranges = dict(parse_range(r) for r in (args.range or []))
        perturb = [p.strip() for p in args.perturb.split(",") if p.strip()]
        for q in perturb:
            if f"plant.{q}" not in PERTURBATIONS:
                raise CosimError(f"--perturb {q}: expected some of {', '.join(x.split('.')[1] for x in PERTURBATIONS)}")
        if args.workers is not None and args.workers < 1:
            raise CosimError(f"--workers {args.workers}: expected >= 1")
        if args.retries < 0:
            raise CosimError(f"--retries {args.retries}: expected >= 0")
        if not (args.worker_timeout > 0 and math.isfinite(args.worker_timeout)):
            raise CosimError(f"--worker-timeout {args.worker_timeout:g}: expected a number of seconds > 0")
        if args.scheduler and (args.serial or args.workers):
            raise CosimError("--scheduler cannot be combined with --serial or --workers")
        cases = make_cases(args.samples, args.seed, args.spread, [f"plant.{q}" for q in perturb], ranges, grid, fixed)
        fmu_dir = Path(args.fmus) if args.fmus else None
        if fmu_dir is None:
            from cosim.build import ensure_default_fmus

            fmu_dir = ensure_default_fmus(args.fmi_version)
        cases = typed_cases(cases, fmu_dir, args.stop, args.step)
        out = Path(args.out)
        path = out / "campaign.csv"
        kept: List[dict] = []
        if args.resume and path.is_file():
            kept = resume_rows(path, cases, args.stop)
    except CosimError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    where = "serially" if args.serial else (f"on {args.scheduler}" if args.scheduler else
                                           f"on a local cluster of {args.workers or os.cpu_count()} workers")
    have = {r["run"] for r in kept}
    todo = [c for c in cases if c["run"] not in have]
    resumed = f" ({len(kept)} already in {path}, {len(todo)} to run)" if args.resume else ""
    print(f"{prog}: {len(cases)} runs{resumed}, 0 to {args.stop:g} s, step {args.step:g} s, {where} -> {args.out}",
          file=sys.stderr)
    tty = (not args.quiet) and sys.stderr.isatty()
    base = len(kept)

    def progress(done, total, failed):
        if tty:
            print(f"\r{base + done}/{len(cases)} runs done, {failed} failed", end="" if done < total else "\n",
                  file=sys.stderr, flush=True)

    said = []

    def waiting(seconds, timeout):
        if args.quiet:
            return
        if tty:
            text = (f"no Dask worker connected to {args.scheduler}: waiting ({seconds:.0f} of {timeout:g} s, "
                    "--worker-timeout)" if seconds is not None else "")
            print(f"\r{text:<100}\r" if text else "\r" + " " * 100 + "\r", end="", file=sys.stderr, flush=True)
        elif seconds is not None and not said:
            said.append(1)
            print(f"{prog}: no Dask worker connected to {args.scheduler}: waiting up to {timeout:g} s "
                  "(--worker-timeout)", file=sys.stderr, flush=True)
        elif seconds is None:
            said.clear()

    info: dict = {}
    appender = CsvAppender(path, case_columns(cases), kept)
    try:
        rows = run_campaign(todo, fmu_dir, args.stop, args.step, args.settle, serial=args.serial,
                            scheduler=args.scheduler, workers=args.workers, retries=args.retries,
                            progress=progress, info=info, worker_timeout=args.worker_timeout, waiting=waiting,
                            on_row=appender.add) if todo else []
    except CosimError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted; the runs done are in {path}: continue with --resume", file=sys.stderr)
        return 130
    except OSError as e:  # the scheduler went away
        print(f"{prog}: error: lost the Dask scheduler {args.scheduler} ({type(e).__name__}: {e}); the runs done "
              f"are in {path}: continue with --resume", file=sys.stderr)
        return 1
    for note in info.get("notes", []):
        print(f"{prog}: note: {note}", file=sys.stderr)
    if info.get("warning"):
        print(f"{prog}: note: {info['warning']}", file=sys.stderr)
    rows = sorted(kept + rows, key=lambda r: r["run"])
    write_csv(rows, path, case_columns(cases))
    if info.get("missing"):
        miss = info["missing"]
        print(f"{prog}: error: {len(miss)} of {len(cases)} runs missing (runs {', '.join(map(str, miss[:10]))}"
              f"{', ...' if len(miss) > 10 else ''}): {info['missing_why']}; the {len(rows)} runs done are in "
              f"{path}: continue with --resume", file=sys.stderr)
        return 1
    wall = f"done in {info['wall_s']:.2f} s wall time ({info.get('scheduler')})" if todo else "nothing to run"
    print(f"{wall}; rows: {path}", file=sys.stderr)
    for line in summary_lines(rows):
        print(line)
    if not args.no_plot:
        files = plot_campaign(rows, out, title=args.design or "")
        print(f"figures: {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0  # failed runs are results: they are in the summary and the CSV
