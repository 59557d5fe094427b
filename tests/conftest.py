"""Shared test helpers.

Optional extras are guarded one way everywhere: a test that needs a module of an extra
(``pymavlink``, ``pynmeagps``, ``pyulog``, ``dask``, ``pyins``) calls :func:`require` in its
body (``pytest.importorskip`` with a reason naming the extra) or carries the marker
:func:`needs`; module-level names a marked test uses come from :func:`optional`. The core
suite runs without any extra. System programs (gpsd, chromium) are installed by ``.ci/run``
only; a test that needs one skips with a message when it is absent — no test installs
anything.
"""

from __future__ import annotations

import importlib
import importlib.util

import pytest

#: top-level module → the redins extra that provides it (pyproject.toml)
EXTRAS = {
    "pymavlink": "protocols",
    "pynmeagps": "protocols",
    "pyulog": "logs",
    "dask": "cluster",
    "pyins": "bench",
}


def _reason(module: str) -> str:
    top = module.split(".")[0]
    return f"{top} is not installed (optional: pip install 'redins[{EXTRAS[top]}]')"


def require(module: str):
    """Import ``module`` of an optional extra inside a test, or skip the test.

    Parameters
    ----------
    module : str
        Dotted module name, e.g. ``"pymavlink.mavutil"``; its top-level package must be
        one of :data:`EXTRAS`.

    Returns
    -------
    module
        The imported module.
    """
    return pytest.importorskip(module, reason=_reason(module))


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module.split(".")[0]) is not None
    except (ImportError, ValueError):  # a broken or blocked installation counts as absent
        return False


def needs(*modules: str) -> pytest.MarkDecorator:
    """A ``skipif`` marker for tests that need every one of ``modules`` (same reason text
    as :func:`require`; checked without importing them)."""
    missing = [m for m in modules if not _installed(m)]
    return pytest.mark.skipif(bool(missing), reason="; ".join(_reason(m) for m in missing))


def optional(module: str):
    """``module`` imported, or None without its extra — for module-level names used only by
    tests marked with :func:`needs`."""
    if not _installed(module):
        return None
    return importlib.import_module(module)
