"""Helpers the test modules share: an FMU instance driven through fmpy with its log collected,
libcosim runs observed into arrays, and FMU files copied with members changed."""
import zipfile
from ctypes import byref

import numpy as np
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)


class LoggedSlave:
    """An instantiated FMU (fmpy ``FMU2Slave``) collecting its log messages as (status, text)."""

    def __init__(self, md, unzipdir, name, vr=None):
        self.vr = vr if vr is not None else {v.name: v.valueReference for v in md.modelVariables}
        self.messages = []
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(self._log)
        self._cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:  # the proxy formats printf-style messages before calling the Python logger
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(self._cb))
        except Exception:
            pass
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=True)

    def _log(self, component, instance, status, category, message):
        self.messages.append((status, message.decode("utf-8")))

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, **values):
        self.fmu.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def close(self):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


def libcosim_observe(ex, columns, n):
    """Time series observers on ``columns`` (INSTANCE.VAR) of a libcosim execution for ``n`` steps."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimObserver import CosimObserver

    ts = CosimObserver.create_time_series(buffer_size=n + 10)
    ex.add_observer(ts)
    refs = {}
    for c in columns:
        inst, var = c.split(".")
        i = ex.slave_index_from_instance_name(inst)
        vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}[var]
        refs[c] = (i, vr)
        ts.start_time_series(i, vr, CosimVariableType.REAL)
    return ts, refs


def libcosim_collect(ts, refs, n):
    """{column: (steps, values)} and ``time`` [s] of the observed series."""
    out = {}
    t = None
    for c, (i, vr) in refs.items():
        t, steps, values = ts.time_series_real_samples(i, vr, from_step=0, sample_count=n + 1)
        out[c] = (np.array(steps), np.array(values))
    out["time"] = np.array(t) * 1e-9
    return out


def libcosim_ssp(ssp, stop, h, columns, given_step=True):
    """Run an .ssp in libcosim to ``stop`` at step ``h`` (from the archive's annotation when not
    ``given_step``) and return the observed columns."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    if given_step:
        ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(h * 1e9)))
    else:  # the base step comes from the archive's osp:FixedStepAlgorithm annotation
        ex = CosimExecution.from_ssp_file(str(ssp))
    n = int(round(stop / h))
    ts, refs = libcosim_observe(ex, columns, n)
    assert ex.simulate_until(int(round(stop * 1e9)))
    return libcosim_collect(ts, refs, n)


def c_host_env(fmu_files):
    """Environment of a host without Python for the given FMU files: LD_PRELOAD of this Python's
    libpython and PYTHONPATH to where it finds what the bundles import (the embedded interpreter sees
    the base installation only); nothing of the project's source. None when this Python has no
    shared libpython."""
    import os
    import sys

    from cosim import doctor

    info0 = doctor.python_info(sys.executable)
    mods = sorted({m for f in fmu_files for m in doctor.bundle_imports(f, info0["stdlib"])[1]})
    info = doctor.python_info(sys.executable, mods)
    lib = doctor.libpython(info)
    if lib is None:
        return None
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD")}
    env["LD_PRELOAD"] = str(lib)
    dirs = [d for d in dict.fromkeys(info["modules"].values()) if d]
    if dirs:
        env["PYTHONPATH"] = os.pathsep.join(dirs)
    return env


def rewrite_fmu(src, dest, change):
    """Copy FMU ``src`` to ``dest`` with each member's bytes passed through ``change(name, data)``
    (None drops the member); returns ``dest``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = change(item.filename, zin.read(item.filename))
            if data is not None:
                zout.writestr(item, data)
    return dest


def value_bits(values) -> bytes:
    """The bytes of ``values`` as float64, every nan the same nan: bit for bit, but a nan is a nan
    whatever its sign bit (numpy's and C's operations on a nan may set it differently)."""
    v = np.asarray(values, dtype=float)
    return np.where(np.isnan(v), np.nan, v).tobytes()
