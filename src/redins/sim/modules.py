"""A bank of N single-axis inertial sensor modules (gyros or accelerometers).

Each module is one single-axis MEMS sensor with its low-pass filter, its ADC and its
temperature sensor, as in the paper ("each module: a single-axis accelerometer or gyro
with a filter and a 12-bit ADC; built-in temperature sensors"). Pipeline of one ADC
sample k of module i (u: rad/s for gyros, m/s² specific force for accelerometers;
``docs/sensors.md`` has the full equations)::

    p      = a_iᵀ x_k                               projection on the ACTUAL axis
    y      = (1 + s_i + s_T,i·ΔT + σ_fault) p + k2_i p²   scale factor, nonlinearity, temp.
           + b0_i + b_T,i·ΔT + b_slow,i(t) + g_iᵀ f_k     bias: turn-on, temperature,
                                                          instability + random walk,
                                                          g-sensitivity (gyros)
           + (N/√Δt)·w_k                             white noise (ARW / VRW), w ~ N(0,1)
           + analog faults                            bias step, ramp, noise factor, SF jump
    y_f    = H(z) y                                   Butterworth low-pass (order 0-2),
                                                      state carried across calls
    code   = clip(round(y_f / LSB), −2^(B−1), 2^(B−1)−1)     B-bit ADC (saturation)
           + digital faults                           spikes, stuck, dead
    value  = code·LSB + 0                              what a user gets from the code

with ΔT = T − T_ref and a_i the module's actual axis (nominal axis tilted by a random
misalignment). ``ideal=True`` gives perfect modules: value = nominal axisᵀ x exactly.

Two ways to run the same bank (the same per-module draws for a seed):

* :meth:`ModuleBank.step` — the ADC path, one call per chunk of ADC samples.
* :meth:`ModuleBank.step_averaged` — the statistically equivalent fast path that returns
  directly the average of n consecutive ADC samples (one call per chunk of epochs).

Random numbers: a root ``SeedSequence`` is split into independent streams — per-module
constants, slow bias processes, ADC-path white noise, fast-path noise, temperature-sensor
noise, fault events — so the constants do not depend on which path runs, the slow bias
realisation (drawn on a fixed time grid in fixed blocks) is the same in both paths for
the same times, and any split of a run into chunks reproduces one big call bit for bit.
All normals are pre-drawn with ``numpy.random.Generator`` and passed into the numba
kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import linalg, signal

from redins.core.errors import ConfigError
from redins.sim.faults import FAULT_CODES, Fault, build_fault_table
from redins.sensors.presets import SensorParams, SensorPreset, resolve_params
from redins.sim.rng import fill_normals, normals

__all__ = [
    "STATUS_SATURATED",
    "STATUS_DEAD",
    "ModuleOutput",
    "ModuleBank",
    "status_word",
    "make_imu",
]

STATUS_SATURATED = 1
"""Module status bit: the ADC clipped at an end code (in an averaged epoch: the epoch mean
was clipped)."""
STATUS_DEAD = 2
"""Module status bit: the module reports itself dead (a ``dead`` fault)."""

_BIAS = FAULT_CODES["bias_step"]
_RAMP = FAULT_CODES["drift_ramp"]
_NOISE = FAULT_CODES["noise"]
_SCALE = FAULT_CODES["scale_jump"]
_STUCK = FAULT_CODES["stuck"]
_DEAD = FAULT_CODES["dead"]
if (_BIAS, _RAMP, _NOISE, _SCALE, _STUCK, _DEAD) != (1, 2, 3, 4, 6, 7):  # kernels use literals
    raise RuntimeError("fault codes changed: update the numba kernels")

_BLOCK_LOG2 = 10  # slow-process block = 2**10 base nodes
_SUB = 1 << 15  # rows per kernel call inside step / step_averaged (bounded scratch memory)


@numba.njit(cache=True, nogil=True)
def strictly_increasing(t) -> bool:
    """Whether every value of the 1-D array t is greater than the one before (NaN: no):
    np.all(np.diff(t) > 0) without the temporary arrays."""
    for i in range(1, t.shape[0]):
        if not t[i] > t[i - 1]:
            return False
    return True


def status_word(status: np.ndarray) -> np.ndarray:
    """(m, N) per-module status bits → (m,) uint16 word, bit k−1 set if module k has any
    status bit set (the layout of the sensor-bus IMU packet)."""
    s = np.asarray(status)
    w = np.zeros(s.shape[0], dtype=np.uint16)
    for k in range(s.shape[1]):
        w |= ((s[:, k] != 0).astype(np.uint16) << np.uint16(k))
    return w


@dataclass
class ModuleOutput:
    """Output of one call. ``counts`` are the raw ADC codes (int16, ADC path only; for the
    averaged path ``None``), ``value`` = counts·scale + offset in SI (averaged path: the
    mean of the n sample values), ``temp_meas`` the module temperature sensor (°C),
    ``status`` the per-module status bits (``STATUS_*``), ``n`` the samples per row."""

    t: np.ndarray
    counts: np.ndarray | None
    value: np.ndarray
    temp_meas: np.ndarray
    status: np.ndarray
    n: int = 1

    def status_word(self) -> np.ndarray:
        return status_word(self.status)


# --------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _slow_block(state, rw, phi, qd, steps, rw_step, rw_q, z, out):
    """One block of base nodes of the slow bias: the sum of Gauss-Markov components and a
    random walk, each drawn on its own coarse grid (steps base nodes) and linearly
    interpolated onto the base grid. ``state`` (N, M) and ``rw`` (N,) hold the values at
    the block start and are advanced to the block end. z: (N, n_draws) normals."""
    B = out.shape[0]
    N = out.shape[1]
    M = phi.shape[0]
    for k in range(N):
        for b in range(B):
            out[b, k] = 0.0
        c = 0
        for i in range(M):
            st = steps[i]
            v0 = state[k, i]
            for g in range(B // st):
                v1 = phi[i] * v0 + qd[i] * z[k, c]
                c += 1
                for r in range(st):
                    out[g * st + r, k] += v0 + (v1 - v0) * (r / st)
                v0 = v1
            state[k, i] = v0
        if rw_q > 0.0:
            v0 = rw[k]
            for g in range(B // rw_step):
                v1 = v0 + rw_q * z[k, c]
                c += 1
                for r in range(rw_step):
                    out[g * rw_step + r, k] += v0 + (v1 - v0) * (r / rw_step)
                v0 = v1
            rw[k] = v0


@numba.njit(cache=True, nogil=True)
def _pl_at(nodes, j0, dtn, tt, k):
    """Piecewise-linear slow value of module k at time tt (nodes at (j0 + r)·dtn)."""
    s = tt / dtn
    jj = math.floor(s)
    fr = s - jj
    r = int(jj) - j0
    return nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr


@numba.njit(cache=True, nogil=True)
def _pl_mean(nodes, j0, dtn, a, b, k):
    """Mean of the piecewise-linear slow value of module k over [a, b]."""
    if b - a <= 1e-12 * dtn:
        return _pl_at(nodes, j0, dtn, 0.5 * (a + b), k)
    ja = int(math.floor(a / dtn))
    jb = int(math.floor(b / dtn))
    if ja == jb:
        return _pl_at(nodes, j0, dtn, 0.5 * (a + b), k)
    acc = 0.0
    lo = a
    for j in range(ja, jb + 1):
        hi = min(b, (j + 1) * dtn)
        if hi > lo:
            acc += (hi - lo) * _pl_at(nodes, j0, dtn, 0.5 * (lo + hi), k)
        lo = hi
    return acc / (b - a)


@numba.njit(cache=True, nogil=True)
def _chol_psd(Q, L):
    """Cholesky factor of a small symmetric positive semi-definite matrix (zero columns
    where a pivot vanishes)."""
    p = Q.shape[0]
    for i in range(p):
        for j in range(p):
            L[i, j] = 0.0
    for j in range(p):
        s = Q[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 1e-13 * abs(Q[j, j]) or s <= 0.0:
            continue
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, p):
            s2 = Q[i, j]
            for k in range(j):
                s2 -= L[i, k] * L[j, k]
            L[i, j] = s2 / d


@numba.njit(cache=True, nogil=True)
def _adc_kernel(x, tc, aux, has_aux, t, z, axes, sf, k2, b0v, btc, stc, t_ref, gs, sig_w,
                has_slow, nodes, node_j0, node_dt,
                has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res,
                bq, d, zst, init_done, init_z, Lp,
                q, code_lo, code_hi,
                ftype, fmod, ft0, ft1, fmag, frozen, last_code, have_last,
                ev_idx, ev_mod, ev_amp, eps,
                counts, value, tmeas, status):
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
                    if ty == 1:
                        add += fmag[f]
                    elif ty == 2:
                        add += fmag[f] * (ti - ft0[f])
                    elif ty == 3:
                        nfac *= fmag[f]
                    elif ty == 4:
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
            st = 0
            if c > code_hi:
                c = code_hi
                st = 1
            elif c < code_lo:
                c = code_lo
                st = 1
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
                    if ty == 6:
                        if np.isnan(frozen[f]):
                            frozen[f] = last_code[k] if have_last[k] else c
                        c = frozen[f]
                    elif ty == 7:
                        c = min(max(np.rint(fmag[f] / q), code_lo), code_hi)
                        st |= 2
            last_code[k] = c
            have_last[k] = True
            counts[i, k] = np.int16(c)
            value[i, k] = c * q
            status[i, k] = st
            tm = T + temp_off[k]
            if has_tn:
                tm += temp_sig * tnoise[rt, k]
            if temp_res > 0.0:
                tm = np.rint(tm * inv_res) * temp_res
            tmeas[i, k] = tm


@numba.njit(cache=True, nogil=True, inline="always")
def _fault_window(t0, t1, ts, dt, n, eps):
    """Sample indices [ilo, ihi) of an epoch of n samples (first at ts, spacing dt) that a
    fault active over [t0, t1) covers (t1 ≥ 1e300: no end)."""
    ilo = math.ceil((t0 - eps - ts) / dt)
    ihi = math.ceil((t1 - eps - ts) / dt) if t1 < 1e300 else n
    return min(max(ilo, 0), n), min(max(ihi, 0), n)


@numba.njit(cache=True, nogil=True)
def _avg_setup(tau_s, n, tc, aux, code_lo, code_hi, q):
    """Constants of an averaged-path kernel call: the filter's delay in epochs, whether
    temperatures vary by epoch / by module and the g-sensitivity input by epoch, and the
    values of the end codes."""
    return tau_s / n, tc.shape[0] > 1, tc.shape[1] > 1, aux.shape[0] > 1, code_lo * q, code_hi * q


@numba.njit(cache=True, nogil=True)
def _saturate(v, lo, hi):
    """An epoch mean held at the ADC's end codes (values lo, hi): (value, 1 if saturated
    else 0)."""
    if v > hi:
        return hi, 1
    if v < lo:
        return lo, 1
    return v, 0


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
def _avg_kernel(x, tc, aux, has_aux, t, z, n, dt, axes, sf, k2, b0v, btc, stc, t_ref, gs,
                sig_w, has_slow, nodes, node_j0, node_dt,
                has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res,
                d, ma1, bma, g01, Phi, Psi, Qn, Lk, sq2, tau_s, sst, prev, have_prev,
                q, code_lo, code_hi, quantize_noise,
                ftype, fmod, ft0, ft1, fmag, frozen,
                ev_idx, ev_mod, ev_amp, eps,
                value, tmeas, status):
    m = x.shape[0]
    N = axes.shape[0]
    F = ftype.shape[0]
    E = ev_idx.shape[0]
    p1 = d + 1
    dly, tcr, tcc, ar, lo_v, hi_v = _avg_setup(tau_s, n, tc, aux, code_lo, code_hi, q)
    w = np.zeros(p1)
    Qe = np.zeros((p1, p1))
    Le = np.zeros((p1, p1))
    sn = np.zeros(2)
    ep = 0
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
            sfe = 1.0 + sf[k] + stc[k] * dT
            add = 0.0
            nvar = 1.0
            for f in range(F):
                if fmod[f] != k:
                    continue
                ilo, ihi = _fault_window(ft0[f], ft1[f], ts, dt, n, eps)
                cnt = ihi - ilo
                if cnt <= 0:
                    continue
                frac = cnt / n
                ty = ftype[f]
                if ty == 1:
                    add += fmag[f] * frac
                elif ty == 2:
                    tmean = ts + dt * 0.5 * (ilo + ihi - 1)
                    add += fmag[f] * frac * (tmean - ft0[f])
                elif ty == 3:
                    nvar += frac * (fmag[f] * fmag[f] - 1.0)
                elif ty == 4:
                    sfe += fmag[f] * frac
            y = sfe * p + k2[k] * p * p + b0v[k] + btc[k] * dT + add
            if has_aux:
                ia = j if ar else 0
                y += gs[k, 0] * aux[ia, 0] + gs[k, 1] * aux[ia, 1] + gs[k, 2] * aux[ia, 2]
            if has_slow:
                if single:
                    y += nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr
                else:
                    y += _pl_mean(nodes, node_j0, node_dt, ts, tj, k)
            # the filter delays a ramp by tau_s samples: shift the epoch mean accordingly
            if have_prev[k]:
                yc = y - dly * (y - prev[k])
            else:
                yc = y
            prev[k] = y
            have_prev[k] = True
            # filtered white noise + quantisation noise with the epoch-mean statistics
            if ma1:
                # MA(1): e_j = b0·u_j + b1·u_(j−1) (lag-2+ covariances negligible)
                if nvar != 1.0:
                    if nvar < 0.0:
                        nvar = 0.0
                    s2 = sig_w[k] * sig_w[k] * nvar
                    ga = s2 * g01[0] + sq2
                    gb = s2 * g01[1]
                    rp = math.sqrt(max(ga + 2.0 * gb, 0.0))
                    rm = math.sqrt(max(ga - 2.0 * gb, 0.0))
                    c0 = 0.5 * (rp + rm)
                    c1 = 0.5 * (rp - rm)
                else:
                    c0 = bma[k, 0]
                    c1 = bma[k, 1]
                zz = z[j, k, 0]
                mn = c0 * zz + c1 * sst[k, 0]
                sst[k, 0] = zz
            else:
                if nvar != 1.0:
                    if nvar < 0.0:
                        nvar = 0.0
                    for a in range(p1):
                        for b in range(p1):
                            Qe[a, b] = sig_w[k] * sig_w[k] * nvar * Qn[a, b]
                    Qe[d, d] += sq2
                    _chol_psd(Qe, Le)
                    for a in range(p1):
                        acc = 0.0
                        for b in range(a + 1):
                            acc += Le[a, b] * z[j, k, b]
                        w[a] = acc
                else:
                    for a in range(p1):
                        acc = 0.0
                        for b in range(a + 1):
                            acc += Lk[k, a, b] * z[j, k, b]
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
            v, st = _saturate(yc + mn, lo_v, hi_v)
            # digital faults
            while ep < E and ev_idx[ep] == j and ev_mod[ep] == k:
                v += np.rint(ev_amp[ep] / q) * q / n
                ep += 1
            if v > hi_v:
                v = hi_v
            elif v < lo_v:
                v = lo_v
            for f in range(F):
                if fmod[f] != k:
                    continue
                ty = ftype[f]
                if ty != 6 and ty != 7:
                    continue
                ilo, ihi = _fault_window(ft0[f], ft1[f], ts, dt, n, eps)
                cnt = ihi - ilo
                if cnt <= 0:
                    continue
                frac = cnt / n
                if ty == 6:
                    if np.isnan(frozen[f]):
                        frozen[f] = np.rint(v / q) * q if quantize_noise else v
                    v = (1.0 - frac) * v + frac * frozen[f]
                else:
                    dv = min(max(np.rint(fmag[f] / q), code_lo), code_hi) * q
                    v = (1.0 - frac) * v + frac * dv
                    st |= 2
            value[j, k] = v
            status[j, k] = st
            tm = T + temp_off[k]
            if has_tn:
                tm += temp_sig * tnoise[rt, k]
            if temp_res > 0.0:
                tm = np.rint(tm * inv_res) * temp_res
            tmeas[j, k] = tm


@numba.njit(cache=True, nogil=True)
def _avg_kernel_ma1(x, tc, aux, has_aux, t, z, n, dt, axes, sf, k2, b0v, btc, stc, t_ref, gs,
                    has_slow, nodes, node_j0, node_dt,
                    has_tn, tnoise, tn_j0, tn_dt, temp_off, temp_sig, temp_res,
                    bma, tau_s, sst, prev, have_prev,
                    q, code_lo, code_hi,
                    value, tmeas, status):
    """_avg_kernel for its common case, a bank without faults or spike events whose
    epoch noise is MA(1) (``ma1``): the same arithmetic for every module and epoch (so the
    same bits), arranged for SIMD across the modules: the per-epoch terms (slow bias,
    temperature noise, temperatures) gathered first, the module constants and states held
    in contiguous per-module arrays, no fault branches in the module loop."""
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
    slow = np.zeros(N)
    tnv = np.zeros(N)
    Tk = np.empty(N)
    for j in range(m):
        tj = t[j]
        ts = tj - (n - 1) * dt  # first ADC sample of the epoch
        if has_tn:
            rt = int(math.floor(tj / tn_dt)) - tn_j0
            for k in range(N):
                tnv[k] = temp_sig * tnoise[rt, k]
        if has_slow:
            single, r, fr = _slow_node(ts, tj, node_dt, node_j0)
            if single:
                for k in range(N):
                    slow[k] = nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr
            else:
                for k in range(N):
                    slow[k] = _pl_mean(nodes, node_j0, node_dt, ts, tj, k)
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
                y += slow[k]
            # the filter delays a ramp by tau_s samples: shift the epoch mean accordingly
            yc = y - dly * (y - pv[k]) if hp[k] != 0.0 else y
            pv[k] = y
            hp[k] = 1.0
            # MA(1) epoch noise e_j = b0·u_j + b1·u_(j−1)
            zz = zj[k, 0]
            mn = c0[k] * zz + c1[k] * zp[k]
            zp[k] = zz
            v, st = _saturate(yc + mn, lo_v, hi_v)
            value[j, k] = v
            status[j, k] = st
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


# --------------------------------------------------------------------------------------
# slow processes on fixed time grids (chunk-independent)
# --------------------------------------------------------------------------------------


class _SlowBias:
    """Bias instability (sum of Gauss-Markov processes) + bias random walk, per module, on
    base nodes j·dtn, generated in blocks of 2**10 nodes from a dedicated stream."""

    def __init__(self, sig, taus, K, n_modules, min_dt, rng_seed):
        self.N = n_modules
        self.sig = np.asarray(sig, float)
        self.taus = np.asarray(taus, float)
        self.K = float(K)
        self.active = self.sig.size > 0 or self.K > 0.0
        self.B = 2**_BLOCK_LOG2
        if self.sig.size:
            dtn = min(float(self.taus.min()) / 10.0, 1.0)
        else:
            dtn = 1.0
        self.dtn = max(dtn, min_dt)
        st = []
        for T in self.taus:
            p = int(math.floor(math.log2(max(T / (10.0 * self.dtn), 1.0))))
            st.append(2 ** min(max(p, 0), _BLOCK_LOG2))
        self.steps = np.array(st, dtype=np.int64)
        self.phi = np.exp(-self.steps * self.dtn / np.maximum(self.taus, 1e-300))
        self.qd = self.sig * np.sqrt(np.maximum(1.0 - self.phi**2, 0.0))
        prw = int(math.floor(math.log2(max(10.0 / self.dtn, 1.0))))
        self.rw_step = 2 ** min(max(prw, 0), _BLOCK_LOG2)
        self.rw_q = self.K * math.sqrt(self.rw_step * self.dtn)
        self.n_draws = int(np.sum(self.B // self.steps)) + (self.B // self.rw_step if self.K > 0 else 0)
        self._seed = rng_seed
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng(self._seed)
        self.nodes = np.zeros((0, self.N))
        self.j0 = None
        self.state = None
        self.rw = None

    def ensure(self, t_lo: float, t_hi: float):
        """Nodes covering [t_lo, t_hi]: (nodes, index of the first row)."""
        if not self.active:
            return np.zeros((2, self.N)), 0
        j_lo = int(math.floor(t_lo / self.dtn))
        j_hi = int(math.floor(t_hi / self.dtn)) + 1
        if self.j0 is None:
            self.j0 = (j_lo // self.B) * self.B
            self.state = self.sig[None, :] * self.rng.standard_normal((self.N, self.sig.size))
            self.rw = np.zeros(self.N)
        self.nodes, self.j0 = _extend_grid(self.nodes, self.j0, j_lo, j_hi, self.B, self._block, "slow bias")
        return self.nodes, self.j0

    def _block(self):
        out = np.empty((self.B, self.N))
        zz = normals(self.rng, (self.N, self.n_draws))
        _slow_block(self.state, self.rw, self.phi, self.qd, self.steps, self.rw_step, self.rw_q, zz, out)
        return out


def _extend_grid(data, j0, j_lo, j_hi, B, new_block, what):
    """Rows j0.. of a chunk-independent grid of draws, extended block by block (B rows
    from ``new_block()``) to cover j_hi and trimmed to start at j_lo (the next call starts
    at or after it). Returns (rows, index of the first row)."""
    if j_lo < j0:
        raise ValueError(f"ModuleBank: time went backwards ({what} already discarded)")
    blocks = [data]
    have = j0 + data.shape[0]
    while have <= j_hi:
        blocks.append(new_block())
        have += B
    if len(blocks) > 1:
        data = np.concatenate(blocks, axis=0)
    cut = j_lo - j0
    if cut > 0:
        data = data[cut:]
        j0 = j_lo
    return data, j0


class _IidGrid:
    """iid standard normals per module on the grid j·dtg (temperature-sensor noise)."""

    def __init__(self, dtg, n_modules, rng_seed, active=True):
        self.dtg = float(dtg)
        self.N = n_modules
        self.active = active
        self.B = 1024
        self._seed = rng_seed
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng(self._seed)
        self.vals = np.zeros((0, self.N))
        self.j0 = None

    def ensure(self, t_lo, t_hi):
        if not self.active:
            return np.zeros((1, self.N)), 0
        j_lo = int(math.floor(t_lo / self.dtg))
        j_hi = int(math.floor(t_hi / self.dtg))
        if self.j0 is None:
            self.j0 = (j_lo // self.B) * self.B
        self.vals, self.j0 = _extend_grid(self.vals, self.j0, j_lo, j_hi, self.B,
                                          lambda: normals(self.rng, (self.B, self.N)),
                                          "temperature noise")
        return self.vals, self.j0


# --------------------------------------------------------------------------------------
# the bank
# --------------------------------------------------------------------------------------


def _seed_sequence(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, np.random.Generator):
        return np.random.SeedSequence(seed.integers(0, 2**63, size=4).tolist())
    if seed is None:
        raise ValueError("ModuleBank needs a seed (int, SeedSequence or Generator): every run is reproducible")
    return np.random.SeedSequence(seed)


def _perp_basis(n):
    """Two unit vectors completing the unit vector n to a right-handed orthonormal basis."""
    ref = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return e1, e2


class ModuleBank:
    """N single-axis modules of one kind.

    Args:
        kind: "gyro" or "accel".
        preset_params: :class:`~redins.sensors.presets.SensorParams`, a preset
            (:class:`~redins.sensors.presets.SensorPreset`, the table of that kind), or a
            preset name / TOML path.
        nominal_axes: (N, 3) nominal sensitivity axes in the instrument frame (normalised
            here unless already unit to 1e-12).
        seed: int, SeedSequence or numpy Generator (required: runs are reproducible).
        adc_rate: ADC sample rate (Hz); default: the preset's ``adc_rate_hz`` (1000).
        faults: list of :class:`~redins.sim.faults.Fault` (or dicts); faults of the other
            kind are ignored.
        ideal: perfect modules (no errors, no filter, no quantisation).

    At construction each module draws (stream "constants", fixed order): its actual axis
    (nominal tilted by a 2-D Gaussian misalignment of 1σ per component), turn-on bias,
    scale-factor error, nonlinearity coefficient, g-sensitivity vector (gyros), bias and
    scale-factor temperature coefficients, temperature-sensor offset.
    """

    def __init__(self, kind: str, preset_params, nominal_axes, seed, adc_rate: float | None = None,
                 faults: list[Fault] | None = None, ideal: bool = False):
        if kind not in ("gyro", "accel"):
            raise ValueError(f"kind must be 'gyro' or 'accel', got {kind!r}")
        self.kind = kind
        self.params: SensorParams = resolve_params(kind, preset_params)
        P = self.params
        ax = np.array(nominal_axes, dtype=float)
        if ax.ndim != 2 or ax.shape[1] != 3 or ax.shape[0] < 1:
            raise ValueError(f"nominal_axes must be (N, 3), got {ax.shape}")
        nrm = np.linalg.norm(ax, axis=1)
        if np.any(nrm < 1e-12) or not np.all(np.isfinite(ax)):
            raise ValueError("nominal_axes must be finite, non-zero vectors")
        # unit vectors (to 1e-12) are used exactly as given, others are normalised
        self.nominal_axes = np.where(np.abs(nrm - 1.0)[:, None] <= 1e-12, ax, ax / nrm[:, None])
        self.N = N = ax.shape[0]
        self.ideal = bool(ideal)
        self.adc_rate = float(P.adc_rate_hz if adc_rate is None else adc_rate)
        if not self.adc_rate > 0.0:
            raise ValueError("adc_rate must be positive")
        if P.filter_order > 0 and not P.filter_cutoff_hz < 0.5 * self.adc_rate:
            raise ConfigError(f"filter cut-off {P.filter_cutoff_hz} Hz is not below the Nyquist frequency "
                              f"of the {self.adc_rate} Hz ADC")
        self.dt = 1.0 / self.adc_rate

        root = _seed_sequence(seed)
        (self._ss_const, self._ss_slow, self._ss_white, self._ss_avg, self._ss_temp,
         self._ss_fault) = root.spawn(6)

        # ---- per-module constants ------------------------------------------------------
        g = np.random.default_rng(self._ss_const)
        u_mis = g.standard_normal((N, 2))
        u_b0 = g.standard_normal(N)
        u_sf = g.standard_normal(N)
        u_k2 = g.standard_normal(N)
        u_gs = g.standard_normal((N, 3))
        u_btc = g.standard_normal(N)
        u_stc = g.standard_normal(N)
        u_toff = g.standard_normal(N)
        axes = np.empty((N, 3))
        mis = np.empty(N)
        for k in range(N):
            n = self.nominal_axes[k]
            e1, e2 = _perp_basis(n)
            dvec = P.misalignment * (u_mis[k, 0] * e1 + u_mis[k, 1] * e2)
            th = float(np.linalg.norm(dvec))
            mis[k] = th
            axes[k] = n if th == 0.0 else math.cos(th) * n + math.sin(th) * dvec / th
        self.misalignment_vector = P.misalignment * u_mis  # (N, 2) tilt components, rad
        if self.ideal:
            self.axes = self.nominal_axes.copy()
            self.misalignment_rad = np.zeros(N)
            z = np.zeros(N)
            self.bias_turn_on = z.copy()
            self.scale_factor_error = z.copy()
            self.nonlinearity = z.copy()
            self.g_sensitivity = np.zeros((N, 3))
            self.bias_tempco = z.copy()
            self.scale_factor_tempco = z.copy()
            self.temp_offset = z.copy()
        else:
            self.axes = axes
            self.misalignment_rad = mis
            self.bias_turn_on = P.bias_turn_on * u_b0
            self.scale_factor_error = P.scale_factor * u_sf
            self.nonlinearity = (P.nonlinearity / P.range) * u_k2  # k2 in 1/u
            gsig = P.g_sensitivity if kind == "gyro" else 0.0
            self.g_sensitivity = gsig * u_gs
            self.bias_tempco = P.bias_tempco * u_btc
            self.scale_factor_tempco = P.scale_factor_tempco * u_stc
            self.temp_offset = P.temp_offset_c * u_toff
        self.sigma_white = np.full(N, 0.0 if self.ideal else P.white_density / math.sqrt(self.dt))

        # ---- ADC ---------------------------------------------------------------------------
        self.lsb = P.range * 2.0 / 2.0**P.adc_bits
        self.code_min = -(2 ** (P.adc_bits - 1))
        self.code_max = 2 ** (P.adc_bits - 1) - 1

        # ---- filter ------------------------------------------------------------------------
        d = 0 if self.ideal else P.filter_order
        self.filter_order = d
        if d == 0:
            b, a = np.array([1.0]), np.array([1.0])
        else:
            b, a = signal.butter(d, P.filter_cutoff_hz, btype="low", fs=self.adc_rate)
        self.filter_b, self.filter_a = np.asarray(b, float), np.asarray(a, float)
        bb = np.zeros(3)
        aa = np.zeros(3)
        bb[: b.size] = b
        aa[: a.size] = a
        self._bq = np.array([bb[0], bb[1], bb[2], aa[1], aa[2]])
        A = np.array([[-aa[1], 1.0], [-aa[2], 0.0]])[:d, :d]
        Bv = np.array([bb[1] - aa[1] * bb[0], bb[2] - aa[2] * bb[0]])[:d]
        self._A, self._B, self._C, self._D = A, Bv, np.array([1.0, 0.0])[:d], float(bb[0])
        if d:
            Pst = linalg.solve_discrete_lyapunov(A, np.outer(Bv, Bv))
            self._Lp = np.zeros((d, d))
            _chol_psd(np.ascontiguousarray(Pst), self._Lp)
            self._var_f = float(self._C @ Pst @ self._C + self._D**2)
        else:
            self._Lp = np.zeros((0, 0))
            self._var_f = 1.0
        kk = np.arange(3)
        self.group_delay_samples = float(np.sum(kk * bb) / np.sum(bb) - np.sum(kk * aa) / np.sum(aa))
        self._avg_cache: dict[int, tuple] = {}
        self._zbuf: np.ndarray | None = None  # scratch for the fast path's draws

        # ---- slow processes, temperature sensor noise, faults ------------------------------
        sig, taus = P.bias_components()
        if self.ideal:
            sig, taus, K = np.zeros(0), np.zeros(0), 0.0
        else:
            K = P.rate_random_walk
        self._slow = _SlowBias(sig, taus, K, N, self.dt, self._ss_slow)
        tn_active = (not self.ideal) and P.temp_noise_c > 0.0
        self._tgrid = _IidGrid(1.0 / P.temp_rate_hz, N, self._ss_temp, active=tn_active)
        self._temp_sig = 0.0 if self.ideal else P.temp_noise_c
        self._temp_res = 0.0 if self.ideal else P.temp_resolution_c
        self.faults = build_fault_table(kind, N, faults, self._ss_fault)
        self.reset()

    # ---------------------------------------------------------------------------------------
    @property
    def n_modules(self) -> int:
        return self.N

    @property
    def adc_scale(self) -> float:
        """SI units per ADC count (value = counts·adc_scale + adc_offset)."""
        return self.lsb

    @property
    def adc_offset(self) -> float:
        return 0.0

    @property
    def dither_ratio(self) -> np.ndarray:
        """σ of the filtered white noise at the ADC input / LSB, per module. The fast path
        treats quantisation as additive white noise (LSB²/12 per sample), faithful when
        this is ≳ 0.5 or when the input moves over several LSB within an epoch."""
        return self.sigma_white * math.sqrt(self._var_f) / self.lsb

    def reset(self) -> None:
        """Restart the run: the same constants, all processes and states from the start."""
        N = self.N
        self._rng_white = np.random.default_rng(self._ss_white)
        self._rng_avg = np.random.default_rng(self._ss_avg)
        self._slow.reset()
        self._tgrid.reset()
        self.faults.reset()
        self._zst = np.zeros((N, 2))
        self._init_done = np.zeros(N, dtype=np.bool_)
        self._last_code = np.zeros(N)
        self._have_last = np.zeros(N, dtype=np.bool_)
        self._t_last_adc = -math.inf
        self._sst = np.zeros((N, 2))
        self._avg_started = False
        self._avg_n = 0
        self._prev = np.zeros(N)
        self._have_prev = np.zeros(N, dtype=np.bool_)
        self._t_last_avg = -math.inf

    # ---------------------------------------------------------------------------------------
    def _inputs(self, x_inst, temp_c, t, aux_f):
        x = np.ascontiguousarray(np.asarray(x_inst, dtype=float))
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"x_inst must be (m, 3), got {x.shape}")
        m = x.shape[0]
        tt = np.ascontiguousarray(np.asarray(t, dtype=float).reshape(-1))
        if tt.shape[0] != m:
            raise ValueError(f"t must have {m} values, got {tt.shape[0]}")
        if m > 1 and not strictly_increasing(tt):
            raise ValueError("t must be strictly increasing")
        if temp_c is None:
            tc = np.full((1, 1), self.params.t_ref_c)
        else:
            tc = np.asarray(temp_c, dtype=float)
            if tc.ndim == 0:
                tc = tc.reshape(1, 1)
            elif tc.ndim == 1:
                if tc.shape[0] != m:
                    raise ValueError(f"temp_c (m,) must have {m} values, got {tc.shape}")
                tc = tc.reshape(m, 1)
            elif tc.ndim != 2 or tc.shape[0] not in (1, m) or tc.shape[1] not in (1, self.N):
                raise ValueError(f"temp_c must be (m,) or (m, {self.N}), got {tc.shape}")
            tc = np.ascontiguousarray(tc)
        if aux_f is None:
            aux = np.zeros((1, 3))
            has_aux = False
        else:
            aux = np.asarray(aux_f, dtype=float)
            if aux.ndim == 1:
                aux = aux.reshape(1, 3)
            if aux.ndim != 2 or aux.shape[1] != 3 or aux.shape[0] not in (1, m):
                raise ValueError(f"aux_f must be (m, 3), got {aux.shape}")
            aux = np.ascontiguousarray(aux)
            has_aux = self.kind == "gyro" and not self.ideal
        return x, tc, tt, aux, has_aux, m

    def _ideal_out(self, x, tc, tt, m, n):
        value = x @ self.nominal_axes.T
        counts = None
        if n == 1:
            counts = np.clip(np.rint(value / self.lsb), self.code_min, self.code_max).astype(np.int16)
        temp = np.ascontiguousarray(np.broadcast_to(tc, (m, self.N)), dtype=float).copy()
        return ModuleOutput(tt, counts, value, temp, np.zeros((m, self.N), np.uint8), n)

    def _consts(self):
        return (self.axes, self.scale_factor_error, self.nonlinearity, self.bias_turn_on,
                self.bias_tempco, self.scale_factor_tempco, float(self.params.t_ref_c),
                self.g_sensitivity)

    def _ft(self):
        ft = self.faults
        return ft.ftype, ft.fmod, ft.ft0, ft.ft1, ft.fmag

    def _events(self, tt, width):
        ev_t, ev_m, ev_a = self.faults.spike_events(tt[0] - width, tt[-1])
        if ev_t.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        idx = np.searchsorted(tt, ev_t, side="left")
        ok = idx < tt.size
        idx_c = np.minimum(idx, tt.size - 1)
        ok &= tt[idx_c] - width < ev_t
        idx, ev_m, ev_a = idx[ok], ev_m[ok], ev_a[ok]
        o = np.lexsort((ev_m, idx))
        return (np.ascontiguousarray(idx[o], dtype=np.int64), np.ascontiguousarray(ev_m[o], dtype=np.int64),
                np.ascontiguousarray(ev_a[o]))

    # ---------------------------------------------------------------------------------------
    def step(self, x_inst, temp_c=None, t=None, aux_f=None) -> ModuleOutput:
        """Simulate m ADC samples of every module.

        Args:
            x_inst: (m, 3) input over each ADC sample interval (its mean), instrument frame:
                rad/s (gyros) or specific force m/s² (accelerometers).
            temp_c: module temperatures °C, (m, N) or (m,) (all modules) or None (T_ref).
            t: (m,) sample times in s (end of each sample interval), strictly increasing
                and continuing the previous call.
            aux_f: (m, 3) specific force (m/s², instrument frame) for the gyros'
                g-sensitivity; ignored by accelerometers.
        Returns:
            :class:`ModuleOutput` with int16 ``counts`` (m, N), ``value`` = counts·LSB,
            ``temp_meas``, ``status``.
        """
        if t is None:
            raise ValueError("step needs the sample times t")
        x, tc, tt, aux, has_aux, m = self._inputs(x_inst, temp_c, t, aux_f)
        if self.ideal:
            return self._ideal_out(x, tc, tt, m, 1)
        N = self.N
        counts = np.zeros((m, N), np.int16)
        value = np.zeros((m, N))
        tmeas = np.zeros((m, N))
        status = np.zeros((m, N), np.uint8)
        if m == 0:
            return ModuleOutput(tt, counts, value, tmeas, status, 1)
        if tt[0] <= self._t_last_adc:
            raise ValueError("step: t must continue after the previous call's last time")
        d = self.filter_order
        axes, sf, k2, b0, btc, stc, tref, gs = self._consts()
        ftype, fmod, ft0, ft1, fmag = self._ft()
        for a in range(0, m, _SUB):
            e = min(a + _SUB, m)
            ts = tt[a:e]
            nodes, nj0 = self._slow.ensure(ts[0], ts[-1])
            tn, tj0 = self._tgrid.ensure(ts[0], ts[-1])
            if not self._init_done.all():
                init_z = self._rng_white.standard_normal((N, max(d, 1)))
            else:
                init_z = np.zeros((N, max(d, 1)))
            z = normals(self._rng_white, (e - a, N))
            ev_i, ev_m, ev_a = self._events(ts, self.dt)
            _adc_kernel(x[a:e], tc[a:e] if tc.shape[0] > 1 else tc, aux[a:e] if aux.shape[0] > 1 else aux,
                        has_aux, ts, z, axes, sf, k2, b0, btc, stc, tref, gs, self.sigma_white,
                        self._slow.active, nodes, nj0, self._slow.dtn,
                        self._tgrid.active, tn, tj0, self._tgrid.dtg, self.temp_offset, self._temp_sig,
                        self._temp_res,
                        self._bq, d, self._zst, self._init_done, init_z, self._Lp,
                        self.lsb, float(self.code_min), float(self.code_max),
                        ftype, fmod, ft0, ft1, fmag, self.faults.frozen, self._last_code, self._have_last,
                        ev_i, ev_m, ev_a, 1e-6 * self.dt,
                        counts[a:e], value[a:e], tmeas[a:e], status[a:e])
            self._t_last_adc = float(ts[-1])
        return ModuleOutput(tt, counts, value, tmeas, status, 1)

    # ---------------------------------------------------------------------------------------
    def _avg_model(self, n: int):
        """Epoch-mean statistics of the filtered white noise for n samples per epoch, for
        unit input variance: Φ = A^n, Ψ (mean's dependence on the start state), Q the joint
        covariance of (end-state noise, mean noise)."""
        if n in self._avg_cache:
            return self._avg_cache[n]
        d = self.filter_order
        A, B, C, D = self._A, self._B, self._C, self._D
        if d == 0:
            Phi = np.zeros((0, 0))
            Psi = np.zeros(0)
            Q = np.array([[1.0 / n]])
        else:
            powB = np.empty((n, d))  # A^m B
            v = B.copy()
            for i in range(n):
                powB[i] = v
                v = A @ v
            cm = powB @ C  # C A^m B
            cum = np.concatenate(([0.0], np.cumsum(cm)))  # cum[r] = sum_{m<r}
            ll = np.arange(n)
            g = (D + cum[n - 1 - ll]) / n  # mean coefficient of input l
            f = powB[n - 1 - ll]  # end-state coefficient of input l
            G = np.column_stack((f, g))
            Q = G.T @ G
            Phi = np.linalg.matrix_power(A, n)
            Sp = np.zeros((d, d))
            Ak = np.eye(d)
            for _ in range(n):
                Sp += Ak
                Ak = A @ Ak
            Psi = (C @ Sp) / n
        Q = np.ascontiguousarray(Q)
        sq2 = self.lsb**2 / (12.0 * n)
        L = np.zeros((self.N, d + 1, d + 1))
        for k in range(self.N):
            Qk = self.sigma_white[k] ** 2 * Q
            Qk[d, d] += sq2
            _chol_psd(np.ascontiguousarray(Qk), L[k])
        # autocovariances of the epoch-mean noise (unit input variance), stationary
        if d:
            Pst = linalg.solve_discrete_lyapunov(self._A, np.outer(self._B, self._B))
            g0 = float(Q[d, d] + Psi @ Pst @ Psi)
            cs = Phi @ Pst @ Psi + Q[:d, d]  # Cov(s_(j+1), m_j)
            g1 = float(Psi @ cs)
            g2 = float(Psi @ Phi @ cs)
        else:
            g0, g1, g2 = float(Q[0, 0]), 0.0, 0.0
        bma = np.zeros((self.N, 2))
        ma1 = abs(g2) <= 1e-3 * g0
        for k in range(self.N):
            ga = self.sigma_white[k] ** 2 * g0 + sq2
            gb = self.sigma_white[k] ** 2 * g1
            if ga - 2.0 * abs(gb) < 0.0:
                ma1 = False
                continue
            rp, rm = math.sqrt(ga + 2.0 * gb), math.sqrt(ga - 2.0 * gb)
            bma[k] = 0.5 * (rp + rm), 0.5 * (rp - rm)
        out = (np.ascontiguousarray(Phi), np.ascontiguousarray(Psi), Q, L, sq2, ma1, bma,
               np.array([g0, g1, g2]))
        self._avg_cache[n] = out
        return out

    def step_averaged(self, x_inst, temp_c=None, t=None, aux_f=None, *, n: int) -> ModuleOutput:
        """Fast path: m epochs, each the average of n consecutive ADC samples, simulated
        directly with the statistics of the ADC path (see ``docs/sensors.md``).

        Args:
            x_inst: (m, 3) input averaged over each epoch (instrument frame, SI).
            temp_c: (m, N) / (m,) / None, °C per epoch.
            t: (m,) epoch end times = time of the epoch's last ADC sample (the samples of an
                epoch are at t − (n−1−i)/f_adc, i = 0..n−1); strictly increasing.
            aux_f: (m, 3) epoch-mean specific force for the gyros' g-sensitivity.
            n: ADC samples per epoch (≥ 1).
        Returns:
            :class:`ModuleOutput` with ``counts=None``, ``value`` the epoch means, ``n``.
        """
        if t is None:
            raise ValueError("step_averaged needs the epoch times t")
        n = int(n)
        if n < 1:
            raise ValueError("n must be >= 1")
        x, tc, tt, aux, has_aux, m = self._inputs(x_inst, temp_c, t, aux_f)
        if self.ideal:
            return self._ideal_out(x, tc, tt, m, n)
        N = self.N
        # every element is written by the kernels below (one per module and epoch)
        value = np.empty((m, N))
        tmeas = np.empty((m, N))
        status = np.empty((m, N), np.uint8)
        if m == 0:
            return ModuleOutput(tt, None, value, tmeas, status, n)
        if tt[0] <= self._t_last_avg:
            raise ValueError("step_averaged: t must continue after the previous call's last time")
        span = (n - 1) * self.dt
        d = self.filter_order
        Phi, Psi, Q, L, sq2, ma1, bma, gam = self._avg_model(n)
        if not self._avg_started:
            if ma1:
                self._sst[:, 0] = normals(self._rng_avg, N)
            elif d:
                z0 = normals(self._rng_avg, (N, d))
                self._sst[:, :d] = self.sigma_white[:, None] * (z0 @ self._Lp.T)
            self._avg_started = True
            self._avg_n = n
        elif n != self._avg_n:
            raise ValueError(f"step_averaged: n changed from {self._avg_n} to {n} within a run; call reset() first")
        nz = 1 if ma1 else d + 1
        axes, sf, k2, b0, btc, stc, tref, gs = self._consts()
        ftype, fmod, ft0, ft1, fmag = self._ft()
        for a in range(0, m, _SUB):
            e = min(a + _SUB, m)
            ts = tt[a:e]
            nodes, nj0 = self._slow.ensure(ts[0] - span, ts[-1])
            tn, tj0 = self._tgrid.ensure(ts[0], ts[-1])
            # the draws go into a buffer kept across calls (the same numbers as a fresh
            # array of that shape: Generator fills ``out`` in C order)
            zb = self._zbuf
            if zb is None or zb.shape[0] < e - a or zb.shape[1:] != (N, nz):
                zb = self._zbuf = np.empty((min(_SUB, max(m, e - a)), N, nz))
            z = zb[: e - a]
            fill_normals(self._rng_avg, z)
            ev_i, ev_m, ev_a = self._events(ts, n * self.dt)
            if ma1 and ftype.shape[0] == 0 and ev_i.shape[0] == 0:
                _avg_kernel_ma1(x[a:e], tc[a:e] if tc.shape[0] > 1 else tc, aux[a:e] if aux.shape[0] > 1 else aux,
                                has_aux, ts, z, n, self.dt, axes, sf, k2, b0, btc, stc, tref, gs,
                                self._slow.active, nodes, nj0, self._slow.dtn,
                                self._tgrid.active, tn, tj0, self._tgrid.dtg, self.temp_offset, self._temp_sig,
                                self._temp_res, bma, self.group_delay_samples, self._sst, self._prev,
                                self._have_prev, self.lsb, float(self.code_min), float(self.code_max),
                                value[a:e], tmeas[a:e], status[a:e])
                self._t_last_avg = float(ts[-1])
                continue
            _avg_kernel(x[a:e], tc[a:e] if tc.shape[0] > 1 else tc, aux[a:e] if aux.shape[0] > 1 else aux,
                        has_aux, ts, z, n, self.dt, axes, sf, k2, b0, btc, stc, tref, gs,
                        self.sigma_white, self._slow.active, nodes, nj0, self._slow.dtn,
                        self._tgrid.active, tn, tj0, self._tgrid.dtg, self.temp_offset, self._temp_sig,
                        self._temp_res,
                        d, ma1, bma, gam, Phi, Psi, Q, L, sq2, self.group_delay_samples, self._sst, self._prev,
                        self._have_prev,
                        self.lsb, float(self.code_min), float(self.code_max), True,
                        ftype, fmod, ft0, ft1, fmag, self.faults.frozen_avg,
                        ev_i, ev_m, ev_a, 1e-6 * self.dt,
                        value[a:e], tmeas[a:e], status[a:e])
            self._t_last_avg = float(ts[-1])
        return ModuleOutput(tt, None, value, tmeas, status, n)


def make_imu(preset, gyro_axes, accel_axes, seed, adc_rate: float | None = None,
             faults: list[Fault] | None = None, ideal: bool = False) -> tuple[ModuleBank, ModuleBank]:
    """The gyro bank and the accelerometer bank of one sensor block from one preset
    (name, path or :class:`SensorPreset`) and one seed (split into two independent
    streams: gyro, accel). ``faults`` may mix both kinds."""
    from redins.sensors.presets import load_sensor_preset

    pre = preset if isinstance(preset, SensorPreset) else load_sensor_preset(preset)
    sg, sa = _seed_sequence(seed).spawn(2)
    return (ModuleBank("gyro", pre, gyro_axes, sg, adc_rate=adc_rate, faults=faults, ideal=ideal),
            ModuleBank("accel", pre, accel_axes, sa, adc_rate=adc_rate, faults=faults, ideal=ideal))
