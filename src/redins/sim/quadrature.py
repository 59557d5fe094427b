"""Quadrature kernels of the truth trajectory.

* The planner's composite Gauss-Legendre rule on 5 s panels split at the command
  transitions (distances, climbs and turn displacements, in m).
* The reference path (``method="simpson"``): the exact kinematics at every sample and the
  increments Δθ (rad), Δv (m/s) over (t_{k−1}, t_k] by composite Simpson quadrature on
  sub-steps ≤ ``QUAD_MAX_STEP``; and the truth at arbitrary times.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.sim.kinematics import N_ALT, N_EUL, N_F, N_LAT, N_V, N_W, P_GRIDH, _air_at, _node
from redins.sim.profile import _chan, _hermite, _smooth, _smooth_int

_GL_PANEL_S = 5.0
"""Longest panel (s) of the planner's composite Gauss-Legendre rule."""


@njit(cache=True)
def _gl_nodes(t0, t1, brk, extra, glx, glw):
    """Nodes and weights of the planner's composite Gauss-Legendre rule on [t0, t1]: the
    interval split at every breakpoint (sorted ``brk``, and ``extra``) strictly inside,
    each piece into ⌈len/5 s⌉ equal panels of len(glx) nodes."""
    i_lo = np.searchsorted(brk, t0, side="right")
    i_hi = np.searchsorted(brk, t1, side="left")
    ne = 0
    for x in extra:
        if t0 < x < t1:
            ne += 1
    pts = np.empty(2 + (i_hi - i_lo) + ne)
    pts[0] = t0
    pts[1] = t1
    c = 2
    for i in range(i_lo, i_hi):
        pts[c] = brk[i]
        c += 1
    for x in extra:
        if t0 < x < t1:
            pts[c] = x
            c += 1
    pts = np.sort(pts)
    # unique
    u = np.empty_like(pts)
    nu = 0
    for i in range(pts.shape[0]):
        if nu == 0 or pts[i] != u[nu - 1]:
            u[nu] = pts[i]
            nu += 1
    ng = glx.shape[0]
    npan = 0
    for i in range(nu - 1):
        npan += max(1, int(math.ceil((u[i + 1] - u[i]) / _GL_PANEL_S)))
    ts = np.empty(npan * ng)
    ws = np.empty(npan * ng)
    k = 0
    for i in range(nu - 1):
        a = u[i]
        b = u[i + 1]
        n = max(1, int(math.ceil((b - a) / _GL_PANEL_S)))
        step = (b - a) / n
        for p in range(n):
            cc = p * step + a
            d = b if p == n - 1 else (p + 1) * step + a  # the edges of np.linspace(a, b, n + 1)
            hm = 0.5 * (cc + d)
            hh = 0.5 * (d - cc)
            for q in range(ng):
                ts[k] = hm + hh * glx[q]
                ws[k] = hh * glw[q]
                k += 1
    return ts, ws


@njit(cache=True)
def _gl_dist_climb(t0, t1, brk, glx, glw, segV, segG, initV, initG):
    """(∫V cosγ dt, ∫V sinγ dt) over [t0, t1] by the planner's quadrature."""
    ts, ws = _gl_nodes(t0, t1, brk, np.empty(0), glx, glw)
    hv = -1
    hg = -1
    sd = 0.0
    sc = 0.0
    for i in range(ts.shape[0]):
        V, _, hv = _chan(segV, initV, ts[i], hv)
        g, _, hg = _chan(segG, initG, ts[i], hg)
        wv = ws[i] * V
        sd += wv * math.cos(g)
        sc += wv * math.sin(g)
    return sd, sc


@njit(cache=True)
def _gl_climb_with(t0, t_end, brk, glx, glw, segV, initV, rows):
    """∫V sinγ dt over [t0, t_end] with γ from the tentative rows (ts, T, from, to)."""
    nr = rows.shape[0]
    extra = np.empty(2 * nr)
    for r in range(nr):
        extra[r] = rows[r, 0]
        extra[nr + r] = rows[r, 0] + rows[r, 1]
    ts, ws = _gl_nodes(t0, t_end, brk, extra, glx, glw)
    hv = -1
    acc = 0.0
    for i in range(ts.shape[0]):
        t = ts[i]
        V, _, hv = _chan(segV, initV, t, hv)
        g = rows[0, 2]
        for r in range(nr):
            u = (t - rows[r, 0]) / rows[r, 1]
            if u >= 1.0:
                g = rows[r, 3]
            elif u > 0.0:
                s, _ = _smooth(u)
                g = rows[r, 2] + (rows[r, 3] - rows[r, 2]) * s
        acc += ws[i] * V * math.sin(g)
    return acc


@njit(cache=True)
def _gl_speed_int(t0, t1, brk, glx, glw, segV, initV):
    """∫V dt over [t0, t1] by the planner's quadrature."""
    ts, ws = _gl_nodes(t0, t1, brk, np.empty(0), glx, glw)
    hv = -1
    acc = 0.0
    for i in range(ts.shape[0]):
        V, _, hv = _chan(segV, initV, ts[i], hv)
        acc += ws[i] * V
    return acc


@njit(cache=True)
def _gl_turn(ts0, rc, tr, th, brk, glx, glw, segV, segG, initV, initG):
    """(along, right) displacement of a turn (rate rc, roll-in/out tr, hold th) from ts0."""
    extra = np.array([ts0 + tr, ts0 + tr + th])
    ts, ws = _gl_nodes(ts0, ts0 + 2.0 * tr + th, brk, extra, glx, glw)
    hv = -1
    hg = -1
    sx = 0.0
    sy = 0.0
    for i in range(ts.shape[0]):
        t = ts[i]
        tau = t - ts0
        if tau <= tr:
            u1 = min(max(tau / tr, 0.0), 1.0)
            chi = rc * tr * _smooth_int(u1)
        elif tau <= tr + th:
            chi = rc * (0.5 * tr + (tau - tr))
        else:
            u3 = min(max((tau - tr - th) / tr, 0.0), 1.0)
            chi = rc * (0.5 * tr + th + tr * (u3 - _smooth_int(u3)))
        V, _, hv = _chan(segV, initV, t, hv)
        g, _, hg = _chan(segG, initG, t, hg)
        vh = V * math.cos(g)
        sx += ws[i] * vh * math.cos(chi)
        sy += ws[i] * vh * math.sin(chi)
    return sx, sy


@njit(cache=True, nogil=True)
def _simpson_kernel(k0, k1, rate, nsub, fl, out):
    """Reference path (method="simpson"): samples k0 ≤ k < k1 (t_k = k/rate s) with the
    increments over (t_{k−1}, t_k] by composite Simpson quadrature of the exact rates on
    nsub sub-steps per sample.

    fl: the flight tuple (``kinematics``); out = (t s, lat rad, lon rad, alt m, vel_ned
    m/s, euler rad, ω_ib^b rad/s, f^b m/s², Δθ rad, Δv m/s, airspeed m/s, wind_ned m/s),
    one row per sample. One flat loop over the quadrature nodes (the chunk's left end,
    then per sample and sub-step: mid-point, end point), so that the inlined kinematics
    appear once."""
    segV, segG, segR, chiR, segW, init, grid, par, gco = fl
    o_t, o_lat, o_lon, o_alt, o_vel, o_eul, o_w, o_f, o_dth, o_dv, o_air, o_wind = out
    hints = np.full(4, -1, dtype=np.int64)
    hsub = 1.0 / (rate * nsub)
    H = par[P_GRIDH]
    n_nodes = 1 + 2 * nsub * (k1 - k0)
    lw0 = lw1 = lw2 = lf0 = lf1 = lf2 = 0.0
    mw0 = mw1 = mw2 = mf0 = mf1 = mf2 = 0.0
    s0 = s1 = s2 = u0 = u1 = u2 = 0.0
    t_lo = 0.0
    k = k0 - 1
    sub = 0
    for j in range(n_nodes):
        if j == 0:
            t = (k0 - 1) / rate
        else:
            jj = (j - 1) % (2 * nsub)
            if jj == 0:
                k = k0 + (j - 1) // (2 * nsub)
                s0 = s1 = s2 = u0 = u1 = u2 = 0.0
            sub = jj // 2
            ta = (k - 1) / rate
            t_lo = ta + sub * hsub
            t_hi = k / rate if sub == nsub - 1 else ta + (sub + 1) * hsub
            t = 0.5 * (t_lo + t_hi) if jj % 2 == 0 else t_hi
        res = _node(t, segV, segG, segR, chiR, segW, init, grid, par, gco, hints)
        if j == 0:
            lw0, lw1, lw2 = res[N_W], res[N_W + 1], res[N_W + 2]
            lf0, lf1, lf2 = res[N_F], res[N_F + 1], res[N_F + 2]
            continue
        if jj % 2 == 0:  # mid-point of the sub-step
            mw0, mw1, mw2 = res[N_W], res[N_W + 1], res[N_W + 2]
            mf0, mf1, mf2 = res[N_F], res[N_F + 1], res[N_F + 2]
            continue
        c = (t - t_lo) / 6.0
        s0 += c * (lw0 + 4.0 * mw0 + res[N_W])
        s1 += c * (lw1 + 4.0 * mw1 + res[N_W + 1])
        s2 += c * (lw2 + 4.0 * mw2 + res[N_W + 2])
        u0 += c * (lf0 + 4.0 * mf0 + res[N_F])
        u1 += c * (lf1 + 4.0 * mf1 + res[N_F + 1])
        u2 += c * (lf2 + 4.0 * mf2 + res[N_F + 2])
        lw0, lw1, lw2 = res[N_W], res[N_W + 1], res[N_W + 2]
        lf0, lf1, lf2 = res[N_F], res[N_F + 1], res[N_F + 2]
        if sub < nsub - 1:
            continue
        i = k - k0
        o_t[i] = t
        o_lat[i] = res[N_LAT]
        o_lon[i] = _hermite(grid, H, t, 1)
        o_alt[i] = res[N_ALT]
        o_vel[i, 0] = res[N_V]
        o_vel[i, 1] = res[N_V + 1]
        o_vel[i, 2] = res[N_V + 2]
        o_eul[i, 0] = res[N_EUL]
        o_eul[i, 1] = res[N_EUL + 1]
        o_eul[i, 2] = res[N_EUL + 2]
        o_w[i, 0] = res[N_W]
        o_w[i, 1] = res[N_W + 1]
        o_w[i, 2] = res[N_W + 2]
        o_f[i, 0] = res[N_F]
        o_f[i, 1] = res[N_F + 1]
        o_f[i, 2] = res[N_F + 2]
        o_dth[i, 0] = s0
        o_dth[i, 1] = s1
        o_dth[i, 2] = s2
        o_dv[i, 0] = u0
        o_dv[i, 1] = u1
        o_dv[i, 2] = u2
        wn, we, wd, va = _air_at(res, par)
        o_wind[i, 0] = wn
        o_wind[i, 1] = we
        o_wind[i, 2] = wd
        o_air[i] = va


@njit(cache=True, nogil=True)
def _states_kernel(ts, fl, out):
    """The truth at the times ts (s), without increments. fl: the flight tuple
    (``kinematics``); out = (lat rad, lon rad, alt m, vel_ned m/s, euler rad, ω_ib^b
    rad/s, f^b m/s², airspeed m/s, wind_ned m/s), one row per time."""
    segV, segG, segR, chiR, segW, init, grid, par, gco = fl
    o_lat, o_lon, o_alt, o_vel, o_eul, o_w, o_f, o_air, o_wind = out
    hints = np.full(4, -1, dtype=np.int64)
    H = par[P_GRIDH]
    for i in range(ts.shape[0]):
        t = ts[i]
        res = _node(t, segV, segG, segR, chiR, segW, init, grid, par, gco, hints)
        o_lat[i] = res[N_LAT]
        o_lon[i] = _hermite(grid, H, t, 1)
        o_alt[i] = res[N_ALT]
        for j in range(3):
            o_vel[i, j] = res[N_V + j]
            o_eul[i, j] = res[N_EUL + j]
            o_w[i, j] = res[N_W + j]
            o_f[i, j] = res[N_F + j]
        wn, we, wd, va = _air_at(res, par)
        o_wind[i, 0] = wn
        o_wind[i, 1] = we
        o_wind[i, 2] = wd
        o_air[i] = va
