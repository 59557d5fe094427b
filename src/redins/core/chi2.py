"""The χ² quantiles of the fault tests and the filter's innovation gates, and the
noncentral χ² tail of the minimum detectable bias, without importing ``scipy.stats``
(≈ 0.45 s of CPU at start-up for a handful of numbers).

``chi2.isf(p, dof)`` and ``chi2.ppf(q, dof)`` evaluate exactly what
``scipy.stats.chi2.isf`` / ``.ppf`` evaluate (``scipy.special.chdtri`` and
``2·gammaincinv(dof/2, q)``, the same special functions ``scipy.stats`` calls), and
``ncx2.sf`` the boost ufunc behind ``scipy.stats.ncx2.sf``, so the thresholds are the same
to the last bit (``tests/test_chi2.py`` checks it).

``scipy.special`` itself (≈ 0.2 s of CPU to import) is imported on the first evaluation
only, and the quantiles are kept on disk between runs (:func:`redins.core.memo.disk_memo`):
a ``redins nav`` run whose thresholds were evaluated before never imports it."""

from __future__ import annotations

import math

import numpy as np

from redins.core import lazy
from redins.core.memo import disk_memo

special = lazy.module("scipy.special")
_ufuncs = lazy.module("scipy.special._ufuncs")
stats = lazy.module("scipy.stats")

__all__ = ["chi2", "ncx2"]


@disk_memo("scipy")
def _chdtri(dof, p) -> float:
    """``scipy.special.chdtri(dof, p)``: the upper χ² quantile."""
    return float(special.chdtri(dof, p))


@disk_memo("scipy")
def _chi2_ppf(dof, q) -> float:
    """``2·gammaincinv(dof/2, q)``: the lower χ² quantile, as ``scipy.stats.chi2.ppf``."""
    return float(2 * special.gammaincinv(dof / 2, q))


class _Chi2:
    """The central χ² distribution's quantiles, scalar arguments (dof > 0)."""

    @staticmethod
    def isf(p: float, dof: float) -> np.float64:
        """Upper quantile: the x with P(χ²_dof > x) = p (p in [0, 1])."""
        if not (0.0 < p < 1.0):
            return np.float64(math.inf if p == 0.0 else 0.0 if p == 1.0 else math.nan)
        return np.float64(_chdtri(dof, p))

    @staticmethod
    def ppf(q: float, dof: float) -> np.float64:
        """Lower quantile: the x with P(χ²_dof ≤ x) = q (q in [0, 1])."""
        if not (0.0 < q < 1.0):
            return np.float64(0.0 if q == 0.0 else math.inf if q == 1.0 else math.nan)
        return np.float64(_chi2_ppf(dof, q))


chi2 = _Chi2()


class _Ncx2:
    """The noncentral χ² distribution's survival function (scalar arguments)."""

    @staticmethod
    def sf(x: float, dof: float, nc: float) -> np.float64:
        """P(ncχ²(dof, nc) > x): ``scipy.stats.ncx2.sf`` to the last bit (x ≥ 0, nc ≥ 0)."""
        try:  # the boost ufunc scipy.stats.ncx2.sf evaluates (scipy ≥ 1.10); else scipy.stats itself
            _ncx2_sf = _ufuncs._ncx2_sf
        except (ImportError, AttributeError):  # pragma: no cover
            return stats.ncx2.sf(x, dof, nc)
        if not (nc >= 0.0 and dof > 0.0) or math.isnan(x):
            return np.float64(math.nan)
        if x <= 0.0:  # the whole distribution lies above (scipy: 1 at and below the support's edge)
            return np.float64(1.0)
        return np.float64(_ncx2_sf(x, dof, nc) if nc != 0 else special.chdtrc(dof, x))


ncx2 = _Ncx2()
