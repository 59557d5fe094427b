"""Magnetometer heading update (aid ``mag``): the declination of the measured field,
rotated to NED with the full attitude, averaged over ``mag_interval``.

Per sample: u = m·scale − b̂_mag (body, nT), uⁿ = C u, z_i = wrap(atan2(u_E, u_N) − D_wmm −
d̂) with the rows H_i = [(B_N B_D/B_H², B_E B_D/B_H², −1) (φ), (B_N C_E − B_E C_N)/B_H² (hard
iron), 1 (declination error)]; the update uses the means over the interval, R = σ_mag²/B_H²/n.
χ²(1) gate; a run of rejects widens the heading.

``fld = (B_N, B_E, B_D, B_H², D_wmm)``: the reference field (nT, NED) and its declination (rad).
"""

from __future__ import annotations

import math

from redins._jit import njit

from redins.nav.ekf.core import _scalar_update, _wrap
from redins.nav.ekf.layout import (
    A_MH,
    A_MN,
    A_MS,
    A_MT,
    AID_MAG,
    EPOCH_TOL,
    IA,
    IDD,
    IHI,
    K_GATE1,
    K_MAG,
    K_MAGINT,
    K_MAGSC,
    S_MAG,
)


@njit(cache=True, inline="always")
def accumulate(acc, par, C, est, mag, k, fld):
    """Add the magnetometer sample mag[k] (any unit, par[K_MAGSC] nT per unit, body; NaN:
    none) to the interval's sums, C (3,3) the current C_b→n."""
    bN, bE, bH2, decl0 = fld[0], fld[1], fld[3], fld[4]
    m0 = mag[k, 0]
    m1 = mag[k, 1]
    m2 = mag[k, 2]
    if not (math.isnan(m0) or math.isnan(m1) or math.isnan(m2)):
        sc = par[K_MAGSC]
        u0 = m0 * sc - est[IHI]
        u1 = m1 * sc - est[IHI + 1]
        u2 = m2 * sc - est[IHI + 2]
        un = C[0, 0] * u0 + C[0, 1] * u1 + C[0, 2] * u2
        ue = C[1, 0] * u0 + C[1, 1] * u1 + C[1, 2] * u2
        acc[A_MS] += _wrap(math.atan2(ue, un) - decl0 - est[IDD])
        for c in range(3):
            acc[A_MH + c] += (bN * C[1, c] - bE * C[0, c]) / bH2
        acc[A_MN] += 1.0


@njit(cache=True, inline="always")
def update(f, k, out_nis, fld, row, ph):
    """The interval's mean declination residual as one gated update at epoch k, once
    ``mag_interval`` has passed; the sums cleared."""
    acc, par = f[3], f[4]
    bN, bE, bD, bH2 = fld[0], fld[1], fld[2], fld[3]
    nm = acc[A_MN]
    if nm > 0.0 and acc[A_MT] >= par[K_MAGINT] - EPOCH_TOL:
        idx, h = row[0], row[1]
        idx[0], h[0] = IA, bN * bD / bH2
        idx[1], h[1] = IA + 1, bE * bD / bH2
        idx[2], h[2] = IA + 2, -1.0
        for c in range(3):
            idx[3 + c], h[3 + c] = IHI + c, acc[A_MH + c] / nm
        idx[6], h[6] = IDD, 1.0
        _scalar_update(f, k, out_nis, AID_MAG, (idx, h, 7), acc[A_MS] / nm,
                       par[K_MAG] ** 2 / bH2 / nm, 0.0, S_MAG, IA + 2, par[K_GATE1], ph)
        acc[A_MS] = 0.0
        acc[A_MN] = 0.0
        for c in range(3):
            acc[A_MH + c] = 0.0
        acc[A_MT] = 0.0


@njit(cache=True, inline="always")
def correct_pending(acc, dx, fld):
    """Residuals still being averaged were formed before this epoch's correction dx: remove
    its effect from them (z_i − H_i·dx) so that the later mean stays consistent."""
    bN, bE, bD, bH2 = fld[0], fld[1], fld[2], fld[3]
    nm = acc[A_MN]
    if nm > 0.0:
        corr = nm * ((bN * bD * dx[IA] + bE * bD * dx[IA + 1]) / bH2 - dx[IA + 2] + dx[IDD])
        for c in range(3):
            corr += acc[A_MH + c] * dx[IHI + c]
        acc[A_MS] -= corr
