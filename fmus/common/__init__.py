"""Shared by the three FMUs. Importing it checks the one package every FMU needs at run time, numpy,
so an importer whose Python lacks it gets a message that says what to install (pythonfmu logs it
when fmi2Instantiate fails). The FMUs import nothing else outside the standard library."""
import sys as _sys

try:
    import numpy  # noqa: F401
except ImportError as _e:
    raise ImportError(
        f"the hfv-cosim FMUs need numpy>=1.26 in the Python "
        f"{_sys.version_info.major}.{_sys.version_info.minor} that loads them ({_sys.executable}); "
        f"install it with 'python{_sys.version_info.major}.{_sys.version_info.minor} -m pip install "
        f"numpy': {_e}") from _e
