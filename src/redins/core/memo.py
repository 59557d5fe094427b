"""Scalar results of a few pure functions kept on disk between runs.

The FDI thresholds, the filter's innovation gates and the minimum detectable bias need a
handful of χ² quantiles and noncentralities (:mod:`redins.core.chi2`,
:func:`redins.geometry.axes.noncentrality`). Evaluating them imports ``scipy.special``
and ``scipy.optimize`` — in a process that has numba already, ≈ 0.19 s of CPU for the
first and 0.15-0.20 s more for the second on the 2-core development machine (``import
time, numba`` then ``time.process_time()`` around each import) — at every start of
``redins nav``, for a few numbers that never change. :func:`disk_memo` keeps each result in a small JSON table
beside the compiled kernels (:func:`redins._cache.memo_path`: one file per version of the
sources), keyed by the function, its arguments and the versions of the packages that
compute it; a later run reads the number back, bit for bit (a float's ``repr``
round-trips exactly), and never imports them.

The table is a cache, never a source of truth: a missing, unreadable or corrupt file is
an empty table, a read-only directory keeps results in memory only, and concurrent
writers (campaign workers) replace the file atomically, so a lost entry costs one
recomputation.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import importlib.util
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from redins import _cache

__all__ = ["disk_memo", "reset"]

MAX_ENTRIES = 4096
"""Entries a table holds at most; beyond it new results are kept in memory only (a
caller sweeping arguments does not grow the file, nor rewrite it per call, without end)."""

Value = float | tuple[float, ...]

_TABLE: dict[str, Value] = {}
_LOADED: list[Path | None] = []  # the file _TABLE was read from (empty: not read yet)


def reset() -> None:
    """Forget the table held in memory (the next call reads the file again)."""
    _TABLE.clear()
    _LOADED.clear()


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _value(v) -> Value | None:
    """A stored entry as the wrapped function returned it: a float, or a tuple of floats
    (JSON keeps it as a list); None for anything else (a foreign or damaged entry)."""
    if _number(v):
        return float(v)
    if isinstance(v, list) and v and all(_number(x) for x in v):
        return tuple(float(x) for x in v)
    return None


def _read(path: Path | None) -> dict[str, Value]:
    """The table in ``path``; {} where there is none or it is not a table of numbers."""
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    out = {k: _value(v) for k, v in data.items()}
    return {k: v for k, v in out.items() if v is not None}


def _table() -> dict[str, Value]:
    """The in-memory table, read from the memo file on first use (and again when the
    cache directory changed since)."""
    path = _cache.memo_path()
    if not _LOADED or _LOADED[0] != path:
        reset()
        _TABLE.update(_read(path))
        _LOADED.append(path)
    return _TABLE


def _write(key: str, value: Value) -> None:
    """Add one entry to the memo file: re-read it (entries of other processes are kept),
    write a temporary file beside it and rename it over (atomic on POSIX and Windows)."""
    path = _cache.memo_path()
    if path is None:
        return
    table = _read(path)
    if len(table) >= MAX_ENTRIES:
        return
    table[key] = value
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(table, f, sort_keys=True)
        os.replace(tmp, path)
    except OSError:  # a read-only or vanished cache directory: the value stays in memory
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


_DIST_VERSIONS: dict[str, str] = {}
"""Versions read from the dist-info directories in this process (one directory listing each)."""


def _version(package: str) -> str:
    """``package.__version__``, read from its installed distribution's directory name
    (``<package>-<version>.dist-info`` beside it) when the package is not imported yet:
    importing ``scipy`` only to read its version costs ≈ 15 ms of every start."""
    mod = sys.modules.get(package)
    if mod is None and package in _DIST_VERSIONS:
        return _DIST_VERSIONS[package]
    if mod is None:
        try:
            spec = importlib.util.find_spec(package)
            if spec is not None and spec.origin:
                site = os.path.dirname(os.path.dirname(spec.origin))
                found = [n for n in os.listdir(site) if n.startswith(package + "-") and n.endswith(".dist-info")]
                if len(found) == 1:
                    v = _DIST_VERSIONS[package] = found[0][len(package) + 1:-len(".dist-info")]
                    return v
        except (ImportError, OSError, ValueError):
            pass
        mod = importlib.import_module(package)
    return str(getattr(mod, "__version__", "?"))


def _versions(packages: tuple[str, ...]) -> str:
    return ",".join(f"{p} {_version(p)}" for p in packages)


def _as_value(r) -> Value:
    """``float(r)``, or a tuple of floats for a tuple or list result."""
    if isinstance(r, (tuple, list)):
        return tuple(float(x) for x in r)
    return float(r)


def disk_memo(*packages: str) -> Callable[[Callable[..., Value]], Callable[..., Value]]:
    """Decorator: keep the result of a pure function of scalar arguments on disk — a float,
    or a tuple of floats.

    Parameters
    ----------
    *packages : str
        Top-level packages whose versions the result depends on (e.g. ``"scipy"``):
        part of the key, so an upgrade computes afresh. Imported to read the version,
        so name only light top-level packages (``scipy`` itself is light; its
        submodules are not).

    Returns
    -------
    callable
        The decorator. The wrapped function returns a ``float`` equal, bit for bit, to
        ``float(fn(*args))`` (a tuple of such floats for a tuple result); positional
        arguments only, each with an exact ``repr`` (int, float, str, bool).
    """
    def deco(fn: Callable[..., Value]) -> Callable[..., Value]:
        name = f"{fn.__module__}.{fn.__qualname__}"

        @functools.wraps(fn)
        def wrapper(*args) -> Value:
            key = f"{name}{args!r} [{_versions(packages)}]"
            table = _table()
            hit = table.get(key)
            if hit is not None:
                return hit
            value = _as_value(fn(*args))
            table[key] = value
            _write(key, value)
            return value

        wrapper.uncached = fn  # the function itself (tests compare the two)
        return wrapper

    return deco
