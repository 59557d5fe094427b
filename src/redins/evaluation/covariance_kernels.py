"""The numba kernels of the linear covariance analysis (:mod:`redins.evaluation.covariance`).

Per filter interval: the chain filter's own propagation (``ekf._propagate`` on the truth),
then Π ← ΦΠΦᵀ + Q of each source group's augmented covariance (navigation error, the
filter's bias estimates, the group's sources) — or, for the groups of constant sources,
S ← ΦS + B of their sensitivity S side by side in shared blocks; at the aids' epochs the
filter's scalar updates and the same updates of every Π and S in the closed-loop form;
outputs at the stored epochs. Units: SI (m, m/s, rad, s; Pa for the barometer, nT for the magnetometer).
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.nav import ekf as _ekf
from redins.nav.ekf.core import _downdate, _ph
from redins.nav.ekf import (
    A_C,
    A_FN,
    A_T,
    IA,
    IBA,
    IBB,
    IBG,
    IDD,
    IGP,
    IHI,
    IR,
    IV,
    IW,
    K_BARO,
    K_GP_W,
    K_GV_GM,
    K_GV_TAU,
    K_GV_W,
    K_MAG,
    NX,
)

NY = NX  # navigation error (9) + the filter's 16 bias-type estimates
NYB = NY - 2
"""Rows of a batched group's y-block (:func:`_prop_b`): y without the filter's two wind
states. The analysis has no airspeed aid (``analyse`` rejects it), so the filter's P has no
covariance between the wind and any other state, its gains on the wind are exactly zero
and a group's wind rows and columns of Π stay exactly zero: leaving them out drops only
additions of zero (the other entries are the same sums)."""
_YGP = IGP - 2
"""The GNSS position error's first row in a y-block (after the dropped wind states)."""
# state types
T_CONST, T_GM, T_RW = 0, 1, 2
# kinds: how a source enters (gyro / accelerometer fused error, or an aid's measurement only)
K_GYRO, K_ACCEL, K_AID = 0, 1, 2
# roles of aid sources (index into SourceGroup.aid)
R_GP, R_GV, R_BB, R_BW, R_HI, R_SI = 0, 3, 6, 7, 8, 11
N_ROLE = 20


# The kernels take grouped parameters (tuples of plain arrays):
#   filt  = (par, model): the chain filter's parameter vector and model (ekf._propagate)
#   traj  = (x, T, fn, ci, sig, gnss, mag, baro, kh, pw, hmag, bn, kh0, mag_n): the
#           Trajectory's arrays (see :class:`Trajectory`), mag_n as a float
#   groups = (Pis, ns, kind, sidx, ttype, dirv, tau, qi, qj, qv, nq, Wg, Wa, rgp, rgv,
#           rbaro, rmag, aid, wflag): every group, stacked and padded (:func:`_pack`)
#   src   = (kind, sidx, ttype, dirv, tau): one group's source states
#   qn    = (qi, qj, qv, nq): one group's driving-noise entries (row, column, value, count)
#   pw    = (R, nzc, M, d, Gq, V, Wx, cw, Rt, Q9): scratch of the propagation
#   tf    = (dec, gmf, fx, fI, fIx): one group's factors over the interval (_t_factors)
#   uw    = (idx, h, ph, k, hi, hv, av, kx): scratch of the scalar updates
_NNAV = 9
"""Navigation-error states δr, δv, φ at the head of X (and of the filter's state)."""


@njit(cache=True)
def _gain(Pf, idx, h, nnz, r, ph, k):
    """Filter gain k = P h/(hᵀPh + r) of a sparse scalar row; applies the update to Pf
    (the filter's own ``_ph`` and ``_downdate``: the same covariance recursion)."""
    inv = 1.0 / (_ph(Pf, idx, h, nnz, ph) + r)
    for i in range(Pf.shape[0]):
        k[i] = ph[i] * inv
    _downdate(Pf, ph, inv)


@njit(cache=True)
def _upd(Pi, n, k, hi, hv, nh, r, a, kx):
    """Π ← (I + k_X hᵀ) Π (I + k_X hᵀ)ᵀ + r k_X k_Xᵀ with k_X = (−k[0:9], k[9:25], 0), i.e.
    Π + k_X aᵀ + a k_Xᵀ + s k_X k_Xᵀ (a = Πh, s = hᵀΠh + r; only the first NY rows and
    columns change), written k_X uᵀ + u k_Xᵀ with u = a + (s/2) k_X on the NY block (two
    products an entry, bit-symmetric). Row-contiguous loops."""
    for i in range(n):
        s = 0.0
        for j in range(nh):
            s += Pi[i, hi[j]] * hv[j]
        a[i] = s
    s = r
    for j in range(nh):
        s += hv[j] * a[hi[j]]
    hs = 0.5 * s
    for i in range(NY):
        kx[i] = -k[i] if i < _NNAV else k[i]
    for i in range(NY):
        a[i] += hs * kx[i]  # u on the NY block
    for i in range(NY):
        ki = kx[i]
        ui = a[i]
        row = Pi[i]
        for j in range(NY):
            row[j] += ki * a[j] + ui * kx[j]
        for j in range(NY, n):
            row[j] += ki * a[j]
    for i in range(NY, n):
        ai = a[i]
        row = Pi[i]
        for j in range(NY):
            row[j] += ai * kx[j]


@njit(cache=True)
def _upd_s(S, ns, k, hi, hv, nh, c):
    """The closed-loop update of a constant group's sensitivity: S ← S + k_X (h_yᵀ S + h_sᵀ),
    y = [e, b̂] rows of S (NY × ns), h's entries hi ≥ NY on the sources (no noise: a constant
    group carries no white part)."""
    for j in range(ns):
        c[j] = 0.0
    for l in range(nh):
        ix = hi[l]
        v = hv[l]
        if ix < NY:
            for j in range(ns):
                c[j] += v * S[ix, j]
        else:
            c[ix - NY] += v
    for i in range(NY):
        ki = -k[i] if i < _NNAV else k[i]
        if ki != 0.0:  # (the wind's rows: no gain without an airspeed aid)
            for j in range(ns):
                S[i, j] += ki * c[j]


@njit(cache=True, inline="always")
def _bias_col(kd):
    """The filter's bias states a fused sensor error of kind kd drives (gyro: IBG, accel: IBA)."""
    return IBG if kd == K_GYRO else IBA


@njit(cache=True, inline="always")
def _nav_rows(Phi, n, sig_row, src, tf, R, nzc):
    """The nine navigation rows of the augmented transition over the interval: the filter's
    core Φ on the navigation error, −Φ on its IMU-bias estimates, and the sources' effect
    Φ_cols·dir·signal (a Gauss-Markov source by its mean over the interval, tf[1]) into R;
    their non-zero columns into nzc. Returns the number of non-zero columns."""
    kind, sidx, ttype, dirv, tau = src
    gmf = tf[1]
    ns = n - NY
    for a in range(_NNAV):
        for c in range(n):
            R[a, c] = 0.0
        for c in range(_NNAV):
            R[a, c] = Phi[a, c]
        for c in range(6):
            R[a, IBG + c] = -Phi[a, IBG + c]
    nnz = 0
    for c in range(_ekf.NCORE):
        nzc[nnz] = c
        nnz += 1
    for i in range(ns):
        kd = kind[i]
        if kd > K_ACCEL:
            continue
        fac = sig_row[sidx[i]] * gmf[i]
        if fac == 0.0:
            continue
        col = _bias_col(kd)
        d0, d1, d2 = dirv[i, 0] * fac, dirv[i, 1] * fac, dirv[i, 2] * fac
        for a in range(_NNAV):
            R[a, NY + i] = Phi[a, col] * d0 + Phi[a, col + 1] * d1 + Phi[a, col + 2] * d2
        nzc[nnz] = NY + i
        nnz += 1
    return nnz


@njit(cache=True, inline="always")
def _transition_cov(Pi, n, dg, tf, R, nzc, nnz, M, d, Rt, Q9):
    """Π ← ΦΠΦᵀ: the navigation rows R (nnz non-zero columns nzc), a diagonal transition
    elsewhere (the filter's dg on its aid states ≥ 15, 1 on its IMU-bias estimates, the
    sources' tf[0]: e^(−T/τ) on Gauss-Markov sources, 1 on constants and random walks)."""
    dec = tf[0]
    ns = n - NY
    for i in range(_NNAV, NY):
        d[i] = dg[i] if i >= _ekf.NCORE else 1.0
    for i in range(ns):
        d[NY + i] = dec[i]
    # ---- M = R Π (9 × n), along the rows of Π (each row of Π read once)
    for a in range(_NNAV):
        Ma = M[a]
        for c in range(n):
            Ma[c] = 0.0
    for l in range(nnz):
        cl = nzc[l]
        row = Pi[cl]
        for a in range(_NNAV):
            ral = R[a, cl]
            if ral != 0.0:
                Ma = M[a]
                for c in range(n):
                    Ma[c] += ral * row[c]
    # rows/cols ≥ 9: diagonal transition
    for i in range(_NNAV, n):
        di = d[i]
        row = Pi[i]
        for j in range(_NNAV, n):
            row[j] *= di * d[j]
    for a in range(_NNAV):
        for c in range(_NNAV, n):
            v = M[a, c] * d[c]
            Pi[a, c] = v
            Pi[c, a] = v
    # the navigation block M Rᵀ as a sum of outer products: independent accumulators (no
    # serial dependency chain), rows of Rᵀ contiguous in Rt
    for l in range(nnz):
        cl = nzc[l]
        for b in range(_NNAV):
            Rt[l, b] = R[b, cl]
    for a in range(_NNAV):
        for b in range(_NNAV):
            Q9[a, b] = 0.0
    for l in range(nnz):
        cl = nzc[l]
        rt = Rt[l]
        for a in range(_NNAV):
            m = M[a, cl]
            qa = Q9[a]
            for b in range(_NNAV):
                qa[b] += m * rt[b]
    for a in range(_NNAV):
        for b in range(a, _NNAV):
            v = Q9[a, b]
            Pi[a, b] = v
            Pi[b, a] = v


@njit(cache=True, inline="always")
def _white_q(Pi, ci, W, o, T, cw):
    """White sensor noise over T (s) on the three states from o (δv: 3, φ: 6):
    (∫C dt) W (∫C dt)ᵀ / T with the fused PSD W (body axes); cw (3, 3) scratch."""
    for r_ in range(3):
        for k2 in range(3):
            s = 0.0
            for k1 in range(3):
                s += ci[3 * r_ + k1] * W[k1, k2]
            cw[r_, k2] = s
    for r_ in range(3):
        for c_ in range(3):
            s = 0.0
            for k2 in range(3):
                s += cw[r_, k2] * ci[3 * c_ + k2]
            Pi[o + r_, o + c_] += s / T


@njit(cache=True)
def _t_factors(T, groups, tf):
    """The sources' factors over an interval of T (s), per group and source (exact GM / RW
    discretisation, with the integral's noise): tf = (dec: e^(−T/τ) (1 for constants and
    random walks), gmf: a Gauss-Markov state's mean over T per unit start value (else 1),
    fx (state), fI (∫x dt), fIx (their covariance) of the driving variance); computed
    once per distinct T."""
    ns, ttype, tau = groups[1], groups[4], groups[6]
    dec, gmf, fx, fI, fIx = tf
    for g in range(ns.shape[0]):
        for i in range(ns[g]):
            ti = ttype[g, i]
            if ti == T_GM:
                tu = tau[g, i]
                ex = math.exp(-T / tu)
                dec[g, i] = ex
                gmf[g, i] = tu / T * (1.0 - ex)
                fx[g, i] = 1.0 - ex * ex
                fI[g, i] = tu * tu * (2.0 * T / tu - 3.0 + 4.0 * ex - ex * ex)
                fIx[g, i] = tu * (1.0 - ex) * (1.0 - ex)
            elif ti == T_RW:
                dec[g, i], gmf[g, i] = 1.0, 1.0
                fx[g, i] = T
                fI[g, i] = T * T * T / 3.0
                fIx[g, i] = T * T / 2.0
            else:
                dec[g, i], gmf[g, i] = 1.0, 1.0
                fx[g, i], fI[g, i], fIx[g, i] = 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _source_gq(Phi, T, sig_row, src, ns, Gq):
    """Gq = Φ_cols·dir·signal / T per driven source (zero for constants and aid sources),
    through which the navigation rows see ∫x dt over T (s)."""
    kind, sidx, ttype, dirv, tau = src
    for i in range(ns):
        kd = kind[i]
        if kd > K_ACCEL or ttype[i] == T_CONST:
            for a in range(_NNAV):
                Gq[a, i] = 0.0
            continue
        f = sig_row[sidx[i]] / T
        col = _bias_col(kd)
        d0, d1, d2 = dirv[i, 0] * f, dirv[i, 1] * f, dirv[i, 2] * f
        for a in range(_NNAV):
            Gq[a, i] = Phi[a, col] * d0 + Phi[a, col + 1] * d1 + Phi[a, col + 2] * d2


@njit(cache=True, inline="always")
def _source_q(Pi, qn, src, ns, Gq, V, Wx, tf):
    """The sources' driving noise (entries qn) over the interval: on the source states and,
    through Gq, on the navigation rows (cross terms Wx, navigation block V·Gqᵀ); tf the
    group's factors (:func:`_t_factors`)."""
    qi, qj, qv, nq = qn
    kind, sidx, ttype, dirv, tau = src
    fx, fI, fIx = tf[2], tf[3], tf[4]
    for j in range(ns):
        for a in range(_NNAV):
            V[a, j] = 0.0
            Wx[a, j] = 0.0
    for e in range(nq):
        i, j, v = qi[e], qj[e], qv[e]
        if ttype[i] == T_CONST:
            continue
        Pi[NY + i, NY + j] += v * fx[i]
        vi = v * fI[i]
        vx = v * fIx[i]
        for a in range(_NNAV):
            g = Gq[a, i]
            V[a, j] += g * vi
            Wx[a, j] += g * vx
    for j in range(ns):
        if ttype[j] == T_CONST or kind[j] > K_ACCEL:
            continue
        for a in range(_NNAV):
            w = Wx[a, j]
            Pi[a, NY + j] += w
            Pi[NY + j, a] += w
            va = V[a, j]
            if va != 0.0:
                for b in range(_NNAV):
                    Pi[a, b] += va * Gq[b, j]


@njit(cache=True)
def _prop_group(Pi, n, Phi, dg, T, sig_row, ci, src, qn, Wg, Wa, wflag, tf, pw):
    """Π ← ΦΠΦᵀ + Q for one group (n = NY + its sources) over the interval T (s) (Φ: the
    filter's core transition on the navigation rows, the sources' own dynamics
    elsewhere); sig_row: the interval's signals, ci its ∫C_b→n dt (s, row-major); wflag:
    bit 0 the group has gyro, bit 1 accelerometer white noise; tf: its factors over T
    (:func:`_t_factors`)."""
    R, nzc, M, d, Gq, V, Wx, cw, Rt, Q9 = pw
    ns = n - NY
    nnz = _nav_rows(Phi, n, sig_row, src, tf, R, nzc)
    _transition_cov(Pi, n, dg, tf, R, nzc, nnz, M, d, Rt, Q9)
    if wflag & 2:
        _white_q(Pi, ci, Wa, 3, T, cw)
    if wflag & 1:
        _white_q(Pi, ci, Wg, 6, T, cw)
    if ns > 0:
        _source_gq(Phi, T, sig_row, src, ns, Gq)
        _source_q(Pi, qn, src, ns, Gq, V, Wx, tf)


@njit(cache=True)
def _prop_const(S, ns, Ab, Phi, dg, sig_row, src, C):
    """S ← A S + B over one interval for a group of constant sources: the navigation rows
    by Ā (``Ab``, :func:`_nav_rows_b`: the filter's core Φ, −Φ on its IMU-bias estimates)
    plus the sources' effect Φ_cols·dir·signal, the aid-state rows by the filter's
    diagonal dg. The same transition as :func:`_prop_group`'s on Π = [[S P0 Sᵀ, S P0],
    [P0 Sᵀ, P0]] (constants neither decay nor are driven), at O(NY·ns) instead of O(n²)."""
    kind, sidx, ttype, dirv, tau = src
    _rows_times(C, Ab, S, _ekf.NCORE, ns)
    for j in range(ns):
        kd = kind[j]
        if kd > K_ACCEL:
            continue
        fac = sig_row[sidx[j]]
        if fac == 0.0:
            continue
        col = _bias_col(kd)
        d0, d1, d2 = dirv[j, 0] * fac, dirv[j, 1] * fac, dirv[j, 2] * fac
        for a in range(_NNAV):
            C[a, j] += Phi[a, col] * d0 + Phi[a, col + 1] * d1 + Phi[a, col + 2] * d2
    for a in range(_NNAV):
        for j in range(ns):
            S[a, j] = C[a, j]
    for i in range(_ekf.NCORE, NY):
        di = dg[i]
        if di != 1.0:
            for j in range(ns):
                S[i, j] *= di


@njit(cache=True)
def _store_const(out, sl, g0, cg, khj, kh0, pwj, C):
    """Output slot sl of the constant groups (out_P index g0 + g): S_nav P0 S_navᵀ over the
    group's columns of its block, and the barometric altitude error variance of its
    barometer sources (the white parts are in their companion groups); the group's logical
    columns read from S's shared ones through cg[13]."""
    out_P, out_vb = out[1], out[3]
    Ss, P0s, gb, go, gn, gaid, cmap = cg[0], cg[7], cg[9], cg[10], cg[11], cg[12], cg[13]
    for g in range(gb.shape[0]):
        S, P0, o, ns, cm = Ss[gb[g]], P0s[gb[g]], go[g], gn[g], cmap[gb[g]]
        for a in range(_NNAV):
            for j in range(ns):
                v = 0.0
                for l in range(ns):
                    v += S[a, cm[o + l]] * P0[o + l, o + j]
                C[a, j] = v
        for a in range(_NNAV):
            for b_ in range(a, _NNAV):
                v = 0.0
                for j in range(ns):
                    v += C[a, j] * S[b_, cm[o + j]]
                out_P[g0 + g, sl, a, b_] = v
                out_P[g0 + g, sl, b_, a] = v
        ib = gaid[g, R_BB]
        iw = gaid[g, R_BW]
        cb = khj - kh0
        cw = khj * pwj
        v = 0.0
        if ib >= 0:
            v += cb * cb * P0[o + ib, o + ib]
        if iw >= 0:
            v += cw * cw * P0[o + iw, o + iw]
        if ib >= 0 and iw >= 0:
            v += 2.0 * cb * cw * P0[o + ib, o + iw]
        out_vb[g0 + g, sl] = v


@njit(cache=True, inline="always")
def _group_src(groups, g):
    """The src tuple of group g."""
    return groups[2][g], groups[3][g], groups[4][g], groups[5][g], groups[6][g]


@njit(cache=True, inline="always")
def _group_qn(groups, g):
    """The qn tuple of group g."""
    return groups[7][g], groups[8][g], groups[9][g], groups[10][g]


@njit(cache=True, inline="always")
def _gp_row(aidg, a, hi, hv):
    """The augmented row of the GNSS position update on axis a; returns its length."""
    hi[0], hv[0] = a, 1.0
    hi[1], hv[1] = IGP + a, 1.0
    nh = 2
    if aidg[R_GP + a] >= 0:
        hi[nh], hv[nh] = NY + aidg[R_GP + a], -1.0
        nh += 1
    return nh


@njit(cache=True, inline="always")
def _gv_row(aidg, a, hi, hv):
    """The augmented row of the GNSS velocity update on axis a; returns its length."""
    hi[0], hv[0] = 3 + a, 1.0
    nh = 1
    if aidg[R_GV + a] >= 0:
        hi[nh], hv[nh] = NY + aidg[R_GV + a], -1.0
        nh += 1
    return nh


@njit(cache=True)
def _gnss_updates(Pf, par, groups, uw, dt_gv, cg, cw, bt, bw, gc):
    """A GNSS fix: 3 position and 3 velocity scalar updates of the filter (the velocity's
    Gauss-Markov variance inflated for the time dt_gv s since the last fix), of every
    group's Π and of every constant group's sensitivity S (cg, scratch cw), one after the
    other; the batched groups get the fix's six updates at once (:func:`_fix_b`, the
    filter's gains kept in gc[0])."""
    Pis, ns, aid, rgp, rgv = groups[0], groups[1], groups[17], groups[13], groups[14]
    idx, h, ph, k, hi, hv, av, kx = uw
    G = Pis.shape[0]
    KX = gc[0]
    for a in range(3):
        idx[0], h[0] = IR + a, 1.0
        idx[1], h[1] = IGP + a, -1.0
        _gain(Pf, idx, h, 2, par[K_GP_W + a] ** 2, ph, k)
        for g in range(G):
            nh = _gp_row(aid[g], a, hi, hv)
            _upd(Pis[g], NY + ns[g], k, hi, hv, nh, rgp[g, a], av, kx)
        for g in range(cg[0].shape[0]):
            nh = _gp_row(cg[8][g], a, hi, hv)
            _upd_s(cg[0][g], cg[1][g], k, hi, hv, nh, cw[1])
        for i in range(NYB):
            KX[a, i] = -k[i] if i < _NNAV else k[_yx(i)]
    infl = 1.0
    if par[K_GV_TAU] > 0.0 and dt_gv > 0.0:
        infl = max(1.0, 2.0 * par[K_GV_TAU] / dt_gv)
    for a in range(3):
        idx[0], h[0] = IV + a, 1.0
        _gain(Pf, idx, h, 1, par[K_GV_W + a] ** 2 + par[K_GV_GM + a] ** 2 * infl, ph, k)
        for g in range(G):
            nh = _gv_row(aid[g], a, hi, hv)
            _upd(Pis[g], NY + ns[g], k, hi, hv, nh, rgv[g, a], av, kx)
        for g in range(cg[0].shape[0]):
            nh = _gv_row(cg[8][g], a, hi, hv)
            _upd_s(cg[0][g], cg[1][g], k, hi, hv, nh, cw[1])
        for i in range(NYB):
            KX[3 + a, i] = -k[i] if i < _NNAV else k[_yx(i)]
    if bt[3].shape[0] > 0:
        _fix_b(bt, gc)


@njit(cache=True, inline="always")
def _baro_row(aidg, khj, kh0, pwj, hi, hv):
    """The augmented row of the barometer update; returns its length."""
    hi[0], hv[0] = 2, -1.0
    hi[1], hv[1] = IBB, 1.0
    nh = 2
    if aidg[R_BB] >= 0:
        hi[nh], hv[nh] = NY + aidg[R_BB], -(khj - kh0)
        nh += 1
    if aidg[R_BW] >= 0:
        hi[nh], hv[nh] = NY + aidg[R_BW], -khj * pwj
        nh += 1
    return nh


@njit(cache=True)
def _baro_update(Pf, par, groups, uw, khj, kh0, pwj, cg, cw, bt, bw):
    """The barometer's scalar update (the latest sample of the interval, at its end) of the
    filter, of every group's Π and of every constant group's S; khj, kh0: dh/dp (m/Pa) now
    and at the alignment, pwj: p(h)/p0."""
    Pis, ns, aid, rbaro = groups[0], groups[1], groups[17], groups[15]
    idx, h, ph, k, hi, hv, av, kx = uw
    idx[0], h[0] = IR + 2, -1.0
    idx[1], h[1] = IBB, -1.0
    _gain(Pf, idx, h, 2, par[K_BARO] ** 2, ph, k)
    for g in range(Pis.shape[0]):
        nh = _baro_row(aid[g], khj, kh0, pwj, hi, hv)
        _upd(Pis[g], NY + ns[g], k, hi, hv, nh, rbaro[g] * khj * khj, av, kx)
    for g in range(cg[0].shape[0]):
        nh = _baro_row(cg[8][g], khj, kh0, pwj, hi, hv)
        _upd_s(cg[0][g], cg[1][g], k, hi, hv, nh, cw[1])
    if bt[3].shape[0] > 0:
        hyi, hyv, hri, hrv, rr = bw[18], bw[19], bw[20], bw[21], bw[17]
        hyi[0], hyv[0], hyi[1], hyv[1] = 2, -1.0, IBB, 1.0
        hri[0], hrv[0], hri[1], hrv[1] = R_BB, -(khj - kh0), R_BW, -khj * pwj
        for g in range(bt[3].shape[0]):
            rr[g] = bt[18][g] * khj * khj
        _upd_b(bt, bw, k, hyi, hyv, 2, hri, hrv, 2)


@njit(cache=True, inline="always")
def _mag_row(aidg, hm0, hm1, hm2, h0, h1, hmj, hi, hv):
    """The augmented row of the magnetometer's heading update (hm: dψ/d hard iron, h0, h1:
    dψ/dφ_N, φ_E; hmj[3 + 3a + b]: dψ/d soft-iron element (a, b), all interval means);
    returns its length."""
    hi[0], hv[0] = 6, h0
    hi[1], hv[1] = 7, h1
    hi[2], hv[2] = 8, -1.0
    hi[3], hv[3] = IHI, -hm0
    hi[4], hv[4] = IHI + 1, -hm1
    hi[5], hv[5] = IHI + 2, -hm2
    hi[6], hv[6] = IDD, -1.0
    nh = 7
    hm = (hm0, hm1, hm2)
    for a in range(3):
        if aidg[R_HI + a] >= 0:
            hi[nh], hv[nh] = NY + aidg[R_HI + a], hm[a]
            nh += 1
        for b_ in range(3):
            if aidg[R_SI + 3 * a + b_] >= 0:
                hi[nh], hv[nh] = NY + aidg[R_SI + 3 * a + b_], hmj[3 + 3 * a + b_]
                nh += 1
    return nh


@njit(cache=True)
def _mag_update(Pf, par, groups, uw, hmj, bn, mag_n, cg, cw, bt, bw):
    """The magnetometer's heading update (mag_n samples averaged) of the filter, of every
    group's Π and of every constant group's S; bn (3,) the reference field NED nT, hmj
    (12,) the row's attitude-dependent entries averaged over the update's samples along
    the truth (``Trajectory.hmag``: dψ/d hard iron, then dψ/d soft iron), as the chain's
    mean residual has them (``ekf.mag``: the mean of its per-sample rows)."""
    Pis, ns, aid, rmag = groups[0], groups[1], groups[17], groups[16]
    idx, h, ph, k, hi, hv, av, kx = uw
    bN, bE, bD = bn[0], bn[1], bn[2]
    bH2 = bN * bN + bE * bE
    hm0, hm1, hm2 = hmj[0], hmj[1], hmj[2]
    idx[0], h[0] = IA, bN * bD / bH2
    idx[1], h[1] = IA + 1, bE * bD / bH2
    idx[2], h[2] = IA + 2, -1.0
    idx[3], h[3] = IHI, hm0
    idx[4], h[4] = IHI + 1, hm1
    idx[5], h[5] = IHI + 2, hm2
    idx[6], h[6] = IDD, 1.0
    _gain(Pf, idx, h, 7, par[K_MAG] ** 2 / bH2 / mag_n, ph, k)
    h0, h1 = bN * bD / bH2, bE * bD / bH2
    for g in range(Pis.shape[0]):
        nh = _mag_row(aid[g], hm0, hm1, hm2, h0, h1, hmj, hi, hv)
        _upd(Pis[g], NY + ns[g], k, hi, hv, nh, rmag[g] / bH2 / mag_n, av, kx)
    for g in range(cg[0].shape[0]):
        nh = _mag_row(cg[8][g], hm0, hm1, hm2, h0, h1, hmj, hi, hv)
        _upd_s(cg[0][g], cg[1][g], k, hi, hv, nh, cw[1])
    if bt[3].shape[0] > 0:
        hyi, hyv, hri, hrv, rr = bw[18], bw[19], bw[20], bw[21], bw[17]
        hyi[0], hyv[0], hyi[1], hyv[1], hyi[2], hyv[2] = 6, h0, 7, h1, 8, -1.0
        hyi[3], hyv[3], hyi[4], hyv[4], hyi[5], hyv[5] = IHI, -hm0, IHI + 1, -hm1, IHI + 2, -hm2
        hyi[6], hyv[6] = IDD, -1.0
        hm = (hm0, hm1, hm2)
        nr = 0
        for a in range(3):
            hri[nr], hrv[nr] = R_HI + a, hm[a]
            nr += 1
            for b_ in range(3):
                hri[nr], hrv[nr] = R_SI + 3 * a + b_, hmj[3 + 3 * a + b_]
                nr += 1
        for g in range(bt[3].shape[0]):
            rr[g] = bt[19][g] / bH2 / mag_n
        _upd_b(bt, bw, k, hyi, hyv, 7, hri, hrv, nr)


@njit(cache=True)
def _store(out, sl, Pf, groups, khj, kh0, pwj):
    """Output slot sl: the filter's and every group's navigation-error covariance, and the
    groups' barometric altitude error variance e_b = (kh − kh0) b + kh·pw·w (+ the
    sample's noise), m²."""
    out_slot, out_P, out_Pf, out_vb = out
    Pis, aid, rbaro = groups[0], groups[17], groups[15]
    for a in range(_NNAV):
        for b_ in range(_NNAV):
            out_Pf[sl, a, b_] = Pf[a, b_]
    for g in range(Pis.shape[0]):
        P = Pis[g]
        for a in range(_NNAV):
            for b_ in range(_NNAV):
                out_P[g, sl, a, b_] = P[a, b_]
        v = rbaro[g] * khj * khj
        ib = aid[g, R_BB]
        iw = aid[g, R_BW]
        cb = khj - kh0
        cw = khj * pwj
        if ib >= 0:
            v += cb * cb * P[NY + ib, NY + ib]
        if iw >= 0:
            v += cw * cw * P[NY + iw, NY + iw]
        if ib >= 0 and iw >= 0:
            v += 2.0 * cb * cw * P[NY + ib, NY + iw]
        out_vb[g, sl] = v


_N_HMAX = 8
"""Non-zero entries of the filter's longest measurement row (the magnetometer's: 7)."""
_N_HIMAX = 32
"""Non-zero entries of the longest augmented measurement row (magnetometer + hard and
soft iron: 7 + 3 + 9)."""


@njit(cache=True)
def _run(Pf, filt, traj, groups, out, cg, bt):
    """Every interval: the filter's propagation (``ekf._propagate`` on the truth), then
    each group's Π; at GNSS epochs position and velocity (3 + 3 scalar updates), the
    barometer every epoch, the magnetometer at its epochs; outputs at out_slot ≥ 0.

    Pf: the filter's covariance (NX, NX), updated; filt, traj, groups: see above; out =
    (out_slot (n,) int, out_P (G + Gc, m, 9, 9), out_Pf (m, 9, 9), out_vb (G + Gc, m)),
    written; cg = (S (B, NY, nsc), ns, kind, sidx, ttype, dirv, tau, P0 (B, nsl, nsl), aid
    (B, N_ROLE), gb, go, gn (Gc,), gaid (Gc, N_ROLE), cmap (B, nsl)): the groups of constant
    sources in B blocks of side-by-side columns (a column's sensitivity does not depend on
    the others; a column shared by several sources carried once), carried as their
    sensitivity S (updated); group g is logical columns go..go+gn of block gb (S's columns
    cmap[gb, go..]), gaid its aid indices from go; its outputs after the G groups and the F
    batched ones;
    bt: the batched groups (see above, _prop_b), outputs after the G groups."""
    par, model = filt
    x, T, fn, ci, sig, gnss, mag, baro, kh, pw, hmag, bn, kh0, mag_n = traj
    Pis, ns = groups[0], groups[1]
    Wg, Wa, wflag = groups[11], groups[12], groups[18]
    out_slot = out[0]
    nint = T.shape[0]
    G = Pis.shape[0]
    nmax = Pis.shape[1]
    nsm = nmax - NY
    acc = np.zeros(_ekf.N_ACC)
    est = np.zeros(NX)
    A = np.empty((_ekf.NCORE, _ekf.NCORE))
    Phi = np.empty((_ekf.NCORE, _ekf.NCORE))
    Mw = np.empty((_NNAV, NX))
    dg = np.ones(NX)
    pws = (np.zeros((_NNAV, nmax)), np.zeros(nmax, dtype=np.int64), np.zeros((_NNAV, nmax)), np.ones(nmax),
           np.zeros((_NNAV, nmax)), np.zeros((_NNAV, nmax)), np.zeros((_NNAV, nmax)), np.zeros((3, 3)),
           np.zeros((nmax, _NNAV)), np.zeros((_NNAV, _NNAV)))
    tf = (np.ones((G, nsm)), np.ones((G, nsm)), np.zeros((G, nsm)), np.zeros((G, nsm)), np.zeros((G, nsm)))
    uw = (np.zeros(_N_HMAX, dtype=np.int64), np.zeros(_N_HMAX), np.empty(NX), np.empty(NX),
          np.zeros(_N_HIMAX, dtype=np.int64), np.zeros(_N_HIMAX), np.empty(nmax), np.empty(NY))
    Gc = cg[0].shape[0]
    nsc = max(cg[0].shape[2], cg[7].shape[1])  # S's columns, the groups' logical ones
    cw = (np.zeros((_NNAV, nsc)), np.zeros(nsc))
    F = bt[3].shape[0]
    ncb = bt[1].shape[1]
    tfb = (np.ones(ncb), np.ones(ncb), np.zeros(ncb), np.zeros(ncb), np.zeros(ncb))
    bw = tfb + (np.zeros((_NNAV, ncb)), np.zeros((ncb, _NNAV)), np.zeros((_NNAV, ncb)), np.zeros((ncb, _NNAV)),
                np.zeros((ncb, _NNAV)), np.zeros((_NNAV, F * NYB)), np.zeros((F, NYB)),
                np.zeros((F, NYB)), np.zeros(ncb), np.zeros(NYB), np.zeros((_NNAV, _ekf.NCORE)), np.zeros((3, 3)),
                np.zeros(F), np.zeros(_N_HMAX, dtype=np.int64), np.zeros(_N_HMAX), np.zeros(_N_HIMAX, dtype=np.int64),
                np.zeros(_N_HIMAX), np.zeros((_ekf.NCORE, F * _NNAV)), np.zeros((ncb, _NNAV)), np.zeros((ncb, NYB)),
                np.zeros((_NNAV, F * _NNAV)), np.ones(NYB))
    gc = (np.zeros((_NFIX, NYB)), np.zeros((_NFIX, NYB)), np.zeros((_NFIX, NYB)), np.zeros((_NFIX, ncb)),
          np.zeros((_NFIX, F * NYB)), np.zeros((_NFIX, _NFIX)))  # the GNSS fix of the batched groups
    t_last_gv = -1e30
    tnow = 0.0
    t_f = -1.0  # the interval length tf was computed for
    for j in range(nint):
        Tj = T[j]
        tnow += Tj
        if Tj != t_f:
            _t_factors(Tj, groups, tf)
            _t_factors_b(Tj, bt[7], bt[9], tfb)
            t_f = Tj
        acc[A_T] = Tj
        for c in range(3):
            acc[A_FN + c] = fn[j, c]
        for c in range(9):
            acc[A_C + c] = ci[j, c]
        xr = x[j]
        _ekf._propagate(Pf, xr, est, acc, par, model, A, Phi, Mw, dg)
        _nav_rows_b(bw[15], Phi, _ekf.NCORE)  # Ā of this interval, for the batched and the constant groups
        for g in range(G):
            _prop_group(Pis[g], NY + ns[g], Phi, dg, Tj, sig[j], ci[j], _group_src(groups, g), _group_qn(groups, g),
                        Wg[g], Wa[g], wflag[g], (tf[0][g], tf[1][g], tf[2][g], tf[3][g], tf[4][g]), pws)
        if F > 0:
            _prop_b(bt, bw, Phi, dg, Tj, sig[j], ci[j])
        for g in range(Gc):
            _prop_const(cg[0][g], cg[1][g], bw[15], Phi, dg, sig[j], (cg[2][g], cg[3][g], cg[4][g], cg[5][g], cg[6][g]),
                        cw[0])
        if gnss[j] > 0.0:
            gap = tnow - t_last_gv
            t_last_gv = tnow
            _gnss_updates(Pf, par, groups, uw, gap, cg, cw, bt, bw, gc)
        if baro[j] > 0.0:
            _baro_update(Pf, par, groups, uw, kh[j], kh0, pw[j], cg, cw, bt, bw)
        if mag[j] > 0.0:
            _mag_update(Pf, par, groups, uw, hmag[j], bn, mag_n, cg, cw, bt, bw)
        if F > 0:
            _mirror_b(bt[0], F)
        sl = out_slot[j]
        if sl >= 0:
            _store(out, sl, Pf, groups, kh[j], kh0, pw[j])
            _store_b(out, sl, G, bt, kh[j], kh0, pw[j])
            _store_const(out, sl, G + F, cg, kh[j], kh0, pw[j], cw[0])




# =========================================================================================
# the batched form of the groups with driven sources (factor=True)
# =========================================================================================
# Every such group g splits its augmented Π into Y_g (NYB × NYB: navigation error and the
# filter's estimates but the wind's two, always zero here: see NYB), X_g (NYB × n_g: their
# covariance with the group's sources) and S_g (n_g × n_g). The transition and the gains
# on y are the same for every group, so the groups are stacked: Y as one (NYB, F·NYB)
# array (row i of every group side by side: the products with the filter's Φ run along one
# long row for all groups at once), X as the columns of all groups side by side (NYB, NC),
# S (NC, NC) block-diagonal. The scalar updates touch only the upper triangle of each Y_g
# (i ≤ j: half the products of the full form); the lower triangle of the rows the next
# propagation reads (the NCORE rows Φ mixes) is restored once per epoch (_mirror_b).
#   bt = (Y, X, S, ns, off, kind, sidx, ttype, dirv, tau, qi, qj, qv, Wg, Wa, wflag, rgp,
#         rgv, rbaro, rmag, aid, gimu): groups' counts and first columns (F,), per column
#         kind, sidx, ttype, dirv (NC, 3), tau; driving-noise entries (global columns); the
#         white parts per group; aid (F, N_ROLE) global column of each aid role (−1: none);
#         gimu (F,) 1 where the group has inertial sources; spr, spc: S's non-zero pattern
#         (rows and columns, in row order)
#   bw = (dec, gmf, fx, fI, fIx (NC,), B (9, NC), Gqᵀ (NC, 9), Wn (9, NC), Vᵀ, Wxᵀ (NC, 9),
#         M (9, F·NYB), a, u (F, NYB), asv (NC,), kx (NYB,), Ab (9, NCORE), cw
#         (3, 3), rr (F,), and the update's rows: hyi, hyv (on y), hri, hrv (aid roles and
#         values); MT (NCORE, F·9): M's navigation columns transposed, Bᵀ (NC, 9), Zᵀ (NC, NYB),
#         R9 (9, F·9), dgy (NYB,): y's diagonal transition); the products are written as sums
#         of contiguous rows (independent accumulators), not as dot products (one serial
#         dependency chain each)


@njit(cache=True, inline="always")
def _yx(i):
    """The filter's state index of y-block row i (:data:`NYB`: the wind states skipped)."""
    return i if i < IW else i + 2


@njit(cache=True)
def _t_factors_b(T, ttype, tau, tfb):
    """:func:`_t_factors` per column of the batched groups (T in s)."""
    dec, gmf, fx, fI, fIx = tfb
    for i in range(ttype.shape[0]):
        ti = ttype[i]
        if ti == T_GM:
            tu = tau[i]
            ex = math.exp(-T / tu)
            dec[i] = ex
            gmf[i] = tu / T * (1.0 - ex)
            fx[i] = 1.0 - ex * ex
            fI[i] = tu * tu * (2.0 * T / tu - 3.0 + 4.0 * ex - ex * ex)
            fIx[i] = tu * (1.0 - ex) * (1.0 - ex)
        elif ti == T_RW:
            dec[i], gmf[i] = 1.0, 1.0
            fx[i] = T
            fI[i] = T * T * T / 3.0
            fIx[i] = T * T / 2.0
        else:
            dec[i], gmf[i] = 1.0, 1.0
            fx[i], fI[i], fIx[i] = 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _nav_rows_b(Ab, Phi, nco):
    """Ā: the navigation rows of the filter's transition on y, Φ on e, −Φ on the IMU-bias
    estimates."""
    for a in range(_NNAV):
        for c in range(_NNAV):
            Ab[a, c] = Phi[a, c]
        for c in range(_NNAV, nco):
            Ab[a, c] = -Phi[a, c]


@njit(cache=True, inline="always")
def _source_cols_b(bt, B, BT, GqT, Phi, gmf, T, sig_row):
    """The sources' columns of the navigation rows: B (and Bᵀ) by the mean over T, Gqᵀ of
    ∫x dt / T."""
    kind, sidx, ttype, dirv = bt[5], bt[6], bt[7], bt[8]
    for c in range(bt[1].shape[1]):
        kd = kind[c]
        if kd > K_ACCEL:
            for a in range(_NNAV):
                B[a, c] = 0.0
                BT[c, a] = 0.0
                GqT[c, a] = 0.0
            continue
        col = _bias_col(kd)
        sg = sig_row[sidx[c]]
        d0, d1, d2 = dirv[c, 0] * sg, dirv[c, 1] * sg, dirv[c, 2] * sg
        gm = gmf[c]
        gq = 0.0 if ttype[c] == T_CONST else 1.0 / T
        for a in range(_NNAV):
            v = Phi[a, col] * d0 + Phi[a, col + 1] * d1 + Phi[a, col + 2] * d2
            B[a, c] = v * gm
            BT[c, a] = v * gm
            GqT[c, a] = v * gq


@njit(cache=True, inline="always")
def _rows_times(out, Ab, A, nco, n):
    """out[a, :n] = Σ_k Ā[a, k] A[k, :n] for the navigation rows a (nco = NCORE columns of
    Ā). Each entry's sum runs over k in order with the count a compile-time constant, so
    the k loop unrolls and the q loop vectorises: NCORE products per store of out instead of
    a load and a store of out per product (the same sum, in the same order, as adding the
    rows of A one by one; the zeros of Ā add exact zeros)."""
    for a in range(_NNAV):
        for q in range(n):
            s = 0.0
            for k in range(_ekf.NCORE):
                s += Ab[a, k] * A[k, q]
            out[a, q] = s


@njit(cache=True, inline="always")
def _cross_b(bt, ZT, Wn, BT, dgy):
    """Zᵀ of Z = Ā X + B̃ S (X's rows below the navigation ones: decayed by dgy); Wn = Ā X.
    Written transposed (NC, NYB), the rows the sources' terms run along
    (:func:`_source_terms_b`), so B̃ S adds contiguous nine-entry rows of B̃ᵀ; over S's
    non-zero pattern only (bt[22], bt[23]: fixed, see :func:`_decay_b`), the entries in the
    order of the dense loop (row, then column)."""
    X, S, spr, spc = bt[1], bt[2], bt[22], bt[23]
    nc = X.shape[1]
    for c in range(nc):
        for a in range(_NNAV):
            ZT[c, a] = Wn[a, c]
        for i in range(_NNAV, NYB):
            ZT[c, i] = dgy[i] * X[i, c]
    for e in range(spr.shape[0]):
        r, c = spr[e], spc[e]
        s = S[r, c]
        for a in range(_NNAV):
            ZT[c, a] += BT[r, a] * s


@njit(cache=True, inline="always")
def _ayat_b(Y, M, Ab, dgy, MT, R9, F, nco):
    """Y ← Ā Y Āᵀ of every group (upper triangle), M = Ā Y given. The navigation block as
    R9 = Ā (M's navigation columns)ᵀ: one sum of rows of F·9 entries for all groups at once
    (R9[b, 9g + a] = Σ_k Ā[b, k] M[a, k] = (Ā Y_g Āᵀ)[a, b], the same sum in the same order
    as the row-by-row product); MT (NCORE, F·9), R9 (9, F·9) scratch."""
    for g in range(F):
        base = g * NYB
        for a in range(_NNAV):
            Ma = M[a]
            for k in range(nco):
                MT[k, g * _NNAV + a] = Ma[base + k]
    _rows_times(R9, Ab, MT, nco, F * _NNAV)
    for g in range(F):
        base = g * NYB
        for a in range(_NNAV):
            for b_ in range(a, _NNAV):
                Y[a, base + b_] = R9[b_, g * _NNAV + a]
            for j in range(_NNAV, NYB):
                Y[a, base + j] = M[a, base + j] * dgy[j]
        for i in range(_NNAV, NYB):
            di = dgy[i]
            row = Y[i]
            for j in range(max(i, nco), NYB):
                row[base + j] *= di * dgy[j]


@njit(cache=True, inline="always")
def _source_terms_b(bt, B, BT, ZT, Wn):
    """The sources through the navigation rows: Y += W B̃ᵀ + B̃ Zᵀ on the upper triangle,
    the rows whole (a fixed length the compiler vectorises; below the diagonal of the
    navigation block only scratch, restored by :func:`_mirror_b`)."""
    Y, ns, off, gimu = bt[0], bt[3], bt[4], bt[21]
    for g in range(ns.shape[0]):
        if gimu[g] == 0:
            continue
        base = g * NYB
        o, n = off[g], ns[g]
        for i in range(_NNAV):
            for c in range(o, o + n):
                bic = B[i, c]
                if bic != 0.0:
                    for j in range(NYB):
                        Y[i, base + j] += bic * ZT[c, j]
                w = Wn[i, c]
                if w != 0.0:
                    for j in range(_NNAV):
                        Y[i, base + j] += w * BT[c, j]


@njit(cache=True, inline="always")
def _decay_b(bt, ZT, dec):
    """X ← Z D (Z given as ZT = Zᵀ), S ← D S D (D the sources' decay over the interval). S
    keeps its pattern: zeros decay to zero, the driving noise adds on its own entries and
    the updates leave S alone, so its non-zeros (bt[22], bt[23]: the union of P0's and Q's)
    are all there is."""
    X, S, spr, spc = bt[1], bt[2], bt[22], bt[23]
    for i in range(NYB):
        for c in range(X.shape[1]):
            X[i, c] = ZT[c, i] * dec[c]
    for e in range(spr.shape[0]):
        r, c = spr[e], spc[e]
        S[r, c] *= dec[r] * dec[c]


@njit(cache=True, inline="always")
def _driving_b(bt, V, Wx, GqT, fx, fI, fIx):
    """The sources' driving noise (as :func:`_source_q`): into S, X and Y (the navigation
    block's rows whole, as in :func:`_source_terms_b`). V, Wx (NC, 9) transposed scratch:
    each entry's nine navigation terms along one contiguous row."""
    Y, X, S, ns, off = bt[0], bt[1], bt[2], bt[3], bt[4]
    kind, ttype = bt[5], bt[7]
    qi, qj, qv, gimu = bt[10], bt[11], bt[12], bt[21]
    for c in range(X.shape[1]):
        for a in range(_NNAV):
            V[c, a] = 0.0
            Wx[c, a] = 0.0
    for e in range(qi.shape[0]):
        i, j, v = qi[e], qj[e], qv[e]
        if ttype[i] == T_CONST:
            continue
        S[i, j] += v * fx[i]
        vi = v * fI[i]
        vx = v * fIx[i]
        for a in range(_NNAV):
            gq = GqT[i, a]
            V[j, a] += gq * vi
            Wx[j, a] += gq * vx
    for g in range(ns.shape[0]):
        if gimu[g] == 0:
            continue
        base = g * NYB
        o, n = off[g], ns[g]
        for j in range(o, o + n):
            if ttype[j] == T_CONST or kind[j] > K_ACCEL:
                continue
            for a in range(_NNAV):
                X[a, j] += Wx[j, a]
                va = V[j, a]
                if va != 0.0:
                    for b_ in range(_NNAV):
                        Y[a, base + b_] += va * GqT[j, b_]


@njit(cache=True, inline="always")
def _prop_b(bt, bw, Phi, dg, T, sig_row, ci):
    """Π_g ← ΦΠ_gΦᵀ + Q_g of every batched group over the interval T (s): the same
    transition and noise as :func:`_prop_group`, on (Y, X, S). Reads the full rows < NCORE
    of Y, writes the upper triangle (the navigation block's lower one is left as scratch:
    the epoch ends with :func:`_mirror_b`). Ā (bw[15]) is the caller's, of this interval's Φ."""
    Y, X, ns = bt[0], bt[1], bt[3]
    Wg, Wa, wflag = bt[13], bt[14], bt[15]
    dec, gmf, fx, fI, fIx, B, GqT, Wn, VT, WxT, M = (bw[0], bw[1], bw[2], bw[3], bw[4], bw[5], bw[6], bw[7],
                                                      bw[8], bw[9], bw[10])
    Ab, cw, MT, BT, ZT, R9, dgy = bw[15], bw[16], bw[22], bw[23], bw[24], bw[25], bw[26]
    F = ns.shape[0]
    nco = _ekf.NCORE
    for i in range(NYB):  # the y-block's diagonal transition (1 on the dense NCORE rows)
        dgy[i] = dg[_yx(i)] if i >= nco else 1.0
    _source_cols_b(bt, B, BT, GqT, Phi, gmf, T, sig_row)
    _rows_times(M, Ab, Y, nco, F * NYB)  # M = Ā Y on the navigation rows, all groups along one row
    _rows_times(Wn, Ab, X, nco, X.shape[1])  # Wn = Ā X
    _cross_b(bt, ZT, Wn, BT, dgy)
    _ayat_b(Y, M, Ab, dgy, MT, R9, F, nco)
    _source_terms_b(bt, B, BT, ZT, Wn)
    _decay_b(bt, ZT, dec)
    # white sensor noise
    for g in range(F):
        base = g * NYB
        if wflag[g] & 2:
            _white_qb(Y, base, ci, Wa[g], 3, T, cw)
        if wflag[g] & 1:
            _white_qb(Y, base, ci, Wg[g], 6, T, cw)
    _driving_b(bt, VT, WxT, GqT, fx, fI, fIx)


@njit(cache=True, inline="always")
def _white_qb(Y, base, ci, W, o, T, cw):
    """:func:`_white_q` on the batched Y of the group at column base (upper triangle)."""
    for r_ in range(3):
        for k2 in range(3):
            s = 0.0
            for k1 in range(3):
                s += ci[3 * r_ + k1] * W[k1, k2]
            cw[r_, k2] = s
    for r_ in range(3):
        for c_ in range(r_, 3):
            s = 0.0
            for k2 in range(3):
                s += cw[r_, k2] * ci[3 * c_ + k2]
            Y[o + r_, base + o + c_] += s / T


@njit(cache=True, inline="always")
def _upd_b(bt, bw, k, hyi, hyv, nhy, hri, hrv, nr):
    """The closed-loop scalar update (filter gain k, NX) of every batched group: the row
    h on y (hyi, hyv: nhy entries, the same for every group) and on the aid sources (roles
    hri, values hrv: nr entries, through each group's aid table), the true noise variance
    rr[g] (bw[17]). Π + k_X aᵀ + a k_Xᵀ + s k_X k_Xᵀ as in :func:`_upd`, with the Y block
    on its upper triangle."""
    Y, X, S, ns, off, aid = bt[0], bt[1], bt[2], bt[3], bt[4], bt[20]
    av, u, asv, kx, rr = bw[11], bw[12], bw[13], bw[14], bw[17]
    F = ns.shape[0]
    nc = X.shape[1]
    for i in range(NYB):
        kx[i] = -k[i] if i < _NNAV else k[_yx(i)]
    # a_s = X_yᵀ h_y of every group's sources in one pass along X's rows (h_y is common)
    for c in range(nc):
        asv[c] = 0.0
    for l in range(nhy):
        h = hyi[l]
        v = hyv[l]
        for c in range(nc):
            asv[c] += v * X[h, c]
    for g in range(F):
        base = g * NYB
        o, n = off[g], ns[g]
        # a_y = Y h_y from the upper triangle: column h above the diagonal, row h beyond
        for i in range(NYB):
            av[g, i] = 0.0
        for l in range(nhy):
            h = hyi[l]
            v = hyv[l]
            for i in range(h + 1):
                av[g, i] += Y[i, base + h] * v
            for i in range(h + 1, NYB):
                av[g, i] += Y[h, base + i] * v
        for l in range(nr):
            col = aid[g, hri[l]]
            if col < 0:
                continue
            v = hrv[l]
            for i in range(NYB):
                av[g, i] += X[i, col] * v
            for c in range(o, o + n):
                asv[c] += S[c, col] * v
        s = rr[g]
        for l in range(nhy):
            s += hyv[l] * av[g, hyi[l]]
        for l in range(nr):
            col = aid[g, hri[l]]
            if col >= 0:
                s += hrv[l] * asv[col]
        hs = 0.5 * s
        for i in range(NYB):
            u[g, i] = av[g, i] + hs * kx[i]
        for i in range(NYB):
            ki = kx[i]
            ui = u[g, i]
            if ki == 0.0 and ui == 0.0:
                continue
            for j in range(i, NYB):
                Y[i, base + j] += ki * u[g, j] + ui * kx[j]
    # X + k_X a_sᵀ of every group in one pass along each row (the sources get no gain)
    for i in range(NYB):
        ki = kx[i]
        if ki != 0.0:
            for c in range(nc):
                X[i, c] += ki * asv[c]


_NFIX = 6
"""Scalar rows of a GNSS fix: position north, east, down, then velocity north, east, down."""


@njit(cache=True, inline="always")
def _fix_col(Y, base, h, i):
    """Entry (i, h) of the y-block at column base from its upper triangle."""
    return Y[i, base + h] if i <= h else Y[h, base + i]


@njit(cache=True)
def _fix_b(bt, gc):
    """A GNSS fix's six scalar updates of every batched group at once. The six closed-loop
    steps Π ← T_m Π T_mᵀ + r_m k_X,m k_X,mᵀ (T_m = I + k_X,m h_mᵀ, the filter's gains in order,
    gc[0]) compose to T = I + K̃H̃ with k̃_m = T_6···T_(m+1) k_X,m — no gain on the sources, so
    K̃ is every group's — and Π ← TΠTᵀ + K̃RK̃ᵀ, i.e. with A = ΠH̃ᵀ, S = H̃A + R and
    V = A_y + ½K̃S: Y += K̃Vᵀ + VK̃ᵀ, X += K̃A_sᵀ (S of the sources unchanged). The same
    covariance as the six rank-2 updates in turn (rounding apart), as products with six
    terms an entry along whole rows of Y and X for all groups (vectorised), instead of
    six passes of one term each. Writes Y's rows whole (below the diagonal the same values
    up to rounding; :func:`_mirror_b` restores the rows the propagation reads)."""
    Y, X, S, ns, off, aid = bt[0], bt[1], bt[2], bt[3], bt[4], bt[20]
    rgp, rgv = bt[16], bt[17]
    KX, KT, AyT, AsT, VT, S6 = gc
    F = ns.shape[0]
    nc = X.shape[1]
    # K̃ (as K̃ᵀ, one row per update): k̃_m = T_6 ··· T_(m+1) k_m; h_l on y: e_l (+ e_GP,l)
    for m in range(_NFIX):
        for i in range(NYB):
            KT[m, i] = KX[m, i]
        for l_ in range(m + 1, _NFIX):
            c = KT[m, l_]
            if l_ < 3:
                c += KT[m, _YGP + l_]
            for i in range(NYB):
                KT[m, i] += KX[l_, i] * c
    # A_s = (ΠH̃ᵀ) on the sources, every column: X's rows h (+ the group's aid source below)
    for m in range(_NFIX):
        for c in range(nc):
            v = X[m, c]
            if m < 3:
                v += X[_YGP + m, c]
            AsT[m, c] = v
    for g in range(F):
        base = g * NYB
        o, n = off[g], ns[g]
        for m in range(_NFIX):
            col = aid[g, R_GP + m] if m < 3 else aid[g, R_GV + m - 3]
            if col >= 0:
                for c in range(o, o + n):
                    AsT[m, c] -= S[c, col]
        # A_y = Y h_y + X h_s
        for m in range(_NFIX):
            col = aid[g, R_GP + m] if m < 3 else aid[g, R_GV + m - 3]
            for i in range(NYB):
                v = _fix_col(Y, base, m, i)
                if m < 3:
                    v += _fix_col(Y, base, _YGP + m, i)
                if col >= 0:
                    v -= X[i, col]
                AyT[m, i] = v
        # S = H̃ A + R (6 × 6)
        for m in range(_NFIX):
            col = aid[g, R_GP + m] if m < 3 else aid[g, R_GV + m - 3]
            for l_ in range(_NFIX):
                v = AyT[l_, m]
                if m < 3:
                    v += AyT[l_, _YGP + m]
                if col >= 0:
                    v -= AsT[l_, col]
                S6[m, l_] = v
            S6[m, m] += rgp[g, m] if m < 3 else rgv[g, m - 3]
        # V = A_y + ½ K̃ S, as Vᵀ for all groups side by side
        for l_ in range(_NFIX):
            s0, s1, s2 = 0.5 * S6[0, l_], 0.5 * S6[1, l_], 0.5 * S6[2, l_]
            s3, s4, s5 = 0.5 * S6[3, l_], 0.5 * S6[4, l_], 0.5 * S6[5, l_]
            for i in range(NYB):
                VT[l_, base + i] = AyT[l_, i] + (s0 * KT[0, i] + s1 * KT[1, i] + s2 * KT[2, i] + s3 * KT[3, i]
                                                 + s4 * KT[4, i] + s5 * KT[5, i])
    # Y += K̃ Vᵀ + V K̃ᵀ, X += K̃ A_sᵀ
    nq = F * NYB
    for i in range(NYB):
        k0, k1, k2, k3, k4, k5 = KT[0, i], KT[1, i], KT[2, i], KT[3, i], KT[4, i], KT[5, i]
        for q in range(nq):
            Y[i, q] += (k0 * VT[0, q] + k1 * VT[1, q] + k2 * VT[2, q] + k3 * VT[3, q] + k4 * VT[4, q]
                        + k5 * VT[5, q])
        for g in range(F):
            base = g * NYB
            v0, v1, v2 = VT[0, base + i], VT[1, base + i], VT[2, base + i]
            v3, v4, v5 = VT[3, base + i], VT[4, base + i], VT[5, base + i]
            for j in range(NYB):
                Y[i, base + j] += (v0 * KT[0, j] + v1 * KT[1, j] + v2 * KT[2, j] + v3 * KT[3, j] + v4 * KT[4, j]
                                   + v5 * KT[5, j])
        for c in range(nc):
            X[i, c] += (k0 * AsT[0, c] + k1 * AsT[1, c] + k2 * AsT[2, c] + k3 * AsT[3, c] + k4 * AsT[4, c]
                        + k5 * AsT[5, c])


@njit(cache=True, inline="always")
def _mirror_b(Y, F):
    """The lower triangle of Y's rows < NCORE (the rows the next propagation reads whole)
    from the upper."""
    for i in range(1, _ekf.NCORE):
        row = Y[i]
        for g in range(F):
            base = g * NYB
            for j in range(i):
                row[base + j] = Y[j, base + i]


@njit(cache=True, inline="always")
def _store_b(out, sl, g0, bt, khj, kh0, pwj):
    """Output slot sl of the batched groups (out index g0 + g): the navigation block of Y_g
    and the barometric altitude error variance (as :func:`_store`)."""
    out_P, out_vb = out[1], out[3]
    Y, S, rbaro, aid = bt[0], bt[2], bt[18], bt[20]
    for g in range(bt[3].shape[0]):
        base = g * NYB
        for a in range(_NNAV):
            for b_ in range(a, _NNAV):
                v = Y[a, base + b_]
                out_P[g0 + g, sl, a, b_] = v
                out_P[g0 + g, sl, b_, a] = v
        v = rbaro[g] * khj * khj
        ib = aid[g, R_BB]
        iw = aid[g, R_BW]
        cb = khj - kh0
        cw = khj * pwj
        if ib >= 0:
            v += cb * cb * S[ib, ib]
        if iw >= 0:
            v += cw * cw * S[iw, iw]
        if ib >= 0 and iw >= 0:
            v += 2.0 * cb * cw * S[ib, iw]
        out_vb[g0 + g, sl] = v
