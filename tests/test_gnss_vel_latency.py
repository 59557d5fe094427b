"""The GNSS velocity's latency: measured from the fixes, and modelled in the filter
(issue 18: rtklibexplorer's car, whose RTKLIB velocity is half a fix interval late).

Truths used here, none produced by the code under test:

* a circle flown at constant speed: its velocity at any time is known in closed form, and
  the mean velocity over the last interval T (the backward difference of exact positions)
  is the velocity at t − T/2 up to the factor sin(ωT/2)/(ωT/2) on the magnitude, so its
  latency is T/2;
* velocity fixes made late on purpose (the truth's velocity at t − L) on the trajectory
  generator's analytic flight: the filter told L must match a filter fed the velocity at
  its own time, and v̂(t) − v̂(t − L) must be the truth's velocity change over L.
"""

from __future__ import annotations

import math

import numpy as np

from redins.core import earth
from redins.nav.chain import ChainConfig, EpochBlock, NavChain
from redins.nav.latency import gnss_velocity_latency

from test_aid_noise import DT, RATE, _chain_run, _inputs, resting_gnss_csv, truth  # noqa: F401 (fixture)

LAT0, LON0, H0 = math.radians(47.0), math.radians(8.0), 400.0


def _circle(t, speed=15.0, radius=60.0):
    """Position (lat, lon rad, h m) and NED velocity on a horizontal circle, analytic."""
    w = speed / radius
    n, e = radius * np.sin(w * t), radius * (1.0 - np.cos(w * t))
    rm, rn = earth.radii(LAT0)
    lat, lon = LAT0 + n / rm, LON0 + e / (rn * math.cos(LAT0))
    vel = np.column_stack([speed * np.cos(w * t), speed * np.sin(w * t), np.zeros_like(t)])
    return lat, lon, np.full(t.size, H0), vel


def test_backward_difference_velocity_is_half_an_interval_late():
    """Velocity fixes that are the backward difference of their positions (4 Hz, 1 cm
    position noise): the measured latency is T/2 = 0.125 s within 3 standard errors and
    1 ms; the same fixes with the velocity at its own time give 0 within 3 errors."""
    rng = np.random.default_rng(3)
    T = 0.25
    t = np.arange(0.0, 300.0, T)
    lat, lon, h, vel = _circle(t)
    rm, rn = earth.radii(LAT0)
    noise = 0.01 * rng.standard_normal((t.size, 2))
    lat_m, lon_m = lat + noise[:, 0] / rm, lon + noise[:, 1] / (rn * math.cos(LAT0))
    # the backward difference of the exact positions: the mean velocity over (t − T, t]
    tb = t - T
    lat_b, lon_b, _h, _v = _circle(tb)
    vb = np.column_stack([(lat - lat_b) * rm, (lon - lon_b) * rn * math.cos(LAT0), np.zeros(t.size)]) / T
    est = gnss_velocity_latency(t, lat_m, lon_m, h, vb + 0.02 * rng.standard_normal((t.size, 3)))
    print(f"\nbackward difference: {est.why}")
    assert est.applied
    assert abs(est.latency_s - T / 2) <= max(3.0 * est.se_s, 1e-3)
    est0 = gnss_velocity_latency(t, lat_m, lon_m, h, vel + 0.02 * rng.standard_normal((t.size, 3)))
    print(f"velocity at its time: {est0.why}")
    assert not est0.applied and abs(est0.latency_s) <= 3.0 * est0.se_s


def test_metre_level_fixes_do_not_claim_a_latency():
    """5 m position noise at 5 Hz (NaveGo's receiver): the central difference carries
    ≈ 18 m/s of noise, a 0.1 s latency is not measurable, and none is applied."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 400.0, 0.2)
    lat, lon, h, _v = _circle(t)
    _l, _o, _h, vel = _circle(t - 0.1)
    rm, rn = earth.radii(LAT0)
    lat = lat + 5.0 * rng.standard_normal(t.size) / rm
    lon = lon + 5.0 * rng.standard_normal(t.size) / (rn * math.cos(LAT0))
    est = gnss_velocity_latency(t, lat, lon, h + 10.0 * rng.standard_normal(t.size), vel)
    print(f"\n5 m fixes: {est.why}")
    assert not est.applied and est.se_s > 0.1


def test_too_few_fixes_say_so():
    t = np.arange(10) * 0.25
    lat, lon, h, vel = _circle(t)
    est = gnss_velocity_latency(t, lat, lon, h, vel)
    assert not est.applied and math.isnan(est.latency_s) and "too few" in est.why


def _late_velocity(tr, aux, late):
    """The fixes' velocity replaced by the truth's velocity ``late`` s before the fix
    (interpolated) plus 5 cm/s noise, and their positions by the truth plus 2 cm noise
    (a latency of 0.3 s is then measurable from the positions)."""
    rng = np.random.default_rng(11)
    fix = np.flatnonzero(np.isfinite(aux["gnss_vn"]))
    tf = tr.t[fix]
    for j, c in enumerate(("gnss_vn", "gnss_ve", "gnss_vd")):
        aux[c][fix] = np.interp(tf - late, tr.t, tr.vel_ned[:, j]) + 0.05 * rng.standard_normal(fix.size)
    rm, rn = earth.radii_array(tr.lat[fix])
    e = 0.02 * rng.standard_normal((fix.size, 3))
    aux["gnss_lat"][fix] = np.degrees(tr.lat[fix] + e[:, 0] / (rm + tr.alt[fix]))
    aux["gnss_lon"][fix] = np.degrees(tr.lon[fix] + e[:, 1] / ((rn + tr.alt[fix]) * np.cos(tr.lat[fix])))
    aux["gnss_alt"][fix] = tr.alt[fix] - e[:, 2]
    return aux


def test_a_late_velocity_is_compared_with_the_estimate_that_long_before(truth):  # noqa: F811
    """The analytic flight (turns at 6 °/s, 30 m/s: 3 m/s² centripetal), velocity fixes
    0.3 s late (0.9 m/s off in the turns against their 5 cm/s noise), positions at 2 cm.
    The latency measured from these fixes is 0.3 s within 3 standard errors; the chain
    told it has a position RMS within 1.2× of the chain fed the velocity at its own time,
    and rejects ≤ 2 % of the velocity fixes after convergence; told nothing, it rejects
    more than 10× as many."""
    s0, tr = truth
    after = tr.t > 120.0
    aux = _inputs(s0, tr, 2)[2]  # the seed _chain_run below draws its IMU and receiver with
    base = {"fdi": False, "gnss_sigma_h_m": 0.02, "gnss_sigma_v_m": 0.02, "gnss_sigma_vel_mps": 0.05}
    on_time = _late_velocity(tr, {k: v.copy() for k, v in aux.items()}, 0.0)
    late = _late_velocity(tr, {k: v.copy() for k, v in aux.items()}, 0.3)
    fix = np.flatnonzero(np.isfinite(late["gnss_vn"]))
    est = gnss_velocity_latency(tr.t[fix], np.radians(late["gnss_lat"][fix]), np.radians(late["gnss_lon"][fix]),
                                late["gnss_alt"][fix], np.column_stack([late[c][fix] for c in
                                                                        ("gnss_vn", "gnss_ve", "gnss_vd")]))
    print(f"\nmeasured: {est.why}")
    assert est.applied and abs(est.latency_s - 0.3) <= 3.0 * est.se_s
    rms, rej = {}, {}
    for name, a, lat in (("on time", on_time, None), ("late, told", late, 0.3), ("late, not told", late, None)):
        chain, err, _stat = _chain_run(s0, tr, 2, ChainConfig(**base, gnss_vel_latency_s=lat), extra_aux=a)
        rms[name] = float(np.sqrt(np.mean(np.sum(err[after, :2] ** 2, axis=1))))
        u, r = chain.ekf.counts["gnss_vel"]
        rej[name] = r / (u + r)
    print("horizontal RMS after 120 s: " + ", ".join(f"{k} {v:.3f} m" for k, v in rms.items())
          + "; velocity fixes rejected: " + ", ".join(f"{k} {100 * v:.2f} %" for k, v in rej.items()))
    assert rms["late, told"] <= 1.2 * rms["on time"]
    assert rej["late, told"] <= 0.02
    assert rej["late, not told"] > 10.0 * max(rej["late, told"], 1e-3)


def test_velocity_back_sums_the_mechanisations_increments(truth):  # noqa: F811
    """v̂(t) − v̂(t − L) from the ring (``gnss._velocity_back``), with a perfect IMU, in the
    flight's first turn (where the velocity changes most over 0.3 s) is the truth's
    velocity change over L (L = 0.3 s, 30 epochs; and L = 0.305 s, a part-epoch), within
    1 % of it."""
    from redins.nav.ekf.gnss import _velocity_back

    s0, tr = truth
    n30 = int(0.3 * RATE)
    dv = np.linalg.norm(tr.vel_ned[n30:] - tr.vel_ned[:-n30], axis=1)
    k = n30 + int(np.argmax(dv[: int(200.0 * RATE)]))
    gyro, accel = tr.dtheta[:k] / DT, tr.dv[:k] / DT
    from redins.nav.chain import InitialState

    init = InitialState(0.0, s0.lat, s0.lon, s0.alt, s0.vel_ned, s0.q)
    chain = NavChain(np.eye(3), np.eye(3), np.eye(3), init,
                     ChainConfig(fdi=False, filter="ekf", aids=("gnss",), gnss_vel_latency_s=0.3))
    empty = {c: np.full(k, np.nan) for c in ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn", "gnss_ve", "gnss_vd")}
    chain.process(EpochBlock(tr.t[1:k + 1], np.full(k, DT), gyro, accel, {c: v for c, v in empty.items()}))
    assert chain.ekf.cfg.gnss_vel_latency == 0.3  # ChainConfig → EKFConfig (the server's [nav] path too)
    acc = chain.ekf.acc
    t_end = tr.t[k]
    for lag in (0.3, 0.305):
        got = np.array([_velocity_back(acc, lag, a) for a in range(3)])
        want = tr.vel_ned[k] - np.array([np.interp(t_end - lag, tr.t, tr.vel_ned[:, j]) for j in range(3)])
        print(f"\nL {lag} s: ring {np.round(got, 4)} m/s, truth {np.round(want, 4)} m/s")
        assert np.linalg.norm(want) > 0.5  # in a turn: m/s over 0.3 s
        np.testing.assert_allclose(got, want, atol=0.01 * np.linalg.norm(want))


def test_redins_nav_takes_the_latency_given_or_measures_it(tmp_path):
    """Through ``run_nav``: the sidecar's ``[gnss] vel_latency_s`` (and an option over it)
    is used and named in the summary; told nothing, the fixes of a resting log show no
    acceleration, so none is applied and the summary says why."""
    import tomli_w

    from redins.cli.nav import run_nav, summary_lines

    lat, alt = 47.0, 500.0
    log = resting_gnss_csv(tmp_path / "s.csv", 3000, lat, alt)
    side = {"initial": {"lat": lat, "lon": 8.0, "alt": alt}, "gnss": {"vel_latency_s": 0.1}}
    (tmp_path / "s.toml").write_bytes(tomli_w.dumps(side).encode())
    rep: dict = {}
    run_nav(log, tmp_path / "o.csv", report=rep, nav_options={"fdi": False})
    assert rep["gnss_vel_latency"] == {"s": 0.1, "source": "sidecar [gnss] vel_latency_s"}
    assert "GNSS velocity latency: 0.1 s (sidecar [gnss] vel_latency_s)" in "\n".join(summary_lines(rep))
    rep = {}
    run_nav(log, tmp_path / "o2.csv", report=rep, nav_options={"fdi": False, "gnss_vel_latency_s": 0.2})
    assert rep["gnss_vel_latency"]["s"] == 0.2 and rep["gnss_vel_latency"]["source"].startswith("option")
    del side["gnss"]
    (tmp_path / "s.toml").write_bytes(tomli_w.dumps(side).encode())
    rep = {}
    run_nav(log, tmp_path / "o3.csv", report=rep, nav_options={"fdi": False})
    assert rep["gnss_vel_latency"]["s"] == 0.0
    assert "no acceleration" in rep["gnss_vel_latency"]["source"]
    # a log without GNSS: nothing to apply a latency to, and the summary says nothing of it
    import pandas as pd

    pd.read_csv(log)[["t", "gyro_1", "gyro_2", "gyro_3", "accel_1", "accel_2", "accel_3"]].to_csv(
        tmp_path / "imu.csv", index=False)
    side["gnss"] = {"vel_latency_s": 0.1}
    (tmp_path / "imu.toml").write_bytes(tomli_w.dumps(side).encode())
    rep = {}
    run_nav(tmp_path / "imu.csv", tmp_path / "o4.csv", report=rep, nav_options={"fdi": False})
    assert rep["gnss_vel_latency"] is None
    assert "GNSS velocity latency" not in "\n".join(summary_lines(rep))
