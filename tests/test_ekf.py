"""Aided navigation filter (nav/ekf/) and alignment (nav/align.py) against
independent truths.

Truths used here, none produced by the filter:

* a turntable at rest (closed-form exact increments of the Earth rate seen by a level
  block indexed through four headings, specific force −g), with constant injected biases;
* a 1 h airborne flight of the trajectory generator (``redins.sim.trajectory``: analytic
  kinematics, exact Simpson increments) with the simulator's GNSS, barometer and
  magnetometer models (``redins.sim.aiding``). The IMU errors are drawn here to match the
  filter's own model (white noise + random-walk bias with a random turn-on value, on the
  fused 3-axis output), and the aid models are configured to the filter's error models
  (GNSS: Gauss-Markov + white position, white velocity; baro: random offset, weather
  Gauss-Markov drift, white noise; magnetometer: hard iron + white noise, WMM field), so
  that NEES/NIS test the filter's consistency, not a model mismatch;
* χ² distributions for the NEES/NIS bounds, stated next to each check.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.stats import chi2

from redins.core import baro, earth
from redins.core import rotations as rot
from redins.nav.align import gnss_alignment, static_alignment
from redins.nav.chain import InitialState
from redins.nav.ekf import AIDS, EKFConfig, NavFilter, att_sigma_to_phi_cov
from redins.sim import aiding
from redins.sim.scenario import Airframe, Route, Scenario, Start, Waypoint, Wind
from redins.sim.trajectory import TrajectoryGenerator, TruthChunk

D2R = math.pi / 180.0
G0 = 9.80665
LAT0, LON0 = math.radians(47.975), math.radians(47.9)
RATE = 100.0
DT = 1.0 / RATE


def _ned_error(nav, lat, lon, alt):
    """Estimate − truth in NED metres (m,3) for nav rows (lat, lon rad, alt m)."""
    rm, rn = earth.radii_array(lat)
    e = np.empty((nav.shape[0], 3))
    e[:, 0] = (nav[:, 0] - lat) * (rm + alt)
    e[:, 1] = (nav[:, 1] - lon) * (rn + alt) * np.cos(lat)
    e[:, 2] = -(nav[:, 2] - alt)
    return e


def _euler_error(q_est, q_true):
    """Estimate − truth of (roll, pitch, heading), rad, heading wrapped: what sigma[:, 6:9]
    describes (the NED attitude error φ goes with the full covariance instead)."""
    d = rot.quat_to_euler_array(np.ascontiguousarray(q_est)) - rot.quat_to_euler_array(np.ascontiguousarray(q_true))
    d[:, 2] = rot.wrap_pi(d[:, 2])
    return d


def _perturbed_init(rng, t, lat, lon, alt, vel, q, cfg):
    """An InitialState whose errors are drawn from the filter's initial covariance."""
    rm, rn = earth.radii(lat)
    er = np.asarray(cfg.init_pos_sigma) * rng.standard_normal(3)
    ev = np.asarray(cfg.init_vel_sigma) * rng.standard_normal(3)
    ephi = np.linalg.cholesky(att_sigma_to_phi_cov(q, cfg.init_att_sigma)) @ rng.standard_normal(3)
    q_est = rot.quat_mul(rot.rotvec_to_quat(-ephi), np.asarray(q))  # q_true = q(φ)∘q_est
    return InitialState(t, lat + er[0] / (rm + alt), lon + er[1] / ((rn + alt) * math.cos(lat)),
                        alt - er[2], np.asarray(vel) + ev, q_est)


# =====================================================================================
# (a) turntable at rest: bias estimates converge to the injected values
# =====================================================================================


def _turntable(duration=1200.0, psi0=20.0 * D2R, alt=120.0):
    """Exact increments of a level block at rest indexed through headings 90° apart:
    120 s dwell, 15 s turn at 6°/s about the local vertical. Returns t, dθ, dv, q_true."""
    m = int(duration * RATE)
    t = np.arange(1, m + 1) * DT
    dwell, turn, rr = 120.0, 15.0, 6.0 * D2R
    rate = np.where(np.mod(t - DT / 2, dwell + turn) > dwell, rr, 0.0)
    dpsi = rate * DT
    psi = psi0 + np.cumsum(dpsi)
    psi_prev = psi - dpsi
    a = earth.OMEGA_E * math.cos(LAT0)
    c = -earth.OMEGA_E * math.sin(LAT0)
    r_safe = np.where(rate > 0, rate, 1.0)
    # ∫ R_z(ψ)ᵀ ω_ie^n dt over each epoch, closed form for constant turn rate
    dx = np.where(rate > 0, a * (np.sin(psi) - np.sin(psi_prev)) / r_safe, a * np.cos(psi) * DT)
    dy = np.where(rate > 0, a * (np.cos(psi) - np.cos(psi_prev)) / r_safe, -a * np.sin(psi) * DT)
    dth = np.stack([dx, dy, c * DT + dpsi], axis=1)
    dv = np.tile([0.0, 0.0, -earth.gravity(LAT0, alt) * DT], (m, 1))
    q = rot.euler_to_quat_array(np.zeros(m), np.zeros(m), psi)
    return t, dth, dv, q, alt


def _turntable_aids(rng, t, q, alt, cfg, b_field_ut, hard_iron_ut):
    m = t.size
    gp = np.full((m, 3), np.nan)
    gv = np.full((m, 3), np.nan)
    k = np.arange(int(RATE) - 1, m, int(RATE))  # GNSS at 1 Hz
    rm, rn = earth.radii(LAT0)
    e = rng.standard_normal((k.size, 3)) * np.asarray(cfg.gnss_pos_white)
    gp[k, 0] = LAT0 + e[:, 0] / (rm + alt)
    gp[k, 1] = LON0 + e[:, 1] / ((rn + alt) * math.cos(LAT0))
    gp[k, 2] = alt - e[:, 2]
    gv[k] = rng.standard_normal((k.size, 3)) * np.asarray(cfg.gnss_vel_white)
    mag = np.full((m, 3), np.nan)
    km = np.arange(9, m, 10)  # magnetometer at 10 Hz
    cbn = aiding.quat_to_dcm(q[km])
    mag[km] = (np.einsum("kji,j->ki", cbn, b_field_ut) + hard_iron_ut
               + cfg.mag_sigma * 1e6 * rng.standard_normal((km.size, 3)))
    return {"gnss_pos": gp, "gnss_vel": gv, "mag": mag}


def test_turntable_bias_estimates_converge_to_injected_values():
    t, dth, dv, q_true, alt = _turntable()
    m = t.size
    b_field = np.array([20.0, 1.5, 45.0])  # µT, NED (declination 4.3°, inclination 66°)
    cfg = EKFConfig(aids=("gnss_pos", "gnss_vel", "mag"), gnss_pos_gm_sigma=0.0,
                    gnss_vel_gm_sigma=0.0, mag_field_ned=tuple(b_field * 1e-6),
                    declination_sigma0=0.0, init_att_sigma=(0.5 * D2R, 0.5 * D2R, 3.0 * D2R))
    rng = np.random.default_rng(7)
    bg = np.array([60.0, -45.0, 80.0]) * D2R / 3600.0  # rad/s (σ0 = 100 °/h)
    ba = np.array([1.5, -2.0, 1.0]) * 1e-3 * G0  # m/s² (σ0 = 2 mg)
    hard_iron = np.array([0.4, -0.3, 0.2])  # µT
    dth_m = dth + bg * DT + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv_m = dv + ba * DT + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    aids = _turntable_aids(rng, t, q_true, alt, cfg, b_field, hard_iron)
    init = InitialState(0.0, LAT0, LON0, alt, np.zeros(3),
                        rot.euler_to_quat(0.3 * D2R, -0.2 * D2R, 22.0 * D2R))
    nf = NavFilter(init, cfg)
    out = nf.process(np.full(m, DT), dth_m, dv_m, aids)
    est, sig = out.bias[-1], out.bias_sigma[-1]
    true = np.r_[bg, ba]
    sig0 = np.r_[cfg.gyro_bias_sigma0, cfg.accel_bias_sigma0]
    z = (est - true) / sig
    print("\nturntable 20 min: bias error / σ =", np.round(z, 2))
    print("  σ / σ0 =", np.round(sig / sig0, 3))
    print("  gyro bias est °/h", np.round(est[:3] / D2R * 3600, 2), "true", np.round(bg / D2R * 3600, 2))
    print("  accel bias est mg", np.round(est[3:] / G0 * 1e3, 3), "true", np.round(ba / G0 * 1e3, 3))
    hi = nf.state().hard_iron_t * 1e6
    hi_sig = np.sqrt(np.diag(nf.covariance())[16:19]) * 1e-3
    print("  hard iron µT", np.round(hi, 3), "±", np.round(hi_sig, 3), "true", hard_iron)
    assert np.all(np.abs(z) < 3.0)
    assert np.all(sig < 0.1 * sig0)  # converged: at least ten times below the prior
    # the horizontal hard iron rotates with the table: observable
    assert np.all(np.abs(hi[:2] - hard_iron[:2]) < 3.0 * hi_sig[:2])
    assert np.all(hi_sig[:2] < 0.1)
    # attitude against the truth at the end
    de = _euler_error(out.nav[-1:, 6:10], q_true[-1:])[0]
    print("  roll/pitch/heading error deg", np.round(np.degrees(de), 4), "σ", np.round(np.degrees(out.sigma[-1, 6:9]), 4))
    assert np.all(np.abs(de) < 3.0 * out.sigma[-1, 6:9])


def test_shift_bias_keeps_the_estimate_consistent_after_a_fused_bias_step():
    """Fault management excludes a sensor at 600 s: the fused gyro/accel bias jumps by a
    known amount; shift_bias moves the estimate with it and the filter stays within 3σ."""
    t, dth, dv, q_true, alt = _turntable()
    m = t.size
    b_field = np.array([20.0, 1.5, 45.0])
    cfg = EKFConfig(aids=("gnss_pos", "gnss_vel", "mag"), gnss_pos_gm_sigma=0.0,
                    gnss_vel_gm_sigma=0.0, mag_field_ned=tuple(b_field * 1e-6), declination_sigma0=0.0)
    rng = np.random.default_rng(11)
    bg = np.array([30.0, 50.0, -40.0]) * D2R / 3600.0
    ba = np.array([-1.0, 0.5, 2.0]) * 1e-3 * G0
    step_g = np.array([200.0, -150.0, 120.0]) * D2R / 3600.0  # jump of the fused bias
    step_a = np.array([5.0, -4.0, 3.0]) * 1e-3 * G0
    half = m // 2
    bgt = np.where(np.arange(m)[:, None] < half, bg, bg + step_g)
    bat = np.where(np.arange(m)[:, None] < half, ba, ba + step_a)
    dth_m = dth + bgt * DT + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv_m = dv + bat * DT + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    aids = _turntable_aids(rng, t, q_true, alt, cfg, b_field, np.zeros(3))
    init = InitialState(0.0, LAT0, LON0, alt, np.zeros(3), q_true[0])
    nf = NavFilter(init, cfg)
    first = nf.process(np.full(half, DT), dth_m[:half], dv_m[:half], {k: v[:half] for k, v in aids.items()})
    before = first.bias[-1].copy()
    # the step is known to fault management up to 10 % (its residual uncertainty)
    extra = np.r_[(0.1 * step_g) ** 2, (0.1 * step_a) ** 2]
    nf.shift_bias(step_g, step_a, extra)
    bg_s, _, ba_s, _ = nf.bias_estimate()
    assert np.allclose(bg_s, before[:3] + step_g) and np.allclose(ba_s, before[3:] + step_a)
    rest = nf.process(np.full(m - half, DT), dth_m[half:], dv_m[half:], {k: v[half:] for k, v in aids.items()})
    z_after_shift = (rest.bias[0] - np.r_[bg + step_g, ba + step_a]) / rest.bias_sigma[0]
    z_end = (rest.bias[-1] - np.r_[bg + step_g, ba + step_a]) / rest.bias_sigma[-1]
    print("\nshift_bias: z right after", np.round(z_after_shift, 2), " at the end", np.round(z_end, 2))
    assert np.all(np.abs(z_after_shift) < 3.0)
    assert np.all(np.abs(z_end) < 3.0)
    # control: the same data without telling the filter — its bias estimate is far off
    nf2 = NavFilter(init, cfg)
    nf2.process(np.full(half, DT), dth_m[:half], dv_m[:half], {k: v[:half] for k, v in aids.items()})
    ctl = nf2.process(np.full(10, DT), dth_m[half:half + 10], dv_m[half:half + 10],
                      {k: v[half:half + 10] for k, v in aids.items()})
    z_ctl = (ctl.bias[0] - np.r_[bg + step_g, ba + step_a]) / ctl.bias_sigma[0]
    print("  control without shift_bias: z", np.round(z_ctl, 1))
    assert np.all(np.abs(z_ctl) > 3.0)


def test_gnss_outlier_is_gated_and_counted():
    t, dth, dv, q_true, alt = _turntable(duration=300.0)
    m = t.size
    cfg = EKFConfig(aids=("gnss_pos", "gnss_vel"), gnss_pos_gm_sigma=0.0, gnss_vel_gm_sigma=0.0)
    rng = np.random.default_rng(3)
    aids = _turntable_aids(rng, t, q_true, alt, cfg, np.array([20.0, 0.0, 45.0]), np.zeros(3))
    del aids["mag"]
    k_bad = 200 * int(RATE) - 1  # the fix at t = 200 s jumps 60 m north
    aids["gnss_pos"][k_bad, 0] += 60.0 / earth.radii(LAT0)[0]
    init = InitialState(0.0, LAT0, LON0, alt, np.zeros(3), q_true[0])
    out = NavFilter(init, cfg).process(np.full(m, DT), dth, dv, aids)
    i_pos = AIDS.index("gnss_pos")
    print("\noutlier: NIS", round(float(out.nis[k_bad, i_pos]), 1), "rejects", out.n_rejects[i_pos],
          "updates", out.n_updates[i_pos])
    assert out.nis[k_bad, i_pos] > chi2.ppf(0.9999, 3)
    assert out.n_rejects[i_pos] == 1
    assert out.n_updates[i_pos] == 299
    e = _ned_error(out.nav[k_bad:k_bad + 1], LAT0, LON0, alt)[0]
    assert abs(e[0]) < 3.0 * out.sigma[k_bad, 0]  # the solution did not follow the outlier


# =====================================================================================
# (b)-(d) one-hour flight, Monte Carlo over sensor-error draws
# =====================================================================================

N_RUNS = 8
OUTAGE = (2400.0, 2520.0)  # s, GNSS dark (inclusive start, exclusive end)
H_REF = 1000.0  # m, altitude used to convert the barometer's pressure figures to metres


def _flight_scenario() -> Scenario:
    """1 h airborne flight in the paper's area: a 4-leg circuit flown repeatedly, with
    climbs/descents between 800 and 1200 m, speeds 30-35 m/s, 20° bank turns, 4 m/s wind."""
    return Scenario(
        name="ekf-1h", seed=3,
        start=Start(lat=47.975, lon=47.9, alt=800.0, heading_deg=20.0, speed=30.0),
        airframe=Airframe(max_turn_rate_dps=6.0, max_bank_deg=30.0, max_accel=0.6),
        route=Route(waypoints=[Waypoint(lat=48.02, lon=47.95, alt=1000.0, speed=30.0),
                               Waypoint(lat=48.02, lon=47.80, alt=1200.0, speed=35.0),
                               Waypoint(lat=47.95, lon=47.80, alt=900.0, speed=30.0),
                               Waypoint(lat=47.95, lon=47.95, alt=800.0, speed=32.0)], repeat=10),
        wind=Wind(speed=4.0, from_deg=270.0), duration=3600.0)


def _aid_configs():
    bcfg = aiding.BarometerConfig(rate_hz=50.0, noise_pa=1.2, resolution_pa=0.0, bias_sigma_pa=20.0,
                                  temp_coeff_pa_per_k=0.0, weather_model="gauss_markov",
                                  weather_sigma_hpa=5.0, weather_tau_h=48.0)
    mcfg = aiding.MagnetometerConfig(rate_hz=50.0, noise_ut=0.35, resolution_ut=0.0,
                                     hard_iron_sigma_ut=1.0, soft_iron_sigma=0.0)
    gcfg = aiding.GnssConfig(rate_hz=5.0, pos_sigma_m=(2.0, 2.0, 4.0), pos_tau_s=120.0,
                             pos_white_m=(0.5, 0.5, 1.0), vel_sigma_mps=0.0, vel_white_mps=(0.05, 0.05, 0.1))
    return bcfg, mcfg, gcfg


def _flight_filter_config(bcfg, mcfg, gcfg) -> EKFConfig:
    """The filter tuned to the simulated error models (the baro's Pa figures converted at
    H_REF with the ISA: dh/dp and the p/p0 factor of a sea-level pressure change)."""
    p_ref = baro.pressure_from_altitude(H_REF)
    m_per_pa = 1.0 / (baro.pressure_from_altitude(H_REF - 0.5) - baro.pressure_from_altitude(H_REF + 0.5))
    weather_rw_pa = bcfg.weather_sigma_hpa * 100.0 * math.sqrt(2.0 / (bcfg.weather_tau_h * 3600.0))
    return EKFConfig(
        aids=("gnss_pos", "gnss_vel", "baro", "mag"),
        gnss_pos_gm_sigma=gcfg.pos_sigma_m, gnss_pos_gm_tau=gcfg.pos_tau_s, gnss_pos_white=gcfg.pos_white_m,
        gnss_vel_white=gcfg.vel_white_mps, gnss_vel_gm_sigma=0.0,
        baro_sigma=bcfg.noise_pa * m_per_pa, baro_bias_sigma0=bcfg.bias_sigma_pa * m_per_pa,
        baro_bias_rw=weather_rw_pa * m_per_pa * p_ref / baro.P0_STD,
        mag_sigma=mcfg.noise_ut[0] * 1e-6, hard_iron_sigma0=mcfg.hard_iron_sigma_ut * 1e-6,
        declination_sigma0=0.05 * D2R,  # the filter's WMM is evaluated every 2 km
        init_pos_sigma=(3.0, 3.0, 5.0), init_vel_sigma=(0.3, 0.3, 0.3),
        init_att_sigma=(1.0 * D2R, 1.0 * D2R, 3.0 * D2R))


@pytest.fixture(scope="module")
def flight_truth():
    gen = TrajectoryGenerator(_flight_scenario())
    tr = TruthChunk.concatenate(list(gen.chunks(RATE, 600.0)))
    return gen.initial_state(), tr


def _sim_aids(tr, rng, bcfg, mcfg, gcfg, outages):
    r_mag, r_baro, r_gnss = rng.spawn(3)
    tc = aiding.TruthChunk(t=tr.t, lat=tr.lat, lon=tr.lon, alt=tr.alt, vel_ned=tr.vel_ned, q=tr.q)
    mg = aiding.to_log_columns(tr.t, aiding.Magnetometer(mcfg, r_mag, decimal_year0=2026.0).step(tc))
    bs = aiding.Barometer(bcfg, r_baro).step(tc)
    bs = {"t": bs["t"], "baro_alt": baro.altitude_from_pressure(bs["baro_p"])}  # ISA, N = 0
    bs = aiding.to_log_columns(tr.t, bs)
    gs = aiding.to_log_columns(tr.t, aiding.GnssReceiver(gcfg, r_gnss, outages=outages).step(tc))
    return {"baro_alt": bs["baro_alt"],
            "mag": np.stack([mg["mag_x"], mg["mag_y"], mg["mag_z"]], axis=1),
            "gnss_pos": np.stack([np.radians(gs["gnss_lat"]), np.radians(gs["gnss_lon"]), gs["gnss_alt"]], axis=1),
            "gnss_vel": np.stack([gs["gnss_vn"], gs["gnss_ve"], gs["gnss_vd"]], axis=1)}


def _one_flight(s0, tr, cfg, seed, bcfg, mcfg, gcfg):
    m = len(tr)
    rng = np.random.default_rng(seed)
    r_imu, r_aid, r_init = rng.spawn(3)
    qg, qa = cfg.bias_rw_psd()
    w = r_imu.standard_normal((m, 12))
    bg = np.asarray(cfg.gyro_bias_sigma0) * r_init.standard_normal(3) + np.cumsum(np.sqrt(qg * DT) * w[:, 6:9], axis=0)
    ba = np.asarray(cfg.accel_bias_sigma0) * r_init.standard_normal(3) + np.cumsum(np.sqrt(qa * DT) * w[:, 9:12], axis=0)
    dth = tr.dtheta + bg * DT + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * w[:, 0:3]
    dv = tr.dv + ba * DT + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * w[:, 3:6]
    aids = _sim_aids(tr, r_aid, bcfg, mcfg, gcfg, [OUTAGE])
    init = _perturbed_init(r_init, 0.0, s0.lat, s0.lon, s0.alt, s0.vel_ned, s0.q, cfg)
    nf = NavFilter(init, cfg)
    nb = int(RATE)  # 1 s blocks: the full covariance at every whole second, for the NEES
    K = m // nb
    nav = np.empty((m, 10))
    sig = np.empty((m, 9))
    nis = np.empty((m, len(AIDS)))
    P9 = np.empty((K, 9, 9))
    t_filter = 0.0
    for j in range(K):
        sl = slice(j * nb, (j + 1) * nb)
        t0 = time.perf_counter()
        b = nf.process(np.full(nb, DT), dth[sl], dv[sl], {k: v[sl] for k, v in aids.items()})
        t_filter += time.perf_counter() - t0
        nav[sl], sig[sl], nis[sl] = b.nav, b.sigma, b.nis
        P9[j] = nf.covariance()[:9, :9]
    err = np.empty((m, 9))
    err[:, 0:3] = _ned_error(nav, tr.lat, tr.lon, tr.alt)
    err[:, 3:6] = nav[:, 3:6] - tr.vel_ned
    err[:, 6:9] = _euler_error(nav[:, 6:10], tr.q)
    e1 = err[nb - 1::nb].copy()
    e1[:, 6:9] = rot.attitude_error_array(nav[nb - 1::nb, 6:10], tr.q[nb - 1::nb])  # φ for the NEES
    nees = np.einsum("ki,ki->k", e1, np.linalg.solve(P9, e1[:, :, None])[:, :, 0])
    return {"nees": nees, "err": err, "sig": sig, "nis": nis, "counts": nf.counts,
            "us_per_epoch": t_filter / m * 1e6}


@pytest.fixture(scope="module")
def flight_runs(flight_truth):
    s0, tr = flight_truth
    bcfg, mcfg, gcfg = _aid_configs()
    cfg = _flight_filter_config(bcfg, mcfg, gcfg)
    return [_one_flight(s0, tr, cfg, 100 + r, bcfg, mcfg, gcfg) for r in range(N_RUNS)]


def test_flight_nees_within_chi2_bounds(flight_runs):
    """Time-averaged 9-dof NEES (position, velocity, attitude at 1 Hz over 1 h) averaged
    over N_RUNS independent runs. Bound used: successive NEES values of one run are
    correlated (GNSS Gauss-Markov errors, slowly decorrelating heading), so the honest
    95 % bound is the fully correlated one, χ²(9·N_RUNS)/N_RUNS — each run counts as one
    9-dof sample. The bound for independent 1 Hz samples is printed for reference."""
    per_run = np.array([r["nees"].mean() for r in flight_runs])
    mean = per_run.mean()
    lo, hi = chi2.ppf([0.025, 0.975], 9 * N_RUNS) / N_RUNS
    n_all = sum(r["nees"].size for r in flight_runs)
    lo_i, hi_i = chi2.ppf([0.025, 0.975], 9 * n_all) / n_all
    comp = np.mean([np.mean(r["err"][::100] ** 2 / r["sig"][::100] ** 2, axis=0) for r in flight_runs], axis=0)
    print(f"\nNEES per run {np.round(per_run, 2)}; mean {mean:.3f}; 95 % bound (correlated) "
          f"[{lo:.2f}, {hi:.2f}], (independent samples) [{lo_i:.3f}, {hi_i:.3f}]")
    print("  mean e²/σ² per output component (n e d vn ve vd roll pitch heading):", np.round(comp, 2))
    assert lo < mean < hi
    # no single run wildly inconsistent either: each within the 99.9 % band of one sample
    lo1, hi1 = chi2.ppf([0.0005, 0.9995], 9)
    assert np.all((per_run > lo1) & (per_run < hi1))


def test_flight_innovations_consistent(flight_runs):
    """Mean NIS per aid over all runs against χ²(dof·N)/N, N = number of innovations:
    for a consistent filter the innovations are white, so the samples are independent.
    99 % two-sided bounds (four aids tested)."""
    dof = {"gnss_pos": 3, "gnss_vel": 3, "baro": 1, "mag": 1}
    for aid, d in dof.items():
        i = AIDS.index(aid)
        v = np.concatenate([r["nis"][:, i] for r in flight_runs])
        v = v[np.isfinite(v)]
        n = v.size
        lo, hi = chi2.ppf([0.005, 0.995], d * n) / n
        upd = sum(r["counts"][aid][0] for r in flight_runs)
        rej = sum(r["counts"][aid][1] for r in flight_runs)
        exp_rej = n * (1 - 0.9999)
        print(f"\n{aid}: mean NIS {v.mean():.4f} (dof {d}, N {n}) bound [{lo:.4f}, {hi:.4f}]; "
              f"updates {upd}, rejects {rej} (expected ≈ {exp_rej:.1f})", end="")
        assert lo < v.mean() < hi
        assert rej < 5 * exp_rej + 10
    print()


def test_gnss_outage_covariance_grows_and_bounds_the_error(flight_runs, flight_truth):
    _, tr = flight_truth
    t = tr.t
    inside = (t >= OUTAGE[0]) & (t < OUTAGE[1])
    sec = inside & (np.abs(np.mod(t + 1e-9, 1.0)) < 1e-6)  # whole seconds during the outage
    frac_in, grow = [], []
    for r in flight_runs:
        sh = np.hypot(r["sig"][:, 0], r["sig"][:, 1])
        s1 = sh[sec]
        grow.append(np.all(np.diff(s1[1:]) > 0.0))  # from the first second after the last fix
        ok = (np.abs(r["err"][inside, 0]) <= 3 * r["sig"][inside, 0]) & \
             (np.abs(r["err"][inside, 1]) <= 3 * r["sig"][inside, 1])
        frac_in.append(ok.mean())
        r["_outage"] = (s1[0], s1[-1], np.hypot(r["err"][inside, 0], r["err"][inside, 1]).max())
    frac = float(np.mean(frac_in))
    for r in flight_runs:
        a, b, emax = r["_outage"]
        print(f"\noutage: σ_h {a:.2f} → {b:.2f} m, max |e_h| {emax:.2f} m", end="")
    print(f"\n  horizontal error inside 3σ (n and e) in {100 * frac:.2f} % of outage epochs")
    assert all(grow)
    assert frac >= 0.99
    # after the outage the GNSS brings σ_h back down
    after = np.searchsorted(t, OUTAGE[1] + 60.0)
    for r in flight_runs:
        assert np.hypot(r["sig"][after, 0], r["sig"][after, 1]) < r["_outage"][1]


def test_flight_each_output_sigma_consistent(flight_runs):
    """Each output 1σ (n, e, d, vn, ve, vd, roll, pitch, heading) against its error:
    mean over runs of the time-averaged (e/σ)². Bound: fully correlated within a run
    (the GNSS position error alone has τ = 120 s), so χ²(N_RUNS)/N_RUNS, 99 % two-sided
    per component. The pooled fraction of epochs inside ±3σ is printed, not asserted: with
    a few tens of independent samples per run it varies between ≈ 98.8 and 100 % from one
    seed set to the next."""
    ratio = np.mean([np.mean(r["err"] ** 2 / r["sig"] ** 2, axis=0) for r in flight_runs], axis=0)
    frac = np.mean([np.mean(np.abs(r["err"]) <= 3 * r["sig"], axis=0) for r in flight_runs], axis=0)
    lo, hi = chi2.ppf([0.005, 0.995], N_RUNS) / N_RUNS
    print(f"\nmean (e/σ)² per component {np.round(ratio, 3)}, 99 % bound [{lo:.2f}, {hi:.2f}]")
    print("  inside 3σ per component (%):", np.round(100 * frac, 2))
    assert np.all((ratio > lo) & (ratio < hi))


def test_filter_speed_long_run(flight_truth):
    """(d) µs per epoch of the filter on the 1 h flight in one block and in 60 s blocks
    (printed only; bench/run.py times the chain)."""
    s0, tr = flight_truth
    bcfg, mcfg, gcfg = _aid_configs()
    cfg = _flight_filter_config(bcfg, mcfg, gcfg)
    rng = np.random.default_rng(5)
    m = len(tr)
    dth = tr.dtheta + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv = tr.dv + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    aids = _sim_aids(tr, rng, bcfg, mcfg, gcfg, [])
    init = InitialState(0.0, s0.lat, s0.lon, s0.alt, s0.vel_ned, s0.q)
    res = {}
    for blk in (m, 6000):
        best = np.inf
        for _ in range(2):
            nf = NavFilter(init, cfg)
            t0 = time.perf_counter()
            for j in range(0, m, blk):
                sl = slice(j, j + blk)
                out = nf.process(np.full(min(blk, m - j), DT), dth[sl], dv[sl], {k: v[sl] for k, v in aids.items()})
            best = min(best, time.perf_counter() - t0)
        res[blk] = best / m * 1e6
    print(f"\nfilter speed, 1 h at 100 Hz with GNSS 5 Hz + baro 50 Hz + mag 50 Hz: "
          f"{res[m]:.3f} µs/epoch (one block), {res[6000]:.3f} µs/epoch (60 s blocks)")
    e = _ned_error(out.nav[-1:], tr.lat[-1:], tr.lon[-1:], tr.alt[-1:])[0]
    assert np.all(np.abs(e) < 3 * out.sigma[-1, :3] + 1e-9)


# =====================================================================================
# alignment
# =====================================================================================


def test_static_alignment_sigma_matches_the_spread_of_errors():
    """Resting block, k = 60 s of data: roll/pitch errors (accelerometer bias + noise) and
    heading errors (magnetometer noise, hard iron, declination error) normalised by the
    returned σ over 60 independent draws: Σz² within the 99 % bounds of χ²(60)."""
    alt = 50.0
    q = rot.euler_to_quat(2.0 * D2R, -1.5 * D2R, 130.0 * D2R)
    cbn = rot.quat_to_dcm(q)
    f_true = cbn.T @ np.array([0.0, 0.0, -earth.gravity(LAT0, alt)])
    b_field = np.array([20.4, 3.45, 48.4])  # µT, NED
    decl_wmm = math.atan2(b_field[1], b_field[0])
    n, k = 60, 6000
    sba, vrw, smag, shi, sdec = 2e-3 * G0, 150e-6 * G0, 0.35, 1.0, 0.5 * D2R
    rng = np.random.default_rng(21)
    z = np.empty((n, 3))
    for i in range(n):
        ba = sba * rng.standard_normal(3)
        f = f_true + ba + vrw / math.sqrt(DT) * rng.standard_normal((k, 3))
        d_err = sdec * rng.standard_normal()  # the true field is rotated from the WMM
        b_true = rot.euler_to_dcm(0.0, 0.0, d_err) @ b_field
        mag = cbn.T @ b_true + shi * rng.standard_normal(3) + smag * rng.standard_normal((k // 5, 3))
        al = static_alignment(f, mag, dt=DT, declination=decl_wmm, accel_bias_sigma=sba, accel_vrw=vrw,
                              mag_noise=smag, mag_bias_sigma=shi, declination_sigma=sdec)
        r0, p0, h0 = rot.quat_to_euler(q)
        err = np.array([al.roll - r0, al.pitch - p0, math.remainder(al.heading - h0, 2 * math.pi)])
        z[i] = err / al.sigma
    s = np.sum(z**2, axis=0)
    lo, hi = chi2.ppf([0.005, 0.995], n)
    print(f"\nstatic alignment Σz² (roll, pitch, heading) = {np.round(s, 1)}, 99 % bounds [{lo:.1f}, {hi:.1f}];"
          f" σ = {np.round(np.degrees(al.sigma), 3)} deg")
    assert np.all((s > lo) & (s < hi))


def _gnss_window(tr, i_end, rng, sigma_v=0.05, n=6, step=20):
    """GNSS velocity samples (5 Hz from 100 Hz truth) ending at truth index i_end and the
    summed true body velocity increments over the same window."""
    idx = i_end - step * np.arange(n)[::-1]
    v = tr.vel_ned[idx] + sigma_v * rng.standard_normal((n, 3))
    dvb = tr.dv[idx[0] + 1:idx[-1] + 1].sum(axis=0)
    return tr.t[idx], v, dvb


def test_gnss_alignment_in_flight_then_filter_converges(flight_truth):
    s0, tr = flight_truth
    rng = np.random.default_rng(8)
    i0 = int(30.0 * RATE) - 1  # t = 30 s, straight climb-free leg at 30 m/s with wind
    t_w, v_w, dvb = _gnss_window(tr, i0, rng)
    al = gnss_alignment(t_w, v_w, dvb, vel_sigma=0.05, accel_bias_sigma=2e-3 * G0)
    r_t, p_t, h_t = tr.euler[i0]
    err = np.array([al.roll - r_t, al.pitch - p_t, math.remainder(al.heading - h_t, 2 * math.pi)])
    print(f"\ngnss alignment ({al.method}) error deg {np.round(np.degrees(err), 3)}, σ "
          f"{np.round(np.degrees(al.sigma), 3)}")
    assert np.all(np.abs(err) < 3 * al.sigma)
    al2 = gnss_alignment(t_w, v_w)  # no accelerometers: coordinated-turn relation
    err2 = np.array([al2.roll - r_t, al2.pitch - p_t])
    print(f"  without accelerometers ({al2.method}) roll/pitch error deg {np.round(np.degrees(err2), 2)}")
    assert np.all(np.abs(err2) < 3 * al2.sigma[:2])
    # start the filter from it: GNSS + baro + mag, 10 min
    bcfg, mcfg, gcfg = _aid_configs()
    cfg = _flight_filter_config(bcfg, mcfg, gcfg)
    m = int(600 * RATE)
    trs = tr.slice(i0 + 1, i0 + 1 + m)
    qg, qa = cfg.bias_rw_psd()
    bg = np.asarray(cfg.gyro_bias_sigma0) * rng.standard_normal(3)
    ba = np.asarray(cfg.accel_bias_sigma0) * rng.standard_normal(3)
    dth = trs.dtheta + bg * DT + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv = trs.dv + ba * DT + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    aids = _sim_aids(trs, rng, bcfg, mcfg, gcfg, [])
    rm, rn = earth.radii(tr.lat[i0])
    init = al.initial_state(tr.t[i0], tr.lat[i0] + 2.0 / rm, tr.lon[i0], tr.alt[i0] + 3.0, v_w[-1])
    nf = NavFilter(init, cfg, att_sigma=al.sigma)
    out = nf.process(np.full(m, DT), dth, dv, aids)
    phi = _euler_error(out.nav[:, 6:10], trs.q)
    s_h = out.sigma[:, 8]
    k60, kend = int(60 * RATE), m - 1
    print(f"  filter from it: heading σ {np.degrees(s_h[0]):.2f} → {np.degrees(s_h[k60]):.3f} (60 s) → "
          f"{np.degrees(s_h[kend]):.3f} deg; roll/pitch/heading error end {np.round(np.degrees(phi[kend]), 3)} deg")
    # a single run: its errors are correlated in time, so check states, not fractions —
    # after the first minute (heading converged from the 10° prior) and at the end
    assert np.all(np.abs(phi[k60]) < 3 * out.sigma[k60, 6:9])
    assert np.all(np.abs(phi[kend]) < 3 * out.sigma[kend, 6:9])
    assert s_h[k60] < 0.5 * D2R and s_h[kend] < 0.1 * D2R


def test_airspeed_aid_estimates_the_wind(flight_truth):
    """GNSS + airspeed (truth TAS + white noise): the wind states, started at zero,
    converge to the scenario's steady wind (4 m/s from the west = +4 m/s east) within 3σ.
    The default wind random walk is kept: with none, the early updates linearised about
    a wind 4 m/s off stay in the covariance for ever and the filter ends overconfident."""
    s0, tr = flight_truth
    m = int(1200 * RATE)
    trs = tr.slice(0, m)
    rng = np.random.default_rng(17)
    _, _, gcfg = _aid_configs()
    cfg = EKFConfig(aids=("gnss_pos", "gnss_vel", "airspeed"), gnss_pos_gm_sigma=gcfg.pos_sigma_m,
                    gnss_pos_white=gcfg.pos_white_m, gnss_vel_white=gcfg.vel_white_mps,
                    gnss_vel_gm_sigma=0.0, airspeed_sigma=0.5)
    dth = trs.dtheta + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv = trs.dv + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    aids = _sim_aids(trs, rng, *_aid_configs(), [])
    aids = {k: aids[k] for k in ("gnss_pos", "gnss_vel")}
    tas = np.full(m, np.nan)
    k = np.arange(4, m, 5)  # 20 Hz
    tas[k] = trs.airspeed[k] + 0.5 * rng.standard_normal(k.size)
    aids["airspeed"] = tas
    nf = NavFilter(InitialState(0.0, s0.lat, s0.lon, s0.alt, s0.vel_ned, s0.q), cfg)
    out = nf.process(np.full(m, DT), dth, dv, aids)
    w = nf.state().wind
    ws = np.sqrt(np.diag(nf.covariance())[20:22])
    w_true = trs.wind_ned[-1, :2]
    i_tas = AIDS.index("airspeed")
    nis = out.nis[:, i_tas]
    print(f"\nwind estimate {np.round(w, 3)} ± {np.round(ws, 3)} m/s, truth {np.round(w_true, 3)};"
          f" airspeed mean NIS {np.nanmean(nis):.3f} over {np.isfinite(nis).sum()} updates")
    assert np.all(np.abs(w - w_true) < 3 * ws)
    assert np.all(ws < 0.5)


def test_fused_imu_figures_match_monte_carlo_least_squares():
    """for_fused_imu scales each single-sensor figure by the LS noise factor of the
    geometry; truth: the sample spread of LS-fused random sensor errors (paper eq. 3
    pyramid, α = 28.7°, β = 45°, upright mounting)."""
    a, b = 28.7 * D2R, 45.0 * D2R
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    h = np.array([[ca * cb, ca * sb, sa], [-ca * cb, ca * sb, sa], [-ca * cb, -ca * sb, sa], [ca * cb, -ca * sb, sa]])
    mount = np.diag([1.0, -1.0, -1.0])

    class Sensor:  # the SI fields of a SensorParams
        white_density, bias_turn_on, bias_instability, rate_random_walk = 1e-4, 5e-4, 5e-5, 2e-7

    cfg = EKFConfig.for_fused_imu(Sensor, Sensor, h, h, mount, baro_sigma=0.2)
    rng = np.random.default_rng(2)
    z = rng.standard_normal((200000, 4))
    x_body = np.linalg.lstsq(h, z.T, rcond=None)[0].T @ mount.T
    emp = x_body.std(axis=0)
    print("\nLS noise factor, body x y z: empirical", np.round(emp, 4), "config",
          np.round(np.asarray(cfg.gyro_arw) / Sensor.white_density, 4))
    for name, base in (("gyro_arw", Sensor.white_density), ("accel_bias_sigma0", Sensor.bias_turn_on),
                       ("gyro_bias_instability", Sensor.bias_instability), ("accel_bias_rrw", Sensor.rate_random_walk)):
        assert np.allclose(np.asarray(getattr(cfg, name)) / base, emp, rtol=0.01)
    assert cfg.baro_sigma == 0.2
    ortho = EKFConfig.for_fused_imu(Sensor, Sensor, np.eye(3), np.eye(3))
    assert np.allclose(ortho.accel_vrw, Sensor.white_density)


# =====================================================================================
# accelerometer levelling (aid "level"): attitude reference without GNSS
# =====================================================================================


def _levelling_run(flight_truth, aids, with_tas, **cfg_kw):
    """30 min of the 1 h flight (20° bank turns, speed changes, 4 m/s wind), no GNSS:
    roll/pitch errors (deg, after the first 2 min) and their 1σ."""
    s0, tr = flight_truth
    m = int(1800 * RATE)
    trs = tr.slice(0, m)
    rng = np.random.default_rng(23)
    cfg = EKFConfig(aids=aids, **cfg_kw)
    dth = trs.dtheta + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv = trs.dv + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    aids_in = {}
    if with_tas:  # pitot at 20 Hz: truth TAS + white noise
        tas = np.full(m, np.nan)
        k = np.arange(4, m, 5)
        tas[k] = trs.airspeed[k] + 0.5 * rng.standard_normal(k.size)
        aids_in["airspeed"] = tas
    nf = NavFilter(_perturbed_init(rng, 0.0, s0.lat, s0.lon, s0.alt, s0.vel_ned, s0.q, cfg), cfg)
    out = nf.process(np.full(m, DT), dth, dv, aids_in)
    s = trs.t > 120.0
    err = np.degrees(_euler_error(out.nav[:, 6:10], trs.q))[s, :2]
    sig = np.degrees(out.sigma[:, 6:8])[s]
    return err, sig, nf.counts["level"]


@pytest.mark.parametrize("aids, with_tas", [(("level", "airspeed"), True), (("level",), False)])
def test_levelling_holds_roll_and_pitch_through_coordinated_turns(flight_truth, aids, with_tas):
    """With the centripetal term from the pitot airspeed, or without airspeed by skipping
    the turning intervals, levelling keeps roll and pitch within a few tenths of a degree
    from a 1° initial error, and the errors stay inside their 3σ."""
    err, sig, (n_upd, n_rej) = _levelling_run(flight_truth, aids, with_tas)
    rms = np.sqrt(np.mean(err**2, axis=0))
    out3 = np.mean(np.abs(err) > 3.0 * sig, axis=0)
    print(f"\nlevelling {aids}: roll RMS {rms[0]:.3f}° max {np.abs(err[:, 0]).max():.3f}°, pitch RMS "
          f"{rms[1]:.3f}° max {np.abs(err[:, 1]).max():.3f}°; beyond 3σ {out3}; {n_upd} updates, {n_rej} skipped/rejected")
    assert np.all(rms < 0.3) and np.abs(err).max() < 1.0
    assert np.all(out3 < 0.01)
    assert n_upd > 1500
    if not with_tas:
        assert n_rej > 60  # the turns (≈ 10 % of the time) were skipped


def test_levelling_without_centripetal_term_is_pulled_by_turns(flight_truth):
    """The control: no airspeed, no manoeuvre skip, no gate — in a coordinated turn the
    specific force is tilted by the bank angle and levelling pulls the roll towards it,
    by degrees (what the two mechanisms above prevent)."""
    err, _, _ = _levelling_run(flight_truth, ("level",), False, level_max_rate=100.0, level_max_dev=100.0,
                               gate_prob=1.0)
    print(f"\nuncompensated levelling: roll max error {np.abs(err[:, 0]).max():.2f}°")
    assert np.abs(err[:, 0]).max() > 3.0


def test_declination_gauss_markov_stays_bounded():
    """declination_tau > 0: the declination error is a first-order Gauss-Markov process,
    whose variance stays at its steady state σ² (a random walk would grow as q·t)."""
    m = int(600 * RATE)
    sig0 = 0.7 * D2R
    lat = LAT0
    dth = np.tile(earth.earth_rate_ned(lat) * DT, (m, 1))  # level, heading north: body = NED
    dv = np.tile([0.0, 0.0, -earth.gravity(lat, 100.0) * DT], (m, 1))
    for tau, expect in ((60.0, sig0**2), (0.0, sig0**2 + (0.1 * D2R) ** 2 * 600.0)):
        cfg = EKFConfig(aids=(), declination_sigma0=sig0, declination_tau=tau, declination_rw=0.1 * D2R)
        nf = NavFilter(InitialState(0.0, lat, LON0, 100.0, np.zeros(3), np.array([1.0, 0, 0, 0])), cfg)
        nf.process(np.full(m, DT), dth, dv, {})
        assert nf.covariance()[19, 19] == pytest.approx(expect, rel=1e-6)
