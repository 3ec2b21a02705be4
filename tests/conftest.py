"""Shared fixtures: the three FMUs built once per test session into a temporary folder."""
import pytest

from cosim.build import build_fmus


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    build_fmus(out)
    return out
