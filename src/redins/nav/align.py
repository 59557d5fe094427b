"""Initial alignment: at rest (accelerometer levelling, magnetic heading) or in flight
(heading from the GNSS velocity track, roll/pitch from the GNSS-corrected specific force
or from the coordinated-turn relation), each with its 1σ for the filter's initial
covariance.

Levelling: at rest the accelerometers measure f^b = −C_n→b·g^n, so roll and pitch
follow from the mean specific force (FRD body, m/s²). Heading from a magnetometer
(body FRD, any unit) once levelled, plus the declination (rad) of the local field.
Angles in rad; the attitude is returned as ZYX Euler angles and as q_b→n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from redins.core.rotations import euler_to_dcm, euler_to_quat, quat_mul, quat_to_dcm, quat_to_euler
from redins.nav.types import InitialState

G0 = 9.80665  # m/s², used for the coordinated-turn relation and the tilt σ


def level(f_body_mean: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) in rad from the mean specific force of a resting block (body FRD).

    Parameters
    ----------
    f_body_mean : ndarray, shape (3,)
        Mean specific force in the body frame (FRD), m/s².

    Returns
    -------
    tuple of float
        (roll, pitch), rad.
    """
    fx, fy, fz = (float(v) for v in f_body_mean)
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.hypot(fy, fz))
    return roll, pitch


def mag_heading(mag_body: np.ndarray, roll: float, pitch: float, declination: float = 0.0) -> float:
    """True heading (rad, (−π, π]) from a body-frame magnetometer reading and attitude.

    Parameters
    ----------
    mag_body : ndarray, shape (3,)
        Magnetic field in the body frame (FRD), any unit.
    roll, pitch : float
        Attitude, rad.
    declination : float, optional
        Magnetic declination added, rad.

    Returns
    -------
    float
        True heading, rad in (−π, π].
    """
    mx, my, mz = (float(v) for v in mag_body)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # de-rotate roll and pitch: horizontal components of the field
    bx = mx * cp + my * sr * sp + mz * cr * sp
    by = my * cr - mz * sr
    psi = math.atan2(-by, bx) + declination
    return math.atan2(math.sin(psi), math.cos(psi))


@dataclass
class Alignment:
    """Result of an alignment: roll, pitch, heading (rad) and their 1σ (rad), the method
    used (``"static"``, ``"gnss-level"``, ``"gnss-turn"``).

    Attributes
    ----------
    roll, pitch, heading : float
        Attitude body FRD → NED, rad.
    sigma : ndarray, shape (3,)
        1σ of roll, pitch, heading, rad.
    method : str
        ``"static"``, ``"gnss-level"`` or ``"gnss-turn"``.
    """

    roll: float
    pitch: float
    heading: float
    sigma: np.ndarray
    method: str

    @property
    def q(self) -> np.ndarray:
        """q_b→n (scalar first)."""
        return np.asarray(euler_to_quat(self.roll, self.pitch, self.heading))

    def initial_state(self, t: float, lat: float, lon: float, alt: float, vel_ned) -> "InitialState":
        """A :class:`redins.nav.chain.InitialState` with this attitude (rad, m, m/s).

        Parameters
        ----------
        t : float
            Time, s.
        lat, lon : float
            Geodetic latitude and longitude, rad.
        alt : float
            Height above the ellipsoid, m.
        vel_ned : array_like, shape (3,)
            Velocity in NED, m/s.

        Returns
        -------
        InitialState
            The navigation state at ``t`` with this alignment's attitude.
        """
        return InitialState(float(t), float(lat), float(lon), float(alt),
                            np.asarray(vel_ned, dtype=float).reshape(3), self.q)


def _per_axis(v) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=float), (3,)).astype(float)


def static_alignment(f_body: np.ndarray, mag_body: np.ndarray | None = None, *, dt: float,
                     declination: float = 0.0, heading: float | None = None,
                     accel_bias_sigma=2e-3 * G0, accel_vrw=150e-6 * G0,
                     mag_noise: float = 0.35, mag_bias_sigma: float = 1.0,
                     declination_sigma: float = math.radians(0.5),
                     heading_sigma: float = math.radians(10.0)) -> Alignment:
    """Align a resting block from k epochs of mean specific force (k,3) m/s² body FRD and,
    optionally, magnetometer readings (k,3) body FRD in any unit (NaN rows ignored).

    Roll/pitch: :func:`level` of the mean; 1σ = √(σ_ba² + VRW²/T)/g per axis (the
    accelerometer bias is not separable from tilt at rest: it sets the floor), T = k·dt.
    Heading: :func:`mag_heading` of the mean field plus ``declination``; 1σ² = (noise/√n/H)²
    + (bias/H)² + (tan I·σ_tilt)² + σ_decl², H and I the horizontal magnitude and the
    inclination of the measured field, ``mag_noise``/``mag_bias_sigma`` per axis in the
    magnetometer's unit. Without a magnetometer, ``heading`` (rad) must be given and gets
    ``heading_sigma``.

    Parameters
    ----------
    f_body : ndarray, shape (k, 3)
        Epoch means of the specific force, body FRD, m/s².
    mag_body : ndarray, shape (k, 3), optional
        Magnetometer readings, body FRD, any unit (NaN rows ignored).
    dt : float
        Epoch length, s.
    declination : float, optional
        Magnetic declination, rad.
    heading : float, optional
        Heading to use without a magnetometer, rad.
    accel_bias_sigma, accel_vrw : float, optional
        Accelerometer bias 1σ (m/s²) and velocity random walk (m/s/√s).
    mag_noise, mag_bias_sigma : float, optional
        Magnetometer noise and bias 1σ per axis, in its unit.
    declination_sigma, heading_sigma : float, optional
        1σ of the declination and of a given ``heading``, rad.

    Returns
    -------
    Alignment
        Attitude, its 1σ and ``method="static"``.
    """
    f = np.asarray(f_body, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(f), axis=1)
    if not ok.any():
        raise ValueError("static_alignment: no valid specific-force epoch")
    fm = f[ok].mean(axis=0)
    roll, pitch = level(fm)
    g = float(np.linalg.norm(fm))
    T = ok.sum() * float(dt)
    sba = _per_axis(accel_bias_sigma)
    svrw = _per_axis(accel_vrw)
    s_pitch = math.sqrt(sba[0] ** 2 + svrw[0] ** 2 / T) / g
    s_roll = math.sqrt(sba[1] ** 2 + svrw[1] ** 2 / T) / g
    if mag_body is not None:
        mb = np.asarray(mag_body, dtype=float).reshape(-1, 3)
        okm = np.all(np.isfinite(mb), axis=1)
        if not okm.any():
            raise ValueError("static_alignment: no valid magnetometer sample")
        mm = mb[okm].mean(axis=0)
        psi = mag_heading(mm, roll, pitch, declination)

        bn = euler_to_dcm(roll, pitch, psi) @ mm
        h = math.hypot(bn[0], bn[1])
        tan_i = abs(bn[2]) / h
        s_tilt = max(s_roll, s_pitch)
        s_head = math.sqrt((mag_noise / math.sqrt(okm.sum()) / h) ** 2 + (mag_bias_sigma / h) ** 2
                           + (tan_i * s_tilt) ** 2 + declination_sigma**2)
        return Alignment(roll, pitch, psi, np.array([s_roll, s_pitch, s_head]), "static")
    if heading is None:
        raise ValueError("static_alignment: give a magnetometer or the heading")
    return Alignment(roll, pitch, math.atan2(math.sin(heading), math.cos(heading)),
                     np.array([s_roll, s_pitch, heading_sigma]), "static")


def gnss_alignment(t: np.ndarray, vel_ned: np.ndarray, dv_body: np.ndarray | None = None, *,
                   vel_sigma: float = 0.1, accel_bias_sigma: float = 2e-3 * G0,
                   crab_sigma: float = math.radians(10.0), attitude_sigma: float = math.radians(5.0),
                   min_speed: float = 5.0, gravity: float = G0) -> Alignment:
    """In-flight alignment from GNSS velocity samples: t (k,) s, vel_ned (k,3) m/s, k ≥ 2,
    the attitude at t[-1].

    Heading = the track angle atan2(v_e, v_n) of the last sample; the airframe's crab
    (wind) and sideslip are unknown: 1σ = √(crab_sigma² + (σ_v/V)²).

    With ``dv_body`` (3,) m/s, the sum of the body velocity increments over
    (t[0], t[-1]]: the mean specific force f^b is compared with the GNSS one,
    f^n = Δv^n/Δt − g^n, expressed in the heading frame; pitch and roll then solve
    f^b = R_x(roll)ᵀ R_y(pitch)ᵀ f^h (method ``"gnss-level"``), 1σ = √((√2σ_v/Δt)² + σ_ba²)/g.
    Without it: pitch = flight-path angle, roll = atan(V·χ̇/g) from the track rate of the
    last two samples (coordinated turn, ``"gnss-turn"``), 1σ ``attitude_sigma`` each (angle of
    attack and sideslip unknown).

    Parameters
    ----------
    t : ndarray, shape (k,)
        Times of the GNSS samples, s (k ≥ 2).
    vel_ned : ndarray, shape (k, 3)
        GNSS velocity in NED, m/s.
    dv_body : ndarray, shape (3,), optional
        Sum of the body velocity increments over (t[0], t[-1]], m/s.
    vel_sigma : float, optional
        GNSS velocity 1σ, m/s.
    accel_bias_sigma : float, optional
        Accelerometer bias 1σ, m/s².
    crab_sigma, attitude_sigma : float, optional
        1σ of the crab angle and of the turn-model attitude, rad.
    min_speed : float, optional
        Speed below which the track angle is not used, m/s.
    gravity : float, optional
        Gravity magnitude, m/s².

    Returns
    -------
    Alignment
        The attitude at t[-1], method ``"gnss-level"`` or ``"gnss-turn"``.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    v = np.asarray(vel_ned, dtype=float).reshape(-1, 3)
    if t.size < 2 or v.shape[0] != t.size:
        raise ValueError("gnss_alignment needs at least two velocity samples with their times")
    vn, ve, vd = v[-1]
    vh = math.hypot(vn, ve)
    if vh < min_speed:
        raise ValueError(f"gnss_alignment: ground speed {vh:.1f} m/s below {min_speed} m/s")
    heading = math.atan2(ve, vn)
    s_head = math.sqrt(crab_sigma**2 + (vel_sigma / vh) ** 2)
    if dv_body is None:
        chi0 = math.atan2(v[-2, 1], v[-2, 0])
        dchi = math.atan2(math.sin(heading - chi0), math.cos(heading - chi0))
        rate = dchi / (t[-1] - t[-2])
        roll = math.atan(vh * rate / gravity)
        pitch = math.atan2(-vd, vh)
        return Alignment(roll, pitch, heading, np.array([attitude_sigma, attitude_sigma, s_head]),
                         "gnss-turn")
    T = t[-1] - t[0]
    fb = np.asarray(dv_body, dtype=float).reshape(3) / T
    fn = (v[-1] - v[0]) / T - np.array([0.0, 0.0, gravity])
    ch, sh = math.cos(heading), math.sin(heading)
    u = np.array([ch * fn[0] + sh * fn[1], -sh * fn[0] + ch * fn[1], fn[2]])  # heading frame
    # f_x = cosθ·u_x − sinθ·u_z : θ = atan2(−u_z, u_x) − acos(f_x/ρ), the root near level
    a, b = u[0], -u[2]
    rho = math.hypot(a, b)
    base = math.atan2(b, a)
    off = math.acos(max(-1.0, min(1.0, fb[0] / rho)))
    cands = [base - off, base + off]
    pitch = min(cands, key=lambda x: abs(math.atan2(math.sin(x), math.cos(x))))
    pitch = math.atan2(math.sin(pitch), math.cos(pitch))
    cp, sp = math.cos(pitch), math.sin(pitch)
    w = np.array([cp * u[0] - sp * u[2], u[1], sp * u[0] + cp * u[2]])
    roll = math.atan2(fb[1] * w[2] - fb[2] * w[1], fb[1] * w[1] + fb[2] * w[2])
    s_tilt = math.sqrt((math.sqrt(2.0) * vel_sigma / T) ** 2 + accel_bias_sigma**2) / gravity
    return Alignment(roll, pitch, heading, np.array([s_tilt, s_tilt, s_head]), "gnss-level")


# ---- where the log starts: at rest or moving ------------------------------------------


@dataclass
class RestReport:
    """Result of :func:`rest_epochs`: ``n`` epochs from the start at rest; the data's own
    noise floor per axis (rate rad/s, specific force m/s², per epoch); why the rest ended.

    Attributes
    ----------
    n : int
        Epochs from the start at rest.
    noise_w, noise_f : ndarray, shape (3,)
        Noise floor per axis of the rate (rad/s) and specific force (m/s²), per epoch.
    reason : str
        Why the rest ended.
    """

    n: int
    noise_w: np.ndarray
    noise_f: np.ndarray
    reason: str


def _window_stats(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) per axis of consecutive windows of k epochs (NaN rows ignored)."""
    nw = x.shape[0] // k
    xs = x[: nw * k].reshape(nw, k, 3)
    with np.errstate(invalid="ignore"):
        return np.nanmean(xs, axis=1), np.nanstd(xs, axis=1)


def rest_epochs(w_body: np.ndarray, f_body: np.ndarray, dt: float, *, gnss_speed: np.ndarray | None = None,
                window_s: float = 0.5, k_noise: float = 3.0, max_s: float = 10.0, max_rate: float = 0.1,
                max_dg: float = 0.5, g: float = G0, min_s: float = 1.0, max_speed: float = 0.5) -> RestReport:
    """Epochs from the start during which the block is at rest, judged by the data's own
    statistics rather than an absolute rate: over consecutive windows of ``window_s`` the
    spread (std per axis) of the rate ``w_body`` (m,3) rad/s and of the specific force
    ``f_body`` (m,3) m/s² stays within ``k_noise`` × the noise floor of the log itself (the
    lower quartile of the window spreads over the first ``max_s``; a parked vehicle's gyro
    bias does not matter, only its noise), the window means do not drift from the first
    window's by more than that, the mean rate stays below ``max_rate`` (a sanity bound
    far above gyro biases: a steady turn is not rest), ‖f‖ within ``max_dg`` of g and,
    where ``gnss_speed`` (m,) m/s has samples, the speed below ``max_speed``.

    Parameters
    ----------
    w_body, f_body : ndarray, shape (m, 3)
        Angular rate (rad/s) and specific force (m/s²) per epoch, body FRD.
    dt : float
        Epoch length, s.
    gnss_speed : ndarray, shape (m,), optional
        GNSS ground speed, m/s (NaN between fixes).
    window_s, max_s, min_s : float, optional
        Window length, the span searched and the shortest rest accepted, s.
    k_noise : float, optional
        Spread allowed, in units of the log's own noise floor.
    max_rate : float, optional
        Bound on the mean rate, rad/s.
    max_dg : float, optional
        Bound on |‖f‖ − g|, m/s².
    g : float, optional
        Gravity magnitude, m/s².
    max_speed : float, optional
        Bound on the GNSS speed, m/s.

    Returns
    -------
    RestReport
        The rest span, the noise floors and the reason it ended.
    """
    k = max(2, int(round(window_s / dt)))
    nmax = max(k, int(round(max_s / dt)))
    w = np.asarray(w_body[:nmax], float)
    f = np.asarray(f_body[:nmax], float)
    mw, sw = _window_stats(w, k)
    mf, sf = _window_stats(f, k)
    if mw.shape[0] == 0:
        return RestReport(0, np.full(3, np.nan), np.full(3, np.nan), "log shorter than one window")
    # the floor: quantisation-level minimum so that noise-free (synthetic) data work
    nw = np.maximum(np.nanpercentile(sw, 25, axis=0), 2e-4)
    nf = np.maximum(np.nanpercentile(sf, 25, axis=0), 2e-3)
    sp = None
    if gnss_speed is not None:
        s = np.asarray(gnss_speed[: mw.shape[0] * k], float).reshape(mw.shape[0], k)
        with np.errstate(invalid="ignore"), __import__("warnings").catch_warnings():
            __import__("warnings").simplefilter("ignore", RuntimeWarning)
            sp = np.nanmax(s, axis=1)
    n_ok, reason = 0, "rest through the whole search window"
    for j in range(mw.shape[0]):
        if not np.isfinite(mw[j]).all():
            n_ok += 1  # an epoch without data does not break the rest
            continue
        why = None
        if np.any(sw[j] > k_noise * nw) or np.any(sf[j] > k_noise * nf):
            why = "the spread of the readings rose above the noise"
        elif np.any(np.abs(mw[j] - mw[0]) > k_noise * nw) or np.any(np.abs(mf[j] - mf[0]) > k_noise * nf):
            why = "the mean readings drifted"
        elif np.linalg.norm(mw[j]) > max_rate:
            why = f"the rate {np.linalg.norm(mw[j]):.3f} rad/s exceeds {max_rate} rad/s"
        elif abs(np.linalg.norm(mf[j]) - g) > max_dg:
            why = "the specific force differs from gravity"
        elif sp is not None and np.isfinite(sp[j]) and sp[j] > max_speed:
            why = f"GNSS speed {sp[j]:.1f} m/s"
        if why:
            reason = f"{why} at {j * k * dt:.2f} s"
            break
        n_ok += 1
    n = n_ok * k
    if n * dt < min_s:
        n = 0
    return RestReport(int(n), nw, nf, reason)


def _rotvec_quat(r) -> np.ndarray:
    a = float(np.linalg.norm(r))
    if a < 1e-12:
        return np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]])
    s = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), s * r[0], s * r[1], s * r[2]])


def motion_alignment(t: np.ndarray, dtheta: np.ndarray, dv: np.ndarray, vel: np.ndarray, *, window_s: float = 1.0,
                     vel_sigma: float = 0.1, crab_sigma: float = math.radians(10.0), min_speed: float = 5.0,
                     accel_bias_sigma: float = 2e-3 * G0, gravity: float = G0) -> Alignment:
    """Align a log that starts moving, from its GNSS velocity: the attitude at t[0].

    t (m+1,) epoch end times (row 0 the initial epoch); dtheta, dv (m,3) body increments of
    rows 1..m (rad, m/s); vel (m+1,3) GNSS velocity NED m/s, NaN between fixes. Uses the
    first fix and the first one ≥ ``window_s`` later: :func:`gnss_alignment` with the body
    velocity increments of that window summed in the body frame at its end (the rotation
    inside the window composed from dtheta), then the attitude carried back to t[0] by the
    gyro increments. Heading = track: ``crab_sigma`` covers crab and sideslip.

    Parameters
    ----------
    t : ndarray, shape (m+1,)
        Epoch end times, s (row 0 the initial epoch).
    dtheta, dv : ndarray, shape (m, 3)
        Body angle (rad) and velocity (m/s) increments of rows 1..m.
    vel : ndarray, shape (m+1, 3)
        GNSS velocity in NED, m/s, NaN between fixes.
    window_s : float, optional
        Span between the two fixes used, s.
    vel_sigma, crab_sigma, min_speed, accel_bias_sigma, gravity : float, optional
        As for :func:`gnss_alignment` (m/s, rad, m/s, m/s², m/s²).

    Returns
    -------
    Alignment
        The attitude at t[0].
    """
    fix = np.flatnonzero(np.isfinite(vel).all(axis=1))
    if fix.size < 2:
        raise ValueError("motion alignment needs two GNSS velocity fixes")
    i0 = int(fix[0])
    later = fix[t[fix] >= t[i0] + window_s - 1e-9]
    if later.size == 0:
        raise ValueError(f"motion alignment: no GNSS velocity fix {window_s} s after the first")
    i1 = int(later[0])

    # body frame at the end of the window ← body frame at epoch k: q_k (composed backwards)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    s = np.zeros(3)
    for r in range(i1, i0, -1):  # rows i1 .. i0+1 hold the increments of (t[r-1], t[r]]
        c = quat_to_dcm(q)
        s += c @ dv[r - 1]
        q = quat_mul(q, _rotvec_quat(-np.asarray(dtheta[r - 1], float)))
        q = q / np.linalg.norm(q)
    al = gnss_alignment(np.array([t[i0], t[i1]]), np.vstack([vel[i0], vel[i1]]), s, vel_sigma=vel_sigma,
                        crab_sigma=crab_sigma, min_speed=min_speed, accel_bias_sigma=accel_bias_sigma,
                        gravity=gravity)
    # carry the attitude at t[i1] back to t[0]: q_bn(t0) = q_bn(t1) ∘ q_{b1→b0}⁻¹
    dq = np.array([1.0, 0.0, 0.0, 0.0])
    for r in range(1, i1 + 1):
        dq = quat_mul(dq, _rotvec_quat(np.asarray(dtheta[r - 1], float)))
    q0 = quat_mul(al.q, np.array([dq[0], -dq[1], -dq[2], -dq[3]]))

    roll, pitch, heading = (float(v) for v in quat_to_euler(q0 / np.linalg.norm(q0)))
    return Alignment(roll, pitch, heading, al.sigma, "gnss-motion")
