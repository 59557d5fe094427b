"""The ADC path of the module bank: one numba kernel call per chunk of ADC samples.

Per sample and module (``docs/sensors.md``): projection on the actual axis, the analog
error model and analog faults, white noise, the Butterworth low-pass (direct form II
transposed biquad, state carried across calls), the ADC (rounding, saturation), spikes,
digital faults (stuck, dead) and the module temperature sensor. Parameters are grouped as
described in :mod:`redins.sim.module_model`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from redins.sim.module_model import (
    F_BIAS,
    F_DEAD,
    F_NOISE,
    F_RAMP,
    F_SCALE,
    F_STUCK,
    STATUS_DEAD,
    STATUS_SATURATED,
    _g_sens,
    _input_value,
    _temp_meas,
)


@numba.njit(cache=True, nogil=True, inline="always")
def _analog_faults(flt, k, ti, eps, sfe):
    """Analog faults of module k active at ti (s): (scale factor sfe with the SF jumps,
    the additive term (bias steps, ramps; u), the noise factor)."""
    ftype, fmod, ft0, ft1, fmag, frozen = flt
    add = 0.0
    nfac = 1.0
    for f in range(ftype.shape[0]):
        if fmod[f] == k and ti >= ft0[f] - eps and ti < ft1[f] - eps:
            ty = ftype[f]
            if ty == F_BIAS:
                add += fmag[f]
            elif ty == F_RAMP:
                add += fmag[f] * (ti - ft0[f])
            elif ty == F_NOISE:
                nfac *= fmag[f]
            elif ty == F_SCALE:
                sfe += fmag[f]
    return sfe, add, nfac


@numba.njit(cache=True, nogil=True, inline="always")
def _filter_start(st, k, y, sig_w_k):
    """The first sample of module k: the filter state at the steady state of its input y
    plus a stationary draw of the filtered noise (σ sig_w_k per sample)."""
    bq, d, zst, init_done, init_z, Lp, last_code, have_last = st
    b0f, b2f, a2f = bq[0], bq[2], bq[4]
    if d >= 1:
        zst[k, 0] = (1.0 - b0f) * y
    if d >= 2:
        zst[k, 1] = (b2f - a2f) * y
    for u in range(d):
        acc = 0.0
        for v in range(d):
            acc += Lp[u, v] * init_z[k, v]
        zst[k, u] += sig_w_k * acc
    init_done[k] = True


@numba.njit(cache=True, nogil=True, inline="always")
def _biquad(st, k, y):
    """One step of module k's low-pass (order d ≤ 2, direct form II transposed): the
    filtered value of the input y."""
    bq, d, zst, init_done, init_z, Lp, last_code, have_last = st
    if d == 0:
        return y
    b0f, b1f, b2f, a1f, a2f = bq[0], bq[1], bq[2], bq[3], bq[4]
    yf = b0f * y + zst[k, 0]
    z2 = zst[k, 1] if d >= 2 else 0.0
    zst[k, 0] = b1f * y - a1f * yf + z2
    if d >= 2:
        zst[k, 1] = b2f * y - a2f * yf
    return yf


@numba.njit(cache=True, nogil=True, inline="always")
def _quantise(yf, inv_q, code_lo, code_hi):
    """The ADC code of the value yf (u; inv_q = 1/LSB) and its status (saturated or 0)."""
    c = np.rint(yf * inv_q)
    s = 0
    if c > code_hi:
        c = code_hi
        s = STATUS_SATURATED
    elif c < code_lo:
        c = code_lo
        s = STATUS_SATURATED
    return c, s


@numba.njit(cache=True, nogil=True, inline="always")
def _spikes(ev, ep, i, k, c, q, code_lo, code_hi):
    """The spike events of sample i, module k (from event ep on) added to the code c,
    clipped to the end codes: (code, next event)."""
    ev_idx, ev_mod, ev_amp, eps = ev
    E = ev_idx.shape[0]
    while ep < E and ev_idx[ep] == i and ev_mod[ep] == k:
        c += np.rint(ev_amp[ep] / q)
        ep += 1
    if c > code_hi:
        c = code_hi
    elif c < code_lo:
        c = code_lo
    return c, ep


@numba.njit(cache=True, nogil=True, inline="always")
def _digital_faults(flt, st, k, ti, eps, c, s, adc):
    """Digital faults of module k active at ti (s) on the code c: stuck (the last code
    before the fault, held), dead (the dead code; status bit). Returns (code, status)."""
    ftype, fmod, ft0, ft1, fmag, frozen = flt
    last_code, have_last = st[6], st[7]
    q, code_lo, code_hi = adc
    for f in range(ftype.shape[0]):
        if fmod[f] == k and ti >= ft0[f] - eps and ti < ft1[f] - eps:
            ty = ftype[f]
            if ty == F_STUCK:
                if np.isnan(frozen[f]):
                    frozen[f] = last_code[k] if have_last[k] else c
                c = frozen[f]
            elif ty == F_DEAD:
                c = min(max(np.rint(fmag[f] / q), code_lo), code_hi)
                s |= STATUS_DEAD
    return c, s


@numba.njit(cache=True, nogil=True, inline="always")
def _grid_row(t, dt, j0):
    """Row of time t (s) on a grid of spacing dt (s) whose first row is j0, and the
    fraction of t past it."""
    s = t / dt
    jj = math.floor(s)
    return int(jj) - j0, s - jj


@numba.njit(cache=True, nogil=True)
def _adc_kernel(inp, z, em, slow, tsens, st, adc, flt, ev, out):
    """m ADC samples of N modules.

    inp, em, slow, tsens, adc, flt, ev: see :mod:`redins.sim.module_model`; z (m,N) unit
    normals of the white noise; st = (bq: biquad b0, b1, b2, a1, a2; d filter order;
    zst (N,2) filter states; init_done (N,) bool; init_z (N, max(d,1)) normals of the
    first sample's noise state; Lp (d,d) its stationary Cholesky factor; last_code (N,);
    have_last (N,) bool), updated in place; out = (counts (m,N) int16, value (m,N) u,
    tmeas (m,N) °C, status (m,N) uint8), written."""
    x, tc, aux, has_aux, t = inp
    axes, sf, k2, b0v, btc, stc, t_ref, gs, sig_w = em
    has_slow, nodes, node_j0, node_dt = slow
    has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res = tsens
    last_code, have_last, init_done = st[6], st[7], st[3]
    q, code_lo, code_hi = adc
    eps = ev[3]
    counts, value, tmeas, status = out
    m = x.shape[0]
    N = axes.shape[0]
    tcr = tc.shape[0] > 1
    tcc = tc.shape[1] > 1
    ar = aux.shape[0] > 1
    ep = 0
    r = 0
    fr = 0.0
    rt = 0
    inv_res = 1.0 / temp_res if temp_res > 0.0 else 0.0
    inv_q = 1.0 / q
    for i in range(m):
        ti = t[i]
        if has_slow:
            r, fr = _grid_row(ti, node_dt, node_j0)
        if has_tn:
            rt = int(math.floor(ti / tn_dt)) - tn_j0
        for k in range(N):
            p = axes[k, 0] * x[i, 0] + axes[k, 1] * x[i, 1] + axes[k, 2] * x[i, 2]
            T = tc[i if tcr else 0, k if tcc else 0]
            dT = T - t_ref
            sfe, add, nfac = _analog_faults(flt, k, ti, eps, 1.0 + sf[k] + stc[k] * dT)
            y = _input_value(em, k, p, dT, sfe, add)
            if has_aux:
                y += _g_sens(em, k, aux, i if ar else 0)
            if has_slow:
                y += nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr
            if not init_done[k]:
                _filter_start(st, k, y, sig_w[k])
            y += sig_w[k] * nfac * z[i, k]
            yf = _biquad(st, k, y)
            c, s = _quantise(yf, inv_q, code_lo, code_hi)
            c, ep = _spikes(ev, ep, i, k, c, q, code_lo, code_hi)
            c, s = _digital_faults(flt, st, k, ti, eps, c, s, adc)
            last_code[k] = c
            have_last[k] = True
            counts[i, k] = np.int16(c)
            value[i, k] = c * q
            status[i, k] = s
            tmeas[i, k] = _temp_meas(T, k, tsens, rt, inv_res)
