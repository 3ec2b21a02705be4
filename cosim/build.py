"""Build the three FMUs with pythonfmu."""
from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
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


def build_fmus(out: Path | str = DEFAULT_OUT, names=None) -> dict[str, Path]:
    """Build the FMUs (all, or those in ``names``) into ``out``; return {model name: path}."""
    from pythonfmu import FmuBuilder

    from cosim.fmu_docs import add_documentation

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(fmus.__file__).resolve().parent
    built = {}
    for name, rel in FMU_SOURCES.items():
        if names is not None and name not in names:
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            path = FmuBuilder.build_FMU(
                root / rel, dest=out, project_files=[root],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                canHandleVariableCommunicationStepSize=True,
            )
        built[name] = Path(path)
        add_documentation(path)  # documentation/index.html: what it is, its variables, its equations
    return built


def default_fmu_dir(system_path) -> Optional[Path]:
    """``build/fmus`` for the shipped system, None (sources relative to the .ssd) otherwise."""
    if system_path is None or Path(system_path).resolve() == DEFAULT_SSD.resolve():
        return Path(DEFAULT_OUT)
    return None


def check_fmu_dir(system: System, fmu_dir: Path) -> None:
    """Refuse an FMU folder that lacks some of the system's FMU files, naming them all (and, for this
    project's FMUs, the command that builds them)."""
    missing = sorted({Path(c.source).name for c in system.components if not system.fmu_path(c, fmu_dir).is_file()})
    if missing:
        ours = all(Path(m).stem in FMU_SOURCES for m in missing)
        raise CosimError(f"FMU folder {fmu_dir} lacks {', '.join(missing)}"
                         + (f" (build them with `hfv-cosim build --out {fmu_dir}`)" if ours else ""))


def ensure_fmus(system: System, fmu_dir: Optional[Path], check_stale: bool = False,
                log=lambda msg: print(msg, file=sys.stderr)) -> None:
    """Build the project's FMUs the system needs when they are missing (or stale) in ``fmu_dir``.

    The FMUs are built into a temporary folder beside ``fmu_dir`` and moved in with an atomic
    rename, so another process reading ``fmu_dir`` never sees a half-written file.
    """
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


def ensure_default_fmus() -> Path:
    """The shipped system's FMUs in ``build/fmus``, built first when missing or older than ``fmus/``."""
    system, _ = load_system(None)  # an .ssd: no folder to clean up
    fmu_dir = Path(DEFAULT_OUT)
    ensure_fmus(system, fmu_dir, check_stale=True)
    return fmu_dir
