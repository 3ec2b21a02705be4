"""Execution: load a system, resolve the run settings against it, run it.

:func:`run` is the library entry point::

    import cosim
    res = cosim.run(stop=10.0, step=0.01, set={"gndsc.design": 2})
    res["plant.h"], res.time

:class:`Execution` does it in three stages: *load* the system (default: the shipped
``SystemStructure.ssd``) and the FMUs' model descriptions; *resolve* the
:class:`cosim.settings.RunSettings` against them (every check, once); *run*: instantiate one
fmpy ``FMU2Slave`` or ``FMU3Slave`` per component (:mod:`cosim.fmu`), apply the start values, exchange values in
initialization mode until they are consistent, step with the scheme's stepper on the base-step
grid and hand each output point to the observers (CSV recorder, in-memory recorder, summary).
"""
from __future__ import annotations

import shutil
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from cosim.algorithm import Algorithm, FixedStep, Rollback, Scheme, Stepper
from cosim.build import check_fmi_version, check_fmu_dir, default_fmu_dir, ensure_fmus
from cosim.errors import CosimError
from cosim.fmu import FmuSlave, Loggers, _read_md, make_slave, unzip
from cosim.recorder import CsvRecorder, MemoryRecorder, Observer
from cosim.settings import ResolvedRun, RunSettings
from cosim.structure import System, load_system


# ---- result ------------------------------------------------------------------------------------
@dataclass
class Result:
    """Recorded trajectories: ``time`` and one array per ``instance.variable`` column."""

    columns: List[str]
    data: np.ndarray
    csv: Optional[Path] = None
    stats: Dict[str, object] = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        return self.data[:, 0]

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, 1 + self.columns.index(name)]
        except ValueError:
            raise KeyError(f"{name} was not recorded") from None

    def __contains__(self, name: str) -> bool:
        return name in self.columns


# ---- execution ---------------------------------------------------------------------------------
class Execution:
    """A system ready to run: loaded, settings resolved and checked (nothing runs yet).

    Parameters
    ----------
    system : str, Path or System, optional
        An ``.ssd`` or ``.ssp`` file, or a :class:`cosim.structure.System`; default the shipped
        ``SystemStructure.ssd`` (plant, gndsc, pid).
    settings : RunSettings, optional
        What to run. Instead of it, the keywords of :meth:`RunSettings.from_keywords` may be given
        (``step``, ``fmu_steps``, ``scheme``, ``order``, ``start``, ``stop``, ``output_interval``,
        ``set`` or ``start_values``, ``record``, ``rollback_tol``, ``min_step``,
        ``rollback_strict``, ``practical``), not both.
    fmu_dir : str or Path, optional
        Folder with the FMU files (each component's file of the same name). Default: the
        sources relative to the system description; for the shipped system ``build/fmus``.
    build : bool or "stale"
        For the shipped system without ``fmu_dir``: build the project's FMUs into ``build/fmus``
        when missing (True), also when older than the sources in ``fmus/`` ("stale", as
        ``hfv-cosim run`` does), or never (False). A given ``fmu_dir`` is never built into: a
        folder that lacks an FMU is an error naming the files and the build command.
    fmi_version : 2, 3 or None
        The standard of the FMUs: 3 takes the shipped system's FMUs from ``build/fmus3`` (FMI 3.0,
        built there when needed); 2 or 3 refuses an FMU of the other standard. None (default):
        ``build/fmus``, and FMUs of either standard, mixed as they come.

    Attributes
    ----------
    settings : RunSettings
        The settings as given.
    resolved : ResolvedRun
        The settings resolved against the system; ``system``, ``scheme``, ``start``, ``stop``,
        ``h``, ``n_steps``, ``decimations``, ``columns`` and ``all_columns`` read from it.
    paths, descriptions : dict
        FMU file and fmpy model description of each instance.
    """

    def __init__(self, system: Optional[System | str | Path] = None, settings: Optional[RunSettings] = None, *,
                 fmu_dir=None, build: bool | str = True, fmi_version: Optional[int] = None, **keywords):
        if "set" in keywords:
            if "start_values" in keywords:
                raise CosimError("give either set or start_values, not both")
            keywords["start_values"] = keywords.pop("set")
        if settings is None:
            try:
                settings = RunSettings.from_keywords(**keywords)
            except TypeError as e:
                raise CosimError(f"unknown run setting: {e}") from None
        elif keywords:
            raise CosimError(f"give either settings=RunSettings(...) or keywords ({', '.join(keywords)}), not both")
        self.settings = settings
        self._tmp = None
        # load: the system, the FMU files and their model descriptions
        if isinstance(system, System):
            sysobj = system
        else:
            sysobj, self._tmp = load_system(system)
            if fmu_dir is None:
                fmu_dir = default_fmu_dir(system, fmi_version)
                if build and fmu_dir is not None:
                    ensure_fmus(sysobj, fmu_dir, check_stale=(build == "stale"), fmi_version=fmi_version or 2)
        self.fmu_dir = Path(fmu_dir) if fmu_dir is not None else None
        self.paths = {c.name: sysobj.fmu_path(c, self.fmu_dir) for c in sysobj.components}
        self.descriptions = {}
        for c in sysobj.components:
            if self.fmu_dir is not None and not self.paths[c.name].is_file():
                check_fmu_dir(sysobj, self.fmu_dir)
            self.descriptions[c.name] = _read_md(self.paths[c.name], c.name)
        check_fmi_version(self.descriptions, self.paths, fmi_version)
        # resolve: every check of the settings against the system, once
        self.resolved: ResolvedRun = settings.resolve(sysobj, self.descriptions)

    system = property(lambda self: self.resolved.system, doc="The system with the settings applied.")
    scheme = property(lambda self: self.resolved.scheme, doc="The exchange scheme.")
    start = property(lambda self: self.resolved.start, doc="Start time [s].")
    stop = property(lambda self: self.resolved.stop, doc="Stop time [s].")
    h = property(lambda self: self.resolved.h, doc="Base communication step [s].")
    n_steps = property(lambda self: self.resolved.n_steps, doc="Number of base steps.")
    decimations = property(lambda self: list(self.resolved.decimations), doc="Step of each instance in base steps.")
    columns = property(lambda self: self.resolved.columns, doc="Recorded columns.")
    all_columns = property(lambda self: self.resolved.all_columns, doc="Every output column.")

    def _stepper(self, algo: Algorithm) -> Stepper:
        r = self.resolved
        if r.rollback_levels is None:
            return FixedStep(algo, r.start, r.h, r.n_steps)
        return Rollback(algo, r.start, r.h, r.rollback_levels, r.rollback_tol, r.watch, r.nominal,
                        strict=r.rollback_strict)

    def run(self, out: Optional[Path | str] = None, observers: Sequence[Observer] = (), keep: bool = True,
            progress: bool = False) -> Result:
        """Run from start to stop.

        Parameters
        ----------
        out : str or Path, optional
            CSV file written as the run goes.
        observers : sequence of Observer
            Extra observers (:class:`cosim.recorder.Observer`); one with ``wants_all = True`` sees
            every output column, the others the recorded ones.
        keep : bool
            Keep the rows in memory for the result.
        progress : bool
            Show a progress bar on stderr.

        Returns
        -------
        Result
            The recorded rows (empty without ``keep``) and ``stats``: ``steps``, ``h``, ``scheme``,
            ``decimations``, ``init_sweeps``, ``calls``, ``wall_s`` and with rollback ``rollback``.

        Raises
        ------
        CosimError
            When an FMU fails or returns a non-finite output; the rows up to then are in ``out``.
        """
        r = self.resolved
        rows = r.n_steps // r.rec_every + 1
        csv = CsvRecorder(out, expected_rows=rows) if out is not None else None
        mem = MemoryRecorder() if keep else None
        obs: List[Observer] = [o for o in (csv, mem) if o is not None] + list(observers)
        loggers = Loggers()
        names = r.system.names()
        slaves: List[FmuSlave] = []
        unzipped: Dict[Path, str] = {}
        owned: List[str] = []  # folders this run removes (see cosim.fmu.unzip)
        t_wall = _time.perf_counter()
        bar = None
        stats: Dict[str, object] = {}
        done = False
        try:
            for n in names:
                p = self.paths[n]
                if p not in unzipped:
                    try:
                        unzipped[p], own = unzip(p)
                        if own:
                            owned.append(unzipped[p])
                    except Exception as e:
                        raise CosimError(f"{n}: FMU file {p} is corrupt ({e})") from None
                try:
                    slaves.append(make_slave(n, p, self.descriptions[n], unzipped[p], r.outputs[n],
                                             r.inputs[n], loggers))
                except Exception as e:
                    raise CosimError(f"{n}: FMU file {p} cannot be loaded ({e})", instance=n) from None
            algo = Algorithm(slaves, r.links, r.decimations, r.scheme, r.order)
            for s in slaves:
                s.instantiate()
            for p in r.system.parameters:
                slaves[names.index(p.component)].set_start(p)
            for s in slaves:
                s.enter_initialization(r.start, r.stop)
            stats["init_sweeps"] = algo.initialize(r.start)
            for s in slaves:
                s.exit_initialization()

            full = [o for o in obs if getattr(o, "wants_all", False)]
            part = [o for o in obs if not getattr(o, "wants_all", False)]
            for o in part:
                o.start(r.columns)
            for o in full:
                o.start(r.all_columns)
            slot = {col: k for k, col in enumerate(r.all_columns)}
            sel = np.array([slot[c] for c in r.columns], dtype=int)
            identity = len(sel) == len(r.all_columns) and bool(np.all(sel == np.arange(len(sel))))
            share = identity and all(getattr(o, "copies_row", False) for o in part)  # hand them flat itself
            N, h, t0, every = r.n_steps, r.h, r.start, r.rec_every
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=N, unit="step", file=sys.stderr, leave=False,
                           bar_format="{percentage:3.0f}%|{bar}| {desc} [{elapsed}<{remaining}]")
                bar.set_description_str(f"t = {t0:g} s")
                tick = max(1, N // 200)
            flat = algo.flat  # every output, in all_columns order (algo.values are views of it)
            stepper = self._stepper(algo)
            base_step = stepper.base_step
            algo.exchange(0, t0, N == 0)  # then each base step ends with the exchange at its end
            for n in range(N + 1):
                t = t0 + n * h
                if n % every == 0 or n == N:
                    # fresh arrays each point (an observer may keep the row it was handed), except
                    # for observers that copy it themselves
                    if part:
                        row = flat if share else flat.copy() if identity else flat[sel]
                        for o in part:
                            o.observe(t, row)
                    if full:
                        everything = flat.copy()
                        for o in full:
                            o.observe(t, everything)
                if n == N:
                    break
                base_step(n)
                if bar is not None and (n + 1) % tick == 0:
                    bar.update(tick)
                    bar.set_description_str(f"t = {t0 + (n + 1) * h:.4g} s", refresh=False)
            stats["calls"] = dict(algo.calls)
            stats.update(stepper.stats())
            done = True
        finally:
            stats["wall_s"] = _time.perf_counter() - t_wall
            if bar is not None:
                bar.close()
            close_error = None
            for o in obs:
                try:
                    o.close()
                except Exception as e:  # every observer is closed; the first error is reported
                    close_error = close_error or e
            for s in slaves:
                s.close()
            for d in owned:
                shutil.rmtree(d, ignore_errors=True)
            if close_error is not None and done:  # (a run that failed reports its own error)
                if isinstance(close_error, CosimError):
                    raise close_error
                raise CosimError(f"recording the result failed: {close_error}") from close_error
        stats.update(steps=r.n_steps, h=r.h, scheme=r.scheme.value, decimations=dict(zip(names, r.decimations)))
        data = mem.arrays() if mem is not None else np.zeros((0, len(r.columns) + 1))
        return Result(list(r.columns), data, Path(out) if out is not None else None, stats)

    def close(self) -> None:
        """Remove the folder an ``.ssp`` was unpacked into (if any)."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def run(system: Optional[System | str | Path] = None, settings: Optional[RunSettings] = None, *,
        out: Optional[Path | str] = None, keep: bool = True, progress: bool = False,
        observers: Sequence[Observer] = (), fmu_dir: Optional[Path | str] = None, build: bool | str = True,
        step: Optional[float] = None, fmu_steps: Optional[Mapping[str, float]] = None,
        scheme: Scheme | str = Scheme.DEPENDENCY, order: Optional[Sequence[str]] = None,
        start: Optional[float] = None, stop: Optional[float] = None, output_interval: Optional[float] = None,
        set: Optional[Mapping[str, object] | Sequence[str]] = None,
        start_values: Optional[Mapping[str, object] | Sequence[str]] = None, record: Optional[Sequence[str]] = None,
        rollback_tol: Optional[float] = None, min_step: Optional[float] = None,
        rollback_strict: bool = False, practical: bool = False, fmi_version: Optional[int] = None) -> Result:
    """Run a co-simulation and return the recorded result.

    Either give the settings as one record, ``cosim.run(settings=RunSettings(stop=10.0))``, or as
    keywords, ``cosim.run(stop=10.0)`` (not both).

    Parameters
    ----------
    system : str, Path or System, optional
        An ``.ssd`` / ``.ssp`` file or a :class:`cosim.structure.System`; default the shipped system.
    settings : RunSettings, optional
        The run settings as one record (then none of the setting keywords below).
    out : str or Path, optional
        CSV file written as the run goes.
    keep : bool
        Keep the rows in memory for the result (default True).
    progress : bool
        Show a progress bar on stderr.
    observers : sequence of Observer
        Extra :class:`cosim.recorder.Observer` objects.
    fmu_dir : str or Path, optional
        Folder with the FMU files (see :class:`Execution`).
    build : bool or "stale"
        Build the project's FMUs into ``build/fmus`` for the shipped system when missing (True),
        also when older than ``fmus/`` ("stale"), or never (False).
    fmi_version : 2, 3 or None
        The FMUs' standard (see :class:`Execution`): 3 runs the FMI 3.0 set from ``build/fmus3``.
    step : float, optional
        Base communication step [s] (default: the system's, else 0.01).
    fmu_steps : mapping of str to float, optional
        ``{instance: step}``, each a whole multiple of ``step`` (multi-rate).
    scheme : {"dependency", "jacobi", "gauss-seidel"}
        Exchange scheme.
    order : sequence of str, optional
        Gauss-Seidel order of the instances.
    start, stop : float, optional
        Start and stop time [s] (default: the system's default experiment).
    output_interval : float, optional
        Time between recorded rows [s], a whole multiple of ``step``.
    set, start_values : mapping or sequence of str, optional
        Start values, ``{"inst.var": value}`` or ``["inst.var=value", ...]``
        (:attr:`RunSettings.start_values`; ``set`` is the older name, give one of them).
    record : sequence of str, optional
        Recorded columns or patterns (default every output).
    rollback_tol : float, optional
        Step-doubling error estimate with FMU-state rollback (:class:`cosim.algorithm.Rollback`;
        uniform steps only).
    min_step : float, optional
        Smallest rollback step, ``step / 2**k`` with k >= 1 (default ``step / 16``).
    rollback_strict : bool
        An estimate above the tolerance at the minimum step is an error.
    practical : bool
        The practical variant of the shipped system (beyond the paper): the start values of
        :data:`cosim.studies.scenario.PRACTICAL_SETTINGS` first, then ``set`` / ``start_values``.

    Returns
    -------
    Result
        ``result["plant.h"]``, ``result.time``; ``result.stats["rollback"]`` holds ``rejected``,
        ``estimates``, ``smallest_step``, ``steps_by_size`` and ``base_estimates``.

    Raises
    ------
    CosimError
        On a setting that does not fit the system (before anything runs) or a failing FMU.
    """
    if set is not None and start_values is not None:
        raise CosimError("give either set or start_values, not both")
    keywords = dict(step=step, fmu_steps=fmu_steps, scheme=scheme, order=order, start=start, stop=stop,
                    output_interval=output_interval, start_values=set if set is not None else start_values,
                    record=record, rollback_tol=rollback_tol,
                    min_step=min_step, rollback_strict=rollback_strict, practical=practical)
    if settings is None:
        settings = RunSettings.from_keywords(**keywords)
    elif any(v is not None for k, v in keywords.items() if k not in ("scheme", "rollback_strict", "practical")) or \
            Scheme(scheme) is not Scheme.DEPENDENCY or rollback_strict or practical:
        raise CosimError("give either settings=RunSettings(...) or setting keywords, not both")
    ex = Execution(system, settings, fmu_dir=fmu_dir, build=build, fmi_version=fmi_version)
    try:
        return ex.run(out=out, observers=observers, keep=keep, progress=progress)
    finally:
        ex.close()
