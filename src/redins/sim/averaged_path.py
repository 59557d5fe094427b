"""The averaged fast path of the module bank: epochs of n ADC samples simulated directly.

Each epoch's value is the mean of its n ADC samples with the statistics of the ADC path
(``docs/sensors.md``): the input model at the epoch mean (faults weighted by the fraction
of the epoch they cover), the filter's delay of a ramp, the filtered white noise and the
quantisation noise of the epoch mean — MA(1) when its lag-2 correlation is negligible,
else the filter's state-space form — saturation at the end codes, spikes and the digital
faults weighted likewise. Parameters are grouped as described in
:mod:`redins.sim.module_model`, plus

``ep``  = (n samples per epoch, dt s between ADC samples)
``am``  = the epoch-noise model (d filter order; ma1 bool; bma (N,2) MA(1) coefficients
           u; g01 (2,) lag-0/1 autocovariances per unit input variance; Phi (d,d),
           Psi (d,), Qn (d+1, d+1): the epoch's state transition, the mean's dependence on
           the start state and the joint noise covariance per unit variance; Lk
           (N, d+1, d+1) its Cholesky factors per module; sq2 u² quantisation variance of
           an epoch mean; tau_s the filter's delay in samples; quantize_noise bool)
``ast`` = (sst (N,2) noise states; prev (N,) u the previous epoch's value; have_prev
           (N,) bool), updated in place
"""

from __future__ import annotations

import math

from redins._jit import njit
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
    _chol_psd,
)
from redins.sim.processes import _pl_mean

_NO_END = 1e300
"""A fault end time at or above this: the fault never ends."""


@njit(cache=True, nogil=True, inline="always")
def _fault_window(t0, t1, ts, dt, n, eps):
    """Sample indices [ilo, ihi) of an epoch of n samples (first at ts, spacing dt) that a
    fault active over [t0, t1) covers (t1 ≥ 1e300: no end)."""
    ilo = math.ceil((t0 - eps - ts) / dt)
    ihi = math.ceil((t1 - eps - ts) / dt) if t1 < _NO_END else n
    return min(max(ilo, 0), n), min(max(ihi, 0), n)


@njit(cache=True, nogil=True)
def _avg_setup(tau_s, n, tc, aux, code_lo, code_hi, q):
    """Constants of an averaged-path kernel call: the filter's delay in epochs, whether
    temperatures vary by epoch / by module and the g-sensitivity input by epoch, and the
    values of the end codes."""
    return tau_s / n, tc.shape[0] > 1, tc.shape[1] > 1, aux.shape[0] > 1, code_lo * q, code_hi * q


@njit(cache=True, nogil=True)
def _saturate(v, lo, hi):
    """An epoch mean held at the ADC's end codes (values lo, hi): (value, 1 if saturated
    else 0)."""
    if v > hi:
        return hi, STATUS_SATURATED
    if v < lo:
        return lo, STATUS_SATURATED
    return v, 0


@njit(cache=True, nogil=True)
def _slow_node(ts, tj, node_dt, node_j0):
    """The slow bias over an epoch [ts, tj] (s) inside one node interval of the grid
    (node_dt s, first row node_j0) is linear: its mean is the value at the mid-time, row r
    plus fraction fr. Returns (True, r, fr), or (False, 0, 0.0) when the epoch spans a
    node (the piecewise-linear mean :func:`_pl_mean` is needed)."""
    sb = tj / node_dt
    if math.floor(ts / node_dt) != math.floor(sb):
        return False, 0, 0.0
    sm = 0.5 * (ts / node_dt + sb)
    r = int(math.floor(sm))
    return True, r - node_j0, sm - r


@njit(cache=True, nogil=True, inline="always")
def _analog_faults_avg(ftype, fmod, ft0, ft1, fmag, k, ts, ep, eps, sfe):
    """Analog faults of module k over the epoch starting at ts (s) (ep = (n, dt)), each
    weighted by the fraction of the epoch's samples it covers: (scale factor sfe with the
    SF jumps, the additive term (u), the noise variance factor)."""
    n, dt = ep
    add = 0.0
    nvar = 1.0
    for f in range(ftype.shape[0]):
        if fmod[f] != k:
            continue
        ilo, ihi = _fault_window(ft0[f], ft1[f], ts, dt, n, eps)
        cnt = ihi - ilo
        if cnt <= 0:
            continue
        frac = cnt / n
        ty = ftype[f]
        if ty == F_BIAS:
            add += fmag[f] * frac
        elif ty == F_RAMP:
            tmean = ts + dt * 0.5 * (ilo + ihi - 1)
            add += fmag[f] * frac * (tmean - ft0[f])
        elif ty == F_NOISE:
            nvar += frac * (fmag[f] * fmag[f] - 1.0)
        elif ty == F_SCALE:
            sfe += fmag[f] * frac
    return sfe, add, nvar


@njit(cache=True, nogil=True, inline="always")
def _noise_ma1(bma, g01, sq2, k, nvar, sig_w_k, zz, sst):
    """Module k's epoch noise (u) as MA(1), e_j = c0·u_j + c1·u_(j−1) (lag-2+ covariances
    negligible; zz the epoch's unit normal, sst[k, 0] the previous one), with the
    coefficients bma[k] rescaled where a noise fault changes the variance (factor nvar)."""
    if nvar != 1.0:
        if nvar < 0.0:
            nvar = 0.0
        s2 = sig_w_k * sig_w_k * nvar
        ga = s2 * g01[0] + sq2
        gb = s2 * g01[1]
        rp = math.sqrt(max(ga + 2.0 * gb, 0.0))
        rm = math.sqrt(max(ga - 2.0 * gb, 0.0))
        c0 = 0.5 * (rp + rm)
        c1 = 0.5 * (rp - rm)
    else:
        c0 = bma[k, 0]
        c1 = bma[k, 1]
    mn = c0 * zz + c1 * sst[k, 0]
    sst[k, 0] = zz
    return mn


@njit(cache=True, nogil=True, inline="always")
def _noise_state(Phi, Psi, Qn, Lk, sq2, d, k, nvar, sig_w_k, zk, sst, w, Qe, Le, sn):
    """Module k's epoch noise (u) from the filter's state-space form: the mean's noise and
    the next noise state from the joint draw w = L·zk (L the Cholesky factor Lk[k] of the
    joint covariance, recomputed into Le from Qn where a noise fault changes the variance
    by nvar) and the start state sst[k]. Scratch: w (d+1,), Qe, Le (d+1, d+1), sn (2,)."""
    p1 = d + 1
    if nvar != 1.0:
        if nvar < 0.0:
            nvar = 0.0
        for a in range(p1):
            for b in range(p1):
                Qe[a, b] = sig_w_k * sig_w_k * nvar * Qn[a, b]
        Qe[d, d] += sq2
        _chol_psd(Qe, Le)
        for a in range(p1):
            acc = 0.0
            for b in range(a + 1):
                acc += Le[a, b] * zk[b]
            w[a] = acc
    else:
        for a in range(p1):
            acc = 0.0
            for b in range(a + 1):
                acc += Lk[k, a, b] * zk[b]
            w[a] = acc
    mn = w[d]
    for a in range(d):
        mn += Psi[a] * sst[k, a]
    for a in range(d):
        acc = w[a]
        for b in range(d):
            acc += Phi[a, b] * sst[k, b]
        sn[a] = acc
    for a in range(d):
        sst[k, a] = sn[a]
    return mn


@njit(cache=True, nogil=True, inline="always")
def _spikes_avg(ev_idx, ev_mod, ev_amp, e, j, k, v, q, n, lo_v, hi_v):
    """The spike events of epoch j, module k (from event e on), each one code (q u) over
    n samples, added to the epoch mean v (u), clipped to the end values: (value, next
    event)."""
    E = ev_idx.shape[0]
    while e < E and ev_idx[e] == j and ev_mod[e] == k:
        v += np.rint(ev_amp[e] / q) * q / n
        e += 1
    if v > hi_v:
        v = hi_v
    elif v < lo_v:
        v = lo_v
    return v, e


@njit(cache=True, nogil=True, inline="always")
def _digital_faults_avg(ftype, fmod, ft0, ft1, fmag, frozen, k, ts, ep, eps, v, s, adc, quantize_noise):
    """Digital faults of module k over the epoch starting at ts (s) (ep = (n, dt)),
    weighted by the fraction of its samples they cover: stuck (the value when it struck),
    dead (the dead code; status bit). Returns (value u, status)."""
    q, code_lo, code_hi = adc
    n, dt = ep
    for f in range(ftype.shape[0]):
        if fmod[f] != k:
            continue
        ty = ftype[f]
        if ty != F_STUCK and ty != F_DEAD:
            continue
        ilo, ihi = _fault_window(ft0[f], ft1[f], ts, dt, n, eps)
        cnt = ihi - ilo
        if cnt <= 0:
            continue
        frac = cnt / n
        if ty == F_STUCK:
            if np.isnan(frozen[f]):
                frozen[f] = np.rint(v / q) * q if quantize_noise else v
            v = (1.0 - frac) * v + frac * frozen[f]
        else:
            dv = min(max(np.rint(fmag[f] / q), code_lo), code_hi) * q
            v = (1.0 - frac) * v + frac * dv
            s |= STATUS_DEAD
    return v, s


@njit(cache=True, nogil=True, inline="always")
def _slow_mean(nodes, node_j0, node_dt, single, r, fr, ts, tj, k):
    """Mean slow bias of module k over the epoch [ts, tj] (s): linear inside one node
    interval (row r, fraction fr), else piecewise linear."""
    if single:
        return nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr
    return _pl_mean(nodes, node_j0, node_dt, ts, tj, k)


@njit(cache=True, nogil=True)
def _avg_kernel(inp, z, ep, em, slow, tsens, am, ast, adc, flt, ev, out):
    """m epochs of N modules, the general case (faults, spikes, any epoch-noise model).

    inp, em, slow, tsens, adc, flt, ev: see :mod:`redins.sim.module_model`; ep, am, ast:
    see this module; z (m, N, nz) unit normals of the epoch noise; out = (value (m,N) u,
    tmeas (m,N) °C, status (m,N) uint8), written. The tuples are unpacked here, once: the
    steps take their arrays (no reference counting per module and epoch)."""
    x, tc, aux, has_aux, t = inp
    axes, sf, k2, b0v, btc, stc, t_ref, gs, sig_w = em
    has_slow, nodes, node_j0, node_dt = slow
    has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res = tsens
    d, ma1, bma, g01, Phi, Psi, Qn, Lk, sq2, tau_s, quantize_noise = am
    sst, prev, have_prev = ast
    q, code_lo, code_hi = adc
    ftype, fmod, ft0, ft1, fmag, frozen = flt
    ev_idx, ev_mod, ev_amp, eps = ev
    value, tmeas, status = out
    n, dt = ep
    m = x.shape[0]
    N = axes.shape[0]
    p1 = d + 1
    dly, tcr, tcc, ar, lo_v, hi_v = _avg_setup(tau_s, n, tc, aux, code_lo, code_hi, q)
    w = np.zeros(p1)
    Qe = np.zeros((p1, p1))
    Le = np.zeros((p1, p1))
    sn = np.zeros(2)
    e = 0
    rt = 0
    r = 0
    fr = 0.0
    inv_res = 1.0 / temp_res if temp_res > 0.0 else 0.0
    for j in range(m):
        tj = t[j]
        ts = tj - (n - 1) * dt  # first ADC sample of the epoch
        if has_tn:
            rt = int(math.floor(tj / tn_dt)) - tn_j0
        single = True
        if has_slow:
            single, r, fr = _slow_node(ts, tj, node_dt, node_j0)
        for k in range(N):
            p = axes[k, 0] * x[j, 0] + axes[k, 1] * x[j, 1] + axes[k, 2] * x[j, 2]
            T = tc[j if tcr else 0, k if tcc else 0]
            dT = T - t_ref
            sfe, add, nvar = _analog_faults_avg(ftype, fmod, ft0, ft1, fmag, k, ts, ep, eps, 1.0 + sf[k] + stc[k] * dT)
            y = sfe * p + k2[k] * p * p + b0v[k] + btc[k] * dT + add
            if has_aux:
                ia = j if ar else 0
                y += gs[k, 0] * aux[ia, 0] + gs[k, 1] * aux[ia, 1] + gs[k, 2] * aux[ia, 2]
            if has_slow:
                y += _slow_mean(nodes, node_j0, node_dt, single, r, fr, ts, tj, k)
            # the filter delays a ramp by tau_s samples: shift the epoch mean accordingly
            if have_prev[k]:
                yc = y - dly * (y - prev[k])
            else:
                yc = y
            prev[k] = y
            have_prev[k] = True
            # filtered white noise + quantisation noise with the epoch-mean statistics
            if ma1:
                mn = _noise_ma1(bma, g01, sq2, k, nvar, sig_w[k], z[j, k, 0], sst)
            else:
                mn = _noise_state(Phi, Psi, Qn, Lk, sq2, d, k, nvar, sig_w[k], z[j, k], sst, w, Qe, Le, sn)
            v, s = _saturate(yc + mn, lo_v, hi_v)
            v, e = _spikes_avg(ev_idx, ev_mod, ev_amp, e, j, k, v, q, n, lo_v, hi_v)
            v, s = _digital_faults_avg(ftype, fmod, ft0, ft1, fmag, frozen, k, ts, ep, eps, v, s, adc, quantize_noise)
            value[j, k] = v
            status[j, k] = s
            tm = T + temp_off[k]
            if has_tn:
                tm += temp_sig * tnoise[rt, k]
            if temp_res > 0.0:
                tm = np.rint(tm * inv_res) * temp_res
            tmeas[j, k] = tm


@njit(cache=True, nogil=True)
def _avg_kernel_ma1(inp, z, ep, em, slow, tsens, bma, tau_s, ast, adc, out):
    """_avg_kernel for its common case, a bank without faults or spike events whose
    epoch noise is MA(1) (coefficients bma (N,2), u): the same arithmetic for every module
    and epoch (so the same bits), arranged for SIMD across the modules: the per-epoch
    terms (slow bias, temperature noise, temperatures) gathered first, the module
    constants and states held in contiguous per-module arrays, no fault branches in the
    module loop. Parameters as :func:`_avg_kernel`."""
    x, tc, aux, has_aux, t = inp
    axes, sf, k2, b0v, btc, stc, t_ref, gs, sig_w = em
    has_slow, nodes, node_j0, node_dt = slow
    has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res = tsens
    sst, prev, have_prev = ast
    q, code_lo, code_hi = adc
    value, tmeas, status = out
    n, dt = ep
    m = x.shape[0]
    N = axes.shape[0]
    dly, tcr, tcc, ar, lo_v, hi_v = _avg_setup(tau_s, n, tc, aux, code_lo, code_hi, q)
    inv_res = 1.0 / temp_res if temp_res > 0.0 else 0.0
    c0 = bma[:, 0].copy()
    c1 = bma[:, 1].copy()
    zp = sst[:, 0].copy()
    pv = prev.copy()
    hp = np.zeros(N)
    for k in range(N):
        hp[k] = 1.0 if have_prev[k] else 0.0
    a0 = axes[:, 0].copy()
    a1 = axes[:, 1].copy()
    a2 = axes[:, 2].copy()
    g0 = gs[:, 0].copy()
    g1 = gs[:, 1].copy()
    g2 = gs[:, 2].copy()
    slow_v = np.zeros(N)
    tnv = np.zeros(N)
    Tk = np.empty(N)
    for j in range(m):
        tj = t[j]
        ts = tj - (n - 1) * dt  # first ADC sample of the epoch
        # the per-epoch terms first: temperature-sensor noise, mean slow bias
        if has_tn:
            rt = int(math.floor(tj / tn_dt)) - tn_j0
            for k in range(N):
                tnv[k] = temp_sig * tnoise[rt, k]
        if has_slow:
            single, r, fr = _slow_node(ts, tj, node_dt, node_j0)
            if single:
                for k in range(N):
                    slow_v[k] = nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr
            else:
                for k in range(N):
                    slow_v[k] = _pl_mean(nodes, node_j0, node_dt, ts, tj, k)
        jt = j if tcr else 0
        for k in range(N):
            Tk[k] = tc[jt, k if tcc else 0]
        ia = j if ar else 0
        xa = x[j, 0]
        xb = x[j, 1]
        xc = x[j, 2]
        fa = aux[ia, 0]
        fb = aux[ia, 1]
        fc = aux[ia, 2]
        zj = z[j]
        for k in range(N):
            p = a0[k] * xa + a1[k] * xb + a2[k] * xc
            T = Tk[k]
            dT = T - t_ref
            sfe = 1.0 + sf[k] + stc[k] * dT
            y = sfe * p + k2[k] * p * p + b0v[k] + btc[k] * dT + 0.0  # + 0.0: no fault term
            if has_aux:
                y += g0[k] * fa + g1[k] * fb + g2[k] * fc
            if has_slow:
                y += slow_v[k]
            # the filter delays a ramp by tau_s samples: shift the epoch mean accordingly
            yc = y - dly * (y - pv[k]) if hp[k] != 0.0 else y
            pv[k] = y
            hp[k] = 1.0
            # MA(1) epoch noise e_j = b0·u_j + b1·u_(j−1)
            zz = zj[k, 0]
            mn = c0[k] * zz + c1[k] * zp[k]
            zp[k] = zz
            v, s = _saturate(yc + mn, lo_v, hi_v)
            value[j, k] = v
            status[j, k] = s
            tm = T + temp_off[k]
            if has_tn:
                tm += tnv[k]
            if temp_res > 0.0:
                tm = np.rint(tm * inv_res) * temp_res
            tmeas[j, k] = tm
    for k in range(N):
        sst[k, 0] = zp[k]
        prev[k] = pv[k]
        have_prev[k] = hp[k] != 0.0
