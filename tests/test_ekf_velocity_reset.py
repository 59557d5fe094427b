"""The velocity reset of the filter's covariance (``nav/ekf/core._velocity_reset``,
``docs/ekf.md`` "The velocity reset") against independent truths:

* the definition of the modified φ-angle velocity error (Scherzinger & Reid),
  δv = δV + v×φ: holding the covariance of (δr, δV, φ, biases) across a velocity
  feedback v ← v − δv̂ is the congruence T(v − δv̂) T(v)⁻¹ of the standard-state
  covariance, written here with dense numpy matrices;
* a straight, constantly accelerating run from rest with a large accelerometer bias
  (50 mg, NaveGo's ADIS16405 class) and GNSS velocity fixes: the filter's covariance
  against a modified-model Kalman filter written here from its continuous equations
  (δṙ = δV + v×φ, δV̇ = −g×φ + C·δb_a + v×C·δb_g, φ̇ = −C·δb_g, biases random walks),
  discretised exactly (Van Loan) and linearised on the filter's own velocity and attitude — no
  specific force anywhere in it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from redins.core import rotations as rot
from redins.nav.ekf import AIDS, EKFConfig, NavFilter
from redins.nav.ekf.core import _velocity_reset
from redins.nav.ekf.layout import IA, IV, NX
from redins.nav.types import InitialState

D2R = math.pi / 180.0


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _t_of(v, n=NX):
    """Modified → standard error state at velocity v (NED, m/s): δv = δV + v×φ."""
    t = np.eye(n)
    t[IV:IV + 3, IA:IA + 3] = _skew(v)
    return t


def test_reset_is_the_modified_model_held_across_the_feedback():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(NX, NX))
    p_mod = a @ a.T + NX * np.eye(NX)  # a covariance of the modified error state
    v = np.array([12.0, -4.0, 0.3])
    dv = np.array([0.05, -0.02, 0.01])  # δv̂ fed back: v ← v − δv̂
    p = _t_of(v) @ p_mod @ _t_of(v).T
    p = 0.5 * (p + p.T)  # exactly symmetric, as the filter's
    j = _t_of(v - dv) @ np.linalg.inv(_t_of(v))
    expect = j @ p @ j.T
    dx = np.zeros(NX)
    dx[IV:IV + 3] = dv
    got = p.copy()
    _velocity_reset(got, dx)
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-12 * np.abs(expect).max())
    np.testing.assert_array_equal(got, got.T)
    # nothing fed back in velocity: nothing changes
    dx[IV:IV + 3] = 0.0
    dx[IA] = 0.01
    same = p.copy()
    _velocity_reset(same, dx)
    np.testing.assert_array_equal(same, p)


def _modified_reference(cfg, p0, vel_before, vel_after, c_mid, dt_cov, r_vel):
    """Covariance (standard state, 15 core states) of the modified-model filter along the
    filter's velocities: vel_before[k]/vel_after[k] (NED) before/after the k-th update,
    c_mid[k] the filter's body-to-NED matrix in the middle of the k-th interval."""
    n = 15
    r, dvi, ph, bg, ba = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
    qg, qa = cfg.bias_rw_psd()
    q = np.zeros((n, n))
    q[dvi, dvi] = np.diag(np.asarray(cfg.accel_vrw) ** 2)
    q[ph, ph] = np.diag(np.asarray(cfg.gyro_arw) ** 2)
    q[bg, bg] = np.diag(qg)
    q[ba, ba] = np.diag(qa)
    g = np.array([0.0, 0.0, 9.79])

    def t_of(v):
        t = np.eye(n)
        t[dvi, ph] = _skew(v)
        return t

    def vanloan(f, qc, h):
        big = np.zeros((2 * n, 2 * n))
        big[:n, :n], big[:n, n:], big[n:, n:] = f, qc, -f.T
        e = expm(big * h)
        return e[:n, :n], e[:n, n:] @ e[:n, :n].T

    pm = np.linalg.inv(t_of(np.zeros(3))) @ p0 @ np.linalg.inv(t_of(np.zeros(3))).T
    v_prev = np.zeros(3)
    sig = []
    for k in range(len(vel_before)):
        vm = 0.5 * (v_prev + vel_before[k])  # the velocity at the interval's middle
        c_bn = c_mid[k]
        f = np.zeros((n, n))
        f[r, dvi] = np.eye(3)
        f[r, ph] = _skew(vm)
        f[dvi, ph] = -_skew(g)
        f[dvi, ba] = c_bn
        f[dvi, bg] = _skew(vm) @ c_bn
        f[ph, bg] = -c_bn
        # the process noise enters through the same couplings (G Q Gᵀ): gyro noise also drives δV
        gm = np.zeros((n, n))
        gm[dvi, dvi] = c_bn
        gm[ph, ph] = -c_bn
        gm[dvi, ph] = _skew(vm) @ c_bn
        gm[bg, bg] = np.eye(3)
        gm[ba, ba] = np.eye(3)
        phi, qd = vanloan(f, gm @ q @ gm.T, dt_cov)
        pm = phi @ pm @ phi.T + qd
        h = np.zeros((3, n))
        h[:, dvi] = np.eye(3)
        h[:, ph] = _skew(vel_before[k])
        s = h @ pm @ h.T + r_vel * np.eye(3)
        pm = pm - pm @ h.T @ np.linalg.solve(s, h @ pm)
        v_prev = vel_after[k]
        ps = t_of(vel_after[k]) @ pm @ t_of(vel_after[k]).T  # back to the standard state
        sig.append(np.sqrt(np.diag(ps)))
    return np.array(sig)


@pytest.mark.parametrize("reset", [True, False])
def test_filter_covariance_follows_the_modified_model(reset):
    """4 s of 3.87 m/s² along a −15° heading from rest, gyro bias 3 °/s and accelerometer
    bias 0.5 m/s² per axis (true values; the filter starts from zero, 1σ 3 °/s and 50 mg),
    GNSS velocity at 5 Hz without noise (0.05 m/s assumed). With the reset the heading and
    velocity σ agree with the modified-model filter within 1 % (Earth rate, Coriolis and
    the heading-σ Jacobian are left out of the reference) and the z-gyro-bias σ within
    0.3 %; without it the z-gyro-bias σ departs by more than 1 % (measured: 1.6 %)."""
    psi, a, g0 = -15.0 * D2R, 3.87, 9.79
    c_bn = rot.euler_to_dcm(0.0, 0.0, psi)
    bg_true, ba_true = np.full(3, 3.0 * D2R), np.full(3, 0.5)
    dt, dt_cov, t_end = 0.01, 0.2, 4.0
    cfg = EKFConfig(gyro_arw=5.8e-4, accel_vrw=3.3e-3, gyro_bias_sigma0=3.0 * D2R, accel_bias_sigma0=0.49,
                    gyro_bias_instability=0.0, accel_bias_instability=0.0, gyro_bias_rrw=1.7e-5,
                    accel_bias_rrw=2.8e-4, init_pos_sigma=5.0, init_vel_sigma=0.1, gnss_pos_gm_sigma=0.0,
                    gnss_vel_white=0.05, gnss_vel_gm_sigma=0.0, gnss_vel_gm_tau=0.0, cov_rate_hz=1.0 / dt_cov,
                    aids=("gnss_vel",), gate_prob=1.0, velocity_reset=reset, earth="wgs84")
    lat0, lon0 = -32.8 * D2R, -68.8 * D2R
    init = InitialState(t=0.0, lat=lat0, lon=lon0, alt=700.0, vel=np.zeros(3),
                        q=np.asarray(rot.euler_to_quat(0.0, 0.0, psi)))
    nf = NavFilter(init, cfg, att_sigma=np.array([1.0, 1.0, 2.0]) * D2R)
    p0 = nf.P[:15, :15].copy()
    m = int(round(t_end / dt))
    f_b = np.array([a, 0.0, -g0])  # level, straight: the body rate is the Earth's, ignored
    dth = np.tile(bg_true * dt, (m, 1))
    dvv = np.tile((f_b + ba_true) * dt, (m, 1))
    t = dt * np.arange(1, m + 1)
    k_fix = np.round(t / dt_cov, 6) % 1.0 == 0.0
    gvel = np.full((m, 3), np.nan)
    gvel[k_fix] = np.outer(a * t[k_fix], c_bn[:, 0])
    # one interval at a time: the velocity just before each update is the filter's own
    # linearisation point (its mechanisation of the bias-corrupted increments)
    n_int = int(round(dt_cov / dt))
    vel_before, vel_after, sig_f, bsig_f, c_mid = [], [], [], [], []
    q_prev = nf.x[6:10].copy()
    for j in range(0, m, n_int):
        nf.process(np.full(n_int - 1, dt), dth[j:j + n_int - 1], dvv[j:j + n_int - 1])
        v_pre = nf.x[3:6].copy()
        c_mid.append(0.5 * (rot.quat_to_dcm(q_prev) + rot.quat_to_dcm(nf.x[6:10].copy())))
        out = nf.process(np.full(1, dt), dth[j + n_int - 1:j + n_int], dvv[j + n_int - 1:j + n_int],
                         {"gnss_vel": gvel[j + n_int - 1:j + n_int]})
        # the last epoch's own increment, from its neighbour (constant specific force)
        vel_before.append(v_pre + (v_pre - vel_after[-1]) / (n_int - 1) if vel_after else v_pre * n_int / (n_int - 1))
        vel_after.append(out.nav[0, 3:6].copy())
        q_prev = out.nav[0, 6:10].copy()
        sig_f.append(out.sigma[0])
        bsig_f.append(out.bias_sigma[0])
    vel_before, vel_after = np.array(vel_before), np.array(vel_after)
    sig_f, bsig_f = np.array(sig_f), np.array(bsig_f)
    ref = _modified_reference(cfg, p0, vel_before, vel_after, c_mid, dt_cov, 0.05**2)
    heading_f, heading_r = np.degrees(sig_f[:, 8]), np.degrees(ref[:, 8])  # level: heading error = φ_D
    bgz_f, bgz_r = bsig_f[:, 2], ref[:, 11]
    vel_f, vel_r = sig_f[:, 3:6], ref[:, 3:6]
    dev_h = np.max(np.abs(heading_f / heading_r - 1.0))
    dev_b = np.max(np.abs(bgz_f / bgz_r - 1.0))
    dev_v = np.max(np.abs(vel_f / vel_r - 1.0))
    print(f"\nreset={reset}: heading σ at 4 s {heading_f[-1]:.3f}° (modified model {heading_r[-1]:.3f}°), "
          f"z-gyro-bias σ {math.degrees(bgz_f[-1]):.4f} / {math.degrees(bgz_r[-1]):.4f} °/s; max relative "
          f"difference heading {dev_h:.4f}, z-gyro bias {dev_b:.4f}, velocity {dev_v:.4f}")
    if reset:
        assert dev_h < 0.01 and dev_v < 0.01
        assert dev_b < 0.003
    else:  # the specific-force coupling carries the unestimated accelerometer bias
        assert dev_b > 0.01


def test_no_reset_without_gnss():
    """Without GNSS the velocity is not re-referenced to anything: the specific-force
    linearisation stands and the option changes nothing (a barometer-aided coast, its
    feedbacks carry velocity corrections through the correlations)."""
    psi = 30.0 * D2R
    c_bn = rot.euler_to_dcm(0.0, 0.0, psi)
    dt, m = 0.01, 1000
    rng = np.random.default_rng(5)
    f_b = np.array([0.5, 0.2, -9.8])
    dth = np.tile(np.array([1e-3, -2e-3, 5e-3]) * dt, (m, 1)) + rng.normal(0, 1e-5, (m, 3))
    dvv = np.tile(f_b * dt, (m, 1)) + rng.normal(0, 1e-3, (m, 3))
    baro = 700.0 + rng.normal(0, 0.3, m)
    runs = []
    for reset in (True, False):
        cfg = EKFConfig(aids=("baro",), velocity_reset=reset)
        init = InitialState(t=0.0, lat=0.8, lon=0.2, alt=700.0, vel=c_bn @ np.array([15.0, 0.0, 0.0]),
                            q=np.asarray(rot.euler_to_quat(0.0, 0.0, psi)))
        nf = NavFilter(init, cfg)
        out = nf.process(np.full(m, dt), dth, dvv, {"baro_alt": baro})
        assert out.n_updates[AIDS.index("baro")] > 0
        runs.append((nf.P.copy(), out.nav.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
