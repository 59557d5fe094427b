"""Exact kinematics of the truth trajectory at one time (numba kernels).

From the command state (``profile``) and the position grid: NED velocity and its
derivative, coordinated bank, angle of attack, crab angle and turbulence give the ZYX
Euler attitude and its rates; the WGS84 Earth rate, transport rate and normal gravity then
give the body rate ω_ib^b (rad/s) and specific force f^b (m/s²) in the body frame, and
q_b→n. ``docs/scenarios.md`` has the model. The flight ``fl`` passed to the kernels is the
tuple (segV, segG, segR, chiR, segW, init, grid, par, gco): the command channels, the
track angles at the track-rate transitions, the initial command values, the position
grid, the parameter vector (layout ``P_*``) and the turbulence spline coefficients.
"""

from __future__ import annotations

import math
from math import comb, factorial

import numpy as np
from redins._jit import njit

from redins.core import earth
from redins.core import rotations as rot
from redins.sim.profile import _chan, _chan_r, _hermite3


G_BANK = 9.80665
"""Gravity used in the coordinated-bank law tan φ = V cosγ χ̇ / g (standard gravity, m/s²)."""
GRID_STEP = 0.2
"""Step (s) of the RK4 position grid (Hermite interpolation between its nodes: < 1e-5 m
from the RK4 solution there, 6.6e-6 m measured on ``paper``)."""
QUAD_MAX_STEP = 0.005
"""Longest Simpson sub-step (s) inside one sample interval."""
GUST_KNOT_STEP = 0.2
"""Knot spacing (s) of the quintic B-spline that makes the turbulence processes smooth
(its response sinc⁶(f·step) is −3 dB at ≈ 0.18/step: 0.9 Hz)."""


# parameter vector layout (numba kernels)
P_GBANK, P_AOA, P_VREF, P_WN, P_WE, P_WD, P_PHIG, P_THG, P_GUST, P_HS = range(10)
P_SROLL, P_SPITCH, P_SYAW, P_SGUST, P_GRIDH = range(10, 15)
N_PAR = 15
N_FLIGHT = 9
N_LAT, N_ALT, N_V, N_EUL, N_W, N_F, N_Q, N_GUST = 0, 1, 2, 5, 8, 11, 14, 18
"""Layout of the kinematics at one time (:func:`_node`): lat, alt, v_ned (3), Euler angles
(3), ω_ib^b (3), f^b (3), q_b→n (4), gust spline values (3)."""
"""Members of the flight tuple (segV, segG, segR, chiR, segW, init, grid, par, gco)."""


@njit(cache=True, inline="always")
def _earth_terms(lat, alt, vn, ve):
    """ω_ie^n (north, down; east is 0), ω_en^n and normal gravity at (lat, alt): the
    arithmetic of earth.earth_rate_ned, earth.transport_rate_ned and earth.gravity (WGS84)
    with scalars instead of small arrays (no allocation per call)."""
    wie0 = earth.OMEGA_E * math.cos(lat)
    wie2 = -earth.OMEGA_E * math.sin(lat)
    s2 = math.sin(lat) ** 2
    d = 1.0 - earth.E2 * s2
    rn = earth.A / math.sqrt(d)
    rm = rn * (1.0 - earth.E2) / d
    wen0 = ve / (rn + alt)
    wen1 = -vn / (rm + alt)
    wen2 = -ve * math.tan(lat) / (rn + alt)
    g0 = earth.GAMMA_E * (1.0 + earth.K_SOMIGLIANA * s2) / math.sqrt(1.0 - earth.E2 * s2)
    g = g0 * (1.0 - 2.0 / earth.A * (1.0 + earth.F + earth.M_GRAV - 2.0 * earth.F * s2) * alt
              + 3.0 / (earth.A * earth.A) * alt * alt)
    return wie0, wie2, wen0, wen1, wen2, g


@njit(cache=True, inline="always")
def _half(a, c, s):
    """cos(a/2), sin(a/2) from c = cos a, s = sin a (a only for the signs): the larger of
    the two by the half-angle formula (argument ≥ 1/2: no cancellation), the other from
    sin a = 2·sin(a/2)·cos(a/2). Valid for any a (an unwrapped heading included)."""
    if c >= 0.0:  # a/2 within π/4 of m·π: |cos| ≥ |sin|, sign of cos = (−1)^m
        ch = math.sqrt(0.5 * (1.0 + c))
        m = math.floor(a * (0.5 / math.pi) + 0.5)
        if m - 2.0 * math.floor(0.5 * m) != 0.0:
            ch = -ch
        return ch, 0.5 * s / ch
    # a/2 within π/4 of π/2 + m·π: |sin| > |cos|, sign of sin = (−1)^m
    sh = math.sqrt(0.5 * (1.0 - c))
    m = math.floor((a - math.pi) * (0.5 / math.pi) + 0.5)
    if m - 2.0 * math.floor(0.5 * m) != 0.0:
        sh = -sh
    return 0.5 * s / sh, sh


def _bspline5_matrix() -> np.ndarray:
    """bm[i, d]: coefficient of u^d of the uniform quintic B-spline basis B_i(u) on a span
    (B_i multiplies the coefficient i places after the span's first)."""
    P = np.polynomial.Polynomial
    bm = np.zeros((6, 6))
    for i in range(6):
        m = 5 - i  # x = u + m lies in [m, m+1) of the cardinal spline on [0, 6]
        poly = P([0.0])
        for k in range(m + 1):
            poly = poly + (-1) ** k * comb(6, k) * P([m - k, 1.0]) ** 5
        poly = poly / factorial(5)
        c = poly.coef
        bm[i, : len(c)] = c
    return bm


_BM = _bspline5_matrix()
_DBM = np.ascontiguousarray(np.arange(6.0)[None, :] * _BM)  # d·bm[i, d] (float(d)·bm: the kernel's products)


@njit(cache=True, inline="always")
def _gust(gco, hs, t):
    """Quintic uniform B-spline (knot step hs) of the three coefficient columns of gco:
    values of all three, rates of columns 1 and 2. The basis B_i(u) = Σ_d _BM[i, d]·u^d and
    its derivative are evaluated once for all columns."""
    x = t / hs
    j = int(x)
    if j < 0:
        j = 0
    if j > gco.shape[0] - 6:
        j = gco.shape[0] - 6
    u = x - j
    v0 = v1 = v2 = d1 = d2 = 0.0
    # the basis polynomials are the compile-time constants _BM and their derivative
    # coefficients _DBM[i, d] = d·_BM[i, d]
    for i in range(6):
        b = _BM[i, 5]
        db = _DBM[i, 5]
        for d in range(4, -1, -1):
            b = b * u + _BM[i, d]
        for d in range(4, 0, -1):
            db = db * u + _DBM[i, d]
        c0 = gco[j + i, 0]
        c1 = gco[j + i, 1]
        c2 = gco[j + i, 2]
        v0 += c0 * b
        v1 += c1 * b
        v2 += c2 * b
        d1 += c1 * db
        d2 += c2 * db
    return v0, v1, v2, d1 / hs, d2 / hs


@njit(cache=True)
def _cmd_state(t, segV, segG, segR, chiR, segW, init, par, hints):
    """The part of the kinematics at t that depends on t only through the command
    channels (V, γ, r, χ, w and their rates): velocity, acceleration, coordinated bank,
    angle of attack, crab angle. In a window where every channel holds and the track is
    straight it is the same at every node (see _window_coefs)."""
    V, Vd, hints[0] = _chan(segV, init[0], t, hints[0])
    gam, gamd, hints[1] = _chan(segG, init[1], t, hints[1])
    r, rd, chi, hints[2] = _chan_r(segR, chiR, init[2], init[3], t, hints[2])
    w, wd, hints[3] = _chan(segW, init[4], t, hints[3])

    cg = math.cos(gam)
    sg = math.sin(gam)
    cc = math.cos(chi)
    sc = math.sin(chi)
    vh = V * cg
    vhd = Vd * cg - V * sg * gamd
    vn = vh * cc
    ve = vh * sc
    vd = -V * sg
    an = vhd * cc - ve * r
    ae = vhd * sc + vn * r
    ad = -(Vd * sg + V * cg * gamd)

    # coordinated bank
    gb = par[P_GBANK]
    tb = vh * r / gb
    tbd = (vhd * r + vh * rd) / gb
    phic = math.atan(tb)
    phicd = tbd / (1.0 + tb * tb)

    alpha = 0.0
    alphad = 0.0
    crab = 0.0
    crabd = 0.0
    if w > 0.0 or wd != 0.0:
        wn = par[P_WN]
        we = par[P_WE]
        if par[P_AOA] != 0.0:
            van = vn - wn
            vae = ve - we
            vad = vd - par[P_WD]
            va = math.sqrt(van * van + vae * vae + vad * vad)
            if va < 1.0:
                va = 1.0
            vad_dot = (van * an + vae * ae + vad * ad) / va
            nl = math.sqrt(1.0 + tb * tb)
            nld = tb * tbd / nl
            ratio = par[P_VREF] / va
            ratio *= ratio
            alpha = par[P_AOA] * nl * ratio
            alphad = par[P_AOA] * ratio * (nld - 2.0 * nl * vad_dot / va)
        if wn != 0.0 or we != 0.0:
            wa = wn * cc + we * sc  # along-track (tail) wind
            wx = we * cc - wn * sc  # cross-track wind, towards the right
            num = -wx
            den = vh - wa
            crab = math.atan2(num, den)
            crabd = (r * wa * den + wx * (vhd - r * wx)) / (num * num + den * den)
    return (gam, gamd, r, chi, w, wd, cc, sc, vn, ve, vd, an, ae, ad, tb, phic, phicd, alpha, alphad, crab,
            crabd)


@njit(cache=True)
def _node_rest(t, cs, grid, par, gco):
    """_node from the command state cs = _cmd_state(t, ...)."""
    (gam, gamd, r, chi, w, wd, cc, sc, vn, ve, vd, an, ae, ad, tb, phic, phicd, alpha, alphad, crab,
     crabd) = cs
    H = par[P_GRIDH]
    lat, _lon, alt = _hermite3(grid, H, t)

    dphi = 0.0
    dphid = 0.0
    dth = 0.0
    dthd = 0.0
    dpsi = 0.0
    dpsid = 0.0
    su = sv = sw = svd = swd = 0.0
    if par[P_GUST] > 0.0:
        su, sv, sw, svd, swd = _gust(gco, par[P_HS], t)
    if w > 0.0 or wd != 0.0:
        if par[P_GUST] > 0.0:
            dphi = par[P_SROLL] * sv
            dphid = par[P_SROLL] * svd
            dth = par[P_SPITCH] * sw
            dthd = par[P_SPITCH] * swd
            dpsi = par[P_SYAW] * sv
            dpsid = par[P_SYAW] * svd

    phig = par[P_PHIG]
    thg = par[P_THG]
    droll = (1.0 - w) * phig + w * dphi
    roll = phic + droll
    rolld = phicd - wd * phig + wd * dphi + w * dphid
    pitch = gam + (1.0 - w) * thg + w * (alpha + dth)
    pitchd = gamd - wd * thg + wd * (alpha + dth) + w * (alphad + dthd)
    dyaw = w * (crab + dpsi)
    yaw = chi + dyaw
    yawd = r + wd * (crab + dpsi) + w * (crabd + dpsid)

    if droll == 0.0:  # pure coordinated bank: cos, sin of atan(tb) algebraically
        cr = 1.0 / math.sqrt(1.0 + tb * tb)
        sr = tb * cr
    else:
        cr = math.cos(roll)
        sr = math.sin(roll)
    cp = math.cos(pitch)
    sp = math.sin(pitch)
    if dyaw == 0.0:
        cy = cc
        sy = sc
    else:
        cy = math.cos(yaw)
        sy = math.sin(yaw)

    # ω_nb^b from the ZYX Euler rates
    p_ = rolld - yawd * sp
    q_ = pitchd * cr + yawd * sr * cp
    r_ = -pitchd * sr + yawd * cr * cp

    # C_b→n (ZYX: heading, pitch, roll; the same matrix as rotations.euler_to_dcm)
    c00 = cp * cy
    c01 = sr * sp * cy - cr * sy
    c02 = cr * sp * cy + sr * sy
    c10 = cp * sy
    c11 = sr * sp * sy + cr * cy
    c12 = cr * sp * sy - sr * cy
    c20 = -sp
    c21 = sr * cp
    c22 = cr * cp

    # Earth rate, transport rate and normal gravity of the WGS84 model (earth.py)
    wie0, wie2, wen0, wen1, wen2, g = _earth_terms(lat, alt, vn, ve)
    wie1 = 0.0
    win0 = wie0 + wen0
    win1 = wie1 + wen1
    win2 = wie2 + wen2
    wx_ = 2.0 * wie0 + wen0
    wy_ = 2.0 * wie1 + wen1
    wz_ = 2.0 * wie2 + wen2
    sfn = an + (wy_ * vd - wz_ * ve)
    sfe = ae + (wz_ * vn - wx_ * vd)
    sfd = ad + (wx_ * ve - wy_ * vn) - g

    wbx = p_ + c00 * win0 + c10 * win1 + c20 * win2
    wby = q_ + c01 * win0 + c11 * win1 + c21 * win2
    wbz = r_ + c02 * win0 + c12 * win1 + c22 * win2
    fbx = c00 * sfn + c10 * sfe + c20 * sfd
    fby = c01 * sfn + c11 * sfe + c21 * sfd
    fbz = c02 * sfn + c12 * sfe + c22 * sfd
    # q_b→n (rotations.euler_to_quat) with the half-angle cosines and sines from the
    # full-angle ones above (no further trigonometric calls)
    chr_, shr = _half(roll, cr, sr)
    chp, shp = _half(pitch, cp, sp)
    chy, shy = _half(yaw, cy, sy)
    q0 = chy * chp * chr_ + shy * shp * shr
    q1 = chy * chp * shr - shy * shp * chr_
    q2 = chy * shp * chr_ + shy * chp * shr
    q3 = shy * chp * chr_ - chy * shp * shr
    return (lat, alt, vn, ve, vd, roll, pitch, yaw, wbx, wby, wbz, fbx, fby, fbz, q0, q1, q2, q3,
            su, sv, sw)


@njit(cache=True, inline="always")
def _node(t, segV, segG, segR, chiR, segW, init, grid, par, gco, hints):
    """Full kinematics at t: lat, alt, vn, ve, vd, roll, pitch, heading, ω_ib^b (3), f^b (3),
    q_b→n (4, of the unwrapped Euler angles: continuous in t), gust spline values (3)."""
    return _node_rest(t, _cmd_state(t, segV, segG, segR, chiR, segW, init, par, hints), grid, par, gco)


@njit(cache=True, nogil=True, inline="always")
def _air(vn, ve, vd, heading, par, su, sv, sw):
    """Total wind (steady + gust, NED) and true airspeed; su, sv, sw: the gust spline
    values at the time (_node). The gust's along/cross-track axes follow the track angle
    χ (cos χ, sin χ = vn/v_h, ve/v_h), and the heading at rest — below 1 µm/s, where the
    ground speed at the end of a stop is rounding (its sign too: V = y0 + (y1 − y0)·S(u)
    → ±1e-14 m/s) and would flip the axes; on the ground the heading is the track."""
    wn = par[P_WN]
    we = par[P_WE]
    wd = par[P_WD]
    if par[P_GUST] > 0.0:
        s = par[P_SGUST]
        if vn * vn + ve * ve > 1e-12:
            vh = math.sqrt(vn * vn + ve * ve)
            cc = vn / vh
            sc = ve / vh
        else:
            cc = math.cos(heading)
            sc = math.sin(heading)
        wn += s * (su * cc - sv * sc)
        we += s * (su * sc + sv * cc)
        wd += s * sw
    a = vn - wn
    b = ve - we
    c = vd - wd
    return wn, we, wd, math.sqrt(a * a + b * b + c * c)


@njit(cache=True, nogil=True)
def _ar1(e, a):
    """Unit-variance AR(1) sequences (rows = knots) with per-knot coefficient a."""
    out = np.empty_like(e)
    for j in range(e.shape[1]):
        out[0, j] = e[0, j]
    for i in range(1, e.shape[0]):
        b = math.sqrt(1.0 - a[i] * a[i])
        for j in range(e.shape[1]):
            out[i, j] = a[i] * out[i - 1, j] + b * e[i, j]
    return out


@njit(cache=True, nogil=True)
def _quat_rows(eul):
    q = rot.euler_to_quat_array(eul[:, 0].copy(), eul[:, 1].copy(), eul[:, 2].copy())
    for i in range(q.shape[0]):
        if q[i, 0] < 0.0:
            for j in range(4):
                q[i, j] = -q[i, j]
    return q


@njit(cache=True, nogil=True, inline="always")
def _air_at(res, par):
    """_air for the kinematics res = _node(t, ...) at a time: (wind N, E, D m/s, airspeed m/s)."""
    return _air(res[N_V], res[N_V + 1], res[N_V + 2], res[N_EUL + 2], par, res[N_GUST], res[N_GUST + 1],
                res[N_GUST + 2])
