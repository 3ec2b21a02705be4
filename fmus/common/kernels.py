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
from typing import NamedTuple, Optional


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


_BLAS: list = []  # [(library, NumpyBlas or None)] once looked for


class NumpyBlas(NamedTuple):
    """Addresses of the BLAS functions numpy's ``dot`` calls (ILP64 CBLAS)."""

    ddot: int   #: ``cblas_ddot``: numpy's dot of two float64 vectors is ``0.0 + ddot(...)``
    dgemv: int  #: ``cblas_dgemv``: numpy's ``A.dot(x)`` of a C-contiguous matrix, ``(RowMajor, NoTrans, 1, 0)``


def _blas_matches(ddot, dgemv) -> bool:
    import numpy as np

    for n in (*range(1, 65), 100, 147, 200):
        k = np.arange(n, dtype=float)
        a, b = np.sin(0.7 * k + 0.3) * 10.0 ** (k % 7 - 3), np.cos(1.3 * k) * 10.0 ** (k % 5 - 2)
        # numpy's DOUBLE_dot: sum = 0.0; sum += cblas_ddot(...)
        if float(a.dot(b)) != 0.0 + ddot(n, a.ctypes.data, 1, b.ctypes.data, 1):
            return False
    for m in range(1, 7):
        k = np.arange(m * m, dtype=float)
        A = (np.sin(0.9 * k + 0.1) * 10.0 ** (k % 5 - 2)).reshape(m, m)
        x = np.cos(0.4 * np.arange(m) + 0.2) * 10.0 ** (np.arange(m) % 3)
        y = np.zeros(m)
        dgemv(101, 111, m, m, 1.0, A.ctypes.data, m, x.ctypes.data, 1, 0.0, y.ctypes.data, 1)
        if A.dot(x).tobytes() != y.tobytes():
            return False
    return True


def numpy_blas() -> Optional[NumpyBlas]:
    """The BLAS functions numpy's ``dot`` calls, for the kernels' dot products, or None.

    A dot product rounds as numpy's only when it is numpy's own BLAS function (OpenBLAS sums in an
    order of its own). Found for the ILP64 OpenBLAS the numpy wheels carry (``scipy_cblas_ddot64_``,
    ``scipy_cblas_dgemv64_`` in ``numpy.libs`` or ``numpy/.dylibs``) and used only when they give
    numpy's dot to the bit on vectors of 1 to 64, 100, 147 and 200 entries and matrices of 1x1 to
    6x6; None for another BLAS or where it is not found (the kernels that need it are then not used).
    """
    if _BLAS:
        return _BLAS[0][1]
    import numpy as np

    root = Path(np.__file__).resolve().parent
    found = (None, None)
    i64, ptr, dbl = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
    for path in sorted(glob.glob(str(root.parent / "numpy.libs" / "*scipy_openblas64_*"))
                       + glob.glob(str(root / ".dylibs" / "*scipy_openblas64_*"))):
        try:
            lib = ctypes.CDLL(path)
            ddot, dgemv = lib.scipy_cblas_ddot64_, lib.scipy_cblas_dgemv64_
        except (OSError, AttributeError):
            continue
        ddot.restype, ddot.argtypes = dbl, [i64, ptr, i64, ptr, i64]
        dgemv.restype = None
        dgemv.argtypes = [ctypes.c_int, ctypes.c_int, i64, i64, dbl, ptr, i64, ptr, i64, dbl, ptr, i64]
        if _blas_matches(ddot, dgemv):
            found = (lib, NumpyBlas(*(ctypes.cast(f, ctypes.c_void_p).value for f in (ddot, dgemv))))
            break
    _BLAS.append(found)
    return found[1]
