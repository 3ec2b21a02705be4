"""Each FMU carries the bytecode of its Python sources (cosim.build.add_bytecode): a host on the
building Python imports the bundle without compiling it, and an edited source is compiled again."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap
import zipfile

import pytest

MODELS = ("HfvPlant", "GndscController", "VelocityPid")

# load one FMU in a fresh process, recording every compile() of a file in its unzipped folder
_LOAD = textwrap.dedent("""
    import json, shutil, sys
    from pathlib import Path
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    fmu, action = sys.argv[1], sys.argv[2]
    d = Path(extract(fmu))
    if action == "no-pyc":
        for p in d.rglob("__pycache__"):
            shutil.rmtree(p)
    elif action == "edit":
        src = next(d.glob("resources/hfv_cosim_*/common/prefilter.py"))
        src.write_text(src.read_text() + "\\nEDITED = True\\n")
    compiled = []
    sys.addaudithook(lambda event, args: compiled.append(str(args[1])) if event == "compile" else None)
    md = read_model_description(fmu)
    s = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="x")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 0.01)
    edited = [m.EDITED for n, m in sys.modules.items() if n.endswith("common.prefilter") and hasattr(m, "EDITED")]
    s.terminate()
    s.freeInstance()
    print(json.dumps({"compiled": sorted({c for c in compiled if c.startswith(str(d))}), "edited": edited}))
""")


def _load(fmu, action):
    r = subprocess.run([sys.executable, "-c", _LOAD, str(fmu), action], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("model", MODELS)
def test_every_source_has_checked_hash_bytecode(request, model, fmi):
    folder = request.getfixturevalue("fmu_dir" if fmi == 2 else "fmu3_dir")
    tag = sys.implementation.cache_tag
    with zipfile.ZipFile(folder / f"{model}.fmu") as z:
        names = set(z.namelist())
        sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
        assert any("/hfv_cosim_" in n for n in sources) and f"resources/{model}.py" in sources
        for src in sources:
            folder, _, file = src.rpartition("/")
            pyc = f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc"
            assert pyc in names, f"{model}.fmu: no bytecode for {src}"
            data = z.read(pyc)
            # PEP 552 header: magic, flags (0b11: hash-based, checked), the source's hash
            assert data[:4] == importlib.util.MAGIC_NUMBER, pyc
            assert int.from_bytes(data[4:8], "little") == 0b11, pyc
            assert data[8:16] == importlib.util.source_hash(z.read(src)), pyc


def test_the_bundle_is_not_compiled_in_the_host(fmu_dir):
    fmu = fmu_dir / "GndscController.fmu"
    with_pyc = _load(fmu, "as-built")
    without = _load(fmu, "no-pyc")  # the control: the same load compiles every module it imports
    assert with_pyc["compiled"] == [], with_pyc["compiled"]
    assert any(c.endswith("gndsc_controller/gndsc.py") for c in without["compiled"]), without["compiled"]


def test_an_edited_source_is_compiled_not_run_stale(fmu_dir):
    got = _load(fmu_dir / "VelocityPid.fmu", "edit")
    assert [c for c in got["compiled"] if c.endswith("common/prefilter.py")], got["compiled"]
    assert got["edited"] == [True]


@pytest.mark.parametrize("model", MODELS)
def test_the_entry_file_compiled_at_every_instantiation_is_small(fmu_dir, model):
    # pythonfmu compiles resources/<model>.py again at every fmi2Instantiate (~1 ms for the ~190 lines
    # the loader took): the file holds the class and the per-instantiation statement only, its
    # functions are in the loader module beside it, imported once per process
    import ast

    with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as z:
        entry = ast.parse(z.read(f"resources/{model}.py").decode())
        loader = ast.parse(z.read(f"resources/_hfv_cosim_entry_{model}.py").decode())
        names = z.namelist()
    assert not [n for n in entry.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    assert [n.name for n in entry.body if isinstance(n, ast.ClassDef)] == [model]
    froms = [n.module for n in entry.body if isinstance(n, ast.ImportFrom)]
    assert f"_hfv_cosim_entry_{model}" in froms
    assert {"load_implementation", "release_py_state"} <= {n.name for n in loader.body if isinstance(n, ast.FunctionDef)}
    # neither template is copied into the bundled package, where nothing uses them
    assert not [n for n in names if n.endswith(("/common/entry_template.py", "/common/entry_support.py"))]
