"""redins.core.chi2: the χ² quantiles of the FDI thresholds and the filter's gates without
importing scipy.stats — the same numbers as scipy.stats to the last bit, and the analytic
values where there are closed forms."""

import math

import numpy as np
import pytest

from redins.core.chi2 import chi2, ncx2


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 8, 13, 29])
def test_same_bits_as_scipy_stats(dof):
    stats = pytest.importorskip("scipy.stats")
    for p in (1e-9, 1e-6, 1e-4, 1e-3, 0.01, 0.05, 0.5, 0.95, 0.99, 0.999, 1 - 1e-7):
        assert chi2.isf(p, dof) == stats.chi2.isf(p, dof)
        assert chi2.ppf(p, dof) == stats.chi2.ppf(p, dof)
        assert type(chi2.isf(p, dof)) is type(stats.chi2.isf(p, dof))


def test_closed_forms():
    """dof 2: P(χ² > x) = exp(−x/2), so isf(p) = −2 ln p; dof 1: x = z², z the normal
    quantile (erfc); the lower and upper quantiles meet at the same x."""
    for p in (1e-6, 1e-3, 0.1, 0.5, 0.9):
        assert chi2.isf(p, 2) == pytest.approx(-2.0 * math.log(p), rel=1e-13)
        assert chi2.ppf(1.0 - p, 2) == pytest.approx(-2.0 * math.log(p), rel=1e-9)
        x = chi2.isf(p, 1)
        assert math.erfc(math.sqrt(x / 2.0)) == pytest.approx(p, rel=1e-12)


def test_edges():
    assert chi2.isf(0.0, 3) == math.inf and chi2.isf(1.0, 3) == 0.0
    assert chi2.ppf(0.0, 3) == 0.0 and chi2.ppf(1.0, 3) == math.inf
    assert np.isnan(chi2.isf(1.5, 3)) and np.isnan(chi2.ppf(-0.1, 3))


def test_noncentral_tail_same_bits_as_scipy_stats():
    stats = pytest.importorskip("scipy.stats")
    for dof in (1, 2, 3, 5, 9):
        for x in (-1.0, 0.0, 0.5, 3.0, 10.8, 30.0, 300.0):
            for nc in (0.0, 1e-12, 0.3, 5.0, 40.0, 200.0):
                assert ncx2.sf(x, dof, nc) == stats.ncx2.sf(x, dof, nc)


def test_noncentral_tail_closed_form():
    """dof 1: ncχ² = (Z + √nc)², so P(> x) = Q(√x − √nc) + Q(√x + √nc), Q the normal tail."""
    q = lambda z: 0.5 * math.erfc(z / math.sqrt(2.0))  # noqa: E731
    for x in (0.5, 3.0, 10.0):
        for nc in (0.3, 5.0, 20.0):
            r = math.sqrt(x)
            assert ncx2.sf(x, 1, nc) == pytest.approx(q(r - math.sqrt(nc)) + q(r + math.sqrt(nc)), rel=1e-10)
