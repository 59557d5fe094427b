"""Strapdown navigation in geographic (NED) coordinates on increments.

The paper's model (section 6) is the continuous quaternion kinematics
2Λ̇ = Λ∘Ω − Ω_g∘Λ + Λ(1 − ‖Λ‖²), N_g = Λ∘N∘Λ̄, gravity removal and lat/lon rates from
the velocity. Here it is discretised as a proper strapdown algorithm on the angle
increments Δθ_k = ∫ω_ib^b dt and velocity increments Δv_k = ∫f^b dt of each epoch
(t_{k−1}, t_k]:

* attitude: body rotation vector φ = Δθ_k + (1/12)·Δθ_{k−1}×Δθ_k (two-sample coning
  correction), frame rotation ζ = ω_in^n·Δt (Earth rate plus transport rate, the
  paper's Ω_g), q_k = q(−ζ)∘q_{k−1}∘q(φ), then renormalised (the discrete form of the
  paper's Λ(1 − ‖Λ‖²) term);
* velocity: Δv_sf^b = Δv_k + ½Δθ_k×Δv_k + (1/12)(Δθ_{k−1}×Δv_k + Δv_{k−1}×Δθ_k)
  (rotation and sculling compensation), rotated to NED with the attitude at the start
  of the epoch and the half frame rotation, plus (g − (2ω_ie + ω_en)×v)Δt evaluated at
  the mid-epoch (extrapolated) state;
* position: lat/lon/alt from the trapezoid of the velocities (WGS84 radii).

The vertical channel of a pure INS is unstable; it can be held by barometric
altitude through a third-order baro-inertial loop with a triple pole at −1/τ
(gains k1 = 3/τ, k2 = 3/τ², k3 = 1/τ³): the paper's h(t).

Units: rad, m, m/s, s. The state vector ``x`` (float64, length ``STATE_LEN``) is
[lat, lon, alt, vn, ve, vd, qw, qx, qy, qz, baro_dacc, baro_ref, baro_age]; ``prev``
holds the previous epoch's increments [Δθ(3), Δv(3)] for the coning/sculling terms.
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

from redins.core import earth

STATE_LEN = 13
NAV_LEN = 10  # lat, lon, alt, vn, ve, vd, qw, qx, qy, qz
BARO_HOLD_S = 1.0  # a baro sample older than this no longer drives the loop


def initial_state(lat, lon, alt, vel_ned, q):
    """State vector from lat/lon (rad), alt (m), NED velocity (m/s), q_b→n.

    Parameters
    ----------
    lat, lon : float
        Geodetic latitude and longitude, rad (WGS84).
    alt : float
        Height above the ellipsoid, m.
    vel_ned : array_like, shape (3,)
        Velocity in NED, m/s.
    q : array_like, shape (4,)
        Attitude q_b→n (body FRD → NED), scalar first; normalised here.

    Returns
    -------
    ndarray, shape (STATE_LEN,)
        The strapdown state vector [lat, lon, alt, v_ned, q, ...] (baro-loop slots unset).
    """
    x = np.zeros(STATE_LEN)
    x[0], x[1], x[2] = lat, lon, alt
    x[3:6] = vel_ned
    qn = np.asarray(q, dtype=float)
    x[6:10] = qn / np.linalg.norm(qn)
    x[11] = np.nan
    x[12] = np.inf
    return x


@njit(cache=True)
def step(x, prev, dtx, dty, dtz, dvx, dvy, dvz, dt, model, coning, baro_alt, baro_k):
    """Advance the state ``x`` in place by one epoch of increments.

    dtx..dtz: angle increment (rad, body), dvx..dvz: velocity increment (m/s, body),
    dt: epoch length (s). ``coning``: apply coning/sculling corrections. ``baro_alt``:
    barometric altitude (m) sampled in this epoch or NaN; ``baro_k``: (k1, k2, k3) loop
    gains, all zero to leave the vertical channel free.
    """
    lat, alt = x[0], x[2]
    vn, ve, vd = x[3], x[4], x[5]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    pdx, pdy, pdz = prev[0], prev[1], prev[2]
    pvx, pvy, pvz = prev[3], prev[4], prev[5]

    # --- body rotation vector with coning correction
    px, py, pz = dtx, dty, dtz
    if coning:
        px += (pdy * dtz - pdz * dty) / 12.0
        py += (pdz * dtx - pdx * dtz) / 12.0
        pz += (pdx * dty - pdy * dtx) / 12.0

    # --- specific-force increment with rotation and sculling compensation (body)
    ux = dvx + 0.5 * (dty * dvz - dtz * dvy)
    uy = dvy + 0.5 * (dtz * dvx - dtx * dvz)
    uz = dvz + 0.5 * (dtx * dvy - dty * dvx)
    if coning:
        ux += ((pdy * dvz - pdz * dvy) + (pvy * dtz - pvz * dty)) / 12.0
        uy += ((pdz * dvx - pdx * dvz) + (pvz * dtx - pvx * dtz)) / 12.0
        uz += ((pdx * dvy - pdy * dvx) + (pvx * dty - pvy * dtx)) / 12.0

    # --- Earth and transport rate at the start of the epoch
    sl = math.sin(lat)
    cl = math.cos(lat)
    if model == earth.SPHERE:
        rm = earth.R_SPHERE
        rn = earth.R_SPHERE
    else:
        d = 1.0 - earth.E2 * sl * sl
        rn = earth.A / math.sqrt(d)
        rm = rn * (1.0 - earth.E2) / d
    wie_n = earth.OMEGA_E * cl
    wie_d = -earth.OMEGA_E * sl
    wen_n = ve / (rn + alt)
    wen_e = -vn / (rm + alt)
    wen_d = -ve * sl / cl / (rn + alt)

    # --- velocity: rotate Δv_sf to NED with C_{k-1} and half the frame rotation
    # C·u via the quaternion: t = 2 qv×u, C·u = u + qw t + qv×t
    tx = 2.0 * (qy * uz - qz * uy)
    ty = 2.0 * (qz * ux - qx * uz)
    tz = 2.0 * (qx * uy - qy * ux)
    an = ux + qw * tx + (qy * tz - qz * ty)
    ae = uy + qw * ty + (qz * tx - qx * tz)
    ad = uz + qw * tz + (qx * ty - qy * tx)
    zn = (wie_n + wen_n) * dt
    ze = wen_e * dt
    zd = (wie_d + wen_d) * dt
    # (I − ½[ζ×]) a
    an2 = an - 0.5 * (ze * ad - zd * ae)
    ae2 = ae - 0.5 * (zd * an - zn * ad)
    ad2 = ad - 0.5 * (zn * ae - ze * an)

    # gravity and Coriolis at the mid-epoch, velocity extrapolated with the sf increment
    g = earth.gravity_sin2(sl * sl, alt - 0.5 * vd * dt, model)
    mvn = vn + 0.5 * an2
    mve = ve + 0.5 * ae2
    mvd = vd + 0.5 * (ad2 + g * dt)
    cx = 2.0 * wie_n + wen_n
    cy = wen_e
    cz = 2.0 * wie_d + wen_d
    vn_new = vn + an2 - (cy * mvd - cz * mve) * dt
    ve_new = ve + ae2 - (cz * mvn - cx * mvd) * dt
    vd_new = vd + ad2 + (g - (cx * mve - cy * mvn)) * dt

    # --- baro-inertial vertical loop (triple pole), error e = h_ins − h_baro
    if not math.isnan(baro_alt):
        x[11] = baro_alt
        x[12] = 0.0
    else:
        x[12] += dt
    dacc = x[10]
    e = 0.0
    use_baro = baro_k[0] > 0.0 and x[12] <= BARO_HOLD_S
    if use_baro:
        e = alt - x[11]
        # up-velocity correction k2·e and the accel-bias integrator k3·e
        vd_new += (baro_k[1] * e + dacc) * dt
        dacc += baro_k[2] * e * dt
        x[10] = dacc

    # --- position: trapezoid of velocities
    vn_m = 0.5 * (vn + vn_new)
    ve_m = 0.5 * (ve + ve_new)
    vd_m = 0.5 * (vd + vd_new)
    alt_new = alt - vd_m * dt
    if use_baro:
        alt_new -= baro_k[0] * e * dt
    alt_m = 0.5 * (alt + alt_new)
    lat_new = lat + vn_m / (rm + alt_m) * dt
    # sin, cos of the mid-epoch latitude lat + h from those of lat: h is half the
    # latitude step of the epoch (≈ 2e-7 rad at 300 m/s and 100 Hz, ≲ 1e-5 rad for any
    # realistic epoch), where the two-term series of cos h and sin h are exact to double
    # precision (next terms h⁴/24, h⁵/120)
    h = 0.5 * (lat_new - lat)
    ch = 1.0 - 0.5 * h * h
    shh = h * (1.0 - h * h / 6.0)
    sl_m = sl * ch + cl * shh
    cl_m = cl * ch - sl * shh
    if model == earth.SPHERE:
        rn_m = earth.R_SPHERE
    else:
        rn_m = earth.A / math.sqrt(1.0 - earth.E2 * sl_m * sl_m)
    lon_new = x[1] + ve_m / ((rn_m + alt_m) * cl_m) * dt

    # --- attitude: q_k = q(−ζ) ∘ q_{k−1} ∘ q(φ)
    a2 = px * px + py * py + pz * pz
    if a2 < 1e-4:
        # cos(a/2) and sin(a/2)/a to a⁶: the next terms (a⁸/1.0e7, a⁸/1.9e8) are below
        # 1e-23 for |a| < 0.01 rad, the rotation of an epoch up to 1 rad/s at 100 Hz
        bw = 1.0 - a2 / 8.0 * (1.0 - a2 / 48.0 * (1.0 - a2 / 120.0))
        bs = 0.5 - a2 / 48.0 * (1.0 - a2 / 80.0 * (1.0 - a2 / 168.0))
    else:
        a = math.sqrt(a2)
        bw = math.cos(0.5 * a)
        bs = math.sin(0.5 * a) / a
    bx, by, bz = bs * px, bs * py, bs * pz
    # q_{k-1} ∘ q(φ)
    rw = qw * bw - qx * bx - qy * by - qz * bz
    rx = qw * bx + qx * bw + qy * bz - qz * by
    ry = qw * by - qx * bz + qy * bw + qz * bx
    rz = qw * bz + qx * by - qy * bx + qz * bw
    # frame rotation q(−ζ), second order (|ζ| ≲ 1e-5 rad per epoch)
    z2 = zn * zn + ze * ze + zd * zd
    nw = 1.0 - z2 / 8.0
    nx, ny, nz = -0.5 * zn, -0.5 * ze, -0.5 * zd
    qw2 = nw * rw - nx * rx - ny * ry - nz * rz
    qx2 = nw * rx + nx * rw + ny * rz - nz * ry
    qy2 = nw * ry - nx * rz + ny * rw + nz * rx
    qz2 = nw * rz + nx * ry - ny * rx + nz * rw
    inv = 1.0 / math.sqrt(qw2 * qw2 + qx2 * qx2 + qy2 * qy2 + qz2 * qz2)

    x[0] = lat_new
    x[1] = lon_new
    x[2] = alt_new
    x[3] = vn_new
    x[4] = ve_new
    x[5] = vd_new
    x[6] = qw2 * inv
    x[7] = qx2 * inv
    x[8] = qy2 * inv
    x[9] = qz2 * inv
    prev[0], prev[1], prev[2] = dtx, dty, dtz
    prev[3], prev[4], prev[5] = dvx, dvy, dvz


@njit(cache=True)
def run(x, prev, dt, dtheta, dv, baro_alt, baro_k, model, coning, out):
    """Integrate m epochs; writes [lat, lon, alt, vn, ve, vd, q] per epoch into ``out``.

    x, prev are updated in place so that consecutive blocks continue seamlessly.
    dt (m,) s; dtheta, dv (m,3) body increments; baro_alt (m,) m or NaN.
    """
    m = dt.shape[0]
    for k in range(m):
        step(x, prev, dtheta[k, 0], dtheta[k, 1], dtheta[k, 2],
             dv[k, 0], dv[k, 1], dv[k, 2], dt[k], model, coning, baro_alt[k], baro_k)
        for j in range(NAV_LEN):
            out[k, j] = x[j]


@njit(cache=True)
def attitude_only(q0, dtheta, coning):
    """Attitude in an inertial frame from body increments (no frame rotation): (m,4).

    Used to isolate the attitude algorithm (coning tests)."""
    m = dtheta.shape[0]
    out = np.empty((m, 4))
    qw, qx, qy, qz = q0[0], q0[1], q0[2], q0[3]
    pdx = pdy = pdz = 0.0
    for k in range(m):
        dtx, dty, dtz = dtheta[k, 0], dtheta[k, 1], dtheta[k, 2]
        px, py, pz = dtx, dty, dtz
        if coning:
            px += (pdy * dtz - pdz * dty) / 12.0
            py += (pdz * dtx - pdx * dtz) / 12.0
            pz += (pdx * dty - pdy * dtx) / 12.0
        a = math.sqrt(px * px + py * py + pz * pz)
        bw = math.cos(0.5 * a)
        bs = 0.5 if a < 1e-12 else math.sin(0.5 * a) / a
        bx, by, bz = bs * px, bs * py, bs * pz
        rw = qw * bw - qx * bx - qy * by - qz * bz
        rx = qw * bx + qx * bw + qy * bz - qz * by
        ry = qw * by - qx * bz + qy * bw + qz * bx
        rz = qw * bz + qx * by - qy * bx + qz * bw
        inv = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        qw, qx, qy, qz = rw * inv, rx * inv, ry * inv, rz * inv
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = qw, qx, qy, qz
        pdx, pdy, pdz = dtx, dty, dtz
    return out


def baro_gains(tau_s: float | None) -> np.ndarray:
    """Baro-inertial loop gains (k1, k2, k3) for a triple pole at −1/τ; zeros = free.

    Parameters
    ----------
    tau_s : float or None
        Loop time constant, s; None or ≤ 0: free vertical channel.

    Returns
    -------
    ndarray, shape (3,)
        (k1 1/s, k2 1/s², k3 1/s³) = (3/τ, 3/τ², 1/τ³), or zeros.
    """
    if tau_s is None or tau_s <= 0:
        return np.zeros(3)
    return np.array([3.0 / tau_s, 3.0 / tau_s**2, 1.0 / tau_s**3])


class Strapdown:
    """Stateful strapdown integrator, stepped block by block (batch, Monte Carlo, server).

    Parameters
    ----------
    lat, lon : float
        Initial geodetic latitude and longitude, rad.
    alt : float
        Initial ellipsoidal altitude, m.
    vel_ned : array_like, shape (3,)
        Initial velocity in NED, m/s.
    q : array_like, shape (4,)
        Initial attitude quaternion q_b→n, scalar first.
    model : int
        Earth model, ``earth.WGS84`` or ``earth.SPHERE``.
    coning : bool
        Apply the coning and sculling corrections.
    baro_tau : float, optional
        Time constant of the baro-inertial loop, s; None leaves the vertical channel free.
    """

    def __init__(self, lat, lon, alt, vel_ned, q, model=earth.WGS84, coning=True, baro_tau=None):
        self.x = initial_state(lat, lon, alt, vel_ned, q)
        self.prev = np.zeros(6)
        self.model = int(model)
        self.coning = bool(coning)
        self.baro_k = baro_gains(baro_tau)

    def run(self, dt, dtheta, dv, baro_alt=None):
        """Integrate a block of increments.

        Parameters
        ----------
        dt : array_like, shape (m,)
            Epoch lengths, s.
        dtheta : array_like, shape (m, 3)
            Angle increments ∫ω_ib^b dt over each epoch, rad, body frame.
        dv : array_like, shape (m, 3)
            Velocity increments ∫f^b dt over each epoch, m/s, body frame.
        baro_alt : array_like, shape (m,), optional
            Barometric altitude for the baro-inertial loop, m (NaN: no sample).

        Returns
        -------
        ndarray, shape (m, 10)
            The state at each epoch's end: lat, lon (rad), alt (m), vn, ve, vd (m/s),
            qw, qx, qy, qz (q_b→n).
        """
        dt = np.ascontiguousarray(dt, dtype=float)
        m = dt.shape[0]
        if baro_alt is None:
            baro_alt = np.full(m, np.nan)
        out = np.empty((NAV_LEN, m)).T  # column-major: each output column is contiguous
        run(self.x, self.prev, dt, np.ascontiguousarray(dtheta, dtype=float),
            np.ascontiguousarray(dv, dtype=float), np.ascontiguousarray(baro_alt, dtype=float),
            self.baro_k, self.model, self.coning, out)
        return out
