"""Build the three FMUs with pythonfmu.

Each FMU bundles a copy of the ``fmus`` package renamed to a name unique to the build,
``hfv_cosim_<model identifier>_<guid>`` (the guid is also the FMU's ``guid``), and its entry file
``resources/<model identifier>.py`` is the small stable loader of fmus/common/entry_template.py,
which imports that package from the instance's own ``resources`` folder. The modules inside
``fmus`` import each other relatively, so the same files work as the source package ``fmus`` and
under the bundle's name; nothing on the host's path or in its ``sys.modules`` can stand in for a
bundle, and a bundle stands in for nothing else.
"""
from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import sys
import tempfile
import uuid
from pathlib import Path

import fmus

FMU_SOURCES = {
    "HfvPlant": Path("hfv_plant") / "HfvPlant.py",
    "GndscController": Path("gndsc_controller") / "GndscController.py",
    "VelocityPid": Path("velocity_pid") / "VelocityPid.py",
}

DEFAULT_OUT = Path("build") / "fmus"
ENTRY_FILE = "hfv_cosim_entry.json"
ENTRY_TEMPLATE = Path("common") / "entry_template.py"


def bundle_name(model: str, guid: str) -> str:
    """The package name of one build of ``model``."""
    return f"hfv_cosim_{model}_{uuid.UUID(guid).hex}"


def _stage(source: Path, stage: Path, model: str, guid: str) -> Path:
    """Lay out what goes into ``resources/``: the entry file, the entry JSON, the renamed package."""
    package = bundle_name(model, guid)
    pkg_dir = stage / package
    shutil.copytree(source, pkg_dir, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    init = pkg_dir / "__init__.py"
    text = init.read_text(encoding="utf-8")
    text, n = re.subn(r"^BUILD_GUID = None$", f"BUILD_GUID = {guid!r}", text, flags=re.M)
    if n != 1:
        raise RuntimeError(f"{source / '__init__.py'}: expected one line 'BUILD_GUID = None'")
    init.write_text(text, encoding="utf-8")
    rel = FMU_SOURCES[model]
    module = ".".join(rel.with_suffix("").parts)
    (stage / ENTRY_FILE).write_text(json.dumps({"package": package, "module": module, "class": model,
                                                "guid": guid}, indent=1) + "\n", encoding="utf-8")
    template = (source / ENTRY_TEMPLATE).read_text(encoding="utf-8")
    entry = stage / f"{model}.py"
    entry.write_text(re.sub(r"\bENTRY_CLASS\b", model, template), encoding="utf-8")
    return entry


def _forget(stage: Path, model: str, package: str) -> None:
    """Drop what building imported into this process (the builder loads the FMU class to write the
    model description), so that a later load of the FMU here imports its own bundled copy."""
    for name in list(sys.modules):
        if name == package or name.startswith(package + "."):
            del sys.modules[name]
    entry = sys.modules.get(model)
    if entry is not None and str(getattr(entry, "__file__", "")).startswith(str(stage)):
        del sys.modules[model]
    sys.path[:] = [p for p in sys.path if not str(p).startswith(str(stage))]


def build_fmus(out: Path | str = DEFAULT_OUT, names=None, source: Path | str | None = None) -> dict[str, Path]:
    """Build the FMUs (all, or those in ``names``) into ``out``; return {model name: path}.

    ``source`` is the ``fmus`` package folder to bundle (default: the imported ``fmus``)."""
    from pythonfmu import FmuBuilder

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(source if source is not None else Path(fmus.__file__).parent).resolve()
    built = {}
    for name in FMU_SOURCES:
        if names is not None and name not in names:
            continue
        guid = str(uuid.uuid4())
        with tempfile.TemporaryDirectory(prefix="hfv-cosim-build-") as tmp:
            stage = Path(tmp)
            entry = _stage(root, stage, name, guid)
            package = bundle_name(name, guid)
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    path = FmuBuilder.build_FMU(
                        entry, dest=out, project_files=[stage / package, stage / ENTRY_FILE],
                        canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                        canHandleVariableCommunicationStepSize=True,
                    )
            finally:
                _forget(stage, name, package)
        built[name] = Path(path)
    return built
