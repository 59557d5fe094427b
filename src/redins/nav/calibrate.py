"""Multi-position static calibration of a (skewed, redundant) block of single-axis sensors.

Accelerometers — from P ≥ 7 (recommended 12-24) static orientations that need not be
known. Position i gives the N readings (epoch means over its static window)

    z_ik = (1 + s_k)·a_kᵀ f_i + b_k + ε_ik,        |f_i| = g (local normal gravity)

with f_i the specific force of the resting block in the instrument frame (it points up,
f_i = −g·d_i, d_i the local down direction). Unknowns: per sensor the bias b_k, the scale
factor error s_k and the actual unit axis a_k (2 tilt components about the nominal axis);
per position the direction of f_i (2 angles): 4N + 2P, from N·P readings, solved jointly
by Gauss-Newton / Levenberg-Marquardt (``scipy.optimize.least_squares``, analytic
Jacobian), weights 1/σ_ik² (σ_ik: epoch scatter / √n of the window).

Gauge. Rotating every axis a_k and every f_i by one rotation leaves all readings
unchanged: the block's attitude relative to the instrument frame is unobservable (3
directions of the Jacobian's null space). It is fixed by defining the instrument frame as
the one in which the calibrated axis set has NO NET ROTATION from the nominal set:
Σ_k a⁰_k × δa_k = 0 (the least-squares/Procrustes rotation between nominal and
calibrated axes is the identity) — ``gauge="nominal"``, 3 linear constraints eliminated
exactly by a null-space parametrisation of the tilts. ``gauge="triad"`` instead keeps
sensor 1's axis nominal and sensor 2's axis in the plane of its nominal axis and axis 1
(a reference triad). The gyro axes are calibrated in the same frame.

Gyros — from the same static windows (bias; Earth rate) and from rotations of known
angle θ_j about the local vertical between two static windows (a rate table with a
vertical axis, or turns by hand on a level table, e.g. full 360° turns): over rotation j
(duration T_j, axis = the down direction d_j known in the instrument frame from the
accelerometer solution),

    ∫ z_k dt = (1 + s_k)·a_kᵀ (θ_j − Ω sinφ·T_j)·d_j + b_k·T_j          (θ_j about down)
    static:   z̄_ik = (1 + s_k)·a_kᵀ (−Ω sinφ)·d_i + b_k

linear in (b_k, m_k = (1 + s_k)·a_k); solved per sensor by weighted least squares. The
Earth rate's vertical component Ω sinφ is modelled; its horizontal component Ω cosφ
(direction unknown without the block's heading) is not: its effect enters the weights as a
systematic 1σ of Ω cosφ·√((1 − (a⁰·d)²)/2) per static window (× T_j per rotation).
With known headings (``headings_deg``) the full Earth rate is modelled in the static rows.

Observability. Before and after solving, the Jacobian (columns scaled to unit norm) is
analysed by SVD; a singular value below ``rank_tol`` × the largest (default 1e-7), or a
condition number above ``max_cond``, means a degenerate set of orientations: it is
refused with a message that names the parameters in the null space (e.g. "accel 3 scale
factor, accel 3 axis"). Fewer readings than unknowns are refused with the count.

Output: ``calibration_file`` → the ``[[gyro]]``/``[[accel]]`` TOML of
:mod:`redins.nav.preprocess` (``save_calibration``), whose correction
z_corr = (z − b)/(1 + s) with axis a is the inverse of the model above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from redins.core import earth
from redins.core.config import validate
from redins.core.errors import RedinsError
from redins.nav.fusion import ls_fuse
from redins.nav.preprocess import CalibrationFile
from redins.core import lazy

optimize = lazy.module("scipy.optimize")

__all__ = [
    "CalibrationError",
    "Segment",
    "AccelSolution",
    "GyroSolution",
    "CalibrationResult",
    "detect_segments",
    "window_stats",
    "solve_accels",
    "solve_gyros",
    "calibrate",
    "calibration_file",
]

OMEGA_E = 7.292115e-5


class CalibrationError(RedinsError):
    """A calibration data set that cannot resolve the parameters (degenerate orientations,
    too few positions) or a failed solution."""


@dataclass
class Segment:
    """Rows [i0, i1) of the log: a static window (``kind="static"``) or a rotation about
    the vertical between two static windows (``kind="rotation"``, ``angle`` rad about
    the down direction, ``before``/``after`` the static windows' indices)."""

    kind: str
    i0: int
    i1: int
    angle: float | None = None
    before: int | None = None
    after: int | None = None
    heading: float | None = None


def _tangent(u) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, float)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    return e1, e2


def _normalize(v):
    return v / np.linalg.norm(v)


# --------------------------------------------------------------------------------------
# segmentation of a log into static windows and rotations
# --------------------------------------------------------------------------------------

def _fuse(z, H):
    x, _ = ls_fuse(np.ascontiguousarray(z, dtype=float), np.ascontiguousarray(H, dtype=float))
    return x


def detect_segments(t, gyro, accel, h_gyro, h_accel, *, min_static_s: float = 5.0, still_rate: float = 0.01,
                    smooth_s: float = 0.5, trim_s: float = 0.5, rotation_deg: float | None = 360.0,
                    vertical_tol_deg: float = 3.0) -> list[Segment]:
    """Static windows (smoothed fused rate below ``still_rate`` rad/s for at least
    ``min_static_s`` s, trimmed by ``trim_s`` at both ends) and, between consecutive
    static windows whose gravity directions agree within ``vertical_tol_deg`` (a turn
    about the vertical), rotation segments whose angle is the fused gyro's rotation about
    the down direction rounded to a multiple of ``rotation_deg`` (the known turn angle; None:
    keep the measured angle — only for a rate table whose angle is independently known)."""
    t = np.asarray(t, float)
    dt = float(np.median(np.diff(t)))
    w = _fuse(gyro, h_gyro)
    f = _fuse(accel, h_accel)
    k = max(1, int(round(smooth_s / dt)))
    wn = np.linalg.norm(w, axis=1)
    wn = np.where(np.isfinite(wn), wn, np.inf)
    ker = np.ones(k) / k
    ws = np.convolve(wn, ker, mode="same")
    still = ws < still_rate
    segs: list[Segment] = []
    n = t.size
    i = 1
    trim = int(round(trim_s / dt))
    while i < n:
        if still[i]:
            j = i
            while j < n and still[j]:
                j += 1
            a, b = i + trim, j - trim
            if (b - a) * dt >= min_static_s:
                segs.append(Segment("static", a, b))
            i = j
        else:
            i += 1
    out: list[Segment] = []
    statics = [s for s in segs]
    for idx, s in enumerate(statics):
        out.append(s)
        if idx + 1 >= len(statics):
            break
        nxt = statics[idx + 1]
        fa = np.nanmean(f[s.i0:s.i1], axis=0)
        fb = np.nanmean(f[nxt.i0:nxt.i1], axis=0)
        ang = math.degrees(math.acos(np.clip(fa @ fb / (np.linalg.norm(fa) * np.linalg.norm(fb)), -1, 1)))
        if ang > vertical_tol_deg:
            continue  # a re-orientation, not a turn about the vertical
        d = -_normalize(fa + fb)
        rows = slice(s.i1, nxt.i0)
        dts = np.diff(t)[s.i1 - 1:nxt.i0 - 1]
        th = float(np.nansum((w[rows] @ d) * dts))
        if rotation_deg:
            step = math.radians(rotation_deg)
            mult = round(th / step)
            if mult == 0:
                continue
            th = mult * step
        out.append(Segment("rotation", s.i1, nxt.i0, angle=th, before=len([x for x in out if x.kind == "static"]) - 1,
                           after=len([x for x in out if x.kind == "static"])))
    return out


def window_stats(z, rows: slice):
    """Mean, σ of the mean (scatter/√n) and sample scatter of each column over the rows."""
    x = np.asarray(z[rows], float)
    n = np.sum(np.isfinite(x), axis=0)
    m = np.nanmean(x, axis=0)
    sd = np.nanstd(x, axis=0, ddof=1)
    return m, sd / np.sqrt(np.maximum(n, 1)), sd


# --------------------------------------------------------------------------------------
# observability
# --------------------------------------------------------------------------------------

def _null_directions(J, rank_tol: float, max_cond: float, targets=None):
    """Right singular vectors of the parameter directions the data cannot resolve:
    (near-)null directions of J with its columns scaled to unit norm (rank/conditioning),
    and — with ``targets`` (the a-priori size of each parameter) — directions whose
    posterior 1σ exceeds the target (singular value of J·diag(targets) below 1).
    Returns (vectors (k, n), rank, condition)."""
    Jn = np.asarray(J, float)
    cn = np.linalg.norm(Jn, axis=0)
    cn[cn == 0] = 1.0
    _, sv, vt = np.linalg.svd(Jn / cn, full_matrices=False)
    rel = sv / sv[0]
    bad = (rel < rank_tol) | (sv[0] / np.maximum(sv, 1e-300) > max_cond)
    vecs = [vt[i] / cn / np.linalg.norm(vt[i] / cn) for i in np.flatnonzero(bad)]
    if targets is not None:
        tg = np.asarray(targets, float)
        _, sv2, vt2 = np.linalg.svd(Jn * tg[None, :], full_matrices=False)
        for i in np.flatnonzero(sv2 < 1.0):
            v = vt2[i] * tg
            vecs.append(v / np.linalg.norm(v))
    rank = int(np.sum(~bad))
    return np.array(vecs), rank, float(sv[0] / sv[-1])


def _rank_check(J, names, what: str, rank_tol: float, max_cond: float, targets=None, agg_fn=None,
                advice: str = ""):
    """Refuse a Jacobian with unresolved parameter directions; name the parameters in them."""
    Jn = np.asarray(J, float)
    if Jn.shape[0] < Jn.shape[1]:
        raise CalibrationError(f"{what}: {Jn.shape[0]} readings for {Jn.shape[1]} unknowns — too few static "
                               f"orientations; add positions (recommended 12-24)")
    vecs, rank, cond = _null_directions(Jn, rank_tol, max_cond, targets)
    if vecs.size == 0:
        return cond
    agg: dict[str, float] = {}
    for v in vecs:
        contrib = agg_fn(v) if agg_fn is not None else {names[j]: v[j] ** 2 for j in range(v.size)}
        for k, w in contrib.items():
            agg[k] = agg.get(k, 0.0) + w
    top = sorted(agg.items(), key=lambda kv: -kv[1])
    named = [k for k, w in top if w > 0.05 * top[0][1]][:12]
    kind = "degenerate" if rank < Jn.shape[1] else "insufficient"
    raise CalibrationError(
        f"{what}: {kind} set of orientations (Jacobian rank {rank} of {Jn.shape[1]}, condition {cond:.3g}"
        f"{'' if rank < Jn.shape[1] else '; some parameters would be known worse than their a-priori size'}): "
        f"it cannot resolve {', '.join(named)}. {advice}")


# --------------------------------------------------------------------------------------
# accelerometers
# --------------------------------------------------------------------------------------

@dataclass
class AccelSolution:
    """Calibrated accelerometers (instrument frame of the gauge): bias (N,) m/s², scale
    (N,) dimensionless s, axes (N,3) unit; their 1σ (bias m/s², scale, axis rad = the
    tilt's total 1σ); f (P,3) the specific force of each position; residuals (P,N) m/s²;
    chi2_dof; cov: covariance of [b, s, tilt(2N, in each axis's tangent basis)] ; cond."""

    bias: np.ndarray
    scale: np.ndarray
    axes: np.ndarray
    sigma_bias: np.ndarray
    sigma_scale: np.ndarray
    sigma_axis: np.ndarray
    f: np.ndarray
    residuals: np.ndarray
    chi2_dof: float
    cond: float
    gauge: str
    tangent: np.ndarray = field(repr=False, default=None)


def _gauge_basis(H0, E, gauge):
    """Matrix Z (2N × (2N−3)) whose columns span the tilts allowed by the gauge."""
    N = H0.shape[0]
    if gauge == "nominal":
        # Σ_k a0_k × (E_k δ_k) = 0: three linear constraints on δ (2N)
        C = np.zeros((3, 2 * N))
        for k in range(N):
            for j in range(2):
                C[:, 2 * k + j] = np.cross(H0[k], E[k][:, j])
    elif gauge == "triad":
        # δ_1 = 0; δ_2 has no component out of the plane (a0_1, a0_2)
        C = np.zeros((3, 2 * N))
        C[0, 0] = 1.0
        C[1, 1] = 1.0
        nrm = _normalize(np.cross(H0[0], H0[1]))
        C[2, 2:4] = [nrm @ E[1][:, 0], nrm @ E[1][:, 1]]
    else:
        raise CalibrationError(f"unknown gauge '{gauge}' (use 'nominal' or 'triad')")
    _, sv, vt = np.linalg.svd(C)
    return vt[3:].T  # null space


def solve_accels(zbar, sigma, h_nominal, g_local: float, *, gauge: str = "nominal", rank_tol: float = 1e-7,
                 max_cond: float = 1e7, max_iter: int = 50) -> AccelSolution:
    """Joint NLS of biases, scale factors, axes and position directions (module docstring).
    zbar, sigma (P, N) m/s²; h_nominal (N, 3); g_local m/s²."""

    Z = np.asarray(zbar, float)
    S = np.asarray(sigma, float)
    H0 = np.asarray(h_nominal, float)
    H0 = H0 / np.linalg.norm(H0, axis=1)[:, None]
    P, N = Z.shape
    if P < 6:
        raise CalibrationError(f"accelerometers: {P} static orientations; at least 6 are needed "
                               f"(recommended 12-24)")
    if not np.all(np.isfinite(Z)) or not np.all(S > 0):
        raise CalibrationError("accelerometers: a static window has no valid reading of some sensor")
    E = [np.column_stack(_tangent(H0[k])) for k in range(N)]
    Zg = _gauge_basis(H0, E, gauge)
    nphi = Zg.shape[1]
    # initial position directions from the nominal LS solution
    U0 = np.array([_normalize(np.linalg.lstsq(H0, Z[i], rcond=None)[0]) for i in range(P)])
    F = [np.column_stack(_tangent(U0[i])) for i in range(P)]
    nx = 2 * N + nphi + 2 * P

    def unpack(x):
        b = x[:N]
        s = x[N:2 * N]
        d = (Zg @ x[2 * N:2 * N + nphi]).reshape(N, 2)
        p = x[2 * N + nphi:].reshape(P, 2)
        return b, s, d, p

    def geom(x):
        b, s, d, p = unpack(x)
        va = H0 + np.einsum("kij,kj->ki", np.array(E), d)
        na = np.linalg.norm(va, axis=1)
        A = va / na[:, None]
        vf = U0 + np.einsum("kij,kj->ki", np.array(F), p)
        nf = np.linalg.norm(vf, axis=1)
        Uf = vf / nf[:, None]
        return b, s, A, na, Uf, nf

    def resid(x):
        b, s, A, _, Uf, _ = geom(x)
        pred = (1.0 + s)[None, :] * (g_local * Uf @ A.T) + b[None, :]
        return ((pred - Z) / S).ravel()

    def jac(x):
        b, s, A, na, Uf, nf = geom(x)
        J = np.zeros((P * N, nx))
        Fv = g_local * Uf  # (P,3)
        for i in range(P):
            dU = g_local * (np.eye(3) - np.outer(Uf[i], Uf[i])) / nf[i] @ F[i]  # (3,2)
            for k in range(N):
                r = i * N + k
                w = 1.0 / S[i, k]
                J[r, k] = w
                J[r, N + k] = w * (A[k] @ Fv[i])
                dA = (np.eye(3) - np.outer(A[k], A[k])) / na[k] @ E[k]  # (3,2)
                g_d = (1.0 + s[k]) * (Fv[i] @ dA) * w  # (2,) wrt δ_k
                J[r, 2 * N:2 * N + nphi] += g_d @ Zg[2 * k:2 * k + 2, :]
                J[r, 2 * N + nphi + 2 * i:2 * N + nphi + 2 * i + 2] = w * (1.0 + s[k]) * (A[k] @ dU)
        return J

    names = ([f"accel {k + 1} bias" for k in range(N)] + [f"accel {k + 1} scale factor" for k in range(N)]
             + [f"tilt mode {j + 1}" for j in range(nphi)] + [f"position {i + 1} direction" for i in range(P)
                                                                for _ in range(2)])

    advice = ("Add static orientations that point the sensitive axes in different directions relative to "
              "gravity (tumble the block over all its faces; recommended 12-24)")
    # a-priori sizes: bias 0.1 m/s² (10 mg), scale factor 1 %, tilts and directions 0.01 rad
    targets = np.concatenate([np.full(N, 0.1), np.full(N, 0.01), np.full(nphi, 0.01), np.full(2 * P, 0.01)])

    def agg(v):
        out = {}
        for k in range(N):
            out[f"accel {k + 1} bias"] = v[k] ** 2
            out[f"accel {k + 1} scale factor"] = v[N + k] ** 2
        dd = Zg @ v[2 * N:2 * N + nphi]
        for k in range(N):
            out[f"accel {k + 1} axis"] = float(dd[2 * k:2 * k + 2] @ dd[2 * k:2 * k + 2])
        for i in range(P):
            q = v[2 * N + nphi + 2 * i:2 * N + nphi + 2 * i + 2]
            out[f"position {i + 1} gravity direction"] = float(q @ q)
        return out

    def check(x, what):
        return _rank_check(jac(x), names, what, rank_tol, max_cond, targets, agg, advice)

    x0 = np.zeros(nx)
    if P * N < nx:
        raise CalibrationError(f"accelerometers: {P} orientations × {N} sensors = {P * N} readings for {nx} unknowns "
                               f"(4·N − 3 + 2·P); at least {math.ceil((4 * N - 3) / (N - 2)) if N > 2 else '∞'} "
                               f"orientations are needed (recommended 12-24)")
    check(x0, "accelerometers")
    sol = optimize.least_squares(resid, x0, jac=jac, method="lm", max_nfev=max_iter * nx, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    if not sol.success and sol.status <= 0:
        raise CalibrationError(f"accelerometers: the least-squares solution did not converge ({sol.message})")
    cond = check(sol.x, "accelerometers")
    J = jac(sol.x)
    cov_x = np.linalg.inv(J.T @ J)
    r = resid(sol.x)
    dof = max(1, r.size - nx)
    # the window means' σ (scatter/√n) ignores the correlation of filtered epoch noise: scale
    # the covariance by the a-posteriori variance factor when it exceeds 1
    cov_x *= max(1.0, float(r @ r / dof))
    b, s, A, na, Uf, nf = geom(sol.x)
    # covariance of the per-sensor tilts δ (2N) = Zg cov_φ Zgᵀ
    cphi = cov_x[2 * N:2 * N + nphi, 2 * N:2 * N + nphi]
    cdel = Zg @ cphi @ Zg.T
    sig_axis = np.sqrt(np.array([np.trace(cdel[2 * k:2 * k + 2, 2 * k:2 * k + 2]) for k in range(N)]))
    res = (r * S.ravel()).reshape(P, N)
    return AccelSolution(b, s, A, np.sqrt(np.diag(cov_x)[:N]), np.sqrt(np.diag(cov_x)[N:2 * N]), sig_axis,
                         g_local * Uf, res, float(r @ r / dof), cond, gauge, tangent=np.array(E))


# --------------------------------------------------------------------------------------
# gyros
# --------------------------------------------------------------------------------------

@dataclass
class GyroSolution:
    """Calibrated gyros: bias (N,) rad/s, scale (N,), axes (N,3) and their 1σ; residuals
    of the static rows (P,N) rad/s and of the rotation rows (J,N) rad; chi2_dof."""

    bias: np.ndarray
    scale: np.ndarray
    axes: np.ndarray
    sigma_bias: np.ndarray
    sigma_scale: np.ndarray
    sigma_axis: np.ndarray
    residual_static: np.ndarray
    residual_rotation: np.ndarray
    chi2_dof: float
    cond: float
    white: np.ndarray


def solve_gyros(static_mean, static_sigma, d_static, rot_int, rot_sigma, rot_T, rot_angle, d_rot, h_nominal,
                lat: float, *, headings=None, groups=None, phases=None, rank_tol: float = 1e-7,
                max_cond: float = 1e7, white=None) -> GyroSolution:
    """Per-sensor weighted LS of (b_k, m_k = (1+s_k)a_k) from static means (P,N) rad/s
    and rotation integrals (J,N) rad (module docstring). d_static (P,3), d_rot (J,3): down
    directions (instrument frame); rot_T (J,) s; rot_angle (J,) rad about down; lat rad;
    headings (P,) rad or None; white (N,) rad/√s (reported). Without headings the
    horizontal Earth rate is a systematic error of the static rows, correlated between
    windows of one orientation: ``groups`` (P,) labels windows linked by turns about the
    vertical, ``phases`` (P,) their heading offsets (rad); the covariance of the systematic
    between windows i, j of one group is s_i·s_j·cos(phase_i − phase_j), s = Ωcosφ·|a_h|/√2
    (generalised least squares); windows of different groups are independent."""
    Zs = np.asarray(static_mean, float)
    Ss = np.asarray(static_sigma, float)
    Ds = np.asarray(d_static, float)
    Zr = np.asarray(rot_int, float).reshape(-1, Zs.shape[1])
    Sr = np.asarray(rot_sigma, float).reshape(-1, Zs.shape[1])
    Tr = np.asarray(rot_T, float).reshape(-1)
    Th = np.asarray(rot_angle, float).reshape(-1)
    Dr = np.asarray(d_rot, float).reshape(-1, 3)
    H0 = np.asarray(h_nominal, float)
    H0 = H0 / np.linalg.norm(H0, axis=1)[:, None]
    P, N = Zs.shape
    Jn = Zr.shape[0]
    if Jn < 3:
        raise CalibrationError(f"gyros: {Jn} rotation(s) about the vertical; at least 3, about vertical directions "
                               f"that span the instrument frame, are needed for the scale factors and axes")
    wv, wh = OMEGA_E * math.sin(lat), OMEGA_E * math.cos(lat)
    bias, scale, axes, sb, ss, sa, rs, rr = ([] for _ in range(8))
    chi, conds = 0.0, []
    grp = np.arange(P) if groups is None else np.asarray(groups)
    ph = np.zeros(P) if phases is None else np.asarray(phases, float)
    for k in range(N):
        rows, rhs, var_w, s_sys = [], [], [], []
        for i in range(P):
            d = Ds[i]
            if headings is not None:
                # full Earth rate: NED (Ωcosφ, 0, −Ωsinφ) in the instrument frame via down d and heading
                e_n, _ = _north_east(d, headings[i])
                we = wh * e_n - wv * d
                ssy = 0.0
            else:
                we = -wv * d
                ssy = wh * math.sqrt(max(0.0, 1.0 - (H0[k] @ d) ** 2) / 2.0)
            rows.append(np.concatenate(([1.0], we)))
            rhs.append(Zs[i, k])
            var_w.append(Ss[i, k] ** 2)
            s_sys.append(ssy)
        for j in range(Jn):
            d = Dr[j]
            rows.append(np.concatenate(([Tr[j]], (Th[j] - wv * Tr[j]) * d)))
            rhs.append(Zr[j, k])
            ssy = wh * Tr[j] * math.sqrt(max(0.0, 1.0 - (H0[k] @ d) ** 2) / 2.0)
            var_w.append(Sr[j, k] ** 2 + ssy**2)
        A = np.array(rows)
        y = np.array(rhs)
        C = np.diag(var_w)
        ss_ = np.array(s_sys)
        same = grp[:, None] == grp[None, :]
        C[:P, :P] += np.where(same, np.outer(ss_, ss_) * np.cos(ph[:, None] - ph[None, :]), 0.0)
        L = np.linalg.cholesky(C)
        Aw = np.linalg.solve(L, A)
        yw = np.linalg.solve(L, y)
        names = [f"gyro {k + 1} bias", f"gyro {k + 1} scale factor / axis x", f"gyro {k + 1} scale factor / axis y",
                 f"gyro {k + 1} scale factor / axis z"]
        # a-priori sizes: bias 0.01 rad/s, scaled axis m = (1 + s)·a: 0.01 per component
        conds.append(_rank_check(Aw, names, "gyros", rank_tol, max_cond, np.array([0.01, 0.01, 0.01, 0.01]),
                                 advice="Add turns about the vertical with the block resting on different "
                                 "faces, so that the rotation axes span the instrument frame"))
        cov = np.linalg.inv(Aw.T @ Aw)
        x = cov @ (Aw.T @ yw)
        res = y - A @ x
        chi += float(np.sum(np.linalg.solve(L, res) ** 2))
        m = x[1:]
        nm = np.linalg.norm(m)
        a = m / nm
        # s = |m| − 1: σ_s² = aᵀ C_m a; axis tilt σ² = trace((I − aaᵀ) C_m (I − aaᵀ)) / |m|²
        Cm = cov[1:, 1:]
        Pp = np.eye(3) - np.outer(a, a)
        bias.append(x[0])
        scale.append(nm - 1.0)
        axes.append(a)
        sb.append(math.sqrt(cov[0, 0]))
        ss.append(math.sqrt(a @ Cm @ a))
        sa.append(math.sqrt(np.trace(Pp @ Cm @ Pp)) / nm)
        rs.append(res[:P])
        rr.append(res[P:])
    dof = max(1, N * (P + Jn) - 4 * N)
    return GyroSolution(np.array(bias), np.array(scale), np.array(axes), np.array(sb), np.array(ss), np.array(sa),
                        np.array(rs).T, np.array(rr).T, chi / dof, float(max(conds)),
                        np.asarray(white, float) if white is not None else np.full(N, np.nan))


def _north_east(d, heading):
    """North and east unit vectors in the instrument frame for a block whose down
    direction is d and whose heading (of the instrument x axis projected on the horizontal
    plane, from north, clockwise) is ``heading``."""
    x = np.array([1.0, 0.0, 0.0])
    xh = x - (x @ d) * d
    if np.linalg.norm(xh) < 1e-6:
        x = np.array([0.0, 1.0, 0.0])
        xh = x - (x @ d) * d
    xh = _normalize(xh)
    yh = np.cross(d, xh)  # completes a right-handed (x_h, y_h, down) frame
    # x_h points at azimuth `heading`: north = cosψ x_h − sinψ y_h, east = sinψ x_h + cosψ y_h
    c, s = math.cos(heading), math.sin(heading)
    return c * xh - s * yh, s * xh + c * yh


# --------------------------------------------------------------------------------------
# the whole calibration of a log
# --------------------------------------------------------------------------------------

@dataclass
class CalibrationResult:
    accel: AccelSolution
    gyro: GyroSolution | None
    segments: list[Segment]
    g_local: float
    lat: float
    notes: list[str] = field(default_factory=list)

    def report(self) -> str:
        a = self.accel
        G0 = 9.80665
        lines = [f"accelerometers: {a.residuals.shape[0]} static orientations, gauge '{a.gauge}', local gravity "
                 f"{self.g_local:.5f} m/s², residual rms {1e6 * np.sqrt(np.mean(a.residuals**2)) / G0:.1f} µg, "
                 f"χ²/dof {a.chi2_dof:.2f}, condition {a.cond:.3g}"]
        for k in range(a.bias.size):
            lines.append(f"  accel {k + 1}: bias {a.bias[k] / G0 * 1e3:+.4f} ± {a.sigma_bias[k] / G0 * 1e3:.4f} mg, "
                         f"scale {a.scale[k] * 1e6:+.0f} ± {a.sigma_scale[k] * 1e6:.0f} ppm, axis "
                         f"[{a.axes[k, 0]:+.5f}, {a.axes[k, 1]:+.5f}, {a.axes[k, 2]:+.5f}] ± "
                         f"{math.degrees(a.sigma_axis[k]):.4f}°")
        g = self.gyro
        if g is not None:
            lines.append(f"gyros: {g.residual_static.shape[0]} static windows, {g.residual_rotation.shape[0]} turns about "
                         f"the vertical, χ²/dof {g.chi2_dof:.2f}, condition {g.cond:.3g}")
            for k in range(g.bias.size):
                lines.append(f"  gyro {k + 1}: bias {math.degrees(g.bias[k]) * 3600:+.2f} ± "
                             f"{math.degrees(g.sigma_bias[k]) * 3600:.2f} °/h, scale {g.scale[k] * 1e6:+.0f} ± "
                             f"{g.sigma_scale[k] * 1e6:.0f} ppm, axis [{g.axes[k, 0]:+.5f}, {g.axes[k, 1]:+.5f}, "
                             f"{g.axes[k, 2]:+.5f}] ± {math.degrees(g.sigma_axis[k]):.4f}°")
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def calibrate(t, gyro, accel, h_gyro, h_accel, *, lat: float, alt: float = 0.0, g_local: float | None = None,
              segments: list[Segment] | None = None, rotation_deg: float | None = 360.0, gauge: str = "nominal",
              headings_deg=None, min_static_s: float = 5.0, still_rate: float = 0.01,
              calibrate_gyros: bool = True) -> CalibrationResult:
    """Calibrate the accelerometers (and, when the log holds turns about the vertical, the
    gyros) of a log: t (m,) s, gyro (m, Ng) rad/s, accel (m, Na) m/s², nominal axes;
    lat rad, alt m (local normal gravity, Earth rate); ``segments`` as from
    :func:`detect_segments` (detected when None)."""
    notes: list[str] = []
    t = np.asarray(t, float)
    gyro = np.asarray(gyro, float)
    accel = np.asarray(accel, float)
    if segments is None:
        segments = detect_segments(t, gyro, accel, h_gyro, h_accel, min_static_s=min_static_s,
                                   still_rate=still_rate, rotation_deg=rotation_deg)
    statics = [s for s in segments if s.kind == "static"]
    rots = [s for s in segments if s.kind == "rotation"]
    g = float(g_local) if g_local is not None else float(earth.gravity(lat, alt))
    if g_local is None:
        notes.append(f"local gravity from the WGS84 normal gravity at {math.degrees(lat):.4f}°, {alt:.0f} m")
    zs = [window_stats(accel, slice(s.i0, s.i1)) for s in statics]
    if len(zs) == 0:
        raise CalibrationError("no static window found (the block must rest ≥ "
                               f"{min_static_s} s in each orientation)")
    acc = solve_accels(np.array([z[0] for z in zs]), np.array([z[1] for z in zs]), h_accel, g, gauge=gauge)
    gsol = None
    if calibrate_gyros and rots:
        dt = np.diff(t)
        gw = [window_stats(gyro, slice(s.i0, s.i1)) for s in statics]
        dtm = float(np.median(dt))
        white = np.median(np.array([w[2] for w in gw]), axis=0) * math.sqrt(dtm)  # rad/√s
        d_static = -acc.f / np.linalg.norm(acc.f, axis=1)[:, None]
        ints, sig, Ts, ths, drot = [], [], [], [], []
        for r in rots:
            rows = slice(r.i0, r.i1)
            dts = dt[r.i0 - 1:r.i1 - 1]
            ints.append(np.nansum(gyro[rows] * dts[:, None], axis=0))
            T = float(np.sum(dts))
            Ts.append(T)
            sig.append(white * math.sqrt(T))
            ths.append(r.angle)
            d = d_static[r.before] + d_static[r.after]
            drot.append(_normalize(d))
        heads = None if headings_deg is None else np.radians(np.asarray(headings_deg, float))
        groups, phases = _orientation_groups(len(statics), rots)
        gsol = solve_gyros(np.array([w[0] for w in gw]), np.array([w[1] for w in gw]), d_static, np.array(ints),
                           np.array(sig), np.array(Ts), np.array(ths), np.array(drot), h_gyro, lat, headings=heads,
                           groups=groups, phases=phases, white=white)
        if heads is None:
            notes.append("gyros: the horizontal Earth rate (heading unknown) is not modelled; it is in the 1σ")
    elif calibrate_gyros:
        notes.append("gyros: no turn about the vertical between static windows: gyros not calibrated")
    return CalibrationResult(acc, gsol, segments, g, lat, notes)


def _orientation_groups(n_static: int, rots: list[Segment]):
    """Static windows linked by turns about the vertical share an orientation up to the
    heading change: (group label (P,), heading offset in the group (P,) rad)."""
    grp = np.arange(n_static)
    ph = np.zeros(n_static)
    for r in sorted(rots, key=lambda r: r.before):
        if r.before is None or r.after is None:
            continue
        grp[r.after] = grp[r.before]
        ph[r.after] = ph[r.before] + r.angle
    return grp, ph


def calibration_file(result: CalibrationResult, meta: dict | None = None, temp_ref_c: float = 25.0):
    """The :class:`redins.nav.preprocess.CalibrationFile` of a result (validated)."""
    d: dict = {"version": 1, "meta": dict(meta or {}), "gyro": [], "accel": []}
    a = result.accel
    for k in range(a.bias.size):
        d["accel"].append({"index": k + 1, "bias": float(a.bias[k]), "scale_factor": float(a.scale[k]),
                           "axis": [float(x) for x in a.axes[k]], "temp_ref_c": temp_ref_c})
    if result.gyro is not None:
        g = result.gyro
        for k in range(g.bias.size):
            d["gyro"].append({"index": k + 1, "bias": float(g.bias[k]), "scale_factor": float(g.scale[k]),
                              "axis": [float(x) for x in g.axes[k]], "temp_ref_c": temp_ref_c})
    d["meta"].setdefault("method", "redins calibrate: multi-position static (gravity magnitude) + turns about the "
                                   f"vertical; gauge '{a.gauge}'")
    d["meta"]["accel_sigma_bias"] = [float(x) for x in a.sigma_bias]
    d["meta"]["accel_sigma_scale"] = [float(x) for x in a.sigma_scale]
    d["meta"]["accel_sigma_axis_rad"] = [float(x) for x in a.sigma_axis]
    if result.gyro is not None:
        d["meta"]["gyro_sigma_bias"] = [float(x) for x in result.gyro.sigma_bias]
        d["meta"]["gyro_sigma_scale"] = [float(x) for x in result.gyro.sigma_scale]
        d["meta"]["gyro_sigma_axis_rad"] = [float(x) for x in result.gyro.sigma_axis]
    return validate(CalibrationFile, d, "<calibration result>")
