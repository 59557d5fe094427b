"""The background read of a Parquet log (io/prefetch.py): what it hands over is the file's
table; a file changed since, a file that is not Parquet, or a path never started gives
nothing, and the reader then reads (and reports) on its own."""

import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from redins.core.errors import LogFormatError
from redins.io import prefetch
from redins.io.logio import _read_parquet_columns


def _write(path, x):
    pq.write_table(pa.table({"t": x, "gyro_0": 2.0 * x}), path)


def test_the_table_handed_over_is_the_files(tmp_path):
    p = tmp_path / "log.parquet"
    x = np.arange(1000, dtype=float)
    _write(p, x)
    prefetch.start(p)
    got = prefetch.take(p)
    assert got is not None and got.equals(pq.read_table(p))
    assert prefetch.take(p) is None  # handed over once
    assert prefetch.take(tmp_path / "never.parquet") is None


def test_a_file_changed_since_the_read_is_read_again(tmp_path):
    p = tmp_path / "log.parquet"
    _write(p, np.arange(10, dtype=float))
    prefetch.start(p)
    prefetch._pending[os.path.realpath(p)][0].join()
    _write(p, np.arange(20, dtype=float))
    st = os.stat(p)
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a coarse clock could match the old stamp
    assert prefetch.take(p) is None
    assert len(_read_parquet_columns(p).table) == 20


def test_a_file_that_is_not_parquet_gets_the_readers_error(tmp_path):
    p = tmp_path / "junk.parquet"
    p.write_bytes(b"not a parquet file")
    prefetch.start(p)
    assert prefetch.take(p) is None
    prefetch.start(p)
    with pytest.raises(LogFormatError, match="junk.parquet: cannot be read as parquet"):
        _read_parquet_columns(p)
