"""Where numba keeps the compiled kernels: one cache directory per version of the sources.

numba's ``cache=True`` keys a kernel's cache entry on the file that defines it, so a kernel
that calls a compiled step of another module keeps loading its old machine code after that
module changed (found when the filter kernel was split into one module per aid). Setting
``NUMBA_CACHE_DIR`` to a directory named by a hash of every source file of the package,
before numba is first imported, makes any change of the sources start a fresh cache. A user
who sets ``NUMBA_CACHE_DIR`` keeps it; ``REDINS_NUMBA_CACHE`` names the parent directory
(default ``~/.cache/redins``, or the system temporary directory when the home is not
writable).

The same directory keeps the scalar memo of :mod:`redins.core.memo` (:func:`memo_path`):
a few χ² quantiles and noncentralities that would otherwise import ``scipy.special`` and
``scipy.optimize`` on every start of ``redins nav``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

_KEEP = 3  # cache directories of other source versions kept (the newest first)


def source_hash(root: Path) -> str:
    """SHA-256 (16 hex digits) of the package's Python sources: relative paths and bytes."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _stat_key(root: Path) -> str:
    """SHA-256 of the relative path, size and modification time of every ``*.py`` file under
    ``root``: what numba itself trusts to tell a changed source file (no file is read)."""
    h = hashlib.sha256()
    stack = [str(root)]
    files = []
    while stack:
        for e in os.scandir(stack.pop()):
            if e.is_dir(follow_symlinks=False):
                if e.name != "__pycache__":
                    stack.append(e.path)
            elif e.name.endswith(".py"):
                st = e.stat()
                files.append((os.path.relpath(e.path, root), st.st_size, st.st_mtime_ns))
    for rel, size, mtime in sorted(files):
        h.update(f"{rel}\0{size}\0{mtime}\n".encode())
    return h.hexdigest()[:32]


_HASHES = "source-hashes.json"
"""File in the cache parent: :func:`_stat_key` → :func:`source_hash` of the last versions."""


def stored_source_hash(root: Path, store: Path) -> str:
    """:func:`source_hash` of ``root``, kept in the JSON file ``store`` under the files'
    :func:`_stat_key`: unchanged files are not read again; any change of a file's size or
    modification time hashes the contents afresh. Falls back to hashing when ``store``
    cannot be read or written."""
    try:
        key = _stat_key(root)
        known = json.loads(store.read_text()) if store.is_file() else {}
        known = {k: v for k, v in known.items() if isinstance(v, str)} if isinstance(known, dict) else {}
    except (OSError, ValueError):
        return source_hash(root)
    if key in known:
        return known[key]
    h = source_hash(root)
    known = dict(list(known.items())[-15:])  # the last versions only
    known[key] = h
    try:
        fd, tmp = tempfile.mkstemp(prefix=store.name, suffix=".tmp", dir=store.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(known, f)
        os.replace(tmp, store)
    except OSError:
        pass
    return h


@functools.cache
def package_hash() -> str:
    """:func:`source_hash` of this package's sources (once per process). Reading and hashing
    every source costs ≈ 12 ms of each start; :func:`stored_source_hash` keeps it in the
    cache's parent directory, so a start whose files are unchanged reads it back (≈ 1 ms)."""
    return stored_source_hash(Path(__file__).resolve().parent, _parent() / _HASHES)


def memo_path() -> Path | None:
    """The JSON file of the scalar memo for this source version, inside ``NUMBA_CACHE_DIR``
    (named by the source hash, so that a directory the user chose serves every version
    apart); None when no cache directory is set (then nothing is kept between runs)."""
    d = os.environ.get("NUMBA_CACHE_DIR")
    return Path(d) / f"redins-memo-{package_hash()}.json" if d else None


def _parent() -> Path:
    base = os.environ.get("REDINS_NUMBA_CACHE")
    if base:
        return Path(base)
    home = Path.home() / ".cache" / "redins"
    try:
        home.mkdir(parents=True, exist_ok=True)
        if os.access(home, os.W_OK):
            return home
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / "redins-numba"


def _prune(parent: Path, keep: Path) -> None:
    """Remove the oldest cache directories of other source versions beyond ``_KEEP``."""
    old = sorted((d for d in parent.glob("numba-*") if d.is_dir() and d != keep),
                 key=lambda d: d.stat().st_mtime, reverse=True)
    for d in old[_KEEP:]:
        shutil.rmtree(d, ignore_errors=True)


def configure() -> None:
    """Set ``NUMBA_CACHE_DIR`` for this source version unless the user set it.

    When numba was imported first (a script that imports numba before redins), its
    configuration was read already: ``numba.config.CACHE_DIR`` is set too, which every
    kernel decorated afterwards (all of redins's) reads when it enables its cache, so
    such a script still gets this version's cache, not stale kernels of an older one."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    try:
        parent = _parent()
        d = parent / f"numba-{package_hash()}"
        d.mkdir(parents=True, exist_ok=True)
        _prune(parent, d)
    except OSError:
        return  # numba's default (``__pycache__`` beside the sources)
    os.environ["NUMBA_CACHE_DIR"] = str(d)
    cfg = sys.modules.get("numba.core.config")
    if cfg is not None:
        cfg.CACHE_DIR = str(d)
