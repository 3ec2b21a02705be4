"""The optional compiled kernels (C extensions built by ``pip install`` where a C compiler is found).

Each repeats the IEEE operations of the Python code it stands in for, in their order, so the results
are the same to the bit; the Python code stays the reference and runs wherever a kernel is missing,
cannot be loaded, or is switched off with the environment variable ``HFV_COSIM_PURE_PYTHON=1``.
"""
from __future__ import annotations

import importlib
import os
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
