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


def write_system(path, components, connections, parameters=(), start=0.0, stop=1.0, step=None):
    """Write an .ssd: ``components`` {instance: fmu path}, ``connections`` ["a.x -> b.u", ...],
    ``parameters`` [(instance, variable, value, type)]."""
    from cosim.structure import Component, Connection, Experiment, ParameterBinding, System, write_ssd

    conns = []
    for text in connections:
        left, right = [s.strip() for s in text.split("->")]
        conns.append(Connection(*left.split(".", 1), *right.split(".", 1)))
    system = System("test", [Component(n, str(p)) for n, p in components.items()],
                    conns, [ParameterBinding(*p) for p in parameters], Experiment(start, stop, step))
    write_ssd(system, path)
    return path
