"""True-airspeed update (aid ``airspeed``): the latest sample of the covariance interval.

Air-relative velocity v_a = v − w (NED; wind north/east, no vertical wind); z = |v̂_a| − TAS,
H = [v̂_a/|v̂_a| (δv), v̂_a,NE/|v̂_a| (wind: the wind state is truth − estimate)]; χ²(1) gate.
No update below ``airspeed_min`` (the direction of v_a is not defined at rest).
"""

from __future__ import annotations

import math

from redins._jit import njit

from redins.nav.ekf.core import _scalar_update
from redins.nav.ekf.layout import A_AN, A_AS, A_AU, AID_TAS, IV, IW, K_GATE1, K_TAS, K_TASMIN, S_TAS


@njit(cache=True, inline="always")
def accumulate(acc, par, x, est, va):
    """Record a true-airspeed sample va (m/s; NaN: none): its residual and H row."""
    if not math.isnan(va):
        rn_ = x[3] - est[IW]
        re_ = x[4] - est[IW + 1]
        rd_ = x[5]
        sp = math.sqrt(rn_ * rn_ + re_ * re_ + rd_ * rd_)
        if sp > par[K_TASMIN]:
            acc[A_AS] = sp - va
            acc[A_AU] = rn_ / sp
            acc[A_AU + 1] = re_ / sp
            acc[A_AU + 2] = rd_ / sp
            acc[A_AU + 3] = rn_ / sp
            acc[A_AU + 4] = re_ / sp
            acc[A_AN] = 1.0


@njit(cache=True, inline="always")
def update(f, k, out_nis, row, ph):
    """The pending airspeed sample's gated update at epoch k, then the sample cleared."""
    acc, par = f[3], f[4]
    if acc[A_AN] > 0.0:
        idx, h = row[0], row[1]
        for c in range(3):
            idx[c], h[c] = IV + c, acc[A_AU + c]
        idx[3], h[3] = IW, acc[A_AU + 3]
        idx[4], h[4] = IW + 1, acc[A_AU + 4]
        _scalar_update(f, k, out_nis, AID_TAS, (idx, h, 5), acc[A_AS], par[K_TAS] ** 2, 0.0,
                       S_TAS, IW, par[K_GATE1], ph)
        for i in range(A_AS, A_AN + 1):
            acc[i] = 0.0
