"""Truth trajectory and scenarios against independent truths.

The truths here never come from the trajectory code itself: closed-form motion (circle,
straight climb), the Earth model and rotation helpers of the project (earth.py,
rotations.py), geodesy by pymap3d, finite differences of the truth *only* as consistency
checks with tolerances far above their own O(dt²) error, and invariants (additivity of
increments, chunk and rate independence, telescoping sums).
"""

import math

import numpy as np
import pymap3d
import pytest

from redins.core import earth
from redins.core import rotations as rot
from redins.core.config import load_model
from redins.core.errors import ConfigError
from redins.sim.scenario import Scenario, load_scenario, scenario_names
from redins.sim.trajectory import G_BANK, TrajectoryGenerator, TruthChunk, generate

G0 = 9.80665  # standard gravity of the bank law (docs/scenarios.md)


def _write(tmp_path, text, name="scn.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _gen(tmp_path, text):
    return TrajectoryGenerator(load_scenario(_write(tmp_path, text)))


AIRBORNE = """
name = "t"
duration = {duration}
[start]
lat = 48.0
lon = 47.9
alt = 1000.0
heading_deg = {heading}
hold = 0.0
speed = {speed}
flight_path_deg = {fpa}
turn_rate_dps = {rate}
[airframe]
aoa_deg = {aoa}
aoa_ref_speed = 35.0
"""


@pytest.fixture(scope="module")
def short():
    return TrajectoryGenerator("short")


@pytest.fixture(scope="module")
def paper():
    return TrajectoryGenerator("paper")


# ---- increments are integrals of the rates ------------------------------------------


def test_static_increments_exact():
    gen = TrajectoryGenerator("static")
    scn = gen.scenario
    lat, lon, alt = math.radians(scn.start.lat), math.radians(scn.start.lon), scn.start.alt
    cbn = rot.euler_to_dcm(math.radians(scn.start.roll_deg), math.radians(scn.start.pitch_deg),
                           math.radians(scn.start.heading_deg))
    w_b = cbn.T @ earth.earth_rate_ned(lat)
    g_b = cbn.T @ np.array([0.0, 0.0, earth.gravity(lat, alt)])
    rate = 100.0
    parts = []
    t_prev = 0.0
    n = 0
    for c in gen.chunks(rate, chunk_s=600.0):
        dt = np.diff(np.concatenate([[t_prev], c.t]))
        t_prev = c.t[-1]
        n += len(c)
        parts.append(c.dtheta)
        # Δv = −C_n→b gⁿ·dt with dt the sample interval (t_k − t_{k−1}), to 1e-12
        np.testing.assert_allclose(c.dv, -g_b[None, :] * dt[:, None], rtol=1e-12, atol=0)
        np.testing.assert_allclose(c.omega_b, np.broadcast_to(w_b, c.omega_b.shape), rtol=1e-12, atol=0)
        np.testing.assert_allclose(c.f_b, np.broadcast_to(-g_b, c.f_b.shape), rtol=1e-12, atol=0)
        np.testing.assert_allclose(c.lat, lat, rtol=0, atol=1e-15)
        np.testing.assert_allclose(c.lon, lon, rtol=0, atol=1e-15)
        np.testing.assert_allclose(c.alt, alt, rtol=0, atol=1e-12)
        assert np.abs(c.vel_ned).max() < 1e-15
    assert n == 360000 and t_prev == 3600.0
    all_dth = np.concatenate(parts)
    sum_dth = np.array([math.fsum(all_dth[:, i]) for i in range(3)])  # exactly rounded sum
    np.testing.assert_allclose(sum_dth, w_b * 3600.0, rtol=1e-12, atol=0)


def test_increments_additive_and_rate_independent(paper):
    """100 Hz increments = sums of ten 1 kHz increments; common samples coincide."""
    k1 = 2000 * 100  # first 2000 s: rest, take-off, rotation, climb, turns, turbulence
    lo = paper._run(1, k1 + 1, 100.0)
    hi = paper._run(1, 10 * k1 + 1, 1000.0)
    for f in ("dtheta", "dv"):
        s = getattr(hi, f).reshape(-1, 10, 3).sum(axis=1)
        scale = np.abs(s).max()
        assert np.abs(getattr(lo, f) - s).max() < 1e-12 * scale
    for f in ("lat", "lon", "alt", "vel_ned", "q", "omega_b", "f_b"):
        a, b = getattr(lo, f), getattr(hi, f)[9::10]
        assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max())


def test_increments_match_direct_quadrature(paper):
    """Fast path (Chebyshev windows) = reference path (direct exact rates, Simpson) at 1 kHz,
    and the sampled values equal the direct evaluation of the analytic kinematics."""
    k0, k1 = 300_000, 420_000  # 300-420 s: take-off roll, rotation, climb, first turn
    a = paper._run(k0, k1, 1000.0, "chebyshev")
    b = paper._run(k0, k1, 1000.0, "simpson")
    for f in ("dtheta", "dv"):
        scale = np.abs(getattr(b, f)).max()
        assert np.abs(getattr(a, f) - getattr(b, f)).max() < 1e-11 * scale + 1e-15
    d = paper.states(a.t)
    for f, tol in (("lat", 1e-14), ("lon", 1e-14), ("alt", 1e-10), ("vel_ned", 1e-11), ("q", 1e-13),
                   ("omega_b", 1e-11), ("f_b", 1e-11), ("airspeed", 1e-10)):
        assert np.abs(getattr(a, f) - getattr(d, f)).max() < tol, f


def test_wind_at_the_stop_after_landing_equals_direct_evaluation(paper):
    """The gust axes follow the track, and the heading at rest: where the ground speed
    decays to zero at the stop (rounding makes it ±1e-14 m/s there), the wind and the
    airspeed of the fast path stay equal to the direct evaluation and continuous."""
    assert paper.stop_time is not None
    k0 = int(round((paper.stop_time - 3.0) * 100.0))
    a = paper._run(k0, k0 + 600, 100.0, "chebyshev")
    d = paper.states(a.t)
    assert np.abs(a.wind_ned - d.wind_ned).max() < 1e-9
    assert np.abs(a.airspeed - d.airspeed).max() < 1e-9
    assert np.abs(np.diff(a.wind_ned, axis=0)).max() < 0.02  # the gust moves ~5 mm/s per 10 ms here


def test_increments_vs_trapezoid_third_order(short):
    """Δθ − dt·(ω_{k−1} + ω_k)/2 = −dt³/12·ω̈ + …: O(dt³), and 8× larger at half the rate."""
    errs = {}
    for rate in (1000.0, 500.0):
        k0, k1 = int(60 * rate), int(140 * rate)  # take-off, rotation, climb, first turn
        c = short._run(k0, k1, rate)
        dt = 1.0 / rate
        for f, w in (("dtheta", "omega_b"), ("dv", "f_b")):
            x = getattr(c, w)
            trap = 0.5 * dt * (x[:-1] + x[1:])
            err = getattr(c, f)[1:] - trap
            errs[(f, rate)] = np.abs(err).max()
            # bounded by dt³/12 · max|second derivative| (second differences, generous factor)
            d2 = np.abs(np.diff(x, 2, axis=0)).max() / dt**2
            assert errs[(f, rate)] <= 2.0 * dt**3 / 12.0 * d2 + 1e-15
    for f in ("dtheta", "dv"):
        ratio = errs[(f, 500.0)] / errs[(f, 1000.0)]
        assert 6.0 < ratio < 10.0, (f, ratio)


def test_specific_force_and_rate_consistent_with_motion(short):
    """Cᵦⁿ f = v̇ + (2ω_ie + ω_en)×v − g and ω_nb^b from q̇, with v̇, q̇ by central
    differences of the truth (O(dt²) ≈ 1e-7; tolerances well above that)."""
    rate = 1000.0
    c = short._run(100_000, 140_000, rate)  # 100-140 s: climb and first turn
    dt = 1.0 / rate
    vdot = (c.vel_ned[2:] - c.vel_ned[:-2]) / (2 * dt)
    f_n = rot.quat_rotate_array(c.q, c.f_b)[1:-1]
    for i in range(0, len(vdot), 997):
        k = i + 1
        wie = earth.earth_rate_ned(c.lat[k])
        wen = earth.transport_rate_ned(c.lat[k], c.alt[k], c.vel_ned[k, 0], c.vel_ned[k, 1])
        g = np.array([0.0, 0.0, earth.gravity(c.lat[k], c.alt[k])])
        expect = vdot[i] + np.cross(2 * wie + wen, c.vel_ned[k]) - g
        np.testing.assert_allclose(f_n[i], expect, atol=2e-5)
        dq = rot.quat_mul(rot.quat_conj(c.q[k - 1]), c.q[k + 1])
        w_nb = rot.quat_to_rotvec(dq) / (2 * dt)
        w_in_b = rot.quat_to_dcm(c.q[k]).T @ (wie + wen)
        np.testing.assert_allclose(c.omega_b[k] - w_in_b, w_nb, atol=2e-6)


def test_euler_and_quaternion_agree(short):
    c = short._run(100_000, 200_000, 1000.0)
    e = rot.quat_to_euler_array(c.q)
    np.testing.assert_allclose(e[:, :2], c.euler[:, :2], atol=1e-12)
    np.testing.assert_allclose(rot.wrap_pi(e[:, 2] - c.euler[:, 2]), 0.0, atol=1e-12)
    assert np.all(c.q[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(c.q, axis=1), 1.0, atol=1e-14)


# ---- closed-form motions ---------------------------------------------------------------


def test_level_turn_follows_circle(tmp_path):
    V, rate_dps, chi0 = 30.0, 3.0, 40.0
    gen = _gen(tmp_path, AIRBORNE.format(duration=360.0, heading=chi0, speed=V, fpa=0.0,
                                         rate=rate_dps, aoa=3.0))
    r = math.radians(rate_dps)
    R = V / r
    t = np.arange(0.0, 360.0 + 1e-9, 0.5)
    s = gen.states(t)
    n, e, d = pymap3d.geodetic2ned(np.degrees(s.lat), np.degrees(s.lon), s.alt, 48.0, 47.9, 1000.0)
    c0 = math.radians(chi0)
    n_ref = R * (np.sin(c0 + r * t) - math.sin(c0))
    e_ref = R * (math.cos(c0) - np.cos(c0 + r * t))
    assert np.hypot(n - n_ref, e - e_ref).max() < 1.0
    np.testing.assert_allclose(s.alt, 1000.0, atol=1e-8)
    bank = math.atan(V * r / G0)
    np.testing.assert_allclose(s.euler[:, 0], bank, atol=1e-12)
    np.testing.assert_allclose(rot.wrap_pi(s.euler[:, 2] - (c0 + r * t)), 0.0, atol=1e-12)
    # pitch = α = α_ref·n·(V_ref/V)², n = 1/cos(bank); body rate of a steady turn
    alpha = math.radians(3.0) / math.cos(bank) * (35.0 / V) ** 2
    np.testing.assert_allclose(s.euler[:, 1], alpha, atol=1e-12)
    c_bn = rot.quat_to_dcm(s.q[100])
    wie = earth.earth_rate_ned(s.lat[100])
    wen = earth.transport_rate_ned(s.lat[100], s.alt[100], s.vel_ned[100, 0], s.vel_ned[100, 1])
    w_nb = r * np.array([-math.sin(alpha), math.sin(bank) * math.cos(alpha), math.cos(bank) * math.cos(alpha)])
    np.testing.assert_allclose(s.omega_b[100], w_nb + c_bn.T @ (wie + wen), atol=1e-13)
    # specific force: centripetal acceleration V·r towards the centre, plus Coriolis, minus g
    chi = c0 + r * t[100]
    a_n = V * r * np.array([-math.sin(chi), math.cos(chi), 0.0])
    g = np.array([0.0, 0.0, earth.gravity(s.lat[100], s.alt[100])])
    f_n = a_n + np.cross(2 * wie + wen, s.vel_ned[100]) - g
    np.testing.assert_allclose(c_bn @ s.f_b[100], f_n, atol=1e-12)


def test_constant_climb(tmp_path):
    V, gam = 30.0, 5.0
    gen = _gen(tmp_path, AIRBORNE.format(duration=300.0, heading=0.0, speed=V, fpa=gam, rate=0.0, aoa=0.0))
    c = gen.generate(50.0)
    g = math.radians(gam)
    np.testing.assert_allclose(c.alt, 1000.0 + V * math.sin(g) * c.t, rtol=0, atol=1e-8)
    np.testing.assert_allclose(c.vel_ned, np.broadcast_to([V * math.cos(g), 0.0, -V * math.sin(g)],
                                                          c.vel_ned.shape), atol=1e-12)
    np.testing.assert_allclose(c.euler[:, 1], g, atol=1e-12)
    np.testing.assert_allclose(c.euler[:, 0], 0.0, atol=1e-12)
    # due north: the meridian arc flown at the current height equals V cosγ t
    lat0 = math.radians(48.0)
    lats = np.linspace(lat0, c.lat[-1], 2001)
    rm, _ = earth.radii_array(lats)
    h = 1000.0 + V * math.sin(g) * np.interp(lats, c.lat, c.t)
    arc = np.trapezoid(rm + h, lats)
    assert abs(arc - V * math.cos(g) * 300.0) < 0.01
    np.testing.assert_allclose(c.lon, math.radians(47.9), atol=1e-15)


def test_crab_into_the_wind_no_sideslip(tmp_path):
    text = AIRBORNE.format(duration=100.0, heading=90.0, speed=30.0, fpa=0.0, rate=0.0, aoa=3.0)
    text += "\n[wind]\nned = [6.0, 0.0, 0.0]\n"  # air moving north: flying east, wind from the right
    s = _gen(tmp_path, text).states(np.linspace(0, 100, 11))
    crab = math.atan2(6.0, 30.0)  # the nose turns right, into the wind
    np.testing.assert_allclose(rot.wrap_pi(s.euler[:, 2] - math.radians(90.0)), crab, atol=1e-12)
    v_air_b = np.array([rot.quat_to_dcm(q).T @ (v - [6.0, 0.0, 0.0]) for q, v in zip(s.q, s.vel_ned)])
    np.testing.assert_allclose(v_air_b[:, 1], 0.0, atol=1e-10)
    np.testing.assert_allclose(s.airspeed, math.hypot(30.0, 6.0), rtol=1e-12)


# ---- smoothness, chunks -----------------------------------------------------------------


def test_smooth_rates_and_specific_force(short):
    """C¹: sample-to-sample changes stay below (max jerk)·dt, and second differences below
    (max snap)·dt² — a step or a kink anywhere would exceed these by orders of magnitude."""
    for rate in (1000.0, 250.0):
        c = short.generate(rate)
        dt = 1.0 / rate
        for x, jerk, snap in ((c.omega_b, 2.0, 10.0), (c.f_b, 10.0, 50.0)):
            d1 = np.abs(np.diff(x, axis=0)).max()
            d2 = np.abs(np.diff(x, 2, axis=0)).max()
            assert d1 < jerk * dt and d2 < snap * dt * dt
        v = np.diff(c.vel_ned, axis=0)
        assert np.abs(v).max() < 5.0 * dt  # |a| < 5 m/s² (6°/s turn at 35 m/s: 3.7 m/s²)


def test_turbulence_smooth_and_continuous(paper):
    c = paper._run(1_000_000, 1_060_000, 1000.0)  # 1000-1060 s in cruise, light turbulence
    dt = 1e-3
    d2 = np.abs(np.diff(c.omega_b, 2, axis=0)).max()
    assert d2 < 50.0 * dt * dt
    assert np.std(np.degrees(c.euler[:, 0])) > 0.05  # the turbulence does perturb the attitude


def test_chunked_equals_unchunked(short):
    whole = short.generate(200.0)
    for chunk_s in (13.37, 60.0, 1.0 / 200.0):
        parts = list(short.chunks(200.0, chunk_s=chunk_s))
        if chunk_s < 0.01:
            parts = parts[:3000]
        cat = type(whole).concatenate(parts)
        m = len(cat)
        for f in ("t", "lat", "lon", "alt", "vel_ned", "q", "euler", "omega_b", "f_b", "dtheta", "dv",
                  "airspeed", "wind_ned"):
            assert np.array_equal(getattr(cat, f), getattr(whole, f)[:m]), (chunk_s, f)
    assert whole.t[0] == 1.0 / 200.0 and len(whole) == 600 * 200


def test_initial_state_is_the_row_before_the_first_sample(short):
    s0 = short.initial_state()
    c = next(short.chunks(100.0))
    assert s0.t == 0.0 and c.t[0] == 0.01
    sc = short.scenario.start
    assert s0.lat == math.radians(sc.lat) and s0.alt == sc.alt
    np.testing.assert_allclose(s0.q, rot.euler_to_quat(0.0, math.radians(sc.pitch_deg),
                                                       math.radians(sc.heading_deg)), atol=1e-15)
    assert np.all(s0.vel_ned == 0.0)


# ---- scenarios -------------------------------------------------------------------------


def test_shipped_presets_load():
    assert {"paper", "short", "static"} <= set(scenario_names())
    for name in ("paper", "short", "static"):
        s = load_scenario(name)
        assert s.sensors.preset == "paper"
        assert s.geometry.gyro == "pyramid" and s.geometry.alpha_deg == 28.7 and s.geometry.beta_deg == 45.0
        assert s.source.endswith(f"{name}.toml")
    assert load_model(Scenario, "scenarios", "short").duration == 600.0


def test_paper_scenario_profile(paper):
    assert paper.duration == 18000.0
    t = np.arange(0.0, 18000.0 + 0.5, 1.0)
    s = paper.states(t)
    lat, lon = np.degrees(s.lat), np.degrees(s.lon)
    assert lat.min() > 47.9 and lat.max() < 48.1 and lon.min() > 47.8 and lon.max() < 48.0
    V = np.linalg.norm(s.vel_ned, axis=1)
    up = np.flatnonzero(s.alt > 1000.0)
    cruise = slice(up[0], up[-1] + 1)
    assert (t[up[-1]] - t[up[0]]) > 3.5 * 3600
    assert s.alt[cruise].min() >= 1000.0 - 1e-6 and s.alt[cruise].max() <= 3000.0
    assert V[cruise].min() >= 30.0 - 1e-9 and V[cruise].max() <= 40.0 + 1e-9
    assert np.ptp(V[cruise]) > 5.0 and np.ptp(s.alt[cruise]) > 800.0  # speed and altitude changes
    # several turns: count sign changes of heading rate / bank
    bank = np.degrees(s.euler[:, 0])
    turns = np.count_nonzero(np.diff((np.abs(bank) > 8.0).astype(int)) == 1)
    assert turns >= 30
    # ends on the ground, at rest, at the runway height
    ground = paper.scenario.start.alt
    assert V[-600:].max() < 1e-9 and np.abs(s.alt[-600:] - ground).max() < 1e-6
    # the last descent before touchdown: ~3° glide path (geometry from pymap3d)
    last_high = np.flatnonzero(s.alt > ground + 30.0)[-1]
    td = last_high + np.flatnonzero(s.alt[last_high:] < ground + 1e-3)[0]
    i0, i1 = td - 150, td - 30
    n, e, d = pymap3d.geodetic2ned(lat[i1], lon[i1], s.alt[i1], lat[i0], lon[i0], s.alt[i0])
    angle = math.degrees(math.atan2(-d, math.hypot(n, e)))
    assert abs(angle + 3.0) < 0.05
    # the final course aims at the threshold: it passes within a few metres of it
    thr = (paper.scenario.start.lat, paper.scenario.start.lon, ground)
    n, e, _ = pymap3d.geodetic2ned(lat[i0:td + 60], lon[i0:td + 60], s.alt[i0:td + 60], *thr)
    assert np.hypot(n, e).min() < 5.0


def test_short_route_reaches_last_waypoint(short):
    w = short.scenario.route.waypoints[-1]
    s = short.states(np.arange(300.0, 600.0, 0.05))
    n, e, _ = pymap3d.geodetic2ned(np.degrees(s.lat), np.degrees(s.lon), s.alt, w.lat, w.lon, w.alt)
    assert np.hypot(n, e).min() < 5.0
    assert abs(s.alt[-1] - w.alt) < 1e-6 and abs(np.linalg.norm(s.vel_ned[-1]) - w.speed) < 1e-9


def test_takeoff_and_land_circuit(tmp_path):
    """Take off eastwards and land on the same runway: the planner reverses twice (turns
    past 180° in one direction); the flight ends at rest at the runway height, the
    touchdown shortly after the threshold, with zero sink rate."""
    gen = _gen(tmp_path, """
duration = 1800.0
[start]
lat = 48.0
lon = 47.9
alt = 10.0
heading_deg = 90.0
[takeoff]
[landing]
approach_height = 150.0
""")
    td, stop = gen.touchdown_time, gen.stop_time
    assert td is not None and stop < 1800.0 and len(gen.phase("turn")) == 2
    s = gen.states(np.array([td - 1e-3, td, td + 5.0, stop, 1800.0]))
    assert abs(s.alt[1] - 10.0) < 1e-6 and abs(s.vel_ned[1, 2]) < 1e-9 and s.vel_ned[0, 2] > 0
    assert np.abs(s.alt[2:] - 10.0).max() < 1e-6 and np.abs(s.vel_ned[3:]).max() < 1e-12
    n, e, _ = pymap3d.geodetic2ned(math.degrees(s.lat[1]), math.degrees(s.lon[1]), 10.0, 48.0, 47.9, 10.0)
    assert 0.0 < math.hypot(n, e) < 400.0 and e > 0.0  # touchdown just past the threshold
    f = gen.states(np.arange(td - 60.0, td, 0.01))  # the final course passes over the threshold
    n, e, _ = pymap3d.geodetic2ned(np.degrees(f.lat), np.degrees(f.lon), f.alt, 48.0, 47.9, 10.0)
    assert np.hypot(n, e).min() < 5.0


def test_turbulence_seeded_and_inertial_path_unaffected(paper):
    scn = paper.scenario
    calm = scn.model_copy(update={"wind": scn.wind.model_copy(update={"turbulence": None})})
    other = scn.model_copy(update={"wind": scn.wind.model_copy(
        update={"turbulence": scn.wind.turbulence.model_copy(update={"seed": 8})})})
    t = np.arange(600.0, 4200.0, 0.25)
    a = paper.states(t)
    b = TrajectoryGenerator(calm).states(t)
    o = TrajectoryGenerator(other).states(t)
    again = TrajectoryGenerator(scn).states(t)
    for f in ("lat", "lon", "alt", "vel_ned"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert np.array_equal(a.q, again.q) and np.array_equal(a.airspeed, again.airspeed)
    assert not np.allclose(a.q, o.q)
    att = np.degrees(rot.wrap_pi(a.euler - b.euler))
    assert 0.3 < np.std(att[:, 0]) < 1.6  # roll RMS 0.8° configured
    gust = a.wind_ned - scn.wind.ned_vector()
    assert 0.5 < np.std(gust[:, 2]) < 1.5  # σ = 1 m/s


def _err(tmp_path, text):
    p = _write(tmp_path, text, "bad.toml")
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    return str(exc.value), str(p)


@pytest.mark.parametrize("text, key, reason", [
    ("[start]\nlon = 47.9\n", "start.lat", "Field required"),
    ("[start]\nlat = 48.0\nlon = 47.9\n[takeoff]\n[[route.waypoints]]\nlat = 48.0\nlon = 47.9\n"
     "alt = 500.0\nspeed = -3.0\n", "route.waypoints.0.speed", "greater than 0"),
    ("duration = 10.0\n[start]\nlat = 48.0\nlon = 47.9\n[airframe]\nmax_bank = 20.0\n", "airframe.max_bank",
     "Extra inputs are not permitted"),
    ("duration = 10.0\n[start]\nlat = 48.0\nlon = 47.9\n[[route.waypoints]]\nlat = 48.0\nlon = 47.9\n"
     "alt = 500.0\nspeed = 30.0\n", "route", "waypoints need a flight"),
    ("[start]\nlat = 48.0\nlon = 47.9\n[takeoff]\nrotate_speed = 20.0\n[landing]\n[wind]\nspeed = 12.0\n"
     "from_deg = 90.0\n", "wind", "exceeds half the lowest flight speed"),
    ("duration = 10.0\n[start]\nlat = 48.0\nlon = 47.9\n[rates]\nimu = 1000.0\nnav = 300.0\n", "rates.nav",
     "positive integer"),
    ("[start]\nlat = 48.0\nlon = 47.9\n", "duration", "needs a duration"),
    ("duration = 10.0\n[start]\nlat = 48.0\nlon = 47.9\nturn_rate_dps = 3.0\n", "start.turn_rate_dps",
     "airborne"),
    ("duration = 10.0\n[start]\nlat = 48.0\nlon = 47.9\n[wind]\nned = [1.0, 2.0, 0.0]\nspeed = 3.0\n"
     "from_deg = 10.0\n", "wind.from_deg", "either 'ned'"),
])
def test_invalid_scenario_refused(tmp_path, text, key, reason):
    msg, path = _err(tmp_path, text)
    assert path in msg and f"key '{key}'" in msg and reason in msg, msg


def test_unknown_preset_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="shipped presets: .*paper"):
        load_scenario("no-such-scenario")
    msg, path = _err(tmp_path, "[start\nlat = 1\n")
    assert path in msg and "not valid TOML" in msg


def test_planner_errors_name_key(tmp_path):
    base = """
duration = {duration}
[start]
lat = 48.0
lon = 47.9
alt = 10.0
heading_deg = 0.0
[takeoff]
[[route.waypoints]]
lat = 48.05
lon = 47.9
alt = 500.0
speed = 30.0
[[route.waypoints]]
lat = {lat2}
lon = {lon2}
alt = 500.0
speed = 30.0
"""
    # the second waypoint lies inside the turn circle at the first
    with pytest.raises(ConfigError) as exc:
        _gen(tmp_path, base.format(duration=900.0, lat2=48.0502, lon2=47.9015))
    msg = str(exc.value)
    assert "key 'route.waypoints.1'" in msg and "cannot be reached" in msg and "bad" not in msg
    # a landing that does not fit into the duration
    with pytest.raises(ConfigError, match=r"scn.toml: key .duration.: the landing ends a"):
        _gen(tmp_path, base.format(duration=600.0, lat2=48.05, lon2=47.98) + "[landing]\n")


def test_generate_convenience_and_bank_constant():
    assert G_BANK == G0
    c = generate("short", 10.0)
    assert len(c) == 6000 and c.t[-1] == 600.0


def test_half_angle_helper_matches_direct_trigonometry():
    """cos(a/2), sin(a/2) from cos a, sin a (the quaternion of the fast path) against
    math.cos/sin of a/2, for angles over several turns (unwrapped headings) and at the
    branch points (a = ±π/2 + kπ, a = π + 2kπ)."""
    from redins.sim.kinematics import _half

    a = np.concatenate([np.linspace(-20.0, 20.0, 4001),
                        np.array([k * math.pi / 2 for k in range(-12, 13)]),
                        np.array([k * math.pi / 2 for k in range(-12, 13)]) + 1e-9])
    for x in a:
        ch, sh = _half.py_func(x, math.cos(x), math.sin(x))
        assert abs(ch - math.cos(0.5 * x)) <= 2e-15 and abs(sh - math.sin(0.5 * x)) <= 2e-15, x


def test_quaternion_of_unwrapped_heading_continuous(paper):
    """The quaternion series is fitted in unwrapped heading: across the headings through
    ±180° of the circuits it stays a unit quaternion equal to the Euler angles'."""
    c = paper._run(300_001, 900_001, 100.0)  # 1.7 h of circuits at 100 Hz
    qd = np.array([rot.euler_to_quat(*e) for e in c.euler[::7]])
    qd *= np.where(qd[:, :1] < 0.0, -1.0, 1.0)
    np.testing.assert_allclose(c.q[::7], qd, atol=2e-12)
    assert np.ptp(np.unwrap(c.euler[:, 2])) > 4 * math.pi  # several full turns covered


def test_same_bits_for_any_number_of_threads():
    """The truth of a chunk is split over threads at epoch boundaries: 1, 2 and 3 threads
    give the same bits (each sample is evaluated by the same arithmetic, wherever)."""
    outs = []
    for w in (1, 2, 3):
        gen = TrajectoryGenerator("short", workers=w)
        # 20 000 samples per chunk: split into parts of ≥ _MIN_PART_SAMPLES by 2 or 3 threads
        chunks = [c for _, c in zip(range(2), gen.chunks(1000.0, 20.0))]
        # every field the generator fills (the optional ones it does not, e.g. temp_c, are None)
        fields = list(chunks[0].present_fields())
        assert {"t", "lat", "lon", "alt", "vel_ned", "q", "omega_b", "f_b", "dtheta", "dv"} <= set(fields)
        outs.append([np.concatenate([getattr(c, f) for c in chunks]) for f in fields])
    for o in outs[1:]:
        for a, b in zip(outs[0], o):
            assert a.shape == b.shape and np.array_equal(a, b)


def test_present_fields_names_exactly_the_fields_that_are_set():
    """present_fields: the fields given (here the six required ones plus airspeed), in
    declaration order, as the chunk's own arrays; the ones left None are absent."""
    m = 4
    q = np.tile([1.0, 0.0, 0.0, 0.0], (m, 1))
    c = TruthChunk(t=np.arange(m, dtype=float), lat=np.zeros(m), lon=np.zeros(m), alt=np.zeros(m),
                   vel_ned=np.zeros((m, 3)), q=q, airspeed=np.full(m, 20.0))
    got = c.present_fields()
    assert list(got) == ["t", "lat", "lon", "alt", "vel_ned", "q", "airspeed"]
    assert all(got[f] is getattr(c, f) for f in got)
