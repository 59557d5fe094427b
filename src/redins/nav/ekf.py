"""Block 2, aided: closed-loop error-state extended Kalman filter around the strapdown.

The strapdown (:func:`redins.nav.strapdown.step`) integrates the bias-corrected increments of
every epoch; this filter estimates the errors of that solution and of its inputs, feeds
them back (position, velocity, attitude, sensor biases) and resets its error state to
zero. ``docs/ekf.md`` has the equations; the short form:

State (25, fixed; error = estimate − truth for the navigation states, truth − estimate
for the bias-type states, whose running estimates are kept beside the covariance):

====  ===============  ======================================================  =========
idx   name             meaning                                                 unit
====  ===============  ======================================================  =========
0-2   δr               position error, NED                                     m
3-5   δv               velocity error, NED                                     m/s
6-8   φ                attitude error, NED: C_est = (I − [φ×]) C_true           rad
9-11  b_g              fused gyro bias, body (random walk)                     rad/s
12-14 b_a              fused accelerometer bias, body (random walk)            m/s²
15    b_baro           barometric-altitude bias (random walk)                  m
16-18 b_mag            magnetometer hard iron, body (random walk)              nT
19    d_decl           error of the WMM declination (Gauss-Markov or RW)       rad
20-21 w                wind, north and east (random walk)                      m/s
22-24 e_gnss           GNSS position error, NED (first-order Gauss-Markov)     m
====  ===============  ======================================================  =========

Process model: the phi-angle INS error equations (Earth rate, transport rate, Coriolis,
gravity gradient in the vertical) with the specific force and the body-to-NED matrix
integrated over the covariance interval (default 0.2 s), Φ = I + FT + ½(FT)², process
noise split half before and half after the transition. Measurements (sequential scalar
updates, no matrix inverse): GNSS position and velocity (applied at their own epoch,
which adds a propagation; χ²(3) gate on the vector innovation); at the covariance epochs
the latest barometric altitude and the latest true airspeed of the interval, and the
magnetometer — the declination of the measured field rotated to NED with the full
attitude, averaged over ``mag_interval`` (χ²(1) gates); and, asked for by name, the
accelerometer levelling of an attitude reference without GNSS — the horizontal mean
specific force over ``level_interval``, less the centripetal term of the pitot airspeed,
is zero (χ²(2) gate, manoeuvring intervals skipped). Units: SI inside (m, m/s, rad,
rad/s, m/s², nT for the field); the chain converts to degrees at its edge.

Everything that runs per epoch is one numba kernel (:func:`_run`) over plain arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, field_validator

from redins.core import earth
from redins.core.rotations import quat_to_dcm_into
from redins.nav.strapdown import NAV_LEN, initial_state, step

__all__ = [
    "AIDS",
    "NX",
    "STATE_NAMES",
    "EKFConfig",
    "FilterBlock",
    "FilterState",
    "NavFilter",
]

# ---- state layout ------------------------------------------------------------------
IR, IV, IA, IBG, IBA, IBB, IHI, IDD, IW, IGP = 0, 3, 6, 9, 12, 15, 16, 19, 20, 22
NX = 25
NCORE = 15  # navigation + IMU bias states: dense transition
STATE_NAMES = (
    "dr_n", "dr_e", "dr_d", "dv_n", "dv_e", "dv_d", "phi_n", "phi_e", "phi_d",
    "bg_x", "bg_y", "bg_z", "ba_x", "ba_y", "ba_z", "b_baro",
    "bmag_x", "bmag_y", "bmag_z", "d_decl", "wind_n", "wind_e",
    "egnss_n", "egnss_e", "egnss_d",
)

AIDS = ("gnss_pos", "gnss_vel", "baro", "mag", "airspeed", "level")
AID_GPOS, AID_GVEL, AID_BARO, AID_MAG, AID_TAS, AID_LVL = 0, 1, 2, 3, 4, 5
N_AIDS = 6
DEFAULT_AIDS = AIDS[:5]  # levelling is for attitude references without GNSS: asked for by name

# ---- accumulator layout (per covariance interval) ------------------------------------
A_T = 0        # time accumulated since the last propagation, s
A_FN = 1       # 1..3  Σ C·Δv  (∫ f^n dt), m/s
A_C = 4        # 4..12 Σ C·dt (row-major), s
A_BS = 13      # residual of the latest baro sample, m
A_BN = 14      # 1 if a baro sample is pending
A_MS = 15      # Σ magnetic declination residuals, rad
A_MH = 16      # 16..18 Σ hard-iron rows of H, rad/nT
A_MN = 19      # number of magnetometer samples
A_AS = 20      # residual of the latest airspeed sample, m/s
A_AU = 21      # 21..25 its H row (δv 3, wind 2)
A_AN = 26      # 1 if an airspeed sample is pending
A_TIME = 27    # filter time, s
A_LGV = 28     # time of the last GNSS velocity sample, s
A_MT = 29      # time accumulated since the last magnetometer update, s
A_BAGE = 30    # age of the latest baro sample, s
A_LF = 31      # 31..33 Σ C·Δv over the levelling interval (∫ f^n dt), m/s
A_LC = 34      # 34..39 Σ C·dt, rows north and east, s
A_LA = 40      # 40..42 Σ C·(ω × v_air)·dt: the turn's centripetal acceleration, m/s
A_LT = 43      # time accumulated since the last levelling update, s
A_LW = 44      # Σ |Δθ| over that interval (mean rotation rate × T), rad
A_LNE = 45     # epochs in that interval
A_LCMP = 46    # of which with the centripetal term known (an airspeed sample)
A_LVA = 47     # latest true airspeed, m/s (NaN: none yet)
A_SC = 48      # 48..56 noise scales of the adapted aids (R = scale·R_nominal), slots S_*
A_SCN = 57     # 57..65 number of innovations each scale has seen
A_RJ0 = 66     # 66..71 time the current run of rejects of each aid began, s (NaN: none)
A_STAT = 72    # aid status bits: bit i = aid i rejected for longer than K_REJT
N_ACC = 73

# ---- slots of the adapted noise scales (A_SC + slot)
S_GP, S_GV, S_BARO, S_MAG, S_TAS = 0, 3, 6, 7, 8
N_SC = 9

# ---- parameter layout -------------------------------------------------------------------
K_TCOV = 0
K_ARW = 1      # 1..3 gyro white noise, rad/√s
K_VRW = 4      # 4..6 accel white noise, m/s/√s
K_QBG = 7      # 7..9 gyro bias RW PSD, (rad/s)²/s
K_QBA = 10     # 10..12 accel bias RW PSD, (m/s²)²/s
K_QBB = 13     # baro bias RW PSD, m²/s
K_QHI = 14     # hard iron RW PSD, nT²/s
K_QDD = 15     # declination error RW PSD, rad²/s
K_QW = 16      # wind RW PSD, (m/s)²/s
K_GP_TAU = 17  # GNSS position GM correlation time, s (≤ 0: no GM)
K_GP_SIG = 18  # 18..20 GNSS position GM σ, m
K_GP_W = 21    # 21..23 GNSS position white σ, m
K_GV_W = 24    # 24..26 GNSS velocity white σ, m/s
K_GV_GM = 27   # 27..29 GNSS velocity correlated σ, m/s
K_GV_TAU = 30  # its correlation time, s
K_BARO = 31    # baro white σ per sample, m
K_MAG = 32     # magnetometer white σ per axis per sample, nT
K_MAGSC = 33   # nT per unit of the magnetometer input
K_MAGINT = 34  # magnetometer update interval, s
K_TAS = 35     # airspeed white σ per sample, m/s
K_TASMIN = 36  # minimum airspeed for an update, m/s
K_GATE3 = 37   # χ²(3) gate
K_GATE1 = 38   # χ²(1) gate
K_MAXREJ = 39  # consecutive rejects after which an aid is accepted anyway
K_USE = 40     # 40..45 aid enabled flags
K_LVLINT = 46  # levelling update interval, s
K_LVLSIG = 47  # unmodelled acceleration 1σ per horizontal axis, m/s²
K_LVLDEV = 48  # skip levelling when |mean specific force| − g exceeds this, m/s²
K_LVLRATE = 49  # ... or, without airspeed, when the mean rotation rate exceeds this, rad/s
K_GATE2 = 50   # χ²(2) gate
K_DD_TAU = 51  # declination error GM correlation time, s (≤ 0: random walk K_QDD)
K_DD_SIG = 52  # its steady-state σ, rad
K_ADAPT = 53   # 53..58 per aid: 1 = estimate its noise from the innovations
K_ADA = 59     # smallest weight of the exponential innovation average (≈ 1/window)
K_ADFL = 60    # floor of an adapted scale (R ≥ floor·R_nominal)
K_REJT = 61    # s: an aid rejected for longer than this sets its status bit
N_PAR = 62

# ---- counters --------------------------------------------------------------------------
C_UPD = 0      # 0..5 updates per aid
C_REJ = 6      # 6..11 rejects per aid (levelling: also the intervals skipped as manoeuvring)
C_CONS = 12    # 12..17 consecutive rejects per aid
C_RST = 18     # 18..23 widenings after a run of rejects per aid (state re-examined)
N_CNT = 24

# ---- sigma vector: σ_n, σ_e, σ_d, σ_vn, σ_ve, σ_vd, σ_roll, σ_pitch, σ_heading, bias σ (6)
N_SIG = 15


# =========================================================================================
# numba kernels
# =========================================================================================


@njit(cache=True)
def _wrap(a):
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@njit(cache=True)
def _dcm(x, c):
    """C_b→n of the strapdown quaternion x[6:10] into c (3,3)."""
    quat_to_dcm_into(x[6], x[7], x[8], x[9], c)


@njit(cache=True)
def _att_jacobian(x, j):
    """Rows mapping φ (NED) to (roll, pitch, heading) errors (up to sign) into j (3,3)."""
    w, qx, qy, qz = x[6], x[7], x[8], x[9]
    s = 2.0 * (w * qy - qz * qx)
    s = min(1.0, max(-1.0, s))
    th = math.asin(s)
    psi = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    ct = max(math.cos(th), 1e-6)
    cp, sp = math.cos(psi), math.sin(psi)
    tt = math.sin(th) / ct
    j[0, 0], j[0, 1], j[0, 2] = cp / ct, sp / ct, 0.0
    j[1, 0], j[1, 1], j[1, 2] = -sp, cp, 0.0
    j[2, 0], j[2, 1], j[2, 2] = tt * cp, tt * sp, 1.0


@njit(cache=True)
def _sigmas(P, x, sig, j):
    """1σ outputs: position (m), velocity (m/s), roll/pitch/heading (rad), biases."""
    for i in range(6):
        sig[i] = math.sqrt(max(P[i, i], 0.0))
    _att_jacobian(x, j)
    for r in range(3):
        s = 0.0
        for a in range(3):
            for b in range(3):
                s += j[r, a] * P[IA + a, IA + b] * j[r, b]
        sig[6 + r] = math.sqrt(max(s, 0.0))
    for i in range(6):
        sig[9 + i] = math.sqrt(max(P[IBG + i, IBG + i], 0.0))


@njit(cache=True)
def _propagate(P, x, est, acc, par, model, A, Phi, M, dg):
    """Covariance over the accumulated interval T = acc[A_T]: P ← Φ(P + Q/2)Φᵀ + Q/2."""
    T = acc[A_T]
    if T <= 0.0:
        return
    lat, alt = x[0], x[2]
    vn, ve, vd = x[3], x[4], x[5]
    sl, cl = math.sin(lat), math.cos(lat)
    tl = sl / cl
    rm, rn = earth.radii(lat, model)
    Rm, Rn = rm + alt, rn + alt
    g = earth.gravity(lat, alt, model)
    Om = earth.OMEGA_E
    wie_n, wie_d = Om * cl, -Om * sl
    wen_n, wen_e, wen_d = ve / Rn, -vn / Rm, -ve * tl / Rn
    win_n, win_e, win_d = wie_n + wen_n, wen_e, wie_d + wen_d
    cor_n, cor_e, cor_d = 2.0 * wie_n + wen_n, wen_e, 2.0 * wie_d + wen_d

    for i in range(NCORE):
        for k in range(NCORE):
            A[i, k] = 0.0
    # --- position rows: δṙ = F_rr δr + δv
    A[0, 0] = -vd / Rm * T
    A[0, 2] = vn / Rm * T
    A[1, 0] = ve * tl / Rm * T
    A[1, 1] = -(vd / Rn + vn * tl / Rm) * T
    A[1, 2] = ve / Rn * T
    A[0, 3] = T
    A[1, 4] = T
    A[2, 5] = T
    # ∂ω_ie/∂r (column north only) and ∂ω_en/∂r (columns north and down)
    mie0, mie2 = -Om * sl / Rm, -Om * cl / Rm
    men2 = -ve / (cl * cl * Rn * Rm)
    mD0, mD1, mD2 = ve / (Rn * Rn), -vn / (Rm * Rm), -ve * tl / (Rn * Rn)
    # W = 2 M_ie + M_en_r : columns 0 (north) and 2 (down)
    w00, w10, w20 = 2.0 * mie0, 0.0, 2.0 * mie2 + men2
    w02, w12, w22 = mD0, mD1, mD2
    # --- velocity rows: F_vr = [v×] W + gravity gradient, F_vv = −[(2ω_ie+ω_en)×] + [v×] M_v
    # [v×] = [[0, −vd, ve], [vd, 0, −vn], [−ve, vn, 0]]
    A[3, 0] = (-vd * w10 + ve * w20) * T
    A[4, 0] = (vd * w00 - vn * w20) * T
    A[5, 0] = (-ve * w00 + vn * w10) * T
    A[3, 2] = (-vd * w12 + ve * w22) * T
    A[4, 2] = (vd * w02 - vn * w22) * T
    A[5, 2] = (-ve * w02 + vn * w12) * T
    A[5, 2] += 2.0 * g / (math.sqrt(rm * rn) + alt) * T
    # M_v = [[0, 1/Rn, 0], [−1/Rm, 0, 0], [0, −tl/Rn, 0]]; [v×] M_v
    a1n, a1e = 1.0 / Rn, -1.0 / Rm
    a3e = -tl / Rn
    # columns of M_v: col0 = (0, a1e, 0), col1 = (a1n, 0, a3e), col2 = 0
    vx00, vx01 = -vd * a1e, -vd * 0.0 + ve * a3e
    vx10, vx11 = 0.0, vd * a1n - vn * a3e
    vx20, vx21 = vn * a1e, -ve * a1n
    A[3, 3] = (vx00) * T
    A[3, 4] = (cor_d + vx01) * T
    A[3, 5] = (-cor_e) * T
    A[4, 3] = (-cor_d + vx10) * T
    A[4, 4] = (vx11) * T
    A[4, 5] = (cor_n) * T
    A[5, 3] = (cor_e + vx20) * T
    A[5, 4] = (-cor_n + vx21) * T
    # [∫f^n dt ×] φ
    fn, fe, fd = acc[A_FN], acc[A_FN + 1], acc[A_FN + 2]
    A[3, 7] = -fd
    A[3, 8] = fe
    A[4, 6] = fd
    A[4, 8] = -fn
    A[5, 6] = -fe
    A[5, 7] = fn
    # --- attitude rows: F_φr = M_ie + M_en_r, F_φv = M_v, F_φφ = −[ω_in×]
    A[6, 0] = mie0 * T
    A[8, 0] = (mie2 + men2) * T
    A[6, 2] = mD0 * T
    A[7, 2] = mD1 * T
    A[8, 2] = mD2 * T
    A[6, 4] = a1n * T
    A[7, 3] = a1e * T
    A[8, 4] = a3e * T
    A[6, 7] = win_d * T
    A[6, 8] = -win_e * T
    A[7, 6] = -win_d * T
    A[7, 8] = win_n * T
    A[8, 6] = win_e * T
    A[8, 7] = -win_n * T
    # --- IMU bias couplings: +∫C dt δb_a (velocity), −∫C dt δb_g (attitude)
    for r in range(3):
        for c in range(3):
            cs = acc[A_C + 3 * r + c]
            A[3 + r, IBA + c] = cs
            A[6 + r, IBG + c] = -cs
    # --- Φ = I + A + ½A² (rows 9..14 of A are zero: random-walk biases)
    for i in range(NCORE):
        for k in range(NCORE):
            Phi[i, k] = A[i, k]
        Phi[i, i] += 1.0
    for i in range(9):
        for k in range(NCORE):
            s = 0.0
            for l in range(9):
                s += A[i, l] * A[l, k]
            Phi[i, k] += 0.5 * s
    # --- diagonal transition of the remaining states
    for i in range(NCORE, NX):
        dg[i] = 1.0
    tau = par[K_GP_TAU]
    eg = math.exp(-T / tau) if tau > 0.0 else 1.0
    for a in range(3):
        dg[IGP + a] = eg
        est[IGP + a] *= eg  # the mean of a Gauss-Markov process decays
    if par[K_DD_TAU] > 0.0:
        ed = math.exp(-T / par[K_DD_TAU])
        dg[IDD] = ed
        est[IDD] *= ed
    # --- process noise: half before the transition
    _add_q(P, acc, par, T, eg, 0.5)
    # --- P ← Φ P Φᵀ (the dot products held in registers: an inner loop along the rows of
    # P, storing into M at every k, measured slower)
    for i in range(9):
        for j in range(NX):
            s = 0.0
            for k in range(NCORE):
                s += Phi[i, k] * P[k, j]
            M[i, j] = s
    for i in range(9):
        for j in range(i, 9):
            s = 0.0
            for k in range(NCORE):
                s += M[i, k] * Phi[j, k]
            P[i, j] = s
            P[j, i] = s
        for j in range(9, NX):
            s = M[i, j] * (dg[j] if j >= NCORE else 1.0)
            P[i, j] = s
            P[j, i] = s
    for i in range(9, NX):
        di = dg[i] if i >= NCORE else 1.0
        for j in range(i, NX):
            dj = dg[j] if j >= NCORE else 1.0
            s = P[i, j] * di * dj
            P[i, j] = s
            P[j, i] = s
    # --- and half after
    _add_q(P, acc, par, T, eg, 0.5)


@njit(cache=True)
def _add_q(P, acc, par, T, eg, frac):
    """P += frac·Q over the interval T (Q of white IMU noise, bias and aid-state walks)."""
    # velocity and attitude: (∫C dt) diag(N²) (∫C dt)ᵀ / T  (mean C over the interval)
    for r in range(3):
        for c in range(r, 3):
            sv = 0.0
            sa = 0.0
            for k in range(3):
                crk = acc[A_C + 3 * r + k]
                cck = acc[A_C + 3 * c + k]
                sv += crk * cck * par[K_VRW + k] ** 2
                sa += crk * cck * par[K_ARW + k] ** 2
            sv *= frac / T
            sa *= frac / T
            P[IV + r, IV + c] += sv
            P[IA + r, IA + c] += sa
            if c != r:
                P[IV + c, IV + r] += sv
                P[IA + c, IA + r] += sa
    for a in range(3):
        P[IBG + a, IBG + a] += frac * par[K_QBG + a] * T
        P[IBA + a, IBA + a] += frac * par[K_QBA + a] * T
        P[IHI + a, IHI + a] += frac * par[K_QHI] * T
        # Gauss-Markov: half of Q before the transition e and half after add up to
        # e²q + q = σ²(1 − e²), the exact discrete variance (the steady state stays σ²)
        P[IGP + a, IGP + a] += frac * par[K_GP_SIG + a] ** 2 * 2.0 * (1.0 - eg * eg) / (1.0 + eg * eg)
    P[IBB, IBB] += frac * par[K_QBB] * T
    if par[K_DD_TAU] > 0.0:
        ed = math.exp(-T / par[K_DD_TAU])
        P[IDD, IDD] += frac * par[K_DD_SIG] ** 2 * 2.0 * (1.0 - ed * ed) / (1.0 + ed * ed)
    else:
        P[IDD, IDD] += frac * par[K_QDD] * T
    P[IW, IW] += frac * par[K_QW] * T
    P[IW + 1, IW + 1] += frac * par[K_QW] * T


@njit(cache=True)
def _innov(P, dx, idx, h, nnz, z, ph):
    """P·Hᵀ into ph, and (H·P·Hᵀ, z − H·dx) of a sparse scalar measurement row."""
    n = P.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(nnz):
            s += P[i, idx[j]] * h[j]
        ph[i] = s
    hph = 0.0
    hx = 0.0
    for j in range(nnz):
        hph += h[j] * ph[idx[j]]
        hx += h[j] * dx[idx[j]]
    return hph, z - hx


@njit(cache=True)
def _apply(P, dx, ph, nu, s):
    """Scalar Kalman update with innovation nu, variance s (ph = P·Hᵀ)."""
    n = P.shape[0]
    inv = 1.0 / s
    for i in range(n):
        dx[i] += ph[i] * inv * nu
    # every element along contiguous rows (vectorises); (ph_i·ph_j)·inv is the same number
    # for (i, j) and (j, i), so P stays exactly symmetric
    for i in range(n):
        pi = ph[i]
        for j in range(n):
            P[i, j] -= pi * ph[j] * inv
    for i in range(n):
        if P[i, i] < 0.0:
            P[i, i] = 0.0


@njit(cache=True)
def _nis3(S, nu):
    """νᵀ S⁻¹ ν for a symmetric 3×3 S (cofactors)."""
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
    b = int(acc[A_STAT])
    mask = 1 << aid
    acc[A_STAT] = float((b | mask) if on else (b & ~mask))


@njit(cache=True)
def _gate(cnt, acc, aid, nis, gate, par):
    """Gate decision: 1 = use, 0 = reject (counted), 2 = reject ending a run of more than
    ``max_rejects`` consecutive ones: the caller re-examines the state (widens the
    covariance of what the aid observes) and gates again — no fix is forced through.
    Tracks how long the aid has been rejected and sets its status bit beyond K_REJT."""
    if nis <= gate:
        cnt[C_CONS + aid] = 0
        acc[A_RJ0 + aid] = np.nan
        _set_status(acc, aid, False)
        return 1
    cnt[C_REJ + aid] += 1
    cnt[C_CONS + aid] += 1
    if math.isnan(acc[A_RJ0 + aid]):
        acc[A_RJ0 + aid] = acc[A_TIME]
    elif acc[A_TIME] - acc[A_RJ0 + aid] > par[K_REJT]:
        _set_status(acc, aid, True)
    if cnt[C_CONS + aid] > par[K_MAXREJ]:
        cnt[C_CONS + aid] = 0
        cnt[C_RST + aid] += 1
        return 2
    return 0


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
    Clipping ν² at 9 S (3σ) keeps single outliers from
    inflating R (E[min(χ²₁, 9)] = 0.995) while a persistent mismatch still raises s by up
    to 9× the weight per sample; the floor keeps R positive."""
    n = acc[A_SCN + slot] + 1.0
    acc[A_SCN + slot] = n
    a = max(par[K_ADA], 1.0 / (n + 1.0))
    s = acc[A_SC + slot]
    S = hph + s * rnom
    # a sample whose ν² is below HPHᵀ says only "R is small": counted as 0, not negative
    # (negative samples let a large prior covariance drive R to the floor at the start)
    e = max(min(nu2, 9.0 * S) - hph, 0.0) / rnom
    s = (1.0 - a) * s + a * e
    acc[A_SC + slot] = max(s, par[K_ADFL])


@njit(cache=True)
def _scalar_update(P, dx, cnt, acc, par, k, out_nis, aid, idx, h, nnz, z, rnom, rfix, slot, iw, gate, ph):
    """One gated scalar measurement (sparse row idx/h, value z) of an aid, variance
    R = s·rnom + rfix (s the adapted scale of ``slot``, 1 when not adapted): NIS recorded
    for epoch k, counted, applied when it passes. After a run of rejects the variance of
    state ``iw`` (what the aid observes: a bias, the heading, the wind) is widened by ν²
    and the sample gated again."""
    hph, nu = _innov(P, dx, idx, h, nnz, z, ph)
    sc = 1.0
    if par[K_ADAPT + aid] > 0.0:
        _adapt(acc, par, slot, nu * nu, hph + rfix, rnom)
        sc = acc[A_SC + slot]
    r = sc * rnom + rfix
    nis = nu * nu / (hph + r)
    out_nis[k, aid] = nis
    g = _gate(cnt, acc, aid, nis, gate, par)
    if g == 2:
        P[iw, iw] += nu * nu
        hph, nu = _innov(P, dx, idx, h, nnz, z, ph)
        if _regate(cnt, acc, aid, nu * nu / (hph + r), gate):
            g = 1
    if g == 1:
        cnt[C_UPD + aid] += 1
        _apply(P, dx, ph, nu, hph + r)


@njit(cache=True)
def _feedback(x, est, dx, model):
    """Inject the error estimate into the strapdown state and the estimates; reset dx."""
    lat, alt = x[0], x[2]
    rm, rn = earth.radii(lat, model)
    x[0] = lat - dx[0] / (rm + alt)
    x[1] = x[1] - dx[1] / ((rn + alt) * math.cos(lat))
    x[2] = alt + dx[2]
    x[3] -= dx[3]
    x[4] -= dx[4]
    x[5] -= dx[5]
    # q ← q(φ) ∘ q  (rotate the estimate towards the truth, in NED)
    px, py, pz = dx[6], dx[7], dx[8]
    a2 = px * px + py * py + pz * pz
    if a2 < 1e-8:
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
    for i in range(IBG, NX):
        est[i] += dx[i]
    for i in range(NX):
        dx[i] = 0.0


@njit(cache=True)
def _run(x, prev, est, P, acc, cnt, sig, par, bn, model, coning,
         dt, dth, dv, baro, mag, gpos, gvel, tas, gacc,
         out_nav, out_sig, out_bias, out_bsig, out_nis, out_stat):
    """Filter m epochs in place (x, prev, est, P, acc, cnt, sig carry over between blocks).

    dt (m,) s; dth, dv (m,3) body increments (rad, m/s); baro (m,) m; mag (m,3) any unit
    (par[K_MAGSC] nT per unit); gpos (m,3) lat rad, lon rad, alt m; gvel (m,3) NED m/s;
    tas (m,) m/s; gacc (m,3) the receiver's own 1σ per fix: horizontal, vertical
    position (m), speed (m/s); NaN = no sample (or no accuracy: the configured or adapted
    noise). bn (3,) the field in NED, nT. Outputs per epoch: out_nav (m,10), out_sig
    (m,9), out_bias (m,6), out_bsig (m,6), out_nis (m,6), out_stat (m,) aid status bits.
    """
    m = dt.shape[0]
    C = np.empty((3, 3))
    A = np.empty((NCORE, NCORE))
    Phi = np.empty((NCORE, NCORE))
    Mw = np.empty((9, NX))
    dg = np.ones(NX)
    dx = np.zeros(NX)
    ph = np.empty(NX)
    ph2 = np.empty(NX)
    idx = np.zeros(8, dtype=np.int64)
    h = np.zeros(8)
    idx2 = np.zeros(8, dtype=np.int64)
    h2 = np.zeros(8)
    S = np.empty((3, 3))
    nu3 = np.empty(3)
    z3 = np.empty(3)
    r3 = np.empty(3)
    J = np.empty((3, 3))
    nobaro = np.zeros(3)
    t_cov = par[K_TCOV]
    use_gp = par[K_USE + AID_GPOS] > 0.0
    use_gv = par[K_USE + AID_GVEL] > 0.0
    use_b = par[K_USE + AID_BARO] > 0.0
    use_m = par[K_USE + AID_MAG] > 0.0
    use_a = par[K_USE + AID_TAS] > 0.0
    use_l = par[K_USE + AID_LVL] > 0.0
    bN, bE, bD = bn[0], bn[1], bn[2]
    bH2 = bN * bN + bE * bE
    decl0 = math.atan2(bE, bN)
    gate3 = par[K_GATE3]
    gate1 = par[K_GATE1]

    for k in range(m):
        dtk = dt[k]
        acc[A_TIME] += dtk
        # ---- mechanisation on bias-corrected increments
        gx = dth[k, 0] - est[IBG] * dtk
        gy = dth[k, 1] - est[IBG + 1] * dtk
        gz = dth[k, 2] - est[IBG + 2] * dtk
        ax = dv[k, 0] - est[IBA] * dtk
        ay = dv[k, 1] - est[IBA + 1] * dtk
        az = dv[k, 2] - est[IBA + 2] * dtk
        step(x, prev, gx, gy, gz, ax, ay, az, dtk, model, coning, np.nan, nobaro)
        # ---- accumulate what the transition needs
        _dcm(x, C)
        acc[A_T] += dtk
        acc[A_MT] += dtk
        for r in range(3):
            acc[A_FN + r] += C[r, 0] * ax + C[r, 1] * ay + C[r, 2] * az
            for c in range(3):
                acc[A_C + 3 * r + c] += C[r, c] * dtk
        for a in range(N_AIDS):
            out_nis[k, a] = np.nan
        if use_l:
            # levelling: the mean specific force in NED over the interval, and the
            # centripetal acceleration of the air-relative velocity (body x, no sideslip)
            # that a turn adds to it, ω × (V, 0, 0) = (0, ω_z V, −ω_y V)
            if not math.isnan(tas[k]):
                acc[A_LVA] = tas[k]
            va = acc[A_LVA]
            for r in range(3):
                acc[A_LF + r] += C[r, 0] * ax + C[r, 1] * ay + C[r, 2] * az
            for r in range(2):
                for c in range(3):
                    acc[A_LC + 3 * r + c] += C[r, c] * dtk
            if va > par[K_TASMIN]:
                for r in range(3):
                    acc[A_LA + r] += (C[r, 1] * gz - C[r, 2] * gy) * va
                acc[A_LCMP] += 1.0
            acc[A_LT] += dtk
            acc[A_LW] += math.sqrt(gx * gx + gy * gy + gz * gz)
            acc[A_LNE] += 1.0
        # ---- slow aids: residuals averaged over the covariance interval
        acc[A_BAGE] += dtk
        if use_b:
            hb = baro[k]
            if not math.isnan(hb):
                acc[A_BS] = x[2] - (hb - est[IBB])
                acc[A_BN] = 1.0
                acc[A_BAGE] = 0.0
        if use_m and bH2 > 0.0:
            m0 = mag[k, 0]
            m1 = mag[k, 1]
            m2 = mag[k, 2]
            if not (math.isnan(m0) or math.isnan(m1) or math.isnan(m2)):
                sc = par[K_MAGSC]
                u0 = m0 * sc - est[IHI]
                u1 = m1 * sc - est[IHI + 1]
                u2 = m2 * sc - est[IHI + 2]
                un = C[0, 0] * u0 + C[0, 1] * u1 + C[0, 2] * u2
                ue = C[1, 0] * u0 + C[1, 1] * u1 + C[1, 2] * u2
                acc[A_MS] += _wrap(math.atan2(ue, un) - decl0 - est[IDD])
                for c in range(3):
                    acc[A_MH + c] += (bN * C[1, c] - bE * C[0, c]) / bH2
                acc[A_MN] += 1.0
        if use_a:
            va = tas[k]
            if not math.isnan(va):
                rn_ = x[3] - est[IW]
                re_ = x[4] - est[IW + 1]
                rd_ = x[5]
                sp = math.sqrt(rn_ * rn_ + re_ * re_ + rd_ * rd_)
                if sp > par[K_TASMIN]:
                    acc[A_AS] = sp - va
                    acc[A_AU] = rn_ / sp
                    acc[A_AU + 1] = re_ / sp
                    acc[A_AU + 2] = rd_ / sp
                    acc[A_AU + 3] = rn_ / sp
                    acc[A_AU + 4] = re_ / sp
                    acc[A_AN] = 1.0
        has_gp = use_gp and not (math.isnan(gpos[k, 0]) or math.isnan(gpos[k, 1]) or math.isnan(gpos[k, 2]))
        has_gv = use_gv and not (math.isnan(gvel[k, 0]) or math.isnan(gvel[k, 1]) or math.isnan(gvel[k, 2]))
        if not (has_gp or has_gv or acc[A_T] >= t_cov - 1e-9):
            _emit(k, x, est, sig, out_nav, out_sig, out_bias, out_bsig)
            out_stat[k] = int(acc[A_STAT])
            continue

        # ================= filter epoch: propagate, update, feed back =================
        _propagate(P, x, est, acc, par, model, A, Phi, Mw, dg)
        for i in range(A_FN, A_C + 9):
            acc[i] = 0.0
        acc[A_T] = 0.0

        if has_gp:
            lat, alt = x[0], x[2]
            rm, rn = earth.radii(lat, model)
            z3[0] = (lat - gpos[k, 0]) * (rm + alt) + est[IGP]
            z3[1] = _wrap(x[1] - gpos[k, 1]) * (rn + alt) * math.cos(lat) + est[IGP + 1]
            z3[2] = -(alt - gpos[k, 2]) + est[IGP + 2]
            # R per axis: the receiver's own accuracy of this fix, else the configured
            # white noise (times its innovation-adapted scale when not given)
            adapt = par[K_ADAPT + AID_GPOS] > 0.0
            for a in range(3):
                nu3[a] = z3[a] - (dx[IR + a] - dx[IGP + a])
                for b in range(3):
                    S[a, b] = (P[IR + a, IR + b] - P[IR + a, IGP + b] - P[IGP + a, IR + b]
                               + P[IGP + a, IGP + b])
                ra = gacc[k, 0] if a < 2 else gacc[k, 1]
                if math.isnan(ra) or ra <= 0.0:
                    rn0 = par[K_GP_W + a] ** 2
                    if adapt:
                        _adapt(acc, par, S_GP + a, nu3[a] * nu3[a], S[a, a], rn0)
                        rn0 *= acc[A_SC + S_GP + a]
                    r3[a] = rn0
                else:
                    r3[a] = ra * ra
                S[a, a] += r3[a]
            nis = _nis3(S, nu3)
            out_nis[k, AID_GPOS] = nis
            g = _gate(cnt, acc, AID_GPOS, nis, gate3, par)
            if g == 2:
                # a run of rejected fixes: the position is re-examined (its variance
                # widened by the innovation, a re-initialisation towards the fixes); the
                # fix is used only if the widened state admits it
                for a in range(3):
                    P[IR + a, IR + a] += nu3[a] * nu3[a]
                    S[a, a] += nu3[a] * nu3[a]
                if _regate(cnt, acc, AID_GPOS, _nis3(S, nu3), gate3):
                    g = 1
            if g == 1:
                cnt[C_UPD + AID_GPOS] += 1
                for a in range(3):
                    idx[0], h[0] = IR + a, 1.0
                    idx[1], h[1] = IGP + a, -1.0
                    hph, nu = _innov(P, dx, idx, h, 2, z3[a], ph)
                    _apply(P, dx, ph, nu, hph + r3[a])
        if has_gv:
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
                ra = gacc[k, 2]
                if math.isnan(ra) or ra <= 0.0:
                    rn0 = par[K_GV_W + a] ** 2 + par[K_GV_GM + a] ** 2 * infl
                    if adapt:
                        _adapt(acc, par, S_GV + a, nu3[a] * nu3[a], S[a, a], rn0)
                        rn0 *= acc[A_SC + S_GV + a]
                    r3[a] = rn0
                else:
                    r3[a] = ra * ra
                S[a, a] += r3[a]
            nis = _nis3(S, nu3)
            out_nis[k, AID_GVEL] = nis
            g = _gate(cnt, acc, AID_GVEL, nis, gate3, par)
            if g == 2:
                for a in range(3):
                    P[IV + a, IV + a] += nu3[a] * nu3[a]
                    S[a, a] += nu3[a] * nu3[a]
                if _regate(cnt, acc, AID_GVEL, _nis3(S, nu3), gate3):
                    g = 1
            if g == 1:
                cnt[C_UPD + AID_GVEL] += 1
                for a in range(3):
                    idx[0], h[0] = IV + a, 1.0
                    hph, nu = _innov(P, dx, idx, h, 1, z3[a], ph)
                    _apply(P, dx, ph, nu, hph + r3[a])
        if acc[A_BN] > 0.0:
            # the latest sample of the interval; the bias walked on since it was taken
            idx[0], h[0] = IR + 2, -1.0
            idx[1], h[1] = IBB, -1.0
            _scalar_update(P, dx, cnt, acc, par, k, out_nis, AID_BARO, idx, h, 2, acc[A_BS],
                           par[K_BARO] ** 2, par[K_QBB] * acc[A_BAGE], S_BARO, IBB, gate1, ph)
            acc[A_BS] = 0.0
            acc[A_BN] = 0.0
        nm = acc[A_MN]
        if nm > 0.0 and acc[A_MT] >= par[K_MAGINT] - 1e-9:
            idx[0], h[0] = IA, bN * bD / bH2
            idx[1], h[1] = IA + 1, bE * bD / bH2
            idx[2], h[2] = IA + 2, -1.0
            for c in range(3):
                idx[3 + c], h[3 + c] = IHI + c, acc[A_MH + c] / nm
            idx[6], h[6] = IDD, 1.0
            _scalar_update(P, dx, cnt, acc, par, k, out_nis, AID_MAG, idx, h, 7, acc[A_MS] / nm,
                           par[K_MAG] ** 2 / bH2 / nm, 0.0, S_MAG, IA + 2, gate1, ph)
            acc[A_MS] = 0.0
            acc[A_MN] = 0.0
            for c in range(3):
                acc[A_MH + c] = 0.0
            acc[A_MT] = 0.0
        if acc[A_AN] > 0.0:
            for c in range(3):
                idx[c], h[c] = IV + c, acc[A_AU + c]
            idx[3], h[3] = IW, acc[A_AU + 3]
            idx[4], h[4] = IW + 1, acc[A_AU + 4]
            _scalar_update(P, dx, cnt, acc, par, k, out_nis, AID_TAS, idx, h, 5, acc[A_AS],
                           par[K_TAS] ** 2, 0.0, S_TAS, IW, gate1, ph)
            for i in range(A_AS, A_AN + 1):
                acc[i] = 0.0

        if use_l and acc[A_LT] >= par[K_LVLINT] - 1e-9:
            _level(P, dx, x, acc, cnt, par, model, k, out_nis, idx, h, ph, idx2, h2, ph2)
        elif use_l and acc[A_LNE] > 0.0:
            # the sums still being accumulated were formed with the estimate before this
            # correction: remove its effect (z − H·dx, H of the sums), as for the magnetometer
            _level_rows(acc, 1.0, idx, h, idx2, h2)
            cN = 0.0
            cE = 0.0
            for j in range(5):
                cN += h[j] * dx[idx[j]]
                cE += h2[j] * dx[idx2[j]]
            acc[A_LF] -= cN
            acc[A_LF + 1] -= cE
        # magnetometer residuals still being averaged were formed before this correction:
        # remove its effect from them (z_i − H_i·dx) so that the later mean stays consistent
        nm = acc[A_MN]
        if nm > 0.0:
            corr = nm * ((bN * bD * dx[IA] + bE * bD * dx[IA + 1]) / bH2 - dx[IA + 2] + dx[IDD])
            for c in range(3):
                corr += acc[A_MH + c] * dx[IHI + c]
            acc[A_MS] -= corr
        _feedback(x, est, dx, model)
        _sigmas(P, x, sig, J)
        _emit(k, x, est, sig, out_nav, out_sig, out_bias, out_bsig)
        out_stat[k] = int(acc[A_STAT])


@njit(cache=True)
def _level_rows(acc, s, idx, h, idx2, h2):
    """The north and east levelling rows (5 non-zeros each) from the interval sums times
    s: s = 1/T gives the rows of the means, s = 1 those of the sums."""
    fN, fE, fD = acc[A_LF] * s, acc[A_LF + 1] * s, acc[A_LF + 2] * s
    idx[0], h[0] = IA + 1, -fD
    idx[1], h[1] = IA + 2, fE
    idx2[0], h2[0] = IA, fD
    idx2[1], h2[1] = IA + 2, -fN
    for c in range(3):
        idx[2 + c], h[2 + c] = IBA + c, acc[A_LC + c] * s
        idx2[2 + c], h2[2 + c] = IBA + c, acc[A_LC + 3 + c] * s


@njit(cache=True)
def _level(P, dx, x, acc, cnt, par, model, k, out_nis, idx, h, ph, idx2, h2, ph2):
    """Accelerometer levelling: the horizontal mean specific force in NED, less the
    turn's centripetal acceleration, is zero for an unaccelerated vehicle. With
    f̂ⁿ = fⁿ + [fⁿ×]φ + C·δb_a (the velocity error equation) the rows are
    z_N = −f_D φ_E + f_E φ_D + C_N·δb_a and z_E = f_D φ_N − f_N φ_D + C_E·δb_a (means over
    the interval). Intervals with a large specific-force deviation from g, or (without
    airspeed for the centripetal term) a high rotation rate, are manoeuvres: skipped and
    counted as rejects. χ²(2) gate on the pair."""
    T = acc[A_LT]
    inv = 1.0 / T
    fN, fE, fD = acc[A_LF] * inv, acc[A_LF + 1] * inv, acc[A_LF + 2] * inv
    comp = acc[A_LCMP] >= acc[A_LNE] - 0.5
    aN = aE = aD = 0.0
    if comp:
        aN, aE, aD = acc[A_LA] * inv, acc[A_LA + 1] * inv, acc[A_LA + 2] * inv
    zN = fN - aN
    zE = fE - aE
    g = earth.gravity(x[0], x[2], model)
    dev = abs(math.sqrt(zN * zN + zE * zE + (fD - aD) ** 2) - g)
    rate = acc[A_LW] * inv
    _level_rows(acc, inv, idx, h, idx2, h2)
    for i in range(A_LF, A_LCMP + 1):
        acc[i] = 0.0
    if dev > par[K_LVLDEV] or (not comp and rate > par[K_LVLRATE]):
        cnt[C_REJ + AID_LVL] += 1
        return
    # white accelerometer noise of the mean, the unmodelled acceleration, and the
    # deviation itself as a measure of the manoeuvre in progress
    vrw2 = (par[K_VRW] ** 2 + par[K_VRW + 1] ** 2 + par[K_VRW + 2] ** 2) / 3.0
    r = par[K_LVLSIG] ** 2 + vrw2 * inv + dev * dev
    s11, nu1 = _innov(P, dx, idx, h, 5, zN, ph)
    s22, nu2 = _innov(P, dx, idx2, h2, 5, zE, ph2)
    s12 = 0.0
    for j in range(5):
        s12 += h2[j] * ph[idx2[j]]
    s11 += r
    s22 += r
    det = s11 * s22 - s12 * s12
    nis = (s22 * nu1 * nu1 - 2.0 * s12 * nu1 * nu2 + s11 * nu2 * nu2) / det if det > 0.0 else np.inf
    out_nis[k, AID_LVL] = nis
    g = _gate(cnt, acc, AID_LVL, nis, par[K_GATE2], par)
    if g == 2:
        # a run of rejected levelling: roll and pitch re-examined (their variance widened
        # by the tilt the residual implies), then gated again
        g0 = earth.gravity(x[0], x[2], model)
        P[IA, IA] += (zE * zE) / (g0 * g0)
        P[IA + 1, IA + 1] += (zN * zN) / (g0 * g0)
        s11, nu1 = _innov(P, dx, idx, h, 5, zN, ph)
        s22, nu2 = _innov(P, dx, idx2, h2, 5, zE, ph2)
        s12 = 0.0
        for j in range(5):
            s12 += h2[j] * ph[idx2[j]]
        s11 += r
        s22 += r
        det = s11 * s22 - s12 * s12
        nis = (s22 * nu1 * nu1 - 2.0 * s12 * nu1 * nu2 + s11 * nu2 * nu2) / det if det > 0.0 else np.inf
        if _regate(cnt, acc, AID_LVL, nis, par[K_GATE2]):
            g = 1
    if g == 1:
        cnt[C_UPD + AID_LVL] += 1
        _apply(P, dx, ph, nu1, s11)
        hph, nu = _innov(P, dx, idx2, h2, 5, zE, ph2)
        _apply(P, dx, ph2, nu, hph + r)


@njit(cache=True)
def _emit(k, x, est, sig, out_nav, out_sig, out_bias, out_bsig):
    for j in range(NAV_LEN):
        out_nav[k, j] = x[j]
    for j in range(9):
        out_sig[k, j] = sig[j]
    for j in range(6):
        out_bias[k, j] = est[IBG + j]
        out_bsig[k, j] = sig[9 + j]


# =========================================================================================
# configuration and API
# =========================================================================================

Vec3 = tuple[float, float, float]
NonNegF = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
PosF = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

_D2R = math.pi / 180.0
_G0 = 9.80665
_FLICKER_ADEV = math.sqrt(2.0 * math.log(2.0) / math.pi)  # ADEV floor of flicker = 0.664·B


def _vec3(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (float(v), float(v), float(v))
    return v


class EKFConfig(BaseModel):
    """Options of the aided filter, all SI (rad, rad/s, m, m/s, m/s², s, tesla).

    IMU figures are those of the FUSED 3-axis output (body axes x, y, z): the chain
    derives them from the sensor preset and the geometry's noise factors. Defaults are
    the ``paper`` preset's single-sensor figures (an industrial MEMS class) and the
    default auxiliary sensors (``presets/aiding/default.toml``); ``docs/ekf.md`` lists
    where each number comes from.
    """

    model_config = ConfigDict(extra="forbid")

    earth: str = "wgs84"
    coning: bool = True
    aids: tuple[str, ...] = DEFAULT_AIDS
    cov_rate_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 5.0
    """Covariance propagation rate (≤ the epoch rate); GNSS epochs add propagations (the
    default 5 Hz is the GNSS rate of the aiding presets: one filter epoch per fix)."""

    # --- IMU (fused, body axes)
    gyro_arw: Vec3 = (0.3 * _D2R / 60.0,) * 3
    """Angle random walk, rad/√s (0.3 °/√h)."""
    accel_vrw: Vec3 = (150e-6 * _G0,) * 3
    """Velocity random walk, m/s/√s (150 µg/√Hz)."""
    gyro_bias_sigma0: Vec3 = (100.0 * _D2R / 3600.0,) * 3
    """Initial (turn-on) gyro bias 1σ, rad/s (100 °/h)."""
    accel_bias_sigma0: Vec3 = (2e-3 * _G0,) * 3
    """Initial accelerometer bias 1σ, m/s² (2 mg)."""
    gyro_bias_instability: Vec3 = (10.0 * _D2R / 3600.0,) * 3
    """Bias instability B, rad/s (10 °/h)."""
    accel_bias_instability: Vec3 = (50e-6 * _G0,) * 3
    """Bias instability B, m/s² (50 µg)."""
    gyro_bias_rrw: Vec3 = (3.0 * _D2R / 3600.0 / 60.0,) * 3
    """Rate random walk, rad/s/√s (3 °/h/√h)."""
    accel_bias_rrw: Vec3 = (10e-6 * _G0 / 60.0,) * 3
    """Acceleration random walk, m/s²/√s (10 µg/√h)."""
    bias_time: PosF = 300.0
    """s: the bias random walk equals the flicker ADEV floor 0.664·B at this averaging time."""

    # --- initial uncertainty (alignment quality)
    init_pos_sigma: Vec3 = (5.0, 5.0, 10.0)
    """m, NED."""
    init_vel_sigma: Vec3 = (0.5, 0.5, 0.5)
    """m/s, NED."""
    init_att_sigma: Vec3 = (1.0 * _D2R, 1.0 * _D2R, 5.0 * _D2R)
    """rad: roll, pitch, heading."""

    # --- GNSS
    gnss_pos_white: Vec3 = (0.5, 0.5, 1.0)
    """White position noise 1σ per fix, m NED."""
    gnss_pos_gm_sigma: Vec3 = (2.0, 2.0, 4.0)
    """Correlated (Gauss-Markov state) position error 1σ, m NED; 0 = none."""
    gnss_pos_gm_tau: NonNegF = 120.0
    """Its correlation time, s (0 = no Gauss-Markov state)."""
    gnss_vel_white: Vec3 = (0.05, 0.05, 0.1)
    """White velocity noise 1σ per fix, m/s NED."""
    gnss_vel_gm_sigma: Vec3 = (0.03, 0.03, 0.05)
    """Correlated velocity error 1σ, m/s (handled by inflating R, no state)."""
    gnss_vel_gm_tau: NonNegF = 20.0
    """Its correlation time, s."""

    # --- barometer (altitude already ellipsoidal, from the chain)
    baro_sigma: PosF = 0.3
    """White noise per sample, m."""
    baro_bias_sigma0: NonNegF = 5.0
    """Initial baro bias 1σ, m."""
    baro_bias_rw: NonNegF = 0.15
    """Baro bias random walk, m/√s (weather drift ≈ 1 hPa/√h ≈ 8 m/√h)."""

    # --- magnetometer
    mag_unit: PosF = 1e-6
    """Tesla per unit of the ``mag`` input (1e-6: µT)."""
    mag_sigma: PosF = 0.35e-6
    """White noise per axis per sample, T."""
    mag_interval: NonNegF = 1.0
    """s: samples are averaged over this interval into one update."""
    hard_iron_sigma0: NonNegF = 1.0e-6
    """Initial hard-iron 1σ per axis, T."""
    hard_iron_rw: NonNegF = 0.0
    """Hard-iron random walk, T/√s."""
    declination_sigma0: NonNegF = 0.5 * _D2R
    """Error of the WMM declination, 1σ, rad."""
    declination_rw: NonNegF = 0.0
    """rad/√s (used when ``declination_tau`` is 0)."""
    declination_tau: NonNegF = 0.0
    """s: > 0 makes the declination error a first-order Gauss-Markov process of
    steady-state σ ``declination_sigma0`` (a bounded, heading-dependent deviation such as
    residual soft iron leaves); 0: a random walk of ``declination_rw``."""
    decimal_year: float = 2026.0
    """Date of t = 0 for the WMM."""
    mag_field_ned: Vec3 | None = None
    """Fixed reference field (T, NED) instead of the WMM (tests, local surveys)."""
    wmm_spacing_m: PosF = 2000.0
    """Re-evaluate the WMM when the position moved this far."""

    # --- airspeed
    airspeed_sigma: PosF = 1.0
    """m/s per sample (noise and the unmodelled pitot scale factor)."""
    airspeed_min: NonNegF = 8.0
    """m/s: no update below this airspeed."""
    wind_sigma0: NonNegF = 5.0
    """Initial wind 1σ per horizontal axis, m/s."""
    wind_rw: NonNegF = 0.05
    """m/s/√s."""

    # --- accelerometer levelling (aid "level": attitude reference without GNSS)
    level_interval: PosF = 1.0
    """s: the specific force is averaged over this interval into one levelling update."""
    level_sigma: PosF = 0.3
    """Unmodelled horizontal acceleration 1σ, m/s²: speed changes (≈ 0.1 m/s² rms, peaks
    0.6 in the simulated flights), angle of attack and sideslip, gusts; correlated over
    tens of seconds, hence larger than its rms per 1 s update."""
    level_max_dev: PosF = 0.5
    """m/s²: an interval whose mean specific force (less the centripetal term) differs
    from g by more than this is a manoeuvre: no update."""
    level_max_rate: PosF = 3.0 * _D2R
    """rad/s: without airspeed (no centripetal term) intervals turning faster than this
    are skipped: a coordinated turn tilts the specific force by the bank angle."""

    # --- gating
    gate_prob: Annotated[float, Field(gt=0.0, le=1.0)] = 0.9999
    """χ² gate: innovations beyond this quantile (dof of the aid) are rejected; 1 = no gate."""
    max_rejects: Annotated[int, Field(ge=0)] = 10
    """After more than this many consecutive rejects of an aid the state it observes is
    re-examined: its variance is widened by the innovation (GNSS: a re-initialisation of
    position or velocity) and the sample gated again; nothing is forced through."""
    reject_alarm_s: NonNegF = 30.0
    """s: an aid rejected without a break for longer than this sets its bit in the status
    output (``FilterBlock.aid_status``, bit i = ``AIDS[i]``)."""

    # --- noise estimated from the data (aids whose noise nobody gave)
    adapt_noise: tuple[str, ...] = ()
    """Aids whose measurement noise is estimated online from their innovations (R =
    s·R_configured, s from E[ν²] = HPHᵀ + R, robust to outliers); per-fix accuracies
    (``gnss_acc``) are used as they are."""
    adapt_weight: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02
    """Smallest weight of the exponential innovation average (≈ 1/number of samples)."""
    adapt_floor: PosF = 0.01
    """An adapted R stays ≥ this × the configured one."""
    adapt_prior: PosF = 100.0
    """Starting scale of an adapted R (100: σ 10× the configured, e.g. 5 m for a 0.5 m
    GNSS figure), weighted as one sample."""

    _v3 = field_validator(
        "gyro_arw", "accel_vrw", "gyro_bias_sigma0", "accel_bias_sigma0", "gyro_bias_instability",
        "accel_bias_instability", "gyro_bias_rrw", "accel_bias_rrw", "init_pos_sigma",
        "init_vel_sigma", "init_att_sigma", "gnss_pos_white", "gnss_pos_gm_sigma",
        "gnss_vel_white", "gnss_vel_gm_sigma", mode="before")(_vec3)

    @field_validator("aids", "adapt_noise")
    @classmethod
    def _known_aids(cls, v):
        bad = [a for a in v if a not in AIDS]
        if bad:
            raise ValueError(f"unknown aid(s) {bad}; known: {list(AIDS)}")
        return tuple(v)

    @classmethod
    def for_fused_imu(cls, gyro, accel, h_gyro, h_accel, mount=None, **overrides) -> "EKFConfig":
        """IMU figures of the least-squares fused triad from the single-sensor error model.

        ``gyro``, ``accel``: objects with the SI fields of
        :class:`redins.sensors.presets.SensorParams` (``white_density``, ``bias_turn_on``,
        ``bias_instability``, ``rate_random_walk``); ``h_gyro``, ``h_accel`` (N,3) unit
        axes in the instrument frame; ``mount`` (3,3) v_body = mount·v_instrument. Equal,
        independent sensors fused by LS: every error process of the triad has the body
        covariance σ²·M(HᵀH)⁻¹Mᵀ, whose diagonal square roots scale each figure (the
        off-diagonal terms, zero for symmetric pyramids, are dropped). Other fields from
        ``overrides``.
        """
        m = np.eye(3) if mount is None else np.asarray(mount, dtype=float)

        def factor(h):
            h = np.asarray(h, dtype=float)
            return np.sqrt(np.diag(m @ np.linalg.inv(h.T @ h) @ m.T))

        fg, fa = factor(h_gyro), factor(h_accel)
        vals = dict(
            gyro_arw=tuple(fg * gyro.white_density), accel_vrw=tuple(fa * accel.white_density),
            gyro_bias_sigma0=tuple(fg * gyro.bias_turn_on), accel_bias_sigma0=tuple(fa * accel.bias_turn_on),
            gyro_bias_instability=tuple(fg * gyro.bias_instability),
            accel_bias_instability=tuple(fa * accel.bias_instability),
            gyro_bias_rrw=tuple(fg * gyro.rate_random_walk), accel_bias_rrw=tuple(fa * accel.rate_random_walk),
        )
        vals.update(overrides)
        return cls(**vals)

    def bias_rw_psd(self) -> tuple[np.ndarray, np.ndarray]:
        """Random-walk PSDs (gyro (rad/s)²/s, accel (m/s²)²/s) of the bias states:
        q = (0.664·B)²·3/bias_time + K², i.e. the walk's ADEV K'·√(τ/3) equals the flicker
        floor at τ = bias_time, plus the rate random walk K."""
        f = _FLICKER_ADEV**2 * 3.0 / self.bias_time
        qg = f * np.asarray(self.gyro_bias_instability) ** 2 + np.asarray(self.gyro_bias_rrw) ** 2
        qa = f * np.asarray(self.accel_bias_instability) ** 2 + np.asarray(self.accel_bias_rrw) ** 2
        return qg, qa


@dataclass
class FilterBlock:
    """Output of :meth:`NavFilter.process` for m epochs (SI units).

    nav (m,10) [lat rad, lon rad, alt m, vn, ve, vd m/s, qw, qx, qy, qz] after feedback;
    sigma (m,9) 1σ [n, e, d m, vn, ve, vd m/s, roll, pitch, heading rad]; bias (m,6)
    fused gyro (rad/s) then accelerometer (m/s²) bias estimates, body; bias_sigma (m,6);
    nis (m,6) normalised innovation squared per aid (columns :data:`AIDS`; NaN where that
    aid had no update this epoch; gated samples included); n_updates, n_rejects (6,)
    counts in this block; aid_status (m,) int bits (bit i: aid ``AIDS[i]`` rejected
    without a break for longer than ``reject_alarm_s``); n_resets (6,) widenings after a
    run of rejects in this block.
    """

    nav: np.ndarray
    sigma: np.ndarray
    bias: np.ndarray
    bias_sigma: np.ndarray
    nis: np.ndarray
    n_updates: np.ndarray
    n_rejects: np.ndarray
    aids: tuple[str, ...] = AIDS
    aid_status: np.ndarray | None = None
    n_resets: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.nav.shape[0])


@dataclass
class FilterState:
    """Snapshot of the filter (copies). nav (10,) as in :class:`FilterBlock`; est (25,)
    running estimates of the bias-type states (indices as :data:`STATE_NAMES`, entries
    0-8 zero); P (25,25) error covariance; t s."""

    t: float
    nav: np.ndarray
    est: np.ndarray
    P: np.ndarray

    @property
    def gyro_bias(self) -> np.ndarray:
        return self.est[IBG:IBG + 3]

    @property
    def accel_bias(self) -> np.ndarray:
        return self.est[IBA:IBA + 3]

    @property
    def baro_bias(self) -> float:
        return float(self.est[IBB])

    @property
    def hard_iron_t(self) -> np.ndarray:
        """Magnetometer hard iron, tesla, body."""
        return self.est[IHI:IHI + 3] * 1e-9

    @property
    def declination_error(self) -> float:
        return float(self.est[IDD])

    @property
    def wind(self) -> np.ndarray:
        return self.est[IW:IW + 2]

    @property
    def gnss_error(self) -> np.ndarray:
        return self.est[IGP:IGP + 3]


def att_sigma_to_phi_cov(q, sigma_rph) -> np.ndarray:
    """Covariance of φ (NED, rad²) from independent roll/pitch/heading 1σ (rad) at q_b→n."""
    w, x, y, z = (float(v) for v in q)
    th = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    ct, st, cp, sp = math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    a = np.array([[cp * ct, -sp, 0.0], [sp * ct, cp, 0.0], [-st, 0.0, 1.0]])
    return a @ np.diag(np.asarray(sigma_rph, dtype=float) ** 2) @ a.T


class NavFilter:
    """The aided navigation filter, stepped block by block by the chain.

    ``init``: :class:`redins.nav.chain.InitialState` (rad, m, m/s, q_b→n) at the first
    epoch; ``config``: :class:`EKFConfig`; ``att_sigma`` (3,) rad overrides
    ``config.init_att_sigma`` (roll, pitch, heading 1σ from the alignment).
    """

    def __init__(self, init, config: EKFConfig | None = None, *, att_sigma=None):
        self.cfg = cfg = config or EKFConfig()
        self.model = earth.model_id(cfg.earth)
        self.coning = bool(cfg.coning)
        self.x = initial_state(init.lat, init.lon, init.alt, np.asarray(init.vel, float),
                               np.asarray(init.q, float))
        self.prev = np.zeros(6)
        self.est = np.zeros(NX)
        self.acc = np.zeros(N_ACC)
        self.acc[A_TIME] = float(init.t)
        self.acc[A_LGV] = -np.inf
        self.acc[A_LVA] = np.nan
        self.acc[A_SC:A_SC + N_SC] = 1.0
        slots = {"gnss_pos": (S_GP, 3), "gnss_vel": (S_GV, 3), "baro": (S_BARO, 1), "mag": (S_MAG, 1),
                 "airspeed": (S_TAS, 1)}
        for a in cfg.adapt_noise:
            if a in slots:
                i0, n = slots[a]
                self.acc[A_SC + i0:A_SC + i0 + n] = cfg.adapt_prior
        self.acc[A_RJ0:A_RJ0 + N_AIDS] = np.nan
        self.cnt = np.zeros(N_CNT, dtype=np.int64)
        self.par = self._params()
        self.P = self._initial_covariance(cfg.init_att_sigma if att_sigma is None else att_sigma)
        self.sig = np.zeros(N_SIG)
        self._update_sig()
        self._bn = np.zeros(3)
        self._bn_pos: tuple[float, float, float, float] | None = None

    # ---- setup ------------------------------------------------------------------------

    def _params(self) -> np.ndarray:
        cfg = self.cfg
        from redins.core.chi2 import chi2

        p = np.zeros(N_PAR)
        p[K_TCOV] = 1.0 / cfg.cov_rate_hz
        p[K_ARW:K_ARW + 3] = cfg.gyro_arw
        p[K_VRW:K_VRW + 3] = cfg.accel_vrw
        qg, qa = cfg.bias_rw_psd()
        p[K_QBG:K_QBG + 3] = qg
        p[K_QBA:K_QBA + 3] = qa
        p[K_QBB] = cfg.baro_bias_rw**2
        p[K_QHI] = (cfg.hard_iron_rw * 1e9) ** 2
        p[K_QDD] = cfg.declination_rw**2
        p[K_DD_TAU] = cfg.declination_tau
        p[K_DD_SIG] = cfg.declination_sigma0
        p[K_QW] = cfg.wind_rw**2
        gm = np.asarray(cfg.gnss_pos_gm_sigma, float)
        p[K_GP_TAU] = cfg.gnss_pos_gm_tau if np.any(gm > 0) else 0.0
        p[K_GP_SIG:K_GP_SIG + 3] = gm if cfg.gnss_pos_gm_tau > 0 else 0.0
        p[K_GP_W:K_GP_W + 3] = cfg.gnss_pos_white
        p[K_GV_W:K_GV_W + 3] = cfg.gnss_vel_white
        p[K_GV_GM:K_GV_GM + 3] = cfg.gnss_vel_gm_sigma
        p[K_GV_TAU] = cfg.gnss_vel_gm_tau
        p[K_BARO] = cfg.baro_sigma
        p[K_MAG] = cfg.mag_sigma * 1e9
        p[K_MAGSC] = cfg.mag_unit * 1e9
        p[K_MAGINT] = cfg.mag_interval
        p[K_TAS] = cfg.airspeed_sigma
        p[K_TASMIN] = cfg.airspeed_min
        p[K_GATE3] = np.inf if cfg.gate_prob >= 1.0 else float(chi2.ppf(cfg.gate_prob, 3))
        p[K_GATE1] = np.inf if cfg.gate_prob >= 1.0 else float(chi2.ppf(cfg.gate_prob, 1))
        p[K_GATE2] = np.inf if cfg.gate_prob >= 1.0 else float(chi2.ppf(cfg.gate_prob, 2))
        p[K_MAXREJ] = cfg.max_rejects
        p[K_ADA] = cfg.adapt_weight
        p[K_ADFL] = cfg.adapt_floor
        p[K_REJT] = cfg.reject_alarm_s
        p[K_LVLINT] = cfg.level_interval
        p[K_LVLSIG] = cfg.level_sigma
        p[K_LVLDEV] = cfg.level_max_dev
        p[K_LVLRATE] = cfg.level_max_rate
        for i, a in enumerate(AIDS):
            p[K_USE + i] = 1.0 if a in cfg.aids else 0.0
            p[K_ADAPT + i] = 1.0 if a in cfg.adapt_noise else 0.0
        return p

    def _initial_covariance(self, att_sigma) -> np.ndarray:
        cfg = self.cfg
        P = np.zeros((NX, NX))
        P[IR:IR + 3, IR:IR + 3] = np.diag(np.asarray(cfg.init_pos_sigma, float) ** 2)
        P[IV:IV + 3, IV:IV + 3] = np.diag(np.asarray(cfg.init_vel_sigma, float) ** 2)
        P[IA:IA + 3, IA:IA + 3] = att_sigma_to_phi_cov(self.x[6:10], att_sigma)
        P[IBG:IBG + 3, IBG:IBG + 3] = np.diag(np.asarray(cfg.gyro_bias_sigma0, float) ** 2)
        P[IBA:IBA + 3, IBA:IBA + 3] = np.diag(np.asarray(cfg.accel_bias_sigma0, float) ** 2)
        P[IBB, IBB] = cfg.baro_bias_sigma0**2
        P[IHI:IHI + 3, IHI:IHI + 3] = np.eye(3) * (cfg.hard_iron_sigma0 * 1e9) ** 2
        P[IDD, IDD] = cfg.declination_sigma0**2
        P[IW:IW + 2, IW:IW + 2] = np.eye(2) * cfg.wind_sigma0**2
        P[IGP:IGP + 3, IGP:IGP + 3] = np.diag(self.par[K_GP_SIG:K_GP_SIG + 3] ** 2)
        return P

    def _update_sig(self) -> None:
        _sigmas(self.P, self.x, self.sig, np.empty((3, 3)))

    def _field(self) -> np.ndarray:
        """Reference field in NED, nT, at the current position (WMM, re-evaluated when the
        track moved more than ``wmm_spacing_m``)."""
        cfg = self.cfg
        if cfg.mag_field_ned is not None:
            return np.asarray(cfg.mag_field_ned, float) * 1e9
        lat, lon, alt = float(self.x[0]), float(self.x[1]), float(self.x[2])
        year = cfg.decimal_year + self.acc[A_TIME] / (365.25 * 86400.0)
        if self._bn_pos is not None:
            la0, lo0, al0, yr0 = self._bn_pos
            rm, rn = earth.radii(la0, self.model)
            d2 = ((lat - la0) * rm) ** 2 + ((lon - lo0) * rn * math.cos(la0)) ** 2 + (alt - al0) ** 2
            if d2 < cfg.wmm_spacing_m**2 and abs(year - yr0) < 0.01:
                return self._bn
        from redins.core.magfield import field_ned

        self._bn = np.asarray(field_ned(math.degrees(lat), math.degrees(lon), alt, year,
                                        allow_outside_lifespan=True), float) * 1e9
        self._bn_pos = (lat, lon, alt, year)
        return self._bn

    # ---- the block interface -------------------------------------------------------------

    def process(self, dt, dtheta, dv, aids: dict[str, np.ndarray] | None = None) -> FilterBlock:
        """Filter one block of m epochs.

        dt (m,) s; dtheta (m,3) rad and dv (m,3) m/s: fused body-frame (FRD) increments of
        each epoch, NOT bias-corrected (the filter subtracts its estimates). ``aids``:
        per-epoch arrays, NaN where there is no sample: ``baro_alt`` (m,) m ellipsoidal;
        ``mag`` (m,3) body FRD in units of ``config.mag_unit`` (µT by default);
        ``gnss_pos`` (m,3) lat rad, lon rad, alt m (ellipsoidal); ``gnss_vel`` (m,3) NED
        m/s; ``airspeed`` (m,) m/s true airspeed; ``gnss_acc`` (m,3) the receiver's 1σ
        per fix: horizontal and vertical position (m), speed (m/s) — where finite it is the
        R of that fix. Missing keys = no such aid.
        """
        aids = aids or {}
        dt = np.ascontiguousarray(dt, dtype=float).reshape(-1)
        m = dt.shape[0]
        dth = np.ascontiguousarray(dtheta, dtype=float).reshape(m, 3)
        dvv = np.ascontiguousarray(dv, dtype=float).reshape(m, 3)

        def col(name, width):
            a = aids.get(name)
            if a is None:
                return np.full((m, width), np.nan) if width > 1 else np.full(m, np.nan)
            a = np.ascontiguousarray(a, dtype=float)
            return a.reshape(m, width) if width > 1 else a.reshape(m)

        baro = col("baro_alt", 1)
        mag = col("mag", 3)
        gpos = col("gnss_pos", 3)
        gvel = col("gnss_vel", 3)
        tas = col("airspeed", 1)
        gacc = col("gnss_acc", 3)
        bn = np.zeros(3)
        if "mag" in self.cfg.aids:
            # always (cached, cheap): a magnetometer average pending from an earlier block
            # may be applied in a block that has no sample of its own
            bn = self._field()
        # C order whatever m: a (1, k) array is both C and F contiguous and numba would type
        # a one-epoch block (the real-time server's) differently from a longer one, compiling
        # the kernel a second time mid-stream
        nav = np.empty((m, NAV_LEN))
        sig = np.empty((m, 9))
        bias = np.empty((m, 6))
        bsig = np.empty((m, 6))
        nis = np.empty((m, N_AIDS))
        stat = np.empty(m, dtype=np.int64)
        c0 = self.cnt.copy()
        _run(self.x, self.prev, self.est, self.P, self.acc, self.cnt, self.sig, self.par, bn,
             self.model, self.coning, dt, dth, dvv, baro, mag, gpos, gvel, tas, gacc,
             nav, sig, bias, bsig, nis, stat)
        d = self.cnt - c0
        return FilterBlock(nav, sig, bias, bsig, nis, d[C_UPD:C_UPD + N_AIDS].copy(),
                           d[C_REJ:C_REJ + N_AIDS].copy(), aid_status=stat,
                           n_resets=d[C_RST:C_RST + N_AIDS].copy())

    # ---- fault management and solution separation ----------------------------------

    def shift_bias(self, gyro_delta, accel_delta, extra_var=0.0) -> None:
        """Shift the fused bias estimates when the fused output's bias changes (a sensor
        excluded or re-admitted): b̂ += delta (gyro rad/s, accel m/s², body), and add
        ``extra_var`` to their covariance: a scalar (× I6), (6,) diagonal or (6,6), units
        (rad/s)² for the first three, (m/s²)² for the last three."""
        self.est[IBG:IBG + 3] += np.asarray(gyro_delta, float).reshape(3)
        self.est[IBA:IBA + 3] += np.asarray(accel_delta, float).reshape(3)
        ev = np.asarray(extra_var, float)
        blk = self.P[IBG:IBA + 3, IBG:IBA + 3]
        if ev.ndim == 0:
            blk += np.eye(6) * float(ev)
        elif ev.shape == (6,):
            blk += np.diag(ev)
        elif ev.shape == (6, 6):
            blk += 0.5 * (ev + ev.T)
        else:
            raise ValueError(f"extra_var must be a scalar, (6,) or (6,6), got shape {ev.shape}")
        self.P[IBG:IBA + 3, IBG:IBA + 3] = blk
        self._update_sig()

    def set_imu_noise(self, gyro_arw=None, accel_vrw=None, gyro_bias_psd=None, accel_bias_psd=None) -> None:
        """Change the error figures of the fused output, e.g. after a sensor exclusion
        changed the noise factors: white-noise densities (rad/√s, m/s/√s) and bias
        random-walk PSDs ((rad/s)²/s, (m/s²)²/s; :meth:`EKFConfig.bias_rw_psd`), each (3,)
        body axes or a scalar; None keeps a figure."""
        for val, slot in ((gyro_arw, K_ARW), (accel_vrw, K_VRW), (gyro_bias_psd, K_QBG), (accel_bias_psd, K_QBA)):
            if val is not None:
                self.par[slot:slot + 3] = np.broadcast_to(np.asarray(val, float), (3,))

    def imu_noise(self) -> dict[str, np.ndarray]:
        """The fused output's error figures in force (see :meth:`set_imu_noise`)."""
        return {"gyro_arw": self.par[K_ARW:K_ARW + 3].copy(), "accel_vrw": self.par[K_VRW:K_VRW + 3].copy(),
                "gyro_bias_psd": self.par[K_QBG:K_QBG + 3].copy(),
                "accel_bias_psd": self.par[K_QBA:K_QBA + 3].copy()}

    def widen(self, att_var=None, gyro_bias_var=None, accel_bias_var=None) -> None:
        """Add (3,3) covariances (body axes) to the attitude error (rad²), the fused gyro
        bias (rad/s)² and the fused accelerometer bias (m/s²)²: what an unisolated fault
        may have put into the solution (docs/fusion-fdi.md §4.7)."""
        c_bn = np.empty((3, 3))
        q = self.x[6:10]
        quat_to_dcm_into(q[0], q[1], q[2], q[3], c_bn)  # body → NED: the attitude error is in NED
        for val, i0 in ((att_var, IA), (gyro_bias_var, IBG), (accel_bias_var, IBA)):
            if val is not None:
                v = np.asarray(val, float).reshape(3, 3)
                v = 0.5 * (v + v.T)
                if i0 == IA:
                    v = c_bn @ v @ c_bn.T
                self.P[i0:i0 + 3, i0:i0 + 3] += v
        self._update_sig()

    def state(self) -> FilterState:
        """Copy of the current navigation state, estimates and covariance."""
        return FilterState(float(self.acc[A_TIME]), self.x[:NAV_LEN].copy(), self.est.copy(),
                           self.P.copy())

    def covariance(self) -> np.ndarray:
        """Copy of the error covariance (25,25), order :data:`STATE_NAMES`."""
        return self.P.copy()

    def bias_estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(gyro bias (3,) rad/s, its 3×3 covariance, accel bias (3,) m/s², its 3×3
        covariance) of the fused output, body axes — for solution separation."""
        return (self.est[IBG:IBG + 3].copy(), self.P[IBG:IBG + 3, IBG:IBG + 3].copy(),
                self.est[IBA:IBA + 3].copy(), self.P[IBA:IBA + 3, IBA:IBA + 3].copy())

    @property
    def t(self) -> float:
        """Time of the last processed epoch, s."""
        return float(self.acc[A_TIME])

    @property
    def resets(self) -> dict[str, int]:
        """Totals since the start: aid → widenings after a run of rejects."""
        return {a: int(self.cnt[C_RST + i]) for i, a in enumerate(AIDS)}

    def noise_sigma(self) -> dict[str, np.ndarray]:
        """The white measurement noise 1σ in use per aid (current adapted value where
        adapted): gnss_pos (3,) m NED, gnss_vel (3,) m/s (white part; the correlated
        part's equivalent is added per sample), baro (1,) m, mag (1,) T per axis,
        airspeed (1,) m/s. Per-fix accuracies, where given, replace the GNSS figures."""
        p, sc = self.par, self.acc[A_SC:A_SC + N_SC]
        return {"gnss_pos": p[K_GP_W:K_GP_W + 3] * np.sqrt(sc[S_GP:S_GP + 3]),
                "gnss_vel": np.sqrt((p[K_GV_W:K_GV_W + 3] ** 2 + p[K_GV_GM:K_GV_GM + 3] ** 2
                                     * max(1.0, 2.0 * p[K_GV_TAU] / p[K_TCOV])) * sc[S_GV:S_GV + 3]),
                "baro": np.array([p[K_BARO] * math.sqrt(sc[S_BARO])]),
                "mag": np.array([p[K_MAG] * 1e-9 * math.sqrt(sc[S_MAG])]),
                "airspeed": np.array([p[K_TAS] * math.sqrt(sc[S_TAS])])}

    @property
    def counts(self) -> dict[str, tuple[int, int]]:
        """Totals since the start: aid → (updates, rejects)."""
        return {a: (int(self.cnt[C_UPD + i]), int(self.cnt[C_REJ + i])) for i, a in enumerate(AIDS)}
