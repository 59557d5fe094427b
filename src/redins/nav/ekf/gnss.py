"""GNSS position and velocity updates (aids ``gnss_pos``, ``gnss_vel``), applied at the
epoch of each fix.

Both are 3-vector measurements: a χ²(3) gate on the vector innovation (with its full 3×3
innovation covariance), then three sequential scalar updates through
:func:`~redins.nav.ekf.core._ekf_update`. R per axis: the receiver's own accuracy of the fix
where given (where the aid's noise is estimated, checked against the innovations: never
below it), else the configured white noise (times its innovation-adapted scale).

Workspace ``ws = (S (3,3), nu3 (3,), z3 (3,), r3 (3,), idx, h, ph)``; ``f = (P, dx, cnt,
acc, par)`` as in :mod:`redins.nav.ekf.core`.
"""

from __future__ import annotations

import math

from redins._jit import njit

from redins.core import earth
from redins.nav.ekf.core import (
    GATE_REEXAMINE,
    GATE_REJECT,
    GATE_USE,
    _adapt,
    _adapt_fix,
    _adapt_white,
    _ekf_update,
    _fading_factor,
    _gate,
    _nis3,
    _regate,
    _widen,
    _wrap,
)
from redins.nav.ekf.layout import (
    A_GLI,
    A_GLS,
    A_LGV,
    A_SC,
    A_SCF,
    A_SCV,
    A_TIME,
    A_VRH,
    A_VRN,
    A_VRT,
    A_VRV,
    AID_GPOS,
    AID_GVEL,
    C_UPD,
    F_GP,
    F_GV,
    IGP,
    IR,
    IV,
    K_ADAPT,
    K_FIXCHK,
    K_GATE3,
    K_GP_W,
    K_GV_GM,
    K_GV_TAU,
    K_GV_W,
    K_GVLAT,
    N_VRING,
    S_GP,
    S_GV,
)

# columns of the per-fix accuracy input gacc (m,3)
ACC_H, ACC_V, ACC_SPEED = 0, 1, 2


@njit(cache=True)
def _r_axis(acc, par, ra, rn0, adapt, chk, slot, fslot, nu, s_aa):
    """R of one axis (m² or (m/s)²): the fix's own 1σ ``ra`` where finite and positive, else
    the configured variance rn0 times its adapted scale (noise slot ``slot``, updated with
    this ν). With ``chk`` (the aid's noise estimated, ``check_fix_accuracy``) the fix's own
    σ is scaled by what the innovations of the accepted fixes said of the earlier ones
    (per-fix slot ``fslot``, :func:`~redins.nav.ekf.core._adapt_fix`): never below ra²."""
    if math.isnan(ra) or ra <= 0.0:
        if adapt:
            _adapt(acc, par, slot, nu * nu, s_aa, rn0)
            rn0 *= acc[A_SC + slot]
        return rn0
    if chk:
        return ra * ra * max(1.0, acc[A_SCF + fslot])
    return ra * ra


@njit(cache=True)
def _check_fix(acc, par, ra, fslot, nu, hph):
    """After a fix the gate accepted as it stood (no re-examination): its innovation on one
    axis enters the check of the receiver's own σ ``ra`` (skipped where the fix had none).
    The rejected and re-examined fixes do not: their innovations are a state error or an
    outlier, and counted as noise they inflate R during the very runs of lasting state
    error that R then prolongs (on rtklibexplorer's car one axis went to 21× the receiver's
    σ so; docs/ekf.md)."""
    if not (math.isnan(ra) or ra <= 0.0):
        _adapt_fix(acc, par, fslot, nu * nu, hph, ra * ra)


@njit(cache=True)
def _missed_fixes(acc, j):
    """Fix intervals that passed without a sample of GNSS aid j (0 position, 1 velocity)
    before this one: the gap since the last sample over the regular interval, less one
    (0 on a regular stream). The regular interval follows the gaps up to twice it and
    doubles on a longer one (an outage leaves it, a lower rate is caught up with)."""
    t = acc[A_TIME]
    last, li = acc[A_GLS + j], acc[A_GLI + j]
    acc[A_GLS + j] = t
    if math.isnan(last):
        return 0.0
    gap = t - last
    if math.isnan(li) or li <= 0.0:
        acc[A_GLI + j] = gap
        return 0.0
    acc[A_GLI + j] = gap if gap <= 2.0 * li else 2.0 * li
    return max(gap / li - 1.0, 0.0)


@njit(cache=True)
def _gate_vector(f, aid, k, out_nis, ws):
    """χ²(3) gate of the innovation nu3 with covariance S (ws). On a run of rejects
    (``max_rejects`` net of the accepted fixes in between; the fix intervals of an outage,
    in which the filter coasted without the aid, count as such: :func:`_missed_fixes`, so
    the first fixes after an outage that the drifted state fails are not rejected for
    another ``max_rejects``) the state is re-examined: the
    covariance of position, velocity, attitude and the GNSS error states (not the IMU
    biases: :func:`_widen`) is scaled by the fading factor λ at which this innovation is
    typical (NIS ≤ 3, :func:`_fading_factor`) — the
    data say the filter is more confident than it may be (a heading or bias error it does
    not cover, a drift after an outage) — and the fix gated again. Correlations are kept,
    so the fixes that follow correct heading and biases too; nothing is forced through.
    Returns GATE_USE (used as it stood), GATE_REEXAMINE (used after the re-examination)
    or GATE_REJECT."""
    P, dx, cnt, acc, par = f
    S, nu3, r3 = ws[0], ws[1], ws[3]
    gate3 = par[K_GATE3]
    nis = _nis3(S, nu3)
    out_nis[k, aid] = nis
    missed = _missed_fixes(acc, 0 if aid == AID_GPOS else 1)
    g = _gate(cnt, acc, aid, nis, gate3, par, missed)
    if g == GATE_REEXAMINE:
        lam = _fading_factor(S, nu3, r3, 3.0)
        _widen(P, lam)
        if not _regate(cnt, acc, aid, _nis3(S, nu3), gate3):
            g = GATE_REJECT
    return g


@njit(cache=True)
def update_position(f, x, est, model, gpos, gacc, k, out_nis, ws):
    """GNSS position fix of epoch k: gpos (m,3) lat rad, lon rad, alt m (ellipsoidal);
    gacc (m,3) receiver 1σ (horizontal m, vertical m, speed m/s; NaN: none).

    z = r̂ − r_gnss + ê_gnss (NED, m) = δr − δe_gnss + v:  H = [I (δr), −I (e_gnss)]."""
    P, dx, cnt, acc, par = f
    S, nu3, z3, r3, idx, h, ph = ws
    lat, alt = x[0], x[2]
    rm, rn = earth.radii(lat, model)
    # z = (estimated − measured position) in NED metres, plus the GNSS error estimate
    z3[0] = (lat - gpos[k, 0]) * (rm + alt) + est[IGP]
    z3[1] = _wrap(x[1] - gpos[k, 1]) * (rn + alt) * math.cos(lat) + est[IGP + 1]
    z3[2] = -(alt - gpos[k, 2]) + est[IGP + 2]
    adapt = par[K_ADAPT + AID_GPOS] > 0.0
    chk = adapt and par[K_FIXCHK] > 0.0  # the fixes' own σ checked against the innovations
    for a in range(3):
        # ν = z − H dx;  S = H P Hᵀ + R
        nu3[a] = z3[a] - (dx[IR + a] - dx[IGP + a])
        for b in range(3):
            S[a, b] = (P[IR + a, IR + b] - P[IR + a, IGP + b] - P[IGP + a, IR + b]
                       + P[IGP + a, IGP + b])
        ra = gacc[k, ACC_H] if a < 2 else gacc[k, ACC_V]
        r3[a] = _r_axis(acc, par, ra, par[K_GP_W + a] ** 2, adapt, chk, S_GP + a, F_GP + a, nu3[a], S[a, a])
        S[a, a] += r3[a]
    g = _gate_vector(f, AID_GPOS, k, out_nis, ws)
    if g != GATE_REJECT:
        cnt[C_UPD + AID_GPOS] += 1
        if chk and g == GATE_USE:  # P as it was for this ν (neither widened nor updated yet)
            for a in range(3):
                hph = P[IR + a, IR + a] - 2.0 * P[IR + a, IGP + a] + P[IGP + a, IGP + a]
                _check_fix(acc, par, gacc[k, ACC_H] if a < 2 else gacc[k, ACC_V], F_GP + a, nu3[a], hph)
        for a in range(3):
            idx[0], h[0] = IR + a, 1.0
            idx[1], h[1] = IGP + a, -1.0
            _ekf_update(P, dx, idx, h, 2, z3[a], r3[a], ph)


@njit(cache=True)
def record_velocity_increment(acc, d0, d1, d2, dt):
    """Keep one epoch's NED velocity increment of the mechanisation (m/s) and its length
    dt (s) in the ring of the last ``N_VRING`` epochs (for :func:`_velocity_back`)."""
    h = int(acc[A_VRH])
    acc[A_VRT + h] = dt
    acc[A_VRV + 3 * h] = d0
    acc[A_VRV + 3 * h + 1] = d1
    acc[A_VRV + 3 * h + 2] = d2
    acc[A_VRH] = float((h + 1) % N_VRING)
    if acc[A_VRN] < N_VRING:
        acc[A_VRN] += 1.0


@njit(cache=True)
def _velocity_back(acc, tau, a):
    """v̂(t) − v̂(t − τ) on NED axis ``a``, m/s: the mechanisation's velocity increments of
    the epochs in (t − τ, t] (the last one in part), from the ring. The feedback's jumps
    are not in it: they correct the past velocity as much as the present. Where the ring
    holds less than τ (the first epochs; τ beyond ``N_VRING`` epochs) it sums what it
    holds."""
    n = int(acc[A_VRN])
    h = int(acc[A_VRH])
    rem = tau
    out = 0.0
    for i in range(n):
        j = (h - 1 - i) % N_VRING
        dt = acc[A_VRT + j]
        if dt >= rem:
            if dt > 0.0:
                out += acc[A_VRV + 3 * j + a] * rem / dt
            break
        out += acc[A_VRV + 3 * j + a]
        rem -= dt
    return out


@njit(cache=True)
def _r_after_gap(acc, par, a, r, nu, hph, gap):
    """R of an estimated-noise GNSS velocity fix, axis a, ``gap`` s after the previous
    one; ``r`` the adapted scale times the configured nominal σ_w² + σ_gm²·max(1, 2τ/Δt)
    at this Δt (:func:`_r_axis`). The scale is learnt on the regular fixes, where the
    nominal's correlated part is inflated by 2τ/Δt; the innovations measure the fixes'
    variance, not their correlation, so scaling the nominal of a fix long after the
    previous one (σ_w² + σ_gm², up to 54× smaller at 5 Hz) by that scale gives it a σ
    below the fixes' own when they are white (NaveGo: 7 mm/s against 51 after a 60 s gap).
    Here the GNSS error model's own form: the fixes' variance V (:func:`~redins.nav.ekf.
    core._adapt_white`) plus the excess of the regular fixes' R over it (the correlated
    part's inflation; negative where the estimates say the fixes are white), in the share
    (2τ/Δt − 1)/(2τ/Δt_reg − 1) the model gives it at this Δt (1 on the regular stream, 0
    after 2τ and more): R goes from the regular fixes' to V as Δt grows. At Δt ≤ Δt_reg
    (the regular interval of :func:`_missed_fixes`, not yet known at the first two fixes)
    ``r`` as it is; V is updated with every fix."""
    w2 = par[K_GV_W + a] ** 2
    _adapt_white(acc, par, a, nu * nu, hph, w2)
    li = acc[A_GLI + 1]
    if not (li > 0.0 and gap > li):
        return r
    tau2 = 2.0 * par[K_GV_TAU]
    v = acc[A_SCV + a] * w2
    r_reg = acc[A_SC + S_GV + a] * (w2 + par[K_GV_GM + a] ** 2 * max(1.0, tau2 / li))
    share = max(tau2 / gap - 1.0, 0.0) / max(tau2 / li - 1.0, 1e-12)
    return v + (r_reg - v) * min(share, 1.0)


@njit(cache=True)
def update_velocity(f, x, gvel, gacc, k, out_nis, ws):
    """GNSS velocity fix of epoch k: gvel (m,3) NED m/s; gacc as for the position.

    z = v̂ − v_gnss = δv + v:  H = I (δv). The correlated part of the receiver's velocity
    error (σ_gm, τ) enters R as σ_gm²·max(1, 2τ/Δt), Δt the time since the previous fix;
    where the noise is estimated, beyond the regular interval: :func:`_r_after_gap`.
    With a latency L (``gnss_vel_latency``) the fix is the velocity at t − L:
    z = v̂(t − L) − v_gnss, v̂(t − L) = v̂(t) − :func:`_velocity_back`, with H = I on δv(t)
    (the error changes little over L: δv̇ is the attitude error times f, the bias)."""
    P, dx, cnt, acc, par = f
    S, nu3, z3, r3, idx, h, ph = ws
    tnow = acc[A_TIME]
    gap = tnow - acc[A_LGV]
    acc[A_LGV] = tnow
    infl = 1.0
    if par[K_GV_TAU] > 0.0 and gap > 0.0:
        infl = max(1.0, 2.0 * par[K_GV_TAU] / gap)
    adapt = par[K_ADAPT + AID_GVEL] > 0.0
    chk = adapt and par[K_FIXCHK] > 0.0  # the fixes' own σ checked against the innovations
    lat = par[K_GVLAT]
    ra = gacc[k, ACC_SPEED]
    for a in range(3):
        z3[a] = x[IV + a] - gvel[k, a]
        if lat > 0.0:
            z3[a] -= _velocity_back(acc, lat, a)
        nu3[a] = z3[a] - dx[IV + a]
        for b in range(3):
            S[a, b] = P[IV + a, IV + b]
        rn0 = par[K_GV_W + a] ** 2 + par[K_GV_GM + a] ** 2 * infl
        r3[a] = _r_axis(acc, par, ra, rn0, adapt, chk, S_GV + a, F_GV + a, nu3[a], S[a, a])
        if adapt and (math.isnan(ra) or ra <= 0.0) and par[K_GV_GM + a] > 0.0 and par[K_GV_TAU] > 0.0:
            r3[a] = _r_after_gap(acc, par, a, r3[a], nu3[a], S[a, a], gap)
        S[a, a] += r3[a]
    g = _gate_vector(f, AID_GVEL, k, out_nis, ws)
    if g != GATE_REJECT:
        cnt[C_UPD + AID_GVEL] += 1
        if chk and g == GATE_USE:
            for a in range(3):
                _check_fix(acc, par, gacc[k, ACC_SPEED], F_GV + a, nu3[a], P[IV + a, IV + a])
        for a in range(3):
            idx[0], h[0] = IV + a, 1.0
            _ekf_update(P, dx, idx, h, 1, z3[a], r3[a], ph)
