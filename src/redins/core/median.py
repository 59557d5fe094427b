"""``numpy.median``'s numbers without its import of ``numpy.ma``.

``np.median`` checks its partitioned data for NaN through ``np.ma.isMaskedArray``, which
imports the masked-array package (≈ 12 ms of CPU) on the first median of a process — every
``redins nav`` takes a few medians (the time step, the sanity checks). :func:`median` runs
the same steps as numpy's ``_median`` (the same ``np.partition`` indices, ``np.mean`` of the
same one or two middle elements, NaN where the data hold one), so its result is equal to
``np.median``'s bit for bit (``tests/test_median.py``), for plain arrays.
"""

from __future__ import annotations

import numpy as np


def median(a, axis: int | None = None):
    """The median of ``a`` (all of it, or along ``axis``), as ``np.median(a, axis)``.

    Parameters
    ----------
    a : array_like
        Numbers (a plain ndarray or anything ``np.asarray`` takes; not a masked array).
    axis : int, optional
        Axis along which the medians are taken (None: of the flattened array).

    Returns
    -------
    numpy.float64 or numpy.ndarray
        A scalar for ``axis=None`` (or a 1-d input), else an array without ``axis``; NaN
        where the data hold a NaN.
    """
    a = np.asarray(a)
    if axis is None:
        a = a.ravel()
        axis = 0
    sz = a.shape[axis]
    kth = [sz // 2 - 1, sz // 2] if sz % 2 == 0 else [(sz - 1) // 2]
    nans = np.issubdtype(a.dtype, np.inexact)
    if nans:
        kth.append(-1)  # the largest last: a NaN, if any, sorts there
    part = np.partition(a, kth, axis=axis) if sz else a
    index = sz // 2
    indexer = [slice(None)] * part.ndim
    indexer[axis] = slice(index, index + 1) if sz % 2 == 1 else slice(index - 1, index + 1)
    out = np.mean(part[tuple(indexer)], axis=axis)
    if nans and sz > 0:
        last = part.take(-1, axis=axis)
        isnan = np.isnan(last)
        if isnan.any():
            if isinstance(out, np.generic):
                return last
            np.copyto(out, last, where=isnan)
    return out
