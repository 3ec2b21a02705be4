"""Shared by the three FMUs. Importing it checks the packages every FMU needs at run time, so an
importer whose Python lacks them gets a message that says what to install (pythonfmu logs it when
fmi2Instantiate fails)."""
import sys as _sys

try:
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.optimize  # noqa: F401
except ImportError as _e:
    raise ImportError(
        f"the hfv-cosim FMUs need numpy>=1.26 and scipy>=1.11 in the Python "
        f"{_sys.version_info.major}.{_sys.version_info.minor} that loads them ({_sys.executable}); "
        f"install them with 'python{_sys.version_info.major}.{_sys.version_info.minor} -m pip install "
        f"numpy scipy': {_e}") from _e
