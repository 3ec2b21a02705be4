"""System structure: an SSP 1.0 system description read, checked and written.

Typed records (:class:`Component`, :class:`Connection`, :class:`ParameterBinding`,
:class:`Experiment`, :class:`System`) hold what ``SystemStructure.ssd`` says. :func:`load_system`
reads an ``.ssd`` or an ``.ssp`` archive, :func:`validate` checks every connection and binding
against each FMU's modelDescription (read with ``fmpy.read_model_description``) before anything
runs, and :func:`write_ssd` / :func:`export_ssp` write them back, with the connectors, parameter
bindings and the Open Simulation Platform annotations (fixed-step algorithm, per-component
step-size hint) that libcosim reads.
"""
from __future__ import annotations

import tempfile
import weakref
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Dict, List, Mapping, Optional, Sequence, Tuple
from xml.etree import ElementTree as ET

from cosim.errors import CosimError

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_ANNOTATION = "com.opensimulationplatform"
TYPES = ("Real", "Integer", "Boolean", "String")
DEFAULT_SSD = Path(__file__).resolve().parent / "data" / "SystemStructure.ssd"


@dataclass(frozen=True)
class Component:
    """One FMU instance: ``name`` (instance name), ``source`` (FMU path relative to the .ssd) and
    an optional communication step ``step`` [s] (a whole multiple of the base step)."""

    name: str
    source: str
    step: Optional[float] = None


@dataclass(frozen=True)
class Connection:
    """``start_element.start_connector`` (an output) drives ``end_element.end_connector`` (an input)."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str

    def __str__(self) -> str:
        return f"{self.start_element}.{self.start_connector} -> {self.end_element}.{self.end_connector}"


@dataclass(frozen=True)
class ParameterBinding:
    """Start value ``value`` of ``component.variable`` (a parameter or an input); ``type`` is one of
    Real, Integer, Boolean, String."""

    component: str
    variable: str
    value: object
    type: str = "Real"


@dataclass(frozen=True)
class Experiment:
    """Default experiment: start and stop time [s] and the base communication step [s]."""

    start: float = 0.0
    stop: Optional[float] = None
    step: Optional[float] = None


@dataclass
class System:
    """A system description: components, connections, parameter bindings and default experiment.

    ``base_dir`` is the folder component sources are relative to.
    """

    name: str
    components: List[Component]
    connections: List[Connection]
    parameters: List[ParameterBinding] = field(default_factory=list)
    experiment: Experiment = field(default_factory=Experiment)
    base_dir: Path = Path(".")
    description: str = ""

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise CosimError(f"unknown instance '{name}' (the system has {', '.join(self.names())})")

    def names(self) -> List[str]:
        return [c.name for c in self.components]

    def fmu_path(self, component: Component, fmu_dir: Optional[Path] = None) -> Path:
        """Path of the FMU of ``component``: its source relative to ``base_dir``, or the file of the
        same name in ``fmu_dir``."""
        if fmu_dir is not None:
            return Path(fmu_dir) / Path(component.source).name
        p = Path(component.source)
        return p if p.is_absolute() else self.base_dir / p


# ---- reading -----------------------------------------------------------------------------------
def _q(tag: str) -> str:
    prefix, name = tag.split(":")
    return f"{{{NS[prefix]}}}{name}"


def _float(node, attr, where, default=None):
    text = node.get(attr)
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise CosimError(f"{where}: attribute {attr}='{text}' is not a number") from None


def _typed_value(type_: str, text: str, where: str):
    try:
        if type_ == "Real":
            return float(text)
        if type_ == "Integer":
            return int(text)
        if type_ == "Boolean":
            low = text.strip().lower()
            if low in ("true", "1"):
                return True
            if low in ("false", "0"):
                return False
            raise ValueError(text)
        return text
    except ValueError:
        raise CosimError(f"{where}: '{text}' is not a valid {type_} value") from None


def _osp(node, query: str):
    """The element ``query`` in the Open Simulation Platform annotations of ``node`` (the last, if
    several), or None."""
    found = None
    for ann in node.iterfind("ssd:Annotations/ssc:Annotation", NS):
        if ann.get("type") == OSP_ANNOTATION:
            el = ann.find(query, NS)
            if el is not None:
                found = el
    return found


def _parameter_set(node, component: str, where: str) -> List[ParameterBinding]:
    out = []
    params = node.find("ssv:Parameters", NS)
    for p in (params if params is not None else []):
        name = p.get("name")
        for t in TYPES:
            v = p.find(f"ssv:{t}", NS)
            if v is not None:
                out.append(ParameterBinding(component, name,
                                            _typed_value(t, v.get("value", ""), f"{where}: parameter {name}"), t))
                break
        else:
            raise CosimError(f"{where}: parameter {name} has no Real/Integer/Boolean/String value")
    return out


def read_ssd(path: Path | str, base_dir: Optional[Path] = None) -> System:
    """Read an SSP 1.0 ``SystemStructure.ssd``.

    Parameters
    ----------
    path : str or Path
        The ``.ssd`` file.
    base_dir : Path, optional
        Folder the component sources are relative to (default: the file's folder).

    Returns
    -------
    System
        Components (with OSP step-size hints), connections, parameter bindings (inline or from
        ``.ssv`` files) and the default experiment (with the OSP base step).

    Raises
    ------
    CosimError
        A missing or malformed file, naming it and what is wrong.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise CosimError(f"system description {path}: no such file") from None
    except ET.ParseError as e:
        raise CosimError(f"system description {path}: not valid XML ({e})") from None
    if root.tag != _q("ssd:SystemStructureDescription"):
        raise CosimError(f"system description {path}: root element is not ssd:SystemStructureDescription")
    where = str(path)
    base_dir = Path(base_dir) if base_dir is not None else path.parent

    exp = Experiment()
    de = root.find("ssd:DefaultExperiment", NS)
    if de is not None:
        fs = _osp(de, "osp:Algorithm/osp:FixedStepAlgorithm")
        step = None if fs is None else _float(fs, "baseStepSize", f"{where}: FixedStepAlgorithm")
        exp = Experiment(_float(de, "startTime", where, 0.0), _float(de, "stopTime", where), step)

    system = root.find("ssd:System", NS)
    if system is None:
        raise CosimError(f"system description {path}: no ssd:System element")
    components, params = [], []
    for comp in system.iterfind("ssd:Elements/ssd:Component", NS):
        name, source = comp.get("name"), comp.get("source")
        if not name or not source:
            raise CosimError(f"{where}: every ssd:Component needs a name and a source")
        hint = _osp(comp, "osp:StepSizeHint")
        step = None if hint is None else _float(hint, "value", f"{where}: component {name}: StepSizeHint")
        components.append(Component(name, source, step))
        for pb in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            src = pb.get("source")
            if src is not None:
                ssv = base_dir / src
                try:
                    pset = ET.parse(ssv).getroot()
                except (FileNotFoundError, ET.ParseError) as e:
                    raise CosimError(f"{where}: component {name}: parameter file {ssv}: {e}") from None
                params += _parameter_set(pset, name, str(ssv))
            else:
                pset = pb.find("ssd:ParameterValues/ssv:ParameterSet", NS)
                if pset is not None:
                    params += _parameter_set(pset, name, f"{where}: component {name}")
    names = [c.name for c in components]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise CosimError(f"{where}: instance name(s) used twice: {', '.join(sorted(dup))}")
    connections = []
    for c in system.iterfind("ssd:Connections/ssd:Connection", NS):
        attrs = [c.get(a) for a in ("startElement", "startConnector", "endElement", "endConnector")]
        if None in attrs:
            raise CosimError(f"{where}: a connection lacks startElement/startConnector/endElement/endConnector")
        connections.append(Connection(*attrs))
    return System(system.get("name") or root.get("name") or "system", components, connections, params, exp,
                  base_dir, system.get("description") or "")


def load_system(path: Optional[Path | str] = None) -> Tuple[System, Optional[tempfile.TemporaryDirectory]]:
    """Read a system from an ``.ssd`` file or an ``.ssp`` archive.

    Parameters
    ----------
    path : str or Path, optional
        The file (default: the shipped ``SystemStructure.ssd``).

    Returns
    -------
    system : System
    tmp : tempfile.TemporaryDirectory or None
        For an ``.ssp``, the folder it was unpacked into (keep a reference while the FMUs are in
        use; it is removed when collected or cleaned up); None for an ``.ssd``.
    """
    path = Path(path) if path is not None else DEFAULT_SSD
    if path.suffix.lower() == ".ssp":
        if not path.is_file():
            raise CosimError(f"system archive {path}: no such file")
        tmp = tempfile.TemporaryDirectory(prefix="hfv-cosim-ssp-")
        try:
            with zipfile.ZipFile(path) as z:
                z.extractall(tmp.name)
        except zipfile.BadZipFile:
            tmp.cleanup()
            raise CosimError(f"system archive {path}: not a zip archive") from None
        ssd = Path(tmp.name) / "SystemStructure.ssd"
        if not ssd.is_file():
            tmp.cleanup()
            raise CosimError(f"system archive {path}: no SystemStructure.ssd at its top level")
        return read_ssd(ssd), tmp
    return read_ssd(path), None


# ---- validation --------------------------------------------------------------------------------
@dataclass(frozen=True)
class VariableInfo:
    name: str
    valueReference: int
    type: str
    causality: str
    variability: str
    start: Optional[str]


#: model description -> its variables (variables() of a description made once, read only)
_VARIABLES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def variables(md) -> Mapping[str, VariableInfo]:
    """The variables of a model description by name (a read-only mapping, made once per description).

    Parameters
    ----------
    md : fmpy ModelDescription

    Returns
    -------
    dict of str to VariableInfo
        Value reference, type, causality, variability and start text of each variable. The type is
        FMI 2.0's and SSP's (Real, Integer, Boolean, String): an FMI 3.0 Float64 is a Real, an Int32
        an Integer.
    """
    try:
        return _VARIABLES[md]
    except (KeyError, TypeError):  # TypeError: an object without weak references is not kept
        pass
    found = MappingProxyType({v.name: VariableInfo(v.name, v.valueReference, FMI3_TYPES.get(v.type, v.type),
                                                   v.causality, v.variability, v.start)
                              for v in md.modelVariables})
    try:
        _VARIABLES[md] = found
    except TypeError:
        pass
    return found


#: FMI 3.0 types by the FMI 2.0 / SSP type they are connected and set as.
FMI3_TYPES = {"Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer", "Int16": "Integer",
              "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer", "Int64": "Integer",
              "UInt64": "Integer"}


def validate(system: System, descriptions: Dict[str, object]) -> None:
    """Check every connection and parameter binding against the FMUs' model descriptions.

    Parameters
    ----------
    system : System
    descriptions : dict of str to fmpy ModelDescription
        The model description of each instance.

    Raises
    ------
    CosimError
        At the first problem found (unknown instance or variable, a connection that does not run
        from an output to an input of the same Real type, an input driven twice, a bad start
        value), naming the component and the variable.
    """
    vars_by = {name: variables(md) for name, md in descriptions.items()}
    fed: Dict[Tuple[str, str], Connection] = {}

    def lookup(component, var, conn):
        if component not in vars_by:
            raise CosimError(f"connection {conn}: unknown instance '{component}' "
                             f"(the system has {', '.join(vars_by)})")
        v = vars_by[component].get(var)
        if v is None:
            raise CosimError(f"connection {conn}: instance '{component}' has no variable '{var}'")
        return v

    for c in system.connections:
        a = lookup(c.start_element, c.start_connector, c)
        b = lookup(c.end_element, c.end_connector, c)
        if a.causality != "output":
            raise CosimError(f"connection {c}: {c.start_element}.{c.start_connector} is "
                             f"{'an' if a.causality[0] in 'aeiou' else 'a'} {a.causality}, "
                             f"a connection must start at an output")
        if b.causality == "output":
            raise CosimError(f"connection {c}: {c.end_element}.{c.end_connector} is an output: "
                             f"an output cannot be connected to an output")
        if b.causality != "input":
            raise CosimError(f"connection {c}: {c.end_element}.{c.end_connector} is {b.causality}, "
                             f"a connection must end at an input")
        if a.type != b.type:
            raise CosimError(f"connection {c}: types differ ({c.start_element}.{c.start_connector} is {a.type}, "
                             f"{c.end_element}.{c.end_connector} is {b.type})")
        if a.type != "Real":
            raise CosimError(f"connection {c}: only Real connections are supported, not {a.type}")
        key = (c.end_element, c.end_connector)
        if key in fed:
            raise CosimError(f"connection {c}: input {c.end_element}.{c.end_connector} is already "
                             f"driven by {fed[key].start_element}.{fed[key].start_connector}")
        fed[key] = c

    for p in system.parameters:
        check_binding(p, vars_by, fed)


def check_binding(p: ParameterBinding, vars_by: Dict[str, Dict[str, VariableInfo]],
                  fed: Dict[Tuple[str, str], Connection]) -> None:
    """Check one start value.

    Parameters
    ----------
    p : ParameterBinding
    vars_by : dict
        ``{instance: {variable: VariableInfo}}`` (see :func:`variables`).
    fed : dict
        ``{(instance, input): Connection}`` of the connected inputs.

    Raises
    ------
    CosimError
        Unknown instance or variable, not a parameter or input, a connected input, or a type
        other than the variable's.
    """
    if p.component not in vars_by:
        raise CosimError(f"{p.component}.{p.variable}: unknown instance '{p.component}' "
                         f"(the system has {', '.join(vars_by)})")
    v = vars_by[p.component].get(p.variable)
    if v is None:
        raise CosimError(f"{p.component}.{p.variable}: instance '{p.component}' has no variable '{p.variable}'")
    if v.causality not in ("parameter", "input"):
        raise CosimError(f"{p.component}.{p.variable} is {'an' if v.causality[0] in 'aeiou' else 'a'} "
                         f"{v.causality}: only parameters and inputs take a start value")
    if (p.component, p.variable) in fed:
        c = fed[(p.component, p.variable)]
        raise CosimError(f"{p.component}.{p.variable} is connected to {c.start_element}.{c.start_connector}: "
                         f"its value comes from the connection")
    if p.type != v.type:
        raise CosimError(f"{p.component}.{p.variable} is {v.type}, the value given is {p.type}")


def binding_from_text(system: System, descriptions: Dict[str, object], assignment: str) -> ParameterBinding:
    """Parse ``INSTANCE.VAR=VALUE`` into a typed binding.

    Parameters
    ----------
    system : System
    descriptions : dict of str to fmpy ModelDescription
    assignment : str
        ``INSTANCE.VAR=VALUE`` (``true``/``false``/``1``/``0`` for a Boolean).

    Returns
    -------
    ParameterBinding
        The value typed as the model description declares the variable.

    Raises
    ------
    CosimError
        Malformed text, unknown instance or variable, or a value that is not of the variable's type.
    """
    if "=" not in assignment or "." not in assignment.split("=", 1)[0]:
        raise CosimError(f"--set {assignment}: expected INSTANCE.VAR=VALUE")
    lhs, text = assignment.split("=", 1)
    inst, var = lhs.strip().split(".", 1)
    if inst not in descriptions:
        raise CosimError(f"--set {assignment}: unknown instance '{inst}' (the system has {', '.join(descriptions)})")
    v = variables(descriptions[inst]).get(var)
    if v is None:
        raise CosimError(f"--set {assignment}: instance '{inst}' has no variable '{var}'")
    return ParameterBinding(inst, var, _typed_value(v.type, text.strip(), f"--set {assignment}"), v.type)


# ---- writing -----------------------------------------------------------------------------------
def format_value(value) -> str:
    """A start value as SSP / ``--set`` text: ``true``/``false``, ``repr`` of a float, else ``str``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def write_ssd(system: System, path: Path | str, descriptions: Optional[Dict[str, object]] = None,
              sources: Optional[Dict[str, str]] = None) -> None:
    """Write ``system`` as an SSP 1.0 ``SystemStructure.ssd``.

    Parameters
    ----------
    system : System
    path : str or Path
        The file written.
    descriptions : dict of str to fmpy ModelDescription, optional
        With them every component gets connectors for its connected variables, typed from the
        FMU (libcosim requires a connector for each).
    sources : dict of str to str, optional
        Component sources to write instead (e.g. ``resources/HfvPlant.fmu`` inside an ``.ssp``).
    """
    for prefix, uri in NS.items():
        ET.register_namespace(prefix, uri)
    root = ET.Element(_q("ssd:SystemStructureDescription"), {"version": "1.0", "name": system.name})
    sys_el = ET.SubElement(root, _q("ssd:System"), {"name": system.name})
    if system.description:
        sys_el.set("description", system.description)
    elements = ET.SubElement(sys_el, _q("ssd:Elements"))
    used: Dict[str, List[str]] = {c.name: [] for c in system.components}
    for c in system.connections:
        for comp, var in ((c.start_element, c.start_connector), (c.end_element, c.end_connector)):
            if comp in used and var not in used[comp]:
                used[comp].append(var)
    for comp in system.components:
        source = (sources or {}).get(comp.name, comp.source)
        el = ET.SubElement(elements, _q("ssd:Component"),
                           {"name": comp.name, "source": source, "type": "application/x-fmu-sharedlibrary"})
        if used[comp.name]:
            conns = ET.SubElement(el, _q("ssd:Connectors"))
            vinfo = variables(descriptions[comp.name]) if descriptions else {}
            for var in used[comp.name]:
                info = vinfo.get(var)
                kind = info.causality if info else ("output" if any(
                    x.start_element == comp.name and x.start_connector == var for x in system.connections) else "input")
                con = ET.SubElement(conns, _q("ssd:Connector"), {"name": var, "kind": kind})
                ET.SubElement(con, _q(f"ssc:{info.type if info else 'Real'}"))
        bound = [p for p in system.parameters if p.component == comp.name]
        if bound:
            pbs = ET.SubElement(el, _q("ssd:ParameterBindings"))
            pb = ET.SubElement(pbs, _q("ssd:ParameterBinding"))
            pv = ET.SubElement(pb, _q("ssd:ParameterValues"))
            ps = ET.SubElement(pv, _q("ssv:ParameterSet"), {"version": "1.0", "name": f"{comp.name}_parameters"})
            plist = ET.SubElement(ps, _q("ssv:Parameters"))
            for p in bound:
                pe = ET.SubElement(plist, _q("ssv:Parameter"), {"name": p.variable})
                ET.SubElement(pe, _q(f"ssv:{p.type}"), {"value": format_value(p.value)})
        if comp.step is not None:
            anns = ET.SubElement(el, _q("ssd:Annotations"))
            ann = ET.SubElement(anns, _q("ssc:Annotation"), {"type": OSP_ANNOTATION})
            ET.SubElement(ann, _q("osp:StepSizeHint"), {"value": format_value(float(comp.step))})
    if system.connections:
        conns = ET.SubElement(sys_el, _q("ssd:Connections"))
        for c in system.connections:
            ET.SubElement(conns, _q("ssd:Connection"), {
                "startElement": c.start_element, "startConnector": c.start_connector,
                "endElement": c.end_element, "endConnector": c.end_connector})
    exp = system.experiment
    attrs = {"startTime": format_value(float(exp.start))}
    if exp.stop is not None:
        attrs["stopTime"] = format_value(float(exp.stop))
    de = ET.SubElement(root, _q("ssd:DefaultExperiment"), attrs)
    if exp.step is not None:
        anns = ET.SubElement(de, _q("ssd:Annotations"))
        ann = ET.SubElement(anns, _q("ssc:Annotation"), {"type": OSP_ANNOTATION})
        alg = ET.SubElement(ann, _q("osp:Algorithm"))
        ET.SubElement(alg, _q("osp:FixedStepAlgorithm"), {"baseStepSize": format_value(float(exp.step))})
    ET.indent(root)
    text = ET.tostring(root, encoding="unicode")
    Path(path).write_text('<?xml version="1.0" encoding="UTF-8"?>\n' + text + "\n", encoding="utf-8")


def export_ssp(system: System, out: Path | str, fmu_paths: Dict[str, Path],
               descriptions: Dict[str, object]) -> Path:
    """Write a self-contained ``.ssp``: ``SystemStructure.ssd`` plus every FMU in ``resources/``.

    Parameters
    ----------
    system : System
    out : str or Path
        The archive written.
    fmu_paths : dict of str to Path
        The FMU file of each instance.
    descriptions : dict of str to fmpy ModelDescription
        For the connectors (see :func:`write_ssd`).

    Returns
    -------
    Path
        ``out``.
    """
    out = Path(out)
    sources = {c.name: f"resources/{Path(fmu_paths[c.name]).name}" for c in system.components}
    with tempfile.TemporaryDirectory(prefix="hfv-cosim-export-") as tmp:
        ssd = Path(tmp) / "SystemStructure.ssd"
        write_ssd(system, ssd, descriptions, sources)
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            z.write(ssd, "SystemStructure.ssd")
            for name in sorted(set(sources.values())):
                comp = next(c for c in system.components if sources[c.name] == name)
                z.write(fmu_paths[comp.name], name)
    return out


def with_overrides(system: System, parameters: Sequence[ParameterBinding] = (),
                   steps: Optional[Dict[str, float]] = None, experiment: Optional[Experiment] = None) -> System:
    """A copy of ``system`` with extra start values, per-component steps and an experiment.

    Parameters
    ----------
    system : System
    parameters : sequence of ParameterBinding
        Start values; one for a variable already bound replaces it (later ones win).
    steps : dict of str to float, optional
        Communication step of some instances [s]. A step for an instance the system lacks is
        ignored here: :func:`cosim.algorithm.decimation` refuses it first.
    experiment : Experiment, optional
        Replaces the default experiment.

    Returns
    -------
    System
    """
    params = list(system.parameters)
    for p in parameters:
        params = [q for q in params if (q.component, q.variable) != (p.component, p.variable)] + [p]
    comps = list(system.components)
    for name, step in (steps or {}).items():  # names checked by cosim.algorithm.decimation
        comps = [replace(c, step=step) if c.name == name else c for c in comps]
    return replace(system, components=comps, parameters=params,
                   experiment=experiment if experiment is not None else system.experiment)
