"""A Parquet log read in a background thread while the command imports its modules.

``redins nav`` spends its first few hundred milliseconds importing its modules (and, without
the kernels compiled ahead of time, numba and its cached kernels) on one core; Arrow reads a
Parquet file in C++ without the GIL. :func:`start` imports pyarrow and begins the read before
the other imports, :func:`take` hands the table to the reader (``io/logio.py``).
Nothing is decided here: a failed read is simply not handed over, and the reader then
reads the file itself and reports the error in its own words. Imports nothing heavy at
module level (the point is to start before the heavy imports).
"""

from __future__ import annotations

import os
import threading

from redins.core import lazy

pq = lazy.module("pyarrow.parquet")

_pending: dict[str, tuple[threading.Thread, list]] = {}


def _key(path) -> str:
    return os.path.realpath(os.fspath(path))


def _read(path: str, box: list) -> None:
    try:
        # ParquetFile, not pq.read_table: the latter goes through pyarrow.dataset, which imports pandas
        with pq.ParquetFile(path) as f:
            box.append((os.stat(path).st_mtime_ns, f.read()))
    except Exception:  # the reader reads it again and names what is wrong
        pass


def start(path) -> None:
    """Begin reading the Parquet file ``path`` in a daemon thread (once per path)."""
    key = _key(path)
    if key in _pending or not os.path.isfile(key):
        return
    box: list = []
    # pyarrow is imported here, in the calling thread: an import runs Python code under the
    # GIL, and a second thread importing while this one imports (and makes system calls)
    # only makes each wait for the other; the read itself runs in C++ without the GIL
    pq.ParquetFile  # noqa: B018 (the lazy module's first attribute access imports it)
    th = threading.Thread(target=_read, args=(key, box), name="redins-prefetch", daemon=True)
    _pending[key] = (th, box)
    th.start()


def take(path):
    """The table :func:`start` read for ``path`` (a ``pyarrow.Table``), or None when no read
    was started, it failed, or the file changed since; the read is handed over once."""
    got = _pending.pop(_key(path), None)
    if got is None:
        return None
    th, box = got
    th.join()
    if not box:
        return None
    mtime, table = box[0]
    try:
        return table if os.stat(_key(path)).st_mtime_ns == mtime else None
    except OSError:
        return None
