"""Shared fixtures: the three FMUs built once per test session into a temporary folder."""
import os
import shutil
import tempfile

import pytest

from cosim.build import build_fmus


@pytest.fixture(scope="session", autouse=True)
def _temporary_folder(tmp_path_factory):
    """Every temporary file of the session, its subprocesses' too, in one folder removed at the end:
    fmpy's ``extract`` (used by tests that drive fmpy's FMU classes directly), ``validate_fmu`` and
    ``simulate_fmu`` of FMUs that stay loaded leave unpacked FMUs behind otherwise."""
    d = tmp_path_factory.mktemp("tmp")
    old_env, old_dir = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"], tempfile.tempdir = str(d), str(d)
    try:
        yield d
    finally:
        if old_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old_env
        tempfile.tempdir = old_dir
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    build_fmus(out)
    return out


@pytest.fixture(scope="session")
def fmu3_dir(tmp_path_factory):
    """The same three FMUs as FMI 3.0 (pythonfmu3), built once per session."""
    out = tmp_path_factory.mktemp("fmus3")
    build_fmus(out, fmi_version=3)
    return out
