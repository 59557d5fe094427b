"""numba's BLAS check without ``scipy.linalg``'s package import.

On loading its array functions (the first compiled kernel of a process), numba checks that
a BLAS exists by ``import scipy.linalg.cython_blas``. The module it needs is one small
extension, but the import runs ``scipy/linalg/__init__`` first, which in scipy 1.17 clones
the numpy namespace for ``array_api_compat`` (importing ``numpy.testing``, ``numpy.f2py``,
``numpy.random``): ≈ 0.16 s of the ≈ 1.7 s a `redins nav` on a 1 h log takes, for a package
the navigation path never uses (``docs/architecture.md``, "What a command pays for").

:func:`install` puts a finder in front of the import system. When ``numba.np.arraymath`` is
about to be imported, it loads the extensions ``scipy.linalg.cython_blas`` and
``cython_lapack`` from their files into ``sys.modules`` under their own names, so numba's
check (``import scipy.linalg.cython_blas``) and its later look-ups of BLAS functions
(``PyImport_ImportModule`` of the same names) find them there. They are the very modules a
normal import would load: the same files, the same function pointers. When something
imports ``scipy.linalg`` itself later, the finder lets the package load normally and then
sets the two modules as its attributes, as a normal import of them would have done.

Nothing happens when ``scipy.linalg`` or the extensions are already imported, when their
files are not where scipy keeps them, or when ``REDINS_SCIPY_LINALG=1`` is set; any failure
leaves the normal import to numba. The module imports nothing heavy itself.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys

_CHILDREN = ("cython_blas", "cython_lapack")
_TRIGGER = "numba.np.arraymath"


def _extension_path(directory: str, name: str) -> str | None:
    """The file of extension module ``name`` in ``directory`` (any of this interpreter's
    extension suffixes), or None."""
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = os.path.join(directory, name + suffix)
        if os.path.isfile(p):
            return p
    return None


def _preload() -> bool:
    """Load the two extensions into ``sys.modules``; True on success. On any failure
    nothing is left behind (numba then imports them the normal way)."""
    names = [f"scipy.linalg.{c}" for c in _CHILDREN]
    if "scipy.linalg" in sys.modules or any(n in sys.modules for n in names):
        return False
    try:
        spec = importlib.util.find_spec("scipy")
        if spec is None or not spec.submodule_search_locations:
            return False
        directory = os.path.join(list(spec.submodule_search_locations)[0], "linalg")
        paths = [_extension_path(directory, c) for c in _CHILDREN]
        if None in paths:
            return False
        # scipy's own package is not needed to load them (numba's ``import scipy.linalg.cython_blas``
        # then imports it, cheaply: its submodules are lazy)
        for name, path in zip(names, paths):
            loader = importlib.machinery.ExtensionFileLoader(name, path)
            mod = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, path, loader=loader))
            sys.modules[name] = mod
            loader.exec_module(mod)
        return True
    except Exception:
        for n in names:
            sys.modules.pop(n, None)
        return False


class _AttachLoader:
    """Loads ``scipy.linalg`` with its own loader, then sets the preloaded extensions as
    its attributes (what importing them through the package would have done)."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):  # everything else (resource readers, get_code, ...) is the real loader's
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._loader.exec_module(module)
        for c in _CHILDREN:
            child = sys.modules.get(f"scipy.linalg.{c}")
            if child is not None and not hasattr(module, c):
                setattr(module, c, child)


class _Finder:
    """The meta-path finder of :func:`install`: it never finds a module itself, except that
    it wraps ``scipy.linalg``'s loader after a preload."""

    def __init__(self):
        self.preloaded = False
        self._tried = False

    def find_spec(self, name, path=None, target=None):
        if name == _TRIGGER and not self._tried:
            self._tried = True
            self.preloaded = _preload()
            if not self.preloaded:
                sys.meta_path.remove(self)
            return None
        if name == "scipy.linalg" and self.preloaded:
            sys.meta_path.remove(self)  # nothing left to do after this import
            spec = importlib.machinery.PathFinder.find_spec(name, path)
            if spec is not None and spec.loader is not None:
                spec.loader = _AttachLoader(spec.loader)
            return spec
        return None


def install() -> None:
    """Put the finder at the front of ``sys.meta_path`` (once; not when numba's array
    functions or ``scipy.linalg`` are imported already, or ``REDINS_SCIPY_LINALG=1``)."""
    if os.environ.get("REDINS_SCIPY_LINALG") == "1" or _TRIGGER in sys.modules or "scipy.linalg" in sys.modules:
        return
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
