"""redins — redundant, skewed-axis MEMS inertial navigation.

Pipeline: truth trajectory → sensor models → sensor-bus packets → preprocessing →
redundant fusion and fault management → strapdown + aided filter → outputs.
Frames and units follow ``shared/CONVENTIONS.md``: NED navigation frame, FRD body
frame, quaternions scalar-first rotating body → NED, SI units inside the code.
"""

__version__ = "0.1.0"

from redins import _blas, _cache, _jit

_cache.configure()  # before any numba import: one kernel cache per version of the sources
_jit.configure()  # kernels compiled ahead of time (`redins warm`) or numba's, decided once
_blas.install()  # numba's BLAS check without scipy.linalg's package import (0.16 s of a start)
