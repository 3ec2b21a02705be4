"""cosim.fmu.fmpy_slave: fmpy's FMU2Slave / FMU3Slave with the table of FMI functions derived once
per process: every later instance gets the functions, argument and result types fmpy's own loader
gives it."""
import pytest
from fmpy import read_model_description

from cosim.fmu import fmpy_slave, unzip


def _table(fmu):
    return {n: (tuple(f.argnames), tuple(f.argtypes or ()), f.restype) for n, f in fmu._functions.items()}


@pytest.mark.parametrize("version", [2, 3])
def test_each_instance_has_the_functions_fmpy_gives_it(version, fmu_dir, fmu3_dir):
    if version == 2:
        from fmpy.fmi2 import FMU2Slave as base
    else:
        from fmpy.fmi3 import FMU3Slave as base
    folder = fmu_dir if version == 2 else fmu3_dir
    for model in ("VelocityPid", "HfvPlant"):  # the table of the first FMU serves the second's library
        path = folder / f"{model}.fmu"
        md = read_model_description(str(path))
        d, _ = unzip(path)
        kw = dict(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier)
        first, second, plain = fmpy_slave(version)(**kw), fmpy_slave(version)(**kw), base(**kw)
        assert type(first).__name__ == base.__name__ and isinstance(first, base)
        assert _table(first) == _table(second) == _table(plain) and len(_table(plain)) > 30
        for name, f in second._functions.items():
            assert f is getattr(second.dll, name)  # the instance's own library
