"""hfv-cosim: FMI 2.0 co-simulation of the global neural DSC of a hypersonic flight vehicle.

``cosim.run(...)`` runs the closed loop (or any system description) and returns the result; see
:func:`cosim.execution.run`. The settings may be given as keywords or as one
:class:`cosim.settings.RunSettings` record.
"""
from cosim.errors import CosimError

__all__ = ["CosimError", "run", "Execution", "Result", "RunSettings", "RollbackSettings"]


def __getattr__(name):  # import the execution lazily: `hfv-cosim build` needs no fmpy loop
    if name in ("run", "Execution", "Result"):
        from cosim import execution
        return getattr(execution, name)
    if name in ("RunSettings", "RollbackSettings"):
        from cosim import settings
        return getattr(settings, name)
    raise AttributeError(name)
