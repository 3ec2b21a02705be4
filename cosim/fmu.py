"""The FMU adapters: one fmpy ``FMU2Slave`` (:class:`FmuSlave`) or ``FMU3Slave`` (:class:`FmuSlave3`)
seen through the :class:`cosim.algorithm.Slave` interface, the FMI loggers shared by all instances,
and the model-description reader. :func:`make_slave` picks the adapter from the model description."""
from __future__ import annotations

import ctypes
import functools
import os
import re
import shutil
import socket
import tempfile
import threading
import zipfile
from collections import deque
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from cosim.errors import CosimError
from cosim.structure import ParameterBinding, variables

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


def _load_fmicall():
    """``cosim._fmicall`` (the step's three FMI 2.0 calls made from C, built by ``pip install`` where a
    C compiler is found), or None: ctypes makes them then. ``HFV_COSIM_PURE_PYTHON=1`` switches it off."""
    from fmus.common.kernels import load
    return load("_fmicall", "cosim")


_FMICALL = _load_fmicall()
#: the kinds of call of a program (cosim/_fmicall.c)
_OP_STEP, _OP_GET_FINITE, _OP_GET_INTO, _OP_SET_FROM = range(4)


@functools.lru_cache(maxsize=None)
def fmpy_slave(version: int):
    """fmpy's ``FMU2Slave`` (``version`` 2) or ``FMU3Slave`` (3), deriving its table of FMI functions
    once per process: fmpy reads each function's argument and result types from its annotated
    methods with ``inspect`` at every instantiation (~3 ms an instance); here its own loader runs for
    the first instance and the table it made is applied to each later instance's library."""
    if version == 2:
        from fmpy.fmi2 import FMU2Slave as base
    else:
        from fmpy.fmi3 import FMU3Slave as base
    table: List[tuple] = []

    def _loadFunctions(self) -> None:
        if not table:
            base._loadFunctions(self)
            table[:] = [(n, f.argnames, f.argtypes, f.restype) for n, f in self._functions.items()]  # at once
            return
        dll, functions = self.dll, self._functions
        for name, argnames, argtypes, restype in table:
            f = getattr(dll, name)
            f.argnames, f.argtypes, f.restype = argnames, argtypes, restype
            functions[name] = f

    # the same class name: fmpy picks the functions' prefix (fmi2, fmi3) by it
    return type(base.__name__, (base,), {"_loadFunctions": _loadFunctions, "__module__": __name__})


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
    """One FMI 2.0 FMU instance seen through the :class:`cosim.algorithm.Slave` interface."""

    fmi_version = 2
    #: the standard's function names (in errors) and fmpy's methods for them
    _NAMES = {"get": "fmi2GetReal", "set": "fmi2SetReal", "get_state": ("fmi2GetFMUstate", "getFMUstate"),
              "set_state": ("fmi2SetFMUstate", "setFMUstate"), "free_state": ("fmi2FreeFMUstate", "freeFMUstate")}

    def __init__(self, name: str, path: Path, md, unzipdir: str, outputs: Sequence[str],
                 inputs: Sequence[str], logger: _Logger):
        self._describe(name, path, md, outputs, inputs, logger)
        self.fmu = fmpy_slave(2)(guid=md.guid, unzipDirectory=unzipdir,
                                 modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        # the C functions fmpy wraps, called directly (status checked here: > fmi2Warning fails), as
        # fresh function pointers without argtypes: every argument is passed as a ctypes object of
        # the C type (no per-call conversion); see _raw
        self._lib = self.fmu.dll
        self._nogil = True
        if str(md.generationTool or "").startswith("PythonFMU"):
            # an FMU that runs Python in this interpreter takes the GIL back at once on every call:
            # call it with the GIL held (ctypes.PyDLL), not released and taken back twice per call
            self._lib = ctypes.PyDLL(self.fmu.dll._name, handle=self.fmu.dll._handle)
            self._nogil = False
        self._c_get, self._c_set, self._c_step = (self._raw(n) for n in ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep"))
        self._calls = _FMICALL  # the step's calls made from C where cosim._fmicall is built
        self._step_fn = ctypes.cast(self._c_step, ctypes.c_void_p).value
        self._get_bufs: Dict[Tuple[int, ...], tuple] = {}
        self._set_bufs: Dict[Tuple[int, ...], tuple] = {}
        self.component = None
        self.time = None

    def _raw(self, name: str):
        """``name`` from the FMU's library without argtypes (fmpy's own pointer has them): the
        caller passes ctypes objects (c_void_p component, c_size_t counts, c_double times)."""
        f = self._lib[name]
        f.restype = ctypes.c_int
        return f

    def _describe(self, name, path, md, outputs, inputs, logger):
        """What both standards' adapters know from the model description."""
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
        self._c_comp = ctypes.c_void_p(self.component)
        self._c_h = None

    def call(self, what: str, fn, *args, t=None):
        from fmpy.fmi1 import FMICallException
        try:
            return fn(*args)
        except FMICallException as e:
            raise self._fail(what, e, t) from None

    def enter_initialization(self, start: float, stop: Optional[float]):
        """setupExperiment and enterInitializationMode."""
        self.call("fmi2SetupExperiment", self.fmu.setupExperiment, None, start, stop, t=start)
        self.call("fmi2EnterInitializationMode", self.fmu.enterInitializationMode, t=start)
        self.time = start

    def exit_initialization(self):
        self.call("fmi2ExitInitializationMode", self.fmu.exitInitializationMode, t=self.time)

    def set_start(self, binding: ParameterBinding):
        vr = [variables(self.md)[binding.variable].valueReference]
        fn = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
              "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[binding.type]
        self.call(f"setting {binding.variable} = {binding.value!r}", fn, vr, [binding.value])

    def bind_get(self, idx, out: Optional[np.ndarray] = None):
        """A callable reading outputs ``idx`` (one fmi2GetReal / fmi3GetFloat64) and returning them as a
        numpy array.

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
        c_get, args, fail, what = self._c_get, self._value_args(vr, n, buf), self._fail, self._NAMES["get"]
        if self._calls is not None:  # the same call from C
            return self._c_caller(self._calls.get, (ctypes.cast(c_get, ctypes.c_void_p).value, self.component,
                                                    ctypes.addressof(vr), n, ctypes.addressof(buf), self._nogil),
                                  what, (vr, buf), view)

        def read():
            st = c_get(*args)
            if st > 1:
                raise fail(what, st, self.time) from None
            return view
        return read

    def bind_set(self, idx):
        """(write, values): ``write()`` sets inputs ``idx`` (one fmi2SetReal / fmi3SetFloat64) from the
        float64 array ``values`` the caller fills first. Call after instantiation."""
        n = len(idx)
        vr = (ctypes.c_uint * n)(*[self._in_vr[k] for k in idx])
        buf = (ctypes.c_double * n)()
        c_set, args, fail, what = self._c_set, self._value_args(vr, n, buf), self._fail, self._NAMES["set"]
        if self._calls is not None:  # the same call from C
            return self._c_caller(self._calls.set, (ctypes.cast(c_set, ctypes.c_void_p).value, self.component,
                                                    ctypes.addressof(vr), n, ctypes.addressof(buf), self._nogil),
                                  what, (vr, buf)), np.frombuffer(buf, dtype=np.float64)

        def write():
            st = c_set(*args)
            if st > 1:
                raise fail(what, st, self.time) from None
        return write, np.frombuffer(buf, dtype=np.float64)

    def bind_get_checked(self, idx, out: np.ndarray):
        """``bad()``: reads outputs ``idx`` into ``out`` (a contiguous float64 array the caller keeps
        alive) by one fmi2GetReal made from C, and returns True when a value read is not finite (the
        caller names it), else False. None where cosim._fmicall is not built (use :meth:`bind_get`).
        ``bad.op``, ``bad.error``: see :meth:`_c_binding`."""
        if self._calls is None:
            return None
        n = len(idx)
        assert out.dtype == np.float64 and out.flags.c_contiguous and len(out) == n
        vr = (ctypes.c_uint * n)(*[self._out_vr[k] for k in idx])
        return self._c_binding(_OP_GET_FINITE, vr, n, out.ctypes.data, 0, 0, (vr, out))

    def bind_get_into(self, idx, base: np.ndarray, dst: Sequence[int]):
        """``bad()`` as :meth:`bind_get_checked`, for outputs ``idx`` read into ``base[dst]`` (``base``
        a contiguous float64 array the caller keeps alive): read into a buffer, scattered from C."""
        if self._calls is None:
            return None
        vr, n, buf, where = self._indexed(self._out_vr, idx, base, dst)
        return self._c_binding(_OP_GET_INTO, vr, n, ctypes.addressof(buf), base.ctypes.data, where.ctypes.data,
                               (vr, buf, where, base))

    def bind_set_from(self, idx, base: np.ndarray, src: Sequence[int]):
        """``write()``: sets inputs ``idx`` to ``base[src]`` (``base`` a contiguous float64 array the
        caller keeps alive) by one fmi2SetReal made from C. None where cosim._fmicall is not built
        (use :meth:`bind_set`). ``write.op``, ``write.error``: see :meth:`_c_binding`."""
        if self._calls is None:
            return None
        vr, n, buf, where = self._indexed(self._in_vr, idx, base, src)
        return self._c_binding(_OP_SET_FROM, vr, n, ctypes.addressof(buf), base.ctypes.data, where.ctypes.data,
                               (vr, buf, where, base))

    @staticmethod
    def _indexed(refs: Sequence[int], idx, base: np.ndarray, positions: Sequence[int]) -> tuple:
        """(value references of ``idx``, n, a buffer of n doubles, ``positions`` as intp indices) of a
        read into or a write from ``base[positions]``."""
        n = len(idx)
        assert base.dtype == np.float64 and base.flags.c_contiguous and all(0 <= k < len(base) for k in positions)
        return ((ctypes.c_uint * n)(*[refs[k] for k in idx]), n, (ctypes.c_double * n)(),
                np.array(positions, dtype=np.intp))

    def _c_binding(self, kind: int, vr, n: int, values: int, base: int, index: int, keep: tuple):
        """``f(t=None)``: the call ``kind`` (get_finite, get_into or set_from of cosim._fmicall) made from
        C, an error for a status worse than fmi2Warning, else True where a value read is not finite;
        ``f.op``, the same call for a program (see :meth:`program`); ``f.error(status)``, its error.
        ``keep``: the buffers whose addresses the call holds (alive as long as ``f``)."""
        if kind == _OP_SET_FROM:
            call, c_fn, what = self._calls.set_from, self._c_set, self._NAMES["set"]
        else:
            call = self._calls.get_finite if kind == _OP_GET_FINITE else self._calls.get_into
            c_fn, what = self._c_get, self._NAMES["get"]
        fail = self._fail
        op = (kind, ctypes.cast(c_fn, ctypes.c_void_p).value, self.component, ctypes.addressof(vr), n, values,
              base, index, int(self._nogil))
        args = op[1:6] + (op[6:8] if kind != _OP_GET_FINITE else ()) + (self._nogil,)

        def f(t=None, _keep=keep):
            st = call(*args)
            if st > 1:
                raise fail(what, st, self.time) from None
            return st < 0
        f.op, f.error = op, lambda st: fail(what, st, self.time)
        return f

    def step_op(self):
        """This FMU's fmi2DoStep as a call of a program (see :meth:`program`), or None where
        cosim._fmicall is not built."""
        if self._calls is None:
            return None
        return (_OP_STEP, self._step_fn, self.component, 0, 0, 0, 0, 0, int(self._nogil))

    def step_error(self, status: int, t: float, h: float) -> CosimError:
        """The error :meth:`do_step` raises for ``status``."""
        return self._fail(f"fmi2DoStep (h = {h:.10g} s)", status, t)

    @staticmethod
    def program(ops: Sequence[tuple]):
        """``run(t, h)``: the calls ``ops`` (each a ``step_op()`` or the ``op`` of a binding) made in
        order by one call into C, returning None, or ``(k, status)`` for the first call that failed
        (status -1: a get read a value that is not finite); the calls after it are not made. The
        bindings must stay alive as long as ``run``. None where cosim._fmicall is not built."""
        if _FMICALL is None:
            return None
        return functools.partial(_FMICALL.run, _FMICALL.program(tuple(ops)))

    def _c_caller(self, call, args: tuple, what: str, keep: tuple, result=None):
        """``f(t=None)``: ``call(*args)`` (a function of cosim._fmicall), an error naming ``what`` where
        it returns a status worse than fmi2Warning, else ``result``. ``keep``: the buffers whose
        addresses ``args`` holds (alive as long as ``f``)."""
        fail = self._fail

        def f(t=None, _keep=keep):
            st = call(*args)
            if st > 1:
                raise fail(what, st, self.time) from None
            return result
        return f

    def _value_args(self, vr, n: int, buf) -> tuple:
        """The arguments of fmi2GetReal / fmi2SetReal for ``n`` values ``vr`` in ``buf``."""
        return self._c_comp, vr, ctypes.c_size_t(n), buf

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
        if self._calls is not None:  # the same call from C
            st = self._calls.step(self._step_fn, self.component, t, h, self._nogil)
            if st > 1:
                raise self._fail(f"fmi2DoStep (h = {h:.10g} s)", st, t) from None
            self.time = t + h
            return
        ch = self._c_h
        if ch is None or ch.value != h:  # the step as a C double, made once while it stays the same
            ch = self._c_h = ctypes.c_double(h)
        st = self._c_step(self._c_comp, ctypes.c_double(t), ch, 1)
        if st > 1:
            raise self._fail(f"fmi2DoStep (h = {h:.10g} s)", st, t) from None
        self.time = t + h

    # ---- FMU state (rollback) --------------------------------------------------------------------
    def get_state(self):
        name, method = self._NAMES["get_state"]
        return self.call(name, getattr(self.fmu, method), t=self.time), self.time

    def set_state(self, saved):
        name, method = self._NAMES["set_state"]
        self.call(name, getattr(self.fmu, method), saved[0], t=saved[1])
        self.time = saved[1]

    def free_state(self, saved):
        name, method = self._NAMES["free_state"]
        self.call(name, getattr(self.fmu, method), saved[0], t=self.time)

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


class _Logger3:
    """The FMI 3.0 log-message callback for all instances (the instance environment is a key)."""

    def __init__(self):
        from fmpy.fmi3 import fmi3LogMessageCallback

        self.messages: Dict[str, deque] = {}
        self._names: Dict[int, str] = {}
        self.callback = fmi3LogMessageCallback(self._log)

    def _log(self, env, status, category, message):
        if status >= 1:  # warning and worse
            name = self._names.get(env or 0, "?")
            self.messages.setdefault(name, deque(maxlen=5)).append(
                (STATUS[status] if 0 <= status < len(STATUS) else str(status),
                 message.decode("utf-8", "replace") if message else ""))

    def last(self, instance: str) -> str:
        q = self.messages.get(instance)
        return q[-1][1] if q else ""


class FmuSlave3(FmuSlave):
    """One FMI 3.0 FMU instance (fmpy ``FMU3Slave``) seen through the same interface: Float64 values,
    ``fmi3DoStep`` with its flags (an early return or a request to terminate is an error here: this
    master takes whole steps and has no event mode)."""

    fmi_version = 3
    _calls = None  # (cosim._fmicall makes FMI 2.0 calls only)
    _NAMES = {"get": "fmi3GetFloat64", "set": "fmi3SetFloat64", "get_state": ("fmi3GetFMUState", "getFMUState"),
              "set_state": ("fmi3SetFMUState", "setFMUState"), "free_state": ("fmi3FreeFMUState", "freeFMUState")}

    def __init__(self, name: str, path: Path, md, unzipdir: str, outputs: Sequence[str],
                 inputs: Sequence[str], logger: "_Logger3"):
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        self._describe(name, path, md, outputs, inputs, logger)
        self.fmu = fmpy_slave(3)(guid=md.guid, unzipDirectory=unzipdir,
                                 modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        fns = self.fmu._functions
        self._c_get, self._c_set, self._c_step = fns["fmi3GetFloat64"], fns["fmi3SetFloat64"], fns["fmi3DoStep"]
        self._flags = [fmi3Boolean(), fmi3Boolean(), fmi3Boolean()]
        self._last = fmi3Float64()
        self._flag_refs = [ctypes.byref(f) for f in self._flags] + [ctypes.byref(self._last)]
        self._get_bufs = {}
        self._set_bufs = {}
        self.component = None
        self.time = None

    def instantiate(self):
        from fmpy.fmi3 import fmi3Boolean, fmi3InstanceEnvironment, fmi3IntermediateUpdateCallback, fmi3ValueReference

        key = id(self)
        self.logger._names[key] = self.name
        self._no_vrs = (fmi3ValueReference * 0)()
        self._intermediate = fmi3IntermediateUpdateCallback()
        self.fmu.logMessage = self.logger.callback
        resources = str(Path(self.fmu.unzipDirectory) / "resources") + "/"
        self.fmu.component = self.fmu.fmi3InstantiateCoSimulation(
            self.name.encode("utf-8"), self.md.guid.encode("utf-8"), resources.encode("utf-8"),
            fmi3Boolean(False), fmi3Boolean(True), fmi3Boolean(False), fmi3Boolean(False),
            self._no_vrs, 0, fmi3InstanceEnvironment(key), self.logger.callback, self._intermediate)
        if not self.fmu.component:
            last = self.logger.last(self.name)
            raise CosimError(f"{self.name} ({self.path.name}): instantiation failed"
                             + (f": {last}" if last else ""), instance=self.name)
        self.component = self.fmu.component

    def enter_initialization(self, start: float, stop: Optional[float]):
        self.call("fmi3EnterInitializationMode", self.fmu.enterInitializationMode, None, start, stop, t=start)
        self.time = start

    def exit_initialization(self):
        self.call("fmi3ExitInitializationMode", self.fmu.exitInitializationMode, t=self.time)

    def set_start(self, binding: ParameterBinding):
        v = next(v for v in self.md.modelVariables if v.name == binding.variable)
        fn = {"Float64": self.fmu.setFloat64, "Float32": self.fmu.setFloat32, "Int32": self.fmu.setInt32,
              "Int64": self.fmu.setInt64, "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}.get(v.type)
        if fn is None:
            raise CosimError(f"{self.name}.{binding.variable}: start values of FMI 3.0 type {v.type} are not supported")
        self.call(f"setting {binding.variable} = {binding.value!r}", fn, [v.valueReference], [binding.value])

    def _value_args(self, vr, n: int, buf) -> tuple:
        """The arguments of fmi3GetFloat64 / fmi3SetFloat64 for ``n`` scalars ``vr`` in ``buf``."""
        return self.component, vr, n, buf, n

    def do_step(self, t, h):
        st = self._c_step(self.component, t, h, 0, *self._flag_refs)
        if st > 1:
            raise self._fail(f"fmi3DoStep (h = {h:.10g} s)", st, t) from None
        if self._flags[1].value or self._flags[2].value:
            what = "asked to terminate" if self._flags[1].value else f"returned early at t = {self._last.value!r} s"
            raise CosimError(f"{self.name} ({self.path.name}): fmi3DoStep at t = {t:.10g} s {what}",
                             instance=self.name, time=t, status="error")
        self.time = t + h


class Loggers:
    """The FMI 2.0 and 3.0 loggers of one run, made when first needed."""

    def __init__(self):
        self._by_version: Dict[int, object] = {}

    def for_version(self, version: int):
        if version not in self._by_version:
            self._by_version[version] = _Logger3() if version == 3 else _Logger()
        return self._by_version[version]


def fmi_version(md) -> int:
    """3 for an FMI 3.0 model description, else 2."""
    return 3 if str(md.fmiVersion).startswith("3") else 2


def make_slave(name: str, path: Path, md, unzipdir: str, outputs: Sequence[str], inputs: Sequence[str],
               loggers: Loggers) -> FmuSlave:
    """The adapter for the FMU's standard (FMI 2.0: :class:`FmuSlave`, FMI 3.0: :class:`FmuSlave3`)."""
    v = fmi_version(md)
    cls = FmuSlave3 if v == 3 else FmuSlave
    return cls(name, path, md, unzipdir, outputs, inputs, loggers.for_version(v))


#: (resolved FMU file, size, mtime) -> (the folder it was unzipped into, the pid that unzipped it)
_UNZIPPED: Dict[tuple, Tuple[str, int]] = {}
_UNZIPPED_LOCK = threading.Lock()
_UNZIPPED_MAX = 64  # more distinct files: each run unzips its own copy and removes it
_CLEANUP_PIDS: set = set()  # processes that registered their clean-up


def unzip(path: Path) -> Tuple[str, bool]:
    """The folder FMU file ``path`` is unzipped into, and whether the caller removes it after use.

    A process unzips each FMU file once and shares the folder among its runs while the file stays
    the same (size and modification time); each process removes the folders it unzipped when it
    exits (a forked child may use its parent's, and removes only its own). (Each run unzipping and
    removing its own copy cost ~15 ms of CPU and, on a slow disk, up to ~0.1 s of wall time per run.)"""
    from fmpy import extract

    key = _file_key(path)
    with _UNZIPPED_LOCK:
        hit = _UNZIPPED.get(key)
    if hit is not None and os.path.isdir(hit[0]):
        return hit[0], False
    pid = os.getpid()
    with _UNZIPPED_LOCK:  # one sweep per process, also when threads unzip at once
        first = pid not in _SWEPT
        _SWEPT.add(pid)
    if first:
        sweep_stale_folders()
    d = extract(str(path), unzipdir=tempfile.mkdtemp(prefix=f"{_PREFIX}{_host()}-{pid}-"))
    with _UNZIPPED_LOCK:
        hit = _UNZIPPED.get(key)
        if hit is not None and os.path.isdir(hit[0]):  # another thread was first: use its folder
            shutil.rmtree(d, ignore_errors=True)
            return hit[0], False
        if len(_UNZIPPED) < _UNZIPPED_MAX or key in _UNZIPPED:
            _UNZIPPED[key] = (d, pid)
            if pid not in _CLEANUP_PIDS:
                _CLEANUP_PIDS.add(pid)
                # runs at interpreter exit and at the end of a multiprocessing child (which skips atexit)
                from multiprocessing.util import Finalize
                Finalize(None, _remove_unzipped, exitpriority=0)
            return d, False
    return d, True


#: unzipped folders are named ``hfv-cosim-fmu-<host>-<pid>-...`` in the temporary folder, so a
#: process can find those left by a process of this host that was killed (see sweep_stale_folders)
_PREFIX = "hfv-cosim-fmu-"
_SWEPT: set = set()


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname())[:40]


def sweep_stale_folders(tmp: Optional[str] = None) -> List[str]:
    """Remove the unzipped FMU folders that processes of this host left when they were killed (a
    process removes its own when it exits; a killed one cannot). Folders of a process still alive,
    of another host sharing the folder, or named otherwise are kept. Not on Windows (there is no
    harmless check of whether a process lives). Called once per process, before its first unzip;
    returns the folders removed."""
    if os.name != "posix":
        return []
    tmp = tmp or tempfile.gettempdir()
    mine = re.compile(re.escape(_PREFIX + _host()) + r"-(\d+)-")
    removed = []
    try:
        names = os.listdir(tmp)
    except OSError:
        return []
    for name in names:
        m = mine.match(name)
        if m is None:
            continue
        try:
            os.kill(int(m.group(1)), 0)
            continue  # alive (or another user's: not ours to judge)
        except ProcessLookupError:
            pass
        except (PermissionError, OverflowError, ValueError):
            continue
        path = os.path.join(tmp, name)
        shutil.rmtree(path, ignore_errors=True)
        if not os.path.exists(path):
            removed.append(path)
    return removed


def _remove_unzipped() -> None:
    """Remove the folders this process unzipped (those of a parent it was forked from stay)."""
    pid = os.getpid()
    with _UNZIPPED_LOCK:
        for key, (d, owner) in list(_UNZIPPED.items()):
            if owner == pid:
                shutil.rmtree(d, ignore_errors=True)
                del _UNZIPPED[key]


def _file_key(path: Path) -> tuple:
    """(resolved file, size, modification time): what says a file is still the one seen before."""
    st = path.stat()
    return str(path.resolve()), st.st_size, st.st_mtime_ns


#: _file_key of an FMU file -> its model description, read once per process (~2 ms each) while the
#: file stays the same; read only, shared by the process's runs
_DESCRIPTIONS: Dict[tuple, object] = {}


def _read_md(path: Path, instance: str):
    if not path.is_file():
        raise CosimError(f"{instance}: FMU file {path} not found")
    key = _file_key(path)
    md = _DESCRIPTIONS.get(key)
    if md is None:
        md = _read_new_md(path, instance)
        if len(_DESCRIPTIONS) < _UNZIPPED_MAX:
            _DESCRIPTIONS[key] = md
    return md


def _read_new_md(path: Path, instance: str):
    from fmpy import read_model_description

    try:
        md = read_model_description(str(path), validate=False)
    except zipfile.BadZipFile:
        raise CosimError(f"{instance}: FMU file {path} is corrupt (not a zip archive)") from None
    except Exception as e:
        raise CosimError(f"{instance}: FMU file {path} is corrupt ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    if md.coSimulation is None:
        raise CosimError(f"{instance}: FMU {path} does not support co-simulation")
    if md.fmiVersion not in ("2.0", "3.0"):
        raise CosimError(f"{instance}: FMU {path} is FMI {md.fmiVersion}; this master runs FMI 2.0 and 3.0")
    return md
