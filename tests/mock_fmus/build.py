"""Build the mock FMUs (once per folder: skipped when the .fmu is newer than its source)."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path

import fmus

HERE = Path(__file__).resolve().parent
MOCKS = ("MockSource", "MockGain", "MockIntegrator", "MockNan")


def build_mocks(out: Path | str) -> Path:
    from pythonfmu import FmuBuilder

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(fmus.__file__).resolve().parent
    for name in MOCKS:
        src = HERE / f"{name}.py"
        fmu = out / f"{name}.fmu"
        if fmu.exists() and fmu.stat().st_mtime > src.stat().st_mtime:
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            FmuBuilder.build_FMU(src, dest=out, project_files=[root] if name != "MockNan" else [])
    return out
