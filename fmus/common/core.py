"""The FMI plumbing shared by the three FMUs, for either standard.

Each FMU class derives from :class:`CoSimSlave` (``fmus.common.slave``) and declares its variables
once, with :meth:`SlaveCore.real`, :meth:`SlaveCore.integer` and :meth:`SlaveCore.boolean`: name,
causality, variability, unit, start, range (:class:`Bound`), description and, for outputs, the
inputs with direct feedthrough and the parameters the initial value comes from. Each call makes one
:class:`Var` record; the FMI 2.0 mapping (``fmi2.py``, pythonfmu) and the FMI 3.0 mapping (``fmi3.py``,
pythonfmu3) turn the same records into their standard's variables and model description. Everything
else lives here, the same for both standards:

* units, ``min``/``max`` of every bounded parameter;
* truthful output dependencies and initial-unknown dependencies;
* get/set/serialize FMU state covering hidden internal state (arrays are copied, not referenced);
* input and parameter checks, and the checks of doStep's times (the communication point is the
  FMU's current time, the step ends by the stop time of the experiment), that end in a discarded
  step with a logged message, never a fatal status.

pythonfmu ignores the return value of every callback but ``do_step``, and turns any exception into
a fatal status. So a bad value is logged (status error) when it arrives, and the next ``doStep``
refuses the step (returns False: discard) repeating the message, until the value is corrected.

The evaluation of the outputs and the step run with numpy's floating-point warnings off: the FMU
checks every state and output it computes itself, so a step that would overflow is refused without
a ``RuntimeWarning`` escaping into the importer's Python, and a host loading the FMU into its own
interpreter keeps its own numpy settings (:func:`quiet_runner`).
"""
from __future__ import annotations

import contextvars
import copy
import functools
import keyword
import math
import operator
import sys
import uuid
from dataclasses import dataclass
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from .. import BUILD_GUID

# Units used by the FMUs, as FMI UnitDefinitions: name -> SI base-unit exponents and factor.
UNITS: Dict[str, Dict[str, float]] = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "ft": {"m": 1, "factor": 0.3048},
    "ft/s": {"m": 1, "s": -1, "factor": 0.3048},
    "ft/s2": {"m": 1, "s": -2, "factor": 0.3048},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "1/ft": {"m": -1, "factor": 1 / 0.3048},
    "rad/(ft.s)": {"rad": 1, "m": -1, "s": -1, "factor": 1 / 0.3048},
    "rad/(ft.s2)": {"rad": 1, "m": -1, "s": -2, "factor": 1 / 0.3048},
    "lbf/ft": {"kg": 1, "s": -2, "factor": 4.4482216152605 / 0.3048},
    "lbf": {"kg": 1, "m": 1, "s": -2, "factor": 4.4482216152605},
    "lbf/ft2": {"kg": 1, "m": -1, "s": -2, "factor": 4.4482216152605 / 0.3048 ** 2},
}


def attr_setter(names: Sequence[str]):
    """``f(obj, values)``: ``obj.<names[0]>, obj.<names[1]>, ... = values`` as one generated statement
    (as dataclasses make ``__init__``): a few times cheaper than ``obj.__dict__.update(zip(...))``,
    which also takes the instance's attributes out of CPython's inline storage. ``names`` are
    identifiers; ``values`` has exactly ``len(names)`` items."""
    bad = [n for n in names if not n.isidentifier() or keyword.iskeyword(n)]
    if bad or not names:
        raise ValueError(f"attribute names expected, not {bad or list(names)!r}")
    ns: Dict[str, Any] = {}
    exec(f"def set_attrs(o, v):\n    {', '.join('o.' + n for n in names)}, = v\n", ns)  # noqa: S102
    return ns["set_attrs"]


def attrs_getter(obj: Any, names: Sequence[str]):
    """``f() -> tuple`` of ``obj``'s attributes ``names``: item look-ups in its instance dict where
    each name is an instance attribute the class does not define (about a fifth of ``getattr``'s
    cost on an instance with many attributes), else ``operator.attrgetter``; for two names or more
    called from C without a Python frame (``functools.partial``)."""
    d = getattr(obj, "__dict__", None)
    if not names:
        return tuple
    if d is not None and all(n in d and not hasattr(type(obj), n) for n in names):
        g, arg = operator.itemgetter(*names), d
    else:
        g, arg = operator.attrgetter(*names), obj
    return functools.partial(g, arg) if len(names) > 1 else (lambda: (g(arg),))


def quiet_runner(numpy_major: Optional[int] = None):
    """``run(fn, *args)``: ``fn(*args)`` with numpy's floating-point warnings off, the caller's numpy
    settings untouched. numpy >= 2 keeps them in a context variable: the calls run in a context of
    their own, set once (~0.1 us per call). numpy 1.x keeps them per thread, where that same
    ``seterr`` would switch the host's warnings off for good: there each call saves and restores them
    (``np.errstate``, ~2 us)."""
    major = int(np.__version__.split(".")[0]) if numpy_major is None else numpy_major
    if major >= 2:
        ctx = contextvars.copy_context()
        ctx.run(np.seterr, all="ignore")
        return ctx.run

    def run(fn, *args):
        with np.errstate(all="ignore"):
            return fn(*args)
    return run


@dataclass
class Bound:
    """Admissible range of a parameter: lo/hi may be None; strict bounds exclude the end point."""

    lo: Optional[float] = None
    hi: Optional[float] = None
    lo_strict: bool = False
    hi_strict: bool = False

    def check(self, value: float) -> bool:
        if self.lo is not None and (value < self.lo or (self.lo_strict and value == self.lo)):
            return False
        if self.hi is not None and (value > self.hi or (self.hi_strict and value == self.hi)):
            return False
        return True

    def limits(self, integer: bool = False) -> Tuple[Optional[str], Optional[str]]:
        """``min``/``max`` attributes for the model description (inclusive, as FMI's): a strict bound
        becomes the next representable value inside, e.g. ``> 0`` gives the smallest positive
        normal double, ``> -1`` gives -0.9999999999999999."""
        out = []
        for end, strict, toward in ((self.lo, self.lo_strict, math.inf), (self.hi, self.hi_strict, -math.inf)):
            if end is None:
                out.append(None)
            elif integer:
                out.append(str(int(end) + (0 if not strict else (1 if toward > 0 else -1))))
            else:
                v = float(end)
                if strict:
                    v = sys.float_info.min if (v == 0.0 and toward > 0) else (
                        -sys.float_info.min if v == 0.0 else math.nextafter(v, toward))
                out.append(repr(v))
        return out[0], out[1]

    def text(self) -> str:
        left = "-inf" if self.lo is None else repr(self.lo)
        right = "inf" if self.hi is None else repr(self.hi)
        lb = "(" if (self.lo is None or self.lo_strict) else "["
        rb = ")" if (self.hi is None or self.hi_strict) else "]"
        return f"{lb}{left}, {right}{rb}"


#: Relative tolerance (absolute below 1 s) for times passed by the importer, as the Reference FMUs'
#: ``isClose``: libcosim, for one, passes times computed from integer nanoseconds.
TIME_RTOL = 1e-9
_INF = math.inf


def time_close(a: float, b: float) -> bool:
    return abs(a - b) <= TIME_RTOL * max(1.0, abs(a), abs(b))


POSITIVE = Bound(0.0, None, lo_strict=True)
NONNEGATIVE = Bound(0.0, None)


@dataclass(frozen=True)
class Var:
    """One declared variable, in terms common to FMI 2.0 and 3.0. ``type`` is ``real``, ``integer``
    or ``boolean``; for outputs ``depends_on`` lists the inputs with direct feedthrough and
    ``init_depends_on`` what the initial value is computed from (inputs and parameters)."""

    name: str
    type: str
    causality: str
    variability: str
    initial: Optional[str]
    start: Any
    unit: Optional[str] = None
    description: str = ""
    bound: Optional[Bound] = None
    depends_on: Tuple[str, ...] = ()
    init_depends_on: Tuple[str, ...] = ()



class SlaveCore:
    """The FMU logic common to both standards: declare variables with :meth:`real`,
    :meth:`integer`, :meth:`boolean`.

    Subclasses set ``hidden_state`` (attribute names of internal state saved with the FMU state),
    implement :meth:`check_parameters` (extra cross checks), :meth:`initialize` (start the internal
    states from parameters and inputs; called on every output evaluation before the first doStep),
    :meth:`update_outputs` (outputs from current inputs and states) and
    :meth:`advance` (internal states over one step, inputs held; returns an error text or None).
    ``update_outputs`` may also return the outputs it set as one tuple, in the order of
    ``returned_outputs`` (default: the order of declaration); they are then not read back.

    A standard's mapping supplies ``FMI_VERSION``, ``_ERROR`` (its error status), :meth:`_variable`
    (the pythonfmu variable of a :class:`Var`), ``_base_set_float``/``_base_get_float`` (its
    library's own setter/getter of floats), ``_STEP_CALLBACKS`` and its model description.
    """

    FMI_VERSION = 0
    _ERROR: Any = None
    #: True where the importer's start time does not reach the FMU (pythonfmu3 0.3.4 drops the
    #: arguments of fmi3EnterInitializationMode): the first doStep's communication point is taken as
    #: the start time instead of being checked against it.
    _START_FROM_FIRST_STEP = False
    #: The callbacks the library calls every step, by name: each FMU class holds them in its own dict.
    _STEP_CALLBACKS: Tuple[str, ...] = ()
    hidden_state: Sequence[str] = ()
    #: the order of the outputs in the tuple :meth:`update_outputs` returns, if it returns one
    #: (None: the order of declaration)
    returned_outputs: Optional[Sequence[str]] = None
    description = ""
    author = "hfv-cosim developers"
    version = "0.1.0"
    license = "MIT"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # pythonfmu (and pythonfmu3) call them by PyObject_CallMethod, a new name string each call: a
        # miss in the type's attribute cache, then a search of the classes in order, this one's first
        for name in cls._STEP_CALLBACKS:
            if name not in cls.__dict__:
                setattr(cls, name, getattr(cls, name))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if BUILD_GUID is not None:  # a bundled copy: the guid its unique package name comes from
            self.guid = uuid.UUID(BUILD_GUID)
        self.declared: Dict[str, Var] = {}
        self._units: Dict[str, str] = {}
        self._bounds: Dict[str, Bound] = {}
        self._deps: Dict[str, List[str]] = {}
        self._init_deps: Dict[str, List[str]] = {}
        self._bad_inputs: Dict[str, str] = {}
        self._param_problems: List[str] = []
        self._dirty = True
        self._initialized = False
        self._stepped = False
        self._eval_problem: Optional[str] = None
        self.time = 0.0
        self._stop_time: Optional[float] = None
        self._stop_or_inf = math.inf  # the stop time, inf without one (doStep's fast path)
        self._vr_by_name: Dict[str, int] = {}
        # fast paths (see _plain_real): Real variables with the library's default getter/setter
        self._plain: Dict[int, str] = {}
        self._real_getters: Dict[Tuple[int, ...], Any] = {}
        self._output_items: Dict[Tuple[int, ...], Any] = {}  # getters of batches of outputs from _good
        self._real_setters: Dict[Tuple[int, ...], Any] = {}
        self._cache_key = -1
        self._good: Optional[tuple] = None  # the outputs after the last evaluation, all finite
        cls = type(self)
        # the state a step changes: the hidden state alone, unless a subclass saves more (see _step)
        self._own_state = (cls._get_fmu_state is not SlaveCore._get_fmu_state
                           or cls._set_fmu_state is not SlaveCore._set_fmu_state)
        self._quiet = quiet_runner()  # call a function with numpy's warnings off (module docstring)
        self._hidden_get = attrs_getter(self, tuple(self.hidden_state))  # (again in _structure)

    # ---- declaration -------------------------------------------------------------------------
    def _variable(self, var: Var):
        """The standard's variable object for ``var`` (not yet registered)."""
        raise NotImplementedError

    def _declare(self, spec: Var):
        if not hasattr(self, spec.name):
            setattr(self, spec.name, spec.start)
        var = self._variable(spec)
        plain = spec.type == "real" and var.getter is None and var.setter is None and "." not in var.name
        self.register_variable(var)
        if plain:
            self._plain[var.value_reference] = var.name
        self._vr_by_name[var.name] = var.value_reference
        self.declared[spec.name] = spec
        if spec.unit is not None:
            self._units[spec.name] = spec.unit
        if spec.bound is not None:
            self._bounds[spec.name] = spec.bound
        if spec.causality == "output":
            self._deps[spec.name] = list(spec.depends_on)
            self._init_deps[spec.name] = list(spec.init_depends_on)

    def real(self, name: str, causality: str, start: float = 0.0, unit: Optional[str] = None,
             description: str = "", bound: Optional[Bound] = None,
             depends_on: Optional[Iterable[str]] = None, init_depends_on: Iterable[str] = (),
             variability: Optional[str] = None):
        """Declare a Real. For outputs, ``depends_on`` lists the inputs with direct feedthrough and
        ``init_depends_on`` the parameters the initial value is computed from."""
        if variability is None:
            variability = {"parameter": "fixed", "input": "continuous", "output": "continuous",
                           "local": "continuous"}[causality]
        initial = {"output": "calculated", "local": "calculated", "parameter": "exact"}.get(causality)
        deps = tuple(depends_on or ()) if causality == "output" else ()
        self._declare(Var(name, "real", causality, variability, initial, float(start), unit,
                          f"{description} [{unit}]" if unit and unit != "1" else description, bound,
                          deps, deps + tuple(init_depends_on) if causality == "output" else ()))

    def integer(self, name: str, start: int, description: str = "", bound: Optional[Bound] = None):
        self._declare(Var(name, "integer", "parameter", "fixed", "exact", int(start), None, description, bound))

    def boolean(self, name: str, start: bool, description: str = ""):
        self._declare(Var(name, "boolean", "parameter", "fixed", "exact", bool(start), None, description, None))

    # ---- hooks for subclasses ----------------------------------------------------------------
    def check_parameters(self) -> List[str]:
        """Cross checks beyond the per-variable bounds; return messages naming the variables."""
        return []

    def initialize(self) -> None:
        """Start internal states from parameters and the inputs seen at initialization."""

    def update_outputs(self) -> Optional[tuple]:
        """Compute outputs from the current inputs and internal states: set them, and return None
        or the same values as a tuple (see ``returned_outputs``)."""

    def advance(self, t: float, h: float) -> Optional[str]:
        """Advance internal states from t to t + h with inputs held. Return None or an error text."""
        return None

    # ---- FMI callbacks ---------------------------------------------------------------------
    def _names(self, causality: str) -> List[str]:
        return [v.name for v in self.declared.values() if v.causality == causality]

    def _validate_parameters(self) -> List[str]:
        problems = []
        for name in self._names("parameter"):
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                problems.append(f"parameter {name} = {value}: expected a finite value")
                continue
            b = self._bounds.get(name)
            if b is not None and not b.check(value):
                problems.append(f"parameter {name} = {value}: expected a value in {b.text()}")
        if not problems:
            problems += self.check_parameters()
        return problems

    def exit_initialization_mode(self):
        self._param_problems = self._validate_parameters()
        for p in self._param_problems:
            self.log(p, status=self._ERROR)
        self._initialized = True
        self._dirty = True
        self._quiet(self._refresh)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = float(start_time)
        self._stop_time = None if stop_time is None else float(stop_time)
        self._stop_or_inf = math.inf if stop_time is None else self._stop_time

    def _set_floats(self, vrs, values):
        put = self._real_setters.get(tuple(vrs))
        if put is None:
            put = self._real_setter(tuple(vrs))
        if put and not self._bad_inputs:
            total = sum(values)
            if total - total == 0.0:  # every value finite: what the loop below does, at once
                put(self, values)
                self._dirty = True
                return
        plain = self._plain
        bad = self._bad_inputs
        for vr, value in zip(vrs, values):
            name = plain.get(vr)
            if name is not None and math.isfinite(value):
                # fast path, same effect as below: a finite value for a plain Real
                if bad:
                    bad.pop(name, None)
                setattr(self, name, value)
                continue
            var = self.vars[vr]
            if not math.isfinite(value):
                msg = f"{var.causality.name} {var.name} = {value}: expected a finite value"
                self._bad_inputs[var.name] = msg
                self.log(msg, status=self._ERROR)
                continue
            self._bad_inputs.pop(var.name, None)
            self._base_set_float([vr], [value])
        self._dirty = True

    def _real_setter(self, key: Tuple[int, ...]):
        """The setter (:func:`attr_setter`) of a batch of plain Real value references, or False (the
        loop of :meth:`_set_floats`): each must be a plain instance attribute, not a class attribute,
        named by an identifier, and named once."""
        plain, cls = self._plain, type(self)
        ok = key and all(vr in plain and not hasattr(cls, plain[vr]) for vr in key)
        names = tuple(plain[vr] for vr in key) if ok else ()
        put = False
        if ok and len(set(names)) == len(names):
            try:
                put = attr_setter(names)
            except ValueError:  # a name that is not an identifier: the loop
                pass
        if len(self._real_setters) < 256:
            self._real_setters[key] = put
        return put

    def _refresh(self):
        """Bring the outputs up to date with the inputs.

        Until the first doStep the internal states are (re)started from the parameters and the
        inputs seen so far (``initialize``), so the result is the same whether or not the importer
        exchanges values during initialization mode.
        """
        if not self._dirty or self._bad_inputs:
            return
        if not self._stepped:
            if not self._initialized and self._validate_parameters():
                return
            if self._param_problems:
                return
            self.initialize()
            self._structure()  # built before the first step, kept after it
        if self._good is None:  # the outputs kept if the evaluation fails: the start values
            self._good = self._outputs_get()
        try:
            now = self.update_outputs()
        except (ArithmeticError, ValueError) as e:
            self._eval_problem = f"outputs cannot be evaluated at t = {self.time} s: {e}"
            self.log(self._eval_problem, status=self._ERROR)
            return
        if now is None:
            now = self._outputs_get()
        total = sum(now)
        if total - total != 0.0:  # an output is inf or nan: it does not leave the FMU
            bad, value = next((n, v) for n, v in zip(self._outputs, now) if not math.isfinite(v))
            self._eval_problem = (f"output {bad} would be {value} at t = {self.time} s with the "
                                  "current inputs: the last finite outputs are kept and doStep is refused")
            for name, value in zip(self._outputs, self._good):
                setattr(self, name, value)
            self.log(self._eval_problem, status=self._ERROR)
            return
        self._good = now
        self._eval_problem = None
        self._dirty = False

    def _get_floats(self, vrs):
        if self._dirty:
            self._quiet(self._refresh)
        key = tuple(vrs)
        item = self._output_items.get(key)
        if item is not None and not self._dirty:
            # outputs up to date: the values the evaluation just checked (self._good), numbers the
            # library reads as C doubles (PyFloat_AsDouble) with or without a float() here
            return list(item(self._good))
        getter = self._real_getters.get(key)
        if getter is None:
            getter = self._real_getter(key)
        if getter is False:
            return self._base_get_float(vrs)
        attr, one = getter
        v = attr(self)
        return [float(v)] if one else list(map(float, v))

    def _real_getter(self, key: Tuple[int, ...]):
        """For a batch of plain Real value references: (attrgetter of the attributes, one value), and
        where all are outputs their getter from the tuple of outputs in ``_output_items``. False: use
        the library's loop, which also raises for unknown or non-Real references."""
        plain = self._plain
        if not key or any(vr not in plain for vr in key):
            getter = False
        else:
            names = [plain[vr] for vr in key]
            self._structure()
            pos = {n: k for k, n in enumerate(self._outputs)}
            if all(n in pos for n in names) and len(self._output_items) < 256:
                if names == list(self._outputs):
                    item = tuple  # every output in order: the tuple itself
                elif len(names) == 1:
                    item = operator.itemgetter(slice(pos[names[0]], pos[names[0]] + 1))  # a 1-tuple
                else:
                    item = operator.itemgetter(*(pos[n] for n in names))
                self._output_items[key] = item
            getter = (operator.attrgetter(*names), len(key) == 1)
        if len(self._real_getters) < 256:
            self._real_getters[key] = getter
        return getter

    def _structure(self):
        """Cached output names (in the order of ``returned_outputs``) and one getter for them (the
        variables are all declared in __init__)."""
        if self._cache_key != len(self.vars):
            outputs = self._names("output")
            if self.returned_outputs is not None:
                if sorted(self.returned_outputs) != sorted(outputs):
                    raise ValueError(f"{type(self).__name__}.returned_outputs {list(self.returned_outputs)} "
                                     f"must name each output once: {outputs}")
                outputs = list(self.returned_outputs)
            self._outputs = outputs
            self._outputs_get = attrs_getter(self, outputs)
            self._hidden_get = attrs_getter(self, tuple(self.hidden_state))
            self._cache_key = len(self.vars)

    def _refuse(self, msg: str) -> bool:
        self.log(msg, status=self._ERROR)
        return False

    def do_step(self, current_time: float, step_size: float) -> bool:
        # the fast path: the importer's time within TIME_RTOL of the FMU's (a time computed as
        # start + n h differs from the FMU's t + h in the last bits at most steps; the FMU's time is
        # finite, so is the importer's then), a finite step > 0 that ends by the stop time, no
        # parameter or input refused. Anything else: the checks one by one, with messages
        d = current_time - self.time
        if not (-TIME_RTOL <= d <= TIME_RTOL and 0.0 < step_size < _INF and current_time + step_size <= self._stop_or_inf
                and not self._param_problems and not self._bad_inputs):
            refused = self._check_step(current_time, step_size)
            if refused is not None:
                return refused
        return self._quiet(self._step, current_time, step_size)

    def _step(self, current_time: float, step_size: float) -> bool:
        """The step after its checks (in the instance's context, see the module docstring)."""
        if self._dirty:
            self._refresh()
        if self._eval_problem:
            return self._refuse(self._eval_problem)
        # What a step changes: the hidden state and the flags (a subclass with an FMU state of its own:
        # that state). advance changes nothing else (inputs and parameters are held; outputs are
        # evaluated from them and the states) and replaces a hidden array rather than writing into
        # it, so references are kept, not copies. A refused step restores them (_step_restore).
        saved = (self._get_fmu_state() if self._own_state
                 else (self._hidden_get(), self._dirty, self._stepped))
        err = self.advance(current_time, step_size)
        if err is None:
            self._stepped = True
            self._dirty = True  # outputs are evaluated when next read (or by the default step_check)
            err = self.step_check()
        if err is not None:
            self._step_restore(saved)
            return self._refuse(f"step from t = {current_time} s with h = {step_size} s refused: {err}")
        self.time = current_time + step_size
        return True

    def _check_step(self, current_time: float, step_size: float) -> Optional[bool]:
        """False (refused, with the message logged) or None (the step may go on)."""
        if self._param_problems:
            return self._refuse("; ".join(self._param_problems))
        if self._bad_inputs:
            return self._refuse("; ".join(self._bad_inputs.values()))
        if not (math.isfinite(step_size) and step_size > 0.0):
            return self._refuse(f"communication step size = {step_size}: expected a finite value > 0")
        if not math.isfinite(current_time):
            return self._refuse(f"currentCommunicationPoint = {current_time}: expected a finite value")
        if self._START_FROM_FIRST_STEP and not self._stepped:
            self.time = current_time
        if not time_close(current_time, self.time):
            return self._refuse(f"currentCommunicationPoint = {current_time!r} s: expected the FMU's current "
                                f"time {self.time!r} s")
        end = current_time + step_size
        if self._stop_time is not None and end > self._stop_time and not time_close(end, self._stop_time):
            return self._refuse(f"step from t = {current_time!r} s with h = {step_size!r} s ends at {end!r} s, "
                                f"after the stop time {self._stop_time!r} s given in setupExperiment")
        return None

    def step_check(self) -> Optional[str]:
        """After a step: an error text when the new states or outputs are not acceptable (the step is
        then refused and undone), else None. The default evaluates every output with the inputs
        held and checks each is finite; a subclass checks its states and the outputs that depend on
        them only, cheaper, and leaves the rest to the next evaluation (see :meth:`_refresh`)."""
        self._refresh()
        if not self._dirty:  # evaluated, every output finite
            return None
        return self._eval_problem or self._nonfinite_output()

    def _nonfinite_output(self) -> Optional[str]:
        self._structure()
        total = sum(self._outputs_get())
        if total - total == 0.0:  # every output finite (an inf or nan makes the sum inf or nan)
            return None
        for name in self._outputs:
            value = getattr(self, name)
            if not math.isfinite(value):
                return f"output {name} became {value}"
        return None

    # ---- restore after a refused step ----------------------------------------------------------
    def _step_restore(self, saved):
        """Undo a step from what :meth:`_step` saved before it."""
        if isinstance(saved, dict):
            self._set_fmu_state(saved)
            return
        hidden, _, self._stepped = saved
        for a, value in zip(self.hidden_state, hidden):
            setattr(self, a, value)
        self._dirty = True  # outputs are recomputed from the restored inputs and states
        self._state_restored()

    def _state_restored(self) -> None:
        """Hook called after every restore (setFMUstate and a refused step): drop caches derived
        from the restored variables. Override this rather than ``_set_fmu_state``, which would
        make every step take the full state snapshot."""

    # ---- FMU state ---------------------------------------------------------------------------
    def _get_fmu_state(self) -> Dict[str, Any]:
        state: Dict[str, Any] = {v.name: v.getter() for v in self.vars.values()}
        hidden = {}
        for a in tuple(self.hidden_state) + ("time", "_dirty", "_initialized", "_stepped"):
            value = getattr(self, a)
            hidden[a] = value.tolist() if isinstance(value, np.ndarray) else copy.deepcopy(value)
        state["__hidden__"] = hidden
        state["__arrays__"] = [a for a in self.hidden_state if isinstance(getattr(self, a), np.ndarray)]
        state["__bad_inputs__"] = dict(self._bad_inputs)
        state["__param_problems__"] = list(self._param_problems)
        return state

    def _set_fmu_state(self, state: Dict[str, Any]):
        by_name = {v.name: v for v in self.vars.values()}
        for name, value in state.items():
            v = by_name.get(name)
            if v is not None and v.setter is not None:
                v.setter(value)
        arrays = set(state.get("__arrays__", ()))
        for a, value in state.get("__hidden__", {}).items():
            setattr(self, a, np.array(value, dtype=float) if a in arrays else copy.deepcopy(value))
        self._bad_inputs = dict(state.get("__bad_inputs__", {}))
        self._param_problems = list(state.get("__param_problems__", []))
        self._good = None  # the restored outputs are the last finite ones
        self._dirty = True  # outputs are recomputed from the restored inputs and states
        self._structure()  # a state taken after the first step: the evaluation needs it built
        self._state_restored()
