"""Every compiled kernel of redins is declared with :func:`njit`: numba's, or ahead of time.

By default :func:`njit` *is* ``numba.njit``: a kernel is a numba dispatcher, compiled on
first use and cached (``redins._cache``). A process that only navigates a log still pays
for numba itself then — its import and its compiler's registries, ≈ 0.7 s before the first
kernel runs, against ≈ 0.2 s for the whole of the work on a 1 h log
(``docs/architecture.md``, "What a command pays for").

``redins warm`` (:mod:`redins._aot`) removes that cost for the kernels a command calls: it
records which kernels the command calls from Python and with which argument types, and
compiles exactly those, from the same Python functions, into one extension module with
numba's ahead-of-time compiler (``numba.pycc``), next to the numba cache of this version of
the sources. When that module exists, :func:`njit` returns a :class:`Kernel` instead: it
calls the module's compiled function when its argument types are one of the recorded ones
(:func:`fingerprint`, a pure-Python image of numba's typing of the arguments) and numba's
dispatcher otherwise. numba is then imported only by a process that calls something not
compiled ahead of time (:func:`materialise`), and from there on every kernel is numba's.

The same machine code runs either way: the extension is compiled from the same functions,
for the host's CPU, with numba's defaults (``tests/test_aot.py`` runs a log through both and
compares the outputs bit for bit). ``REDINS_AOT=0`` turns the extension off.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import sys
from pathlib import Path

from redins._cache import package_hash
from redins.core import lazy

np = lazy.module("numpy")  # (`redins --help` imports neither)
numba = lazy.module("numba")
nb_types = lazy.module("numba.core.types")
nb_extending = lazy.module("numba.extending")

_LAZY = False  # set by configure(): kernels are Kernel objects, numba not imported yet
_RECORD: str | None = None  # REDINS_AOT_RECORD=1: the Python-side calls' types are kept
_KERNELS: list["Kernel"] = []  # every Kernel made, in order of declaration
_NUMBA = False  # materialise() ran: numba is imported and every Kernel has a dispatcher
_TABLE: dict | None = None  # kernel key → {fingerprint: compiled function}, once loaded
_SEEN: dict[str, dict[str, tuple]] = {}  # record mode: kernel key → {fingerprint: numba types}

MANIFEST = "redins-aot.json"
"""The file, inside the numba cache directory, naming the extension and its functions."""


class _Unknown(Exception):
    """An argument whose numba type :func:`fingerprint` does not know."""


def _fp(a):
    t = type(a)
    if t is np.ndarray:
        f = a.flags
        # numba's layout: 'C' when C-contiguous (checked first), else 'F', else 'A'
        layout = "C" if f.c_contiguous else ("F" if f.f_contiguous else "A")
        dt = a.dtype.str if a.dtype.fields is None else repr(a.dtype.descr) + str(a.dtype.isalignedstruct)
        return f"a{a.ndim}{layout}{dt}{'w' if f.writeable else 'r'}"  # (numba types every array aligned)
    # scalars by the dtype numba gives them: a Python float is float64 like np.float64
    if t is float:
        return "<f8"
    if t is bool:
        return "|b1"
    if t is int:
        return "<i8" if -(1 << 63) <= a < (1 << 63) else "<u8"
    if t is tuple:
        return "(" + ",".join(_fp(x) for x in a) + ")"
    if isinstance(a, np.generic) and a.dtype.fields is None and t is a.dtype.type:
        return a.dtype.str
    if a is None:
        return "n"
    raise _Unknown


def fingerprint(args: tuple) -> str | None:
    """A string that is equal for two argument tuples whenever numba would type them alike:
    arrays by dimension, layout, dtype and writability; Python floats, ints and
    bools, numpy scalars, None and plain tuples of these. None for anything else (a named
    tuple, a string, a list, ...), which always goes to numba."""
    try:
        return ",".join(_fp(a) for a in args)
    except _Unknown:
        return None


def _cache_dir() -> Path | None:
    d = os.environ.get("NUMBA_CACHE_DIR")
    return Path(d) if d else None


def manifest_path() -> Path | None:
    """The manifest of this source version's extension (in the numba cache directory;
    named by the source hash so that a directory the user chose serves every version apart)."""
    d = _cache_dir()
    return d / f"{package_hash()}-{MANIFEST}" if d else None


def _numba_stamp() -> str:
    """numba's and numpy's versions, by their files (the extension is built against both)."""
    spec = importlib.util.find_spec("numba")
    st = os.stat(spec.origin) if spec and spec.origin else None
    return f"numba:{st.st_mtime_ns if st else 0}:{st.st_size if st else 0};numpy:{np.__version__}"


def configure() -> None:
    """Decide, once per process and before any kernel is declared, whether kernels are
    :class:`Kernel` objects (an extension is there and ``REDINS_AOT`` is not 0, or the calls
    are being recorded: ``REDINS_AOT_RECORD``) or numba's dispatchers."""
    global _LAZY, _RECORD
    _RECORD = os.environ.get("REDINS_AOT_RECORD") or None
    if _RECORD:
        _LAZY = True
        return
    if os.environ.get("REDINS_AOT", "1") == "0" or "numba" in sys.modules:
        return
    m = manifest_path()
    _LAZY = m is not None and m.is_file()
    if _LAZY:
        sys.meta_path.insert(0, _NumbaImport())


class _ThenMaterialise:
    """numba's own loader, then :func:`materialise` once numba's package has executed."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):  # resource readers, get_code, ...: the real loader's
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._loader.exec_module(module)
        materialise()


class _NumbaImport:
    """A meta-path finder that makes any import of numba (a script, a test, a command that
    compiles something of its own) turn every :class:`Kernel` into numba's dispatcher, so
    that numba never meets a kernel it cannot type."""

    def find_spec(self, name, path=None, target=None):
        if name != "numba":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = _ThenMaterialise(spec.loader)
        return spec


def njit(*args, **options):
    """``numba.njit``, used bare (``@njit``) or with options (``@njit(cache=True)``)."""
    if len(args) == 1 and callable(args[0]) and not options:
        return _declare(args[0], {})
    if args:
        raise TypeError("redins._jit.njit takes a function or keyword options only "
                        "(explicit signatures would be compiled eagerly)")
    return lambda f: _declare(f, options)


def _declare(f, options: dict):
    if not _LAZY or _NUMBA:
        return numba.njit(**options)(f)
    k = Kernel(f, options)
    _KERNELS.append(k)
    return k


class Kernel:
    """A compiled kernel declared while numba is not imported: the function compiled ahead
    of time for the argument types recorded by ``redins warm``, numba's dispatcher for any
    other (made by :func:`materialise`). numba types a Kernel met inside another kernel as
    its dispatcher (:func:`_register_with_numba`)."""

    def __init__(self, func, options: dict):
        self.py_func = func
        self.options = options
        self.key = f"{func.__module__}:{func.__qualname__}"
        self.dispatcher = None
        self.__name__ = func.__name__
        self.__qualname__ = func.__qualname__
        self.__module__ = func.__module__
        self.__doc__ = func.__doc__
        self.__wrapped__ = func

    def __call__(self, *args, **kwargs):
        if self.dispatcher is None and not kwargs and _RECORD is None:
            table = _table().get(self.key)
            if table:
                fn = table.get(fingerprint(args))
                if fn is not None:
                    return fn(*args)
        if self.dispatcher is None:
            materialise()
        if _RECORD is not None and not kwargs:
            _record(self, args)
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name):  # signatures, overloads, inspect_llvm, ...: numba's
        if name.startswith("__") or name in ("py_func", "options", "key", "dispatcher"):
            raise AttributeError(name)
        materialise()
        return getattr(self.dispatcher, name)

    def __repr__(self) -> str:
        return f"<redins kernel {self.key}>"


def _register_with_numba() -> None:
    """Let numba type a :class:`Kernel` as its dispatcher: a kernel that calls another one
    finds a Kernel among its globals (the module's name is bound to it)."""

    @nb_extending.typeof_impl.register(Kernel)
    def _typeof_kernel(val, c):
        if val.dispatcher is None:
            materialise()
        return nb_types.Dispatcher(val.dispatcher)


def materialise() -> None:
    """Import numba and give every :class:`Kernel` its dispatcher (all at once: a dispatcher
    compiles its callees, which must be typeable). Idempotent; later declarations are
    numba's dispatchers directly."""
    global _NUMBA
    if _NUMBA:
        return
    _NUMBA = True  # before the import: the import hook calls this again
    _register_with_numba()
    for k in _KERNELS:
        k.dispatcher = numba.njit(**k.options)(k.py_func)
    if _RECORD is None:  # (recording needs the calls to pass through the Kernel objects)
        _rebind()


def _rebind() -> None:
    """Bind every module-level name that holds a :class:`Kernel` to its dispatcher, in every
    loaded module: from here on the process calls numba's dispatchers directly, as when
    numba declared the kernels (a Kernel kept elsewhere, e.g. in a registry, still forwards)."""
    for mod in list(sys.modules.values()):
        d = getattr(mod, "__dict__", None)
        if not isinstance(d, dict):
            continue
        for name, v in list(d.items()):
            if type(v) is Kernel:
                d[name] = v.dispatcher


def _table() -> dict:
    """kernel key → {fingerprint: compiled function} from the extension (empty when there
    is none, it does not load, or it was built against another numba or numpy)."""
    global _TABLE
    if _TABLE is not None:
        return _TABLE
    _TABLE = {}
    m = manifest_path()
    try:
        man = json.loads(m.read_text()) if m else None
        if not man or man.get("stamp") != _numba_stamp():
            return _TABLE
        so = m.parent / man["module_file"]
        name = man["module"]
        loader = importlib.machinery.ExtensionFileLoader(name, str(so))
        mod = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, str(so), loader=loader))
        loader.exec_module(mod)
        for key, entries in man["kernels"].items():
            _TABLE[key] = {fp: getattr(mod, sym) for fp, sym in entries.items()}
    except Exception:  # a missing, partial or foreign file: numba compiles as usual
        _TABLE = {}
    return _TABLE


def _record(k: Kernel, args: tuple) -> None:
    """Record mode: keep the call's fingerprint and numba's types of the arguments."""
    fp = fingerprint(args)
    if fp is None:
        return
    seen = _SEEN.setdefault(k.key, {})
    if fp not in seen:
        seen[fp] = tuple(numba.typeof(a) for a in args)


def recorded() -> dict:
    """Record mode: kernel key → {fingerprint: tuple of numba types} seen so far."""
    return {k: dict(v) for k, v in _SEEN.items()}


def kernels() -> list[Kernel]:
    """Every :class:`Kernel` declared in this process (record mode and AOT mode only)."""
    return list(_KERNELS)
