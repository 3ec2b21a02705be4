"""Start values against the ``min``/``max`` their FMU declares, before anything runs."""
from __future__ import annotations

from typing import Mapping

from cosim.errors import CosimError


def _limit(text):
    return None if text is None else float(text)


def check_ranges(system, descriptions: Mapping[str, object]) -> None:
    """Raise :class:`CosimError` (one line naming the variable and the range) for the first
    parameter binding of ``system`` (SSP parameter values and ``--set``) outside the ``min``/``max``
    of its variable in ``descriptions`` ({instance: fmpy model description})."""
    for b in system.parameters:
        md = descriptions.get(b.component)
        if md is None or b.type not in ("Real", "Integer"):
            continue
        var = next((v for v in md.modelVariables if v.name == b.variable), None)
        if var is None:
            continue
        lo, hi = _limit(getattr(var, "min", None)), _limit(getattr(var, "max", None))
        if lo is None and hi is None:
            continue
        value = float(b.value)
        if (lo is not None and value < lo) or (hi is not None and value > hi):  # nan: the FMU's own check
            raise CosimError(f"{b.component}.{b.variable} = {b.value}: outside the range {_text(lo, hi)} "
                             f"its FMU declares (min/max in its modelDescription)")


def _text(lo, hi) -> str:
    """[lo, hi]; a tiny positive min (the FMUs' way of saying > 0) is shown as (0."""
    if lo is None:
        left = "(-inf"
    elif 0.0 < lo <= 1e-300:
        left = "(0"
    else:
        left = f"[{lo!r}"
    right = "inf)" if hi is None else f"{hi!r}]"
    return f"{left}, {right}"
