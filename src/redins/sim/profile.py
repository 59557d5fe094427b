"""Command profiles of the truth trajectory and its WGS84 position grid (numba kernels).

Commands (ground speed V, flight-path angle γ, track rate r with track angle χ = ∫r, the
"airborne" weight w) are holds joined by septic smooth-step transitions; a channel is an
array of rows (t_start s, t_end s, y_from, y_to) in SI units (m/s, rad, rad/s, 1). The
position grid integrates the WGS84 position ODE by RK4 on nodes i·H (rows: lat rad, lon
rad, alt m, and their time derivatives) and is read by cubic Hermite interpolation.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.core import earth

_SMAX = 35.0 / 16.0  # max of S'(u) (at u = 1/2): peak rate = Δy·_SMAX/T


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


def smoothstep(u):
    """The transition shape S(u) (vectorised, for docs and tests)."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u**4 * (35.0 - 84.0 * u + 70.0 * u**2 - 20.0 * u**3)
