"""The filter's generic numba steps: the measurement update, gating, noise adaptation,
feedback and the per-epoch output.

Every aid's update (one module per aid in this package) builds its measurement — the
value z, a sparse row H (indices ``idx``, coefficients ``h``, ``nnz`` non-zeros) and its
variance R — and hands it to :func:`_ekf_update` (ungated) or :func:`_scalar_update` (gated,
counted, optionally noise-adapted): the ``EKFUpdate(dz, H, R)`` of KF-GINS. Updates are
sequential scalar ones (no matrix inverse).

Argument groups (tuples, so that the kernels keep short signatures):

- ``f = (P, dx, cnt, acc, par)``: covariance (NX,NX), error state (NX,), counters (int64,
  ``layout.CNT_LAYOUT``), accumulator and parameters (``layout.ACC_LAYOUT``/``PAR_LAYOUT``);
- ``row = (idx, h, nnz)``: a sparse measurement row.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.core import earth
from redins.core.rotations import quat_to_dcm_into
from redins.nav.ekf.layout import (
    A_RJ0,
    A_SC,
    A_SCF,
    A_SCFN,
    A_SCM,
    A_SCN,
    A_SCV,
    A_SCVN,
    A_STAT,
    A_TIME,
    C_CONS,
    C_REJ,
    C_RST,
    C_UPD,
    COS_PITCH_MIN,
    IA,
    IV,
    IBG,
    IGP,
    K_ADA,
    K_ADAPT,
    K_ADFL,
    K_ADMED,
    K_MAXREJ,
    K_REJT,
    N_BIAS,
    N_SIG_NAV,
    NX,
    SMALL_ANGLE2,
)
from redins.nav.strapdown import NAV_LEN

TWO_PI = 2.0 * math.pi
ADAPT_CLIP = 9.0  # ν² of an adapted aid is clipped at 9 S (3σ) before it enters the average
GATE_USE, GATE_REJECT, GATE_REEXAMINE = 1, 0, 2  # decisions of _gate
CHI2_1_MEDIAN = 0.454936423119572  # median of χ²₁ (scipy.stats.chi2.ppf(0.5, 1))
# Robbins-Monro gain of the median-matched scale: 1/(q·f(q)), f the χ²₁ density at its
# median q: the step that makes log m converge at the rate of an average of weight a
MEDIAN_GAIN = 4.6655
MEDIAN_WEIGHT = 0.25  # the applied median-matched scale's weight, × K_ADA (see _adapt)


@njit(cache=True)
def _wrap(a):
    """Angle a (rad) wrapped into [−π, π)."""
    return a - TWO_PI * math.floor((a + math.pi) / TWO_PI)


@njit(cache=True, inline="always")
def _dcm(x, c):
    """C_b→n of the strapdown quaternion x[6:10] into c (3,3)."""
    quat_to_dcm_into(x[6], x[7], x[8], x[9], c)


@njit(cache=True)
def _att_jacobian(x, j):
    """Rows mapping φ (NED, rad) to (roll, pitch, heading) errors (rad, up to sign) into j (3,3)."""
    w, qx, qy, qz = x[6], x[7], x[8], x[9]
    s = 2.0 * (w * qy - qz * qx)
    s = min(1.0, max(-1.0, s))
    th = math.asin(s)
    psi = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    ct = max(math.cos(th), COS_PITCH_MIN)
    cp, sp = math.cos(psi), math.sin(psi)
    tt = math.sin(th) / ct
    j[0, 0], j[0, 1], j[0, 2] = cp / ct, sp / ct, 0.0
    j[1, 0], j[1, 1], j[1, 2] = -sp, cp, 0.0
    j[2, 0], j[2, 1], j[2, 2] = tt * cp, tt * sp, 1.0


@njit(cache=True)
def _sigmas(P, x, sig, j):
    """1σ outputs into sig (15,): position (m, NED), velocity (m/s, NED), roll/pitch/heading
    (rad) from φ through the Euler Jacobian j (3,3 workspace), then the fused biases."""
    for i in range(6):
        sig[i] = math.sqrt(max(P[i, i], 0.0))
    _att_jacobian(x, j)
    for r in range(3):
        # σ²_r = J_r P_φφ J_rᵀ
        s = 0.0
        for a in range(3):
            for b in range(3):
                s += j[r, a] * P[IA + a, IA + b] * j[r, b]
        sig[6 + r] = math.sqrt(max(s, 0.0))
    for i in range(N_BIAS):
        sig[N_SIG_NAV + i] = math.sqrt(max(P[IBG + i, IBG + i], 0.0))


@njit(cache=True, inline="always")
def _ph(P, idx, h, nnz, ph):
    """ph ← P·Hᵀ of the sparse row (idx, h, nnz); returns H·P·Hᵀ."""
    n = P.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(nnz):
            s += P[i, idx[j]] * h[j]
        ph[i] = s
    hph = 0.0
    for j in range(nnz):
        hph += h[j] * ph[idx[j]]
    return hph


@njit(cache=True, inline="always")
def _downdate(P, ph, inv):
    """P ← P − K·H·P = P − (P Hᵀ)(P Hᵀ)ᵀ·inv (inv = 1/(H P Hᵀ + R)), every element along
    contiguous rows (vectorises); (ph_i·ph_j)·inv is the same number for (i, j) and
    (j, i), so P stays exactly symmetric; a diagonal driven below 0 by rounding is set to 0.
    Shared with the covariance analysis's recursion of this filter
    (``evaluation/covariance_kernels._gain``)."""
    n = P.shape[0]
    for i in range(n):
        pi = ph[i]
        for j in range(n):
            P[i, j] -= pi * ph[j] * inv
    for i in range(n):
        if P[i, i] < 0.0:
            P[i, i] = 0.0


@njit(cache=True)
def _innov(P, dx, idx, h, nnz, z, ph):
    """P·Hᵀ into ph, and (H·P·Hᵀ, z − H·dx) of a sparse scalar measurement row."""
    # ph = P Hᵀ, and H P Hᵀ
    hph = _ph(P, idx, h, nnz, ph)
    # the prediction H dx
    hx = 0.0
    for j in range(nnz):
        hx += h[j] * dx[idx[j]]
    return hph, z - hx


@njit(cache=True)
def _apply(P, dx, ph, nu, s):
    """Scalar Kalman update with innovation nu, innovation variance s (ph = P·Hᵀ)."""
    n = P.shape[0]
    inv = 1.0 / s
    # K = P Hᵀ / s;  dx ← dx + K ν
    for i in range(n):
        dx[i] += ph[i] * inv * nu
    # P ← P − K H P
    _downdate(P, ph, inv)


@njit(cache=True)
def _ekf_update(P, dx, idx, h, nnz, z, r, ph):
    """The generic update: scalar measurement z = H·x + v, v ~ N(0, r), H the sparse row
    (idx, h, nnz); ungated. Returns the innovation variance H·P·Hᵀ + r."""
    hph, nu = _innov(P, dx, idx, h, nnz, z, ph)
    _apply(P, dx, ph, nu, hph + r)
    return hph + r


@njit(cache=True)
def _nis3(S, nu):
    """νᵀ S⁻¹ ν for a symmetric 3×3 S (cofactors); ∞ if S is not positive definite."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 1], S[1, 2], S[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    if det <= 0.0:
        return np.inf
    q = (c00 * nu[0] * nu[0] + c11 * nu[1] * nu[1] + c22 * nu[2] * nu[2]
         + 2.0 * (c01 * nu[0] * nu[1] + c02 * nu[0] * nu[2] + c12 * nu[1] * nu[2]))
    return q / det


@njit(cache=True)
def _set_status(acc, aid, on):
    """Set (on) or clear bit ``aid`` of the status word acc[A_STAT]."""
    b = int(acc[A_STAT])
    mask = 1 << aid
    acc[A_STAT] = float((b | mask) if on else (b & ~mask))


@njit(cache=True)
def _gate(cnt, acc, aid, nis, gate, par, missed=0.0):
    """Gate decision: GATE_USE, GATE_REJECT (counted), or GATE_REEXAMINE: a reject ending a
    run of more than ``max_rejects`` rejects (net of the accepted samples in between; plus
    ``missed``, samples the aid did not deliver before this one, e.g. the fix intervals of
    a GNSS outage: ``gnss._missed_fixes``) — the caller re-examines the state
    (widens the covariance of what the aid observes) and gates again; no fix is forced
    through. Tracks how long the aid has been rejected and sets its status bit beyond K_REJT."""
    if nis <= gate:
        # the run count is a leaky one (an accepted sample takes one reject off): a filter
        # rejecting most of its fixes but not ten in a row is as much in a run of rejects
        # as one rejecting all of them; a consistent one (rejects ~1e-4) never gets there
        if cnt[C_CONS + aid] > 0:
            cnt[C_CONS + aid] -= 1
        acc[A_RJ0 + aid] = np.nan
        _set_status(acc, aid, False)
        return GATE_USE
    cnt[C_REJ + aid] += 1
    cnt[C_CONS + aid] += 1
    if math.isnan(acc[A_RJ0 + aid]):
        acc[A_RJ0 + aid] = acc[A_TIME]
    elif acc[A_TIME] - acc[A_RJ0 + aid] > par[K_REJT]:
        _set_status(acc, aid, True)
    if cnt[C_CONS + aid] + missed > par[K_MAXREJ]:
        cnt[C_CONS + aid] = 0
        cnt[C_RST + aid] += 1
        return GATE_REEXAMINE
    return GATE_REJECT


@njit(cache=True)
def _fading_factor(S, nu, r, dof):
    """Covariance scale λ ≥ 1 at which a 3-vector innovation ν is typical again:
    νᵀ(λ·A + R)⁻¹ν ≤ ``dof`` (the χ² mean), A = S − diag(r) = H P Hᵀ, R = diag(r).

    Starts from the adaptive fading factor λ = (νᵀν − tr R)/tr A (Xia et al. 1994), then
    multiplies by NIS/dof (at least 1.5) until the NIS is at most ``dof`` (≤ 40 steps,
    λ ≤ 1e12). S (3,3) is overwritten with λ·A + R."""
    for a in range(3):
        S[a, a] -= r[a]
    tra = S[0, 0] + S[1, 1] + S[2, 2]
    lam = 1.0
    if tra > 0.0:
        nn = nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]
        lam = min(max(1.0, (nn - r[0] - r[1] - r[2]) / tra), 1e12)
        for _ in range(40):
            for a in range(3):
                for b in range(3):
                    S[a, b] *= lam
                S[a, a] += r[a]
            nis = _nis3(S, nu)
            for a in range(3):
                S[a, a] -= r[a]
                for b in range(3):
                    S[a, b] /= lam
            if nis <= dof or lam >= 1e12:
                break
            lam = min(lam * max(nis / dof, 1.5), 1e12)
    for a in range(3):
        for b in range(3):
            S[a, b] *= lam
        S[a, a] += r[a]
    return lam


@njit(cache=True)
def _widen(P, lam):
    """Scale the covariance of position, velocity, attitude and the GNSS error states by
    λ (P ← D P D, D = √λ on those states, 1 elsewhere: stays positive semi-definite;
    their correlations with the IMU biases grow by √λ) — the re-examination of the state
    after a run of GNSS rejects: the filter was more confident than the data admit. The
    bias variances are left alone: scaled too, on the rtklibexplorer car a gyro-bias σ
    grew beyond its turn-on σ and the filter diverged (tests/test_ekf_gate_rerun.py needs
    the attitude widened: a heading error the covariance does not cover)."""
    n = P.shape[0]
    s = math.sqrt(lam)
    for i in range(n):
        di = s if (i < IBG or i >= IGP) else 1.0
        for j in range(n):
            dj = s if (j < IBG or j >= IGP) else 1.0
            P[i, j] *= di * dj


@njit(cache=True)
def _regate(cnt, acc, aid, nis, gate):
    """After a widening: the sample is used only if the widened state admits it (then it
    was not a reject after all)."""
    if nis <= gate:
        cnt[C_REJ + aid] -= 1
        acc[A_RJ0 + aid] = np.nan
        _set_status(acc, aid, False)
        return True
    return False


@njit(cache=True)
def _adapt(acc, par, slot, nu2, hph, rnom):
    """Innovation-based estimate of an aid's noise: scale s with R = s·rnom from
    E[ν²] = HPHᵀ + R, an average (weight max(1/(n+1), K_ADA): the conservative prior
    ``adapt_prior`` counts as one sample, then exponential forgetting) of
    (min(ν², 9·S) − HPHᵀ)/rnom. A prior above the truth only slows the start (the filter
    is under-confident); one below would let the first fixes collapse the covariance.
    Clipping ν² at 9 S (3σ) keeps single outliers from inflating R (E[min(χ²₁, 9)] =
    0.995) while a persistent mismatch still raises s by up to 9× the weight per sample;
    the floor keeps R positive.

    Alongside, always: the median-matched scale (:func:`_adapt_median`); where
    K_ADMED of the slot is set, that one is the scale applied (and the mean is not kept),
    with the weight MEDIAN_WEIGHT × K_ADA: a median ignores a minority of large
    innovations only within its memory, and the runs of them after a GNSS outage last
    40-120 fixes at 4 Hz, so the applied median remembers ≈ 200 (measured on
    rtklibexplorer's car, RMS horizontal error with GNSS: weight ×0.1 0.120 m, ×0.25
    0.127 m, ×0.5 0.142 m, ×1 0.187 m; docs/ekf.md, "A lasting state error is not noise")."""
    n = acc[A_SCN + slot] + 1.0
    acc[A_SCN + slot] = n
    a = max(par[K_ADA], 1.0 / (n + 1.0))
    if par[K_ADMED + slot] > 0.0:
        _adapt_median(acc, par, slot, nu2, hph, rnom, max(MEDIAN_WEIGHT * par[K_ADA], 1.0 / (n + 1.0)))
        acc[A_SC + slot] = acc[A_SCM + slot]
        return
    _adapt_median(acc, par, slot, nu2, hph, rnom, a)
    s = acc[A_SC + slot]
    S = hph + s * rnom
    # a sample whose ν² is below HPHᵀ says only "R is small": counted as 0, not negative
    # (negative samples let a large prior covariance drive R to the floor at the start)
    e = max(min(nu2, ADAPT_CLIP * S) - hph, 0.0) / rnom
    s = (1.0 - a) * s + a * e
    acc[A_SC + slot] = max(s, par[K_ADFL])


@njit(cache=True)
def _adapt_fix(acc, par, slot, nu2, hph, rfix):
    """The receiver's own accuracy of a fix checked against the innovations: the scale
    s of R = max(1, s)·σ_fix² (``rfix`` = σ_fix², m² or (m/s)²) from E[ν²] = HPHᵀ + R —
    the mean estimate of :func:`_adapt` (ν² clipped at 9 S, the same weights, starting at
    s = 1 as one sample), each sample weighted further by (R/S)², the share of R in its
    innovation variance: a fix whose innovation is mostly the state's uncertainty (the first
    fixes after an outage) says little about its R. Applied never below 1: the receiver's
    claim is the floor, the data can only say that it is optimistic (RTKLIB's velocity on
    rtklibexplorer's car, the backward difference of its positions, 0.125 s late: off by
    the acceleration × 0.125 s in turns, against its σ of 4 cm/s; docs/ekf.md). Fed with
    the fixes the gate accepted as they stood (``gnss._check_fix``); the next fixes' R is
    max(1, s)·σ_fix²."""
    n = acc[A_SCFN + slot] + 1.0
    acc[A_SCFN + slot] = n
    a = max(par[K_ADA], 1.0 / (n + 1.0))
    s = acc[A_SCF + slot]
    r = max(1.0, s) * rfix
    S = hph + r
    w = a * (r / S) ** 2
    e = max(min(nu2, ADAPT_CLIP * S) - hph, 0.0) / rfix
    s = (1.0 - w) * s + w * e
    acc[A_SCF + slot] = max(s, par[K_ADFL])


@njit(cache=True)
def _adapt_white(acc, par, a, nu2, hph, rw):
    """The per-sample variance of an estimated-noise GNSS velocity, axis a: the mean
    estimate of :func:`_adapt` (ν² clipped at 9 S, the same weights, the prior
    ``adapt_prior`` as one sample, the floor) of the scale v of R = v·σ_w² (``rw``, the
    white nominal), the fixes taken as white, whatever the interval between them. The
    scale of :func:`_adapt` is learnt on the nominal σ_w² + σ_gm²·2τ/Δt of the regular
    fixes; the fixes' own variance, which a fix long after the previous one (the first
    after an outage) has as its R, is this one (``gnss.update_velocity``)."""
    n = acc[A_SCVN + a] + 1.0
    acc[A_SCVN + a] = n
    w = max(par[K_ADA], 1.0 / (n + 1.0))
    v = acc[A_SCV + a]
    S = hph + v * rw
    e = max(min(nu2, ADAPT_CLIP * S) - hph, 0.0) / rw
    acc[A_SCV + a] = max((1.0 - w) * v + w * e, par[K_ADFL])


@njit(cache=True)
def _adapt_median(acc, par, slot, nu2, hph, rnom, a):
    """The scale m (R = m·rnom) at which the innovation's median is that of a consistent
    filter: P(ν² > q·S) = ½ with S = HPHᵀ + m·rnom and q = 0.4549 the median of χ²₁ — a
    Robbins-Monro step on log m of ±½·a·MEDIAN_GAIN per sample (a the weight of
    :func:`_adapt`). Each sample moves it by one step whatever its size, so unlike the
    mean a minority of large innovations hardly moves it: the fixes after a GNSS outage,
    where a state error the filter does remove makes the innovations large, weigh no
    more than any other (docs/ekf.md, "A lasting state error is not noise")."""
    m = acc[A_SCM + slot]
    up = nu2 > CHI2_1_MEDIAN * (hph + m * rnom)
    step = 0.5 * a * MEDIAN_GAIN
    m *= math.exp(step if up else -step)
    acc[A_SCM + slot] = max(m, par[K_ADFL])


@njit(cache=True)
def _scalar_update(f, k, out_nis, aid, row, z, rnom, rfix, slot, iw, gate, ph):
    """One gated scalar measurement of aid ``aid``: value z, sparse row ``row = (idx, h,
    nnz)``, variance R = s·rnom + rfix (s the adapted scale of noise slot ``slot``, 1 when
    not adapted). NIS recorded in out_nis[k, aid], counted, applied when it passes. After a
    run of rejects the variance of state ``iw`` (what the aid observes: a bias, the heading,
    the wind) is widened by ν² and the sample gated again. ``f = (P, dx, cnt, acc, par)``."""
    P, dx, cnt, acc, par = f
    idx, h, nnz = row
    hph, nu = _innov(P, dx, idx, h, nnz, z, ph)
    sc = 1.0
    if par[K_ADAPT + aid] > 0.0:
        _adapt(acc, par, slot, nu * nu, hph + rfix, rnom)
        sc = acc[A_SC + slot]
    r = sc * rnom + rfix
    # NIS = ν² / (H P Hᵀ + R)
    nis = nu * nu / (hph + r)
    out_nis[k, aid] = nis
    g = _gate(cnt, acc, aid, nis, gate, par)
    if g == GATE_REEXAMINE:
        P[iw, iw] += nu * nu
        hph, nu = _innov(P, dx, idx, h, nnz, z, ph)
        if _regate(cnt, acc, aid, nu * nu / (hph + r), gate):
            g = GATE_USE
    if g == GATE_USE:
        cnt[C_UPD + aid] += 1
        _apply(P, dx, ph, nu, hph + r)


@njit(cache=True)
def _velocity_reset(P, dx):
    """Carry the covariance through the velocity feedback v ← v − δv̂ (``docs/ekf.md``,
    "The velocity reset").

    The filter's velocity error δv = δV + v×φ splits into the attitude-induced part v×φ
    (the velocity vector turned by the attitude error) and the platform-frame error δV of
    the modified φ-angle model (Scherzinger & Reid), whose dynamics hold no specific force
    — the measured one, which carries the accelerometer-bias error not yet estimated.
    Holding the covariance of (δr, δV, φ, ...) across the feedback, as that model does,
    while v jumps by −δv̂ makes the covariance of δv follow: δv⁺ = δv − δv̂ × φ, i.e.
    P ← J P Jᵀ with J = I − [δv̂×] in the (velocity, attitude) block. Without it the
    coupling of attitude into velocity is the integral of the estimated specific force,
    wrong by the unestimated accelerometer bias times the time (NaveGo's ADIS16405: 50 mg).
    The kernel applies it only at epochs with a GNSS fix: the modified model is the better
    linearisation while GNSS holds the velocity; in an outage the velocity estimate drifts
    and the specific force is the better-known quantity. dx (NX,) the error estimate about
    to be fed back (velocity part dx[IV:IV+3], m/s)."""
    a0, a1, a2 = dx[IV], dx[IV + 1], dx[IV + 2]
    if a0 == 0.0 and a1 == 0.0 and a2 == 0.0:
        return
    n = P.shape[0]
    # rows: P[v, :] −= [a×] P[φ, :]   ([a×] = [[0, −a2, a1], [a2, 0, −a0], [−a1, a0, 0]])
    for j in range(n):
        p0, p1, p2 = P[IA, j], P[IA + 1, j], P[IA + 2, j]
        P[IV, j] -= -a2 * p1 + a1 * p2
        P[IV + 1, j] -= a2 * p0 - a0 * p2
        P[IV + 2, j] -= -a1 * p0 + a0 * p1
    # columns: P[:, v] −= P[:, φ] [a×]ᵀ
    for i in range(n):
        p0, p1, p2 = P[i, IA], P[i, IA + 1], P[i, IA + 2]
        P[i, IV] -= -a2 * p1 + a1 * p2
        P[i, IV + 1] -= a2 * p0 - a0 * p2
        P[i, IV + 2] -= -a1 * p0 + a0 * p1
    # the velocity block was changed from both sides in different orders: keep it exactly
    # symmetric (the rest is: each off-block element was written once per side)
    for r in range(3):
        for c in range(r + 1, 3):
            P[IV + c, IV + r] = P[IV + r, IV + c]


@njit(cache=True)
def _feedback(x, est, dx, model):
    """Inject the error estimate dx into the strapdown state x (lat, lon rad, alt m, v NED
    m/s, q_b→n) and the bias-type estimates est; reset dx to zero."""
    lat, alt = x[0], x[2]
    rm, rn = earth.radii(lat, model)
    # r ← r − δr (north, east as angles through the radii of curvature; δr_D = −δh)
    x[0] = lat - dx[0] / (rm + alt)
    x[1] = x[1] - dx[1] / ((rn + alt) * math.cos(lat))
    x[2] = alt + dx[2]
    # v ← v − δv
    x[3] -= dx[3]
    x[4] -= dx[4]
    x[5] -= dx[5]
    # q ← q(φ) ∘ q  (rotate the estimate towards the truth, in NED)
    px, py, pz = dx[6], dx[7], dx[8]
    a2 = px * px + py * py + pz * pz
    if a2 < SMALL_ANGLE2:
        bw = 1.0 - a2 / 8.0
        bs = 0.5 - a2 / 48.0
    else:
        an = math.sqrt(a2)
        bw = math.cos(0.5 * an)
        bs = math.sin(0.5 * an) / an
    bx, by, bz = bs * px, bs * py, bs * pz
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    nw = bw * qw - bx * qx - by * qy - bz * qz
    nx = bw * qx + bx * qw + by * qz - bz * qy
    ny = bw * qy - bx * qz + by * qw + bz * qx
    nz = bw * qz + bx * qy - by * qx + bz * qw
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    if nw < 0.0:
        inv = -inv
    x[6], x[7], x[8], x[9] = nw * inv, nx * inv, ny * inv, nz * inv
    # bias-type states: estimate ← estimate + δx (they are truth − estimate)
    for i in range(IBG, NX):
        est[i] += dx[i]
    for i in range(NX):
        dx[i] = 0.0


@njit(cache=True, inline="always")
def _emit(k, x, est, sig, out):
    """Row k of the outputs ``out = (nav, sigma, bias, bias_sigma, ...)`` from the state."""
    out_nav, out_sig, out_bias, out_bsig = out[0], out[1], out[2], out[3]
    for j in range(NAV_LEN):
        out_nav[k, j] = x[j]
    for j in range(N_SIG_NAV):
        out_sig[k, j] = sig[j]
    for j in range(N_BIAS):
        out_bias[k, j] = est[IBG + j]
        out_bsig[k, j] = sig[N_SIG_NAV + j]
