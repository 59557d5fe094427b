"""redins.core.median.median against numpy.median: equal bit for bit (the truth is numpy)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from redins.core.median import median


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 10, 101, 1000])
def test_equals_numpy_median_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for x in (rng.normal(size=n), rng.integers(-5, 5, n), np.round(rng.normal(size=n), 1),
              np.full(n, 0.1), rng.normal(size=n).astype(np.float32)):
        want = np.median(x)
        got = median(x)
        assert got == want and type(got) is type(want) and got.dtype == want.dtype
    m = rng.normal(size=(n, 4))
    for axis in (None, 0, 1):
        want, got = np.median(m, axis=axis), median(m, axis=axis)
        assert np.array_equal(got, want) and np.shape(got) == np.shape(want)


def test_nan_where_the_data_hold_one():
    x = np.array([1.0, np.nan, 3.0, 2.0])
    assert np.isnan(median(x)) and np.isnan(np.median(x))
    m = np.array([[1.0, 2.0], [np.nan, 4.0], [3.0, 5.0]])
    assert np.array_equal(median(m, axis=0), np.median(m, axis=0), equal_nan=True)
    assert np.isnan(median(m, axis=0)[0]) and median(m, axis=0)[1] == 4.0


def test_does_not_import_numpy_ma():
    code = ("import sys\nimport numpy as np\nfrom redins.core.median import median\n"
            "median(np.arange(10.0)); median(np.ones((3, 2)), axis=0)\nprint('numpy.ma' in sys.modules)\n")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"
