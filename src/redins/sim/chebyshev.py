"""The fast path of the truth trajectory: Chebyshev series on short windows (numba).

The exact kinematics (``kinematics``) are evaluated at CHEB_N Chebyshev nodes of windows
that never straddle a grid node, a spline knot or a command breakpoint; the samples come
from the series, the increments Δθ (rad) and Δv (m/s) from the antiderivative series.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from redins.sim.kinematics import P_GRIDH, _air, _cmd_state, _node_rest
from redins.sim.profile import _hermite, _hermite3, _seek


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
