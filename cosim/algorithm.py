"""Stepping algorithm: the step schedule and the transfer of connected values.

The algorithm knows slaves only through a small interface (:class:`Slave`): batched ``get`` and
``set`` of Real outputs/inputs by position, ``do_step``, and the declared output dependencies. It
works the same on FMUs (cosim.execution) and on plain-Python mock slaves (the tests).

Time is the integer base-step counter ``n``; the time of point ``n`` is ``start + n*h``. A slave
with decimation ``d`` steps at the points where ``n % d == 0`` by ``d*h`` (the last step of a run
is cut at the stop point). Its inputs are set and its outputs read only at its own points, so
every slave sees a zero-order hold of the others sampled at its own rate (libcosim's decimation).

Schemes, at each communication point ``n`` of the slaves active at ``n``:

* ``jacobi``: read every output, then set every input, then all step from the same time. An
  output with direct feedthrough is read before its inputs were updated: one extra step of delay
  on every link through it.
* ``gauss-seidel``: in a stated order, each slave gets its inputs from the latest values (those
  its predecessors just computed), steps, and its outputs are read.
* ``dependency`` (default): values move in the order of the declared output dependencies. An
  output with direct feedthrough is read only after the inputs it depends on were set; outputs
  without feedthrough first. A sampled controller acts on the current measurement with no extra
  delay. A cycle of feedthrough (a real algebraic loop) is refused at setup.
"""
from __future__ import annotations

import ctypes
import math
import operator
from dataclasses import dataclass
from enum import Enum
from typing import Dict, List, NamedTuple, Optional, Protocol, Sequence, Tuple

import numpy as np

from cosim.errors import CosimError


class Scheme(str, Enum):
    JACOBI = "jacobi"
    GAUSS_SEIDEL = "gauss-seidel"
    DEPENDENCY = "dependency"


class Slave(Protocol):
    """What the algorithm needs of a simulator.

    ``output_names`` are the Real outputs the master reads (all of them), ``input_names`` the
    connected Real inputs it sets; ``deps[o]`` lists the input positions output ``o`` depends on
    directly (``None``: all inputs, the FMI default when no dependencies are declared).
    """

    name: str
    output_names: Sequence[str]
    input_names: Sequence[str]
    deps: Sequence[Optional[Sequence[int]]]

    def get(self, idx: Tuple[int, ...]) -> Sequence[float]: ...

    def set(self, idx: Tuple[int, ...], values: Sequence[float]) -> None: ...

    def do_step(self, t: float, h: float) -> None: ...


class Link(NamedTuple):
    """Output ``src_out`` of slave ``src`` drives input ``dst_in`` of slave ``dst`` (positions)."""

    src: int
    src_out: int
    dst: int
    dst_in: int


@dataclass(frozen=True)
class Op:
    kind: str  # "get" or "set"
    slave: int
    idx: Tuple[int, ...]
    sources: Tuple[Tuple[int, int], ...] = ()  # for "set": (src slave, src output) per input


def decimation(base: float, steps: Dict[str, float], names: Sequence[str]) -> List[int]:
    """Integer decimation factor of each slave.

    Parameters
    ----------
    base : float
        Base step [s] (finite, > 0).
    steps : dict of str to float
        Step of some slaves [s], each a whole multiple of ``base``.
    names : sequence of str
        All slave names, in order.

    Returns
    -------
    list of int
        ``steps[name] / base`` for each name (1 where no step is given).

    Raises
    ------
    CosimError
        A step that is not finite and > 0, not a whole multiple of ``base``, or given for a name
        not in ``names``.
    """
    if not (math.isfinite(base) and base > 0.0):
        raise CosimError(f"base step {base!r} s: expected a finite value > 0")
    out = []
    for name in names:
        h = steps.get(name)
        if h is None:
            out.append(1)
            continue
        if not (math.isfinite(h) and h > 0.0):
            raise CosimError(f"step of {name} = {h!r} s: expected a finite value > 0")
        d = round(h / base)
        if d < 1 or abs(d * base - h) > 1e-9 * h:
            raise CosimError(f"step of {name} = {h!r} s is not a whole multiple of the base step {base!r} s")
        out.append(d)
    unknown = set(steps) - set(names)
    if unknown:
        raise CosimError(f"step given for unknown instance {', '.join(repr(u) for u in sorted(unknown))} "
                         f"(the system has {', '.join(names)})")
    return out


def count_steps(start: float, stop: float, h: float, what: str = "stop time") -> int:
    """Number of base steps from ``start`` to ``stop``.

    Parameters
    ----------
    start, stop : float
        Times [s], finite, ``stop > start``.
    h : float
        Base step [s].
    what : str
        How ``stop`` is named in the error.

    Returns
    -------
    int
        ``(stop - start) / h``, which must be a whole number (to 1e-9 relative).
    """
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise CosimError(f"start time {start!r} s and {what} {stop!r} s must be finite")
    if stop <= start:
        raise CosimError(f"{what} {stop!r} s is not after the start time {start!r} s")
    n = round((stop - start) / h)
    if n < 1 or abs(n * h - (stop - start)) > 1e-9 * max(abs(stop - start), h):
        raise CosimError(f"{what} {stop!r} s: the span from the start time {start!r} s is not a whole "
                         f"number of base steps of {h!r} s")
    return n


class Algorithm:
    """Fixed-step master algorithm over ``slaves`` coupled by ``links``.

    ``flat`` holds the last values read from every output (slave by slave, in output order);
    ``values[i]`` is the view of slave ``i``'s outputs in it, starting at ``offsets[i]``.
    ``order`` (Gauss-Seidel) is a permutation of the slave positions (the run settings check it).
    """

    def __init__(self, slaves: Sequence[Slave], links: Sequence[Link], decimations: Sequence[int],
                 scheme: Scheme | str = Scheme.DEPENDENCY, order: Optional[Sequence[int]] = None):
        self.slaves = list(slaves)
        self.links = list(links)
        self.dec = [int(d) for d in decimations]
        self.scheme = Scheme(scheme)
        m = len(self.slaves)
        self.order = list(order) if order is not None else list(range(m))
        # one flat array of every output; values[i] is the view of slave i's outputs in it
        sizes = [len(s.output_names) for s in self.slaves]
        self.offsets = [sum(sizes[:i]) for i in range(m)]
        self.flat = np.zeros(sum(sizes))
        self.values = [self.flat[o:o + k] for o, k in zip(self.offsets, sizes)]
        self._flat_view = memoryview(self.flat)  # flat's values one by one, as Python floats
        # connected inputs of each slave: input position -> (src slave, src output)
        self.sources: List[Dict[int, Tuple[int, int]]] = [dict() for _ in self.slaves]
        for ln in self.links:
            self.sources[ln.dst][ln.dst_in] = (ln.src, ln.src_out)
        self._all_in = [tuple(sorted(self.sources[i])) for i in range(m)]
        self._all_out = [tuple(range(len(s.output_names))) for s in self.slaves]
        self._plans: Dict[Tuple[bool, ...], List[Op]] = {}
        self._compiled: Dict[int, tuple] = {}  # id(plan) -> (plan, callables, n_get, n_set)
        self._gs_ops: Dict[int, tuple] = {}  # slave -> (set callable or None, get callable or None)
        self._every = tuple(True for _ in self.slaves)
        self._uniform = all(d == 1 for d in self.dec)
        self._do_steps: Optional[tuple] = None  # every slave's do_step, bound when first stepped
        self._uniform_exchange = None  # the compiled exchange of every slave (see step_exchange) or False
        self._program = None  # the uniform base step as one program of calls from C, or False
        self._calls = {"get": 0, "set": 0, "step": 0}
        self._program_runs = 0  # base steps made by the program not yet added to calls
        if self.scheme is Scheme.DEPENDENCY:
            self.plan(tuple(True for _ in self.slaves))  # refuse an algebraic loop before running

    @property
    def calls(self) -> Dict[str, int]:
        """FMI calls made so far: ``{"get": n, "set": n, "step": n}``."""
        k = self._program_runs
        if k:  # each run: the program's doSteps, then the exchange's gets and sets
            c, u = self._calls, self._uniform_exchange
            c["step"] += k * self._program[2]
            c["get"] += k * u[2]
            c["set"] += k * u[3]
            self._program_runs = 0
        return self._calls

    # ---- schedule ------------------------------------------------------------------------------
    def active(self, n: int) -> Tuple[bool, ...]:
        if self._uniform:
            return self._every
        return tuple(n % d == 0 for d in self.dec)

    def step_size(self, i: int, n: int, n_total: int, h: float) -> float:
        return min(self.dec[i], n_total - n) * h

    # ---- plans ---------------------------------------------------------------------------------
    def plan(self, active: Tuple[bool, ...]) -> List[Op]:
        """The list of batched get/set operations of one exchange for the active slaves."""
        p = self._plans.get(active)
        if p is None:
            p = self._jacobi_plan(active) if self.scheme is Scheme.JACOBI else self._dependency_plan(active)
            self._plans[active] = p
        return p

    def _set_op(self, i: int, idx) -> Op:
        idx = tuple(sorted(idx))
        return Op("set", i, idx, tuple(self.sources[i][k] for k in idx))

    def _jacobi_plan(self, active) -> List[Op]:
        act = [i for i in range(len(self.slaves)) if active[i]]
        ops = [Op("get", i, self._all_out[i]) for i in act if self._all_out[i]]
        ops += [self._set_op(i, self._all_in[i]) for i in act if self._all_in[i]]
        return ops

    def _deps(self, i: int, o: int) -> Tuple[int, ...]:
        d = self.slaves[i].deps[o]
        connected = self.sources[i]
        if d is None:
            return tuple(connected)
        return tuple(k for k in d if k in connected)

    def _dependency_plan(self, active) -> List[Op]:
        act = [i for i in self.order if active[i]]
        pend_out = {i: set(self._all_out[i]) for i in act}
        pend_in = {i: set(self._all_in[i]) for i in act}
        read = set()
        ops: List[Op] = []

        def available(src):
            s, o = src
            return (not active[s]) or (s, o) in read

        while any(pend_out.values()) or any(pend_in.values()):
            progress = False
            for i in act:
                ks = [k for k in pend_in[i] if available(self.sources[i][k])]
                if ks:
                    ops.append(self._set_op(i, ks))
                    pend_in[i] -= set(ks)
                    progress = True
            wanted = {self.sources[i][k] for i in act for k in pend_in[i]}
            deferred = []
            for i in act:
                ready = [o for o in pend_out[i] if not (set(self._deps(i, o)) & pend_in[i])]
                if not ready:
                    continue
                if len(ready) == len(pend_out[i]) or any((i, o) in wanted for o in ready):
                    ops.append(Op("get", i, tuple(sorted(ready))))
                    pend_out[i] -= set(ready)
                    read.update((i, o) for o in ready)
                    progress = True
                else:
                    deferred.append((i, ready))
            if not progress and deferred:
                for i, ready in deferred:
                    ops.append(Op("get", i, tuple(sorted(ready))))
                    pend_out[i] -= set(ready)
                    read.update((i, o) for o in ready)
                progress = True
            if not progress:
                stuck = [f"{self.slaves[i].name}.{self.slaves[i].input_names[k]}"
                         for i in act for k in sorted(pend_in[i])]
                raise CosimError("algebraic loop through direct feedthrough: the inputs "
                                 f"{', '.join(stuck)} depend on each other; use --scheme jacobi or gauss-seidel")
        return ops

    # ---- running -------------------------------------------------------------------------------
    def _nonfinite(self, i: int, idx: Tuple[int, ...], t: float) -> None:
        """Raise for the first non-finite value among outputs ``idx`` of slave ``i`` (if any)."""
        arr = self.values[i]
        bad = [k for k in idx if not math.isfinite(arr[k])]
        if bad:
            name = self.slaves[i].output_names[bad[0]]
            raise CosimError(f"non-finite value {self.slaves[i].name}.{name} = {arr[bad[0]]} at t = {t:.10g} s",
                             instance=self.slaves[i].name, time=t, status="non-finite output")

    def _compile_get(self, i: int, idx: Tuple[int, ...]):
        """A callable ``f(t)`` reading outputs ``idx`` of slave ``i`` into ``values[i]`` and checking
        that they are finite. A slave with ``bind_get`` (an FMU) reads straight into the values
        array when ``idx`` is a contiguous range, else into its own buffer that is scattered."""
        arr = self.values[i]
        slave = self.slaves[i]
        nonfinite = self._nonfinite
        lo, n = (idx[0], len(idx)) if idx else (0, 0)
        contiguous = idx == tuple(range(lo, lo + n))
        bind = getattr(slave, "bind_get", None)
        checked = getattr(slave, "bind_get_checked", None)
        into = getattr(slave, "bind_get_into", None)
        bad = None
        if checked is not None and contiguous:
            bad = checked(idx, arr[lo:lo + n])
        elif into is not None and n:
            bad = into(idx, self.flat, [self.offsets[i] + k for k in idx])
        if bad is not None:  # read (scattered) and checked in one call (an FMU adapter with its calls from C)
            def get(t):
                if bad():
                    nonfinite(i, idx, t)
            # for a program's call of this get (see _compile_program, _program_failed)
            get.op, get.error = getattr(bad, "op", None), getattr(bad, "error", None)
            get.nonfinite = lambda t: nonfinite(i, idx, t)
            return get
        if bind is not None:
            # the check: the sum of the values read (inf or nan if one is, or on overflow), over a
            # memoryview of their memory (cheaper than a numpy reduction for a few values)
            if contiguous:
                mem = memoryview(arr[lo:lo + n])
                read = bind(idx, arr[lo:lo + n])

                def get(t):
                    read()
                    x = sum(mem)
                    if x - x != 0.0:
                        nonfinite(i, idx, t)
            else:
                buf = np.zeros(n)
                mem = memoryview(buf)
                read = bind(idx, buf)
                where = np.array(idx, dtype=np.intp)

                def get(t):
                    read()
                    arr[where] = buf
                    x = sum(mem)
                    if x - x != 0.0:
                        nonfinite(i, idx, t)
            return get
        full = len(idx) == len(arr)
        where = list(idx)

        def get(t):
            vals = slave.get(idx)
            if full:
                arr[:] = vals
            else:
                arr[where] = vals
            s = float(np.sum(arr))
            if s - s != 0.0:
                nonfinite(i, idx, t)
        return get

    def _compile_set(self, op: Op):
        """A callable ``f(t)`` setting the inputs of ``op`` from the values read."""
        slave = self.slaves[op.slave]
        bind = getattr(slave, "bind_set", None)
        src = [self.offsets[s] + o for s, o in op.sources]
        gather = getattr(slave, "bind_set_from", None)
        write = gather(op.idx, self.flat, src) if gather is not None else None
        if write is not None:  # gathered and set in one call (an FMU adapter with its calls from C)
            return write
        if bind is not None:
            write, buf = bind(op.idx)
            # element copies through a memoryview and ctypes, cheaper than numpy's gather for a few
            # values (each a Python float in between: exact)
            flat = self._flat_view
            if len(src) == 1:
                one, k = memoryview(buf), src[0]

                def put(t=None):
                    one[0] = flat[k]
                    write()
            else:
                dst, gather = (ctypes.c_double * len(src)).from_buffer(buf), operator.itemgetter(*src)

                def put(t=None):
                    dst[:] = gather(flat)
                    write()
            return put
        v, idx, sources = self.values, op.idx, op.sources
        return lambda t=None: slave.set(idx, [v[s][o] for s, o in sources])

    def _compiled_plan(self, ops: Sequence[Op]) -> tuple:
        c = self._compiled.get(id(ops))
        if c is None or c[0] is not ops:
            fns = []
            for op in ops:
                fns.append(self._compile_get(op.slave, op.idx) if op.kind == "get" else self._compile_set(op))
            c = (ops, tuple(fns), sum(op.kind == "get" for op in ops), sum(op.kind != "get" for op in ops))
            self._compiled[id(ops)] = c
        return c

    def run_plan(self, ops: Sequence[Op], t: float) -> None:
        self._run(self._compiled_plan(ops), t)

    def _run(self, compiled: tuple, t: float) -> None:
        _, fns, n_get, n_set = compiled
        for f in fns:
            f(t)
        calls = self.calls
        calls["get"] += n_get
        calls["set"] += n_set

    def initialize(self, t: float, tol: float = 1e-12, max_sweeps: int = 100) -> int:
        """Exchange values (in initialization mode) until the connected values are consistent.

        Sweeps in dependency order (Jacobi sweeps where a loop of feedthrough forbids an order)
        until no output read changes by more than ``tol`` (relative); returns the number of sweeps.
        """
        everyone = tuple(True for _ in self.slaves)
        try:
            ops = self._dependency_plan(everyone)
        except CosimError:
            ops = self._jacobi_plan(everyone)
        prev = None
        for sweep in range(1, max_sweeps + 1):
            self.run_plan(ops, t)
            cur = np.concatenate(self.values) if self.values else np.zeros(0)
            if prev is not None and np.all(np.abs(cur - prev) <= tol * (1.0 + np.abs(cur))):
                return sweep
            prev = cur
        worst = int(np.argmax(np.abs(cur - prev)))
        names = [f"{s.name}.{o}" for s in self.slaves for o in s.output_names]
        raise CosimError(f"initialization did not converge in {max_sweeps} sweeps: {names[worst]} still changes")

    def exchange(self, n: int, t: float, final: bool = False) -> None:
        """Transfer values at communication point ``n`` (Jacobi and dependency schemes).

        At the ``final`` point every slave has reached the stop time (its last step was cut
        there), so every slave takes part.
        """
        if self.scheme is not Scheme.GAUSS_SEIDEL:
            act = self._every if final else self.active(n)
            self.run_plan(self.plan(act), t)

    def step(self, n: int, n_total: int, start: float, h: float) -> None:
        """Step the slaves active at point ``n`` from ``start + n*h``."""
        t = start + n * h
        active = self.active(n)
        calls = self.calls
        if self.scheme is Scheme.GAUSS_SEIDEL:
            for i in self.order:
                if not active[i]:
                    continue
                put, get = self._gs(i)
                if put is not None:
                    put()
                    calls["set"] += 1
                hi = self.step_size(i, n, n_total, h)
                self.slaves[i].do_step(t, hi)
                calls["step"] += 1
                if get is not None:
                    get(start + (n + min(self.dec[i], n_total - n)) * h)
                    calls["get"] += 1
            return
        if self._uniform and n < n_total:  # every slave steps by h (min(1, n_total - n) == 1)
            self._step_every(t, h)
            return
        dec = self.dec
        for i, s in enumerate(self.slaves):
            if active[i]:
                s.do_step(t, min(dec[i], n_total - n) * h)
                calls["step"] += 1

    def _step_every(self, t: float, h: float) -> None:
        steps = self._do_steps
        if steps is None:
            steps = self._do_steps = tuple(s.do_step for s in self.slaves)
        for step in steps:
            step(t, h)
        self.calls["step"] += len(steps)

    def step_exchange(self, n: int, n_total: int, start: float, h: float) -> None:
        """:meth:`step` from point ``n``, then :meth:`exchange` at ``n + 1``. With every slave at
        the base step and a Jacobi or dependency exchange every base step is the same: each slave
        steps by h, then the one exchange of all slaves (compiled once), without the dispatch; as
        one program of calls from C where the FMUs allow it (then first below)."""
        prog = self._program
        if prog and n < n_total:
            t = start + n * h
            failed = prog[0](t, h)
            if failed is not None:
                self._program_failed(prog, failed, t, h, start + (n + 1) * h)
            t_end = t + h
            for s in prog[1]:
                s.time = t_end
            self._program_runs += 1
            return
        n1 = n + 1
        u = self._uniform_exchange
        if u is None:
            u = self._uniform_exchange = (self._compiled_plan(self.plan(self._every))
                                          if self._uniform and self.scheme is not Scheme.GAUSS_SEIDEL else False)
        if u and n1 <= n_total:
            if prog is None:
                prog = self._program = self._compile_program(u)
                if prog:
                    self.step_exchange(n, n_total, start, h)
                    return
            self._step_every(start + n * h, h)
            self._run(u, start + n1 * h)
            return
        self.step(n, n_total, start, h)
        self.exchange(n1, start + n1 * h, n1 == n_total)

    def _compile_program(self, compiled: tuple):
        """A uniform base step (every slave's step, then the exchange ``compiled``) as one program of
        calls made from C (:meth:`cosim.fmu.FmuSlave.program`): ``(run, slaves, n_steps, calls)``,
        or False where a slave or a call of the exchange is not an FMI call from C (a call with an
        ``op`` has its ``error(status)``, a get also ``nonfinite(t)``)."""
        make = getattr(self.slaves[0], "program", None) if self.slaves else None
        steps = [s.step_op() if hasattr(s, "step_op") else None for s in self.slaves]
        ops = [getattr(f, "op", None) for f in compiled[1]]
        if make is None or any(o is None for o in steps + ops):
            return False
        run = make(steps + ops)
        if run is None:
            return False
        return run, tuple(self.slaves), len(steps), steps + list(compiled[1])

    def _program_failed(self, prog: tuple, failed: Tuple[int, int], t: float, h: float, t1: float) -> None:
        """Raise the error of call ``k`` of a program, as the same call made from Python raises it.
        The slaves stepped before it are at ``t + h``."""
        k, st = failed
        _, slaves, n_steps, calls = prog
        if k < n_steps:
            for s in slaves[:k]:
                s.time = t + h
            raise slaves[k].step_error(st, t, h)
        for s in slaves:
            s.time = t + h
        if st < 0:  # a get read a value that is not finite: named as the get names it
            calls[k].nonfinite(t1)
        raise calls[k].error(st)

    def _gs(self, i: int) -> tuple:
        """Gauss-Seidel: the compiled set of all inputs and get of all outputs of slave ``i``."""
        c = self._gs_ops.get(i)
        if c is None:
            c = (self._compile_set(self._set_op(i, self._all_in[i])) if self._all_in[i] else None,
                 self._compile_get(i, self._all_out[i]) if self._all_out[i] else None)
            self._gs_ops[i] = c
        return c


# ---- steppers: how a run gets from one base point to the next ----------------------------------
class Stepper(Protocol):
    """Advances a run by one base step: from point ``n`` (its exchange done) to point ``n + 1``,
    ending with the exchange there, so the values at ``n + 1`` are ready to record."""

    def base_step(self, n: int) -> None: ...

    def stats(self) -> Dict[str, object]: ...


class FixedStep:
    """The plain fixed-step stepper: the algorithm's step from ``n``, then its exchange at ``n + 1``."""

    def __init__(self, algo: Algorithm, start: float, h: float, n_total: int):
        self.algo, self.start, self.h, self.n_total = algo, start, h, n_total

    def base_step(self, n: int) -> None:
        self.algo.step_exchange(n, self.n_total, self.start, self.h)

    def stats(self) -> Dict[str, object]:
        return {}


# ---- rollback: step-doubling error estimate with FMU-state rollback ----------------------------
def rollback_levels(h: float, min_step: Optional[float], tol: float) -> int:
    """Number ``k`` of halvings allowed below the base step ``h`` (``min_step = h / 2**k``, k >= 1).

    Parameters
    ----------
    h : float
        Base step [s].
    min_step : float or None
        Smallest step [s]; None gives the default ``h / 16``.
    tol : float
        The rollback tolerance (checked here: finite, > 0).

    Returns
    -------
    int

    Raises
    ------
    CosimError
        A bad tolerance, or a minimum step that is not ``h`` divided by a power of two (2 to 2^30).
    """
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0.0):
        raise CosimError(f"rollback tolerance {tol!r}: expected a finite value > 0")
    if min_step is None:
        return DEFAULT_ROLLBACK_LEVELS
    if not (isinstance(min_step, (int, float)) and math.isfinite(min_step) and 0.0 < min_step < h):
        raise CosimError(f"min step {min_step!r} s: expected a finite value > 0 and below the step {h!r} s")
    k = round(math.log2(h / min_step))
    if not (1 <= k <= MAX_ROLLBACK_LEVELS) or h / 2.0 ** k != min_step:
        raise CosimError(f"min step {min_step!r} s is not the step {h!r} s divided by a power of two "
                         f"(2 to 2^{MAX_ROLLBACK_LEVELS})")
    return k


DEFAULT_ROLLBACK_LEVELS = 4  # default min step: h / 16
MAX_ROLLBACK_LEVELS = 30


class Rollback:
    """Uniform stepping with a step-doubling error estimate and FMU-state rollback.

    Time is counted in integer units of the minimum step ``hmin = h / 2**levels``: point ``m`` is
    at ``start + m*hmin`` (a step of ``s`` units from ``m`` is taken as ``algo.step`` at
    ``n = m // s`` with the step ``s*hmin``, so times are the exact binary fractions a plain run
    with that step computes, never a running sum).

    A step of ``s > 1`` units from point ``m`` (after the exchange at ``m``): save every slave's
    state and the master's values, take two steps of ``s/2`` (with the scheme's exchange at the
    midpoint), restore, take one step of ``s``; the estimate is
    ``max_j |y_s[j] - y_s/2[j]| / max(nominal[j], |y_s/2[j]|)`` over the ``watch`` outputs. At or
    below ``tol`` the single step is kept (it is the state the slaves are in). Above, the states are
    restored and both halves are taken the same way (a rejection). A step of the minimum size is
    taken without an estimate (``strict``: an estimate above ``tol`` whose halves are minimum steps
    is an error instead). Every slave must step at the base step (decimation 1: the run settings
    check it).
    """

    def __init__(self, algo: Algorithm, start: float, h: float, levels: int, tol: float,
                 watch: Sequence[Tuple[int, int]], nominal: Sequence[float], strict: bool = False):
        self.algo, self.start, self.h, self.levels, self.tol, self.strict = algo, start, h, levels, tol, strict
        self.units = 1 << levels  # base step in minimum steps
        self.hmin = h / self.units  # exact: a power-of-two scaling
        self._watch_flat = np.array([algo.offsets[s] + o for s, o in watch], dtype=np.intp)
        self.nominal = np.asarray(nominal, dtype=float)
        self.rejected = 0
        self.estimates = 0
        self.taken: Dict[int, int] = {}  # step size in minimum steps -> steps kept
        self.base_estimates: List[float] = []

    def _outputs(self) -> np.ndarray:
        return self.algo.flat[self._watch_flat]

    def _take(self, m: int, s: int) -> None:
        algo = self.algo
        algo.step(m // s, m // s + 1, self.start, s * self.hmin)
        algo.exchange(0, self.start + (m + s) * self.hmin, final=True)

    def _save(self):
        return [sl.get_state() for sl in self.algo.slaves], [v.copy() for v in self.algo.values]

    def _restore(self, saved) -> None:
        states, values = saved
        for sl, st in zip(self.algo.slaves, states):
            sl.set_state(st)
        for dst, src in zip(self.algo.values, values):
            dst[:] = src

    def _free(self, saved) -> None:
        for sl, st in zip(self.algo.slaves, saved[0]):
            sl.free_state(st)

    def base_step(self, k: int) -> None:
        """Advance from base point ``k`` to ``k + 1`` (the exchange at ``k`` is done)."""
        self.advance(k * self.units, self.units, base=True)

    def advance(self, m: int, s: int, base: bool = False) -> None:
        if s == 1:
            self._take(m, 1)
            self.taken[1] = self.taken.get(1, 0) + 1
            return
        half = s // 2
        saved = self._save()
        try:
            self._take(m, half)
            self._take(m + half, half)
            fine = self._outputs()
            self._restore(saved)
            self._take(m, s)
            coarse = self._outputs()
            err = float(np.max(np.abs(coarse - fine) / np.maximum(self.nominal, np.abs(fine)), initial=0.0))
            if err != err:
                err = math.inf
            self.estimates += 1
            if base:
                self.base_estimates.append(err)
            if err <= self.tol:
                self.taken[s] = self.taken.get(s, 0) + 1
                return
            if self.strict and half == 1:
                t = self.start + m * self.hmin
                raise CosimError(f"rollback: error estimate {err:.3g} > tolerance {self.tol:g} at t = {t:.10g} s "
                                 f"with the minimum step {self.hmin:g} s", time=t)
            self._restore(saved)
        finally:
            self._free(saved)
        self.rejected += 1
        self.advance(m, half)
        self.advance(m + half, half)

    def stats(self) -> Dict[str, object]:
        """``{"rollback": {...}}``: tolerance, minimum step, rejections, estimates, the smallest step
        taken, the steps kept by size and the estimate of each base step."""
        smallest = min(self.taken) if self.taken else self.units
        return {"rollback": {"tol": self.tol, "min_step": self.hmin, "rejected": self.rejected, "estimates": self.estimates,
                "smallest_step": smallest * self.hmin,
                "steps_by_size": {s * self.hmin: c for s, c in sorted(self.taken.items(), reverse=True)},
                "base_estimates": np.array(self.base_estimates)}}
