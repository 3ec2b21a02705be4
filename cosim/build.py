"""Build the three FMUs: FMI 2.0 with pythonfmu, FMI 3.0 with pythonfmu3, from the same sources.

Each FMU bundles a copy of the ``fmus`` package renamed to a name unique to the build,
``hfv_cosim_<model identifier>_<guid>`` (the guid is also the FMU's ``guid``), and its entry file
``resources/<model identifier>.py`` is the small stable loader of fmus/common/entry_template.py
(with its functions in ``resources/_hfv_cosim_entry_<model identifier>.py``, fmus/common/entry_support.py),
which imports that package from the instance's own ``resources`` folder. The modules inside
``fmus`` import each other relatively, so the same files work as the source package ``fmus`` and
under the bundle's name; nothing on the host's path or in its ``sys.modules`` can stand in for a
bundle, and a bundle stands in for nothing else. An FMI 3.0 bundle differs from an FMI 2.0 one only
in its ``fmus/__init__.py`` (``FMI_VERSION = 3``, which selects the FMI 3.0 mapping of the same
declarations, fmus/common/fmi3.py) and in its entry file's base class.

Each bundled module also comes compiled for the building Python (``__pycache__/*.pyc``, checked by
the hash of its source, see :func:`add_bytecode`): a host process on that Python version imports
the bundle without compiling it (~0.27 billion instructions, about 0.07-0.09 s, per process that loads
the three FMUs); another version, or an edited source, compiles the source as before.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import py_compile
import re
import shutil
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Optional

import fmus
from cosim.errors import CosimError
from cosim.structure import DEFAULT_SSD, System, load_system

FMU_SOURCES = {
    "HfvPlant": Path("hfv_plant") / "HfvPlant.py",
    "GndscController": Path("gndsc_controller") / "GndscController.py",
    "VelocityPid": Path("velocity_pid") / "VelocityPid.py",
}

DEFAULT_OUT = Path("build") / "fmus"
DEFAULT_OUT3 = Path("build") / "fmus3"
FMI_VERSIONS = (2, 3)
ENTRY_FILE = "hfv_cosim_entry.json"
ENTRY_TEMPLATE = Path("common") / "entry_template.py"
ENTRY_SUPPORT = Path("common") / "entry_support.py"


def support_name(model: str) -> str:
    """The module name of the entry's loader, ``resources/<it>.py`` (see fmus/common/entry_support.py)."""
    return f"_hfv_cosim_entry_{model}"


def bundle_name(model: str, guid: str) -> str:
    """The package name of one build of ``model``."""
    return f"hfv_cosim_{model}_{uuid.UUID(guid).hex}"


def default_out(fmi_version: int = 2) -> Path:
    """``build/fmus`` (FMI 2.0) or ``build/fmus3`` (FMI 3.0)."""
    return DEFAULT_OUT3 if fmi_version == 3 else DEFAULT_OUT


def _stage(source: Path, stage: Path, model: str, guid: str, fmi_version: int = 2) -> Path:
    """Lay out what goes into ``resources/``: the entry file, the entry JSON, the renamed package."""
    package = bundle_name(model, guid)
    pkg_dir = stage / package
    # (the entry's template and loader are written beside the package, not used inside it)
    shutil.copytree(source, pkg_dir, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ENTRY_TEMPLATE.name,
                                                                   ENTRY_SUPPORT.name))
    # only the mapping of this standard: the other one imports a library this FMU does not use
    (pkg_dir / "common" / ("fmi3.py" if fmi_version == 2 else "fmi2.py")).unlink()
    init = pkg_dir / "__init__.py"
    text = init.read_text(encoding="utf-8")
    text, n = re.subn(r"^BUILD_GUID = None$", f"BUILD_GUID = {guid!r}", text, flags=re.M)
    if n != 1:
        raise RuntimeError(f"{source / '__init__.py'}: expected one line 'BUILD_GUID = None'")
    text, n = re.subn(r"^FMI_VERSION = 2$", f"FMI_VERSION = {fmi_version}", text, flags=re.M)
    if n != 1:
        raise RuntimeError(f"{source / '__init__.py'}: expected one line 'FMI_VERSION = 2'")
    init.write_text(text, encoding="utf-8")
    rel = FMU_SOURCES[model]
    module = ".".join(rel.with_suffix("").parts)
    (stage / ENTRY_FILE).write_text(json.dumps({"package": package, "module": module, "class": model,
                                                "guid": guid}, indent=1) + "\n", encoding="utf-8")
    template = (source / ENTRY_TEMPLATE).read_text(encoding="utf-8")
    entry = stage / f"{model}.py"
    text = re.sub(r"\bENTRY_CLASS\b", model, template)
    text, n = re.subn(r"^from ENTRY_SUPPORT import", f"from {support_name(model)} import", text, flags=re.M)
    if n != 1:
        raise RuntimeError(f"{source / ENTRY_TEMPLATE}: expected one line 'from ENTRY_SUPPORT import ...'")
    shutil.copyfile(source / ENTRY_SUPPORT, stage / f"{support_name(model)}.py")
    if fmi_version == 3:
        for old, new in (("from pythonfmu import Fmi2Slave", "from pythonfmu3 import Fmi3Slave"),
                         (f"class {model}(Fmi2Slave):", f"class {model}(Fmi3Slave):"),
                         ("\nENTRY_FMI_VERSION = 2\n", "\nENTRY_FMI_VERSION = 3\n")):
            if text.count(old) != 1:
                raise RuntimeError(f"{source / ENTRY_TEMPLATE}: expected one '{old.strip()}'")
            text = text.replace(old, new)
    entry.write_text(text, encoding="utf-8")
    return entry


def _forget(stage: Path, model: str, package: str) -> None:
    """Drop what building imported into this process (the builder loads the FMU class to write the
    model description), so that a later load of the FMU here imports its own bundled copy."""
    for name in list(sys.modules):
        if name == package or name.startswith(package + "."):
            del sys.modules[name]
    for name in (model, support_name(model)):
        entry = sys.modules.get(name)
        if entry is not None and str(getattr(entry, "__file__", "")).startswith(str(stage)):
            del sys.modules[name]
    sys.path[:] = [p for p in sys.path if not str(p).startswith(str(stage))]


def build_fmus(out: Path | str | None = None, names=None, source: Path | str | None = None,
               fmi_version: int = 2) -> dict[str, Path]:
    """Build the FMUs (all, or those in ``names``) into ``out``; return {model name: path}.

    ``source`` is the ``fmus`` package folder to bundle (default: the imported ``fmus``);
    ``fmi_version`` 2 (pythonfmu; default folder build/fmus) or 3 (pythonfmu3; build/fmus3)."""
    from cosim.fmu_docs import add_documentation

    if fmi_version not in FMI_VERSIONS:
        raise CosimError(f"FMI version {fmi_version!r}: expected 2 or 3")
    if fmi_version == 3:
        from pythonfmu3 import FmuBuilder
        options = dict(canGetAndSetFMUState=True, canSerializeFMUState=True,
                       canHandleVariableCommunicationStepSize=True)
    else:
        from pythonfmu import FmuBuilder
        options = dict(canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                       canHandleVariableCommunicationStepSize=True)
    out = Path(out if out is not None else default_out(fmi_version))
    out.mkdir(parents=True, exist_ok=True)
    root = Path(source if source is not None else Path(fmus.__file__).parent).resolve()
    built = {}
    for name in FMU_SOURCES:
        if names is not None and name not in names:
            continue
        guid = str(uuid.uuid4())
        with tempfile.TemporaryDirectory(prefix="hfv-cosim-build-") as tmp:
            stage = Path(tmp)
            entry = _stage(root, stage, name, guid, fmi_version)
            package = bundle_name(name, guid)
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    path = FmuBuilder.build_FMU(
                        entry, dest=out, project_files=[stage / package, stage / ENTRY_FILE,
                                                         stage / f"{support_name(name)}.py"], **options)
            finally:
                _forget(stage, name, package)
        built[name] = Path(path)
        add_bytecode(path)  # resources/**/__pycache__: no compile of the bundle in the host
        add_documentation(path)  # documentation/index.html: what it is, its variables, its equations
    return built


def add_bytecode(fmu: Path | str) -> int:
    """Add to the FMU file the bytecode of every Python source under its ``resources/`` (the bundle,
    the entry file, the copy of pythonfmu the builder puts there), compiled by this Python into
    ``__pycache__/<module>.<cache tag>.pyc`` beside it. They are checked-hash pycs (PEP 552): an
    importer of the same Python version uses one only while the source's hash is the one it was
    compiled from, so an edited source is compiled again, never run stale; other versions ignore
    them. pythonfmu's builder leaves ``__pycache__`` out, hence this step. Returns the number of
    files added (0 where this Python keeps no bytecode cache)."""
    tag = sys.implementation.cache_tag
    if tag is None:
        return 0
    added = 0
    with tempfile.TemporaryDirectory(prefix="hfv-cosim-pyc-") as tmp, \
            zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as z:
        names = z.namelist()
        have = set(names)
        for source in names:
            if not (source.startswith("resources/") and source.endswith(".py")):
                continue
            folder, _, file = source.rpartition("/")
            member = f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc"
            if member in have:
                continue
            src, pyc = Path(tmp) / f"{added}.py", Path(tmp) / f"{added}.pyc"
            src.write_bytes(z.read(source))
            py_compile.compile(str(src), cfile=str(pyc), dfile=source, doraise=True,
                               invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
            z.write(pyc, member)
            added += 1
    return added


def default_fmu_dir(system_path, fmi_version: Optional[int] = None) -> Optional[Path]:
    """``build/fmus`` (``build/fmus3`` for FMI 3.0) for the shipped system, None (sources relative to
    the .ssd) otherwise."""
    if system_path is None or Path(system_path).resolve() == DEFAULT_SSD.resolve():
        return default_out(fmi_version or 2)
    return None


def check_fmi_version(descriptions, paths, fmi_version: Optional[int]) -> None:
    """Refuse an FMU of another standard than ``fmi_version`` (None: any), naming it."""
    if fmi_version is None:
        return
    for name, md in descriptions.items():
        found = 3 if str(md.fmiVersion).startswith("3") else 2
        if found != fmi_version:
            raise CosimError(f"{name}: FMU {paths[name]} is FMI {md.fmiVersion}, expected FMI {fmi_version}.0 "
                             f"(build them with `hfv-cosim build --fmi-version {fmi_version} --out DIR`)")


def check_fmu_dir(system: System, fmu_dir: Path) -> None:
    """Refuse an FMU folder that lacks some of the system's FMU files, naming them all (and, for this
    project's FMUs, the command that builds them)."""
    missing = sorted({Path(c.source).name for c in system.components if not system.fmu_path(c, fmu_dir).is_file()})
    if missing:
        ours = all(Path(m).stem in FMU_SOURCES for m in missing)
        raise CosimError(f"FMU folder {fmu_dir} lacks {', '.join(missing)}"
                         + (f" (build them with `hfv-cosim build --out {fmu_dir}`)" if ours else ""))


def ensure_fmus(system: System, fmu_dir: Optional[Path], check_stale: bool = False,
                log=lambda msg: print(msg, file=sys.stderr), fmi_version: int = 2) -> None:
    """Build the project's FMUs the system needs when they are missing (or stale) in ``fmu_dir``,
    for FMI ``fmi_version``.

    The FMUs are built into a temporary folder beside ``fmu_dir`` and moved in with an atomic
    rename, so another process reading ``fmu_dir`` never sees a half-written file.
    """
    if fmu_dir is None:
        return
    fmu_dir = Path(fmu_dir)
    root = Path(fmus.__file__).resolve().parent
    newest = max((p.stat().st_mtime for p in root.rglob("*") if p.suffix in (".py", ".so", ".pyd")),
                 default=0.0) if check_stale else 0.0  # the sources and the compiled kernel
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
    log(f"hfv-cosim: building {', '.join(need)}{' (FMI 3.0)' if fmi_version == 3 else ''} into {fmu_dir} "
        "(missing or older than fmus/)")
    fmu_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".build-", dir=fmu_dir) as tmp:
        for model, path in build_fmus(tmp, names=need, fmi_version=fmi_version).items():
            os.replace(path, fmu_dir / Path(path).name)


def ensure_default_fmus(fmi_version: int = 2) -> Path:
    """The shipped system's FMUs in ``build/fmus`` (FMI 3.0: ``build/fmus3``), built first when
    missing or older than ``fmus/``."""
    system, _ = load_system(None)  # an .ssd: no folder to clean up
    fmu_dir = default_out(fmi_version)
    ensure_fmus(system, fmu_dir, check_stale=True, fmi_version=fmi_version)
    return fmu_dir
