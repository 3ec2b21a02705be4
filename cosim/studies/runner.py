"""The one runner every study uses: independent jobs serially, in a process pool, or on Dask.

:func:`run_all` maps a function over a list of items and returns the results in item order:

* ``"serial"``: in this process, one after the other;
* ``"processes"``: a ``ProcessPoolExecutor`` of ``jobs`` spawned processes (each run loads its
  FMUs afresh: pythonfmu keeps one Python interpreter per process);
* ``"dask"``: dask.distributed, a ``LocalCluster`` of ``workers`` single-thread processes or an
  existing ``scheduler``; at most one job per worker thread in flight, so a worker that dies loses
  only the job it was doing; each result goes to the scheduler (a ``distributed.Queue``) before
  its task ends; a job whose worker died (``KilledWorker``) is submitted again up to ``retries``
  times, then ``on_killed(item, attempt, error)`` gives its result. Files in ``upload`` are sent
  to every worker's folder (no shared disk needed). Every worker is checked first (``requires``:
  the Python minor version and package versions, by a stdlib-only probe), the project's own
  packages (``code``) are shipped as a zip and unpacked on each worker (workers need only the
  runtime), and tasks travel as bytes through the builtin ``eval``, so neither the scheduler nor a
  worker has to import the project to accept them. While no worker is connected ``waiting`` is
  told; after ``worker_timeout`` seconds without one the runner gives up: before the first job
  with a :class:`CosimError`, later with the jobs not done listed in ``info["missing"]``.

The function gets ``(item, attempt)`` with ``attempt`` counted from 1 (always 1 but on Dask
retries); ``progress(done, total, result)`` is called after each job.
"""
from __future__ import annotations

import logging
import sys
from functools import partial
import os
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from cosim.errors import CosimError

BACKENDS = ("serial", "processes", "dask")


def run_all(fn: Callable, items: Sequence, *, backend: str = "serial", jobs: int = 1,
            progress: Optional[Callable] = None, scheduler: Optional[str] = None, workers: Optional[int] = None,
            retries: int = 0, on_killed: Optional[Callable] = None, upload: Sequence[Path] = (),
            info: Optional[dict] = None, requires: Optional[Mapping[str, str]] = None, install: str = "",
            code: Sequence[Path] = (), worker_timeout: float = 60.0, waiting: Optional[Callable] = None) -> List:
    """Results of ``fn(item, attempt)`` for every item, in item order.

    Parameters
    ----------
    fn : callable
        A module-level function (it travels to other processes) of ``(item, attempt)``.
    items : sequence
        The jobs.
    backend : {"serial", "processes", "dask"}
        Where the jobs run (``"processes"`` with ``jobs <= 1`` or one item runs serially).
    jobs : int
        Processes of the process pool.
    progress : callable, optional
        ``progress(done, total, result)`` after each job.
    scheduler, workers, retries, on_killed, upload
        Dask only: an existing scheduler's address (else a local cluster of ``workers``
        processes, default one per CPU), resubmissions of a job whose worker died, the result of
        a job killed ``retries + 1`` times (``on_killed(item, attempt, error)``; default: raise),
        files sent to each worker's folder.
    info : dict, optional
        Receives ``scheduler`` (a description) and ``workers``, and for Dask ``warning``, ``notes``
        (a list of lines), ``retried`` (``(index, attempt, error)`` of each job submitted again) and
        ``missing`` (indices of the items not done, see ``worker_timeout``).
    requires, install, code, worker_timeout, waiting
        Dask only: distribution name -> version specifier ("" for any) every worker must have (and
        the client's Python minor version), the install line a refused worker is told; package
        folders shipped to the workers (put first on their ``sys.path``); seconds without any
        usable worker before giving up; ``waiting(seconds, worker_timeout)`` while no worker is
        connected (``waiting(None, ...)`` once one is back).

    Returns
    -------
    list
        One result per item, in item order (``None`` for the items in ``info["missing"]``).
    """
    if backend not in BACKENDS:
        raise CosimError(f"runner backend '{backend}': expected one of {', '.join(BACKENDS)}")
    info = {} if info is None else info
    items = list(items)
    results: List = [None] * len(items)
    if backend == "dask":
        _run_dask(fn, items, results, scheduler, workers, retries, on_killed, upload, progress, info,
                  dict(requires or {}), install, list(code), worker_timeout, waiting)
        return results
    if backend == "serial" or jobs <= 1 or len(items) <= 1:
        info.update(workers=1, scheduler="serial")
        for k, item in enumerate(items):
            results[k] = fn(item, 1)
            if progress:
                progress(k + 1, len(items), results[k])
        return results
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    info.update(workers=jobs, scheduler=f"{jobs} processes")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(fn, item, 1): k for k, item in enumerate(items)}
        for done, f in enumerate(as_completed(futs), 1):
            k = futs[f]
            results[k] = f.result()
            if progress:
                progress(done, len(items), results[k])
    return results


# ---- Dask ---------------------------------------------------------------------------------------
# What runs on a worker before the project's code is there: the functions below the next line use
# only the standard library, cloudpickle and distributed (imports inside), and travel by value.
_EVAL = "__import__('cloudpickle').loads(f)(*a)"  # a task: eval(_EVAL, {"f": function bytes, "a": args})


def _probe(names: Sequence[str]) -> dict:
    """On a worker: its Python, host and the installed version of each distribution (None: missing)."""
    import importlib.metadata as md
    import platform
    import sys

    versions = {}
    for n in names:
        try:
            versions[n] = md.version(n)
        except md.PackageNotFoundError:
            versions[n] = None
    return {"python": "%d.%d.%d" % sys.version_info[:3], "executable": sys.executable,
            "host": platform.node(), "packages": versions}


def _bootstrap(code: Optional[str], packages: Sequence[str], payload: bytes):
    """On a worker: unpack the project's code (zip ``code`` in the worker's folder, sent with
    ``upload_file``) once, put it first on ``sys.path``, then unpickle and call the job."""
    import importlib
    import os
    import shutil
    import sys
    import zipfile

    import cloudpickle

    if code is not None:
        from distributed import get_worker

        d = get_worker().local_directory
        root = os.path.join(d, code[:-len(".zip")])
        if not os.path.isdir(root):
            tmp = f"{root}.part{os.getpid()}"
            with zipfile.ZipFile(os.path.join(d, code)) as z:
                z.extractall(tmp)
            try:
                os.rename(tmp, root)
            except OSError:  # another process of this folder was first
                shutil.rmtree(tmp, ignore_errors=True)
        if root not in sys.path:
            sys.path.insert(0, root)
            importlib.invalidate_caches()
        for name in packages:
            m = sys.modules.get(name)
            where = os.path.abspath(getattr(m, "__file__", None) or "?") if m is not None else None
            if where is not None and not where.startswith(root + os.sep):
                raise RuntimeError(f"this worker process already imported {name} from {where}, not the code this "
                                   "client sent: restart the workers")
    return cloudpickle.loads(payload)()


def _deliver(fn: Callable, item, attempt: int, key: Tuple[int, int], queue: str):
    """On a Dask worker: ``fn(item, attempt)``, its result put on the scheduler's queue first."""
    from distributed import Queue

    result = fn(item, attempt)
    # the result goes to the scheduler before the task ends: a worker that dies right after
    # (before the client fetched the result) loses nothing
    Queue(queue).put([list(key), result])
    return result


def _by_value(fn: Callable) -> bytes:
    """``fn`` pickled by value (this module need not exist where it is unpickled)."""
    import cloudpickle

    mod = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(mod)
    try:
        return cloudpickle.dumps(fn)
    finally:
        cloudpickle.unregister_pickle_by_value(mod)


def zip_packages(folders: Sequence[Path]) -> Path:
    """The packages (folders) as one zip in a temporary folder, named by the digest of its content
    (``.py`` files and data, no caches)."""
    import hashlib
    import io
    import tempfile
    import zipfile

    files = []
    for folder in folders:
        folder = Path(folder)
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder.parent)
            if p.is_file() and "__pycache__" not in rel.parts and p.suffix not in (".pyc", ".pyo"):
                files.append((rel.as_posix(), p.read_bytes()))
    h = hashlib.sha256()
    for name, data in files:
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files:
            z.writestr(zipfile.ZipInfo(name, (2020, 1, 1, 0, 0, 0)), data)
    path = Path(tempfile.gettempdir()) / f"hfv-code-{h.hexdigest()[:16]}.zip"
    if not path.is_file():
        tmp = path.with_suffix(f".part{os.getpid()}")
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, path)
    return path


def worker_problem(addr: str, facts, requires: Mapping[str, str], install: str) -> Optional[str]:
    """Why the worker at ``addr`` (its :func:`_probe` facts, or the exception the probe raised)
    cannot run the jobs, in one line; None if it can."""
    from packaging.specifiers import InvalidSpecifier, SpecifierSet

    fix = f"; install the runtime there: {install}" if install else ""
    if isinstance(facts, BaseException):
        return f"Dask worker {addr}: the check failed ({type(facts).__name__}: {facts}){fix}"
    want = "%d.%d" % sys.version_info[:2]
    got = ".".join(facts["python"].split(".")[:2])
    where = f"Dask worker {addr} ({facts['executable']})"
    if got != want:
        return f"{where} runs Python {facts['python']}, this client {want}: start the workers with Python {want}{fix}"
    for name, spec in requires.items():
        have = facts["packages"].get(name)
        if have is None:
            return f"{where} lacks {name}{spec}{fix}"
        try:
            ok = (not spec) or SpecifierSet(spec).contains(have, prereleases=True)
        except InvalidSpecifier:
            ok = True
        if not ok:
            return f"{where} has {name} {have}, expected {name}{spec}{fix}"
    return None


def _run_dask(fn, items, results, scheduler, workers, retries, on_killed, upload, progress, info,
              requires, install, code, worker_timeout, waiting):
    import time
    import uuid

    import cloudpickle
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
            code = []  # the workers run in this environment, with this project
        else:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise CosimError(f"--scheduler {scheduler}: cannot connect ({e})") from None
            info["scheduler"] = scheduler
        notes = info.setdefault("notes", [])
        pending = [(k, 1) for k in range(len(items))]
        pending.reverse()
        meta: Dict[str, Tuple[int, int]] = {}
        futures: Dict[str, object] = {}
        try:
            where = scheduler or "the local cluster"
            probe = _by_value(_probe)
            boot = _by_value(_bootstrap)
            names = list(requires)
            known: Dict[str, Optional[str]] = {}  # worker address -> its problem (None: fit)

            def admit(addrs):
                try:
                    got = client.run(eval, _EVAL, {"f": probe, "a": (names,)}, workers=list(addrs),
                                     on_error="return")
                except Exception as e:  # e.g. a worker that left meanwhile
                    got = {a: e for a in addrs}
                for a in addrs:
                    known[a] = worker_problem(a, got.get(a, RuntimeError("no answer")), requires, install)
                return [known[a] for a in addrs if known[a]]

            seen = {"at": -1.0, "fit": {}}

            def fit_workers():
                if time.monotonic() - seen["at"] < 0.25:  # ask the scheduler at most 4 times a second
                    return seen["fit"]
                now = client.nthreads()
                new = [a for a in now if a not in known]
                if new:
                    for problem in admit(new):
                        notes.append(f"not used: {problem}")
                seen.update(at=time.monotonic(), fit={a: t for a, t in now.items() if known.get(a) is None})
                return seen["fit"]

            # the first workers: wait for one, then every worker connected must be fit
            t0 = time.monotonic()
            while not client.nthreads():
                waited = time.monotonic() - t0
                if waited >= worker_timeout:
                    raise CosimError(f"no Dask worker connected to {where} within {worker_timeout:g} s "
                                     f"(--worker-timeout); start workers with: dask worker {scheduler or ''}".rstrip())
                if waiting:
                    waiting(waited, worker_timeout)
                time.sleep(0.25)
            if waiting and time.monotonic() - t0 > 0.25:
                waiting(None, worker_timeout)
            problems = admit(list(client.nthreads()))
            if problems:
                more = f" (and {len(problems) - 1} more workers)" if len(problems) > 1 else ""
                raise CosimError(problems[0] + more)
            info["workers"] = len(known)
            if cluster is None:
                allowed = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
                if allowed != 0:
                    info["warning"] = (f"the scheduler allows {allowed} failures per task: a run that kills its "
                                       "worker is re-run by Dask on other workers before it is reported (start it "
                                       "with DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0)")
            for f in upload:
                client.upload_file(str(f), load=False)
            zipname = None
            if code:
                z = zip_packages(code)
                client.upload_file(str(z), load=False)
                zipname = z.name
            packages = [Path(c).name for c in code]
            tag = uuid.uuid4().hex[:8]
            queue = Queue(f"hfv-results-{tag}", client=client)
            delivered: Dict[Tuple[int, int], object] = {}

            def drain():
                n = queue.qsize()
                if n:
                    for key, r in queue.get(batch=n):
                        delivered[tuple(key)] = r

            # at most one job per worker thread in flight: a worker holds no job but the one it is doing
            # (the scheduler's own queuing only holds back large task groups), so a death loses only that
            ac = as_completed()

            def fill(fit):
                slots = max(1, sum(fit.values()))
                while pending and len(meta) < slots:
                    k, attempt = pending.pop()
                    payload = cloudpickle.dumps(partial(_deliver, fn, items[k], attempt, (k, attempt), queue.name))
                    # restricted to the fit workers only while some connected worker is not fit (a
                    # restriction to workers that die with their run can leave the retry unscheduled)
                    unfit = any(p is not None for p in known.values())
                    f = client.submit(eval, _EVAL, {"f": boot, "a": (zipname, packages, payload)},
                                      key=f"hfv-job-{tag}-{k}-{attempt}", pure=False,
                                      workers=sorted(fit) if unfit else None, allow_other_workers=unfit)
                    meta[f.key] = (k, attempt)
                    futures[f.key] = f
                    ac.add(f)

            done = 0
            alone = None  # since when no fit worker is connected
            while pending or meta:
                fit = fit_workers()
                if not fit:
                    alone = time.monotonic() if alone is None else alone
                    waited = time.monotonic() - alone
                    if waited >= worker_timeout:
                        break
                    if waiting:
                        waiting(waited, worker_timeout)
                else:
                    if alone is not None and waiting:
                        waiting(None, worker_timeout)
                    alone = None
                    fill(fit)
                batch = ac.next_batch(block=False) if ac.has_ready() else []
                if not batch:
                    time.sleep(0.05)
                    continue
                for fut in batch:
                    k, attempt = meta.pop(fut.key)
                    futures.pop(fut.key, None)
                    try:
                        drain()
                        if (k, attempt) in delivered:
                            result = delivered.pop((k, attempt))
                        else:  # not delivered: the task failed (its worker died)
                            e = fut.exception()
                            if e is None:  # finished without delivering (cannot happen): take the result
                                result = fut.result()
                            elif type(e).__name__ == "KilledWorker" and attempt <= retries:
                                info.setdefault("retried", []).append((k, attempt, f"{type(e).__name__}: {e}"))
                                pending.append((k, attempt + 1))  # next in line
                                continue
                            elif on_killed is not None:
                                result = on_killed(items[k], attempt, e)
                            else:
                                raise e
                    finally:
                        fut.release()
                        del fut
                    results[k] = result
                    done += 1
                    if progress:
                        progress(done, len(items), result)
            missing = sorted({k for k, _ in pending} | {k for k, _ in meta.values()})
            if missing:
                info["missing"] = missing
                info["missing_why"] = (f"no Dask worker connected to {where} for {worker_timeout:g} s "
                                       "(--worker-timeout)")
        finally:
            if futures:
                try:
                    client.cancel(list(futures.values()))
                except Exception:
                    pass
            client.close()
            if cluster is not None:
                cluster.close()

