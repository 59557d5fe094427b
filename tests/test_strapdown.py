"""Strapdown kernel against independent truths.

The truths here do not use the strapdown: exact increments are built from closed-form
body rates and from the continuous WGS84 kinematics integrated by SciPy (DOP853,
rtol 1e-12) and Gauss-Legendre quadrature inside each epoch. The bounds are the precision
docs/strapdown.md states (position, altitude and attitude in every case).
"""

import math

import numpy as np
from scipy.integrate import solve_ivp

from redins.core import earth, rotations as rot
from redins.nav.strapdown import Strapdown, attitude_only

LAT0 = math.radians(48.0)
LON0 = math.radians(47.9)
GL_X, GL_W = np.polynomial.legendre.leggauss(5)


def _att_err_deg(q_est, q_true):
    return np.degrees(np.linalg.norm(rot.attitude_error_array(q_est, q_true), axis=1))


def _horizontal_error_m(lat, lon, lat_t, lon_t, alt):
    rm, rn = earth.radii_array(lat_t)
    dn = (lat - lat_t) * (rm + alt)
    de = (lon - lon_t) * (rn + alt) * np.cos(lat_t)
    return np.hypot(dn, de)


def test_static_one_hour_at_48N():
    rate, hours = 100.0, 1.0
    m = int(rate * 3600 * hours)
    dt = 1.0 / rate
    q = rot.euler_to_quat(math.radians(5.0), math.radians(-3.0), math.radians(60.0))
    cbn = rot.quat_to_dcm(q)
    alt = 150.0
    w_b = cbn.T @ earth.earth_rate_ned(LAT0)
    f_b = cbn.T @ np.array([0.0, 0.0, -earth.gravity(LAT0, alt)])
    sd = Strapdown(LAT0, LON0, alt, np.zeros(3), q)
    out = sd.run(np.full(m, dt), np.tile(w_b * dt, (m, 1)), np.tile(f_b * dt, (m, 1)))
    herr = _horizontal_error_m(out[:, 0], out[:, 1], LAT0, LON0, alt)
    aerr = _att_err_deg(out[:, 6:10], np.tile(q, (m, 1)))
    print(f"static 1 h: max horizontal error {herr.max():.3e} m, attitude {aerr.max():.3e} deg,"
          f" |alt err| {abs(out[-1, 2] - alt):.3e} m")
    # docs/strapdown.md: ~1e-4 m and ~1e-10° (measured 8.1e-5 m, 1.5e-10°, 1.0e-4 m);
    # the bounds are pyins's on its static hour
    assert herr.max() < 1e-3
    assert aerr.max() < 1e-8
    assert abs(out[:, 2] - alt).max() < 1e-3


def _coning_truth(beta, omega, t):
    """Classical coning: q(t) = [cos β/2, sin β/2 cos Ωt, sin β/2 sin Ωt, 0]."""
    c, s = math.cos(beta / 2), math.sin(beta / 2)
    return np.stack([np.full_like(t, c), s * np.cos(omega * t), s * np.sin(omega * t),
                     np.zeros_like(t)], axis=1)


def test_coning_correction_reduces_drift_tenfold():
    beta, omega = math.radians(1.0), 2 * math.pi * 5.0  # 1° half-angle at 5 Hz
    rate, duration = 200.0, 60.0
    m = int(rate * duration)
    t = np.arange(m + 1) / rate
    # closed-form body rate of the coning motion; increments integrated analytically
    wx = -2.0 * omega * math.sin(beta / 2) ** 2
    t0, t1 = t[:-1], t[1:]
    dth = np.empty((m, 3))
    dth[:, 0] = wx * (t1 - t0)
    dth[:, 1] = math.sin(beta) * (np.cos(omega * t1) - np.cos(omega * t0))
    dth[:, 2] = math.sin(beta) * (np.sin(omega * t1) - np.sin(omega * t0))
    q_true = _coning_truth(beta, omega, t)
    err_with = _att_err_deg(attitude_only(q_true[0], dth, True), q_true[1:])[-1]
    err_without = _att_err_deg(attitude_only(q_true[0], dth, False), q_true[1:])[-1]
    print(f"coning 60 s: attitude drift with correction {err_with:.3e} deg, without {err_without:.3e} deg")
    assert err_without > 10.0 * err_with
    assert err_without > 1e-3  # the uncorrected error is real, not numerical noise


class _Motion:
    """Prescribed NED velocity and attitude; position from the WGS84 kinematics."""

    def __init__(self, vel, acc, euler, euler_rate, alt0, duration):
        self.vel, self.acc, self.euler, self.euler_rate = vel, acc, euler, euler_rate

        def rhs(t, y):
            lat, _, alt = y
            v = vel(np.array([t]))[0]
            rm, rn = earth.radii(lat)
            return [v[0] / (rm + alt), v[1] / ((rn + alt) * math.cos(lat)), -v[2]]

        self.sol = solve_ivp(rhs, (0.0, duration), [LAT0, LON0, alt0], method="DOP853",
                             rtol=1e-12, atol=1e-13, dense_output=True)

    def body_quantities(self, t):
        lat, lon, alt = self.sol.sol(t)
        v, a = self.vel(t), self.acc(t)
        e, er = self.euler(t), self.euler_rate(t)
        r, p = e[:, 0], e[:, 1]
        q = rot.euler_to_quat_array(e[:, 0].copy(), e[:, 1].copy(), e[:, 2].copy())
        # ω_nb^b from the Euler-angle rates (ZYX)
        w_nb = np.stack([er[:, 0] - er[:, 2] * np.sin(p),
                         er[:, 1] * np.cos(r) + er[:, 2] * np.cos(p) * np.sin(r),
                         -er[:, 1] * np.sin(r) + er[:, 2] * np.cos(p) * np.cos(r)], axis=1)
        # ω_ie, ω_en and gravity in NED along the trajectory (CONVENTIONS.md formulas,
        # vectorised here; the strapdown's own per-epoch code is not used)
        rm, rn = earth.radii_array(lat)
        w_ie = earth.OMEGA_E * np.stack([np.cos(lat), np.zeros_like(lat), -np.sin(lat)], axis=1)
        w_en = np.stack([v[:, 1] / (rn + alt), -v[:, 0] / (rm + alt), -v[:, 1] * np.tan(lat) / (rn + alt)], axis=1)
        fn = a + np.cross(2 * w_ie + w_en, v)
        fn[:, 2] -= earth.gravity_array(lat, alt)
        c_bn = rot.quat_to_dcm_array(q)  # body → NED; its transpose takes NED to body
        w_b = w_nb + np.einsum("kji,kj->ki", c_bn, w_ie + w_en)
        f_b = np.einsum("kji,kj->ki", c_bn, fn)
        return lat, lon, alt, v, q, w_b, f_b

    def increments(self, edges):
        h = np.diff(edges)
        mid = 0.5 * (edges[:-1] + edges[1:])
        dth = np.zeros((h.size, 3))
        dv = np.zeros((h.size, 3))
        for x, w in zip(GL_X, GL_W):
            tn = mid + 0.5 * h * x
            *_, w_b, f_b = self.body_quantities(tn)
            dth += (0.5 * w * h)[:, None] * w_b
            dv += (0.5 * w * h)[:, None] * f_b
        return dth, dv


def _run_motion(motion, duration, rate=100.0):
    m = int(duration * rate)
    edges = np.arange(m + 1) / rate
    dth, dv = motion.increments(edges)
    lat, lon, alt, v, q, *_ = motion.body_quantities(edges)
    sd = Strapdown(lat[0], lon[0], alt[0], v[0], q[0])
    out = sd.run(np.diff(edges), dth, dv)
    herr = _horizontal_error_m(out[:, 0], out[:, 1], lat[1:], lon[1:], alt[1:])
    verr = np.abs(out[:, 2] - alt[1:])
    aerr = _att_err_deg(out[:, 6:10], q[1:])
    return herr, verr, aerr


def test_constant_rate_level_turn_10_min():
    speed, turn = 35.0, math.radians(3.0)  # standard-rate turn
    bank = math.atan(speed * turn / 9.81)

    def vel(t):
        chi = turn * t
        return np.stack([speed * np.cos(chi), speed * np.sin(chi), np.zeros_like(t)], axis=1)

    def acc(t):
        chi = turn * t
        return np.stack([-speed * turn * np.sin(chi), speed * turn * np.cos(chi), np.zeros_like(t)], axis=1)

    def euler(t):
        return np.stack([np.full_like(t, bank), np.zeros_like(t), turn * t], axis=1)

    def euler_rate(t):
        return np.stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, turn)], axis=1)

    duration = 600.0
    herr, verr, aerr = _run_motion(_Motion(vel, acc, euler, euler_rate, 1000.0, duration), duration)
    print(f"level turn 10 min: horizontal {herr.max():.3e} m, vertical {verr.max():.3e} m, attitude {aerr.max():.3e} deg")
    # docs/strapdown.md: < 0.05 m horizontal, < 1 mm vertical, < 1e-5° (measured 0.047 m,
    # 0.6 mm, 3.2e-6°): the bank and the heading rate are integrated, not held
    assert herr.max() < 0.05
    assert verr.max() < 1e-3
    assert aerr.max() < 1e-5


def test_constant_climb_10_min():
    speed, gamma, chi = 30.0, math.radians(4.0), math.radians(40.0)
    vconst = speed * np.array([math.cos(gamma) * math.cos(chi), math.cos(gamma) * math.sin(chi), -math.sin(gamma)])

    def vel(t):
        return np.tile(vconst, (t.size, 1))

    def acc(t):
        return np.zeros((t.size, 3))

    def euler(t):
        return np.stack([np.zeros_like(t), np.full_like(t, gamma), np.full_like(t, chi)], axis=1)

    def euler_rate(t):
        return np.zeros((t.size, 3))

    duration = 600.0
    herr, verr, aerr = _run_motion(_Motion(vel, acc, euler, euler_rate, 500.0, duration), duration)
    print(f"climb 10 min: horizontal {herr.max():.3e} m, vertical {verr.max():.3e} m, attitude {aerr.max():.3e} deg")
    # docs/strapdown.md: < 1 mm horizontal, < 0.1 mm vertical, < 1e-6° (measured 0.25 mm,
    # 0.03 mm, 4.8e-8°)
    assert herr.max() < 1e-3
    assert verr.max() < 1e-4
    assert aerr.max() < 1e-6


def test_baro_loop_holds_altitude_against_accel_bias():
    """Free vertical channel diverges with an accel bias; the baro loop bounds it."""
    rate = 100.0
    m = int(rate * 600)
    dt = 1.0 / rate
    alt = 1000.0
    w_b = earth.earth_rate_ned(LAT0)
    bias = 0.01  # m/s² along body z (down): a 1 mg-class error
    f_b = np.array([0.0, 0.0, -earth.gravity(LAT0, alt) + bias])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    dth, dv = np.tile(w_b * dt, (m, 1)), np.tile(f_b * dt, (m, 1))
    free = Strapdown(LAT0, LON0, alt, np.zeros(3), q).run(np.full(m, dt), dth, dv)
    held = Strapdown(LAT0, LON0, alt, np.zeros(3), q, baro_tau=20.0).run(
        np.full(m, dt), dth, dv, baro_alt=np.full(m, alt))
    # free channel: the bias alone gives at least ½·b·t² (instability adds to it)
    assert abs(free[-1, 2] - alt) > 0.5 * bias * 600.0**2 * 0.9
    # held channel: the integrator absorbs the constant bias, steady-state error → 0
    assert abs(held[-1, 2] - alt) < 0.05
    assert abs(held[-1, 5]) < 0.01
