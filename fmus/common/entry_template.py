"""Entry file of an hfv-cosim FMU: ``resources/<model identifier>.py``, written by cosim/build.py from
fmus/common/entry_template.py with ``ENTRY_CLASS`` replaced by the model identifier and
``ENTRY_SUPPORT`` by the name of its loader module beside it (fmus/common/entry_support.py); for an
FMI 3.0 FMU (pythonfmu3) also ``ENTRY_FMI_VERSION = 2`` by 3 and the base class and its library by
pythonfmu3's. pythonfmu compiles this file again at every instantiation (~1 ms for the 190 lines it
had with the loader in it): so it holds only what must run each time.

pythonfmu 0.7.0 imports this file as the top-level module named after the model identifier and keeps
that module for the life of the process (``findClass`` in ``PySlaveInstance.cpp``): every later
build of the same model loaded into the process gets this module's class. So the class holds no
model code. Called with pythonfmu's ``instance_name``, ``resources`` and ``logger`` keywords, it loads
the implementation bundled in that instance's own ``resources`` folder, as the package named in
``resources/hfv_cosim_entry.json`` (unique to the build; an edited copy of a build loaded beside the
original gets that name suffixed with a hash of its files), and returns an instance of it.
pythonfmu3 0.3.4 (``PySlaveInstance.cpp``) imports the entry module by the same name and caches it
the same way, so the FMI 3.0 FMUs use the same loader. In a process that loads the FMI 2.0 and the
FMI 3.0 build of one model, the first entry module loaded serves both: it loads whichever bundle the
instance's ``resources`` holds, which is why nothing below depends on the entry's own version.
"""
from pythonfmu import Fmi2Slave

ENTRY_FMI_VERSION = 2

if ENTRY_FMI_VERSION == 2 and locals() is not globals():
    # pythonfmu 0.7.0's findClass re-runs this file once per fmi2Instantiate, with this module's
    # globals and a fresh locals dict (hence the test), and then calls Py_DECREF on the dict that
    # PyModule_GetDict returned: a borrowed reference, dropped once per instance. Without this
    # matching Py_INCREF the dict is freed while still in use (exit aborts with "corrupted
    # double-linked list"). A Python-level reference would not do: it is released at exit. (Should a
    # later pythonfmu drop that Py_DECREF, this only keeps the dict alive: a leak, not a crash.)
    # pythonfmu3 0.3.4 imports the module once (PyImport_ImportModule) and releases only the
    # references it owns: its entry file has no such fault, and runs without this.
    import ctypes

    ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))

from ENTRY_SUPPORT import load_implementation, release_py_state  # noqa: E402


class ENTRY_CLASS(Fmi2Slave):
    def __new__(cls, **kwargs):
        instance = load_implementation(kwargs["resources"])(**kwargs)
        release_py_state(kwargs["resources"], cls.__name__)
        return instance

    def do_step(self, current_time, step_size):  # never called: __new__ returns the implementation
        return False
