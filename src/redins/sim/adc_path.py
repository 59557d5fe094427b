"""The ADC path of the module bank: one numba kernel call per chunk of ADC samples.

Per sample and module (``docs/sensors.md``): projection on the actual axis, the analog
error model and analog faults, white noise, the Butterworth low-pass (direct form II
transposed biquad, state carried across calls), the ADC (rounding, saturation), spikes,
digital faults (stuck, dead) and the module temperature sensor. Parameters are grouped as
described in :mod:`redins.sim.module_model`.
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
)


@njit(cache=True, nogil=True)
def _adc_kernel(inp, z, em, slow, tsens, st, adc, flt, ev, out):
    """m ADC samples of N modules.

    inp, em, slow, tsens, adc, flt, ev: see :mod:`redins.sim.module_model`; z (m,N) unit
    normals of the white noise; st = (bq: biquad b0, b1, b2, a1, a2; d filter order;
    zst (N,2) filter states; init_done (N,) bool; init_z (N, max(d,1)) normals of the
    first sample's noise state; Lp (d,d) its stationary Cholesky factor; last_code (N,);
    have_last (N,) bool), updated in place; out = (counts (m,N) int16, value (m,N) u,
    tmeas (m,N) °C, status (m,N) uint8), written.

    The steps of one sample and module, in order: projection on the actual axis, analog
    error model and analog faults, first-sample filter state, white noise, low-pass, ADC
    (rounding, saturation), spikes, digital faults, temperature sensor. They are written
    out in this one loop body on purpose: as separate inlined functions they cost ≈ 50 %
    more time per sample (measured: the process CPU of ModuleBank.step on 400 000 samples of
    4 modules went from 0.05 s to 0.08 s)."""
    x, tc, aux, has_aux, t = inp
    axes, sf, k2, b0v, btc, stc, t_ref, gs, sig_w = em
    has_slow, nodes, node_j0, node_dt = slow
    has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res = tsens
    bq, d, zst, init_done, init_z, Lp, last_code, have_last = st
    q, code_lo, code_hi = adc
    ftype, fmod, ft0, ft1, fmag, frozen = flt
    ev_idx, ev_mod, ev_amp, eps = ev
    counts, value, tmeas, status = out
    m = x.shape[0]
    N = axes.shape[0]
    F = ftype.shape[0]
    E = ev_idx.shape[0]
    b0f, b1f, b2f, a1f, a2f = bq[0], bq[1], bq[2], bq[3], bq[4]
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
            s = ti / node_dt
            jj = math.floor(s)
            fr = s - jj
            r = int(jj) - node_j0
        if has_tn:
            rt = int(math.floor(ti / tn_dt)) - tn_j0
        for k in range(N):
            p = axes[k, 0] * x[i, 0] + axes[k, 1] * x[i, 1] + axes[k, 2] * x[i, 2]
            T = tc[i if tcr else 0, k if tcc else 0]
            dT = T - t_ref
            sfe = 1.0 + sf[k] + stc[k] * dT
            add = 0.0
            nfac = 1.0
            for f in range(F):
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
            y = sfe * p + k2[k] * p * p + b0v[k] + btc[k] * dT + add
            if has_aux:
                ia = i if ar else 0
                y += gs[k, 0] * aux[ia, 0] + gs[k, 1] * aux[ia, 1] + gs[k, 2] * aux[ia, 2]
            if has_slow:
                y += nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr
            if not init_done[k]:
                # steady state of the filter for this input + a stationary noise state
                if d >= 1:
                    zst[k, 0] = (1.0 - b0f) * y
                if d >= 2:
                    zst[k, 1] = (b2f - a2f) * y
                for u in range(d):
                    acc = 0.0
                    for v in range(d):
                        acc += Lp[u, v] * init_z[k, v]
                    zst[k, u] += sig_w[k] * acc
                init_done[k] = True
            y += sig_w[k] * nfac * z[i, k]
            # filter (direct form II transposed biquad)
            if d == 0:
                yf = y
            else:
                yf = b0f * y + zst[k, 0]
                z2 = zst[k, 1] if d >= 2 else 0.0
                zst[k, 0] = b1f * y - a1f * yf + z2
                if d >= 2:
                    zst[k, 1] = b2f * y - a2f * yf
            # ADC
            c = np.rint(yf * inv_q)
            st_ = 0
            if c > code_hi:
                c = code_hi
                st_ = STATUS_SATURATED
            elif c < code_lo:
                c = code_lo
                st_ = STATUS_SATURATED
            # digital faults
            while ep < E and ev_idx[ep] == i and ev_mod[ep] == k:
                c += np.rint(ev_amp[ep] / q)
                ep += 1
            if c > code_hi:
                c = code_hi
            elif c < code_lo:
                c = code_lo
            for f in range(F):
                if fmod[f] == k and ti >= ft0[f] - eps and ti < ft1[f] - eps:
                    ty = ftype[f]
                    if ty == F_STUCK:
                        if np.isnan(frozen[f]):
                            frozen[f] = last_code[k] if have_last[k] else c
                        c = frozen[f]
                    elif ty == F_DEAD:
                        c = min(max(np.rint(fmag[f] / q), code_lo), code_hi)
                        st_ |= STATUS_DEAD
            last_code[k] = c
            have_last[k] = True
            counts[i, k] = np.int16(c)
            value[i, k] = c * q
            status[i, k] = st_
            tm = T + temp_off[k]
            if has_tn:
                tm += temp_sig * tnoise[rt, k]
            if temp_res > 0.0:
                tm = np.rint(tm * inv_res) * temp_res
            tmeas[i, k] = tm
