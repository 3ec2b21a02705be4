"""Campaigns: Monte Carlo over plant perturbations and initial states, grid sweeps over parameters.

Every run is an independent closed-loop co-simulation (:func:`cosim.run`) and gives one summary
row (:data:`COLUMNS`): final tracking errors, the largest altitude error after a settling time,
the peak elevator and throttle commands, when ``m1`` and ``m3`` came back to 1, whether the run
stayed bounded, and why it failed if it did.

The pieces are plain functions:

* :func:`parse_grid`, :func:`parse_range`, :func:`make_cases`: the run list. Monte Carlo draws
  ``samples`` cases with a seeded ``numpy.random.default_rng``: each of the perturbations
  ``plant.dCL, dCD, dCM, dCMde, dT`` uniform in ``[-spread, spread]``, each ``--range`` parameter
  uniform in ``[lo, hi]``; the grid is the cartesian product of its axes; with both, every grid
  point gets the same ``samples`` draws (common random numbers). ``--set`` values go into every run.
* :func:`run_case`: one case through ``cosim.run(keep=True)`` -> one summary dict (never raises).
* :func:`run_campaign`: all cases, serially or on dask.distributed (a ``LocalCluster`` with one
  thread per worker process by default, or an existing scheduler), with the FMU files uploaded to
  the workers (no shared disk needed), results collected with ``as_completed``; a run whose worker
  died (``KilledWorker``) is retried ``retries`` times, then reported as failed.
* :func:`write_csv`, :func:`plot_campaign`, :func:`summary_lines`.
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import math
import os
import shutil
import sys
import tempfile
import time as _time
import uuid
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from cosim.errors import CosimError

#: plant coefficient perturbations sampled by the Monte Carlo (relative, uniform +-spread)
PERTURBATIONS = ("plant.dCL", "plant.dCD", "plant.dCM", "plant.dCMde", "plant.dT")
#: initial-state parameters of the plant (for ``--range``)
INITIAL_STATES = ("plant.V0", "plant.h0", "plant.alpha0", "plant.gamma0", "plant.q0")
DESIGNS = {"indirect": 1, "direct": 2}
RECORD = ["plant.V", "plant.h", "plant.alpha", "plant.gamma", "plant.q", "gndsc.e_h", "pid.e_V",
          "gndsc.delta_e", "pid.Phi", "gndsc.m1", "gndsc.m3"]
#: column: (lowest, highest) allowed over the run; outside = not bounded (as ``hfv-cosim sensitivity``)
STATE_BOUNDS = {"plant.V": (6000.0, 10000.0), "plant.h": (80000.0, 95000.0),
                "plant.alpha": (-0.5, 0.5), "plant.gamma": (-0.3, 0.3), "plant.q": (-2.0, 2.0)}
SETTLE = 30.0  # s, default start of the settled window (half the run when the run is shorter)
M_ONE = 0.999  # "m back at 1": m >= M_ONE from then on to the end of the run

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
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise CosimError(f"{what} {text}: expected INSTANCE.VAR=VALUE")
    name, value = text.split("=", 1)
    return name.strip(), value.strip()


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
                text = k + "=" + ("true" if v is True else "false" if v is False else
                                  repr(v) if isinstance(v, float) else str(v))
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


# ---- one run -----------------------------------------------------------------------------------
def _back_at_one(t: np.ndarray, m: np.ndarray) -> float:
    below = np.nonzero(~(m >= M_ONE))[0]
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


def _remote(case: dict, builds: Dict[str, str], settings: dict, attempt: int = 1, hook=None,
            queue: Optional[str] = None) -> dict:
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
            break
    else:
        row = run_case(case, d, attempt=attempt, hook=hook, **settings)
    if queue:
        # the row goes to the scheduler before the task ends: a worker that dies right after
        # (before the client fetched the result) loses nothing
        from distributed import Queue
        Queue(queue).put(row)
    return row


# ---- the campaign ------------------------------------------------------------------------------
def _fmu_files(fmu_dir) -> List[Path]:
    from cosim.structure import load_system

    system, tmp = load_system(None)
    try:
        files = [Path(fmu_dir) / Path(c.source).name for c in system.components]
    finally:
        if tmp is not None:
            tmp.cleanup()
    for f in files:
        if not f.is_file():
            raise CosimError(f"FMU file {f} not found")
    return list(dict.fromkeys(files))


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
                 info: Optional[dict] = None) -> List[dict]:
    """Run every case; return the rows in run order.

    ``serial``: in this process, one after the other. Otherwise on dask.distributed: an existing
    scheduler at ``scheduler`` or a ``LocalCluster(n_workers=workers or os.cpu_count(),
    threads_per_worker=1, processes=True)`` with ``allowed-failures = 0`` and ``worker-saturation = 1.0``
    (a worker that dies loses only the run it was doing). The FMU files are sent with
    ``client.upload_file(load=False)``. A run whose worker died is submitted again up to ``retries``
    times, then reported with its ``KilledWorker`` reason. ``progress(done, total, failed)`` is called
    after each run; ``info`` (a dict) receives ``workers``, ``wall_s`` and ``scheduler``.
    """
    files = _fmu_files(fmu_dir)
    tag = uuid.uuid4().hex[:12]
    settings = dict(stop=stop, step=step, settle=default_settle(stop) if settle is None else settle, tag=tag)
    info = {} if info is None else info
    rows: List[Optional[dict]] = [None] * len(cases)
    t0 = _time.perf_counter()
    failed = 0
    try:
        if serial:
            info.update(workers=1, scheduler="serial")
            for k, c in enumerate(cases):
                rows[k] = run_case(c, fmu_dir, hook=hook, **settings)
                failed += rows[k]["status"] != "ok"
                if progress:
                    progress(k + 1, len(cases), failed)
        else:
            _run_dask(cases, rows, files, settings, scheduler, workers, retries, hook, progress, info)
    finally:
        shutil.rmtree(Path(tempfile.gettempdir()) / f"hfv-campaign-{tag}", ignore_errors=True)
    info["wall_s"] = _time.perf_counter() - t0
    return rows  # type: ignore[return-value]


def _run_dask(cases, rows, files, settings, scheduler, workers, retries, hook, progress, info):
    import logging

    import dask
    from distributed import Client, LocalCluster, Queue, as_completed

    config = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    with dask.config.set(config):
        cluster = None
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   silence_logs=logging.CRITICAL)
            client = Client(cluster)
            info["scheduler"] = f"local cluster, {n} workers"
        else:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise CosimError(f"--scheduler {scheduler}: cannot connect ({e})") from None
            info["scheduler"] = scheduler
        try:
            info["workers"] = len(client.scheduler_info().get("workers", {}))
            if cluster is None:
                allowed = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
                if allowed != 0:
                    info["warning"] = (f"the scheduler allows {allowed} failures per task: a run that kills its "
                                       "worker is re-run by Dask on other workers before it is reported (start it "
                                       "with DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0)")
            builds = {}
            for f in files:
                client.upload_file(str(f), load=False)
                builds[f.name] = _sha(f)
            tag = uuid.uuid4().hex[:8]

            queue = Queue(f"hfv-rows-{tag}", client=client)
            delivered: Dict[Tuple[int, int], dict] = {}

            def submit(k, attempt):
                return client.submit(_remote, cases[k], builds, settings, attempt, hook, queue.name,
                                     key=f"hfv-run-{tag}-{k}-{attempt}", pure=False)

            def drain():
                n = queue.qsize()
                if n:
                    for r in queue.get(batch=n):
                        delivered[(r["run"], r["attempts"])] = r

            # at most one run per worker thread in flight: a worker holds no run but the one it is doing
            # (the scheduler's own queuing only holds back large task groups), so a death loses only that
            meta = {}
            pending = [(k, 1) for k in range(len(cases))]
            pending.reverse()
            ac = as_completed()

            def fill():
                slots = max(1, sum(client.nthreads().values()))
                while pending and len(meta) < slots:
                    k, attempt = pending.pop()
                    f = submit(k, attempt)
                    meta[f.key] = (k, attempt)
                    ac.add(f)

            fill()
            done = failed = 0
            for fut in ac:
                k, attempt = meta.pop(fut.key)
                try:
                    drain()
                    row = delivered.pop((k, attempt), None)
                    if row is None:  # not delivered: the task failed (its worker died)
                        e = fut.exception()
                        if e is None:  # finished without delivering (cannot happen): take the result
                            row = fut.result()
                        elif type(e).__name__ == "KilledWorker" and attempt <= retries:
                            pending.append((k, attempt + 1))  # next in line
                            fill()
                            continue
                        else:
                            row = _killed_row(cases[k], attempt, e)
                finally:
                    fut.release()
                    del fut
                rows[k] = row
                fill()
                done += 1
                failed += row["status"] != "ok"
                if progress:
                    progress(done, len(cases), failed)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


# ---- output ------------------------------------------------------------------------------------
def columns_of(rows: Sequence[dict]) -> List[str]:
    params = []
    for r in rows:
        for k in r:
            if k not in params and k not in ("run", "status", "attempts") and k not in METRICS:
                params.append(k)
    return ["run", "status", "attempts"] + params + list(METRICS)


def write_csv(rows: Sequence[dict], path) -> Path:
    """One row per run, the columns of :func:`columns_of` (numbers with repr precision; NaN as empty)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = columns_of(rows)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            out = []
            for c in cols:
                v = r.get(c, "")
                if isinstance(v, float):
                    v = "" if math.isnan(v) else repr(v)
                out.append(v)
            w.writerow(out)
    return path


def read_csv(path) -> List[dict]:
    """Rows of :func:`write_csv` back, numbers as floats/ints, bounded as bool, empty as NaN."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                if k in ("status", "failure", "reason"):
                    row[k] = v
                elif k == "bounded":
                    row[k] = v == "True"
                elif v == "":
                    row[k] = math.nan
                else:
                    try:
                        row[k] = int(v)
                    except ValueError:
                        row[k] = float(v) if v not in ("True", "False") else v == "True"
            rows.append(row)
    return rows


def varied(rows: Sequence[dict]) -> List[str]:
    """Parameter columns whose value differs between runs."""
    out = []
    for c in columns_of(rows)[3:-len(METRICS)]:
        vals = {repr(r.get(c)) for r in rows}
        if len(vals) > 1:
            out.append(c)
    return out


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
        fig.tight_layout()
        path = out_dir / "campaign.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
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
    fig.tight_layout()
    path = out_dir / "histograms.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    written.append(path)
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


# ---- command line ------------------------------------------------------------------------------
def add_subcommand(sub) -> None:
    """Add ``campaign`` to the subparsers of ``hfv-cosim``."""
    p = sub.add_parser("campaign", help="Monte Carlo over plant perturbations and initial states, grid sweeps over "
                       "parameters; one summary row per run (CSV, plot); on dask.distributed",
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
    p.add_argument("--serial", action="store_true", help="run in this process, one case after another (no Dask)")
    p.add_argument("--fmus", metavar="DIR", help="folder with the FMU files (default build/fmus, built when missing "
                   "or older than fmus/)")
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
            from cosim.execution import PRACTICAL_SETTINGS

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
        if args.scheduler and (args.serial or args.workers):
            raise CosimError("--scheduler cannot be combined with --serial or --workers")
        cases = make_cases(args.samples, args.seed, args.spread, [f"plant.{q}" for q in perturb], ranges, grid, fixed)
        fmu_dir = Path(args.fmus) if args.fmus else None
        if fmu_dir is None:
            from cosim.build import DEFAULT_OUT
            from cosim.execution import ensure_fmus
            from cosim.structure import load_system

            fmu_dir = Path(DEFAULT_OUT)
            system, tmp = load_system(None)
            ensure_fmus(system, fmu_dir, check_stale=True)
            if tmp is not None:
                tmp.cleanup()
        cases = typed_cases(cases, fmu_dir, args.stop, args.step)
    except CosimError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    where = "serially" if args.serial else (f"on {args.scheduler}" if args.scheduler else
                                           f"on a local cluster of {args.workers or os.cpu_count()} workers")
    print(f"{prog}: {len(cases)} runs, 0 to {args.stop:g} s, step {args.step:g} s, {where} -> {args.out}",
          file=sys.stderr)
    tty = (not args.quiet) and sys.stderr.isatty()

    def progress(done, total, failed):
        if tty:
            print(f"\r{done}/{total} runs done, {failed} failed", end="" if done < total else "\n",
                  file=sys.stderr, flush=True)

    info: dict = {}
    try:
        rows = run_campaign(cases, fmu_dir, args.stop, args.step, args.settle, serial=args.serial,
                            scheduler=args.scheduler, workers=args.workers, retries=args.retries,
                            progress=progress, info=info)
    except CosimError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    if info.get("warning"):
        print(f"{prog}: note: {info['warning']}", file=sys.stderr)
    out = Path(args.out)
    path = write_csv(rows, out / "campaign.csv")
    print(f"done in {info['wall_s']:.2f} s wall time ({info.get('scheduler')}); rows: {path}", file=sys.stderr)
    for line in summary_lines(rows):
        print(line)
    if not args.no_plot:
        files = plot_campaign(rows, out, title=args.design or "")
        print(f"figures: {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0  # failed runs are results: they are in the summary and the CSV
