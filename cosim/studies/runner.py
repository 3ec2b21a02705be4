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
  to every worker's folder (no shared disk needed).

The function gets ``(item, attempt)`` with ``attempt`` counted from 1 (always 1 but on Dask
retries); ``progress(done, total, result)`` is called after each job.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from cosim.errors import CosimError

BACKENDS = ("serial", "processes", "dask")


def run_all(fn: Callable, items: Sequence, *, backend: str = "serial", jobs: int = 1,
            progress: Optional[Callable] = None, scheduler: Optional[str] = None, workers: Optional[int] = None,
            retries: int = 0, on_killed: Optional[Callable] = None, upload: Sequence[Path] = (),
            info: Optional[dict] = None) -> List:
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
        Receives ``scheduler`` (a description) and ``workers``, and for Dask ``warning``.

    Returns
    -------
    list
        One result per item, in item order.
    """
    if backend not in BACKENDS:
        raise CosimError(f"runner backend '{backend}': expected one of {', '.join(BACKENDS)}")
    info = {} if info is None else info
    items = list(items)
    results: List = [None] * len(items)
    if backend == "dask":
        _run_dask(fn, items, results, scheduler, workers, retries, on_killed, upload, progress, info)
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


def _deliver(fn: Callable, item, attempt: int, key: Tuple[int, int], queue: str):
    """On a Dask worker: ``fn(item, attempt)``, its result put on the scheduler's queue first."""
    from distributed import Queue

    result = fn(item, attempt)
    # the result goes to the scheduler before the task ends: a worker that dies right after
    # (before the client fetched the result) loses nothing
    Queue(queue).put([list(key), result])
    return result


def _run_dask(fn, items, results, scheduler, workers, retries, on_killed, upload, progress, info):
    import uuid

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
            for f in upload:
                client.upload_file(str(f), load=False)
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
            meta = {}
            pending = [(k, 1) for k in range(len(items))]
            pending.reverse()
            ac = as_completed()

            def fill():
                slots = max(1, sum(client.nthreads().values()))
                while pending and len(meta) < slots:
                    k, attempt = pending.pop()
                    f = client.submit(_deliver, fn, items[k], attempt, (k, attempt), queue.name,
                                      key=f"hfv-job-{tag}-{k}-{attempt}", pure=False)
                    meta[f.key] = (k, attempt)
                    ac.add(f)

            fill()
            done = 0
            for fut in ac:
                k, attempt = meta.pop(fut.key)
                try:
                    drain()
                    if (k, attempt) in delivered:
                        result = delivered.pop((k, attempt))
                    else:  # not delivered: the task failed (its worker died)
                        e = fut.exception()
                        if e is None:  # finished without delivering (cannot happen): take the result
                            result = fut.result()
                        elif type(e).__name__ == "KilledWorker" and attempt <= retries:
                            pending.append((k, attempt + 1))  # next in line
                            fill()
                            continue
                        elif on_killed is not None:
                            result = on_killed(items[k], attempt, e)
                        else:
                            raise e
                finally:
                    fut.release()
                    del fut
                results[k] = result
                fill()
                done += 1
                if progress:
                    progress(done, len(items), result)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
