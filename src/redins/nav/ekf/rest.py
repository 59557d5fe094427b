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

from redins._jit import njit

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from redins.core import earth
from redins.core.aids import FILTER_AIDS
from redins.nav.ekf.core import _ekf_update, _nis3
from redins.nav.ekf.layout import C_REJ, C_UPD, EPOCH_TOL, IA, IBA, IBG, IV, K_ARW, K_GATE3, K_VRW, offsets

AID_ZUPT, AID_ZARU = FILTER_AIDS.index("zupt"), FILTER_AIDS.index("zaru")

_PosF = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class Options(BaseModel):
    """The rest detector's and the ZUPT's options (fields of :class:`~redins.nav.ekf.config.EKFConfig`)."""

    model_config = ConfigDict(defer_build=True)  # validated only as part of EKFConfig

    rest_window: _PosF = 1.0
    """s: the rest detector judges consecutive windows of this length; one ZUPT/ZARU per
    window at rest."""
    rest_k: _PosF = 3.0
    """Rest: the spread of each axis's rate and specific force within a window, and the
    mean specific force's deviation from gravity, stay within this many 1σ of the
    filter's own noise figures (white noise of one epoch from ``gyro_arw``/``accel_vrw``;
    the bias and tilt 1σ of the filter)."""
    rest_max_speed: _PosF = 1.0
    """m/s: no rest while the filter's speed exceeds this. Without GNSS the velocity
    covariance grows until the χ² test cannot tell a smooth cruise (which an IMU sees as
    still) from rest; a missed ZUPT is harmless, a false one is not."""
    zupt_sigma: _PosF = 0.02
    """m/s per axis: residual velocity of a vehicle at rest (rocking on its gear, wind) —
    the ZUPT's R."""


# ---- this module's own arrays (the kernel hands them over as ``aux = (rs, rp)``) ----------
STATE_LAYOUT = (
    # the window's sums (cleared together at its end: keep T..F2 contiguous)
    ("T", 1, "s: time accumulated in the current rest-detection window"),
    ("N", 1, "epochs in that window"),
    ("W", 3, "rad: Σ Δθ (raw, body) over the window"),
    ("W2", 3, "(rad/s)²: Σ (Δθ/dt)² per axis"),
    ("WM", 3, "rad/s: Σ Δθ/dt per axis"),
    ("F", 3, "m/s²: Σ Δv/dt per axis (raw, body)"),
    ("F2", 3, "(m/s²)²: Σ (Δv/dt)² per axis"),
    ("REST", 1, "1 while the last window was detected at rest"),
    ("FREF", 3, "m/s²: mean specific force of the previous window (body, raw)"),
    ("WREF", 3, "rad/s: mean rate of the previous window (body, raw)"),
    ("REFOK", 1, "1 if the previous window was still (its means are a reference)"),
)
"""(name, size, meaning) of the state array ``rs`` carried between blocks (zeros at the start)."""
PAR_LAYOUT = (
    ("WIN", 1, "s: rest-detection window", "rest_window"),
    ("K", 1, "rest: spread bound, in multiples of the per-epoch white-noise σ", "rest_k"),
    ("ZSIG", 1, "m/s: residual velocity 1σ of a vehicle at rest (ZUPT R)", "zupt_sigma"),
    ("VMAX", 1, "m/s: no rest while the estimated speed exceeds this", "rest_max_speed"),
)
"""(name, size, meaning, :class:`Options` field) of the parameter array ``rp``."""
_R, N_STATE = offsets(STATE_LAYOUT)
R_T, R_N, R_W, R_W2, R_WM, R_F, R_F2, R_REST, R_FREF, R_WREF, R_REFOK = (_R[e[0]] for e in STATE_LAYOUT)
_P, N_PAR = offsets(PAR_LAYOUT)
P_WIN, P_K, P_ZSIG, P_VMAX = (_P[e[0]] for e in PAR_LAYOUT)

MIN_EPOCHS = 2  # a window needs two epochs for a spread
TWO_WINDOWS = 2.0  # variance of the difference of two windows' means: 2σ²/n


@njit(cache=True, inline="always")
def accumulate(rs, dth, dv, k, dtk):
    """Add epoch k's raw increments dth, dv (m,3) (rad, m/s, body, not bias-corrected) over
    dtk (s) to the window's sums in ``rs`` (:data:`STATE_LAYOUT`)."""
    rs[R_T] += dtk
    rs[R_N] += 1.0
    for a in range(3):
        w = dth[k, a] / dtk
        fa = dv[k, a] / dtk
        rs[R_W + a] += dth[k, a]
        rs[R_WM + a] += w
        rs[R_W2 + a] += w * w
        rs[R_F + a] += fa
        rs[R_F2 + a] += fa * fa


@njit(cache=True)
def _still(rs, par, rp, r3):
    """Test 1: every axis's rate and specific-force spread below k²σ², and the means steady
    against the previous still window's (whose means this window's replace). r3 ← the
    variance of the window's mean rate per axis, max(s², σ²)/n ((rad/s)²)."""
    n = rs[R_N]
    dtm = rs[R_T] / n
    kk = rp[P_K] ** 2
    still = True
    for a in range(3):
        sw2 = par[K_ARW + a] ** 2 / dtm  # white rate noise of one epoch, (rad/s)²
        sf2 = par[K_VRW + a] ** 2 / dtm  # white specific-force noise of one epoch, (m/s²)²
        mw = rs[R_WM + a] / n
        mf = rs[R_F + a] / n
        vw = rs[R_W2 + a] / n - mw * mw
        vf = rs[R_F2 + a] / n - mf * mf
        if vw > kk * sw2 or vf > kk * sf2:
            still = False
        r3[a] = max(vw, sw2) / n
    # the means against the previous still window's (a constant bias cancels)
    steady = rs[R_REFOK] > 0.0
    for a in range(3):
        mw = rs[R_WM + a] / n
        mf = rs[R_F + a] / n
        if (mw - rs[R_WREF + a]) ** 2 > kk * TWO_WINDOWS * par[K_ARW + a] ** 2 / dtm / n:
            steady = False
        if (mf - rs[R_FREF + a]) ** 2 > kk * TWO_WINDOWS * par[K_VRW + a] ** 2 / dtm / n:
            steady = False
        rs[R_WREF + a] = mw
        rs[R_FREF + a] = mf
    rs[R_REFOK] = 1.0 if still else 0.0
    return still and steady


@njit(cache=True)
def _level_and_unaccelerated(P, x, est, rs, par, rp, model, C):
    """Test 2: the bias-corrected mean specific force in NED is (0, 0, −g) within k·σ."""
    n = rs[R_N]
    dtm = rs[R_T] / n
    kk = rp[P_K] ** 2
    g = earth.gravity(x[0], x[2], model)
    var_w = 0.0
    var_b = 0.0
    for a in range(3):
        var_w = max(var_w, par[K_VRW + a] ** 2 / dtm / n)
        var_b = max(var_b, P[IBA + a, IBA + a])
    var_t = g * g * max(P[IA, IA], P[IA + 1, IA + 1])
    bound2 = kk * (var_w + var_b + var_t)
    f0 = rs[R_F] / n - est[IBA]
    f1 = rs[R_F + 1] / n - est[IBA + 1]
    f2 = rs[R_F + 2] / n - est[IBA + 2]
    ok = True
    for r in range(3):
        fr = C[r, 0] * f0 + C[r, 1] * f1 + C[r, 2] * f2
        if r == 2:
            fr += g  # f = −g in NED at rest: D component + g ≈ 0
        if fr * fr > bound2:
            ok = False
    return ok


@njit(cache=True)
def _rate_residual(x, est, rs, model, C, z3):
    """z3 ← ω̄ − b̂_g − C_b→nᵀ ω_ieⁿ (body, rad/s): the ZARU measurement."""
    lat = x[0]
    wn, wd = earth.OMEGA_E * math.cos(lat), -earth.OMEGA_E * math.sin(lat)
    T = rs[R_T]
    for a in range(3):
        wie_b = C[0, a] * wn + C[2, a] * wd  # (Cᵀ ω_ie)_a, ω_ie = (Ω cos L, 0, −Ω sin L)
        z3[a] = rs[R_W + a] / T - est[IBG + a] - wie_b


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
def update(f, x, est, model, k, out_nis, ws, use, aux):
    """At the end of each rest window (epoch k): detect rest, apply the enabled ZUPT/ZARU,
    record their NIS, set rs[R_REST] (1 at rest, else 0) and clear the window. ``aux = (rs,
    rp)``: this module's state (:data:`STATE_LAYOUT`) and parameters (:data:`PAR_LAYOUT`)."""
    P, dx, cnt, _acc, par = f
    rs, rp = aux
    S, nu3, z3, r3, idx, h, ph, C = ws
    use_zupt, use_zaru = use
    if rs[R_T] < rp[P_WIN] - EPOCH_TOL:
        return
    at_rest = False
    if rs[R_N] >= MIN_EPOCHS:
        rw = r3.copy()
        still = _still(rs, par, rp, rw)
        calm = still and _level_and_unaccelerated(P, x, est, rs, par, rp, model, C)
        # test 3: the filter's velocity and bias-corrected rate, each χ²(3)
        zs = rp[P_ZSIG] ** 2
        for a in range(3):
            z3[a] = x[IV + a]
            r3[a] = zs
        d_v = _chi2(P, dx, IV, z3, r3, S, nu3)
        zv = z3.copy()
        _rate_residual(x, est, rs, model, C, z3)
        d_w = _chi2(P, dx, IBG, z3, rw, S, nu3)
        slow = (zv[0] - dx[IV]) ** 2 + (zv[1] - dx[IV + 1]) ** 2 + (zv[2] - dx[IV + 2]) ** 2 <= rp[P_VMAX] ** 2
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
    rs[R_REST] = 1.0 if at_rest else 0.0
    for i in range(R_T, R_F2 + 3):
        rs[i] = 0.0
