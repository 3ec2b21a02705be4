"""The optional compiled kernels (C extensions built by ``pip install`` where a C compiler is found).

Each repeats the IEEE operations of the Python code it stands in for, in their order, so the results
are the same to the bit; the Python code stays the reference and runs wherever a kernel is missing,
cannot be loaded, or is switched off with the environment variable ``HFV_COSIM_PURE_PYTHON=1``.
"""
from __future__ import annotations

import ctypes
import glob
import importlib
import os
from pathlib import Path
from types import ModuleType
from typing import Optional


def pure_python() -> bool:
    """True when ``HFV_COSIM_PURE_PYTHON`` asks for the Python code (any value but empty or 0)."""
    return os.environ.get("HFV_COSIM_PURE_PYTHON", "") not in ("", "0")


def load(name: str, package: str) -> Optional[ModuleType]:
    """The extension module ``package.name``, or None (not built, not loadable here, switched off)."""
    if pure_python():
        return None
    try:
        return importlib.import_module(f".{name}", package)
    except ImportError:
        return None


_DDOT: list = []  # [(library, address or None)] once found


def numpy_ddot() -> Optional[int]:
    """The address of the ``cblas_ddot`` that numpy's ``dot`` of two float64 vectors calls, or None.

    A dot product rounds as numpy's only when it is numpy's own BLAS function (OpenBLAS sums in an
    order of its own). Found for the ILP64 OpenBLAS the numpy wheels carry (``scipy_cblas_ddot64_``
    in ``numpy.libs`` or ``numpy/.dylibs``) and used only when it gives numpy's dot to the bit on
    vectors of 1 to 64, 100, 147 and 200 entries; None for another BLAS or where it is not found (the kernels that
    need it are then not used).
    """
    if _DDOT:
        return _DDOT[0][1]
    import numpy as np

    root = Path(np.__file__).resolve().parent
    found = None
    for path in sorted(glob.glob(str(root.parent / "numpy.libs" / "*scipy_openblas64_*"))
                       + glob.glob(str(root / ".dylibs" / "*scipy_openblas64_*"))):
        try:
            lib = ctypes.CDLL(path)
            f = lib.scipy_cblas_ddot64_
        except (OSError, AttributeError):
            continue
        f.restype = ctypes.c_double
        f.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64]
        ok = True
        for n in (*range(1, 65), 100, 147, 200):
            k = np.arange(n, dtype=float)
            a, b = np.sin(0.7 * k + 0.3) * 10.0 ** (k % 7 - 3), np.cos(1.3 * k) * 10.0 ** (k % 5 - 2)
            # numpy's DOUBLE_dot: sum = 0.0; sum += cblas_ddot(...)
            if float(a.dot(b)) != 0.0 + f(n, a.ctypes.data, 1, b.ctypes.data, 1):
                ok = False
                break
        if ok:
            found = (lib, ctypes.cast(f, ctypes.c_void_p).value)
            break
    _DDOT.append(found or (None, None))
    return _DDOT[0][1]
