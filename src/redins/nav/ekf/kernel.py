"""The filter's per-epoch loop: mechanisation, accumulation, and at filter epochs
propagation → one update per aid → feedback → output (``docs/ekf.md``).

:func:`_run` filters a block of m epochs in place; everything it carries between blocks
lives in the arrays of ``st``. One filter epoch (:func:`_filter_epoch`) runs at every
covariance interval (``cov_rate_hz``) and at every GNSS fix.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.nav.ekf import airspeed, baro, gnss, level, mag, rest
from redins.nav.ekf.core import _dcm, _emit, _feedback, _sigmas, _velocity_reset
from redins.nav.ekf.layout import (
    A_BAGE,
    A_C,
    A_FN,
    A_LNE,
    A_LT,
    A_MT,
    A_STAT,
    A_T,
    A_TIME,
    AID_BARO,
    AID_GPOS,
    AID_GVEL,
    AID_LVL,
    AID_MAG,
    AID_TAS,
    EPOCH_TOL,
    IBA,
    IBG,
    K_LVLINT,
    K_GVLAT,
    K_TCOV,
    K_VRST,
    K_USE,
    N_AIDS,
    N_SPARSE,
    NCORE,
    NX,
)
from redins.nav.ekf.propagate import N_KIN, _propagate
from redins.nav.ekf.rest import AID_ZARU, AID_ZUPT
from redins.nav.strapdown import step

MODULES = (rest,)
"""Aid modules that own their arrays (``STATE_LAYOUT``, ``PAR_LAYOUT``, ``Options``;
``layout`` module docstring): :class:`~redins.nav.ekf.filter.NavFilter` builds one
(state, par) pair per module, in this order, and :func:`_run` hands each its own."""
_REST = MODULES.index(rest)


@njit(cache=True)
def _workspace():
    """Scratch arrays of one block: C (3,3); A, Phi (NCORE,NCORE); M (N_KIN,NX); dg, dx, ph,
    ph2 (NX,); idx, h, idx2, h2 (N_SPARSE,) sparse rows; S (3,3), nu3, z3, r3 (3,); J (3,3);
    nobaro (3,)."""
    return (np.empty((3, 3)), np.empty((NCORE, NCORE)), np.empty((NCORE, NCORE)), np.empty((N_KIN, NX)),
            np.ones(NX), np.zeros(NX), np.empty(NX), np.empty(NX),
            np.zeros(N_SPARSE, dtype=np.int64), np.zeros(N_SPARSE), np.zeros(N_SPARSE, dtype=np.int64),
            np.zeros(N_SPARSE), np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3), np.empty((3, 3)),
            np.zeros(3))


@njit(cache=True, inline="always")
def _flags(par):
    """Enabled flags of the aids, in FILTER_AIDS order."""
    return (par[K_USE + AID_GPOS] > 0.0, par[K_USE + AID_GVEL] > 0.0, par[K_USE + AID_BARO] > 0.0,
            par[K_USE + AID_MAG] > 0.0, par[K_USE + AID_TAS] > 0.0, par[K_USE + AID_LVL] > 0.0,
            par[K_USE + AID_ZUPT] > 0.0, par[K_USE + AID_ZARU] > 0.0)


@njit(cache=True, inline="always")
def _filter_epoch(f, x, est, sig, model, k, inp, out, ws, use, fld, has, aux):
    """Filter epoch k: propagate the covariance over the interval, apply every aid's pending
    measurement (GNSS at its own epoch; the slow aids' latest or averaged samples), feed
    the estimate back and emit. ``has = (has_gnss_pos, has_gnss_vel)`` at this epoch;
    ``aux`` the (state, par) pairs of :data:`MODULES`."""
    P, dx, cnt, acc, par = f
    C, A, Phi, Mw, dg, _dx, ph, ph2, idx, h, idx2, h2, S, nu3, z3, r3, J, _nb = ws
    gpos, gvel, gacc = inp[5], inp[6], inp[8]
    out_nis = out[4]
    _propagate(P, x, est, acc, par, model, A, Phi, Mw, dg)
    for i in range(A_FN, A_C + 9):
        acc[i] = 0.0
    acc[A_T] = 0.0
    gws = (S, nu3, z3, r3, idx, h, ph)
    row = (idx, h, 0)
    if has[0]:
        gnss.update_position(f, x, est, model, gpos, gacc, k, out_nis, gws)
    if has[1]:
        gnss.update_velocity(f, x, gvel, gacc, k, out_nis, gws)
    baro.update(f, k, out_nis, row, ph)
    mag.update(f, k, out_nis, fld, row, ph)
    airspeed.update(f, k, out_nis, row, ph)
    if use[AID_ZUPT] or use[AID_ZARU]:
        rest.update(f, x, est, model, k, out_nis, (S, nu3, z3, r3, idx, h, ph, C),
                    (use[AID_ZUPT], use[AID_ZARU]), aux[_REST])
    rows = (idx, h, idx2, h2)
    if use[AID_LVL] and acc[A_LT] >= par[K_LVLINT] - EPOCH_TOL:
        level.update(f, x, model, k, out_nis, rows, (ph, ph2))
    elif use[AID_LVL] and acc[A_LNE] > 0.0:
        level.correct_pending(acc, dx, rows)
    mag.correct_pending(acc, dx, fld)
    if par[K_VRST] > 0.0 and (has[0] or has[1]):
        # while GNSS holds the velocity (docs/ekf.md, "The velocity reset")
        _velocity_reset(P, dx)
    _feedback(x, est, dx, model)
    _sigmas(P, x, sig, J)
    _emit(k, x, est, sig, out)


@njit(cache=True)
def _run(st, par, bn, model, coning, inp, out):
    """Filter m epochs in place.

    st = (x, prev, est, P, acc, cnt, sig, aux): strapdown state and previous increments,
    bias-type estimates (NX,), covariance (NX,NX), accumulator, counters, 1σ, and the
    (state, par) array pairs of :data:`MODULES` — carried over between blocks. par the
    parameters (``layout.PAR_LAYOUT``); bn (3,) the reference field in NED, nT; model the
    Earth model id; coning bool.

    inp = (dt, dth, dv, baro, mag, gpos, gvel, tas, gacc): dt (m,) s; dth, dv (m,3) body
    increments (rad, m/s); baro (m,) m; mag (m,3) any unit (par[K_MAGSC] nT per unit); gpos
    (m,3) lat rad, lon rad, alt m; gvel (m,3) NED m/s; tas (m,) m/s; gacc (m,3) the
    receiver's own 1σ per fix: horizontal, vertical position (m), speed (m/s); NaN = no
    sample (or no accuracy: the configured or adapted noise).

    out = (nav (m,10), sigma (m,9), bias (m,6), bias_sigma (m,6), nis (m,N_AIDS), status
    (m,) int64 aid status bits, rest (m,) float 1 while detected at rest).
    """
    x, prev, est, P, acc, cnt, sig, aux = st
    rs = aux[_REST][0]
    dt, dth, dv, baro_h, mag_m, gpos, gvel, tas, _gacc = inp
    out_nis, out_stat, out_rest = out[4], out[5], out[6]
    m = dt.shape[0]
    ws = _workspace()
    C, dx, nobaro = ws[0], ws[5], ws[17]
    use = _flags(par)
    use_gp, use_gv, use_b, use_m, use_a, use_l = use[0], use[1], use[2], use[3], use[4], use[5]
    use_rest = use[AID_ZUPT] or use[AID_ZARU]
    bN, bE, bD = bn[0], bn[1], bn[2]
    bH2 = bN * bN + bE * bE
    fld = (bN, bE, bD, bH2, math.atan2(bE, bN))
    t_cov = par[K_TCOV]
    f = (P, dx, cnt, acc, par)
    ring = par[K_GVLAT] > 0.0  # the velocity increments kept for the GNSS velocity's latency

    for k in range(m):
        dtk = dt[k]
        acc[A_TIME] += dtk
        # ---- mechanisation on bias-corrected increments: Δθ − b̂_g·dt, Δv − b̂_a·dt
        # (written out here, not in a helper: a call per epoch measured 10 % slower)
        gx = dth[k, 0] - est[IBG] * dtk
        gy = dth[k, 1] - est[IBG + 1] * dtk
        gz = dth[k, 2] - est[IBG + 2] * dtk
        ax = dv[k, 0] - est[IBA] * dtk
        ay = dv[k, 1] - est[IBA + 1] * dtk
        az = dv[k, 2] - est[IBA + 2] * dtk
        v0, v1, v2 = x[3], x[4], x[5]
        step(x, prev, gx, gy, gz, ax, ay, az, dtk, model, coning, np.nan, nobaro)
        if ring:
            gnss.record_velocity_increment(acc, x[3] - v0, x[4] - v1, x[5] - v2, dtk)
        inc = (gx, gy, gz, ax, ay, az)
        # ---- what the transition needs over the interval: T, ∫fⁿdt = Σ C·Δv, ∫C dt
        _dcm(x, C)
        acc[A_T] += dtk
        acc[A_MT] += dtk
        for r in range(3):
            acc[A_FN + r] += C[r, 0] * ax + C[r, 1] * ay + C[r, 2] * az
            for c in range(3):
                acc[A_C + 3 * r + c] += C[r, c] * dtk
        for a in range(N_AIDS):
            out_nis[k, a] = np.nan
        if use_l:
            level.accumulate(acc, par, C, tas[k], inc, dtk)
        # ---- slow aids: their latest sample or a sum over the interval
        acc[A_BAGE] += dtk
        if use_b:
            baro.accumulate(acc, x, est, baro_h[k])
        if use_m and bH2 > 0.0:
            mag.accumulate(acc, par, C, est, mag_m, k, fld)
        if use_a:
            airspeed.accumulate(acc, par, x, est, tas[k])
        if use_rest:
            rest.accumulate(rs, dth, dv, k, dtk)
        has_gp = use_gp and not (math.isnan(gpos[k, 0]) or math.isnan(gpos[k, 1]) or math.isnan(gpos[k, 2]))
        has_gv = use_gv and not (math.isnan(gvel[k, 0]) or math.isnan(gvel[k, 1]) or math.isnan(gvel[k, 2]))
        if has_gp or has_gv or acc[A_T] >= t_cov - EPOCH_TOL:
            _filter_epoch(f, x, est, sig, model, k, inp, out, ws, use, fld, (has_gp, has_gv), aux)
        else:
            _emit(k, x, est, sig, out)
        out_stat[k] = int(acc[A_STAT])
        out_rest[k] = rs[rest.R_REST]
