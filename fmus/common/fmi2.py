"""The FMI 2.0 mapping of :mod:`fmus.common.core`, with pythonfmu 0.7: the declared variables as
pythonfmu variables, and what pythonfmu leaves out of the model description (units, explicit
variability/initial, ``min``/``max``, ``ModelStructure/Outputs`` with dependencies and
``InitialUnknowns``, a standard ``generationDateAndTime``)."""
from __future__ import annotations

import datetime
from typing import Dict

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from .core import UNITS, SlaveCore, Var

_TYPES = {"real": Real, "integer": Integer, "boolean": Boolean}


class CoSimSlave(SlaveCore, Fmi2Slave):
    """:class:`SlaveCore` as a pythonfmu FMI 2.0 co-simulation slave."""

    FMI_VERSION = 2
    _ERROR = Fmi2Status.error
    _base_set_float = Fmi2Slave.set_real
    _base_get_float = Fmi2Slave.get_real
    set_real = SlaveCore._set_floats
    get_real = SlaveCore._get_floats
    _STEP_CALLBACKS = ("get_real", "set_real", "do_step")

    def _variable(self, var: Var):
        return _TYPES[var.type](var.name, causality=Fmi2Causality[var.causality],
                                variability=Fmi2Variability[var.variability],
                                initial=None if var.initial is None else Fmi2Initial[var.initial],
                                description=var.description)

    def set_integer(self, vrs, values):
        super().set_integer(vrs, values)
        self._dirty = True

    def set_boolean(self, vrs, values):
        super().set_boolean(vrs, values)
        self._dirty = True

    # ---- model description -----------------------------------------------------------------
    def to_xml(self, model_options: Dict[str, str] = dict()):
        from xml.etree.ElementTree import Element, SubElement

        root = super().to_xml(model_options)
        now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
        root.set("generationDateAndTime", now.strftime("%Y-%m-%dT%H:%M:%SZ"))

        used = sorted(set(self._units.values()))
        if used:
            ud = Element("UnitDefinitions")
            for u in used:
                unit = SubElement(ud, "Unit", {"name": u})
                spec = dict(UNITS[u])
                factor = spec.pop("factor", None)
                attrs = {k: str(int(e)) for k, e in spec.items()}
                if factor is not None:
                    attrs["factor"] = repr(factor)
                SubElement(unit, "BaseUnit", attrs)
            cs_index = list(root).index(root.find("CoSimulation"))
            root.insert(cs_index + 1, ud)

        index = {}
        for i, sv in enumerate(root.find("ModelVariables")):
            index[sv.get("name")] = i + 1
            unit = self._units.get(sv.get("name"))
            if unit is not None:
                sv.find("Real").set("unit", unit)
            bound = self._bounds.get(sv.get("name"))
            if bound is not None:
                child = sv.find("Real") if sv.find("Real") is not None else sv.find("Integer")
                lo, hi = bound.limits(integer=child.tag == "Integer")
                # FMI 2.0 order of the attributes: declaredType, quantity, unit, ..., min, max, ..., start
                attrs = dict(child.attrib)
                start = attrs.pop("start", None)
                child.attrib.clear()
                child.attrib.update(attrs)
                if lo is not None:
                    child.set("min", lo)
                if hi is not None:
                    child.set("max", hi)
                if start is not None:
                    child.set("start", start)

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = self._names("output")
        if outputs:
            out_node = SubElement(structure, "Outputs")
            init_node = Element("InitialUnknowns")
            for name in outputs:
                SubElement(out_node, "Unknown", {
                    "index": str(index[name]),
                    "dependencies": " ".join(str(index[d]) for d in sorted(self._deps[name], key=index.get))})
                SubElement(init_node, "Unknown", {
                    "index": str(index[name]),
                    "dependencies": " ".join(str(index[d]) for d in sorted(self._init_deps[name], key=index.get))})
            structure.append(init_node)
        return root
