"""The base class of the FMUs, :class:`CoSimSlave`, for the standard this copy of ``fmus`` is built
for (``fmus.FMI_VERSION``: 2 in the source tree and FMI 2.0 bundles, 3 in FMI 3.0 bundles).

The FMU classes import it from here and declare their variables once (:mod:`fmus.common.core`);
``fmi2.py`` (pythonfmu) and ``fmi3.py`` (pythonfmu3) map those declarations onto each standard, so
only the mapping of the chosen standard, and only its library, is imported.
"""
from .. import FMI_VERSION
from .core import (NONNEGATIVE, POSITIVE, TIME_RTOL, UNITS, Bound, SlaveCore, Var,  # noqa: F401
                   time_close)

if FMI_VERSION == 3:
    from .fmi3 import CoSimSlave
else:
    from .fmi2 import CoSimSlave

__all__ = ["Bound", "CoSimSlave", "NONNEGATIVE", "POSITIVE", "SlaveCore", "TIME_RTOL", "UNITS", "Var",
           "time_close"]
