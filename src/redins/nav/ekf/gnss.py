"""GNSS position and velocity updates (aids ``gnss_pos``, ``gnss_vel``), applied at the
epoch of each fix.

Both are 3-vector measurements: a χ²(3) gate on the vector innovation (with its full 3×3
innovation covariance), then three sequential scalar updates through
:func:`~redins.nav.ekf.core._ekf_update`. R per axis: the receiver's own accuracy of the fix
where given, else the configured white noise (times its innovation-adapted scale).

Workspace ``ws = (S (3,3), nu3 (3,), z3 (3,), r3 (3,), idx, h, ph)``; ``f = (P, dx, cnt,
acc, par)`` as in :mod:`redins.nav.ekf.core`.
"""

from __future__ import annotations

import math

from numba import njit

from redins.core import earth
from redins.nav.ekf.core import (
    GATE_REEXAMINE,
    GATE_USE,
    _adapt,
    _ekf_update,
    _fading_factor,
    _gate,
    _nis3,
    _regate,
    _widen,
    _wrap,
)
from redins.nav.ekf.layout import (
    A_LGV,
    A_SC,
    A_TIME,
    AID_GPOS,
    AID_GVEL,
    C_UPD,
    IGP,
    IR,
    IV,
    K_ADAPT,
    K_GATE3,
    K_GP_W,
    K_GV_GM,
    K_GV_TAU,
    K_GV_W,
    S_GP,
    S_GV,
)

# columns of the per-fix accuracy input gacc (m,3)
ACC_H, ACC_V, ACC_SPEED = 0, 1, 2


@njit(cache=True)
def _r_axis(acc, par, ra, rn0, adapt, slot, nu, s_aa):
    """R of one axis (m² or (m/s)²): the fix's own 1σ ``ra`` where finite and positive, else
    the configured variance rn0 times its adapted scale (the scale updated with this ν)."""
    if math.isnan(ra) or ra <= 0.0:
        if adapt:
            _adapt(acc, par, slot, nu * nu, s_aa, rn0)
            rn0 *= acc[A_SC + slot]
        return rn0
    return ra * ra


@njit(cache=True)
def _gate_vector(f, aid, k, out_nis, ws):
    """χ²(3) gate of the innovation nu3 with covariance S (ws). On a run of rejects
    (``max_rejects`` net of the accepted fixes in between) the state is re-examined: the
    covariance of position, velocity, attitude and the GNSS error states (not the IMU
    biases: :func:`_widen`) is scaled by the fading factor λ at which this innovation is
    typical (NIS ≤ 3, :func:`_fading_factor`) — the
    data say the filter is more confident than it may be (a heading or bias error it does
    not cover, a drift after an outage) — and the fix gated again. Correlations are kept,
    so the fixes that follow correct heading and biases too; nothing is forced through.
    Returns True if the fix is to be used."""
    P, dx, cnt, acc, par = f
    S, nu3, r3 = ws[0], ws[1], ws[3]
    gate3 = par[K_GATE3]
    nis = _nis3(S, nu3)
    out_nis[k, aid] = nis
    g = _gate(cnt, acc, aid, nis, gate3, par)
    if g == GATE_REEXAMINE:
        lam = _fading_factor(S, nu3, r3, 3.0)
        _widen(P, lam)
        if _regate(cnt, acc, aid, _nis3(S, nu3), gate3):
            g = GATE_USE
    return g == GATE_USE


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
    for a in range(3):
        # ν = z − H dx;  S = H P Hᵀ + R
        nu3[a] = z3[a] - (dx[IR + a] - dx[IGP + a])
        for b in range(3):
            S[a, b] = (P[IR + a, IR + b] - P[IR + a, IGP + b] - P[IGP + a, IR + b]
                       + P[IGP + a, IGP + b])
        ra = gacc[k, ACC_H] if a < 2 else gacc[k, ACC_V]
        r3[a] = _r_axis(acc, par, ra, par[K_GP_W + a] ** 2, adapt, S_GP + a, nu3[a], S[a, a])
        S[a, a] += r3[a]
    if _gate_vector(f, AID_GPOS, k, out_nis, ws):
        cnt[C_UPD + AID_GPOS] += 1
        for a in range(3):
            idx[0], h[0] = IR + a, 1.0
            idx[1], h[1] = IGP + a, -1.0
            _ekf_update(P, dx, idx, h, 2, z3[a], r3[a], ph)


@njit(cache=True)
def update_velocity(f, x, gvel, gacc, k, out_nis, ws):
    """GNSS velocity fix of epoch k: gvel (m,3) NED m/s; gacc as for the position.

    z = v̂ − v_gnss = δv + v:  H = I (δv). The correlated part of the receiver's velocity
    error (σ_gm, τ) enters R as σ_gm²·max(1, 2τ/Δt), Δt the time since the previous fix."""
    P, dx, cnt, acc, par = f
    S, nu3, z3, r3, idx, h, ph = ws
    tnow = acc[A_TIME]
    gap = tnow - acc[A_LGV]
    acc[A_LGV] = tnow
    infl = 1.0
    if par[K_GV_TAU] > 0.0 and gap > 0.0:
        infl = max(1.0, 2.0 * par[K_GV_TAU] / gap)
    adapt = par[K_ADAPT + AID_GVEL] > 0.0
    for a in range(3):
        z3[a] = x[IV + a] - gvel[k, a]
        nu3[a] = z3[a] - dx[IV + a]
        for b in range(3):
            S[a, b] = P[IV + a, IV + b]
        rn0 = par[K_GV_W + a] ** 2 + par[K_GV_GM + a] ** 2 * infl
        r3[a] = _r_axis(acc, par, gacc[k, ACC_SPEED], rn0, adapt, S_GV + a, nu3[a], S[a, a])
        S[a, a] += r3[a]
    if _gate_vector(f, AID_GVEL, k, out_nis, ws):
        cnt[C_UPD + AID_GVEL] += 1
        for a in range(3):
            idx[0], h[0] = IV + a, 1.0
            _ekf_update(P, dx, idx, h, 1, z3[a], r3[a], ph)
