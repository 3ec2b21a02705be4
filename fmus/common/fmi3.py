"""The FMI 3.0 mapping of :mod:`fmus.common.core`, with pythonfmu3: the declared variables as
pythonfmu3 variables (real: Float64, integer: Int32, boolean: Boolean), and what pythonfmu3 leaves out
of the model description (FMI 3.0 unit definitions, ``min``/``max``, the ``dependencies`` of
``ModelStructure/Output`` and ``InitialUnknown``, a ``generationDateAndTime`` in UTC).

pythonfmu3 0.3.4 passes neither the start nor the stop time of ``fmi3EnterInitializationMode`` to
Python: the FMU takes its first ``doStep``'s communication point as the start time and cannot check
steps against the stop time (every other time check is as in FMI 2.0).
"""
from __future__ import annotations

import datetime
from typing import Dict

from pythonfmu3 import Boolean, Fmi3Causality, Fmi3Initial, Fmi3Slave, Fmi3Variability, Float64, Int32
from pythonfmu3.enums import Fmi3Status
from pythonfmu3.unit import Unit

from .core import UNITS, SlaveCore, Var

_TYPES = {"real": Float64, "integer": Int32, "boolean": Boolean}


class CoSimSlave(SlaveCore, Fmi3Slave):
    """:class:`SlaveCore` as a pythonfmu3 FMI 3.0 co-simulation slave."""

    FMI_VERSION = 3
    _ERROR = Fmi3Status.error
    _START_FROM_FIRST_STEP = True
    _base_set_float = Fmi3Slave.set_float64
    _base_get_float = Fmi3Slave.get_float64
    set_float64 = SlaveCore._set_floats
    get_float64 = SlaveCore._get_floats
    _STEP_CALLBACKS = ("get_float64", "set_float64", "do_step")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for attr in ("description", "author", "version", "license"):  # pythonfmu3 sets them to None
            setattr(self, attr, getattr(type(self), attr))
        # FMI 3.0 wants exactly one independent variable: the FMU's time (read only)
        time = Float64("time", causality=Fmi3Causality.independent, variability=Fmi3Variability.continuous,
                       description="simulation time [s]", unit="s")
        self.register_variable(time)
        time.setter = None
        self._units["time"] = "s"

    def _variable(self, var: Var):
        extra = {"unit": var.unit} if var.type == "real" and var.unit is not None else {}
        return _TYPES[var.type](var.name, causality=Fmi3Causality[var.causality],
                                variability=Fmi3Variability[var.variability],
                                initial=None if var.initial is None else Fmi3Initial[var.initial],
                                description=var.description, **extra)

    def set_int32(self, vrs, values):
        super().set_int32(vrs, values)
        self._dirty = True

    def set_boolean(self, vrs, values):
        super().set_boolean(vrs, values)
        self._dirty = True

    # ---- model description -----------------------------------------------------------------
    def to_xml(self, model_options: Dict[str, str] = dict()):
        self.units = {}
        self.register_units([Unit(u, **UNITS[u]) for u in sorted(set(self._units.values()))])
        root = super().to_xml(model_options)
        now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
        root.set("generationDateAndTime", now.strftime("%Y-%m-%dT%H:%M:%SZ"))

        for el in root.find("ModelVariables"):
            bound = self._bounds.get(el.get("name"))
            if bound is not None:
                lo, hi = bound.limits(integer=el.tag == "Int32")
                if lo is not None:
                    el.set("min", lo)
                if hi is not None:
                    el.set("max", hi)

        vr = self._vr_by_name
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = self._names("output")
        for tag, deps in (("Output", self._deps), ("InitialUnknown", self._init_deps)):
            for name in outputs:
                structure.append(structure.makeelement(tag, {
                    "valueReference": str(vr[name]),
                    "dependencies": " ".join(str(vr[d]) for d in sorted(deps[name], key=vr.get))}))
        return root
