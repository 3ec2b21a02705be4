"""Execution: FMUs instantiated from a system structure, initialized, stepped and recorded.

:func:`run` is the library entry point::

    import cosim
    res = cosim.run(stop=10.0, step=0.01, set={"gndsc.design": 2})
    res["plant.h"], res.time

It reads the system (default: the shipped ``SystemStructure.ssd``), checks it against the FMUs'
model descriptions, instantiates one fmpy ``FMU2Slave`` per component, applies parameter and
input start values, exchanges values in initialization mode until they are consistent, runs the
chosen scheme on the base-step grid and hands each output point to the observers (CSV recorder,
in-memory recorder, summary).
"""
from __future__ import annotations

import ctypes
import fnmatch
import math
import shutil
import sys
import time as _time
import zipfile
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from cosim.algorithm import Algorithm, Link, Rollback, Scheme, count_steps, decimation, rollback_levels
from cosim.errors import CosimError
from cosim.recorder import CsvRecorder, MemoryRecorder, Observer
from cosim.structure import (DEFAULT_SSD, Experiment, ParameterBinding, System, binding_from_text,
                             load_system, validate, variables, with_overrides)

DEFAULT_STEP = 0.01
STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


# ---- FMU adapter -------------------------------------------------------------------------------
class _Logger:
    """One FMI logger callback for all instances; keeps the last messages of each instance."""

    def __init__(self):
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        self.messages: Dict[str, deque] = {}
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(self.callbacks))

    def _log(self, env, instance, status, category, message):
        if status >= 1:  # warning and worse
            name = instance.decode("utf-8", "replace") if instance else "?"
            self.messages.setdefault(name, deque(maxlen=5)).append(
                (STATUS[status] if 0 <= status < len(STATUS) else str(status),
                 message.decode("utf-8", "replace") if message else ""))

    def last(self, instance: str) -> str:
        q = self.messages.get(instance)
        return q[-1][1] if q else ""


class FmuSlave:
    """One FMU instance seen through the :class:`cosim.algorithm.Slave` interface."""

    def __init__(self, name: str, path: Path, md, unzipdir: str, outputs: Sequence[str],
                 inputs: Sequence[str], logger: _Logger):
        from fmpy.fmi2 import FMU2Slave

        self.name = name
        self.path = Path(path)
        self.md = md
        self.logger = logger
        self.model = md.modelName
        vinfo = variables(md)
        self.output_names = list(outputs)
        self.input_names = list(inputs)
        self._out_vr = [vinfo[n].valueReference for n in outputs]
        self._in_vr = [vinfo[n].valueReference for n in inputs]
        pos = {n: k for k, n in enumerate(inputs)}
        deps_by_name = {o.variable.name: o.dependencies for o in md.outputs}
        self.deps: List[Optional[Tuple[int, ...]]] = []
        for n in outputs:
            d = deps_by_name.get(n)
            self.deps.append(None if d is None else tuple(pos[v.name] for v in d if v.name in pos))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        # the C functions fmpy wraps, called directly (status checked here: > fmi2Warning fails)
        fns = self.fmu._functions
        self._c_get, self._c_set, self._c_step = fns["fmi2GetReal"], fns["fmi2SetReal"], fns["fmi2DoStep"]
        self._get_bufs: Dict[Tuple[int, ...], tuple] = {}
        self._set_bufs: Dict[Tuple[int, ...], tuple] = {}
        self.component = None
        self.time = None

    def _fail(self, what: str, e, t: Optional[float]) -> CosimError:
        """The error of a failed FMI call; ``e`` is fmpy's exception or the returned status."""
        code = e if isinstance(e, int) else getattr(e, "status", None)
        status = STATUS[code] if isinstance(code, int) and 0 <= code < 6 else "error"
        msg = self.logger.last(self.name)
        when = f" at t = {t:.10g} s" if t is not None else ""
        return CosimError(f"{self.name} ({self.path.name}): {what}{when} returned {status}"
                          + (f": {msg}" if msg else ""), instance=self.name, time=t, status=status)

    def instantiate(self):
        try:
            self.fmu.instantiate(callbacks=self.logger.callbacks, loggingOn=True)
        except Exception as e:
            raise CosimError(f"{self.name} ({self.path.name}): instantiation failed: {e}"
                             + (f": {self.logger.last(self.name)}" if self.logger.last(self.name) else ""),
                             instance=self.name) from None
        self.component = self.fmu.component

    def call(self, what: str, fn, *args, t=None):
        from fmpy.fmi1 import FMICallException
        try:
            return fn(*args)
        except FMICallException as e:
            raise self._fail(what, e, t) from None

    def set_start(self, binding: ParameterBinding):
        vr = [variables(self.md)[binding.variable].valueReference]
        fn = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
              "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[binding.type]
        self.call(f"setting {binding.variable} = {binding.value!r}", fn, vr, [binding.value])

    def bind_get(self, idx, out: Optional[np.ndarray] = None):
        """A callable reading outputs ``idx`` (one fmi2GetReal) and returning them as a numpy array.

        ``out`` (a contiguous float64 array of ``len(idx)``): read straight into its memory (the
        caller keeps it alive); else into a buffer of this binding. Call after instantiation.
        """
        n = len(idx)
        vr = (ctypes.c_uint * n)(*[self._out_vr[k] for k in idx])
        if out is None:
            buf = (ctypes.c_double * n)()
            view = np.frombuffer(buf, dtype=np.float64)
        else:
            assert out.dtype == np.float64 and out.flags.c_contiguous and len(out) == n
            buf = (ctypes.c_double * n).from_address(out.ctypes.data)
            view = out
        c_get, comp, fail = self._c_get, self.component, self._fail

        def read():
            st = c_get(comp, vr, n, buf)
            if st > 1:
                raise fail("fmi2GetReal", st, self.time) from None
            return view
        return read

    def bind_set(self, idx):
        """(write, values): ``write()`` sets inputs ``idx`` (one fmi2SetReal) from the float64
        array ``values`` the caller fills first. Call after instantiation."""
        n = len(idx)
        vr = (ctypes.c_uint * n)(*[self._in_vr[k] for k in idx])
        buf = (ctypes.c_double * n)()
        c_set, comp, fail = self._c_set, self.component, self._fail

        def write():
            st = c_set(comp, vr, n, buf)
            if st > 1:
                raise fail("fmi2SetReal", st, self.time) from None
        return write, np.frombuffer(buf, dtype=np.float64)

    def get(self, idx):
        b = self._get_bufs.get(idx)
        if b is None:
            b = self._get_bufs[idx] = self.bind_get(idx)
        return b()

    def set(self, idx, values):
        b = self._set_bufs.get(idx)
        if b is None:
            b = self._set_bufs[idx] = self.bind_set(idx)
        b[1][:] = values
        b[0]()

    def do_step(self, t, h):
        st = self._c_step(self.component, t, h, 1)
        if st > 1:
            raise self._fail(f"fmi2DoStep (h = {h:.10g} s)", st, t) from None
        self.time = t + h

    # ---- FMU state (rollback) --------------------------------------------------------------------
    def get_state(self):
        return self.call("fmi2GetFMUstate", self.fmu.getFMUstate, t=self.time), self.time

    def set_state(self, saved):
        self.call("fmi2SetFMUstate", self.fmu.setFMUstate, saved[0], t=saved[1])
        self.time = saved[1]

    def free_state(self, saved):
        self.call("fmi2FreeFMUstate", self.fmu.freeFMUstate, saved[0], t=self.time)

    def close(self):
        if self.component is not None:
            try:
                self.fmu.terminate()
            except Exception:
                pass
            try:
                self.fmu.freeInstance()
            except Exception:
                pass
            self.component = None


# ---- FMU files ---------------------------------------------------------------------------------
def _read_md(path: Path, instance: str):
    from fmpy import read_model_description

    if not path.is_file():
        raise CosimError(f"{instance}: FMU file {path} not found")
    try:
        md = read_model_description(str(path), validate=False)
    except zipfile.BadZipFile:
        raise CosimError(f"{instance}: FMU file {path} is corrupt (not a zip archive)") from None
    except Exception as e:
        raise CosimError(f"{instance}: FMU file {path} is corrupt ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    if md.coSimulation is None:
        raise CosimError(f"{instance}: FMU {path} does not support co-simulation")
    if md.fmiVersion != "2.0":
        raise CosimError(f"{instance}: FMU {path} is FMI {md.fmiVersion}; this master runs FMI 2.0")
    return md


def default_fmu_dir(system_path) -> Optional[Path]:
    """``build/fmus`` for the shipped system, None (sources relative to the .ssd) otherwise."""
    from cosim.build import DEFAULT_OUT

    if system_path is None or Path(system_path).resolve() == DEFAULT_SSD.resolve():
        return Path(DEFAULT_OUT)
    return None


def ensure_fmus(system: System, fmu_dir: Optional[Path], check_stale: bool = False,
                log=lambda msg: print(msg, file=sys.stderr)) -> None:
    """Build the project's FMUs the system needs when they are missing (or stale) in ``fmu_dir``.

    The FMUs are built into a temporary folder beside ``fmu_dir`` and moved in with an atomic
    rename, so another process reading ``fmu_dir`` never sees a half-written file.
    """
    import os
    import tempfile

    from cosim.build import FMU_SOURCES, build_fmus
    import fmus

    if fmu_dir is None:
        return
    fmu_dir = Path(fmu_dir)
    root = Path(fmus.__file__).resolve().parent
    newest = max((p.stat().st_mtime for p in root.rglob("*.py")), default=0.0) if check_stale else 0.0
    need = []
    for c in system.components:
        model = Path(c.source).stem
        if model not in FMU_SOURCES or model in need:
            continue
        p = fmu_dir / Path(c.source).name
        if not p.is_file() or (check_stale and p.stat().st_mtime < newest):
            need.append(model)
    if not need:
        return
    for model in need:
        if not (root / FMU_SOURCES[model]).is_file():
            raise CosimError(f"cannot build {model}: source {root / FMU_SOURCES[model]} not found")
    log(f"hfv-cosim: building {', '.join(need)} into {fmu_dir} (missing or older than fmus/)")
    fmu_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".build-", dir=fmu_dir) as tmp:
        for model, path in build_fmus(tmp, names=need).items():
            os.replace(path, fmu_dir / Path(path).name)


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
def _select(all_cols: Sequence[str], patterns: Optional[Iterable[str]]) -> List[str]:
    if patterns is None:
        return list(all_cols)
    chosen: List[str] = []
    for pat in patterns:
        for p in [x.strip() for x in pat.split(",") if x.strip()]:
            hits = [c for c in all_cols if fnmatch.fnmatchcase(c, p) or c.split(".")[0] == p]
            if not hits:
                raise CosimError(f"--record {p}: matches no output (outputs are INSTANCE.VAR, e.g. {all_cols[0]})")
            chosen += [c for c in hits if c not in chosen]
    return chosen


class Execution:
    """A system ready to run: FMUs loaded and checked, settings validated (nothing runs yet)."""

    def __init__(self, system: Optional[System | str | Path] = None, *, fmu_dir=None,
                 step: Optional[float] = None, fmu_steps: Optional[Mapping[str, float]] = None,
                 scheme: Scheme | str = Scheme.DEPENDENCY, order: Optional[Sequence[str]] = None,
                 start: Optional[float] = None, stop: Optional[float] = None,
                 output_interval: Optional[float] = None,
                 set: Optional[Mapping[str, object] | Sequence[str]] = None,
                 record: Optional[Sequence[str]] = None, build: bool | str = True,
                 rollback_tol: Optional[float] = None, min_step: Optional[float] = None,
                 rollback_strict: bool = False, practical: bool = False):
        self._tmp = None
        if isinstance(system, System):
            sysobj, sys_path = system, None
        else:
            sys_path = system
            sysobj, self._tmp = load_system(system)
        if fmu_dir is None and not isinstance(system, System):
            fmu_dir = default_fmu_dir(sys_path)
            if build and fmu_dir is not None:
                ensure_fmus(sysobj, fmu_dir, check_stale=(build == "stale"))
        elif fmu_dir is not None and build:
            fmu_dir = Path(fmu_dir)
            if not any(fmu_dir.glob("*.fmu")):
                ensure_fmus(sysobj, fmu_dir)
        self.fmu_dir = Path(fmu_dir) if fmu_dir is not None else None
        try:
            self.scheme = Scheme(scheme)
        except ValueError:
            raise CosimError(f"scheme '{scheme}': expected one of {', '.join(s.value for s in Scheme)}") from None

        self.paths = {c.name: sysobj.fmu_path(c, self.fmu_dir) for c in sysobj.components}
        self.descriptions = {c.name: _read_md(self.paths[c.name], c.name) for c in sysobj.components}

        # start values: --set text ("inst.var=value") or a mapping {"inst.var": value}
        extra: List[ParameterBinding] = []
        if practical:  # the practical variant (issue 15); values given in ``set`` still win
            extra += [binding_from_text(sysobj, self.descriptions, f"{k}={_text(v)}")
                      for k, v in PRACTICAL_SETTINGS.items()]
        if set:
            items = set.items() if isinstance(set, Mapping) else [(a, None) for a in set]
            for key, value in items:
                text = key if value is None else f"{key}={_text(value)}"
                extra.append(binding_from_text(sysobj, self.descriptions, text))
        exp = sysobj.experiment
        exp = Experiment(exp.start if start is None else float(start), exp.stop if stop is None else float(stop),
                         exp.step if step is None else float(step))
        if exp.step is None:
            exp = Experiment(exp.start, exp.stop, DEFAULT_STEP)
        if exp.stop is None:
            raise CosimError("no stop time: give --stop (the system description has none)")
        steps = {c.name: c.step for c in sysobj.components if c.step is not None}
        steps.update(dict(fmu_steps or {}))
        self.system = with_overrides(sysobj, extra, steps, exp)
        validate(self.system, self.descriptions)

        names = self.system.names()
        self.h = exp.step
        self.decimations = decimation(self.h, steps, names)
        self.start, self.stop = exp.start, exp.stop
        self.n_steps = count_steps(self.start, self.stop, self.h)
        if output_interval is None:
            self.rec_every = 1
        else:
            self.rec_every = decimation(self.h, {"output interval": float(output_interval)}, ["output interval"])[0]
        if order is not None:
            unknown = [o for o in order if o not in names]
            if unknown or sorted(order) != sorted(names):
                raise CosimError(f"order {','.join(order)}: expected each of {', '.join(names)} once")
            self.order = [names.index(o) for o in order]
        else:
            self.order = None

        # variables the master reads and sets
        self.outputs = {n: [v.name for v in self.descriptions[n].modelVariables
                            if v.causality == "output" and v.type == "Real"] for n in names}
        self.inputs = {n: [] for n in names}
        for c in self.system.connections:
            if c.end_connector not in self.inputs[c.end_element]:
                self.inputs[c.end_element].append(c.end_connector)
        self.all_columns = [f"{n}.{o}" for n in names for o in self.outputs[n]]
        self.columns = _select(self.all_columns, record)
        self._slot = {col: k for k, col in enumerate(self.all_columns)}

        # rollback (step-doubling estimate): uniform steps only
        self.rollback_tol = rollback_tol
        self.rollback_strict = bool(rollback_strict)
        self.rollback_levels = None
        if rollback_tol is None:
            if min_step is not None:
                raise CosimError("min step: only used with a rollback tolerance (--rollback-tol)")
        else:
            self.rollback_levels = rollback_levels(self.h, min_step, rollback_tol)
            if any(d != 1 for d in self.decimations):
                raise CosimError("rollback runs every instance at the base step: it cannot be combined "
                                 "with --fmu-step multi-rate steps")
            for n in names:
                if not self.descriptions[n].coSimulation.canGetAndSetFMUstate:
                    raise CosimError(f"{n}: FMU {self.paths[n].name} cannot get and set its state: no rollback")

    def _links(self) -> List[Link]:
        names = self.system.names()
        return [Link(names.index(c.start_element), self.outputs[c.start_element].index(c.start_connector),
                     names.index(c.end_element), self.inputs[c.end_element].index(c.end_connector))
                for c in self.system.connections]

    def _watch(self, slaves):
        """Outputs of the rollback estimate: the connected outputs (all outputs when nothing is
        connected) and their scales: the declared nominal value, else 1."""
        links = self._links()
        watch = sorted({(ln.src, ln.src_out) for ln in links}) or [
            (i, o) for i, s in enumerate(slaves) for o in range(len(s.output_names))]
        nominal = []
        for i, o in watch:
            name = slaves[i].output_names[o]
            v = next(x for x in slaves[i].md.modelVariables if x.name == name)
            try:
                nom = abs(float(v.nominal)) if getattr(v, "nominal", None) is not None else 1.0
            except (TypeError, ValueError):
                nom = 1.0
            nominal.append(nom if nom > 0 and math.isfinite(nom) else 1.0)
        return watch, nominal

    def run(self, out: Optional[Path | str] = None, observers: Sequence[Observer] = (), keep: bool = True,
            progress: bool = False) -> Result:
        """Run from start to stop; record to ``out`` (CSV) and/or memory (``keep``)."""
        from fmpy import extract

        obs: List[Observer] = []
        csv = CsvRecorder(out) if out is not None else None
        mem = MemoryRecorder() if keep else None
        obs = [o for o in (csv, mem) if o is not None] + list(observers)
        logger = _Logger()
        names = self.system.names()
        slaves: List[FmuSlave] = []
        unzipped: Dict[Path, str] = {}
        t_wall = _time.perf_counter()
        bar = None
        stats: Dict[str, object] = {}
        try:
            for n in names:
                p = self.paths[n]
                if p not in unzipped:
                    try:
                        unzipped[p] = extract(str(p))
                    except Exception as e:
                        raise CosimError(f"{n}: FMU file {p} is corrupt ({e})") from None
                try:
                    slaves.append(FmuSlave(n, p, self.descriptions[n], unzipped[p], self.outputs[n],
                                           self.inputs[n], logger))
                except Exception as e:
                    raise CosimError(f"{n}: FMU file {p} cannot be loaded ({e})", instance=n) from None
            algo = Algorithm(slaves, self._links(), self.decimations, self.scheme, self.order)
            for s in slaves:
                s.instantiate()
            for p in self.system.parameters:
                slaves[names.index(p.component)].set_start(p)
            for s in slaves:
                s.call("fmi2SetupExperiment", s.fmu.setupExperiment, None, self.start, self.stop, t=self.start)
                s.call("fmi2EnterInitializationMode", s.fmu.enterInitializationMode, t=self.start)
                s.time = self.start
            stats["init_sweeps"] = algo.initialize(self.start)
            for s in slaves:
                s.call("fmi2ExitInitializationMode", s.fmu.exitInitializationMode, t=self.start)

            full = [o for o in obs if getattr(o, "wants_all", False)]
            part = [o for o in obs if not getattr(o, "wants_all", False)]
            for o in part:
                o.start(self.columns)
            for o in full:
                o.start(self.all_columns)
            sel = np.array([self._slot[c] for c in self.columns], dtype=int)
            identity = len(sel) == len(self.all_columns) and bool(np.all(sel == np.arange(len(sel))))
            N, h, t0, every = self.n_steps, self.h, self.start, self.rec_every
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=N, unit="step", file=sys.stderr, leave=False,
                           bar_format="{percentage:3.0f}%|{bar}| {desc} [{elapsed}<{remaining}]")
                bar.set_description_str(f"t = {t0:g} s")
                tick = max(1, N // 200)
            flat = algo._flat  # every output, in all_columns order (algo.values are views of it)
            rb = None
            if self.rollback_levels is not None:
                rb = Rollback(algo, t0, h, self.rollback_levels, float(self.rollback_tol),
                              *self._watch(slaves), strict=self.rollback_strict)
            exchange, step = algo.exchange, algo.step
            for n in range(N + 1):
                t = t0 + n * h
                if rb is None or n == 0:
                    exchange(n, t, n == N)  # with rollback, each step ends with the exchange
                if n % every == 0 or n == N:
                    # fresh arrays each point: an observer may keep the row it was handed
                    if part:
                        row = flat.copy() if identity else flat[sel]
                        for o in part:
                            o.observe(t, row)
                    if full:
                        everything = flat.copy()
                        for o in full:
                            o.observe(t, everything)
                if n == N:
                    break
                if rb is None:
                    step(n, N, t0, h)
                else:
                    rb.base_step(n)
                if bar is not None and (n + 1) % tick == 0:
                    bar.update(tick)
                    bar.set_description_str(f"t = {t0 + (n + 1) * h:.4g} s", refresh=False)
            stats["calls"] = dict(algo.calls)
            if rb is not None:
                stats["rollback"] = rb.stats()
        finally:
            stats["wall_s"] = _time.perf_counter() - t_wall
            if bar is not None:
                bar.close()
            for o in obs:
                try:
                    o.close()
                except Exception:
                    pass
            for s in slaves:
                s.close()
            for d in unzipped.values():
                shutil.rmtree(d, ignore_errors=True)
        stats.update(steps=self.n_steps, h=self.h, scheme=self.scheme.value, decimations=dict(zip(names, self.decimations)))
        data = mem.arrays() if mem is not None else np.zeros((0, len(self.columns) + 1))
        return Result(list(self.columns), data, Path(out) if out is not None else None, stats)

    def close(self):
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


#: ``practical=True`` / ``hfv-cosim run --practical``: the GNDSC practical set, the PID limited to
#: Phi <= 1.0 with anti-windup and the plant's actuator limits on (beyond the paper, issue 15).
PRACTICAL_SETTINGS = {"gndsc.variant": 1, "pid.limits": True, "pid.Phi_max": 1.0, "plant.limits": True}


def _text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def run(system: Optional[System | str | Path] = None, *, out=None, keep: bool = True, progress: bool = False,
        observers: Sequence[Observer] = (), **settings) -> Result:
    """Run a co-simulation and return the recorded :class:`Result`.

    Parameters
    ----------
    system : path of an ``.ssd`` / ``.ssp`` or a :class:`cosim.structure.System`; default the shipped system.
    out : CSV file written as the run goes (optional).
    keep : keep the rows in memory for the result (default True).
    progress : show a progress bar on stderr.
    observers : extra :class:`cosim.recorder.Observer` objects.
    **settings : ``fmu_dir``, ``step``, ``fmu_steps`` ({instance: step}), ``scheme``
        ("dependency", "jacobi", "gauss-seidel"), ``order`` (instance names, Gauss-Seidel),
        ``start``, ``stop``, ``output_interval``, ``set`` ({"inst.var": value} or
        ["inst.var=value", ...]), ``record`` (column names or patterns), ``build`` (True: build
        the project's FMUs into the default ``build/fmus`` or an empty ``fmu_dir`` when missing;
        "stale": also when older than the sources in fmus/, as ``hfv-cosim run`` does; False: never),
        ``rollback_tol`` (step-doubling error estimate with FMU-state rollback, see
        :class:`cosim.algorithm.Rollback`; uniform steps only), ``min_step`` (step / 2**k, k >= 1;
        default step / 16), ``rollback_strict`` (an estimate above the tolerance at the minimum step
        is an error instead of taking minimum steps), ``practical`` (True: the start values of
        :data:`PRACTICAL_SETTINGS` first, then ``set``). ``result.stats["rollback"]`` holds
        ``rejected``, ``estimates``, ``smallest_step``, ``steps_by_size`` and ``base_estimates``.
    """
    ex = Execution(system, **settings)
    try:
        return ex.run(out=out, observers=observers, keep=keep, progress=progress)
    finally:
        ex.close()
