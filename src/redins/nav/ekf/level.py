"""Accelerometer levelling (aid ``level``): an attitude reference without GNSS.

The horizontal mean specific force in NED over ``level_interval``, less the turn's
centripetal acceleration, is zero for an unaccelerated vehicle. With f̂ⁿ = fⁿ + [fⁿ×]φ +
C·δb_a (the velocity error equation) the rows are

    z_N = −f_D φ_E + f_E φ_D + C_N·δb_a,    z_E = f_D φ_N − f_N φ_D + C_E·δb_a

(means over the interval). Intervals with a large specific-force deviation from g, or
(without airspeed for the centripetal term) a high rotation rate, are manoeuvres: skipped
and counted as rejects. χ²(2) gate on the pair; then two sequential scalar updates.

``rows = (idx, h, idx2, h2)`` the north and east rows (5 non-zeros each), ``phs = (ph, ph2)``.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.core import earth
from redins.nav.ekf.core import GATE_REEXAMINE, GATE_USE, _apply, _gate, _innov, _regate
from redins.nav.ekf.layout import (
    A_LA,
    A_LC,
    A_LCMP,
    A_LF,
    A_LNE,
    A_LT,
    A_LVA,
    A_LW,
    AID_LVL,
    C_REJ,
    C_UPD,
    IA,
    IBA,
    K_GATE2,
    K_LVLDEV,
    K_LVLRATE,
    K_LVLSIG,
    K_TASMIN,
    K_VRW,
)

NNZ = 5  # non-zeros of each levelling row: two attitude, three accelerometer-bias states


@njit(cache=True, inline="always")
def accumulate(acc, par, C, va_k, inc, dtk):
    """Add one epoch to the levelling sums: C (3,3) C_b→n, va_k its airspeed sample (m/s;
    NaN: none), inc = (gx, gy, gz, ax, ay, az) the bias-corrected increments (rad, m/s,
    body), dtk (s). The centripetal acceleration of the air-relative velocity (body x, no
    sideslip) that a turn adds is ω × (V, 0, 0) = (0, ω_z V, −ω_y V)."""
    gx, gy, gz, ax, ay, az = inc
    if not math.isnan(va_k):
        acc[A_LVA] = va_k
    va = acc[A_LVA]
    for r in range(3):
        acc[A_LF + r] += C[r, 0] * ax + C[r, 1] * ay + C[r, 2] * az
    for r in range(2):
        for c in range(3):
            acc[A_LC + 3 * r + c] += C[r, c] * dtk
    if va > par[K_TASMIN]:
        for r in range(3):
            acc[A_LA + r] += (C[r, 1] * gz - C[r, 2] * gy) * va
        acc[A_LCMP] += 1.0
    acc[A_LT] += dtk
    acc[A_LW] += math.sqrt(gx * gx + gy * gy + gz * gz)
    acc[A_LNE] += 1.0


@njit(cache=True)
def _rows(acc, s, rows):
    """The north and east levelling rows from the interval sums times s: s = 1/T gives the
    rows of the means, s = 1 those of the sums."""
    idx, h, idx2, h2 = rows
    fN, fE, fD = acc[A_LF] * s, acc[A_LF + 1] * s, acc[A_LF + 2] * s
    idx[0], h[0] = IA + 1, -fD
    idx[1], h[1] = IA + 2, fE
    idx2[0], h2[0] = IA, fD
    idx2[1], h2[1] = IA + 2, -fN
    for c in range(3):
        idx[2 + c], h[2 + c] = IBA + c, acc[A_LC + c] * s
        idx2[2 + c], h2[2 + c] = IBA + c, acc[A_LC + 3 + c] * s


@njit(cache=True)
def _nis2(P, dx, rows, phs, zN, zE, r):
    """(νᵀS⁻¹ν, S_NN, ν_N) of the pair, S = H P Hᵀ + r·I (2×2, inverted in closed form)."""
    idx, h, idx2, h2 = rows
    ph, ph2 = phs
    s11, nu1 = _innov(P, dx, idx, h, NNZ, zN, ph)
    s22, nu2 = _innov(P, dx, idx2, h2, NNZ, zE, ph2)
    s12 = 0.0
    for j in range(NNZ):
        s12 += h2[j] * ph[idx2[j]]
    s11 += r
    s22 += r
    det = s11 * s22 - s12 * s12
    nis = (s22 * nu1 * nu1 - 2.0 * s12 * nu1 * nu2 + s11 * nu2 * nu2) / det if det > 0.0 else np.inf
    return nis, s11, nu1


@njit(cache=True)
def update(f, x, model, k, out_nis, rows, phs):
    """The levelling update at epoch k from the interval's sums (then cleared), x the
    strapdown state (lat rad, alt m for gravity)."""
    P, dx, cnt, acc, par = f
    T = acc[A_LT]
    inv = 1.0 / T
    fN, fE, fD = acc[A_LF] * inv, acc[A_LF + 1] * inv, acc[A_LF + 2] * inv
    comp = acc[A_LCMP] >= acc[A_LNE] - 0.5
    aN = aE = aD = 0.0
    if comp:
        aN, aE, aD = acc[A_LA] * inv, acc[A_LA + 1] * inv, acc[A_LA + 2] * inv
    zN = fN - aN
    zE = fE - aE
    g = earth.gravity(x[0], x[2], model)
    dev = abs(math.sqrt(zN * zN + zE * zE + (fD - aD) ** 2) - g)
    rate = acc[A_LW] * inv
    _rows(acc, inv, rows)
    for i in range(A_LF, A_LCMP + 1):
        acc[i] = 0.0
    if dev > par[K_LVLDEV] or (not comp and rate > par[K_LVLRATE]):
        cnt[C_REJ + AID_LVL] += 1
        return
    # R: white accelerometer noise of the mean, the unmodelled acceleration, and the
    # deviation itself as a measure of the manoeuvre in progress
    vrw2 = (par[K_VRW] ** 2 + par[K_VRW + 1] ** 2 + par[K_VRW + 2] ** 2) / 3.0
    r = par[K_LVLSIG] ** 2 + vrw2 * inv + dev * dev
    nis, s11, nu1 = _nis2(P, dx, rows, phs, zN, zE, r)
    out_nis[k, AID_LVL] = nis
    gd = _gate(cnt, acc, AID_LVL, nis, par[K_GATE2], par)
    if gd == GATE_REEXAMINE:
        # a run of rejected levelling: roll and pitch re-examined (their variance widened
        # by the tilt the residual implies), then gated again
        g0 = earth.gravity(x[0], x[2], model)
        P[IA, IA] += (zE * zE) / (g0 * g0)
        P[IA + 1, IA + 1] += (zN * zN) / (g0 * g0)
        nis, s11, nu1 = _nis2(P, dx, rows, phs, zN, zE, r)
        if _regate(cnt, acc, AID_LVL, nis, par[K_GATE2]):
            gd = GATE_USE
    if gd == GATE_USE:
        cnt[C_UPD + AID_LVL] += 1
        _apply(P, dx, phs[0], nu1, s11)
        hph, nu = _innov(P, dx, rows[2], rows[3], NNZ, zE, phs[1])
        _apply(P, dx, phs[1], nu, hph + r)


@njit(cache=True, inline="always")
def correct_pending(acc, dx, rows):
    """The sums still being accumulated were formed with the estimate before this epoch's
    correction dx: remove its effect (z − H·dx, H of the sums), as for the magnetometer."""
    idx, h, idx2, h2 = rows
    _rows(acc, 1.0, rows)
    cN = 0.0
    cE = 0.0
    for j in range(NNZ):
        cN += h[j] * dx[idx[j]]
        cE += h2[j] * dx[idx2[j]]
    acc[A_LF] -= cN
    acc[A_LF + 1] -= cE
