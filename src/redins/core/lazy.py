"""Third-party modules declared at the top of the module that uses them, imported at their
first use.

A command pays only for what it uses: ``redins nav`` must not import pandas, matplotlib or
``scipy.optimize`` because ``io/logio.py`` can also write a CSV or ``nav/fdi.py`` can design
a CUSUM. Instead of importing them inside each function (which hides a module's
dependencies in its bodies), a module names them once, at its top::

    pd = lazy.module("pandas")
    optimize = lazy.module("scipy.optimize")
    ulog = lazy.module("pyulog", extra="logs")

and uses ``pd.read_csv(...)`` as usual; the import happens at the first attribute access,
in whichever thread gets there first (Python's import lock serialises it). An optional
extra that is not installed raises, at that first use, an ``ImportError`` that names the
extra to install. Unlike ``importlib.util.LazyLoader`` (and the ``lazy_loader`` package
built on it), nothing is put into ``sys.modules`` and no parent package is imported early:
``lazy.module("pyarrow.parquet")`` costs nothing until it is used, so ``tests/test_startup.py``
can check what a command really imports.
"""

from __future__ import annotations

import importlib
import types

_EXTRAS_HINT = "pip install 'redins[{extra}]'"


class LazyModule(types.ModuleType):
    """A stand-in for the module ``name``: the first attribute looked up imports it and
    copies its namespace here, so that later lookups are plain attribute reads."""

    def __init__(self, name: str, extra: str | None = None):
        super().__init__(name)
        self.__dict__["_lazy_extra"] = extra
        self.__dict__["_lazy_module"] = None

    def _lazy_load(self) -> types.ModuleType:
        mod = self.__dict__["_lazy_module"]
        if mod is None:
            try:
                mod = importlib.import_module(self.__name__)
            except ImportError as exc:
                extra = self.__dict__["_lazy_extra"]
                if extra is None:
                    raise
                raise ImportError(f"{self.__name__} is not installed: it comes with the optional extra "
                                  f"'{extra}' ({_EXTRAS_HINT.format(extra=extra)})") from exc
            self.__dict__.update({k: v for k, v in vars(mod).items() if k not in ("__name__", "__spec__")})
            self.__dict__["_lazy_module"] = mod
        return mod

    def __getattr__(self, attr: str):
        # only called for names not yet in this namespace: the first use, or a submodule
        # imported after the copy
        if attr.startswith("_lazy_"):
            raise AttributeError(attr)
        return getattr(self._lazy_load(), attr)

    def __repr__(self) -> str:
        state = "loaded" if self.__dict__["_lazy_module"] is not None else "not loaded yet"
        return f"<lazy module {self.__name__!r} ({state})>"


def module(name: str, extra: str | None = None) -> types.ModuleType:
    """A :class:`LazyModule` for ``name`` (``extra``: the optional-dependency group of
    ``pyproject.toml`` that provides it, named in the error when it is missing)."""
    return LazyModule(name, extra)


def loaded(mod: types.ModuleType) -> bool:
    """Whether ``mod`` (a :class:`LazyModule` or a plain module) has been imported."""
    return not isinstance(mod, LazyModule) or mod.__dict__["_lazy_module"] is not None
