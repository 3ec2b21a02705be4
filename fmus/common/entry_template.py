"""Entry file of an hfv-cosim FMU: ``resources/<model identifier>.py``, written by cosim/build.py from
fmus/common/entry_template.py with ``ENTRY_CLASS`` replaced by the model identifier.

pythonfmu 0.7.0 imports this file as the top-level module named after the model identifier and keeps
that module for the life of the process (``findClass`` in ``PySlaveInstance.cpp``): every later
build of the same model loaded into the process gets this module's class. So the class holds no
model code. Called with pythonfmu's ``instance_name``, ``resources`` and ``logger`` keywords, it loads
the implementation bundled in that instance's own ``resources`` folder, as the package named in
``resources/hfv_cosim_entry.json`` (unique to the build), and returns an instance of it.
"""
import importlib
import importlib.util
import json
import os
import sys

from pythonfmu import Fmi2Slave

ENTRY_FILE = "hfv_cosim_entry.json"

if locals() is not globals():
    # pythonfmu 0.7.0's findClass re-runs this file once per fmi2Instantiate, with this module's
    # globals and a fresh locals dict (hence the test), and then calls Py_DECREF on the dict that
    # PyModule_GetDict returned: a borrowed reference, dropped once per instance. Without this
    # matching Py_INCREF the dict is freed while still in use (exit aborts with "corrupted
    # double-linked list"). A Python-level reference would not do: it is released at exit. (Should a
    # later pythonfmu drop that Py_DECREF, this only keeps the dict alive: a leak, not a crash.)
    import ctypes

    ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))


def load_implementation(resources):
    """The FMU class bundled in ``resources``, imported under the build's unique package name."""
    with open(os.path.join(resources, ENTRY_FILE), encoding="utf-8") as f:
        entry = json.load(f)
    package = entry["package"]
    if package not in sys.modules:
        root = os.path.join(resources, package)
        spec = importlib.util.spec_from_file_location(
            package, os.path.join(root, "__init__.py"), submodule_search_locations=[root])
        module = importlib.util.module_from_spec(spec)
        sys.modules[package] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[package]
            raise
    module = importlib.import_module(f"{package}.{entry['module']}")
    return getattr(module, entry["class"])


class ENTRY_CLASS(Fmi2Slave):
    def __new__(cls, **kwargs):
        return load_implementation(kwargs["resources"])(**kwargs)

    def do_step(self, current_time, step_size):  # never called: __new__ returns the implementation
        return False
