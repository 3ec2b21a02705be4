"""Build the three FMUs with pythonfmu."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path

import fmus

FMU_SOURCES = {
    "HfvPlant": Path("hfv_plant") / "HfvPlant.py",
    "GndscController": Path("gndsc_controller") / "GndscController.py",
    "VelocityPid": Path("velocity_pid") / "VelocityPid.py",
}

DEFAULT_OUT = Path("build") / "fmus"


def build_fmus(out: Path | str = DEFAULT_OUT, names=None) -> dict[str, Path]:
    """Build the FMUs (all, or those in ``names``) into ``out``; return {model name: path}."""
    from pythonfmu import FmuBuilder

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
    return built
