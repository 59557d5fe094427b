"""Block 1 fusion of N single-axis readings into a 3-axis vector (instrument frame).

Three estimators of the 3-axis angular rate (rad/s) or specific force (m/s²) ``x`` in the
instrument frame OXYZ from the readings ``z = H x + b + ε`` of N single-axis sensors with
unit axes ``H`` (N, 3), per epoch (units of ``z``, the epoch rate):

* :func:`ls_fuse` — least squares x = (HᵀH)⁻¹Hᵀz (paper eqs. 6-7), or WLS with fixed
  inverse-variance weights. A NaN reading (no sample, or a sensor excluded by fault
  management) is removed from that epoch's solution: the normal equations of the
  remaining sensors are solved in place, so any subset that still spans 3-D works.
* :func:`wls_fuse` — WLS with per-epoch variances, e.g. the online noise estimates of
  :class:`OnlineNoise` (per-sensor variance estimated from the parity residuals with an
  exponentially weighted estimator).
* :class:`KalmanFusion` — the paper's Kalman "complexing" of the N sensors: states the
  3-axis rate (random walk or first-order Gauss-Markov, process noise from the expected
  dynamics) and the N sensor biases (random walk or Gauss-Markov); measurement
  ``z = H x + b + ε``. Only the parity-space part ``V b`` of the biases is observable
  from the sensors alone (``docs/fusion-fdi.md``).

All hot loops are numba kernels over plain arrays.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from redins._jit import njit
from pydantic import BaseModel, ConfigDict, Field

from redins.core.errors import LogFormatError
from redins.geometry.axes import parity_matrix

__all__ = ["ls_fuse", "wls_fuse", "wls_fuse_static", "OnlineNoise", "KalmanConfig", "KalmanFusion"]

# a subset whose normal matrix has det/trace³ below this is treated as rank-deficient
_MIN_CONDITION = 1e-9


@njit(cache=True)
def _ls_kernel(z, h, w, pinv_full, min_sensors, x, used):
    m, n = z.shape
    use = np.empty(n, dtype=np.bool_)
    ninv = np.empty((3, 3))
    for i in range(m):
        cnt = 0
        for k in range(n):
            if not np.isnan(z[i, k]):
                cnt += 1
        used[i] = cnt
        if cnt == n:
            for a in range(3):
                s = 0.0
                for k in range(n):
                    s += pinv_full[a, k] * z[i, k]
                x[i, a] = s
            continue
        if cnt < min_sensors:
            x[i, 0] = x[i, 1] = x[i, 2] = np.nan
            continue
        # normal equations of the sensors present in this epoch
        for k in range(n):
            use[k] = not np.isnan(z[i, k])
        normal_solve(z[i], h, w, use, x[i], ninv)


def ls_fuse(z: np.ndarray, h: np.ndarray, weights: np.ndarray | None = None,
            min_sensors: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Fuse readings z (m,N) of sensors with axes h (N,3) → (x (m,3), n_used (m,)).

    ``weights`` (N,) inverse variances for WLS (None: equal). Epochs with fewer than
    ``min_sensors`` finite readings, or whose remaining axes do not span 3-D, get NaN.
    Units: those of z (rad/s for gyros, m/s² for accelerometers), instrument frame.

    Parameters
    ----------
    z : ndarray, shape (m, N)
        Sensor readings, u (rad/s or m/s²); NaN = no reading.
    h : ndarray, shape (N, 3)
        Sensor axes, instrument frame (unit vectors).
    weights : ndarray, shape (N,), optional
        Inverse variances for WLS (None: equal weights).
    min_sensors : int, optional
        Fewest finite readings an epoch needs.

    Returns
    -------
    x : ndarray, shape (m, 3)
        The fused 3-axis rate or specific force, instrument frame, u (NaN where not solvable).
    n_used : ndarray, shape (m,)
        Readings used per epoch.
    """
    z = np.ascontiguousarray(z, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    m, n = z.shape
    if h.shape != (n, 3):
        raise LogFormatError(f"readings have {n} sensors but the geometry has {h.shape[0]} axes")
    w = np.ones(n) if weights is None else np.ascontiguousarray(weights, dtype=float)
    hw = h * w[:, None]
    pinv_full = np.linalg.solve(h.T @ hw, hw.T)
    x = np.empty((m, 3))
    used = np.empty(m, dtype=np.int64)
    _ls_kernel(z, h, w, pinv_full, min_sensors, x, used)
    return x, used


# --------------------------------------------------------------------------------------
# shared small kernels (also used by nav/fdi.py)
# --------------------------------------------------------------------------------------

@njit(cache=True)
def normal_solve(z, h, w, use, x, ninv):
    """Weighted LS of one epoch over the sensors with ``use[k]``: x = (HᵀWH)⁻¹HᵀWz.

    z (N,), h (N,3), w (N,) weights (1/variance), use (N,) bool. Writes x (3,) and the
    3×3 inverse normal matrix ninv = (HᵀWH)⁻¹ (the covariance of x when w = 1/var).
    Returns False (x = NaN) when the used axes do not span 3-D."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    b0 = b1 = b2 = 0.0
    for k in range(z.shape[0]):
        if not use[k]:
            continue
        zk = z[k]
        hx, hy, hz, wk = h[k, 0], h[k, 1], h[k, 2], w[k]
        a00 += wk * hx * hx
        a01 += wk * hx * hy
        a02 += wk * hx * hz
        a11 += wk * hy * hy
        a12 += wk * hy * hz
        a22 += wk * hz * hz
        b0 += wk * hx * zk
        b1 += wk * hy * zk
        b2 += wk * hz * zk
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    tr = a00 + a11 + a22
    if not (det > _MIN_CONDITION * tr * tr * tr):
        x[0] = x[1] = x[2] = np.nan
        return False
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    inv = 1.0 / det
    ninv[0, 0] = c00 * inv
    ninv[0, 1] = ninv[1, 0] = c01 * inv
    ninv[0, 2] = ninv[2, 0] = c02 * inv
    ninv[1, 1] = c11 * inv
    ninv[1, 2] = ninv[2, 1] = c12 * inv
    ninv[2, 2] = c22 * inv
    x[0] = ninv[0, 0] * b0 + ninv[0, 1] * b1 + ninv[0, 2] * b2
    x[1] = ninv[1, 0] * b0 + ninv[1, 1] * b1 + ninv[1, 2] * b2
    x[2] = ninv[2, 0] * b0 + ninv[2, 1] * b1 + ninv[2, 2] * b2
    return True


def parity_embedded(h: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Parity matrix of the active sensors embedded in N columns: shape (q, N) with
    q = n_active − 3, ``V[:, ~active] = 0``, ``V H = 0``, ``V Vᵀ = I`` (from the SVD, as
    ``geometry.parity_matrix``). q = 0 gives a (0, N) array."""
    h = np.asarray(h, dtype=float)
    act = np.asarray(active, dtype=bool)
    idx = np.flatnonzero(act)
    q = max(idx.size - 3, 0)
    V = np.zeros((q, h.shape[0]))
    if q > 0:
        V[:, idx] = parity_matrix(h[idx])
    return V


# --------------------------------------------------------------------------------------
# WLS with per-epoch variances
# --------------------------------------------------------------------------------------

@njit(cache=True)
def _wls_kernel(z, h, var, min_sensors, x, used):
    m, n = z.shape
    per_epoch = var.shape[0] > 1
    w = np.empty(n)
    use = np.empty(n, dtype=np.bool_)
    ninv = np.empty((3, 3))
    xi = np.empty(3)
    zi = np.empty(n)
    for i in range(m):
        r = i if per_epoch else 0
        cnt = 0
        for k in range(n):
            zk = z[i, k]
            v = var[r, k]
            ok = (not np.isnan(zk)) and v > 0.0 and np.isfinite(v)
            use[k] = ok
            if ok:
                cnt += 1
                w[k] = 1.0 / v
                zi[k] = zk
            else:
                w[k] = 0.0
                zi[k] = 0.0
        used[i] = cnt
        if cnt < min_sensors or not normal_solve(zi, h, w, use, xi, ninv):
            x[i, 0] = x[i, 1] = x[i, 2] = np.nan
            continue
        x[i, 0] = xi[0]
        x[i, 1] = xi[1]
        x[i, 2] = xi[2]


@njit(cache=True, nogil=True)  # nogil: called by both threads of fdi.Block1
def _wls_static_kernel(z, excl, h, w, ok_w, min_sensors, x, used):
    """``_wls_kernel`` for fixed weights w = 1/var (ok_w: var usable) with the sensors whose
    bit is set in ``excl[i]`` removed, as if they were NaN — without a masked copy of z.

    Bit-identical to ``_wls_kernel`` on the masked readings: the same sums in the same
    order; the normal matrix, its determinant test and inverse depend only on the set of
    sensors used, so they are computed once per set (cached while the set repeats)."""
    m, n = z.shape
    whx = np.empty(n)
    why = np.empty(n)
    whz = np.empty(n)
    for k in range(n):
        whx[k] = w[k] * h[k, 0]
        why[k] = w[k] * h[k, 1]
        whz[k] = w[k] * h[k, 2]
    use = np.empty(n, dtype=np.bool_)
    zi = np.zeros(n)
    ninv = np.empty((3, 3))
    xi = np.empty(3)
    last = np.int64(-1)
    last_ok = False
    n00 = n01 = n02 = n11 = n12 = n22 = 0.0
    for i in range(m):
        e = excl[i]
        cnt = 0
        bits = np.int64(0)
        for k in range(n):
            ok = ok_w[k] and ((e >> k) & 1) == 0 and not np.isnan(z[i, k])
            use[k] = ok
            if ok:
                cnt += 1
                bits |= np.int64(1) << k
        used[i] = cnt
        if cnt < min_sensors:
            x[i, 0] = x[i, 1] = x[i, 2] = np.nan
            continue
        if bits != last:
            for k in range(n):
                zi[k] = 0.0
            last_ok = normal_solve(zi, h, w, use, xi, ninv)
            last = bits
            n00, n01, n02 = ninv[0, 0], ninv[0, 1], ninv[0, 2]
            n11, n12, n22 = ninv[1, 1], ninv[1, 2], ninv[2, 2]
        if not last_ok:
            x[i, 0] = x[i, 1] = x[i, 2] = np.nan
            continue
        b0 = b1 = b2 = 0.0
        for k in range(n):
            if not use[k]:
                continue
            zk = z[i, k]
            b0 += whx[k] * zk
            b1 += why[k] * zk
            b2 += whz[k] * zk
        x[i, 0] = n00 * b0 + n01 * b1 + n02 * b2
        x[i, 1] = n01 * b0 + n11 * b1 + n12 * b2
        x[i, 2] = n02 * b0 + n12 * b1 + n22 * b2


_STATIC_W: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
"""wls_fuse_static: weights and usable flags per variance vector (its bytes)"""


def wls_fuse_static(z: np.ndarray, h: np.ndarray, var: np.ndarray, excluded: np.ndarray | None = None,
                    min_sensors: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """``wls_fuse(z, h, var)`` for fixed (N,) variances, with the sensors excluded per epoch
    given as a bit mask ``excluded`` (m,) (bit k = sensor k, e.g. ``FdiBlock.excluded``)
    instead of NaN in a masked copy of z. Same result, bit for bit.

    Parameters
    ----------
    z : ndarray, shape (m, N)
        Sensor readings, u.
    h : ndarray, shape (N, 3)
        Sensor axes, instrument frame.
    var : ndarray, shape (N,)
        Noise variances, u².
    excluded : ndarray, shape (m,), optional
        Bit masks of the readings excluded per epoch (bit k = sensor k).
    min_sensors : int, optional
        Fewest usable readings an epoch needs.

    Returns
    -------
    x : ndarray, shape (m, 3)
        The fused vector, instrument frame, u.
    n_used : ndarray, shape (m,)
        Readings used per epoch.
    """
    z = np.ascontiguousarray(z, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    m, n = z.shape
    if h.shape != (n, 3):
        raise LogFormatError(f"readings have {n} sensors but the geometry has {h.shape[0]} axes")
    v = np.asarray(var, dtype=float).reshape(-1)
    if v.shape != (n,):
        raise ValueError(f"var must be ({n},), got {np.shape(var)}")
    key = v.tobytes()
    cached = _STATIC_W.get(key)
    if cached is None:
        ok_w = (v > 0.0) & np.isfinite(v)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(ok_w, 1.0 / np.where(ok_w, v, 1.0), 0.0)
        # the weights of a fixed variance vector, derived once (only read by the kernel)
        if len(_STATIC_W) >= 64:
            _STATIC_W.clear()
        cached = _STATIC_W[key] = (w, ok_w)
    w, ok_w = cached
    ex = np.zeros(m, np.int64) if excluded is None else np.ascontiguousarray(excluded, dtype=np.int64)
    if ex.shape != (m,):
        raise ValueError(f"excluded must be ({m},), got {ex.shape}")
    x = np.empty((m, 3))
    used = np.empty(m, dtype=np.int64)
    _wls_static_kernel(z, ex, h, w, ok_w, int(min_sensors), x, used)
    return x, used


def wls_fuse(z: np.ndarray, h: np.ndarray, var: np.ndarray | None = None, *,
             noise: "OnlineNoise | None" = None, min_sensors: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Weighted LS with per-sensor, optionally per-epoch, noise variances.

    z (m,N) readings (NaN = no reading / excluded), h (N,3) axes (instrument frame).
    ``var``: (N,) or (m,N) noise variances (unit of z squared) — x̂ = (HᵀWH)⁻¹HᵀWz with
    W = diag(1/var) per epoch, the BLUE for independent noise. Or ``noise``: an
    :class:`OnlineNoise` estimator; it is updated with the block and epoch i is weighted
    with the estimate available *before* epoch i (so a reading never weights itself).
    A non-positive or non-finite variance removes that sensor from the epoch.
    Returns (x (m,3), n_used (m,)); epochs with fewer than ``min_sensors`` usable
    readings, or whose axes do not span 3-D, get NaN.

    Parameters
    ----------
    z : ndarray, shape (m, N)
        Sensor readings, u (NaN = no reading / excluded).
    h : ndarray, shape (N, 3)
        Sensor axes, instrument frame.
    var : ndarray, shape (N,) or (m, N), optional
        Noise variances, u².
    noise : OnlineNoise, optional
        Online variance estimator (instead of ``var``), updated with the block.
    min_sensors : int, optional
        Fewest usable readings an epoch needs.

    Returns
    -------
    x : ndarray, shape (m, 3)
        The fused vector, instrument frame, u.
    n_used : ndarray, shape (m,)
        Readings used per epoch.
    """
    z = np.ascontiguousarray(z, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    if z.ndim != 2:
        raise LogFormatError(f"readings must be (m, N), got shape {z.shape}")
    m, n = z.shape
    if h.shape != (n, 3):
        raise LogFormatError(f"readings have {n} sensors but the geometry has {h.shape[0]} axes")
    if (var is None) == (noise is None):
        raise ValueError("give exactly one of var (variances) or noise (an OnlineNoise)")
    if noise is not None:
        v = noise.update(z)
    else:
        v = np.asarray(var, dtype=float)
        if v.ndim == 1:
            v = v.reshape(1, -1)
        if v.shape not in ((1, n), (m, n)):
            raise ValueError(f"var must be ({n},) or ({m}, {n}), got {np.shape(var)}")
    v = np.ascontiguousarray(v)
    x = np.empty((m, 3))
    used = np.empty(m, dtype=np.int64)
    _wls_kernel(z, h, v, int(min_sensors), x, used)
    return x, used


# --------------------------------------------------------------------------------------
# online per-sensor noise estimation from the parity residuals
# --------------------------------------------------------------------------------------

@njit(cache=True, nogil=True)  # nogil: called by both threads of fdi.Block1
def _noise_kernel(z, excl, V, act, pm, S, G, c, d0, floor, lam, corr, d_cur, out):
    """EW estimate of the parity covariance and its inversion into sensor variances.

    Per epoch i: out[i] = d_cur (the estimate before the epoch); if every active reading
    is finite and not excluded (bit k of excl[i]: treated as NaN): p = V z, δ = p − p̄, p̄ += λ δ, S = (1 − λ) S + λ·corr·δδᵀ, then
    d = d0 ∘ max(G·vech(S) + c, floor) for the active sensors."""
    m, n = z.shape
    q = V.shape[0]
    p = np.empty(q)
    dl = np.empty(q)
    ns = q * (q + 1) // 2
    sv = np.empty(ns)
    r2 = math.sqrt(2.0)
    for i in range(m):
        for k in range(n):
            out[i, k] = d_cur[k]
        if q == 0:
            continue
        ok = True
        e = excl[i]
        for k in range(n):
            if act[k] and (np.isnan(z[i, k]) or ((e >> k) & 1) != 0):
                ok = False
                break
        if not ok:
            continue
        for a in range(q):
            s = 0.0
            for k in range(n):
                if act[k]:
                    s += V[a, k] * z[i, k]
            p[a] = s
            dl[a] = s - pm[a]
            pm[a] += lam * dl[a]
        for a in range(q):
            for b in range(q):
                S[a, b] = (1.0 - lam) * S[a, b] + lam * corr * dl[a] * dl[b]
        j = 0
        for a in range(q):
            for b in range(a, q):
                sv[j] = S[a, b] if a == b else r2 * S[a, b]
                j += 1
        for k in range(n):
            if not act[k]:
                continue
            u = c[k]
            for j in range(ns):
                u += G[k, j] * sv[j]
            if u < floor:
                u = floor
            d_cur[k] = d0[k] * u


class OnlineNoise:
    """Per-sensor noise variance estimated online from the parity residuals.

    Model: z = H x + b + ε, ε ~ N(0, D), D = diag(d_k) (unit of z squared, at the epoch
    rate). The parity vector p = V z (V: orthonormal basis of the left null space of the
    active axes, ``parity_embedded``) does not depend on x, and
    E[(p − E p)(p − E p)ᵀ] = V D Vᵀ = Σ_k d_k v_k v_kᵀ (v_k = V[:, k]). Equivalently the
    LS residual r = (I − H H⁺) z = Vᵀp has covariance (I − HH⁺) D (I − HH⁺).

    Estimator (docs/fusion-fdi.md):

    1. exponentially weighted mean and covariance of p with forgetting factor
       λ = dt/τ: δ = p − p̄ (p̄ before the update), p̄ ← p̄ + λδ,
       S ← (1 − λ) S + λ·(2 − λ)/2·δδᵀ. The factor (2 − λ)/2 removes the bias of centring
       on the running mean (E[δδᵀ] = V D Vᵀ · 2/(2 − λ)); centring removes the sensors'
       (slowly varying) biases, whose parity V b would otherwise count as noise.
    2. the variances solve the linear system vech(S) = A d, A[:, k] = vech(v_k v_kᵀ), as a
       ridge regression on the ratios u_k = d_k/d0_k to the prior d0:
       u = argmin |A diag(d0) u − vech(S)|² + μ |u − 1|², μ = mu_rel·tr(A'ᵀA')/N, then
       d_k = d0_k·max(u_k, floor). The solution is a fixed linear map of S, precomputed.

    Identifiability: the q = N − 3 dimensional parity space carries q(q+1)/2 second
    moments, so the N variances are all identifiable only if q(q+1)/2 ≥ N, i.e. N ≥ 6
    (and A has full column rank; ``identifiable``). For N = 4 only Σ|v_k|²d_k is seen,
    for N = 5 three combinations; the ridge term keeps the unseen combinations at the
    prior (the minimum-change solution). Initial state: p̄ = 0, S = V diag(d0) Vᵀ.

    Args:
        h: (N, 3) axes. var0: (N,) prior variances at the epoch rate (> 0).
        dt: epoch length, s. tau: time constant of the EW estimator, s (λ = dt/τ).
        floor: lower bound of the ratio d/d0. mu_rel: relative ridge weight.
        active: (N,) bool, sensors in use (default all).

    Parameters
    ----------
    h : ndarray, shape (N, 3)
        Sensor axes, instrument frame.
    var0 : ndarray, shape (N,)
        Prior variances at the epoch rate, u² (> 0).
    dt : float
        Epoch length, s.
    tau : float, optional
        Time constant of the exponentially weighted estimator, s (λ = dt/τ).
    floor : float, optional
        Lower bound of the ratio d/d0.
    mu_rel : float, optional
        Relative ridge weight.
    active : ndarray of bool, shape (N,), optional
        Sensors in use (default all).
    """

    def __init__(self, h, var0, dt: float, tau: float = 10.0, floor: float = 0.01,
                 mu_rel: float = 1e-3, active=None):
        self.h = np.array(h, dtype=float)
        n = self.h.shape[0]
        self.var0 = np.array(var0, dtype=float).reshape(-1)  # own copy
        if self.var0.shape != (n,) or not np.all(np.isfinite(self.var0)) or np.any(self.var0 <= 0):
            raise ValueError(f"var0 must be {n} positive finite variances")
        if not (dt > 0 and tau > 0):
            raise ValueError("dt and tau must be positive")
        self.dt = float(dt)
        self.tau = float(tau)
        self.lam = min(1.0, self.dt / self.tau)
        self.floor = float(floor)
        self.mu_rel = float(mu_rel)
        self.d = self.var0.copy()
        act = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool).copy()
        self.active = act
        self.V = parity_embedded(self.h, act)
        q = self.V.shape[0]
        self.pm = np.zeros(q)
        self.S = (self.V * self.var0[None, :]) @ self.V.T
        self._design()

    # ------------------------------------------------------------------
    def _design(self) -> None:
        V, n = self.V, self.h.shape[0]
        q = V.shape[0]
        ns = q * (q + 1) // 2
        idx = np.flatnonzero(self.active)
        A = np.zeros((ns, n))
        j = 0
        for a in range(q):
            for b in range(a, q):
                f = 1.0 if a == b else math.sqrt(2.0)
                A[j] = f * V[a] * V[b]
                j += 1
        Ap = A[:, idx] * self.var0[idx][None, :]
        G = np.zeros((n, ns))
        c = np.zeros(n)
        self.identifiable = False
        if ns > 0 and idx.size:
            AtA = Ap.T @ Ap
            mu = self.mu_rel * max(np.trace(AtA), 1e-300) / idx.size
            M = np.linalg.inv(AtA + mu * np.eye(idx.size))
            G[idx] = M @ Ap.T
            c[idx] = mu * M @ np.ones(idx.size)
            sv = np.linalg.svd(Ap, compute_uv=False)
            self.identifiable = bool(Ap.shape[0] >= idx.size and sv.size == idx.size
                                     and sv[-1] > 1e-8 * sv[0])
        self.G = np.ascontiguousarray(G)
        self.c = np.ascontiguousarray(c)

    def reconfigure(self, active) -> None:
        """Change the set of sensors in use, carrying the estimate over: with the old
        parity p and the new one p' = V'(Vᵀp)_{S'} exactly (z_S = H_S x̂ + V_Sᵀ p), so
        p̄' = T p̄, S' = T S Tᵀ with T = V'·Vᵀ restricted to the kept sensors.

        Parameters
        ----------
        active : ndarray of bool, shape (N,)
            The sensors in use from now on.
        """
        act = np.asarray(active, dtype=bool).copy()
        Vn = parity_embedded(self.h, act)
        T = Vn @ self.V.T if self.V.shape[0] and Vn.shape[0] else np.zeros((Vn.shape[0], self.V.shape[0]))
        self.pm = T @ self.pm
        self.S = T @ self.S @ T.T
        self.V = Vn
        self.active = act
        self._design()
        self.d[~act] = self.var0[~act]
        self._solve()

    def _solve(self) -> None:
        """d from the current S (the kernel's last step, in numpy)."""
        q = self.V.shape[0]
        if q == 0:
            self.d[self.active] = self.var0[self.active]
            return
        iu = np.triu_indices(q)
        sv = self.S[iu] * np.where(iu[0] == iu[1], 1.0, math.sqrt(2.0))
        u = np.maximum(self.G @ sv + self.c, self.floor)
        self.d[self.active] = (self.var0 * u)[self.active]

    def update(self, z, excluded=None) -> np.ndarray:
        """Feed a block of readings z (m, N); returns (m, N) the variance estimates in
        force *before* each epoch. Epochs where an active reading is NaN are skipped
        (the parity of a different subset is not the one estimated). ``excluded``:
        optional (m,) bit masks (bit k = sensor k) of readings to treat as NaN.

        Parameters
        ----------
        z : ndarray, shape (m, N)
            Readings, u.
        excluded : ndarray, shape (m,), optional
            Bit masks of readings to treat as NaN (bit k = sensor k).

        Returns
        -------
        ndarray, shape (m, N)
            The variance estimates (u²) in force before each epoch.
        """
        z = np.ascontiguousarray(z, dtype=float)
        if z.ndim != 2 or z.shape[1] != self.h.shape[0]:
            raise ValueError(f"z must be (m, {self.h.shape[0]})")
        m = z.shape[0]
        ex = np.zeros(m, np.int64) if excluded is None else np.ascontiguousarray(excluded, dtype=np.int64)
        if ex.shape != (m,):
            raise ValueError(f"excluded must be ({m},), got {ex.shape}")
        out = np.empty_like(z)
        _noise_kernel(z, ex, np.ascontiguousarray(self.V), self.active, self.pm, self.S, self.G, self.c,
                      self.var0, self.floor, self.lam, (2.0 - self.lam) / 2.0, self.d, out)
        return out

    @property
    def variances(self) -> np.ndarray:
        """Current estimate d (N,), unit of z squared."""
        return self.d.copy()

    @property
    def ratio(self) -> np.ndarray:
        """d / var0 (N,): 1 for a sensor at its nominal noise."""
        return self.d / self.var0


# --------------------------------------------------------------------------------------
# Kalman "complexing" of the N sensors
# --------------------------------------------------------------------------------------

class KalmanConfig(BaseModel):
    """Models of the Block-1 Kalman filter (SI: u = rad/s for gyros, m/s² for
    accelerometers; PSDs in u²/s).

    Rate (or specific force) x, per axis:
    * ``random_walk``: ẋ = w, E[w w] = ``rate_psd``·δ(t): the variance grows by
      rate_psd·dt per epoch. From the expected dynamics: an angular acceleration (or jerk
      for accelerometers) of rms α over epochs of dt gives rate_psd ≈ α²·dt.
    * ``gauss_markov``: ẋ = −x/τ + w with τ = ``rate_tau`` and steady 1σ ``rate_sigma``.
      Mean-reverting: over long constant turns it pulls part of the rate into the bias
      states' unobservable part — use with care (docs/fusion-fdi.md).

    Bias b_k of each sensor: ``random_walk`` with ``bias_psd`` or ``gauss_markov`` with
    ``bias_tau``, ``bias_sigma``; initial 1σ ``bias_sigma0``. Initial rate 1σ
    ``rate_sigma0`` (large = flat prior).

    Attributes
    ----------
    rate_model, bias_model : str
        ``"random_walk"`` or ``"gauss_markov"``.
    rate_psd, bias_psd : float
        Random-walk PSDs, u²/s.
    rate_tau, bias_tau : float
        Gauss-Markov correlation times, s.
    rate_sigma, bias_sigma : float
        Gauss-Markov steady 1σ, u.
    rate_sigma0, bias_sigma0 : float
        Initial 1σ, u.
    """

    model_config = ConfigDict(extra="forbid", defer_build=True)  # validator built on first use (start-up)
    rate_model: Literal["random_walk", "gauss_markov"] = "random_walk"
    rate_psd: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    rate_tau: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    rate_sigma: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    rate_sigma0: float = Field(10.0, gt=0.0, allow_inf_nan=False)
    bias_model: Literal["random_walk", "gauss_markov"] = "random_walk"
    bias_psd: float = Field(0.0, ge=0.0, allow_inf_nan=False)
    bias_tau: float = Field(1000.0, gt=0.0, allow_inf_nan=False)
    bias_sigma: float = Field(1e-3, ge=0.0, allow_inf_nan=False)
    bias_sigma0: float = Field(1e-3, ge=0.0, allow_inf_nan=False)

    @staticmethod
    def rate_psd_for(accel_rms: float, dt: float) -> float:
        """rate_psd (u²/s) of a random-walk rate model for dynamics of rms rate of change
        ``accel_rms`` (u/s) at epochs of ``dt`` s: the per-epoch change α·dt as RW step.

        Parameters
        ----------
        accel_rms : float
            Rms rate of change of the rate (or specific force), u/s.
        dt : float
            Epoch length, s.

        Returns
        -------
        float
            rate_psd, u²/s.
        """
        return float(accel_rms) ** 2 * float(dt)


@njit(cache=True)
def _kf_kernel(z, dt, h, R, tau, qc, xs, P, out_x, out_sig, out_b):
    """Kalman filter over m epochs. States xs = [x (3), b (N)], covariance P.

    Prediction per state a: RW (tau = inf): φ = 1, q = qc·dt; GM: φ = exp(−dt/τ),
    q = qc·(1 − φ²) (qc = steady variance). Update: sequential scalar updates with the
    finite readings z_k = h_k·x + b_k + ε_k, Var ε_k = R[k] (R (1,N) or (m,N))."""
    m, n = z.shape
    ns = 3 + n
    ph = np.empty(ns)
    qd = np.empty(ns)
    pht = np.empty(ns)
    rr = R.shape[0] > 1
    dd = dt.shape[0] > 1
    for i in range(m):
        d = dt[i] if dd else dt[0]
        for a in range(ns):
            if np.isinf(tau[a]):
                ph[a] = 1.0
                qd[a] = qc[a] * d
            else:
                f = math.exp(-d / tau[a])
                ph[a] = f
                qd[a] = qc[a] * (1.0 - f * f)
        for a in range(ns):
            xs[a] *= ph[a]
            for b in range(ns):
                P[a, b] *= ph[a] * ph[b]
            P[a, a] += qd[a]
        for k in range(n):
            zk = z[i, k]
            if np.isnan(zk):
                continue
            rk = R[i if rr else 0, k]
            h0, h1, h2 = h[k, 0], h[k, 1], h[k, 2]
            pred = h0 * xs[0] + h1 * xs[1] + h2 * xs[2] + xs[3 + k]
            for a in range(ns):
                pht[a] = P[a, 0] * h0 + P[a, 1] * h1 + P[a, 2] * h2 + P[a, 3 + k]
            s = h0 * pht[0] + h1 * pht[1] + h2 * pht[2] + pht[3 + k] + rk
            if not (s > 0.0):
                continue
            inn = (zk - pred) / s
            for a in range(ns):
                xs[a] += pht[a] * inn
            for a in range(ns):
                fa = pht[a] / s
                for b in range(a, ns):
                    v = P[a, b] - fa * pht[b]
                    P[a, b] = v
                    P[b, a] = v
        for a in range(3):
            out_x[i, a] = xs[a]
            out_sig[i, a] = math.sqrt(P[a, a]) if P[a, a] > 0.0 else 0.0
        for k in range(n):
            out_b[i, k] = xs[3 + k]


class KalmanFusion:
    """Kalman "complexing" of N single-axis sensors (paper Fig. 3, Block 1 step 3).

    States: the 3-axis rate (or specific force) x in the instrument frame and the N sensor
    biases b; measurement z = H x + b + ε, ε ~ N(0, diag(r)). Models: ``KalmanConfig``.
    NaN readings (missing, excluded) are skipped; their bias states only propagate.

    Observability (docs/fusion-fdi.md): z = H(x + H⁺b) + Vᵀ(V b), so from the sensors
    alone only the parity part V b of the biases is observable; the range part H⁺b is
    indistinguishable from x and stays at its prior (its share of the estimate follows
    the ratio of the process noises, negligible when the rate model is loose). With a
    loose rate model the rate noise equals the LS/WLS noise; with a tight one (slow
    dynamics) the filter averages over time and is better.

    Args:
        h: (N, 3) axes. r: (N,) measurement noise variances at the epoch rate (u²).
        config: KalmanConfig. x0: initial rate (3,), default 0. b0: initial biases (N,).

    Parameters
    ----------
    h : ndarray, shape (N, 3)
        Sensor axes, instrument frame.
    r : ndarray, shape (N,)
        Measurement noise variances at the epoch rate, u².
    config : KalmanConfig, optional
        Process models (default ``KalmanConfig()``).
    x0 : ndarray, shape (3,), optional
        Initial rate, u (default 0).
    b0 : ndarray, shape (N,), optional
        Initial biases, u (default 0).
    """

    def __init__(self, h, r, config: KalmanConfig | None = None, x0=None, b0=None):
        self.h = np.array(h, dtype=float)  # own copy
        n = self.h.shape[0]
        if self.h.ndim != 2 or self.h.shape[1] != 3:
            raise ValueError(f"h must be (N, 3), got {self.h.shape}")
        self.r = np.array(r, dtype=float).reshape(-1)  # own copy
        if self.r.shape != (n,) or np.any(~(self.r > 0)):
            raise ValueError(f"r must be {n} positive variances")
        self.cfg = config or KalmanConfig()
        c = self.cfg
        ns = 3 + n
        self.tau = np.full(ns, np.inf)
        self.qc = np.empty(ns)
        if c.rate_model == "random_walk":
            self.qc[:3] = c.rate_psd
        else:
            self.tau[:3] = c.rate_tau
            self.qc[:3] = c.rate_sigma ** 2
        if c.bias_model == "random_walk":
            self.qc[3:] = c.bias_psd
        else:
            self.tau[3:] = c.bias_tau
            self.qc[3:] = c.bias_sigma ** 2
        self.xs = np.zeros(ns)
        if x0 is not None:
            self.xs[:3] = np.asarray(x0, dtype=float)
        if b0 is not None:
            self.xs[3:] = np.asarray(b0, dtype=float)
        self.P = np.diag(np.concatenate([np.full(3, c.rate_sigma0 ** 2), np.full(n, c.bias_sigma0 ** 2)]))

    def step_block(self, z, dt, r=None) -> tuple[np.ndarray, np.ndarray]:
        """Filter a block of epochs. z (m, N) readings (NaN skipped), dt scalar or (m,)
        epoch lengths (s); r: optional (N,) or (m, N) noise variances overriding the
        configured ones (e.g. the online estimates). Returns (x (m, 3), σ_x (m, 3)):
        the filtered rate and the 1σ of its covariance diagonal. The bias estimates of
        every epoch are in ``last_bias`` (m, N).

        Parameters
        ----------
        z : ndarray, shape (m, N)
            Readings, u (NaN skipped).
        dt : float or ndarray, shape (m,)
            Epoch lengths, s.
        r : ndarray, shape (N,) or (m, N), optional
            Noise variances overriding the configured ones, u².

        Returns
        -------
        x : ndarray, shape (m, 3)
            The filtered rate (or specific force), instrument frame, u.
        sigma : ndarray, shape (m, 3)
            1σ of its covariance diagonal, u.
        """
        z = np.ascontiguousarray(z, dtype=float)
        m, n = z.shape
        if n != self.h.shape[0]:
            raise LogFormatError(f"readings have {n} sensors but the geometry has {self.h.shape[0]} axes")
        dta = np.ascontiguousarray(np.atleast_1d(np.asarray(dt, dtype=float)))
        if dta.shape[0] not in (1, m):
            raise ValueError(f"dt must be a scalar or ({m},)")
        R = self.r.reshape(1, -1) if r is None else np.asarray(r, dtype=float)
        if R.ndim == 1:
            R = R.reshape(1, -1)
        R = np.ascontiguousarray(R)
        out_x = np.empty((m, 3))
        out_s = np.empty((m, 3))
        out_b = np.empty((m, n))
        _kf_kernel(z, dta, self.h, R, self.tau, self.qc, self.xs, self.P, out_x, out_s, out_b)
        self.last_bias = out_b
        return out_x, out_s

    @property
    def bias(self) -> np.ndarray:
        """Current bias estimates b̂ (N,), u. Only VᵀV b̂ is informed by the data."""
        return self.xs[3:].copy()

    @property
    def rate(self) -> np.ndarray:
        return self.xs[:3].copy()

    def observable_bias(self, active=None) -> np.ndarray:
        """Parity-space part of the bias estimates, VᵀV b̂ (N,) — the observable part (the
        sensor-space projection onto the left null space of the active axes).

        Parameters
        ----------
        active : ndarray of bool, shape (N,), optional
            Sensors whose axes span the range space (default all).

        Returns
        -------
        ndarray, shape (N,)
            VᵀV b̂, u.
        """
        act = np.ones(self.h.shape[0], bool) if active is None else np.asarray(active, bool)
        V = parity_embedded(self.h, act)
        return V.T @ (V @ self.bias)
