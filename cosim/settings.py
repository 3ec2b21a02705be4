"""Run settings: one typed, frozen record, resolved and validated once against a system.

:class:`RunSettings` holds what a user asks for (every field optional: the system description's
default experiment and the engine's defaults fill the rest). :meth:`RunSettings.resolve` checks it
against the system and the FMUs' model descriptions, in one place, and returns a
:class:`ResolvedRun`: the system with the overrides applied, the step grid, the exchange order,
the variables the master reads and sets, the recorded columns and the rollback set-up. Nothing in
this module loads or runs an FMU.
"""
from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from cosim.algorithm import Link, Scheme, count_steps, decimation, rollback_levels
from cosim.errors import CosimError
from cosim.ranges import check_ranges
from cosim.structure import Experiment, System, binding_from_text, format_value, validate, with_overrides

DEFAULT_STEP = 0.01


@dataclass(frozen=True)
class RollbackSettings:
    """Step-doubling error estimate with FMU-state rollback.

    Parameters
    ----------
    tol : float or None
        Tolerance on the estimate of the connected outputs, each scaled by ``max(nominal, |y|)``;
        a step whose estimate exceeds it is rolled back and taken as two halves. ``None`` only
        with ``min_step`` (an error at resolution: a minimum step needs a tolerance).
    min_step : float, optional
        Smallest step, the base step divided by a power of two (default: base step / 16).
    strict : bool
        An estimate above ``tol`` at the minimum step is an error instead of taking minimum steps.
    """

    tol: Optional[float] = None
    min_step: Optional[float] = None
    strict: bool = False


@dataclass(frozen=True)
class RunSettings:
    """What to run: time span, steps, exchange scheme, start values, recording, rollback.

    Parameters
    ----------
    start, stop : float, optional
        Start and stop time [s]; default: the system's default experiment (start 0). A system
        without a stop time needs ``stop``.
    step : float, optional
        Base communication step [s]; default: the system's, else 0.01 s.
    fmu_steps : mapping of str to float, optional
        Communication step of some instances [s], each a whole multiple of ``step`` (multi-rate).
    scheme : {"dependency", "jacobi", "gauss-seidel"}
        Exchange scheme (:class:`cosim.algorithm.Scheme`), default dependency order.
    order : sequence of str, optional
        Gauss-Seidel order of the instances (default: system order); each instance once.
    output_interval : float, optional
        Time between recorded rows [s], a whole multiple of ``step`` (default: every step).
    start_values : mapping or sequence of str, optional
        Start values of parameters and unconnected inputs: ``{"inst.var": value}`` or
        ``["inst.var=value", ...]``; typed from the model description.
    record : sequence of str, optional
        Recorded columns: ``INSTANCE.VAR`` names, comma lists, patterns (``gndsc.m*``) or instance
        names (default: every Real output).
    rollback : RollbackSettings, optional
        Step-doubling error estimate with rollback (uniform steps only).

    Notes
    -----
    The record is frozen; values that need no system (the scheme) are checked when it is made,
    everything else by :meth:`resolve`.
    """

    start: Optional[float] = None
    stop: Optional[float] = None
    step: Optional[float] = None
    fmu_steps: Mapping[str, float] = field(default_factory=dict)
    scheme: Scheme = Scheme.DEPENDENCY
    order: Optional[Tuple[str, ...]] = None
    output_interval: Optional[float] = None
    start_values: Mapping[str, object] | Tuple[str, ...] = ()
    record: Optional[Tuple[str, ...]] = None
    rollback: Optional[RollbackSettings] = None

    def __post_init__(self):
        try:
            scheme = Scheme(self.scheme)
        except ValueError:
            raise CosimError(f"scheme '{self.scheme}': expected one of {', '.join(s.value for s in Scheme)}") from None
        object.__setattr__(self, "scheme", scheme)
        object.__setattr__(self, "fmu_steps", MappingProxyType(dict(self.fmu_steps or {})))
        if self.order is not None:
            object.__setattr__(self, "order", tuple(self.order))
        if self.record is not None:
            object.__setattr__(self, "record", tuple(self.record))
        sv = self.start_values or ()
        object.__setattr__(self, "start_values", MappingProxyType(dict(sv)) if isinstance(sv, Mapping) else tuple(sv))

    @classmethod
    def from_keywords(cls, *, step=None, fmu_steps=None, scheme=Scheme.DEPENDENCY, order=None, start=None,
                      stop=None, output_interval=None, start_values=None, record=None, rollback_tol=None,
                      min_step=None, rollback_strict=False, practical=False) -> "RunSettings":
        """The record from the keywords of :func:`cosim.run` (``rollback_tol``, ``min_step`` and
        ``rollback_strict`` become a :class:`RollbackSettings`; ``practical=True`` puts the start
        values of the shipped system's practical variant,
        :data:`cosim.studies.scenario.PRACTICAL_SETTINGS`, before ``start_values``, which still win)."""
        if practical:
            from cosim.studies.scenario import PRACTICAL_SETTINGS

            given = start_values or ()
            given = [f"{k}={format_value(v)}" for k, v in given.items()] if isinstance(given, Mapping) else list(given)
            start_values = tuple(f"{k}={format_value(v)}" for k, v in PRACTICAL_SETTINGS.items()) + tuple(given)
        rollback = None
        if rollback_tol is not None or min_step is not None:
            rollback = RollbackSettings(rollback_tol, min_step, bool(rollback_strict))
        return cls(start=start, stop=stop, step=step, fmu_steps=fmu_steps or {}, scheme=scheme, order=order,
                   output_interval=output_interval, start_values=start_values or (), record=record,
                   rollback=rollback)

    def resolve(self, system: System, descriptions: Mapping[str, object]) -> "ResolvedRun":
        """Check the settings against ``system`` and its FMUs' model descriptions; resolve them.

        Parameters
        ----------
        system : System
            The system description as read (before these settings).
        descriptions : mapping of str to fmpy ModelDescription
            The model description of each instance.

        Returns
        -------
        ResolvedRun

        Raises
        ------
        CosimError
            At the first setting that does not fit, naming it and what was expected.
        """
        # start values: "inst.var=value" text or {"inst.var": value}
        sv = self.start_values
        items = sv.items() if isinstance(sv, Mapping) else [(a, None) for a in sv]
        extra = [binding_from_text(system, descriptions, key if value is None else f"{key}={format_value(value)}")
                 for key, value in items]
        exp = system.experiment
        exp = Experiment(exp.start if self.start is None else float(self.start),
                         exp.stop if self.stop is None else float(self.stop),
                         exp.step if self.step is None else float(self.step))
        if exp.step is None:
            exp = Experiment(exp.start, exp.stop, DEFAULT_STEP)
        if exp.stop is None:
            raise CosimError("no stop time: give --stop (the system description has none)")
        names = system.names()
        steps = {c.name: c.step for c in system.components if c.step is not None}
        steps.update(self.fmu_steps)
        decimations = decimation(exp.step, steps, names)
        resolved_system = with_overrides(system, extra, steps, exp)
        validate(resolved_system, descriptions)
        check_ranges(resolved_system, descriptions)  # min/max of the model descriptions
        n_steps = count_steps(exp.start, exp.stop, exp.step)
        rec_every = 1 if self.output_interval is None else decimation(
            exp.step, {"output interval": float(self.output_interval)}, ["output interval"])[0]
        order = None
        if self.order is not None:
            if sorted(self.order) != sorted(names):
                raise CosimError(f"order {','.join(self.order)}: expected each of {', '.join(names)} once")
            order = tuple(names.index(o) for o in self.order)

        # the variables the master reads (every Real / FMI 3.0 Float64 output) and sets (the connected inputs)
        outputs = {n: [v.name for v in descriptions[n].modelVariables
                       if v.causality == "output" and v.type in ("Real", "Float64")] for n in names}
        inputs: Dict[str, List[str]] = {n: [] for n in names}
        for c in resolved_system.connections:
            if c.end_connector not in inputs[c.end_element]:
                inputs[c.end_element].append(c.end_connector)
        all_columns = [f"{n}.{o}" for n in names for o in outputs[n]]
        columns = select_columns(all_columns, self.record)
        links = [Link(names.index(c.start_element), outputs[c.start_element].index(c.start_connector),
                      names.index(c.end_element), inputs[c.end_element].index(c.end_connector))
                 for c in resolved_system.connections]

        levels = watch = nominal = None
        rb = self.rollback
        if rb is not None:
            if rb.tol is None:
                raise CosimError("min step: only used with a rollback tolerance (--rollback-tol)")
            levels = rollback_levels(exp.step, rb.min_step, rb.tol)
            if any(d != 1 for d in decimations):
                raise CosimError("rollback runs every instance at the base step: it cannot be combined "
                                 "with --fmu-step multi-rate steps")
            for n in names:
                if not descriptions[n].coSimulation.canGetAndSetFMUstate:
                    raise CosimError(f"{n}: FMU {system.fmu_path(system.component(n)).name} cannot get and "
                                     "set its state: no rollback")
            watch, nominal = _watch(links, outputs, names, descriptions)
        return ResolvedRun(resolved_system, self.scheme, exp.start, exp.stop, exp.step, n_steps, tuple(decimations),
                           rec_every, order, outputs, inputs, all_columns, columns, links, levels,
                           None if rb is None else float(rb.tol), bool(rb is not None and rb.strict), watch, nominal)


def split_assignment(text: str, what: str, dotted: bool = False, expected: Optional[str] = None) -> Tuple[str, str]:
    """``NAME=VALUE`` text of the option ``what`` -> (name, value text), both stripped.

    ``dotted``: the name must be ``INSTANCE.VAR``. A text without ``=`` (or without the dot) is a
    :class:`CosimError` saying what was expected.
    """
    if "=" not in text or (dotted and "." not in text.split("=", 1)[0]):
        raise CosimError(f"{what} {text}: expected {expected or ('INSTANCE.VAR=VALUE' if dotted else 'INSTANCE=VALUE')}")
    name, value = text.split("=", 1)
    return name.strip(), value.strip()


def select_columns(all_cols: Sequence[str], patterns: Optional[Iterable[str]]) -> List[str]:
    """The columns of ``all_cols`` that ``patterns`` name (comma lists, ``fnmatch`` patterns or
    instance names), in the order first named; all of them for ``None``."""
    if patterns is None:
        return list(all_cols)
    chosen: List[str] = []
    for pat in patterns:
        for p in [x.strip() for x in pat.split(",") if x.strip()]:
            hits = [c for c in all_cols if fnmatch.fnmatchcase(c, p) or c.split(".")[0] == p]
            if not hits:
                raise CosimError(f"--record {p}: matches no output (outputs are INSTANCE.VAR, e.g. {all_cols[0]})")
            chosen += [c for c in hits if c not in chosen]
    return chosen


def _watch(links, outputs, names, descriptions):
    """Outputs of the rollback estimate: the connected outputs (all outputs when nothing is
    connected) and their scales: the declared nominal value, else 1."""
    watch = sorted({(ln.src, ln.src_out) for ln in links}) or [
        (i, o) for i, n in enumerate(names) for o in range(len(outputs[n]))]
    nominal = []
    for i, o in watch:
        name = outputs[names[i]][o]
        v = next(x for x in descriptions[names[i]].modelVariables if x.name == name)
        try:
            nom = abs(float(v.nominal)) if getattr(v, "nominal", None) is not None else 1.0
        except (TypeError, ValueError):
            nom = 1.0
        nominal.append(nom if nom > 0 and math.isfinite(nom) else 1.0)
    return watch, nominal


@dataclass(frozen=True)
class ResolvedRun:
    """Settings checked against a system: everything the run needs, nothing left to check.

    ``system`` has the start values, per-instance steps and experiment applied; ``h`` is the base
    step, ``n_steps`` the number of base steps, ``decimations`` the step of each instance in base
    steps, ``rec_every`` the output interval in base steps, ``order`` the Gauss-Seidel order as
    instance positions (or None), ``outputs`` / ``inputs`` the Real outputs read and the connected
    inputs set per instance, ``all_columns`` every output as ``INSTANCE.VAR``, ``columns`` the
    recorded ones, ``links`` the connections as positions. With rollback: ``rollback_levels``
    (halvings below ``h``), ``rollback_tol``, ``rollback_strict``, and the estimate's ``watch``
    outputs ((instance, output) positions) and their ``nominal`` scales.
    """

    system: System
    scheme: Scheme
    start: float
    stop: float
    h: float
    n_steps: int
    decimations: Tuple[int, ...]
    rec_every: int
    order: Optional[Tuple[int, ...]]
    outputs: Dict[str, List[str]]
    inputs: Dict[str, List[str]]
    all_columns: List[str]
    columns: List[str]
    links: List[Link]
    rollback_levels: Optional[int] = None
    rollback_tol: Optional[float] = None
    rollback_strict: bool = False
    watch: Optional[Sequence[Tuple[int, int]]] = None
    nominal: Optional[Sequence[float]] = None
