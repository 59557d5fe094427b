"""Truth trajectory of the airplane-type UAV: smooth flight profiles and exact IMU increments.

Motion model (``docs/scenarios.md`` has the full description):

* Commands, functions of time only: ground speed V(t) (3-D inertial speed), flight-path
  angle γ(t), track rate r(t) = χ̇ (track angle χ = ∫r) and an "airborne" weight w(t)
  (0 on the wheels, 1 in flight). Each is a sequence of holds joined by septic smooth-step
  transitions S(u) = 35u⁴ − 84u⁵ + 70u⁶ − 20u⁷ (S', S'', S''' vanish at both ends), so
  V, γ, r, w are C³ and velocity, specific force and angular rate are continuous with
  continuous derivatives.
* NED velocity v = V(cosγ cosχ, cosγ sinχ, −sinγ) and its analytic derivative.
* Attitude (ZYX Euler): roll = coordinated bank atan(V cosγ · χ̇ / g₀) (+ turbulence),
  pitch = γ + angle of attack α (α = α_ref·n·(V_ref/V_air)², load factor n = 1/cos bank),
  heading = χ + crab angle (zero sideslip with respect to the steady wind) (+ turbulence).
  On the ground (w = 0) roll/pitch are the resting attitude and heading the track.
* Position: the WGS84 position ODE (``earth.position_rates``) integrated by RK4 on a
  fixed grid of ``GRID_STEP`` with the analytic velocity, read between the nodes by cubic
  Hermite interpolation (values and ODE derivatives at the nodes).
* Body rate ω_ib^b = ω_nb^b + C_n→b(ω_ie^n + ω_en^n), ω_nb^b from the analytic Euler
  rates; specific force f^b = C_n→b(v̇ⁿ + (2ω_ie^n + ω_en^n)×vⁿ − gⁿ), gⁿ = (0, 0,
  ``earth.gravity``).
* Increments of sample k over (t_{k−1}, t_k]: Δθ = ∫ω_ib^b dt, Δv = ∫f^b dt (f in the
  instantaneous body frame, as an accelerometer integrates). Fast path: the exact
  kinematics are evaluated at CHEB_N Chebyshev nodes of short windows (the grid
  intervals split at every command breakpoint, so that everything is analytic inside a
  window); the samples and the increments come from the Chebyshev series and their
  antiderivative series (≈1e-15 relative to direct evaluation). Reference path
  (``method="simpson"``): direct evaluation at every sample and composite Simpson
  quadrature on sub-steps ≤ ``QUAD_MAX_STEP``.

Every value at a time t is a pure function of t, so chunk boundaries do not change the
results (bit for bit) and different sample rates see the same flight.
Units: SI inside (s, m, m/s, rad, rad/s); lat/lon in rad, altitude WGS84 ellipsoidal.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from numba import njit

from redins.core import earth
from redins.core import rotations as rot
from redins.core.errors import ConfigError
from redins.sim.rng import normals
from redins.sim.scenario import Scenario, Waypoint, load_scenario

__all__ = [
    "G_BANK",
    "GRID_STEP",
    "QUAD_MAX_STEP",
    "GUST_KNOT_STEP",
    "TruthChunk",
    "AdcTruth",
    "TruthState",
    "Phase",
    "TrajectoryGenerator",
    "generate",
    "smoothstep",
]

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

_SMAX = 35.0 / 16.0  # max of S'(u) (at u = 1/2): peak rate = Δy·_SMAX/T

# parameter vector layout (numba kernels)
P_GBANK, P_AOA, P_VREF, P_WN, P_WE, P_WD, P_PHIG, P_THG, P_GUST, P_HS = range(10)
P_SROLL, P_SPITCH, P_SYAW, P_SGUST, P_GRIDH = range(10, 15)
N_PAR = 15


# =====================================================================================
# numba kernels
# =====================================================================================


@njit(cache=True, inline="always")
def _smooth(u):
    """Septic smooth-step S(u) and S'(u) on [0, 1]."""
    u2 = u * u
    s = u2 * u2 * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u)))
    om = 1.0 - u
    sd = 140.0 * u2 * u * om * om * om
    return s, sd


@njit(cache=True, inline="always")
def _smooth_int(u):
    """∫₀ᵘ S(x) dx."""
    u2 = u * u
    return u2 * u2 * u * (7.0 + u * (-14.0 + u * (10.0 - 2.5 * u)))


@njit(cache=True, inline="always")
def _seek(seg, t, j):
    """Index of the last transition with start ≤ t (−1 if none), searching from hint j."""
    n = seg.shape[0]
    if j >= n:
        j = n - 1
    while j + 1 < n and seg[j + 1, 0] <= t:
        j += 1
    while j >= 0 and seg[j, 0] > t:
        j -= 1
    return j


@njit(cache=True, inline="always")
def _chan(seg, y_init, t, j):
    """Value and rate of a channel (rows [t_start, t_end, y_from, y_to]) at t."""
    j = _seek(seg, t, j)
    if j < 0:
        return y_init, 0.0, j
    ts = seg[j, 0]
    te = seg[j, 1]
    if t >= te:
        return seg[j, 3], 0.0, j
    T = te - ts
    s, sd = _smooth((t - ts) / T)
    dy = seg[j, 3] - seg[j, 2]
    return seg[j, 2] + dy * s, dy * sd / T, j


@njit(cache=True, inline="always")
def _chan_r(seg, chis, r_init, chi_init, t, j):
    """Track rate r, its rate, and the track angle χ = χ₀ + ∫r (analytic) at t."""
    j = _seek(seg, t, j)
    if j < 0:
        return r_init, 0.0, chi_init + r_init * t, j
    ts = seg[j, 0]
    te = seg[j, 1]
    y0 = seg[j, 2]
    y1 = seg[j, 3]
    T = te - ts
    if t >= te:
        return y1, 0.0, chis[j] + y0 * T + 0.5 * (y1 - y0) * T + y1 * (t - te), j
    u = (t - ts) / T
    s, sd = _smooth(u)
    chi = chis[j] + y0 * (t - ts) + (y1 - y0) * T * _smooth_int(u)
    return y0 + (y1 - y0) * s, (y1 - y0) * sd / T, chi, j


# ---- the position grid's trigonometry cache ------------------------------------------
# Consecutive velocity evaluations of the RK4 position grid (_velocity) mostly see the
# same flight-path and track angles (level flight, straight legs): a small array ``cch``
# keeps (angle, cos, sin) and recomputes only when the angle changed, so the values are
# those of the direct calls, bit for bit. The keys start as NaN (never equal).
_C_GAM, _C_CHI = 0, 3
_C_SIZE = 6


@njit(cache=True, inline="always")
def _new_cache():
    return np.full(_C_SIZE, np.nan)


@njit(cache=True, inline="always")
def _cos_sin(x, cch, o):
    """(cos x, sin x), cached in slots o (key), o+1, o+2."""
    if x != cch[o]:
        cch[o] = x
        cch[o + 1] = math.cos(x)
        cch[o + 2] = math.sin(x)
    return cch[o + 1], cch[o + 2]


@njit(cache=True, inline="always")
def _velocity(t, segV, segG, segR, chiR, init, hints, cch):
    V, _, j = _chan(segV, init[0], t, hints[0])
    hints[0] = j
    g, _, j = _chan(segG, init[1], t, hints[1])
    hints[1] = j
    _, _, chi, j = _chan_r(segR, chiR, init[2], init[3], t, hints[2])
    hints[2] = j
    cg, sg = _cos_sin(g, cch, _C_GAM)
    cc, sc = _cos_sin(chi, cch, _C_CHI)
    vh = V * cg
    return vh * cc, vh * sc, -V * sg


@njit(cache=True, nogil=True)
def _cmd_many(ts, segV, segG, segR, chiR, segW, init):
    """Commands at many times: columns V, V̇, γ, γ̇, r, ṙ, χ, w, ẇ."""
    m = ts.shape[0]
    out = np.empty((m, 9))
    h = np.full(4, -1, dtype=np.int64)
    for i in range(m):
        t = ts[i]
        V, Vd, h[0] = _chan(segV, init[0], t, h[0])
        g, gd, h[1] = _chan(segG, init[1], t, h[1])
        r, rd, chi, h[2] = _chan_r(segR, chiR, init[2], init[3], t, h[2])
        w, wd, h[3] = _chan(segW, init[4], t, h[3])
        out[i, 0] = V
        out[i, 1] = Vd
        out[i, 2] = g
        out[i, 3] = gd
        out[i, 4] = r
        out[i, 5] = rd
        out[i, 6] = chi
        out[i, 7] = w
        out[i, 8] = wd
    return out


# ---- planner quadrature: composite Gauss-Legendre on 5 s panels, split at transitions --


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
        npan += max(1, int(math.ceil((u[i + 1] - u[i]) / 5.0)))
    ts = np.empty(npan * ng)
    ws = np.empty(npan * ng)
    k = 0
    for i in range(nu - 1):
        a = u[i]
        b = u[i + 1]
        n = max(1, int(math.ceil((b - a) / 5.0)))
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


@njit(cache=True, inline="always")
def _pos_rates(lat, alt, vn, ve, vd):
    return earth.position_rates(lat, alt, vn, ve, vd)


@njit(cache=True, nogil=True)
def _grid_fill(grid, i0, i1, H, segV, segG, segR, chiR, init):
    """RK4 from node i0 (state set, derivatives not) to node i1; node i: t = i·H.

    Row i: lat, lon, alt, dlat/dt, dlon/dt, dalt/dt. The derivatives of node i are
    written when it is left (or for i1 at the end)."""
    hints = np.full(4, -1, dtype=np.int64)
    cch = _new_cache()
    lat = grid[i0, 0]
    lon = grid[i0, 1]
    alt = grid[i0, 2]
    # the velocity at the end of step i is the one at the start of step i + 1 (the same
    # time (i + 1)·H): evaluated once
    vn, ve, vd = _velocity(i0 * H, segV, segG, segR, chiR, init, hints, cch)
    for i in range(i0, i1):
        t = i * H
        k1a, k1b, k1c = _pos_rates(lat, alt, vn, ve, vd)
        grid[i, 3] = k1a
        grid[i, 4] = k1b
        grid[i, 5] = k1c
        vn2, ve2, vd2 = _velocity(t + 0.5 * H, segV, segG, segR, chiR, init, hints, cch)
        k2a, k2b, k2c = _pos_rates(lat + 0.5 * H * k1a, alt + 0.5 * H * k1c, vn2, ve2, vd2)
        k3a, k3b, k3c = _pos_rates(lat + 0.5 * H * k2a, alt + 0.5 * H * k2c, vn2, ve2, vd2)
        vn4, ve4, vd4 = _velocity((i + 1) * H, segV, segG, segR, chiR, init, hints, cch)
        k4a, k4b, k4c = _pos_rates(lat + H * k3a, alt + H * k3c, vn4, ve4, vd4)
        lat += H / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        lon += H / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
        alt += H / 6.0 * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
        grid[i + 1, 0] = lat
        grid[i + 1, 1] = lon
        grid[i + 1, 2] = alt
        vn, ve, vd = vn4, ve4, vd4
    a, b, c = _pos_rates(lat, alt, vn, ve, vd)
    grid[i1, 3] = a
    grid[i1, 4] = b
    grid[i1, 5] = c


@njit(cache=True, nogil=True)
def _rk4_partial(grid, i, tau, H, segV, segG, segR, chiR, init):
    """State at t = i·H + tau (0 ≤ tau ≤ H) by one RK4 step from node i (planner use)."""
    hints = np.full(4, -1, dtype=np.int64)
    cch = _new_cache()
    lat = grid[i, 0]
    lon = grid[i, 1]
    alt = grid[i, 2]
    if tau <= 0.0:
        return lat, lon, alt
    t = i * H
    vn, ve, vd = _velocity(t, segV, segG, segR, chiR, init, hints, cch)
    k1a, k1b, k1c = _pos_rates(lat, alt, vn, ve, vd)
    vn2, ve2, vd2 = _velocity(t + 0.5 * tau, segV, segG, segR, chiR, init, hints, cch)
    k2a, k2b, k2c = _pos_rates(lat + 0.5 * tau * k1a, alt + 0.5 * tau * k1c, vn2, ve2, vd2)
    k3a, k3b, k3c = _pos_rates(lat + 0.5 * tau * k2a, alt + 0.5 * tau * k2c, vn2, ve2, vd2)
    vn4, ve4, vd4 = _velocity(t + tau, segV, segG, segR, chiR, init, hints, cch)
    k4a, k4b, k4c = _pos_rates(lat + tau * k3a, alt + tau * k3c, vn4, ve4, vd4)
    return (lat + tau / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a),
            lon + tau / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b),
            alt + tau / 6.0 * (k1c + 2.0 * k2c + 2.0 * k3c + k4c))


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


@njit(cache=True, inline="always")
def _hermite_basis(grid, H, t):
    """Grid interval i of t and the cubic Hermite basis (h00, h10, h01, h11) there."""
    n = grid.shape[0]
    i = int(t / H)
    if i > n - 2:
        i = n - 2
    if i < 0:
        i = 0
    s = (t - i * H) / H
    s2 = s * s
    s3 = s2 * s
    return i, 2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, -2.0 * s3 + 3.0 * s2, s3 - s2


@njit(cache=True, inline="always")
def _hermite(grid, H, t, col):
    """Cubic Hermite interpolation of grid column col (value col, derivative col+3)."""
    i, h00, h10, h01, h11 = _hermite_basis(grid, H, t)
    return (h00 * grid[i, col] + h10 * H * grid[i, col + 3]
            + h01 * grid[i + 1, col] + h11 * H * grid[i + 1, col + 3])


@njit(cache=True, inline="always")
def _hermite3(grid, H, t):
    """_hermite of columns 0, 1, 2 (lat, lon, alt) at t, the basis evaluated once."""
    i, h00, h10, h01, h11 = _hermite_basis(grid, H, t)
    return ((h00 * grid[i, 0] + h10 * H * grid[i, 3] + h01 * grid[i + 1, 0] + h11 * H * grid[i + 1, 3]),
            (h00 * grid[i, 1] + h10 * H * grid[i, 4] + h01 * grid[i + 1, 1] + h11 * H * grid[i + 1, 4]),
            (h00 * grid[i, 2] + h10 * H * grid[i, 5] + h01 * grid[i + 1, 2] + h11 * H * grid[i + 1, 5]))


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


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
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
def _simpson_kernel(k0, k1, rate, nsub, segV, segG, segR, chiR, segW, init, grid, par, gco,
                  o_t, o_lat, o_lon, o_alt, o_vel, o_eul, o_w, o_f, o_dth, o_dv, o_air, o_wind):
    """Reference path (method="simpson"): samples k0 ≤ k < k1 (t_k = k/rate) with the
    increments over (t_{k−1}, t_k] by composite Simpson quadrature of the exact rates.

    One flat loop over the quadrature nodes (the chunk's left end, then per sample and
    sub-step: mid-point, end point), so that the inlined kinematics appear once."""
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
            lw0, lw1, lw2 = res[8], res[9], res[10]
            lf0, lf1, lf2 = res[11], res[12], res[13]
            continue
        if jj % 2 == 0:  # mid-point of the sub-step
            mw0, mw1, mw2 = res[8], res[9], res[10]
            mf0, mf1, mf2 = res[11], res[12], res[13]
            continue
        c = (t - t_lo) / 6.0
        s0 += c * (lw0 + 4.0 * mw0 + res[8])
        s1 += c * (lw1 + 4.0 * mw1 + res[9])
        s2 += c * (lw2 + 4.0 * mw2 + res[10])
        u0 += c * (lf0 + 4.0 * mf0 + res[11])
        u1 += c * (lf1 + 4.0 * mf1 + res[12])
        u2 += c * (lf2 + 4.0 * mf2 + res[13])
        lw0, lw1, lw2 = res[8], res[9], res[10]
        lf0, lf1, lf2 = res[11], res[12], res[13]
        if sub < nsub - 1:
            continue
        i = k - k0
        o_t[i] = t
        o_lat[i] = res[0]
        o_lon[i] = _hermite(grid, H, t, 1)
        o_alt[i] = res[1]
        o_vel[i, 0] = res[2]
        o_vel[i, 1] = res[3]
        o_vel[i, 2] = res[4]
        o_eul[i, 0] = res[5]
        o_eul[i, 1] = res[6]
        o_eul[i, 2] = res[7]
        o_w[i, 0] = res[8]
        o_w[i, 1] = res[9]
        o_w[i, 2] = res[10]
        o_f[i, 0] = res[11]
        o_f[i, 1] = res[12]
        o_f[i, 2] = res[13]
        o_dth[i, 0] = s0
        o_dth[i, 1] = s1
        o_dth[i, 2] = s2
        o_dv[i, 0] = u0
        o_dv[i, 1] = u1
        o_dv[i, 2] = u2
        wn, we, wd, va = _air(res[2], res[3], res[4], res[7], par, res[18], res[19], res[20])
        o_wind[i, 0] = wn
        o_wind[i, 1] = we
        o_wind[i, 2] = wd
        o_air[i] = va


@njit(cache=True, nogil=True)
def _states_kernel(ts, segV, segG, segR, chiR, segW, init, grid, par, gco,
                   o_lat, o_lon, o_alt, o_vel, o_eul, o_w, o_f, o_air, o_wind):
    hints = np.full(4, -1, dtype=np.int64)
    H = par[P_GRIDH]
    for i in range(ts.shape[0]):
        t = ts[i]
        res = _node(t, segV, segG, segR, chiR, segW, init, grid, par, gco, hints)
        o_lat[i] = res[0]
        o_lon[i] = _hermite(grid, H, t, 1)
        o_alt[i] = res[1]
        for j in range(3):
            o_vel[i, j] = res[2 + j]
            o_eul[i, j] = res[5 + j]
            o_w[i, j] = res[8 + j]
            o_f[i, j] = res[11 + j]
        wn, we, wd, va = _air(res[2], res[3], res[4], res[7], par, res[18], res[19], res[20])
        o_wind[i, 0] = wn
        o_wind[i, 1] = we
        o_wind[i, 2] = wd
        o_air[i] = va


# ---- Chebyshev windows (the fast path) ----------------------------------------------
# Sample values and increments come from Chebyshev series of the exact kinematics on
# short windows: CHEB_WINDOW (one grid step, one turbulence-spline knot span) split at
# every command breakpoint, so that inside a window every quantity is an analytic
# function of t (polynomial commands, one spline span, one cubic of the position's
# Hermite interpolation). Position (lat, lon, alt) is the Hermite interpolation itself,
# evaluated at every sample. With CHEB_N nodes on ≤ 200 ms the series reproduce the functions to
# ~1e-15 relative; the increments are the exact integrals of the series
# (antiderivative series, taken from the window start so nothing large is differenced).

CHEB_N = 11
"""Chebyshev nodes per window."""
CHEB_WINDOW = 1
"""Window length in grid steps (GRID_STEP = GUST_KNOT_STEP: windows never straddle a knot
of the turbulence spline, which is only C⁴ there, nor a node of the position grid)."""

# series components, in two arrays laid out for SIMD over the component axis:
# values (_NVP columns, _NV used): 0-2 f^b, 3-5 ω_ib^b, 6-8 v_ned, 9-11 roll, pitch,
# heading (unwrapped), 12-15 q (w, x, y, z), 16 airspeed, 17-19 wind NED;
# integrals (_NIP columns, _NI used): 0-2 ∫ω dt, 3-5 ∫f dt (from the window start).
# Every component is computed with its own sequence of operations (the same for any
# layout): the padding columns only round the loops up to whole vectors.
_NV = 20
_NVP = 24
_NI = 6
_NIP = 8


def _cheb_matrices(n: int):
    """Chebyshev points of the first kind on [−1, 1] and the matrix values → coefficients."""
    th = np.pi * (np.arange(n) + 0.5) / n
    x = np.cos(th)
    m = (2.0 / n) * np.cos(np.outer(np.arange(n), th))
    m[0] *= 0.5
    return np.ascontiguousarray(x), np.ascontiguousarray(m)


_CX, _CM = _cheb_matrices(CHEB_N)


@njit(cache=True, inline="always")
def _held(seg, j, t):
    """The channel is holding at t with segment j (the _seek result at t): before its
    first transition (j < 0) or past the end of transition j."""
    return j < 0 or t >= seg[j, 1]


@njit(cache=True, inline="always")
def _in_hold(segV, segG, segR, segW, hints, t):
    """Every channel at t still in the segment of its hint and holding there."""
    return (_seek(segV, t, hints[0]) == hints[0] and _seek(segG, t, hints[1]) == hints[1]
            and _seek(segR, t, hints[2]) == hints[2] and _seek(segW, t, hints[3]) == hints[3]
            and _held(segV, hints[0], t) and _held(segG, hints[1], t) and _held(segR, hints[2], t)
            and _held(segW, hints[3], t))


@njit(cache=True, nogil=True)
def _window_coefs(a, b, xs, cm, segV, segG, segR, chiR, segW, init, grid, par, gco, vals, cv, ci, off,
                  hints, hold):
    """Chebyshev coefficients (rows k = 0..N) on the window [a, b] of the value
    components (cv, of the values minus an offset, the first node's value: constants stay
    exact) and of the integrals of ω and f (ci, antiderivative series, zero at a, in s).
    ``hold`` (22 floats) carries the command state of the last steady window to the next
    call: hold[0] = 1 if valid, hold[1:] the state (a window still in that hold reuses it)."""
    n = xs.shape[0]
    if n != CHEB_N:  # the series loops below unroll over the constant CHEB_N
        raise ValueError("_window_coefs: xs must have CHEB_N nodes")
    half = 0.5 * (b - a)
    mid = 0.5 * (a + b)
    # the command state at the first and last nodes; if every channel is in the same
    # hold at both (no transition inside the window) and the track is straight (r = 0:
    # χ constant), the command state is the same at every node: computed once
    t_first = mid + half * xs[0]
    t_last = mid + half * xs[n - 1]
    if hold[0] != 0.0 and _in_hold(segV, segG, segR, segW, hints, t_first):
        # still in the hold of the previous (steady) window, whose segments the hints
        # are: the command state does not depend on t there
        cs_first = (hold[1], hold[2], hold[3], hold[4], hold[5], hold[6], hold[7], hold[8], hold[9], hold[10],
                    hold[11], hold[12], hold[13], hold[14], hold[15], hold[16], hold[17], hold[18], hold[19],
                    hold[20], hold[21])
    else:
        cs_first = _cmd_state(t_first, segV, segG, segR, chiR, segW, init, par, hints)
    # (the segments at t_last from the seeks alone: the state there is only computed
    # when the window is not steady)
    steady = cs_first[2] == 0.0 and _in_hold(segV, segG, segR, segW, hints, t_last)
    cs_last = cs_first if steady else _cmd_state(t_last, segV, segG, segR, chiR, segW, init, par, hints)
    hold[0] = 1.0 if steady else 0.0
    if steady:
        for c in range(21):
            hold[1 + c] = cs_first[c]
    for j in range(n):
        t = mid + half * xs[j]
        if j == 0 or steady:
            cs = cs_first
        elif j == n - 1:
            cs = cs_last
        else:
            cs = _cmd_state(t, segV, segG, segR, chiR, segW, init, par, hints)
        res = _node_rest(t, cs, grid, par, gco)
        for c in range(3):
            vals[j, c] = res[11 + c]  # f
            vals[j, 3 + c] = res[8 + c]  # ω
            vals[j, 6 + c] = res[2 + c]  # v
            vals[j, 9 + c] = res[5 + c]  # Euler angles
        vals[j, 12] = res[14]
        vals[j, 13] = res[15]
        vals[j, 14] = res[16]
        vals[j, 15] = res[17]
        wn, we, wd, va = _air(res[2], res[3], res[4], res[7], par, res[18], res[19], res[20])
        vals[j, 16] = va
        vals[j, 17] = wn
        vals[j, 18] = we
        vals[j, 19] = wd
    for c in range(_NVP):
        off[c] = vals[0, c]
    for j in range(n):
        for c in range(_NVP):
            vals[j, c] -= off[c]
    # coef[k, c] = Σ_j cm[k, j]·vals[j, c], summed over j in order (the k and j loops have
    # the constant trip count CHEB_N and unroll, the component loop vectorises)
    nc = _NV  # the padding columns stay 0
    for k in range(CHEB_N):
        for c in range(nc):
            acc = 0.0
            for j in range(CHEB_N):
                acc += cm[k, j] * vals[j, c]
            cv[k, c] = acc
    for c in range(nc):
        cv[CHEB_N, c] = 0.0
    # antiderivatives of ω (3-5) → 0-2 and of f (0-2) → 3-5, zero at the window start, in s
    for c in range(_NI):
        src = 3 + c if c < 3 else c - 3
        for k in range(1, n + 1):
            am = cv[k - 1, src] * (2.0 if k == 1 else 1.0)
            ap = cv[k + 1, src] if k + 1 < n else 0.0
            ci[k, c] = (am - ap) / (2.0 * k) * half
        c0 = 0.0
        sgn = -1.0
        for k in range(1, n + 1):
            c0 -= sgn * ci[k, c]
            sgn = -sgn
        ci[0, c] = c0


@njit(cache=True, inline="always")
def _cheb_basis(x, tk):
    tk[0] = 1.0
    tk[1] = x
    for k in range(2, CHEB_N + 1):
        tk[k] = 2.0 * x * tk[k - 1] - tk[k - 2]


@njit(cache=True, inline="always")
def _cheb_ints(ci, off, tk, tau, ei):
    """Integrals of ω, f from the window start to the point of basis tk (tau = t − start)."""
    for c in range(ei.shape[0]):
        acc = 0.0
        for k in range(CHEB_N + 1):
            acc += tk[k] * ci[k, c]
        ei[c] = acc
    for c in range(3):
        ei[c] = (ei[c] + 0.0) + off[3 + c] * tau
        ei[3 + c] = (ei[3 + c] + 0.0) + off[c] * tau


@njit(cache=True, inline="always")
def _cheb_vals(cv, off, tk, ev, nc):
    """Value components 0..nc−1 (nc ≤ _NVP) at the point of basis tk."""
    for c in range(nc):
        acc = 0.0
        for k in range(CHEB_N + 1):
            acc += tk[k] * cv[k, c]
        ev[c] = acc + off[c]


@njit(cache=True, nogil=True)
def _cheb_kernel(k0, k1, rate, n_ep, wb, xs, cm, segV, segG, segR, chiR, segW, init, grid, par, gco,
                 s_t, s_alt, s_f, s_dth, s_dv,
                 o_t, o_lat, o_lon, o_alt, o_vel, o_eul, o_q, o_w, o_f, o_dth, o_dv, o_air, o_wind):
    """Samples k0 ≤ k < k1 (t_k = k/rate) with the increments over (t_{k−1}, t_k].

    n_ep = 1: every sample in full into the o_* arrays (s_* unused). n_ep > 1 (the ADC
    path): every sample's t, alt, f^b, Δθ, Δv into s_*, and the samples k ≡ 0 (mod n_ep),
    the epoch ends, in full into o_* with Δθ, Δv summed over the epoch's n_ep samples."""
    n = xs.shape[0]
    cv = np.zeros((n + 1, _NVP))
    ci = np.zeros((n + 1, _NIP))
    vals = np.zeros((n, _NVP))
    tk = np.empty(n + 1)
    ev = np.zeros(_NVP)
    ei = np.zeros(_NIP)
    acc = np.empty(6)
    eacc = np.zeros(6)
    fprev = np.empty(6)
    off = np.zeros(_NVP)
    hints = np.full(4, -1, dtype=np.int64)
    H = par[P_GRIDH]
    nw = wb.shape[0] - 1
    t_prev = (k0 - 1) / rate
    iw = np.searchsorted(wb, t_prev) - 1  # wb[iw] < t_prev ≤ wb[iw+1]
    if iw < 0:
        iw = 0
    if iw > nw - 1:
        iw = nw - 1
    a = wb[iw]
    b = wb[iw + 1]
    hold = np.zeros(22)  # the command state of the last steady window (see _window_coefs)
    _window_coefs(a, b, xs, cm, segV, segG, segR, chiR, segW, init, grid, par, gco, vals, cv, ci, off, hints,
                  hold)
    _cheb_basis(((t_prev - a) - (b - t_prev)) / (b - a), tk)
    _cheb_ints(ci, off, tk, t_prev - a, ei)
    for c in range(6):
        fprev[c] = ei[c]
    j = 0  # next epoch row
    for k in range(k0, k1):
        tb = k / rate
        for c in range(6):
            acc[c] = -fprev[c]
        while tb > b and iw < nw - 1:
            _cheb_basis(1.0, tk)
            _cheb_ints(ci, off, tk, b - a, ei)
            for c in range(6):
                acc[c] += ei[c]
            iw += 1
            a = wb[iw]
            b = wb[iw + 1]
            _window_coefs(a, b, xs, cm, segV, segG, segR, chiR, segW, init, grid, par, gco, vals, cv, ci, off,
                          hints, hold)
        full = n_ep == 1 or k % n_ep == 0
        _cheb_basis(((tb - a) - (b - tb)) / (b - a), tk)
        _cheb_ints(ci, off, tk, tb - a, ei)
        for c in range(6):
            fprev[c] = ei[c]
            acc[c] += ei[c]
        if full:
            _cheb_vals(cv, off, tk, ev, _NV)
        else:
            _cheb_vals(cv, off, tk, ev, 8)  # f^b (0-2) is all the ADC-rate samples need
        if n_ep > 1:
            i = k - k0
            s_t[i] = tb
            s_alt[i] = _hermite(grid, H, tb, 2)
            for c in range(3):
                s_f[i, c] = ev[c]
                s_dth[i, c] = acc[c]
                s_dv[i, c] = acc[3 + c]
            for c in range(6):
                eacc[c] += acc[c]
        else:
            for c in range(6):
                eacc[c] = acc[c]
        if not full:
            continue
        o_t[j] = tb
        o_lat[j], o_lon[j], o_alt[j] = _hermite3(grid, H, tb)
        for c in range(3):
            o_f[j, c] = ev[c]
            o_w[j, c] = ev[3 + c]
            o_vel[j, c] = ev[6 + c]
            o_eul[j, c] = ev[9 + c]
            o_wind[j, c] = ev[17 + c]
            o_dth[j, c] = eacc[c]
            o_dv[j, c] = eacc[3 + c]
        o_air[j] = ev[16]
        qn = math.sqrt(ev[12] * ev[12] + ev[13] * ev[13] + ev[14] * ev[14] + ev[15] * ev[15])
        if ev[12] < 0.0:
            qn = -qn
        for c in range(4):
            o_q[j, c] = ev[12 + c] / qn
        for c in range(6):
            eacc[c] = 0.0
        j += 1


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


def _bspline5_matrix() -> np.ndarray:
    """bm[i, d]: coefficient of u^d of the uniform quintic B-spline basis B_i(u) on a span
    (B_i multiplies the coefficient i places after the span's first)."""
    from math import comb, factorial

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


def smoothstep(u):
    """The transition shape S(u) (vectorised, for docs and tests)."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u**4 * (35.0 - 84.0 * u + 70.0 * u**2 - 20.0 * u**3)


# =====================================================================================
# data types
# =====================================================================================


@dataclass
class TruthChunk:
    """Truth samples (SI). t (m,) s; lat, lon (m,) rad; alt (m,) m WGS84 ellipsoidal;
    vel_ned (m,3) m/s; q (m,4) q_b→n scalar first (w ≥ 0); euler (m,3) roll, pitch,
    heading rad (heading in (−π, π]); omega_b (m,3) ω_ib^b rad/s and f_b (m,3) specific
    force m/s² at t; dtheta (m,3) rad and dv (m,3) m/s: ∫ω_ib^b dt and ∫f^b dt over
    (t − 1/rate, t] (NaN where not defined); airspeed (m,) m/s true airspeed incl. gusts;
    wind_ned (m,3) m/s total wind (steady + gust)."""

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    vel_ned: np.ndarray
    q: np.ndarray
    euler: np.ndarray
    omega_b: np.ndarray
    f_b: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    airspeed: np.ndarray
    wind_ned: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    # aliases used by the auxiliary-sensor models (redins.sim.aiding.TruthChunk fields)
    @property
    def v_ned(self) -> np.ndarray:
        return self.vel_ned

    @property
    def q_bn(self) -> np.ndarray:
        return self.q

    @property
    def f_body(self) -> np.ndarray:
        return self.f_b

    @property
    def temp_c(self):
        """No housing temperature in the flight truth (see sim.temperature)."""
        return None

    @classmethod
    def concatenate(cls, chunks: list["TruthChunk"]) -> "TruthChunk":
        names = [f.name for f in cls.__dataclass_fields__.values()]
        return cls(**{n: np.concatenate([getattr(c, n) for c in chunks]) for n in names})

    def slice(self, a: int, b: int) -> "TruthChunk":
        names = [f.name for f in self.__dataclass_fields__.values()]
        return TruthChunk(**{n: getattr(self, n)[a:b] for n in names})

    def to_frame(self):
        """pandas DataFrame with the CONVENTIONS truth columns (degrees at this edge)."""
        import pandas as pd

        return pd.DataFrame({
            "t": self.t,
            "lat": np.degrees(self.lat),
            "lon": np.degrees(self.lon),
            "alt": self.alt,
            "vn": self.vel_ned[:, 0],
            "ve": self.vel_ned[:, 1],
            "vd": self.vel_ned[:, 2],
            "roll": np.degrees(self.euler[:, 0]),
            "pitch": np.degrees(self.euler[:, 1]),
            "heading": rot.heading_deg_0_360(self.euler[:, 2]),
            "qw": self.q[:, 0],
            "qx": self.q[:, 1],
            "qy": self.q[:, 2],
            "qz": self.q[:, 3],
            "airspeed": self.airspeed,
        })


@dataclass
class AdcTruth:
    """What the inertial modules need at every ADC sample: t (m,) s, alt (m,) m, f_b
    (m,3) m/s² at t, dtheta (m,3) rad and dv (m,3) m/s over (t − 1/rate, t]."""

    t: np.ndarray
    alt: np.ndarray
    f_b: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def slice(self, a: int, b: int) -> "AdcTruth":
        return AdcTruth(self.t[a:b], self.alt[a:b], self.f_b[a:b], self.dtheta[a:b], self.dv[a:b])


@dataclass(frozen=True)
class TruthState:
    """The state at one time (the CONVENTIONS sidecar's ``[initial]`` at t = 0)."""

    t: float
    lat: float
    lon: float
    alt: float
    vel_ned: np.ndarray
    q: np.ndarray
    euler: np.ndarray
    omega_b: np.ndarray
    f_b: np.ndarray


@dataclass(frozen=True)
class Phase:
    """A named part of the flight plan, [t0, t1] s (``key`` names the scenario item)."""

    t0: float
    t1: float
    name: str
    key: str = ""


# =====================================================================================
# planner
# =====================================================================================


class _Channel:
    """Holds joined by smooth-step transitions: rows (t_start, t_end, y_from, y_to)."""

    def __init__(self, y0: float):
        self.init = float(y0)
        self.rows: list[tuple[float, float, float, float]] = []  # appended by add() only
        self._arr: np.ndarray | None = None

    @property
    def end(self) -> float:
        return self.rows[-1][1] if self.rows else -math.inf

    @property
    def final(self) -> float:
        return self.rows[-1][3] if self.rows else self.init

    def add(self, ts: float, duration: float, y1: float) -> float:
        if ts < self.end - 1e-9:
            raise RuntimeError("overlapping transitions")  # planner bug
        if duration <= 0.0:
            raise RuntimeError("empty transition")
        self.rows.append((float(ts), float(ts + duration), self.final, float(y1)))
        self._arr = None
        return ts + duration

    def array(self) -> np.ndarray:
        """The rows as a (k, 4) array (kept until the next add(); do not modify it)."""
        if self._arr is None:
            self._arr = (np.ascontiguousarray(np.array(self.rows, dtype=float)) if self.rows
                         else np.zeros((0, 4)))
        return self._arr


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_E = math.sqrt(earth.E2)


def _iso(lat: float) -> float:
    s = math.sin(lat)
    return math.atanh(s) - _E * math.atanh(_E * s)


def _rhumb_inverse(lat1, lon1, lat2, lon2, h):
    """Bearing (rad) and length (m, at height h) of the rhumb line 1 → 2 on WGS84."""
    dlon = _wrap(lon2 - lon1)
    dlat = lat2 - lat1
    dpsi = _iso(lat2) - _iso(lat1)
    rm, rn = earth.radii(0.5 * (lat1 + lat2))
    marc = (rm + h) * dlat
    k = marc / dpsi if abs(dpsi) > 1e-12 else (rn + h) * math.cos(0.5 * (lat1 + lat2))
    brg = math.atan2(dlon, dpsi) if (abs(dlon) > 0 or abs(dpsi) > 0) else 0.0
    return brg, math.hypot(marc, k * dlon)


def _rhumb_direct(lat1, lon1, brg, s, h):
    """End point of the rhumb line of bearing brg and length s (m, at height h)."""
    marc = s * math.cos(brg)
    dlat = 0.0
    for _ in range(3):
        rm, rn = earth.radii(lat1 + 0.5 * dlat)
        dlat = marc / (rm + h)
    lat2 = lat1 + dlat
    dpsi = _iso(lat2) - _iso(lat1)
    rm, rn = earth.radii(lat1 + 0.5 * dlat)
    k = (rm + h) * dlat / dpsi if abs(dpsi) > 1e-12 else (rn + h) * math.cos(lat1)
    return lat2, lon1 + s * math.sin(brg) / k


def _offset(lat, lon, h, chi, x, y):
    """Point displaced by x along chi and y to its right (m, local plane)."""
    north = x * math.cos(chi) - y * math.sin(chi)
    east = x * math.sin(chi) + y * math.cos(chi)
    rm, rn = earth.radii(lat)
    return lat + north / (rm + h), lon + east / ((rn + h) * math.cos(lat))


_GLX, _GLW = np.polynomial.legendre.leggauss(8)


_BRENT_RTOL = 4.0 * float(np.finfo(float).eps)


def _brentq(f, xa: float, xb: float, xtol: float = 2e-12, rtol: float = _BRENT_RTOL, maxiter: int = 100) -> float:
    """Root of f in [xa, xb]: Brent's method, step for step the arithmetic of
    ``scipy.optimize.brentq`` (its C ``brentq``, so the plan is the same to the bit),
    written out here because SciPy's wrapper leaves a reference cycle per call (a
    self-referencing closure): the ~500 calls of a long plan fed the cyclic garbage
    collector enough to trigger a full collection (~0.1 s) inside every simulation."""

    def ev(x):
        fx = float(f(x))
        if math.isnan(fx):
            raise ValueError(f"The function value at x={x:.6f} is NaN; solver cannot continue.")
        return fx

    xpre, xcur = float(xa), float(xb)
    xblk = fblk = spre = scur = 0.0
    fpre = ev(xpre)
    fcur = ev(xcur)
    if fpre * fcur > 0:
        raise ValueError("f(a) and f(b) must have different signs")
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    for _ in range(maxiter):
        if fpre * fcur < 0:
            xblk = xpre
            fblk = fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre = xcur
            xcur = xblk
            xblk = xpre
            fpre = fcur
            fcur = fblk
            fblk = fpre
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            lim_a = abs(spre)
            lim_b = 3 * abs(sbis) - delta
            if 2 * abs(stry) < (lim_a if lim_a < lim_b else lim_b):  # good short step
                spre = scur
                scur = stry
            else:  # bisect
                spre = sbis
                scur = sbis
        else:  # bisect
            spre = sbis
            scur = sbis
        xpre = xcur
        fpre = fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = ev(xcur)
    raise RuntimeError(f"Failed to converge after {maxiter} iterations, value is {xcur:f}.")


@njit(cache=True)
def _track_angles(R, chi0, r_init):
    """χ at the start of every track-rate transition (rows t_start, t_end, r_from, r_to):
    χ₀ + ∫r, the holds exactly, each transition by its mean rate."""
    chis = np.zeros(R.shape[0])
    chi = chi0
    t_prev = 0.0
    r_prev = r_init
    for j in range(R.shape[0]):
        ts = R[j, 0]
        te = R[j, 1]
        y0 = R[j, 2]
        y1 = R[j, 3]
        chi += r_prev * (ts - t_prev)
        chis[j] = chi
        chi += y0 * (te - ts) + 0.5 * (y1 - y0) * (te - ts)
        t_prev = te
        r_prev = y1
    return chis


class _Planner:
    """Turns the scenario's flight plan into command channels and the position grid."""

    def __init__(self, scn: Scenario):
        self.scn = scn
        self.src = scn.source
        st = scn.start
        self.af = scn.airframe
        self.lat0 = math.radians(st.lat)
        self.lon0 = math.radians(st.lon)
        self.h0 = st.alt
        self.chi0 = math.radians(st.heading_deg)
        air = st.airborne
        self.V = _Channel(st.speed)
        self.G = _Channel(math.radians(st.flight_path_deg) if air else 0.0)
        self.R = _Channel(math.radians(st.turn_rate_dps) if air else 0.0)
        self.W = _Channel(1.0 if air else 0.0)
        self.phases: list[Phase] = []
        self.t_end_plan = 0.0
        self.touchdown = None
        self.stop = None
        self._packed = None
        self._brk = None
        self.duration = scn.duration
        # position grid, filled progressively (node i at t = i·GRID_STEP)
        self.H = GRID_STEP
        n0 = 4096 if scn.duration is None else int(math.ceil(scn.duration / GRID_STEP)) + 8
        self.grid = np.zeros((n0, 6))
        self.grid[0, :3] = (self.lat0, self.lon0, self.h0)
        self.n_done = 0  # nodes 0..n_done have positions

    # ---- channels -------------------------------------------------------------------

    def packed(self):
        if self._packed is None:
            R = self.R.array()
            chis = _track_angles(R, self.chi0, self.R.init)
            init = np.array([self.V.init, self.G.init, self.R.init, self.chi0, self.W.init])
            self._packed = (self.V.array(), self.G.array(), R, chis, self.W.array(), init)
        return self._packed

    def _add(self, ch: _Channel, ts: float, T: float, y1: float) -> float:
        self._packed = None
        self._brk = None
        return ch.add(ts, T, y1)

    def _brk_array(self) -> np.ndarray:
        """Sorted start and end times of the V and γ transitions (quadrature breakpoints)."""
        if self._brk is None:
            self._brk = np.sort(np.array([x for ch in (self.V, self.G) for row in ch.rows for x in row[:2]],
                                         dtype=float))
        return self._brk

    def cmd(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        segV, segG, segR, chiR, segW, init = self.packed()
        return _cmd_many(t, segV, segG, segR, chiR, segW, init)

    def _nodes(self, t0: float, t1: float, extra=()):
        """Composite Gauss-Legendre nodes/weights on [t0, t1], split at the transitions
        (and at ``extra``), ⌈length/5 s⌉ panels of 8 nodes per piece."""
        if not t1 > t0:
            return np.zeros(0), np.zeros(0)
        return _gl_nodes(float(t0), float(t1), self._brk_array(), np.asarray(extra, dtype=float), _GLX, _GLW)

    def _dist_climb(self, t0: float, t1: float) -> tuple[float, float]:
        if t1 <= t0:
            return 0.0, 0.0
        segV, segG, segR, chiR, segW, init = self.packed()
        return _gl_dist_climb(float(t0), float(t1), self._brk_array(), _GLX, _GLW, segV, segG, init[0], init[1])

    def dist(self, t0: float, t1: float) -> float:
        """Horizontal distance flown in [t0, t1] (∫V cosγ dt)."""
        return self._dist_climb(t0, t1)[0]

    def climb(self, t0: float, t1: float) -> float:
        """Altitude gained in [t0, t1] (∫V sinγ dt, exact: ḣ = V sinγ)."""
        return self._dist_climb(t0, t1)[1]

    def time_for_distance(self, t0: float, s: float) -> float:
        if s <= 0.0:
            return t0
        c0 = self.cmd(t0)[0]
        vh = max(float(c0[0] * math.cos(c0[2])), 1.0)
        hi = t0 + 1.2 * s / vh + 10.0
        while self.dist(t0, hi) < s:
            hi = t0 + 2.0 * (hi - t0)
        return _brentq(lambda t: self.dist(t0, t) - s, t0, hi, xtol=1e-7, rtol=1e-14)

    # ---- position grid -----------------------------------------------------------------

    def _ensure(self, n: int):
        if n >= self.grid.shape[0]:
            new = np.zeros((max(n + 1, 2 * self.grid.shape[0]), 6))
            new[: self.grid.shape[0]] = self.grid
            self.grid = new

    def advance(self, t: float):
        """Integrate the grid up to the last node ≤ t (the channels are final up to t)."""
        i1 = int(math.floor(t / self.H + 1e-9))
        if i1 <= self.n_done:
            return
        self._ensure(i1 + 1)
        segV, segG, segR, chiR, segW, init = self.packed()
        _grid_fill(self.grid, self.n_done, i1, self.H, segV, segG, segR, chiR, init)
        self.n_done = i1

    def position(self, t: float):
        """(lat, lon, alt) at t (channels final up to t)."""
        self.advance(t)
        i = int(math.floor(t / self.H + 1e-9))
        i = min(i, self.n_done)
        segV, segG, segR, chiR, segW, init = self.packed()
        return _rk4_partial(self.grid, i, t - i * self.H, self.H, segV, segG, segR, chiR, init)

    # ---- manoeuvres -------------------------------------------------------------------

    def plan_speed(self, t0: float, v_target: float, a_max: float) -> None:
        t0 = max(t0, self.V.end)
        dv = v_target - self.V.final
        if abs(dv) > 1e-9:
            self._add(self.V, t0, abs(dv) * _SMAX / a_max, v_target)

    def _gamma_prof(self, t0, g_cur, g_pk, th, tp):
        """Tentative γ transitions [(ts, T, from, to)]: g_cur → g_pk, hold th, → 0."""
        rows = []
        t = t0
        if abs(g_pk - g_cur) > 1e-12:
            rows.append((t, tp, g_cur, g_pk))
            t += tp
        t += th
        rows.append((t, tp, g_pk, 0.0))
        return rows, t + tp

    def _climb_with(self, t0, rows, t_end):
        """Altitude change over [t0, t_end] with γ given by tentative rows (γ before the
        first row = its 'from' value)."""
        if not t_end > t0:
            return 0.0
        segV, segG, segR, chiR, segW, init = self.packed()
        return _gl_climb_with(float(t0), float(t_end), self._brk_array(), _GLX, _GLW, segV, init[0],
                              np.array(rows, dtype=float).reshape(-1, 4))

    def plan_altitude(self, t_ref: float, h_ref: float, h_target: float) -> float:
        """Schedule γ so that the altitude (h_ref at t_ref) reaches h_target; returns the
        time the level-off ends (or the start time if nothing is to be done)."""
        t0 = max(t_ref, self.G.end)
        h0 = h_ref + self.climb(t_ref, t0)
        dh = h_target - h0
        g_cur = self.G.final
        tp = self.af.pitch_time
        if abs(dh) < 0.01 and g_cur == 0.0:
            return t0
        gc = math.radians(self.af.climb_angle_deg) if dh > 0 else -math.radians(self.af.descent_angle_deg)
        if g_cur != 0.0 and math.copysign(1.0, g_cur) == math.copysign(1.0, dh) and \
                abs(g_cur) > abs(gc):
            gc = g_cur  # keep the steeper current climb/descent angle

        def f(th, gpk):
            rows, te = self._gamma_prof(t0, g_cur, gpk, th, tp)
            return self._climb_with(t0, rows, te) - dh

        f0 = f(0.0, gc)
        if (f0 > 0) == (dh > 0) or abs(f0) < 1e-9:
            # even the shortest manoeuvre at gc overshoots: lower the peak angle
            if g_cur == 0.0:
                gpk = _brentq(lambda g: f(0.0, g), 1e-9 * math.copysign(1, gc), gc, xtol=1e-13)
                th = 0.0
            else:
                gpk, th = g_cur, 0.0  # level off now (accept the small overshoot)
        else:
            gpk = gc
            th_hi = abs(dh) / (max(self.cmd(t0)[0, 0], 1.0) * abs(math.sin(gc))) + 10.0
            for _ in range(60):
                if (f(th_hi, gc) > 0) == (dh > 0):
                    break
                th_hi *= 2.0
            else:
                raise RuntimeError("altitude plan: no bracket")
            th = _brentq(lambda x: f(x, gc), 0.0, th_hi, xtol=1e-8)
        rows, te = self._gamma_prof(t0, g_cur, gpk, th, tp)
        for ts, T, _, y1 in rows:
            self._add(self.G, ts, T, y1)
        return te

    def turn_profile(self, vh: float, dchi: float):
        tr = self.af.roll_time
        rmax = min(math.radians(self.af.max_turn_rate_dps),
                   G_BANK * math.tan(math.radians(self.af.max_bank_deg)) / max(vh, 1.0))
        a = abs(dchi)
        if a >= rmax * tr:
            rc, th = rmax, a / rmax - tr
        else:
            rc, th = a / tr, 0.0
        return math.copysign(rc, dchi), tr, th

    def turn_displacement(self, ts: float, rc: float, tr: float, th: float):
        """(along, right) displacement (m) of a turn starting at ts, in its inbound frame."""
        segV, segG, segR, chiR, segW, init = self.packed()
        return _gl_turn(float(ts), float(rc), float(tr), float(th), self._brk_array(), _GLX, _GLW,
                        segV, segG, init[0], init[1])

    def plan_turn(self, tL: float, PL, chi_in: float, W, N, key: str, key_next: str) -> float:
        """Turn from the leg (start tL at PL, track chi_in) onto the rhumb line towards N:
        a fly-by turn at W (fly-over for turns above 120°), or with W None a turn now
        ("direct to"). The outbound track is aimed from the predicted end of the turn, so
        errors of the prediction never accumulate. Returns the time the turn ends."""
        lat_n, lon_n = N
        if W is None:
            D = 0.0
            dchi = _wrap(_rhumb_inverse(PL[0], PL[1], lat_n, lon_n, PL[2])[0] - chi_in)
        else:
            brg, d0 = _rhumb_inverse(PL[0], PL[1], W[0], W[1], PL[2])
            D = d0 * math.cos(_wrap(brg - chi_in))
            dchi = _wrap(_rhumb_inverse(W[0], W[1], lat_n, lon_n, PL[2])[0] - chi_in)
        ts = self.time_for_distance(tL, D)
        converged = False
        d_next = math.inf
        for _ in range(20):
            if abs(dchi) < 1e-9:
                converged = True
                break
            c = self.cmd(ts)[0]
            rc, tr, th = self.turn_profile(c[0] * math.cos(c[2]), dchi)
            x, y = self.turn_displacement(ts, rc, tr, th)
            lead = 0.0
            if W is not None and abs(dchi) <= math.radians(120.0):
                lead = math.hypot(x, y) / (2.0 * math.cos(0.5 * dchi))
            ts_new = self.time_for_distance(tL, max(D - lead, 0.0))
            if abs(ts_new - ts) > 1e-6:
                ts = ts_new
                c = self.cmd(ts)[0]
                rc, tr, th = self.turn_profile(c[0] * math.cos(c[2]), dchi)
                x, y = self.turn_displacement(ts, rc, tr, th)
            h_s = PL[2] + self.climb(tL, ts)
            s_lat, s_lon = _rhumb_direct(PL[0], PL[1], chi_in, self.dist(tL, ts), h_s)
            e_lat, e_lon = _offset(s_lat, s_lon, h_s, chi_in, x, y)
            brg_n, d_next = _rhumb_inverse(e_lat, e_lon, lat_n, lon_n, h_s)
            new = _wrap(brg_n - chi_in)
            if new * dchi < 0.0 and abs(new - dchi) > math.pi:
                new += math.copysign(2.0 * math.pi, dchi)  # keep turning the same way past 180°
            if abs(new - dchi) < 1e-10:
                dchi = new
                converged = True
                break
            dchi = new
        if abs(dchi) < 1e-9:
            return ts
        c = self.cmd(ts)[0]
        vh = c[0] * math.cos(c[2])
        rc, tr, th = self.turn_profile(vh, dchi)
        radius = vh / abs(rc)
        if not converged or d_next < 2.0 * radius or abs(dchi) > 1.5 * math.pi:
            raise ConfigError(
                f"{self.src}: key '{key_next}': the point cannot be reached from the turn at "
                f"'{key}' (turn radius {radius:.0f} m, {math.degrees(abs(dchi)):.0f}° turn); "
                "move it further away or add a waypoint in between")
        self._add(self.R, ts, tr, rc)
        te = self._add(self.R, ts + tr + th, tr, 0.0)
        self.phases.append(Phase(ts, te, "turn", key))
        return te

    # ---- the plan ---------------------------------------------------------------------

    def run(self) -> None:
        scn = self.scn
        st = scn.start
        t = st.hold
        if st.hold > 0:
            self.phases.append(Phase(0.0, st.hold, "parked" if not st.airborne else "steady", "start"))
        h_gnd = st.alt
        if scn.takeoff is not None:
            to = scn.takeoff
            t_rot = self._add(self.V, t, to.rotate_speed * _SMAX / to.accel, to.rotate_speed)
            self.phases.append(Phase(t, t_rot, "takeoff roll", "takeoff"))
            self._add(self.W, t_rot, to.rotation_time, 1.0)
            t_air = self._add(self.G, t_rot, to.rotation_time, math.radians(to.climb_angle_deg))
            self.phases.append(Phase(t_rot, t_air, "rotation", "takeoff"))
            gained = self.climb(t_rot, t_air)
            if to.turn_height > gained:
                v = to.rotate_speed * math.sin(math.radians(to.climb_angle_deg))
                t_top = t_air + (to.turn_height - gained) / v
            else:
                t_top = t_air
            self.phases.append(Phase(t_air, t_top, "initial climb", "takeoff"))
            t = t_top
        elif not st.airborne:
            self.t_end_plan = st.hold
            return

        if not scn.route.waypoints and scn.landing is None:
            if scn.takeoff is not None:
                lat, lon, alt = self.position(t)
                self.t_end_plan = self.plan_altitude(t, alt, h_gnd + scn.takeoff.turn_height)
            else:
                self.t_end_plan = t
            return
        self._fly(t, self._targets())

    def _targets(self):
        """Iterator over (Waypoint, key, kind) with kind 'route'/'arrival'/'if'/'final'."""
        scn = self.scn
        wps = scn.route.waypoints
        land = scn.landing

        def gen():
            if wps:
                n_pass = 0
                while True:
                    for i, w in enumerate(wps):
                        yield w, f"route.waypoints.{i}", "route", i
                    n_pass += 1
                    if scn.route.repeat == "fill":
                        if not self._another_pass():
                            break
                    elif n_pass >= scn.route.repeat:
                        break
            if land is not None:
                for i, w in enumerate(land.arrival):
                    yield w, f"landing.arrival.{i}", "arrival", i
                yield self._if_point(), "landing", "if", 0
                yield self._threshold(), "landing", "final", 0

        return gen()

    def _threshold(self) -> Waypoint:
        land = self.scn.landing
        st = self.scn.start
        return Waypoint(lat=land.lat if land.lat is not None else st.lat,
                        lon=land.lon if land.lon is not None else st.lon,
                        alt=land.alt if land.alt is not None else st.alt,
                        speed=land.approach_speed)

    def _landing_heading(self) -> float:
        land = self.scn.landing
        return math.radians(land.heading_deg if land.heading_deg is not None else self.scn.start.heading_deg)

    def _if_point(self) -> Waypoint:
        land = self.scn.landing
        thr = self._threshold()
        s_gs = land.approach_height / math.tan(math.radians(land.glide_slope_deg))
        s_if = s_gs + 0.5 * land.approach_speed * self.af.pitch_time + land.intercept_distance
        lat, lon = _rhumb_direct(math.radians(thr.lat), math.radians(thr.lon),
                                 self._landing_heading() + math.pi, s_if, thr.alt)
        return Waypoint(lat=math.degrees(lat), lon=math.degrees(lon),
                        alt=thr.alt + land.approach_height, speed=land.approach_speed)

    def _another_pass(self) -> bool:
        """'fill': is there time for one more pass of the route and the landing?"""
        scn = self.scn
        wps = scn.route.waypoints
        t_now = self._fill_clock
        pts = [(math.radians(w.lat), math.radians(w.lon), w.speed) for w in wps]
        t_pass = 0.0
        for a, b in zip(pts, pts[1:] + pts[:1]):
            t_pass += _rhumb_inverse(a[0], a[1], b[0], b[1], 0.0)[1] / b[2]
        t_pass = 1.1 * t_pass + 30.0 * len(pts)
        land = scn.landing
        home = [(math.radians(w.lat), math.radians(w.lon), w.speed) for w in land.arrival]
        ifp, thr = self._if_point(), self._threshold()
        home += [(math.radians(ifp.lat), math.radians(ifp.lon), ifp.speed),
                 (math.radians(thr.lat), math.radians(thr.lon), thr.speed)]
        t_home = 0.0
        for a, b in zip([pts[-1]] + home[:-1], home):
            t_home += _rhumb_inverse(a[0], a[1], b[0], b[1], 0.0)[1] / b[2]
        t_home = 1.2 * t_home + 60.0 * len(home) + land.derotation_time \
            + land.approach_speed * _SMAX / land.decel + 300.0
        if self._last_pass_time is not None:
            t_pass = max(t_pass, self._last_pass_time)
        return t_now + t_pass + t_home < self.duration

    def _fly(self, t: float, targets) -> None:
        scn = self.scn
        af = self.af
        self._fill_clock = t
        self._last_pass_time = None
        pass_start = None
        it = iter(targets)
        cur = next(it, None)
        tL = t
        lat, lon, alt = self.position(tL)
        # first: turn towards the first target, now
        if cur is not None and cur[2] != "final":
            w, key, kind, _ = cur
            self.plan_speed(tL, w.speed, af.max_accel)
            self.plan_altitude(tL, alt, w.alt)
            te = self.plan_turn(tL, (lat, lon, alt), self._chi(tL), None,
                                (math.radians(w.lat), math.radians(w.lon)),
                                "takeoff" if scn.takeoff is not None else "start", key)
            tL = te
        while cur is not None:
            w, key, kind, index = cur
            if self.duration is not None and tL > self.duration:
                if scn.landing is not None:
                    raise ConfigError(
                        f"{self.src}: key 'duration': the landing ends after the duration "
                        f"{self.duration:.0f} s (the plan reaches '{key}' only at {tL:.0f} s)")
                break
            lat, lon, alt = self.position(tL)
            if kind == "final":
                self._final_approach(tL, (lat, lon, alt))
                return
            if kind == "route" and index == 0:
                if pass_start is not None:
                    self._last_pass_time = tL - pass_start
                pass_start = tL
            self.plan_speed(tL, w.speed, af.max_accel)
            self.plan_altitude(tL, alt, w.alt)
            self._fill_clock = tL
            nxt = next(it, None)
            if nxt is None:
                self.phases.append(Phase(tL, tL, "leg", key))
                self.t_end_plan = max(tL, self.G.end, self.V.end)
                return
            wn = nxt[0]
            t0 = tL
            te = self.plan_turn(tL, (lat, lon, alt), self._chi(tL),
                                (math.radians(w.lat), math.radians(w.lon)),
                                (math.radians(wn.lat), math.radians(wn.lon)), key, nxt[1])
            self.phases.append(Phase(t0, te, "leg", key))
            tL = te
            cur = nxt
        self.t_end_plan = max(tL, self.G.end, self.V.end)

    def _chi(self, t: float) -> float:
        return float(self.cmd(t)[0, 6])

    def _final_approach(self, tL: float, PL) -> None:
        land = self.scn.landing
        thr = self._threshold()
        lat_t, lon_t, h_thr = math.radians(thr.lat), math.radians(thr.lon), thr.alt
        gs = math.radians(land.glide_slope_deg)
        tp = self.af.pitch_time
        chi = self._chi(tL)
        brg, d0 = _rhumb_inverse(PL[0], PL[1], lat_t, lon_t, PL[2])
        D = d0 * math.cos(_wrap(brg - chi))
        t0 = max(tL, self.G.end)
        h0 = PL[2] + self.climb(tL, t0)
        c0 = self.cmd(t0)[0]
        s_need = (h0 - h_thr) / math.tan(gs) + 0.5 * c0[0] * tp
        s_flown = self.dist(tL, t0)
        t_gs = t0 if D - s_need <= s_flown else self.time_for_distance(tL, D - s_need)
        t_hold = self._add(self.G, t_gs, tp, -gs)
        self.phases.append(Phase(tL, t_gs, "final", "landing"))
        h_gs = h0 + self.climb(t0, t_gs)
        vapp = float(self.cmd(t_hold)[0, 0])
        tf = max(2.0 * land.flare_height / (vapp * math.sin(gs)), 1.0)
        h_hold = h_gs + self.climb(t_gs, t_hold)

        def miss(t_f):
            rows = [(t_f, tf, -gs, 0.0)]
            segV, init = self.packed()[0], self.packed()[5]
            loss = _gl_speed_int(t_hold, t_f, self._brk_array(), _GLX, _GLW, segV, init[0]) * math.sin(-gs) \
                if t_f > t_hold else 0.0
            return h_hold + loss + self._climb_with(t_f, rows, t_f + tf) - h_thr

        hi = t_hold + 2.0 * (h_hold - h_thr) / (vapp * math.sin(gs)) + 60.0
        if miss(t_hold) < 0:
            raise ConfigError(f"{self.src}: key 'landing': the glide path starts too low for "
                              "the flare; raise approach_height or lower flare_height")
        t_f = _brentq(miss, t_hold, hi, xtol=1e-9)
        t_td = self._add(self.G, t_f, tf, 0.0)
        self.phases.append(Phase(t_gs, t_f, "glide path", "landing"))
        self.phases.append(Phase(t_f, t_td, "flare", "landing"))
        t_dr = self._add(self.W, t_td, land.derotation_time, 0.0)
        self.phases.append(Phase(t_td, t_dr, "derotation", "landing"))
        t_stop = self._add(self.V, max(t_dr, self.V.end), vapp * _SMAX / land.decel, 0.0)
        self.phases.append(Phase(t_dr, t_stop, "rollout", "landing"))
        self.touchdown = t_td
        self.stop = t_stop
        self.t_end_plan = t_stop
        if self.duration is not None and t_stop > self.duration:
            raise ConfigError(f"{self.src}: key 'duration': the landing ends at {t_stop:.0f} s, "
                              f"after the duration {self.duration:.0f} s")


# =====================================================================================
# the generator
# =====================================================================================


_MIN_PART_SAMPLES = 4096  # a chunk is split over threads in parts of at least this many samples
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def default_workers() -> int:
    """Threads for the truth evaluation: the CPUs this process may run on, at most 2."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(2, n))


def _truth_pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=3, thread_name_prefix="redins-truth-part")
        return _POOL


class TrajectoryGenerator:
    """Truth of one scenario: ``chunks(rate_hz)`` streams samples with exact increments.

    >>> gen = TrajectoryGenerator(load_scenario("short"))
    >>> for chunk in gen.chunks(1000.0): ...
    """

    def __init__(self, scenario: Scenario | str | Path, workers: int | None = None):
        scn = load_scenario(scenario)
        self.scenario = scn
        self.workers = default_workers() if workers is None else max(1, int(workers))
        """Threads that share the evaluation of each chunk (any number gives the same bits)."""
        pl = _Planner(scn)
        pl.run()
        self.phases: list[Phase] = sorted(pl.phases, key=lambda p: (p.t0, p.t1))
        self.touchdown_time: float | None = pl.touchdown
        self.stop_time: float | None = pl.stop
        self.plan_end: float = pl.t_end_plan
        if scn.duration is not None:
            self.duration = float(scn.duration)
        else:
            self.duration = float(pl.t_end_plan + 60.0)
        if self.stop_time is not None and self.stop_time < self.duration:
            self.phases.append(Phase(self.stop_time, self.duration, "parked", "landing"))
        pl.advance(self.duration + 2.0 * GRID_STEP)
        n = pl.n_done + 1
        self._grid = np.ascontiguousarray(pl.grid[:n])
        self._cmds = pl.packed()
        self._planner = pl

        wind = scn.wind.ned_vector()
        par = np.zeros(N_PAR)
        par[P_GBANK] = G_BANK
        par[P_AOA] = math.radians(scn.airframe.aoa_deg)
        par[P_VREF] = scn.airframe.aoa_ref_speed
        par[P_WN:P_WD + 1] = wind
        if not scn.start.airborne:
            par[P_PHIG] = math.radians(scn.start.roll_deg)
            par[P_THG] = math.radians(scn.start.pitch_deg)
        par[P_HS] = GUST_KNOT_STEP
        par[P_GRIDH] = GRID_STEP
        tb = scn.wind.turbulence
        if tb is not None and (tb.sigma > 0 or any(x > 0 for x in tb.attitude_sigma_deg)):
            par[P_GUST] = 1.0
            par[P_SROLL:P_SYAW + 1] = np.radians(tb.attitude_sigma_deg)
            par[P_SGUST] = tb.sigma
            nk = int(math.ceil(self.duration / GUST_KNOT_STEP)) + 8
            tk = np.maximum(np.arange(nk) - 2.0, 0.0) * GUST_KNOT_STEP  # centre of each basis function
            vk = np.maximum(pl.cmd(tk)[:, 0], 5.0)
            a = np.exp(-GUST_KNOT_STEP * vk / tb.length)
            seed = tb.seed if tb.seed is not None else scn.seed
            rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x7475726275])
            self._gco = np.ascontiguousarray(_ar1(normals(rng, (nk, 3)), a))
        else:
            self._gco = np.zeros((8, 3))
        self._par = par
        self._wb = self._windows(pl)

    def _windows(self, pl: "_Planner") -> np.ndarray:
        """Window boundaries: every CHEB_WINDOW-th grid node, the last node and every
        command breakpoint (s)."""
        n = self._grid.shape[0]
        t_max = (n - 1) * GRID_STEP
        idx = np.arange(n)
        base = idx[(idx % CHEB_WINDOW == 0) | (idx == n - 1)] * GRID_STEP
        brk = [x for ch in (pl.V, pl.G, pl.R, pl.W) for row in ch.rows for x in row[:2] if 0.0 < x < t_max]
        wb = np.unique(np.concatenate([base, np.array(brk, dtype=float)]))
        keep = np.concatenate([[True], np.diff(wb) > 1e-7])
        return np.ascontiguousarray(wb[keep])

    # ---- public ---------------------------------------------------------------------

    def n_samples(self, rate_hz: float) -> int:
        """Number of samples at rate_hz: k = 1 … floor(duration·rate)."""
        return int(math.floor(self.duration * rate_hz + 1e-9))

    def chunks(self, rate_hz: float, chunk_s: float = 60.0, method: str = "chebyshev") -> Iterator[TruthChunk]:
        """Samples t_k = k/rate, k = 1 … floor(duration·rate), in chunks of chunk_s
        seconds; each carries Δθ, Δv over (t_{k−1}, t_k]. The state at t = 0 is
        :meth:`initial_state`. ``method="simpson"`` is the slower reference path
        (direct evaluation at every sample, composite Simpson increments)."""
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if method not in ("chebyshev", "simpson"):
            raise ValueError("method must be 'chebyshev' or 'simpson'")
        n = self.n_samples(rate_hz)
        m = max(1, int(round(chunk_s * rate_hz)))
        k = 1
        while k <= n:
            k1 = min(n + 1, k + m)
            yield self._run(k, k1, float(rate_hz), method)
            k = k1

    def epoch_chunks(self, rate_hz: float, n: int, chunk_s: float = 60.0) -> Iterator[tuple["AdcTruth", TruthChunk]]:
        """The ADC path's truth: per chunk of chunk_s seconds (a whole number of epochs of
        n samples), the samples at rate_hz that the sensor models need (:class:`AdcTruth`)
        and the full truth at the epoch ends (every n-th sample) with the increments over
        each epoch — the same values as :meth:`chunks` at those samples, without
        computing the rest at every sample."""
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        n = int(n)
        if n < 1:
            raise ValueError("n must be >= 1")
        total = self.n_samples(rate_hz)
        total -= total % n
        m = max(1, int(round(chunk_s * rate_hz / n))) * n
        k = 1
        while k <= total:
            k1 = min(total + 1, k + m)
            yield self._run_epochs(k, k1, float(rate_hz), n)
            k = k1

    def generate(self, rate_hz: float, method: str = "chebyshev") -> TruthChunk:
        """All samples at rate_hz in one chunk (short flights)."""
        return self._run(1, self.n_samples(rate_hz) + 1, float(rate_hz), method)

    def states(self, t) -> TruthChunk:
        """Truth at arbitrary times (no increments: dtheta, dv are NaN)."""
        ts = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)))
        m = ts.shape[0]
        o = self._alloc(m)
        segV, segG, segR, chiR, segW, init = self._cmds
        _states_kernel(ts, segV, segG, segR, chiR, segW, init, self._grid, self._par, self._gco,
                       o["lat"], o["lon"], o["alt"], o["vel_ned"], o["euler"], o["omega_b"], o["f_b"],
                       o["airspeed"], o["wind_ned"])
        o["t"][:] = ts
        o["dtheta"][:] = np.nan
        o["dv"][:] = np.nan
        return self._finish(o)

    def initial_state(self) -> TruthState:
        """State at t = 0 (the sidecar's ``[initial]``: the row before the first sample)."""
        s = self.states([0.0])
        return TruthState(t=0.0, lat=float(s.lat[0]), lon=float(s.lon[0]), alt=float(s.alt[0]),
                          vel_ned=s.vel_ned[0].copy(), q=s.q[0].copy(), euler=s.euler[0].copy(),
                          omega_b=s.omega_b[0].copy(), f_b=s.f_b[0].copy())

    def commands(self, t) -> dict[str, np.ndarray]:
        """The command profiles at times t: V, V_dot, gamma, gamma_dot, r, r_dot, chi, w, w_dot."""
        c = self._planner.cmd(t)
        names = ["V", "V_dot", "gamma", "gamma_dot", "r", "r_dot", "chi", "w", "w_dot"]
        return {n: c[:, i] for i, n in enumerate(names)}

    def phase(self, name: str) -> list[Phase]:
        return [p for p in self.phases if p.name == name]

    # ---- internals --------------------------------------------------------------------

    @staticmethod
    def _alloc(m: int) -> dict[str, np.ndarray]:
        o = {k: np.empty(m) for k in ("t", "lat", "lon", "alt", "airspeed")}
        for k in ("vel_ned", "euler", "omega_b", "f_b", "dtheta", "dv", "wind_ned"):
            o[k] = np.empty((m, 3))
        return o

    def _finish(self, o) -> TruthChunk:
        o["euler"][:, 2] = rot.wrap_pi(o["euler"][:, 2])
        if "q" not in o:
            o["q"] = _quat_rows(o["euler"])
        return TruthChunk(**o)

    def _run(self, k0: int, k1: int, rate: float, method: str = "chebyshev") -> TruthChunk:
        m = k1 - k0
        o = self._alloc(m)
        segV, segG, segR, chiR, segW, init = self._cmds
        if method == "simpson":
            nsub = max(1, int(math.ceil(1.0 / (rate * QUAD_MAX_STEP) - 1e-9)))
            _simpson_kernel(k0, k1, rate, nsub, segV, segG, segR, chiR, segW, init, self._grid, self._par,
                            self._gco, o["t"], o["lat"], o["lon"], o["alt"], o["vel_ned"],
                            o["euler"], o["omega_b"], o["f_b"], o["dtheta"], o["dv"], o["airspeed"],
                            o["wind_ned"])
        else:
            o["q"] = np.empty((m, 4))
            e1, e2 = np.empty(0), np.empty((0, 3))
            self._cheb(k0, k1, rate, 1, (e1, e1, e2, e2, e2), o)
        return self._finish(o)

    _O_KEYS = ("t", "lat", "lon", "alt", "vel_ned", "euler", "q", "omega_b", "f_b", "dtheta", "dv", "airspeed",
               "wind_ned")

    def _cheb(self, k0: int, k1: int, rate: float, n: int, s_arr, o) -> None:
        """_cheb_kernel over samples k0 ≤ k < k1, split into up to ``self.workers``
        contiguous parts run on threads (the kernel releases the GIL). Parts start at an
        epoch start (k ≡ 1 mod n), and every sample is a pure function of its time, so any
        split gives the one-call result bit for bit (see test_chunked_equals_unchunked)."""
        segV, segG, segR, chiR, segW, init = self._cmds
        args = (self._wb, _CX, _CM, segV, segG, segR, chiR, segW, init, self._grid, self._par, self._gco)
        m = k1 - k0
        parts = max(1, min(int(self.workers), m // _MIN_PART_SAMPLES))
        bounds = [k0]
        for p in range(1, parts):
            kb = k0 + (m * p) // parts
            kb -= (kb - 1) % n
            if bounds[-1] < kb < k1:
                bounds.append(kb)
        bounds.append(k1)

        def part(ka, kb):
            ia, ib = ka - k0, kb - k0
            ja = (ka - 1) // n - (k0 - 1) // n
            jb = (kb - 1) // n - (k0 - 1) // n
            ss = tuple(x[ia:ib] for x in s_arr) if n > 1 else s_arr
            _cheb_kernel(ka, kb, rate, n, *args, *ss, *(o[k][ja:jb] for k in self._O_KEYS))

        futs = [_truth_pool().submit(part, ka, kb) for ka, kb in zip(bounds[1:-1], bounds[2:])]
        part(bounds[0], bounds[1])
        for f in futs:
            f.result()

    def _run_epochs(self, k0: int, k1: int, rate: float, n: int):
        """ADC-rate samples k0 ≤ k < k1 for the sensor models (t, alt, f_b, Δθ, Δv) and
        the truth at the epoch ends among them (k ≡ 0 mod n) with the increments summed
        over each epoch's n samples."""
        m = k1 - k0
        me = (k1 - 1) // n - (k0 - 1) // n
        s = AdcTruth(np.empty(m), np.empty(m), np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3)))
        o = self._alloc(me)
        o["q"] = np.empty((me, 4))
        self._cheb(k0, k1, rate, n, (s.t, s.alt, s.f_b, s.dtheta, s.dv), o)
        return s, self._finish(o)


def generate(scenario: Scenario | str | Path, rate_hz: float) -> TruthChunk:
    """The whole truth of a (short) scenario at rate_hz, in memory."""
    return TrajectoryGenerator(scenario).generate(rate_hz)
