"""The loader behind an hfv-cosim FMU's entry file, ``resources/_hfv_cosim_entry_<model identifier>.py``,
written by cosim/build.py from this file beside the entry file (fmus/common/entry_template.py): the
entry file is compiled again at every instantiation (pythonfmu's ``findClass``), this module is
imported once per process. Like the entry module it is named by the model identifier, so it is
shared as that module is: by every build of the model loaded into the process. It imports nothing
of the project (it is a top-level module of the FMU's resources folder).
"""
import importlib
import importlib.util
import json
import os
import sys
import zlib

ENTRY_FILE = "hfv_cosim_entry.json"


def _content_hash(root):
    """CRC-32 and length of the bundle's Python files (relative paths and bytes), in a fixed order.
    (zlib, not hashlib: hashlib loads OpenSSL, whose exit handlers abort under pythonfmu 0.7.0.)"""
    crc, size = 0, 0
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                with open(path, "rb") as f:
                    data = os.path.relpath(path, root).encode() + b"\0" + f.read()
                crc, size = zlib.crc32(data, crc), size + len(data)
    return f"{crc:08x}{size:x}"


def load_implementation(resources):
    """The FMU class bundled in ``resources``, imported under the build's unique package name."""
    with open(os.path.join(resources, ENTRY_FILE), encoding="utf-8") as f:
        entry = json.load(f)
    package = entry["package"]
    root = os.path.join(resources, package)
    loaded = sys.modules.get(package)
    if loaded is not None and os.path.dirname(os.path.realpath(loaded.__file__)) != os.path.realpath(root):
        # the same build loaded before from another folder: reuse it only if the files are the same
        mine = _content_hash(root)
        if _content_hash(os.path.dirname(loaded.__file__)) != mine:
            package = f"{package}_{mine}"
    if package not in sys.modules:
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


def release_py_state(resources, model):
    """Make pythonfmu's exit safe: its binary releases its interpreter keeper (a static
    ``std::shared_ptr<PyState>``) twice at process exit, once as a C++ static and again in its
    ``__attribute__((destructor))`` ``finalizePythonInterpreter`` (``pyState = nullptr`` on the
    destroyed object), a write into freed memory ("corrupted double-linked list" aborts).

    First choice, in any host: one extra use count on the keeper (:func:`_hold_py_state`), so the
    first release only drops it and the second ends the keeper as pythonfmu means to (in a host
    without Python that is where the interpreter is finalized). If the binary does not let us find
    the keeper, and this call runs on the thread that initialized Python (so pythonfmu's own
    interpreter thread never ran), the exported ``finalizePythonInterpreter`` empties the keeper at
    once instead: both exit paths then find nothing to release. Otherwise nothing is done.

    pythonfmu3 0.3.4 keeps the same static with the same destructor (``PySlaveInstance.cpp``), so its
    FMUs (binaries under ``x86_64-linux``) get the same treatment; the binary is looked up in the
    instance's own FMU folder, whichever standard it is."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    root = os.path.join(os.path.dirname(os.path.abspath(resources)), "binaries")
    path = next((p for p in (os.path.join(root, platform, model + ".so") for platform in ("linux64", "x86_64-linux"))
                 if os.path.isfile(p)), None)
    if path is None:
        return
    try:
        binary = ctypes.CDLL(path)  # already loaded by the host: the same handle
        finalize = binary.finalizePythonInterpreter
    except (OSError, AttributeError):
        return
    if _hold_py_state(path, ctypes.cast(finalize, ctypes.c_void_p).value):
        return
    if _on_the_initializing_thread():  # the host started Python and calls from that thread
        finalize.restype = None
        finalize()


def _on_the_initializing_thread():
    """True on the thread that initialized the interpreter (CPython allows ``set_wakeup_fd`` only
    there). ``threading.main_thread()`` cannot tell: it is whichever thread first imported
    ``threading``, which in an embedded interpreter may be this FMI call's."""
    import signal

    try:
        old = signal.set_wakeup_fd(-1)
    except ValueError:
        return False
    signal.set_wakeup_fd(old)
    return True


_HELD = set()  # load addresses of the binaries whose PyState keeper already has its extra count
_SYMBOLS = {}  # (binary, its size and time, where finalize is loaded) -> the two symbols' values


def _hold_py_state(path, finalize_address):
    """Where pythonfmu started Python itself (a host without Python), add one use count to the
    binary's static ``pyState``: the first of its two releases at exit then only drops that count
    and the second one (in ``finalizePythonInterpreter``) ends the interpreter as pythonfmu means
    to, instead of writing into freed memory. The address comes from the binary's ELF symbol table
    (the variable is file-local); anything unexpected leaves the binary as it is. True when the
    count is held (now or at an earlier instantiation)."""
    import ctypes
    import struct

    try:
        st = os.stat(path)
        key = (path, st.st_size, st.st_mtime_ns, finalize_address)
        values = _SYMBOLS.get(key)
        if values is None:  # read once per loaded binary (~1 ms), not at every instantiation
            values = _elf_symbols(path, (b"finalizePythonInterpreter", b"_ZN12_GLOBAL__N_17pyStateE"))
            if values is None:
                return
            if len(_SYMBOLS) < 64:
                _SYMBOLS[key] = values
        if len(values) != 2:
            return False
        base = finalize_address - values[b"finalizePythonInterpreter"]
        if base in _HELD:
            return True
        control = ctypes.c_void_p.from_address(base + values[b"_ZN12_GLOBAL__N_17pyStateE"] + 8).value
        if not control:
            return False
        use_count = ctypes.c_int.from_address(control + 8)  # after the control block's vtable pointer
        if use_count.value != 1:
            return False
        use_count.value += 1  # under the GIL; nothing else holds this pointer
        _HELD.add(base)
        return True
    except (OSError, ValueError, struct.error):
        return False


def _elf_symbols(path, names):
    """{name: value} of the symbols ``names`` found in the ELF symbol tables of the file ``path``, or
    None where it is not a little-endian ELF64 file."""
    import struct

    with open(path, "rb") as f:
        elf = f.read()
    if elf[:4] != b"\x7fELF" or elf[4] != 2 or elf[5] != 1:  # ELF64, little endian
        return None
    shoff, = struct.unpack_from("<Q", elf, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", elf, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", elf, shoff + k * shentsize) for k in range(shnum)]
    values = {}
    for sh in sections:
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        strtab = sections[sh[6]]
        for k in range(sh[5] // sh[9]):
            name, _, _, _, value, _ = struct.unpack_from("<IBBHQQ", elf, sh[4] + k * sh[9])
            start = strtab[4] + name
            text = elf[start:elf.index(b"\0", start)]
            if text in names:
                values[text] = value
    return values
