"""The fast path of the truth trajectory: Chebyshev series on short windows (numba).

The exact kinematics (``kinematics``) are evaluated at CHEB_N Chebyshev nodes of windows
that never straddle a grid node, a spline knot or a command breakpoint; the samples come
from the series, the increments Δθ (rad) and Δv (m/s) from the antiderivative series.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.sim.kinematics import N_EUL, N_F, N_Q, N_V, N_W, P_GRIDH, _air_at, _cmd_state, _node_rest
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
V_F, V_W, V_V, V_EUL, V_Q, V_AIR, V_WIND = 0, 3, 6, 9, 12, 16, 17
"""Columns of the value components (see above)."""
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


_N_CMD = 21
"""Members of the command state (the tuple of :func:`~redins.sim.kinematics._cmd_state`)."""
_HOLD_SIZE = 1 + _N_CMD
"""Floats of the steady-window memory ``hold``: a valid flag, then the command state."""


@njit(cache=True, nogil=True)
def _window_cmd_states(a, b, xs, fl, hints, hold):
    """The command states at the first and last nodes of the window [a, b] (s) and whether
    the window is steady: every channel in the same hold at both nodes (no transition
    inside) and the track straight (r = 0: χ constant), so that the command state is the
    same at every node and is computed once. ``hold`` (_HOLD_SIZE floats) carries the
    state of the last steady window to the next call: hold[0] = 1 if valid, hold[1:] the
    state (a window still in that hold reuses it)."""
    segV, segG, segR, chiR, segW, init, grid, par, gco = fl
    n = xs.shape[0]
    half = 0.5 * (b - a)
    mid = 0.5 * (a + b)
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
        for c in range(_N_CMD):
            hold[1 + c] = cs_first[c]
    return cs_first, cs_last, steady


@njit(cache=True, nogil=True)
def _window_values(a, b, xs, fl, vals, hints, hold):
    """The value components (layout above) of the exact kinematics at the window's
    Chebyshev nodes t_j = mid + half·xs[j] into the rows of vals (SI units)."""
    segV, segG, segR, chiR, segW, init, grid, par, gco = fl
    n = xs.shape[0]
    half = 0.5 * (b - a)
    mid = 0.5 * (a + b)
    cs_first, cs_last, steady = _window_cmd_states(a, b, xs, fl, hints, hold)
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
            vals[j, V_F + c] = res[N_F + c]  # f
            vals[j, V_W + c] = res[N_W + c]  # ω
            vals[j, V_V + c] = res[N_V + c]  # v
            vals[j, V_EUL + c] = res[N_EUL + c]  # Euler angles
        vals[j, V_Q] = res[N_Q]
        vals[j, V_Q + 1] = res[N_Q + 1]
        vals[j, V_Q + 2] = res[N_Q + 2]
        vals[j, V_Q + 3] = res[N_Q + 3]
        wn, we, wd, va = _air_at(res, par)
        vals[j, V_AIR] = va
        vals[j, V_WIND] = wn
        vals[j, V_WIND + 1] = we
        vals[j, V_WIND + 2] = wd


@njit(cache=True, nogil=True, inline="always")
def _series_coefs(half, cm, vals, cv, ci, off):
    """From the node values (rows of vals, overwritten by the values minus ``off``, the
    first node's value: constants stay exact): the Chebyshev coefficients cv (rows k =
    0..N) and the antiderivative series ci of ω and f (zero at the window start, in s;
    half = half the window length, s)."""
    n = vals.shape[0]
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


@njit(cache=True, nogil=True)
def _window_coefs(a, b, xs, cm, fl, work, hints, hold):
    """Chebyshev coefficients on the window [a, b] (s) of the value components and of the
    integrals of ω and f.

    xs, cm: the CHEB_N Chebyshev points on [−1, 1] and the values → coefficients matrix;
    fl: the flight tuple (``kinematics``); work = (vals, cv, ci, off): node values
    (CHEB_N, _NVP), value coefficients (CHEB_N + 1, _NVP), integral coefficients
    (CHEB_N + 1, _NIP) and the value offsets (_NVP,), written here; hints: the channels'
    segment hints; hold: the steady-window memory (:func:`_window_cmd_states`)."""
    if xs.shape[0] != CHEB_N:  # the series loops unroll over the constant CHEB_N
        raise ValueError("_window_coefs: xs must have CHEB_N nodes")
    vals, cv, ci, off = work
    _window_values(a, b, xs, fl, vals, hints, hold)
    _series_coefs(0.5 * (b - a), cm, vals, cv, ci, off)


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




_N_ADC_VALS = 8
"""Value components an ADC-rate sample needs (f^b is 0-2; whole SIMD vectors)."""


@njit(cache=True, nogil=True)
def _cheb_kernel(k0, k1, rate, n_ep, win, fl, s_out, o_out):
    """Samples k0 ≤ k < k1 (t_k = k/rate s) with the increments over (t_{k−1}, t_k].

    win = (wb, xs, cm): the window boundaries (s) and the Chebyshev points and matrix;
    fl: the flight tuple (``kinematics``). n_ep = 1: every sample in full into the arrays
    of o_out = (t s, lat, lon rad, alt m, vel_ned m/s, euler rad, q_b→n (w ≥ 0), ω_ib^b
    rad/s, f^b m/s², Δθ rad, Δv m/s, airspeed m/s, wind_ned m/s) (s_out unused). n_ep > 1
    (the ADC path): every sample's t, alt, f^b, Δθ, Δv into s_out = (t, alt, f, dth, dv),
    and the samples k ≡ 0 (mod n_ep), the epoch ends, in full into o_out with Δθ, Δv
    summed over the epoch's n_ep samples. The output tuples are unpacked here, once (no
    reference counting per sample)."""
    wb, xs, cm = win
    s_t, s_alt, s_f, s_dth, s_dv = s_out
    o_t, o_lat, o_lon, o_alt, o_vel, o_eul, o_q, o_w, o_f, o_dth, o_dv, o_air, o_wind = o_out
    grid = fl[6]
    H = fl[7][P_GRIDH]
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
    work = (vals, cv, ci, off)
    hints = np.full(4, -1, dtype=np.int64)
    nw = wb.shape[0] - 1
    t_prev = (k0 - 1) / rate
    iw = np.searchsorted(wb, t_prev) - 1  # wb[iw] < t_prev ≤ wb[iw+1]
    if iw < 0:
        iw = 0
    if iw > nw - 1:
        iw = nw - 1
    a = wb[iw]
    b = wb[iw + 1]
    hold = np.zeros(_HOLD_SIZE)  # the command state of the last steady window (see _window_coefs)
    _window_coefs(a, b, xs, cm, fl, work, hints, hold)
    _cheb_basis(((t_prev - a) - (b - t_prev)) / (b - a), tk)
    _cheb_ints(ci, off, tk, t_prev - a, ei)
    for c in range(6):
        fprev[c] = ei[c]
    j = 0  # next epoch row
    for k in range(k0, k1):
        tb = k / rate
        for c in range(6):
            acc[c] = -fprev[c]
        while tb > b and iw < nw - 1:  # the rest of the window, then the next one
            _cheb_basis(1.0, tk)
            _cheb_ints(ci, off, tk, b - a, ei)
            for c in range(6):
                acc[c] += ei[c]
            iw += 1
            a = wb[iw]
            b = wb[iw + 1]
            _window_coefs(a, b, xs, cm, fl, work, hints, hold)
        full = n_ep == 1 or k % n_ep == 0
        _cheb_basis(((tb - a) - (b - tb)) / (b - a), tk)
        _cheb_ints(ci, off, tk, tb - a, ei)
        for c in range(6):
            fprev[c] = ei[c]
            acc[c] += ei[c]
        if full:
            _cheb_vals(cv, off, tk, ev, _NV)
        else:
            _cheb_vals(cv, off, tk, ev, _N_ADC_VALS)  # f^b (0-2) is all the ADC-rate samples need
        if n_ep > 1:
            i = k - k0
            s_t[i] = tb
            s_alt[i] = _hermite(grid, H, tb, 2)
            for c in range(3):
                s_f[i, c] = ev[V_F + c]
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
            o_f[j, c] = ev[V_F + c]
            o_w[j, c] = ev[V_W + c]
            o_vel[j, c] = ev[V_V + c]
            o_eul[j, c] = ev[V_EUL + c]
            o_wind[j, c] = ev[V_WIND + c]
            o_dth[j, c] = eacc[c]
            o_dv[j, c] = eacc[3 + c]
        o_air[j] = ev[V_AIR]
        # q_b→n normalised, scalar part ≥ 0
        qn = math.sqrt(ev[V_Q] * ev[V_Q] + ev[V_Q + 1] * ev[V_Q + 1] + ev[V_Q + 2] * ev[V_Q + 2]
                       + ev[V_Q + 3] * ev[V_Q + 3])
        if ev[V_Q] < 0.0:
            qn = -qn
        for c in range(4):
            o_q[j, c] = ev[V_Q + c] / qn
        for c in range(6):
            eacc[c] = 0.0
        j += 1
