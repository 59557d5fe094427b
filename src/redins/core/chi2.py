"""The χ² quantiles of the fault tests and the filter's innovation gates, without
importing ``scipy.stats`` (≈ 0.5-1 s of start-up for two numbers).

``chi2.isf(p, dof)`` and ``chi2.ppf(q, dof)`` evaluate exactly what
``scipy.stats.chi2.isf`` / ``.ppf`` evaluate (``scipy.special.chdtri`` and
``2·gammaincinv(dof/2, q)``, the same special functions ``scipy.stats`` calls), so the
thresholds are the same to the last bit (``tests/test_layers.py`` checks it)."""

from __future__ import annotations

import math

import numpy as np
from scipy import special

__all__ = ["chi2"]


class _Chi2:
    """The central χ² distribution's quantiles, scalar arguments (dof > 0)."""

    @staticmethod
    def isf(p: float, dof: float) -> np.float64:
        """Upper quantile: the x with P(χ²_dof > x) = p (p in [0, 1])."""
        if not (0.0 < p < 1.0):
            return np.float64(math.inf if p == 0.0 else 0.0 if p == 1.0 else math.nan)
        return np.float64(special.chdtri(dof, p))

    @staticmethod
    def ppf(q: float, dof: float) -> np.float64:
        """Lower quantile: the x with P(χ²_dof ≤ x) = q (q in [0, 1])."""
        if not (0.0 < q < 1.0):
            return np.float64(0.0 if q == 0.0 else math.inf if q == 1.0 else math.nan)
        return np.float64(2 * special.gammaincinv(dof / 2, q))


chi2 = _Chi2()
