"""hfv-cosim: FMI 2.0 co-simulation of the global neural DSC of a hypersonic flight vehicle.

``cosim.run(...)`` runs the closed loop (or any system description) and returns the result; see
:func:`cosim.execution.run`.
"""
from cosim.errors import CosimError

__all__ = ["CosimError", "run", "Execution", "Result"]


def __getattr__(name):  # import the execution lazily: `hfv-cosim build` needs no fmpy loop
    if name in ("run", "Execution", "Result"):
        from cosim import execution
        return getattr(execution, name)
    raise AttributeError(name)
