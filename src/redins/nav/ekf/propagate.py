"""Propagation of the error covariance over one covariance interval (``docs/ekf.md``).

Phi-angle INS error model (Earth rate, transport rate, Coriolis, gravity gradient in the
vertical) with the specific force and the body-to-NED matrix integrated over the interval
T: A = F·T (the 15 navigation/IMU states), Φ = I + A + ½A², the other states a diagonal
transition (random walks 1, Gauss-Markov e^(−T/τ)); P ← Φ(P + Q/2)Φᵀ + Q/2.
"""

from __future__ import annotations

import math

from redins._jit import njit

from redins.core import earth
from redins.nav.ekf.layout import (
    A_C,
    A_FN,
    A_T,
    IA,
    IBA,
    IBB,
    IBG,
    IDD,
    IGP,
    IHI,
    IV,
    IW,
    K_ARW,
    K_DD_SIG,
    K_DD_TAU,
    K_GP_SIG,
    K_GP_TAU,
    K_QBA,
    K_QBB,
    K_QBG,
    K_QDD,
    K_QHI,
    K_QW,
    K_VRW,
    NCORE,
    NX,
)

N_KIN = 9  # kinematic states (δr, δv, φ): the only rows of A that are not zero


@njit(cache=True)
def _fill_a(A, x, acc, model, T):
    """A = F·T (NCORE × NCORE) of the navigation/IMU states at the state x (lat rad, alt m,
    v NED m/s), with the interval's ∫fⁿdt (acc[A_FN..], m/s) and ∫C dt (acc[A_C..], s)."""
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


@njit(cache=True)
def _fill_phi(A, Phi):
    """Φ = I + A + ½A² (rows N_KIN.. of A are zero: random-walk biases)."""
    for i in range(NCORE):
        for k in range(NCORE):
            Phi[i, k] = A[i, k]
        Phi[i, i] += 1.0
    for i in range(N_KIN):
        for k in range(NCORE):
            s = 0.0
            for l in range(N_KIN):
                s += A[i, l] * A[l, k]
            Phi[i, k] += 0.5 * s


@njit(cache=True)
def _diag_transition(est, par, T, dg):
    """Diagonal transition dg[NCORE:] of the aid states over T (s); the means of the
    Gauss-Markov states in est decay with them. Returns e^(−T/τ) of the GNSS error (1: none)."""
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
    return eg


@njit(cache=True)
def _phi_p_phit(P, Phi, M, dg):
    """P ← Φ P Φᵀ with Φ dense on the NCORE states (only its first N_KIN rows differ from
    I) and diagonal dg beyond. M (N_KIN, NX) workspace."""
    # the dot products held in registers: an inner loop along the rows of P, storing into
    # M at every k, measured slower
    for i in range(N_KIN):
        for j in range(NX):
            s = 0.0
            for k in range(NCORE):
                s += Phi[i, k] * P[k, j]
            M[i, j] = s
    for i in range(N_KIN):
        for j in range(i, N_KIN):
            s = 0.0
            for k in range(NCORE):
                s += M[i, k] * Phi[j, k]
            P[i, j] = s
            P[j, i] = s
        for j in range(N_KIN, NX):
            s = M[i, j] * (dg[j] if j >= NCORE else 1.0)
            P[i, j] = s
            P[j, i] = s
    for i in range(N_KIN, NX):
        di = dg[i] if i >= NCORE else 1.0
        for j in range(i, NX):
            dj = dg[j] if j >= NCORE else 1.0
            s = P[i, j] * di * dj
            P[i, j] = s
            P[j, i] = s


@njit(cache=True)
def _propagate(P, x, est, acc, par, model, A, Phi, M, dg):
    """Covariance over the accumulated interval T = acc[A_T] (s): P ← Φ(P + Q/2)Φᵀ + Q/2.

    x the strapdown state at the interval's end; est the bias-type estimates (Gauss-Markov
    means decay); A, Phi (NCORE,NCORE), M (N_KIN,NX), dg (NX,) workspaces. Called also by
    :mod:`redins.evaluation.covariance` along the truth."""
    T = acc[A_T]
    if T <= 0.0:
        return
    _fill_a(A, x, acc, model, T)
    _fill_phi(A, Phi)
    eg = _diag_transition(est, par, T, dg)
    # process noise: half before the transition, half after
    _add_q(P, acc, par, T, eg, 0.5)
    _phi_p_phit(P, Phi, M, dg)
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
