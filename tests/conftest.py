"""Shared fixtures: the three FMUs built once per test session into a temporary folder."""
import pytest

from cosim.build import build_fmus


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
