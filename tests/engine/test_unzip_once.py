"""cosim.fmu.unzip: a process unzips each FMU file once and shares the folder among its runs while
the file is unchanged; a changed file is unzipped again; the folders go when the process exits."""
import os
import shutil
import subprocess
import sys
import textwrap
import threading
import multiprocessing as mp

import numpy as np

import cosim
from cosim.fmu import unzip


def test_runs_share_one_folder_per_unchanged_file(fmu_dir, tmp_path):
    path = tmp_path / "HfvPlant.fmu"
    shutil.copy(fmu_dir / "HfvPlant.fmu", path)
    d1, own1 = unzip(path)
    d2, own2 = unzip(path)
    assert d1 == d2 and not own1 and not own2
    assert os.path.isfile(os.path.join(d1, "modelDescription.xml"))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # the file "changed"
    d3, _ = unzip(path)
    assert d3 != d1 and os.path.isdir(d1)  # the old folder may still be in use: kept until exit
    shutil.rmtree(d3)  # removed from outside: unzipped again
    d4, _ = unzip(path)
    assert d4 != d3 and os.path.isfile(os.path.join(d4, "modelDescription.xml"))


def test_two_runs_in_one_process_give_the_same_result_and_keep_the_folders(fmu_dir):
    """A run no longer removes the shared folders: a second run (the same instances' files) gives the
    same numbers bit for bit."""
    a = cosim.run(stop=0.5, fmu_dir=str(fmu_dir))
    b = cosim.run(stop=0.5, fmu_dir=str(fmu_dir))
    assert np.array_equal(a.data, b.data)
    d, _ = unzip(fmu_dir / "GndscController.fmu")
    assert os.path.isdir(d)


def test_the_folders_are_removed_when_the_process_exits(fmu_dir):
    code = textwrap.dedent(f"""
        import cosim
        from cosim.fmu import _UNZIPPED
        cosim.run(stop=0.1, fmu_dir={str(fmu_dir)!r})
        print("\\n".join(str(d) for d, _ in _UNZIPPED.values()))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    folders = [line for line in p.stdout.splitlines() if line.strip()]
    assert len(folders) == 3
    assert not any(os.path.exists(f) for f in folders)


def _child_unzips(shared, own, q):
    q.put((unzip(shared)[0], unzip(own)[0]))


def test_a_forked_child_uses_its_parents_folders_and_removes_only_its_own(fmu_dir, tmp_path):
    shared, own = tmp_path / "HfvPlant.fmu", tmp_path / "VelocityPid.fmu"
    shutil.copy(fmu_dir / "HfvPlant.fmu", shared)
    shutil.copy(fmu_dir / "VelocityPid.fmu", own)
    d_parent, _ = unzip(shared)
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    child = ctx.Process(target=_child_unzips, args=(shared, own, q))
    child.start()
    d_shared, d_own = q.get(timeout=120)
    child.join(timeout=120)
    assert child.exitcode == 0
    assert d_shared == d_parent and os.path.isdir(d_parent)  # the parent's, still there
    assert not os.path.exists(d_own)  # the child's own, removed when it ended


def test_threads_unzipping_one_file_at_once_share_one_folder_that_stays(fmu_dir, tmp_path):
    path = tmp_path / "VelocityPid.fmu"
    shutil.copy(fmu_dir / "VelocityPid.fmu", path)
    got, barrier = [], threading.Barrier(4)

    def work():
        barrier.wait()
        got.append(unzip(path))

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len({d for d, _ in got}) == 1 and not any(own for _, own in got)
    assert os.path.isfile(os.path.join(got[0][0], "modelDescription.xml"))


def test_folders_left_by_a_killed_process_are_swept(tmp_path):
    """A killed run leaves its unzipped folders; the next process removes those of dead processes of
    this host, and keeps the others."""
    from cosim import fmu
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    host = fmu._host()
    stale = tmp_path / f"{fmu._PREFIX}{host}-{dead}-abc"
    alive = tmp_path / f"{fmu._PREFIX}{host}-{os.getpid()}-abc"
    other_host = tmp_path / f"{fmu._PREFIX}{host}x-{dead}-abc"
    unrelated = tmp_path / f"tmp{dead}"
    for d in (stale, alive, other_host, unrelated):
        (d / "binaries").mkdir(parents=True)
    removed = fmu.sweep_stale_folders(str(tmp_path))
    assert removed == [str(stale)] and not stale.exists()
    assert alive.is_dir() and other_host.is_dir() and unrelated.is_dir()


def test_unzipped_folders_are_named_for_the_sweep(fmu_dir, tmp_path):
    from cosim import fmu
    path = tmp_path / "VelocityPid.fmu"
    shutil.copy(fmu_dir / "VelocityPid.fmu", path)
    d, _ = unzip(path)
    assert os.path.basename(d).startswith(f"{fmu._PREFIX}{fmu._host()}-{os.getpid()}-")


def test_the_model_description_is_read_once_per_unchanged_file(fmu_dir, tmp_path):
    import pytest

    from cosim.errors import CosimError
    from cosim.fmu import _read_md

    path = tmp_path / "VelocityPid.fmu"
    shutil.copy(fmu_dir / "VelocityPid.fmu", path)
    md = _read_md(path, "pid")
    assert _read_md(path, "pid") is md and md.modelName == "VelocityPid"
    shutil.copy(fmu_dir / "HfvPlant.fmu", path)  # another FMU under the same name: read again
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert _read_md(path, "pid").modelName == "HfvPlant"
    path.write_bytes(b"not a zip")  # errors are not kept: the file is read (and refused) each time
    for _ in range(2):
        with pytest.raises(CosimError, match="corrupt"):
            _read_md(path, "pid")
    path.unlink()
    with pytest.raises(CosimError, match="not found"):
        _read_md(path, "pid")


def test_the_variables_of_a_description_are_made_once_and_read_only(fmu_dir):
    import pytest
    from fmpy import read_model_description

    from cosim.structure import variables

    md = read_model_description(str(fmu_dir / "VelocityPid.fmu"))
    v = variables(md)
    assert variables(md) is v and v["Phi"].causality == "output"
    assert [n for n in v] == [x.name for x in md.modelVariables]
    with pytest.raises(TypeError):
        v["Phi"] = None  # shared by every caller: not to be changed by one
    other = read_model_description(str(fmu_dir / "HfvPlant.fmu"))
    assert variables(other) is not v and "delta_e" in variables(other)
