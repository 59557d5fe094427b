"""Zero-velocity and zero-angular-rate updates (aids ``zupt``, ``zaru``) while the vehicle
is detected at rest.

Detection, over consecutive windows of ``rest_window`` (s) of raw IMU increments, judged
against the filter's own noise figures (so the thresholds follow the sensor, not a fixed
rate), with k = ``rest_k`` and σ_ω,a = ARW_a/√dt, σ_f,a = VRW_a/√dt the white noise of one
epoch's rate and specific force:

1. still: the spread (sample variance) of every axis's rate and specific force within the
   window is below k²σ² (a vehicle in motion, or with an engine running, vibrates), and
   the window's mean rate and specific force agree with those of the previous window,
   itself still, within k·σ·√(2/n) per axis (the start of a smooth acceleration, which
   the sensor biases would hide from an absolute test; rest therefore needs two
   consecutive still windows);
2. level and unaccelerated: the mean specific force, bias-corrected and rotated to NED, is
   (0, 0, −g) within k·√(σ_f²/n + σ²_b_a + g²σ²_tilt) per axis (the white noise of the mean,
   the filter's accelerometer-bias and tilt 1σ);
3. consistent with rest: the filter's speed is below ``rest_max_speed``, and its velocity
   is zero and its bias-corrected mean rate the Earth rate within the χ²(3) gate (the
   innovations of the two updates below, with their covariance) — a steady cruise at
   constant speed looks still to an IMU, but not to the velocity estimate (the speed
   bound holds where the velocity covariance has grown, without GNSS).

At rest (all three), with n epochs in the window:

- ZUPT: z = v̂ − 0 = δv + v (NED, m/s), H = I (δv), R = ``zupt_sigma``² per axis;
- ZARU: z = ω̄ − b̂_g − C_b→nᵀ ω_ieⁿ = δb_g + v (body, rad/s; ω̄ = ΣΔθ/T the window's mean
  raw rate, the bias state truth − estimate), H = I (δb_g), R_a = max(s²_ω,a, σ²_ω,a)/n.

Windows that fail 2 or 3 after passing 1 are counted as rejects of the enabled aids (no
widening: "moving" is not an inconsistency). ``ws = (S (3,3), nu3, z3, r3 (3,), idx, h, ph,
C (3,3) the current C_b→n)``; ``use = (zupt, zaru)`` enabled flags.
"""

from __future__ import annotations

import math

from numba import njit

from redins.core import earth
from redins.nav.ekf.core import _ekf_update, _nis3
from redins.nav.ekf.layout import (
    A_REST,
    A_REST_F,
    A_REST_F2,
    A_REST_FREF,
    A_REST_N,
    A_REST_REFOK,
    A_REST_T,
    A_REST_W,
    A_REST_W2,
    A_REST_WM,
    A_REST_WREF,
    AID_ZARU,
    AID_ZUPT,
    C_REJ,
    C_UPD,
    EPOCH_TOL,
    IA,
    IBA,
    IBG,
    IV,
    K_ARW,
    K_GATE3,
    K_RESTK,
    K_RESTVMAX,
    K_RESTWIN,
    K_VRW,
    K_ZUPTSIG,
)

MIN_EPOCHS = 2  # a window needs two epochs for a spread
TWO_WINDOWS = 2.0  # variance of the difference of two windows' means: 2σ²/n


@njit(cache=True, inline="always")
def accumulate(acc, dth, dv, k, dtk):
    """Add epoch k's raw increments dth, dv (m,3) (rad, m/s, body, not bias-corrected) over
    dtk (s) to the window's sums."""
    acc[A_REST_T] += dtk
    acc[A_REST_N] += 1.0
    for a in range(3):
        w = dth[k, a] / dtk
        fa = dv[k, a] / dtk
        acc[A_REST_W + a] += dth[k, a]
        acc[A_REST_WM + a] += w
        acc[A_REST_W2 + a] += w * w
        acc[A_REST_F + a] += fa
        acc[A_REST_F2 + a] += fa * fa


@njit(cache=True)
def _still(acc, par, r3):
    """Test 1: every axis's rate and specific-force spread below k²σ², and the means steady
    against the previous still window's (whose means this window's replace). r3 ← the
    variance of the window's mean rate per axis, max(s², σ²)/n ((rad/s)²)."""
    n = acc[A_REST_N]
    dtm = acc[A_REST_T] / n
    kk = par[K_RESTK] ** 2
    still = True
    for a in range(3):
        sw2 = par[K_ARW + a] ** 2 / dtm  # white rate noise of one epoch, (rad/s)²
        sf2 = par[K_VRW + a] ** 2 / dtm  # white specific-force noise of one epoch, (m/s²)²
        mw = acc[A_REST_WM + a] / n
        mf = acc[A_REST_F + a] / n
        vw = acc[A_REST_W2 + a] / n - mw * mw
        vf = acc[A_REST_F2 + a] / n - mf * mf
        if vw > kk * sw2 or vf > kk * sf2:
            still = False
        r3[a] = max(vw, sw2) / n
    # the means against the previous still window's (a constant bias cancels)
    steady = acc[A_REST_REFOK] > 0.0
    for a in range(3):
        mw = acc[A_REST_WM + a] / n
        mf = acc[A_REST_F + a] / n
        if (mw - acc[A_REST_WREF + a]) ** 2 > kk * TWO_WINDOWS * par[K_ARW + a] ** 2 / dtm / n:
            steady = False
        if (mf - acc[A_REST_FREF + a]) ** 2 > kk * TWO_WINDOWS * par[K_VRW + a] ** 2 / dtm / n:
            steady = False
        acc[A_REST_WREF + a] = mw
        acc[A_REST_FREF + a] = mf
    acc[A_REST_REFOK] = 1.0 if still else 0.0
    return still and steady


@njit(cache=True)
def _level_and_unaccelerated(P, x, est, acc, par, model, C):
    """Test 2: the bias-corrected mean specific force in NED is (0, 0, −g) within k·σ."""
    n = acc[A_REST_N]
    dtm = acc[A_REST_T] / n
    kk = par[K_RESTK] ** 2
    g = earth.gravity(x[0], x[2], model)
    var_w = 0.0
    var_b = 0.0
    for a in range(3):
        var_w = max(var_w, par[K_VRW + a] ** 2 / dtm / n)
        var_b = max(var_b, P[IBA + a, IBA + a])
    var_t = g * g * max(P[IA, IA], P[IA + 1, IA + 1])
    bound2 = kk * (var_w + var_b + var_t)
    f0 = acc[A_REST_F] / n - est[IBA]
    f1 = acc[A_REST_F + 1] / n - est[IBA + 1]
    f2 = acc[A_REST_F + 2] / n - est[IBA + 2]
    ok = True
    for r in range(3):
        fr = C[r, 0] * f0 + C[r, 1] * f1 + C[r, 2] * f2
        if r == 2:
            fr += g  # f = −g in NED at rest: D component + g ≈ 0
        if fr * fr > bound2:
            ok = False
    return ok


@njit(cache=True)
def _rate_residual(x, est, acc, model, C, z3):
    """z3 ← ω̄ − b̂_g − C_b→nᵀ ω_ieⁿ (body, rad/s): the ZARU measurement."""
    lat = x[0]
    wn, wd = earth.OMEGA_E * math.cos(lat), -earth.OMEGA_E * math.sin(lat)
    T = acc[A_REST_T]
    for a in range(3):
        wie_b = C[0, a] * wn + C[2, a] * wd  # (Cᵀ ω_ie)_a, ω_ie = (Ω cos L, 0, −Ω sin L)
        z3[a] = acc[A_REST_W + a] / T - est[IBG + a] - wie_b


@njit(cache=True)
def _chi2(P, dx, i0, z3, r3, S, nu3):
    """νᵀS⁻¹ν of the 3-vector measurement z3 of states i0..i0+2 (H = I), R = diag(r3)."""
    for a in range(3):
        nu3[a] = z3[a] - dx[i0 + a]
        for b in range(3):
            S[a, b] = P[i0 + a, i0 + b]
        S[a, a] += r3[a]
    return _nis3(S, nu3)


@njit(cache=True)
def _apply3(f, aid, i0, z3, r3, idx, h, ph):
    """Three sequential scalar updates z3[a] of state i0 + a, variance r3[a]; counted."""
    P, dx, cnt = f[0], f[1], f[2]
    cnt[C_UPD + aid] += 1
    for a in range(3):
        idx[0], h[0] = i0 + a, 1.0
        _ekf_update(P, dx, idx, h, 1, z3[a], r3[a], ph)


@njit(cache=True)
def update(f, x, est, model, k, out_nis, ws, use):
    """At the end of each rest window (epoch k): detect rest, apply the enabled ZUPT/ZARU,
    record their NIS, set acc[A_REST] (1 at rest, else 0) and clear the window."""
    P, dx, cnt, acc, par = f
    S, nu3, z3, r3, idx, h, ph, C = ws
    use_zupt, use_zaru = use
    if acc[A_REST_T] < par[K_RESTWIN] - EPOCH_TOL:
        return
    at_rest = False
    if acc[A_REST_N] >= MIN_EPOCHS:
        rw = r3.copy()
        still = _still(acc, par, rw)
        calm = still and _level_and_unaccelerated(P, x, est, acc, par, model, C)
        # test 3: the filter's velocity and bias-corrected rate, each χ²(3)
        zs = par[K_ZUPTSIG] ** 2
        for a in range(3):
            z3[a] = x[IV + a]
            r3[a] = zs
        d_v = _chi2(P, dx, IV, z3, r3, S, nu3)
        zv = z3.copy()
        _rate_residual(x, est, acc, model, C, z3)
        d_w = _chi2(P, dx, IBG, z3, rw, S, nu3)
        slow = (zv[0] - dx[IV]) ** 2 + (zv[1] - dx[IV + 1]) ** 2 + (zv[2] - dx[IV + 2]) ** 2 <= par[K_RESTVMAX] ** 2
        at_rest = calm and slow and d_v <= par[K_GATE3] and d_w <= par[K_GATE3]
        if use_zupt:
            out_nis[k, AID_ZUPT] = d_v
        if use_zaru:
            out_nis[k, AID_ZARU] = d_w
        if at_rest:
            if use_zupt:
                _apply3(f, AID_ZUPT, IV, zv, r3, idx, h, ph)
            if use_zaru:
                _apply3(f, AID_ZARU, IBG, z3, rw, idx, h, ph)
        elif still:
            # still but moving or turning steadily: not at rest (no widening)
            if use_zupt:
                cnt[C_REJ + AID_ZUPT] += 1
            if use_zaru:
                cnt[C_REJ + AID_ZARU] += 1
    acc[A_REST] = 1.0 if at_rest else 0.0
    for i in range(A_REST_T, A_REST_F2 + 3):
        acc[i] = 0.0
