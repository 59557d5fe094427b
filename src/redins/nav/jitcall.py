"""Direct calls of compiled numba kernels on the real-time path.

Calling a ``numba`` dispatcher types every argument on every call to pick the compiled
overload (for a kernel with ~60 arguments, ~1.5 µs per call, on every epoch). Where the
caller controls the types of every argument (its own state arrays, ``float64`` inputs made
contiguous), the compiled overload's entry point can be called directly: the same machine
code, the same results, without the look-up.

:class:`Direct` makes the first call through the dispatcher (which compiles the kernel
or loads it from the cache, as usual), then looks up the overload compiled for exactly
the types of that call's arguments and keeps its entry point for the next calls. No
such overload (or no numba): the dispatcher is kept.
"""

from __future__ import annotations


def entry(disp, args):
    """The entry point of ``disp``'s overload compiled for the types of ``args``, or
    ``None`` (none, or not a numba dispatcher)."""
    try:
        sig = tuple(disp.typeof_pyval(a) for a in args)
        cres = disp.overloads.get(sig)
        return None if cres is None else cres.entry_point
    except Exception:  # not a dispatcher (e.g. NUMBA_DISABLE_JIT): call it as it is
        return None


class Direct:
    """A kernel called through its dispatcher once, then through the entry point of the
    overload of that call's argument types (:func:`entry`). The caller guarantees that
    every call passes arguments of the same types (dtypes, dimensions, contiguity):

        fn = k.fn
        out = k.first(args) if fn is None else fn(*args)
    """

    __slots__ = ("disp", "fn")

    def __init__(self, disp):
        self.disp = disp
        self.fn = None

    def first(self, args):
        """Call through the dispatcher and keep the callable for the next calls."""
        out = self.disp(*args)
        self.fn = entry(self.disp, args) or self.disp
        return out
