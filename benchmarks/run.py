"""Closed-loop benchmark: the fmpy master, the in-process maths and libcosim on the same FMUs.

    python benchmarks/run.py [--reps N] [--quick] [--steps 0.01,0.001] [--stop 100] [--json PATH]
    python benchmarks/run.py --profile [--steps 0.01] [--stop 100]

In one process and one run, for each communication step H (default 10 ms and 1 ms) over the
nominal 100 s closed loop (indirect design, switching on, h_c = 87000 ft, V_c = 8250 ft/s):

(a)  the project's fmpy master, ``cosim.run`` (dependency-ordered exchange, every output recorded
     in memory); when the master is not importable, a plain fmpy loop stands in and is labelled so;
(a csv) the same run writing the CSV of the default columns (``hfv-cosim run``'s output, to a
     temporary file), as the performance issue defines (a);
(a0) a minimal loop over the same FMUs loaded by fmpy, calling the C functions directly as the
     master does (where cosim._fmicall is built, a base step's three doSteps and six gets/sets as one
     program of calls made from C, else through ctypes; with the GIL held, no argtypes; preallocated
     buffers, one getReal/setReal per FMU and link group and step, dependency order, three columns
     recorded; each FMU file parsed
     and unzipped once per process, as the master): what the FMI coupling alone costs, the master's
     own floor, so (a) - (a0) is the master's own share;
(b)  the same maths called directly in process, without FMI (``cosim.studies.inprocess.simulate``): the
     floor;
(c)  libcosim (libcosimpy) on the same FMUs and step, connected directly, logging at WARNING;
(e)  Ecos (ecospy) on the same FMUs and step, connected directly, where ``ecospy`` is importable
     (``--no-ecos`` skips it); compared at the final point only, as (c);
(c1), (e1) the same with the process's threads on one CPU (where the machine has several): both
     masters step the FMUs on worker threads, and Python FMUs on several cores contend for the GIL.

Each case runs once untimed (warm-up: imports, FMU module loading), then ``--reps`` timed times;
the table shows the median wall time (and min, and the median CPU time of the process, which
other load on the machine disturbs less), the real-time factor (simulated s per wall s), the
ratios (a)/(b) and (a)/(c), and memory: the Python-heap peak of one extra traced run
(tracemalloc; not timed; native allocations of libcosim are not seen) and the process RSS
high-water mark after the case (getrusage; monotonic over the whole run). It also checks that (a)
reproduces (b): the maximum difference on h, V and delta_e over the run. libcosim's fixed-step
algorithm exchanges Jacobi-style (the controller acts on the measurement one step old), so (c) is
compared at the final point only.

Writes ``benchmarks/results.json`` (or ``--json``).

``--profile`` runs only (a), once per step, with timers around the master's FMI calls, the FMU
classes' callbacks (getReal, setReal, doStep) and their maths, and prints the split per step: the
master (outside the FMI calls), the FMI calls themselves (pythonfmu and ctypes, outside the FMU
classes), and per FMU class its own code and its maths. Each timer adds about a microsecond to
the level above it, so the figures are for comparing, not for the absolute cost.
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from functools import partial
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

STOP = 100.0
MODELS = {"plant": "HfvPlant", "gndsc": "GndscController", "pid": "VelocityPid"}
PLANT_OUT = ("V", "h", "gamma", "theta", "q")


# ---- machine -------------------------------------------------------------------------------------
def machine() -> dict:
    model = platform.processor() or platform.machine()
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines():
            if line.startswith("Model name"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    import fmpy
    import pythonfmu
    info = {"cpu": model, "nproc": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "numpy": np.__version__, "fmpy": fmpy.__version__,
            "pythonfmu": getattr(pythonfmu, "__version__", "?")}
    try:  # the compiled kernels in use (None where the project is older than them)
        from fmus.gndsc_controller import rbf
        from fmus.hfv_plant import model as plant_model
        info["plant_kernel"] = "compiled" if plant_model.KERNEL is not None else "python"
        info["controller_kernel"] = "compiled" if rbf.ARRAYS is not None else "python"
        from fmus.gndsc_controller.gndsc import Gndsc, GndscParams
        info["controller_laws"] = "compiled" if Gndsc(GndscParams())._law is not None else "python"
    except (ImportError, AttributeError):
        info["plant_kernel"] = info["controller_kernel"] = info["controller_laws"] = None
    try:
        from importlib.metadata import version
        info["libcosimpy"] = version("libcosimpy")
    except Exception:
        info["libcosimpy"] = None
    try:
        from importlib.metadata import version
        info["ecospy"] = version("ecospy")
    except Exception:
        info["ecospy"] = None
    try:
        info["git"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                     capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        pass
    return info


# ---- (a) the project's master ----------------------------------------------------------------
def master_available() -> bool:
    try:
        from cosim import execution  # noqa: F401
        return hasattr(execution, "run")
    except ImportError:
        return False


def run_master(fmu_dir: Path, H: float, stop: float, out: "str | None" = None) -> dict:
    from cosim import execution
    res = execution.run(fmu_dir=fmu_dir, step=H, stop=stop, build=False, keep=True, out=out)
    return {"time": res.time, "h": res["plant.h"], "V": res["plant.V"], "delta_e": res["gndsc.delta_e"]}


def run_master_csv(fmu_dir: Path, H: float, stop: float) -> dict:
    fd, name = tempfile.mkstemp(prefix="hfv-bench-", suffix=".csv")
    os.close(fd)
    try:
        return run_master(fmu_dir, H, stop, out=name)
    finally:
        os.unlink(name)


# ---- (a0) a minimal fmpy loop ------------------------------------------------------------------
#: FMU file -> (model description, unzipped folder): each file parsed and unzipped once per
#: process, as the master does (cosim.fmu.unzip), so (a0) times the same per-run work as (a)
_PLAIN_FILES: dict = {}


def _plain_file(path: Path):
    hit = _PLAIN_FILES.get(path)
    if hit is None:
        from fmpy import extract, read_model_description
        hit = _PLAIN_FILES[path] = (read_model_description(str(path)), extract(str(path)))
    return hit


def _remove_plain_files():
    for _, d in _PLAIN_FILES.values():
        shutil.rmtree(d, ignore_errors=True)
    _PLAIN_FILES.clear()


class _Fmu:
    def __init__(self, path: Path, name: str):
        from cosim.fmu import fmpy_slave  # fmpy's FMU2Slave, its function table made once, as the master's

        self.md, self.dir = _plain_file(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = fmpy_slave(2)(guid=self.md.guid, unzipDirectory=self.dir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.c = ctypes.c_void_p(self.fmu.component)
        # the C functions as the master calls them: with the GIL held (the FMUs run Python in this
        # interpreter), no argtypes (every argument a ctypes object of the C type)
        lib = ctypes.PyDLL(self.fmu.dll._name, handle=self.fmu.dll._handle)
        self.raw = {}
        for n in ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep"):
            f = self.raw[n] = lib[n]
            f.restype = ctypes.c_int

    def buffers(self, names):
        n = len(names)
        return (ctypes.c_uint * n)(*[self.vr[x] for x in names]), ctypes.c_size_t(n), (ctypes.c_double * n)()

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def run_plain(fmu_dir: Path, H: float, stop: float) -> dict:
    """Dependency order: plant outputs -> gndsc, pid inputs; gndsc delta_e, pid Phi -> plant; doStep all."""
    f = {k: _Fmu(fmu_dir / f"{m}.fmu", k) for k, m in MODELS.items()}
    try:
        p, g, c = f["plant"], f["gndsc"], f["pid"]
        p_out = p.buffers(PLANT_OUT)
        g_in = g.buffers(PLANT_OUT)
        c_in = c.buffers(("V",))
        g_out = g.buffers(("delta_e",))
        c_out = c.buffers(("Phi",))
        p_in = p.buffers(("delta_e", "Phi"))
        N = int(round(stop / H))
        ch = ctypes.c_double(H)
        rec = np.empty((N + 1, 3))
        for x in f.values():
            x.fmu.setupExperiment(startTime=0.0, stopTime=stop)
            x.fmu.enterInitializationMode()
        # the C functions themselves (fmpy's Python wrappers add ~1 us per call); status checked below
        pob, gib, cib, gob, cob, pib = p_out[2], g_in[2], c_in[2], g_out[2], c_out[2], p_in[2]
        try:  # as the master: from C where cosim._fmicall is built, else through ctypes
            from cosim.fmu import _FMICALL as fast
        except ImportError:
            fast = None
        if fast is not None:
            return _plain_program(fast, f, p_out, g_in, c_in, g_out, c_out, p_in, N, H, rec)
        # the six get/set calls of an exchange as argument-free callables (functools.partial: no
        # Python frame of their own) through ctypes
        order = (("plant", "fmi2GetReal", p_out), ("gndsc", "fmi2SetReal", g_in), ("pid", "fmi2SetReal", c_in),
                 ("gndsc", "fmi2GetReal", g_out), ("pid", "fmi2GetReal", c_out), ("plant", "fmi2SetReal", p_in))
        pg, gs, cs, gg, cg, ps = (partial(f[k].raw[n], f[k].c, *b) for k, n, b in order)
        pd, gd, cd = p.raw["fmi2DoStep"], g.raw["fmi2DoStep"], c.raw["fmi2DoStep"]
        pc, gc_, cc = p.c, g.c, c.c

        def step(n):
            t = ctypes.c_double(n * H)
            return pd(pc, t, ch, 1) | gd(gc_, t, ch, 1) | cd(cc, t, ch, 1)

        def exchange():
            st = pg()
            gib[:] = pob
            st |= gs()
            cib[0] = pob[0]
            st |= cs()
            st |= gg()
            st |= cg()
            pib[0] = gob[0]
            pib[1] = cob[0]
            st |= ps()
            if st > 1:
                raise RuntimeError("an FMI get/set call failed")

        exchange()
        for x in f.values():
            x.fmu.exitInitializationMode()
        for n in range(N + 1):
            exchange()
            rec[n, 0], rec[n, 1], rec[n, 2] = pob[1], pob[0], gob[0]
            if n == N:
                break
            if step(n):
                raise RuntimeError(f"a doStep failed at t = {n * H} s")
    finally:
        for x in f.values():
            x.close()
    return {"time": np.arange(N + 1) * H, "h": rec[:, 0], "V": rec[:, 1], "delta_e": rec[:, 2]}


def _plain_program(fast, f, p_out, g_in, c_in, g_out, c_out, p_in, N, H, rec):
    """(a0) from C as the master makes its calls (cosim/_fmicall.c): a base step (the three doSteps,
    then the exchange) as one program; the outputs read into one flat array the sets gather from."""
    n_p = len(PLANT_OUT)
    flat = np.zeros(n_p + 2)  # plant V, h, gamma, theta, q; gndsc delta_e; pid Phi
    ins = {k: (ctypes.c_double * len(b[2]))() for k, b in (("gndsc", g_in), ("pid", c_in), ("plant", p_in))}
    idx = {"gndsc": np.arange(n_p, dtype=np.intp), "pid": np.array([0], dtype=np.intp),
           "plant": np.array([n_p, n_p + 1], dtype=np.intp)}
    adr = ctypes.addressof

    def fn(k, n):
        return ctypes.cast(f[k].raw[n], ctypes.c_void_p).value

    def get(k, b, at):
        return (1, fn(k, "fmi2GetReal"), f[k].fmu.component, adr(b[0]), b[1].value, flat.ctypes.data + 8 * at, 0, 0, 0)

    def put(k, b):
        return (3, fn(k, "fmi2SetReal"), f[k].fmu.component, adr(b[0]), b[1].value, adr(ins[k]), flat.ctypes.data,
                idx[k].ctypes.data, 0)

    exchange = (get("plant", p_out, 0), put("gndsc", g_in), put("pid", c_in), get("gndsc", g_out, n_p),
                get("pid", c_out, n_p + 1), put("plant", p_in))
    steps = tuple((0, fn(k, "fmi2DoStep"), f[k].fmu.component, 0, 0, 0, 0, 0, 0) for k in ("plant", "gndsc", "pid"))
    first, base_step = fast.program(exchange), fast.program(steps + exchange)
    run = fast.run
    if run(first, 0.0, H) is not None:
        raise RuntimeError("an FMI get/set call failed")
    for x in f.values():
        x.fmu.exitInitializationMode()
    if run(first, 0.0, H) is not None:
        raise RuntimeError("an FMI get/set call failed")
    for n in range(N + 1):
        rec[n, 0], rec[n, 1], rec[n, 2] = flat[1], flat[0], flat[n_p]
        if n == N:
            break
        if run(base_step, n * H, H) is not None:
            raise RuntimeError(f"a call of the step from t = {n * H} s failed")
    return {"time": np.arange(N + 1) * H, "h": rec[:, 0], "V": rec[:, 1], "delta_e": rec[:, 2]}


# ---- (b) in process ------------------------------------------------------------------------------
def run_inprocess(fmu_dir: Path, H: float, stop: float) -> dict:
    from cosim.studies.inprocess import simulate
    s = simulate(H, stop)
    return {"time": s["time"], "h": s["h"], "V": s["V"], "delta_e": s["delta_e"]}


# ---- (c) libcosim ------------------------------------------------------------------------------
def run_libcosim(fmu_dir: Path, H: float, stop: float) -> dict:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(int(round(H * 1e9)))
    idx, vr = {}, {}
    for inst, model in MODELS.items():
        idx[inst] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_dir / f"{model}.fmu"), instance_name=inst))
        vr[inst] = {v.name.decode(): v.reference for v in ex.slave_variables(idx[inst])}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    for n in PLANT_OUT:
        ex.connect_real_variables(idx["plant"], vr["plant"][n], idx["gndsc"], vr["gndsc"][n])
    ex.connect_real_variables(idx["plant"], vr["plant"]["V"], idx["pid"], vr["pid"]["V"])
    ex.connect_real_variables(idx["gndsc"], vr["gndsc"]["delta_e"], idx["plant"], vr["plant"]["delta_e"])
    ex.connect_real_variables(idx["pid"], vr["pid"]["Phi"], idx["plant"], vr["plant"]["Phi"])
    if not ex.simulate_until(int(round(stop * 1e9))):
        raise RuntimeError(f"libcosim failed: {ex.status()}")
    h, V = obs.last_real_values(idx["plant"], [vr["plant"]["h"], vr["plant"]["V"]])
    (de,) = obs.last_real_values(idx["gndsc"], [vr["gndsc"]["delta_e"]])
    del obs, ex
    return {"time": np.array([stop]), "h": np.array([h]), "V": np.array([V]), "delta_e": np.array([de])}


#: the other masters' cases, each reported as a ratio to (a)
OTHER_MASTERS = ("c", "c1", "e", "e1")


def on_one_cpu(fn):
    """``fn`` run with the process's threads (and those they start) on one CPU: a multi-threaded master
    stepping Python FMUs on several cores makes its threads contend for the one GIL."""
    def pin_all(cpus):
        for tid in os.listdir("/proc/self/task"):  # every thread, also a pool a library made before
            try:
                os.sched_setaffinity(int(tid), cpus)
            except OSError:  # a thread that ended meanwhile
                pass

    def run(fmu_dir: Path, H: float, stop: float) -> dict:
        before = os.sched_getaffinity(0)
        pin_all({min(before)})
        try:
            return fn(fmu_dir, H, stop)
        finally:
            pin_all(before)
    return run


# ---- (e) Ecos -------------------------------------------------------------------------------------
def ecos_available() -> bool:
    try:
        import ecospy  # noqa: F401  (loads the Ecos library: fails without its run-time libraries)
        return True
    except (ImportError, OSError):
        return False


def run_ecos(fmu_dir: Path, H: float, stop: float) -> dict:
    from ecospy import EcosSimulation, EcosSimulationStructure

    ss = EcosSimulationStructure()
    for inst, model in MODELS.items():
        ss.add_model(inst, str(fmu_dir / f"{model}.fmu"))
    for n in PLANT_OUT:
        ss.make_real_connection(f"plant::{n}", f"gndsc::{n}")
    ss.make_real_connection("plant::V", "pid::V")
    ss.make_real_connection("gndsc::delta_e", "plant::delta_e")
    ss.make_real_connection("pid::Phi", "plant::Phi")
    sim = EcosSimulation(structure=ss, step_size=H)
    try:
        sim.init()
        sim.step(int(round(stop / H)))
        out = {k: np.array([sim.get_real(name)])
               for k, name in (("h", "plant::h"), ("V", "plant::V"), ("delta_e", "gndsc::delta_e"))}
        out["time"] = np.array([sim.get_time()])
        sim.terminate()
    finally:
        sim.free()
        ss.free()
    return out


# ---- --profile: where the time of (a) goes --------------------------------------------------------
class _Timers:
    """Inclusive wall time and call count per key of wrapped callables."""

    def __init__(self):
        self.t: dict = {}
        self.n: dict = {}

    def wrap(self, key, fn):
        t, n, clock = self.t, self.n, time.perf_counter
        t.setdefault(key, 0.0)
        n.setdefault(key, 0)

        def timed(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                t[key] += clock() - t0
                n[key] += 1
        timed.__dict__.update(getattr(fn, "__dict__", {}))  # a binding's op for a program (cosim.fmu)
        return timed


#: per FMU class: (module suffix, class, methods called by the importer), and where its maths is:
#: (module suffix, owner (class name or None for module globals), names)
_FMU_PARTS = {
    "HfvPlant": ("hfv_plant.HfvPlant", [("hfv_plant.HfvPlant", None, ("integrate", "outputs"))]),
    "GndscController": ("gndsc_controller.GndscController",
                        [("gndsc_controller.gndsc", "Gndsc", ("evaluate", "advance", "norms"))]),
    "VelocityPid": ("velocity_pid.VelocityPid", [("velocity_pid.VelocityPid", None, ("advance_and_prefilter", "output"))]),
}
_CALLBACKS = ("get_real", "set_real", "do_step")


def _patch_fmu_classes(timers: _Timers, done: set) -> None:
    """Wrap the callbacks and the maths of every FMU class loaded so far (bundled packages)."""
    for name, mod in list(sys.modules.items()):
        if not name.startswith("hfv_cosim_") or mod is None:
            continue
        for model, (cls_mod, maths) in _FMU_PARTS.items():
            if name.endswith("." + cls_mod) and (name, model) not in done:
                done.add((name, model))
                cls = getattr(mod, model)
                for cb in _CALLBACKS:
                    setattr(cls, cb, timers.wrap(("fmu", model), getattr(cls, cb)))
                pkg = name[: -len(cls_mod) - 1]
                for suffix, owner, names in maths:
                    m = sys.modules[pkg + "." + suffix]
                    target = m if owner is None else getattr(m, owner)
                    for fn in names:
                        setattr(target, fn, timers.wrap(("maths", model), getattr(target, fn)))


def profile(fmu_dir: Path, H: float, stop: float) -> dict:
    """One run of (a) with timers around the master's FMI calls, the FMU classes' callbacks and
    their maths; the split per step, in microseconds (inclusive times, nested levels subtracted)."""
    from cosim import fmu as cfmu

    timers, done = _Timers(), set()
    orig = cfmu.FmuSlave.bind_get, cfmu.FmuSlave.bind_set, cfmu.FmuSlave.do_step, cfmu.FmuSlave.instantiate

    def bind_get(self, idx, out=None):
        return timers.wrap("fmi", orig[0](self, idx, out))

    def bind_set(self, idx):
        write, buf = orig[1](self, idx)
        return timers.wrap("fmi", write), buf

    def instantiate(self):
        orig[3](self)
        _patch_fmu_classes(timers, done)

    checked = (cfmu.FmuSlave.bind_get_checked, cfmu.FmuSlave.bind_set_from, cfmu.FmuSlave.bind_get_into,
               cfmu.FmuSlave.__dict__["program"])

    def bind_get_checked(self, idx, out):
        f = checked[0](self, idx, out)
        return None if f is None else timers.wrap("fmi", f)

    def bind_set_from(self, idx, base, src):
        f = checked[1](self, idx, base, src)
        return None if f is None else timers.wrap("fmi", f)

    def bind_get_into(self, idx, base, dst):
        f = checked[2](self, idx, base, dst)
        return None if f is None else timers.wrap("fmi", f)

    def program(ops):  # a whole base step's calls made from C: FMI calls all
        run = checked[3].__func__(ops)
        return None if run is None else timers.wrap("fmi", run)

    cfmu.FmuSlave.bind_get, cfmu.FmuSlave.bind_set = bind_get, bind_set
    cfmu.FmuSlave.bind_get_checked, cfmu.FmuSlave.bind_set_from = bind_get_checked, bind_set_from
    cfmu.FmuSlave.bind_get_into, cfmu.FmuSlave.program = bind_get_into, staticmethod(program)
    cfmu.FmuSlave.do_step = timers.wrap("fmi", orig[2])
    cfmu.FmuSlave.instantiate = instantiate
    try:
        run_master(fmu_dir, H, min(stop, 1.0))  # loads the FMU classes (patched from then on)
        for k in timers.t:
            timers.t[k], timers.n[k] = 0.0, 0
        t0 = time.perf_counter()
        run_master(fmu_dir, H, stop)
        total = time.perf_counter() - t0
    finally:
        (cfmu.FmuSlave.bind_get, cfmu.FmuSlave.bind_set, cfmu.FmuSlave.do_step,
         cfmu.FmuSlave.instantiate) = orig
        (cfmu.FmuSlave.bind_get_checked, cfmu.FmuSlave.bind_set_from, cfmu.FmuSlave.bind_get_into,
         cfmu.FmuSlave.program) = checked
    # the cost of one timer, to read the figures with: an empty callable wrapped
    probe = _Timers()
    f = probe.wrap("x", lambda: None)
    t0 = time.perf_counter()
    for _ in range(20000):
        f()
    per_timer = (time.perf_counter() - t0) / 20000
    steps = round(stop / H)
    us = lambda x: x / steps * 1e6  # noqa: E731
    fmi, t = timers.t.get("fmi", 0.0), timers.t
    fmu_total = sum(v for k, v in t.items() if isinstance(k, tuple) and k[0] == "fmu")
    rows = [("total (a), per step", us(total)),
            ("master (outside the FMI calls: exchange, checks, recording)", us(total - fmi)),
            ("FMI calls, pythonfmu and ctypes (outside the FMU classes)", us(fmi - fmu_total))]
    for model in _FMU_PARTS:
        cls_t, maths_t = t.get(("fmu", model), 0.0), t.get(("maths", model), 0.0)
        rows.append((f"{model}: class (FMI plumbing, checks, variable map)", us(cls_t - maths_t)))
        rows.append((f"{model}: maths", us(maths_t)))
    return {"H": H, "stop": stop, "steps": steps, "rows": rows, "calls": {str(k): v for k, v in timers.n.items()},
            "timer_us": per_timer * 1e6}


def print_profile(p: dict) -> None:
    print(f"per-step split of (a) at H = {p['H'] * 1e3:g} ms over {p['stop']:g} s ({p['steps']} steps), "
          f"microseconds per step (timers add ~{p['timer_us']:.2f} us per timed call to the level above):")
    for label, v in p["rows"]:
        print(f"  {label:<64} {v:8.1f}")


# ---- measurement ---------------------------------------------------------------------------------
def maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(fn, fmu_dir, H, stop, reps, traced):
    fn(fmu_dir, H, min(stop, 1.0))  # warm-up
    walls, cpus, out = [], [], None
    for _ in range(reps):
        gc.collect()
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn(fmu_dir, H, stop)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    peak = None
    if traced:
        gc.collect()
        tracemalloc.start()
        fn(fmu_dir, H, stop)
        peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
    med = statistics.median(walls)
    return {"wall_s": walls, "median_s": med, "min_s": min(walls), "rtf": stop / med,
            "cpu_s": cpus, "cpu_median_s": statistics.median(cpus),
            "heap_peak_mb": peak, "maxrss_mb": maxrss_mb()}, out


def diff(a: dict, b: dict) -> dict:
    out = {}
    n = min(len(a["h"]), len(b["h"]))
    for k in ("h", "V", "delta_e"):
        d = np.abs(np.asarray(a[k][:n]) - np.asarray(b[k][:n]))
        scale = max(np.max(np.abs(b[k][:n])), 1e-300)
        out[k] = {"max_abs": float(np.max(d)), "max_rel": float(np.max(d) / scale)}
    out["points"] = [int(len(a["h"])), int(len(b["h"]))]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=None, help="timed repetitions per case (default 3, --quick 1)")
    ap.add_argument("--quick", action="store_true", help="one repetition, H = 10 ms only, no traced runs")
    ap.add_argument("--steps", default=None, help="communication steps in s, comma separated (default 0.01,0.001)")
    ap.add_argument("--stop", type=float, default=STOP, help="simulated time [s] (default 100)")
    ap.add_argument("--no-libcosim", action="store_true", help="skip case (c)")
    ap.add_argument("--no-ecos", action="store_true", help="skip case (e)")
    ap.add_argument("--cases", default=None,
                    help="run only these cases, comma separated (a and b always run), e.g. acsv")
    ap.add_argument("--profile", action="store_true",
                    help="only print the per-step split of (a) (master, FMI calls, each FMU class, maths) and exit")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results.json"), help="results file")
    args = ap.parse_args(argv)
    reps = args.reps or (1 if args.quick else 3)
    steps = [float(s) for s in (args.steps or ("0.01" if args.quick else "0.01,0.001")).split(",")]
    traced = not args.quick
    stop = args.stop

    from cosim.build import build_fmus

    if args.profile:
        tmp = Path(tempfile.mkdtemp(prefix="hfv-bench-"))
        try:
            build_fmus(tmp)
            for H in steps:
                print_profile(profile(tmp, H, stop))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return 0

    have_master = master_available()
    cases = [("a", "fmpy master (cosim.run)" if have_master else "plain fmpy loop (no master yet)",
              run_master if have_master else run_plain),
             ("acsv", "fmpy master, CSV written", run_master_csv),
             ("a0", "minimal loop, raw FMI calls", run_plain),
             ("b", "in process, no FMI", run_inprocess)]
    pin = hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 1
    if not args.no_libcosim:
        cases.append(("c", "libcosim", run_libcosim))
        if pin:
            cases.append(("c1", "libcosim on one CPU", on_one_cpu(run_libcosim)))
    if not args.no_ecos and ecos_available():
        cases.append(("e", "Ecos (ecospy)", run_ecos))
        if pin:
            cases.append(("e1", "Ecos on one CPU", on_one_cpu(run_ecos)))
    if args.cases:
        want = set(args.cases.split(",")) | {"a", "b"}  # the ratios need them
        unknown = want - {k for k, _, _ in cases} - set(OTHER_MASTERS)
        if unknown:
            ap.error(f"--cases: unknown case(s) {', '.join(sorted(unknown))} (expected a, acsv, a0, b, c, c1, e, e1)")
        cases = [c for c in cases if c[0] in want]

    info = machine()
    print(f"machine: {info['cpu']}, {info['nproc']} cores, Python {info['python']}, "
          f"fmpy {info['fmpy']}, libcosimpy {info['libcosimpy']}, ecospy {info['ecospy']}, commit {info.get('git')}, "
          f"plant RK4 {info['plant_kernel']}, controller array steps {info['controller_kernel']}, "
          f"indirect laws {info.get('controller_laws')}")
    print(f"closed loop {stop:g} s, reps {reps} (median), steps {', '.join(f'{h * 1e3:g} ms' for h in steps)}, "
          f"load average {os.getloadavg()[0]:.2f}")
    info["loadavg_start"] = os.getloadavg()
    results = {"machine": info, "stop_s": stop, "reps": reps, "master": have_master, "runs": []}
    tmp = Path(tempfile.mkdtemp(prefix="hfv-bench-"))
    try:
        t0 = time.perf_counter()
        build_fmus(tmp)
        results["build_s"] = time.perf_counter() - t0
        for H in steps:
            row = {"H": H, "cases": {}}
            outs = {}
            for key, label, fn in cases:
                m, out = measure(fn, tmp, H, stop, reps, traced)
                m["label"] = label
                row["cases"][key] = m
                outs[key] = out
                print(f"  H = {H * 1e3:g} ms  ({key}) {label}: median {m['median_s']:.3f} s", flush=True)
            a, b = row["cases"]["a"], row["cases"]["b"]
            row["ratio_a_b"] = a["median_s"] / b["median_s"]
            if "a0" in row["cases"]:
                row["ratio_a0_b"] = row["cases"]["a0"]["median_s"] / b["median_s"]
                row["master_share_s"] = a["median_s"] - row["cases"]["a0"]["median_s"]
                row["a0_vs_b"] = diff(outs["a0"], outs["b"])
            if "acsv" in row["cases"]:
                row["acsv_vs_b"] = diff(outs["acsv"], outs["b"])
            for k in OTHER_MASTERS:
                if k in row["cases"]:
                    row[f"ratio_a_{k}"] = a["median_s"] / row["cases"][k]["median_s"]
            for k in ("c", "e"):
                if k in row["cases"]:
                    row[f"final_{k}_vs_a"] = {v: float(outs[k][v][-1] - outs["a"][v][-1]) for v in ("h", "V", "delta_e")}
            row["a_vs_b"] = diff(outs["a"], outs["b"])
            results["runs"].append(row)
    finally:
        _remove_plain_files()
        shutil.rmtree(tmp, ignore_errors=True)

    print()
    hdr = (f"{'H':>6}  {'case':<4} {'':<32} {'median s':>9} {'min s':>8} {'cpu s':>7} {'RT factor':>10} "
           f"{'heap MB':>8} {'RSS MB':>7}")
    print(hdr)
    print("-" * len(hdr))
    for row in results["runs"]:
        for key, m in row["cases"].items():
            heap = "-" if m["heap_peak_mb"] is None else f"{m['heap_peak_mb']:.1f}"
            print(f"{row['H'] * 1e3:>4g}ms  ({key:<4}) {m['label']:<30} {m['median_s']:>9.3f} {m['min_s']:>8.3f} "
                  f"{m['cpu_median_s']:>7.3f} {m['rtf']:>9.1f}x {heap:>8} {m['maxrss_mb']:>7.0f}")
        extra = f"  ratio (a)/(b) = {row['ratio_a_b']:.2f}"
        a_b = row["cases"]["a"]["median_s"] - row["cases"]["b"]["median_s"]
        if "ratio_a0_b" in row:
            extra += (f"   (a0)/(b) = {row['ratio_a0_b']:.2f}   (a) - (b) = {a_b:.3f} s, of it the master's own "
                      f"(a) - (a0) = {row['master_share_s']:.3f} s")
        for k in OTHER_MASTERS:
            if f"ratio_a_{k}" in row:
                extra += f"   (a)/({k}) = {row[f'ratio_a_{k}']:.2f}"
        print(extra)
        d = row["a_vs_b"]
        print("  (a) vs (b) max |diff|: " + ", ".join(f"{k} {d[k]['max_abs']:.3g} (rel {d[k]['max_rel']:.2g})"
                                               for k in ("h", "V", "delta_e")))
        if "acsv_vs_b" in row:
            d = row["acsv_vs_b"]
            print("  (a csv) vs (b) max |diff|: " + ", ".join(f"{k} {d[k]['max_abs']:.3g}" for k in ("h", "V", "delta_e")))
        if "final_c_vs_a" in row:
            print("  (c) - (a) at t = stop (Jacobi exchange in libcosim): "
                  + ", ".join(f"{k} {v:.3g}" for k, v in row["final_c_vs_a"].items()))
        if "final_e_vs_a" in row:
            print("  (e) - (a) at t = stop (Ecos' exchange): "
                  + ", ".join(f"{k} {v:.3g}" for k, v in row["final_e_vs_a"].items()))
    info["loadavg_end"] = os.getloadavg()
    print(f"load average at the end {info['loadavg_end'][0]:.2f} (figures from a loaded machine are not comparable)")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(results, indent=1))
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
