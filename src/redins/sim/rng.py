"""Standard normal draws from a numpy ``Generator``, made inside numba.

numba compiles ``Generator.standard_normal()`` for a Generator passed into a jitted
function: the same ziggurat on the same bit-generator state, so the numbers are those of
``rng.standard_normal(out=...)`` bit for bit, and the Generator's stream continues from
where either left off. Drawn this way a normal costs 3.4 ns on the benchmark machine
against 11.7 ns through numpy's own fill (most of the simulator's random numbers are
normals: the fast path draws 14.4 M for the modules of a 5 h flight, the ADC path 144 M).

The Generator must not be used from two threads at once (numba does not take its lock).
"""

from __future__ import annotations

import numpy as np
from redins._jit import njit


# passing the Generator into numba costs ~8 µs a call: below this many normals numpy's own
# fill is quicker (the same numbers either way)
_NUMBA_FROM = 1024


@njit(cache=True, nogil=True)
def _fill(rng, flat):
    for i in range(flat.shape[0]):
        flat[i] = rng.standard_normal()


def fill_normals(rng: np.random.Generator, out: np.ndarray) -> np.ndarray:
    """Fill the C-contiguous float64 array ``out`` with standard normals from ``rng``
    (the numbers ``rng.standard_normal(out=out)`` would give). Returns ``out``."""
    if out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError("fill_normals: out must be a C-contiguous float64 array")
    if out.size >= _NUMBA_FROM:
        _fill(rng, out.reshape(-1))
    elif out.size:
        rng.standard_normal(out=out)
    return out


def normals(rng: np.random.Generator, shape) -> np.ndarray:
    """``rng.standard_normal(shape)``, drawn in numba (see the module doc)."""
    return fill_normals(rng, np.empty(shape))
