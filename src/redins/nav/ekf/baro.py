"""Barometric altitude update (aid ``baro``): the latest sample of the covariance interval.

With h_baro = h + b_baro + v, δr_D = −(ĥ − h) and δb_baro = b_baro − b̂_baro (truth −
estimate): z = ĥ − (h_baro − b̂_baro) = −δr_D − δb_baro − v, H = [−1 (δr_D), −1 (b_baro)];
R = σ_baro² plus the bias walk since the sample was taken (q_baro·age). χ²(1) gate.
"""

from __future__ import annotations

import math

from redins._jit import njit

from redins.nav.ekf.core import _scalar_update
from redins.nav.ekf.layout import A_BAGE, A_BN, A_BS, AID_BARO, IBB, IR, K_BARO, K_GATE1, K_QBB, S_BARO


@njit(cache=True, inline="always")
def accumulate(acc, x, est, hb):
    """Record a baro altitude sample hb (m, ellipsoidal; NaN: none) at the current state x:
    its residual ĥ − (hb − b̂_baro) replaces any earlier one of the interval."""
    if not math.isnan(hb):
        acc[A_BS] = x[2] - (hb - est[IBB])
        acc[A_BN] = 1.0
        acc[A_BAGE] = 0.0


@njit(cache=True, inline="always")
def update(f, k, out_nis, row, ph):
    """The pending baro sample's gated update at epoch k (``f``, ``row`` as in
    :func:`redins.nav.ekf.core._scalar_update`), then the pending sample cleared."""
    acc, par = f[3], f[4]
    if acc[A_BN] > 0.0:
        idx, h = row[0], row[1]
        # the latest sample of the interval; the bias walked on since it was taken
        idx[0], h[0] = IR + 2, -1.0
        idx[1], h[1] = IBB, -1.0
        _scalar_update(f, k, out_nis, AID_BARO, (idx, h, 2), acc[A_BS], par[K_BARO] ** 2,
                       par[K_QBB] * acc[A_BAGE], S_BARO, IBB, par[K_GATE1], ph)
        acc[A_BS] = 0.0
        acc[A_BN] = 0.0
