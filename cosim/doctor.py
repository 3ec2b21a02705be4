"""``hfv-cosim doctor``: can an FMI tool's environment run the three FMUs, and how?

The FMUs hold Python source; their binary (pythonfmu 0.7.0) embeds whichever CPython the host
process has loaded and links no libpython. So:

* a Python-based tool (fmpy, libcosimpy) runs them on its own Python, which must import numpy;
* a tool without Python (a C/C++ FMI host) must preload a ``libpython3.X.so`` (``LD_PRELOAD``), and
  the interpreter it starts sees that Python's *base* installation only (no virtual environment):
  numpy must be in its site-packages or on ``PYTHONPATH``.

The doctor looks at one Python (``--python``, default the running one) and the FMUs (``--fmus``,
default ``build/fmus``): the library to preload, the modules the bundles import and where the
embedded interpreter finds them, then a real load-instantiate-step-free of each FMU in a C host
(cosim/hosts/c/fmi2_host.c, compiled on the fly with the system C compiler) in the environment it
proposes. It prints the environment lines to use and, for each problem, one line starting with
``problem:``; the exit status is 1 when there is a problem.
"""
from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

FMU_FILES = ("HfvPlant.fmu", "GndscController.fmu", "VelocityPid.fmu")
# CPython minor versions the FMUs were run on (tests/test_other_pythons.py, docs/use_in_other_tools.md)
SUPPORTED = ((3, 8), (3, 13))
HERE = Path(__file__).resolve().parent   # the C host ships inside the package
HOST_SOURCE = HERE / "hosts" / "c" / "fmi2_host.c"
HOST_INCLUDE = HERE / "hosts" / "c" / "fmi2"

# run by the Python under test: what the doctor needs to know about it (JSON on stdout)
_PROBE = r"""
import json, os, sys, sysconfig, importlib.util
names = json.loads(sys.argv[1])
cfg = sysconfig.get_config_vars()
out = {
    "version": list(sys.version_info[:3]), "implementation": sys.implementation.name,
    "executable": sys.executable, "prefix": sys.prefix, "base_prefix": getattr(sys, "base_prefix", sys.prefix),
    "base_executable": getattr(sys, "_base_executable", sys.executable),
    "libdir": cfg.get("LIBDIR"), "ldlibrary": cfg.get("LDLIBRARY"), "instsoname": cfg.get("INSTSONAME"),
    "multiarch": cfg.get("MULTIARCH"), "shared": bool(cfg.get("Py_ENABLE_SHARED")),
    "gil_disabled": bool(cfg.get("Py_GIL_DISABLED")),
    "stdlib": sorted(getattr(sys, "stdlib_module_names", ())), "path": sys.path, "modules": {},
}
for n in names:
    try:
        spec = importlib.util.find_spec(n)
    except Exception as e:
        spec = None
    if spec is None or not spec.origin:
        out["modules"][n] = None
        continue
    origin = os.path.realpath(spec.origin)
    top = os.path.dirname(os.path.dirname(origin)) if spec.submodule_search_locations else os.path.dirname(origin)
    out["modules"][n] = top
print(json.dumps(out))
"""

# run by the base interpreter with the proposed environment: what an embedded interpreter imports
_IMPORTS = r"""
import json, sys, importlib
res = {}
for n in json.loads(sys.argv[1]):
    try:
        m = importlib.import_module(n)
        res[n] = {"ok": True, "version": str(getattr(m, "__version__", "")), "file": getattr(m, "__file__", "") or ""}
    except BaseException as e:
        res[n] = {"ok": False, "error": f"{type(e).__name__}: {e}".splitlines()[0]}
print(json.dumps(res))
"""


@dataclass
class Report:
    lines: List[str] = field(default_factory=list)
    problems: List[str] = field(default_factory=list)
    env: Dict[str, str] = field(default_factory=dict)

    def say(self, text: str) -> None:
        self.lines.append(text)

    def problem(self, text: str) -> None:
        self.problems.append(text)


# ---- helpers also used by the tests -------------------------------------------------------------
def find_compiler() -> Optional[str]:
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return shutil.which(cc)
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def compile_host(dest: Path | str, cc: Optional[str] = None) -> Path:
    """Compile cosim/hosts/c/fmi2_host.c into ``dest``; return the executable. Raises RuntimeError."""
    cc = cc or find_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (cc, gcc or clang on PATH, or $CC)")
    if not HOST_SOURCE.is_file():
        raise RuntimeError(f"C host source {HOST_SOURCE} not found (it ships inside the cosim package: reinstall hfv-cosim)")
    exe = Path(dest) / "fmi2_host"
    cmd = [cc, "-O2", "-std=c99", "-I", str(HOST_INCLUDE), "-o", str(exe), str(HOST_SOURCE), "-ldl", "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        first = (p.stderr.strip().splitlines() or ["?"])[0]
        raise RuntimeError(f"compiling the C host failed: {' '.join(cmd)}: {first}")
    return exe


def python_info(python: str, modules: Sequence[str] = ()) -> dict:
    """What ``python`` is (version, libpython, base installation) and where it finds ``modules``."""
    p = subprocess.run([python, "-c", _PROBE, json.dumps(list(modules))], capture_output=True, text=True,
                       cwd=tempfile.gettempdir())
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{python} does not run the probe: {last}")
    return json.loads(p.stdout)


def libpython(info: dict) -> Optional[Path]:
    """The shared libpython of the Python described by ``info`` (None: there is none)."""
    libdir = info.get("libdir") or ""
    names = [n for n in (info.get("instsoname"), info.get("ldlibrary")) if n and ".so" in n]
    dirs = [Path(libdir)] + ([Path(libdir) / info["multiarch"]] if info.get("multiarch") else [])
    for d in dirs:
        for n in names:
            if (d / n).is_file():
                return (d / n).resolve()
    return None


def embedded_imports(info: dict, modules: Sequence[str], pythonpath: Sequence[str]) -> dict:
    """Import ``modules`` as an interpreter embedded from ``info``'s libpython would: its base
    installation, plus ``pythonpath`` in front of any PYTHONPATH already set."""
    exe = str(Path(info["base_prefix"]) / "bin" / f"python{info['version'][0]}.{info['version'][1]}")
    if not Path(exe).is_file():  # sys._base_executable is the venv's own python on some versions (3.8)
        exe = info["base_executable"]
    env = dict(os.environ)
    env.pop("PYTHONHOME", None)
    env.pop("VIRTUAL_ENV", None)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join(list(pythonpath) + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    p = subprocess.run([exe, "-c", _IMPORTS, json.dumps(list(modules))], capture_output=True, text=True, env=env,
                       cwd=tempfile.gettempdir())
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["no output"])[-1]
        return {m: {"ok": False, "error": f"{exe} failed: {last}"} for m in modules}
    return json.loads(p.stdout)


def bundle_imports(fmu: Path, stdlib: Sequence[str]) -> tuple:
    """(model identifier, top-level modules the bundle imports that it does not ship and that are
    not in the standard library). Reads every .py under resources/."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    model = md.coSimulation.modelIdentifier
    shipped, needed = set(), set()
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        if f"binaries/linux64/{model}.so" not in names:
            raise RuntimeError(f"{fmu.name} has no binaries/linux64/{model}.so")
        for n in names:
            parts = n.split("/")
            if parts[0] == "resources" and len(parts) >= 2 and parts[1]:
                shipped.add(parts[1][:-3] if parts[1].endswith(".py") and len(parts) == 2 else parts[1])
        for n in names:
            if n.startswith("resources/") and n.endswith(".py"):
                try:
                    tree = ast.parse(z.read(n).decode("utf-8", "replace"))
                except SyntaxError:
                    continue
                for node in ast.walk(tree):
                    if isinstance(node, ast.Import):
                        needed.update(a.name.split(".")[0] for a in node.names)
                    elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                        needed.add(node.module.split(".")[0])
    std = set(stdlib) | set(sys.stdlib_module_names) | {"__future__"}
    return model, sorted(n for n in needed if n not in shipped and n not in std)


_LOAD_EXTENSION = r"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location(sys.argv[2], sys.argv[1])
m = importlib.util.module_from_spec(spec)
spec.loader.exec_module(m)
print("ok" if callable(getattr(m, sys.argv[3], None)) else "no " + sys.argv[3] + "()")
"""

_FIND_BLAS = r"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location("hfv_cosim_kernels_probe", sys.argv[1])
m = importlib.util.module_from_spec(spec)
spec.loader.exec_module(m)
print("older" if not hasattr(m, "numpy_blas") else "found" if m.numpy_blas() is not None else "none")
"""

#: the compiled kernels: (label, FMU, folder of the bundle, module, a function it has)
KERNELS = (("plant kernel", "HfvPlant.fmu", "hfv_plant", "_rk4", "steps", "the plant's RK4"),
           ("controller kernel", "GndscController.fmu", "gndsc_controller", "_arrays", "gather",
            "the controller's array steps and indirect laws"),
           ("PID kernel", "VelocityPid.fmu", "velocity_pid", "_pid", "step", "the PID's step"))


def speedups(fmus: Sequence[Path], python: str, info: dict, env: Optional[Dict[str, str]] = None) -> List[str]:
    """Lines on what makes the FMUs faster in ``python`` (never a problem: without them the FMUs
    compute the same, more slowly): the bytecode they carry for its version, and whether each
    compiled kernel loads in it."""
    ver = tuple(info["version"])
    tag = f"{info['implementation']}-{ver[0]}{ver[1]}"
    vtext = ".".join(map(str, ver))
    out = []
    tags = set()
    members: Dict[str, tuple] = {}
    for fmu in fmus:
        try:
            with zipfile.ZipFile(fmu) as z:
                for n in z.namelist():
                    if not n.startswith("resources/"):
                        continue
                    if "/__pycache__/" in n and n.endswith(".pyc"):
                        tags.add(n.rsplit(".", 2)[-2])
                    for label, file, folder, module, _, _ in KERNELS:
                        if (fmu.name == file and f"/{folder}/{module}" in n and n.endswith(".so")
                                and label not in members):
                            members[label] = (fmu, n)
        except (OSError, zipfile.BadZipFile):
            continue
    if tag in tags:
        out.append(f"bytecode: the FMUs carry {tag} bytecode: Python {vtext} imports their code without compiling it")
    else:
        out.append(f"bytecode: the FMUs carry {', '.join(sorted(tags)) or 'none'}: Python {vtext} compiles their "
                   "sources at each load (a slower start, the same results)")
    for label, file, folder, module, fn, what in KERNELS:
        if not any(f.name == file for f in fmus):
            continue
        if label not in members:
            out.append(f"{label}: {file} has none (built without a C compiler, or by an older hfv-cosim: "
                       f"'hfv-cosim build' makes new FMUs): {what} in Python (the same results, slower)")
            continue
        fmu, member = members[label]
        with tempfile.TemporaryDirectory(prefix="hfv-doctor-kernel-") as tmp:
            so = Path(tmp) / Path(member).name
            with zipfile.ZipFile(fmu) as z:
                so.write_bytes(z.read(member))
            p = subprocess.run([python, "-c", _LOAD_EXTENSION, str(so), module, fn], capture_output=True,
                               text=True, cwd=tempfile.gettempdir())
        if p.returncode == 0 and p.stdout.strip() == "ok":
            out.append(f"{label}: {Path(member).name} loads in Python {vtext}: {what} compiled")
        else:
            why = (p.stderr.strip().splitlines() or [p.stdout.strip() or "?"])[-1]
            out.append(f"{label}: {Path(member).name} does not load in Python {vtext} ({why}): {what} "
                       "in Python (the same results, slower)")
    blas = _numpy_blas_line(fmus, python, vtext, env)
    if blas:
        out.append(blas)
    return out


def _numpy_blas_line(fmus: Sequence[Path], python: str, vtext: str,
                     env: Optional[Dict[str, str]] = None) -> Optional[str]:
    """Whether ``python``'s numpy (with ``env`` added to the environment: the doctor's proposal) has
    the BLAS the controller's indirect laws and the PID's step call from C (the bundle's
    ``common/kernels.py``, ``numpy_blas``); None without those FMUs or with FMUs older than that."""
    for fmu in fmus:
        if fmu.name not in ("GndscController.fmu", "VelocityPid.fmu"):
            continue
        try:
            with zipfile.ZipFile(fmu) as z:
                member = next((n for n in z.namelist() if n.startswith("resources/") and n.endswith("/common/kernels.py")), None)
                source = z.read(member) if member else None
        except (OSError, zipfile.BadZipFile):
            continue
        if source is None:
            continue
        what = "the controller's indirect laws and the PID's step"
        with tempfile.TemporaryDirectory(prefix="hfv-doctor-blas-") as tmp:
            probe = Path(tmp) / "kernels.py"
            probe.write_bytes(source)
            p = subprocess.run([python, "-c", _FIND_BLAS, str(probe)], capture_output=True, text=True,
                               cwd=tempfile.gettempdir(), env={**os.environ, **(env or {})})
        if p.returncode == 0 and p.stdout.strip() == "older":
            return None  # FMUs older than the C laws (their kernel lines say so)
        if p.returncode == 0 and p.stdout.strip() == "found":
            return f"numpy BLAS: numpy's own OpenBLAS found in Python {vtext}: {what} compiled (with their kernels)"
        why = "its dot is another BLAS" if p.returncode == 0 else \
            (p.stderr.strip().splitlines() or ["?"])[-1]
        return (f"numpy BLAS: not found for Python {vtext} ({why}): {what} in Python "
                "(the same results, slower)")
    return None


def run_check(host: Path, fmu: Path, env: Dict[str, str], timeout: float = 300.0) -> Optional[str]:
    """Load, instantiate, step and free ``fmu`` (a .fmu, extracted here) in the C host; None when it
    worked, else a one-line reason."""
    with tempfile.TemporaryDirectory(prefix="hfv-doctor-") as tmp:
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp)
        full = dict(os.environ)
        full.update(env)
        try:
            p = subprocess.run([str(host), "check", tmp], capture_output=True, text=True, env=full, timeout=timeout)
        except subprocess.TimeoutExpired:
            return f"no answer in {timeout:g} s"
    if p.returncode == 0 and p.stdout.startswith("ok "):
        return None
    lines = [x.strip() for x in p.stderr.splitlines() if x.strip()]
    err = next((x[len("fmi2_host: error: "):] for x in lines if x.startswith("fmi2_host: error: ")), "")
    py = next((x for x in reversed(lines) if "Error" in x and not x.startswith("fmi2_host")), "")
    if p.returncode < 0:
        return f"the C host died with signal {-p.returncode}" + (f" after: {lines[-1]}" if lines else "")
    return "; ".join(x for x in (err, py) if x) or f"exit status {p.returncode}"


# ---- the diagnosis ------------------------------------------------------------------------------
def diagnose(fmu_dir: Path | str, python: Optional[str] = None) -> Report:
    r = Report()
    python = python or sys.executable
    if os.sep in python or not shutil.which(python):
        python = os.path.abspath(python)  # not resolved: a venv's python is a link
    else:
        python = shutil.which(python)
    fmu_dir = Path(fmu_dir)
    if not sys.platform.startswith("linux"):
        r.problem(f"this check covers Linux hosts only (platform {sys.platform})")
        return r

    # the FMUs and what their bundles import
    fmus: List[Path] = []
    for name in FMU_FILES:
        p = fmu_dir / name
        if p.is_file():
            fmus.append(p)
        else:
            r.problem(f"{name}: not found in {fmu_dir} (build the FMUs with 'hfv-cosim build --out {fmu_dir}')")
    try:
        info0 = python_info(python)
    except (OSError, RuntimeError) as e:
        r.problem(f"Python {python}: {e}")
        return r
    needs: Dict[str, List[str]] = {}
    readable = []
    for p in fmus:
        try:
            model, mods = bundle_imports(p, info0["stdlib"])
        except Exception as e:
            r.problem(f"{p.name}: cannot read it ({str(e).splitlines()[0] if str(e) else type(e).__name__})")
            continue
        readable.append(p)
        for m in mods:
            needs.setdefault(m, []).append(model)
    fmus = readable

    # the Python the FMUs will embed
    info = python_info(python, sorted(needs))
    ver = tuple(info["version"])
    vtext = ".".join(map(str, ver))
    r.say(f"Python the FMUs embed: {'CPython' if info['implementation'] == 'cpython' else info['implementation']} {vtext} ({info['executable']}; "
          f"base installation {info['base_prefix']})")
    if info["implementation"] != "cpython":
        r.problem(f"Python {python} is {info['implementation']}: pythonfmu's binary runs in CPython only")
    elif info["gil_disabled"]:
        r.problem(f"Python {python} is a free-threaded build: pythonfmu's binary needs the standard CPython ABI")
    elif not (SUPPORTED[0] <= ver[:2] <= SUPPORTED[1]):
        lo, hi = (".".join(map(str, v)) for v in SUPPORTED)
        r.problem(f"Python {vtext}: the FMUs are tested on CPython {lo} to {hi}")
    lib = libpython(info)
    if lib is None:
        r.problem(f"Python {python} has no shared libpython (built without --enable-shared, or the "
                  f"libpython{ver[0]}.{ver[1]} package is missing): an FMI tool without Python cannot load the FMUs with it")
    else:
        r.say(f"library to preload in a host without Python: {lib}")
        r.env["LD_PRELOAD"] = str(lib)

    # modules the bundles import: found by the embedded interpreter, or added with PYTHONPATH
    names = sorted(needs)
    base = embedded_imports(info, names, []) if names else {}
    extra: List[str] = []
    for m in names:
        if base[m]["ok"]:
            continue
        where = info["modules"].get(m)
        if where and where not in extra:
            extra.append(where)
    final = embedded_imports(info, names, extra) if extra else base
    for m in names:
        used = ", ".join(needs[m])
        res = final[m]
        if res["ok"]:
            how = "base site-packages" if base[m]["ok"] else "PYTHONPATH"
            r.say(f"module {m} (imported by {used}): {res.get('version') or '?'} from {res.get('file')} ({how})")
        else:
            r.problem(f"module {m} (imported by {used}) cannot be imported by Python {vtext}: "
                      f"{base[m].get('error')}; install it with '{python} -m pip install {m}'")
    if extra:
        r.env["PYTHONPATH"] = os.pathsep.join(extra)
    for line in speedups(fmus, python, info, r.env):
        r.say(line)

    # a real load-step-free of each FMU in a C host, in the proposed environment
    if lib is not None and fmus:
        with tempfile.TemporaryDirectory(prefix="hfv-doctor-host-") as tmp:
            try:
                host = compile_host(tmp)
            except RuntimeError as e:
                r.problem(f"C host: {e}; the FMUs were not loaded")
                host = None
            if host is not None:
                env = dict(r.env)
                if "PYTHONPATH" in env and os.environ.get("PYTHONPATH"):
                    env["PYTHONPATH"] += os.pathsep + os.environ["PYTHONPATH"]
                for p in fmus:
                    why = run_check(host, p, env)
                    if why is None:
                        r.say(f"C host: {p.name}: loaded, instantiated, stepped 0.01 s, freed")
                    else:
                        r.problem(f"{p.name} in a C host with the environment below: {why}")
    return r


def env_lines(r: Report) -> List[str]:
    out = []
    if "LD_PRELOAD" in r.env:
        out.append(f"export LD_PRELOAD={r.env['LD_PRELOAD']}")
    if "PYTHONPATH" in r.env:
        out.append(f"export PYTHONPATH={r.env['PYTHONPATH']}${{PYTHONPATH:+:$PYTHONPATH}}")
    return out


def main(args) -> int:
    fmu_dir = Path(args.fmus) if args.fmus else Path("build") / "fmus"
    python = args.python or sys.executable
    print(f"hfv-cosim doctor: FMUs in {fmu_dir}, Python {python}")
    r = diagnose(fmu_dir, python)
    for line in r.lines:
        print(line)
    lines = env_lines(r)
    if lines:
        print("Environment for an FMI tool without Python (C/C++ hosts), before starting it:")
        for line in lines:
            print(f"  {line}")
        print("A Python-based tool (fmpy, libcosimpy) running on this Python needs none of it.")
    for p in r.problems:
        print(f"problem: {p}", file=sys.stderr)
    if not r.problems:
        print("ok: the FMUs run in this environment")
    return 1 if r.problems else 0


def add_subcommand(sub) -> None:
    d = sub.add_parser("doctor", help="check whether an FMI tool's environment can run the FMUs, and print "
                       "the environment lines it needs",
                       description="Check the Python the FMUs embed, the libpython to preload, the modules "
                       "the FMUs import, and load-step-free each FMU in a C host.")
    d.add_argument("--fmus", metavar="DIR", help="folder with the FMU files (default build/fmus)")
    d.add_argument("--python", metavar="EXE", help="the Python whose libpython the FMI tool will load "
                   "(default: the one running hfv-cosim)")
    d.set_defaults(func=main)
