"""The χ² gate against a state error the covariance does not cover (issue 18 item 2/8).

A car-like run (12 m/s, tight turns, a few metres above the ellipsoid) with exact IMU
increments and cm-grade GNSS fixes (σ 1 cm, given per fix). At a turn the filter's heading
is knocked 10° off while its covariance still claims a fraction of a degree — what a
low-cost IMU's heading does after the first turn on real data. A filter whose gate only
ever rejects keeps rejecting the very fixes that would correct it; after a run of rejects
the state must be re-examined (its covariance widened) so that the consistent fixes are
accepted again: ≥ 95 % of the fixes from 30 s after the jolt on, and the position RMS over
them within 5 × the fixes' σ (an aided filter sits within about one σ of cm fixes).
"""

from __future__ import annotations

import math

import numpy as np

from redins.core import earth
from redins.core import rotations as rot
from redins.nav.chain import InitialState
from redins.nav.ekf import AIDS, EKFConfig, NavFilter
from redins.sim.scenario import Airframe, Route, Scenario, Start, Waypoint
from redins.sim.trajectory import TrajectoryGenerator, TruthChunk

RATE = 100.0
SIGMA_FIX = 0.01  # m, 1σ of the cm-grade fixes (horizontal and vertical)
T_JOLT = 68.0  # s: the heading error is put in here, during a turn
HEADING_ERR = 10.0  # deg


def _car_truth():
    lat0, lon0 = 47.975, 47.9
    d = 400.0 / 111_000.0  # ≈ 400 m in latitude
    sc = Scenario(
        name="car", seed=1, start=Start(lat=lat0, lon=lon0, alt=5.0, heading_deg=0.0, speed=12.0),
        airframe=Airframe(max_turn_rate_dps=15.0, max_bank_deg=20.0, max_accel=1.0, aoa_deg=0.0),
        route=Route(waypoints=[Waypoint(lat=lat0 + d, lon=lon0, alt=5.0, speed=12.0),
                               Waypoint(lat=lat0 + d, lon=lon0 + 1.5 * d, alt=5.0, speed=10.0),
                               Waypoint(lat=lat0, lon=lon0 + 1.5 * d, alt=5.0, speed=12.0),
                               Waypoint(lat=lat0, lon=lon0, alt=5.0, speed=10.0)], repeat=4),
        duration=240.0)
    gen = TrajectoryGenerator(sc)
    return gen.initial_state(), TruthChunk.concatenate(list(gen.chunks(RATE, 240.0)))


def test_cm_fixes_accepted_again_after_an_uncovered_heading_error():
    s0, tr = _car_truth()
    m = len(tr)
    dt = np.full(m, 1.0 / RATE)
    rng = np.random.default_rng(7)
    k = np.arange(19, m, 20)  # fixes at 5 Hz
    rm, rn = earth.radii_array(tr.lat[k])
    e = SIGMA_FIX * rng.standard_normal((k.size, 3))
    gp = np.full((m, 3), np.nan)
    gp[k, 0] = tr.lat[k] + e[:, 0] / (rm + tr.alt[k])
    gp[k, 1] = tr.lon[k] + e[:, 1] / ((rn + tr.alt[k]) * np.cos(tr.lat[k]))
    gp[k, 2] = tr.alt[k] - e[:, 2]
    gv = np.full((m, 3), np.nan)
    gv[k] = tr.vel_ned[k] + 0.02 * rng.standard_normal((k.size, 3))
    gacc = np.full((m, 3), np.nan)
    gacc[k] = (SIGMA_FIX, SIGMA_FIX, 0.02)
    cfg = EKFConfig(aids=("gnss_pos", "gnss_vel"), gnss_pos_gm_sigma=0.0, gnss_vel_gm_sigma=0.0,
                    init_pos_sigma=(0.05, 0.05, 0.05), init_vel_sigma=(0.05, 0.05, 0.05))
    init = InitialState(0.0, s0.lat, s0.lon, s0.alt, s0.vel_ned, s0.q)
    nf = NavFilter(init, cfg)
    aids = {"gnss_pos": gp, "gnss_vel": gv, "gnss_acc": gacc}
    j = int(np.searchsorted(tr.t, T_JOLT))
    rate = np.linalg.norm(tr.dtheta[j - 50:j + 50], axis=1).mean() * RATE
    assert rate > math.radians(3.0), "the jolt is meant to fall into a turn"
    first = nf.process(dt[:j], tr.dtheta[:j], tr.dv[:j], {a: v[:j] for a, v in aids.items()})
    # knock the heading 10° off; the covariance keeps its converged (sub-degree) heading σ
    assert first.sigma[-1, 8] < math.radians(1.0)
    nf.x[6:10] = rot.quat_mul(rot.rotvec_to_quat(np.array([0.0, 0.0, math.radians(HEADING_ERR)])), nf.x[6:10])
    out = nf.process(dt[j:], tr.dtheta[j:], tr.dv[j:], {a: v[j:] for a, v in aids.items()})
    ip = AIDS.index("gnss_pos")
    fix = np.isfinite(out.nis[:, ip])
    late = fix & (tr.t[j:] >= T_JOLT + 30.0)
    nis = out.nis[late, ip]
    accepted = float(np.mean(nis <= 16.27))  # χ²(3) at 0.999: the default gate (0.9999) admits more
    rm2, rn2 = earth.radii_array(tr.lat[j:])
    en = (out.nav[:, 0] - tr.lat[j:]) * (rm2 + tr.alt[j:])
    ee = (out.nav[:, 1] - tr.lon[j:]) * (rn2 + tr.alt[j:]) * np.cos(tr.lat[j:])
    rms_h = float(np.sqrt(np.mean(en[late] ** 2 + ee[late] ** 2)))
    print(f"\njolt {HEADING_ERR}° at {T_JOLT} s: fixes accepted after +30 s {accepted:.3f}, "
          f"rejects {out.n_rejects[ip]}, widenings {out.n_resets[ip]}, horizontal RMS {rms_h:.4f} m")
    assert accepted >= 0.95
    assert rms_h <= 5.0 * SIGMA_FIX * math.sqrt(2.0)
