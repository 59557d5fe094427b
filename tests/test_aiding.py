"""Auxiliary sensors, ISA and WMM helpers against independent truths.

Truths used: published ISA values (ICAO/USSA 1976 tables), the ``ambiance`` package, the
hydrostatic equation; NOAA's published WMM2025 test values (report Table 6) and an
independent spherical-harmonic synthesis written here from the coefficient file; scipy's
rotations; pymap3d's geodetic→NED; closed-form statistics of Gauss-Markov processes.
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from ambiance import Atmosphere
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from scipy.special import lpmv

import pygeomag
from redins.core import baro, magfield
from redins.core.errors import ConfigError
from redins.sim import aiding as aux
from redins.sim.aiding import (
    AirspeedConfig,
    AuxConfig,
    AuxSensors,
    BarometerConfig,
    GnssConfig,
    MagnetometerConfig,
    TruthChunk,
)

LAT0, LON0, ALT0, YEAR0 = 48.0, 47.9, 1000.0, 2026.0  # the paper's Figure 6 area


def _with(model, **kw):
    """A validated copy of a pydantic config with some fields replaced."""
    return type(model)(**{**model.model_dump(), **kw})


def _static_truth(t, lat=LAT0, lon=LON0, alt=ALT0, q=(1.0, 0.0, 0.0, 0.0), **kw):
    n = t.size
    return TruthChunk(
        t=t, lat=np.full(n, np.radians(lat)), lon=np.full(n, np.radians(lon)),
        alt=np.broadcast_to(np.asarray(alt, float), (n,)).copy(), vel_ned=np.zeros((n, 3)),
        q=np.tile(np.asarray(q, float), (n, 1)), **kw,
    )


# ======================================================================================
# ISA
# ======================================================================================


def test_isa_published_points():
    # ICAO standard atmosphere tables (geopotential altitude)
    assert baro.pressure_from_altitude(0.0) == pytest.approx(101325.0, abs=1e-9)
    assert baro.pressure_from_altitude(11000.0, geopotential=True) == pytest.approx(22632.0, abs=0.1)
    assert baro.temperature_from_altitude(11000.0, geopotential=True) == pytest.approx(216.65, abs=1e-9)
    assert baro.pressure_from_altitude(20000.0, geopotential=True) == pytest.approx(5474.9, abs=0.1)
    assert baro.temperature_from_altitude(20000.0, geopotential=True) == pytest.approx(216.65, abs=1e-9)
    assert baro.pressure_from_altitude(32000.0, geopotential=True) == pytest.approx(868.02, abs=0.05)
    assert baro.temperature_from_altitude(5000.0, geopotential=True) == pytest.approx(255.65, abs=1e-9)
    # geometric 11 km is geopotential 10 981 m: 22 700 Pa (USSA 1976 geometric table)
    assert baro.pressure_from_altitude(11000.0) == pytest.approx(22700.0, abs=0.5)
    assert baro.geopotential_from_geometric(11000.0) == pytest.approx(10981.0, abs=0.5)  # USSA table


def test_isa_matches_ambiance_standard_day():
    h = np.linspace(-4000.0, 30000.0, 3401)  # geometric
    ref = Atmosphere(h)
    p = baro.pressure_from_altitude(h)
    rel = np.abs(p / ref.pressure - 1.0)
    assert np.max(rel[(h >= 0) & (h < 10900)]) < 1e-11
    assert np.max(rel) < 3e-6  # ambiance starts its other layers from rounded tables
    assert np.max(np.abs(baro.temperature_from_altitude(h) - ref.temperature)) < 1e-9
    assert np.max(np.abs(baro.air_density(p, ref.temperature) / ref.density - 1)) < 3e-6


def test_isa_hydrostatic_and_qnh_scaling_nonstandard_day():
    p0, T0 = 99500.0, 300.0
    H = np.linspace(-1000.0, 31000.0, 321)
    dh = 0.01
    dpdH = (baro.pressure_from_altitude(H + dh, p0, T0, geopotential=True)
            - baro.pressure_from_altitude(H - dh, p0, T0, geopotential=True)) / (2 * dh)
    p = baro.pressure_from_altitude(H, p0, T0, geopotential=True)
    T = baro.temperature_from_altitude(H, T0, geopotential=True)
    rho = p / (287.05287 * T)
    # hydrostatic equation in geopotential altitude: dp/dH = -rho·g0
    np.testing.assert_allclose(dpdH, -rho * 9.80665, rtol=1e-6)
    # ISA + ΔT: all layer temperatures shift by ΔT
    assert baro.temperature_from_altitude(11000.0, T0, geopotential=True) == pytest.approx(300.0 - 71.5)
    # QNH: the pressure ratio does not depend on p0
    np.testing.assert_allclose(p, p0 / 101325.0 * baro.pressure_from_altitude(H, 101325.0, T0, geopotential=True),
                               rtol=1e-13)


@settings(max_examples=200, deadline=None)
@given(
    h=st.floats(-4000.0, 30000.0),
    p0=st.floats(94000.0, 106000.0),
    T0=st.floats(250.0, 320.0),
    geopot=st.booleans(),
)
def test_isa_round_trip_below_1mm(h, p0, T0, geopot):
    p = baro.pressure_from_altitude(h, p0, T0, geopotential=geopot)
    h2 = baro.altitude_from_pressure(p, p0, T0, geopotential=geopot)
    assert abs(h2 - h) < 1e-3


def test_isa_vectorised_shapes_and_errors():
    h = np.array([[0.0, 1000.0], [5000.0, 12000.0]])
    p = baro.pressure_from_altitude(h)
    assert p.shape == (2, 2)
    np.testing.assert_allclose(baro.altitude_from_pressure(p), h, atol=1e-6)
    assert isinstance(baro.pressure_from_altitude(100.0), float)
    assert np.isnan(baro.pressure_from_altitude(np.array([np.nan]))[0])
    with pytest.raises(ValueError, match="outside"):
        baro.pressure_from_altitude(40000.0)
    with pytest.raises(ValueError, match="positive"):
        baro.altitude_from_pressure(-5.0)
    assert baro.msl_from_ellipsoidal(120.0, 20.0) == 100.0
    assert baro.ellipsoidal_from_msl(100.0, 20.0) == 120.0


# ======================================================================================
# WMM
# ======================================================================================

# NOAA WMM2025 report, Table 6 (WMM2025_TEST_VALUES): year, height km, lat, lon,
# X nT, Y nT, Z nT, D deg
WMM2025_TABLE6 = [
    (2025.0, 0.0, 80.0, 0.0, 6521.6, 145.9, 54791.5, 1.28),
    (2025.0, 0.0, 0.0, 120.0, 39677.8, -109.6, -10580.2, -0.16),
    (2025.0, 0.0, -80.0, 240.0, 6117.5, 15751.9, -52022.5, 68.78),
    (2025.0, 100.0, 80.0, 0.0, 6216.0, 92.4, 52598.8, 0.85),
    (2025.0, 100.0, 0.0, 120.0, 37688.6, -96.2, -10152.1, -0.15),
    (2025.0, 100.0, -80.0, 240.0, 5907.6, 14780.3, -49540.7, 68.21),
    (2027.5, 0.0, 80.0, 0.0, 6500.8, 294.5, 54869.4, 2.59),
    (2027.5, 0.0, 0.0, 120.0, 39701.6, -167.4, -10381.8, -0.24),
    (2027.5, 0.0, -80.0, 240.0, 6200.7, 15730.3, -51783.7, 68.49),
    (2027.5, 100.0, 80.0, 0.0, 6196.7, 233.8, 52670.5, 2.16),
    (2027.5, 100.0, 0.0, 120.0, 37711.5, -148.7, -9969.8, -0.23),
    (2027.5, 100.0, -80.0, 240.0, 5984.0, 14760.1, -49317.7, 67.93),
]


def _sh_field_nt(lat_deg, lon_deg, h_m, year):
    """Independent WMM synthesis (degree 12) from the bundled coefficient file: X, Y, Z nT."""
    cof = Path(pygeomag.__file__).parent / "wmm" / "WMM_2025.COF"
    rows = [ln.split() for ln in cof.read_text().splitlines()[1:]]
    rows = [tuple(map(float, r)) for r in rows if len(r) == 6]
    a_wgs, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    n_rad = a_wgs / math.sqrt(1 - e2 * math.sin(phi) ** 2)
    p = (n_rad + h_m) * math.cos(phi)
    z = (n_rad * (1 - e2) + h_m) * math.sin(phi)
    r = math.hypot(p, z)
    phic = math.atan2(z, p)
    theta = math.pi / 2 - phic
    a = 6371200.0
    dt = year - 2025.0

    def schmidt(n, m, th):
        norm = 1.0 if m == 0 else math.sqrt(2.0 * math.factorial(n - m) / math.factorial(n + m))
        return (-1) ** m * lpmv(m, n, math.cos(th)) * norm  # remove Condon-Shortley phase

    br = bt = bp = 0.0
    for n, m, g, h, gd, hd in rows:
        n, m = int(n), int(m)
        g, h = g + dt * gd, h + dt * hd
        ar = (a / r) ** (n + 2)
        P = schmidt(n, m, theta)
        dP = (schmidt(n, m, theta + 1e-6) - schmidt(n, m, theta - 1e-6)) / 2e-6
        cs = g * math.cos(m * lam) + h * math.sin(m * lam)
        br += (n + 1) * ar * cs * P
        bt -= ar * cs * dP
        bp += ar * m * (g * math.sin(m * lam) - h * math.cos(m * lam)) * P / math.sin(theta)
    xs, ys, zs = -bt, bp, -br  # geocentric north, east, down
    psi = phic - phi
    return np.array([xs * math.cos(psi) - zs * math.sin(psi), ys, xs * math.sin(psi) + zs * math.cos(psi)])


@pytest.mark.parametrize("row", WMM2025_TABLE6)
def test_wmm_matches_published_wmm2025_test_values(row):
    year, h_km, lat, lon, X, Y, Z, D = row
    b = magfield.field_ned(lat, lon, h_km * 1000.0, year) / magfield.NT
    np.testing.assert_allclose(b, [X, Y, Z], atol=0.1)  # published to 0.1 nT
    d, i = magfield.declination_inclination(lat, lon, h_km * 1000.0, year)
    assert math.degrees(d) == pytest.approx(D, abs=0.006)
    assert math.degrees(i) == pytest.approx(math.degrees(math.atan2(Z, math.hypot(X, Y))), abs=0.005)
    # the independent synthesis in this file reproduces the published values too
    np.testing.assert_allclose(_sh_field_nt(lat, lon, h_km * 1000.0, year), [X, Y, Z], atol=0.1)


def test_wmm_at_scenario_location_consistent():
    b = magfield.field_ned(LAT0, LON0, ALT0, YEAR0)
    ref = _sh_field_nt(LAT0, LON0, ALT0, YEAR0) * magfield.NT
    np.testing.assert_allclose(b, ref, atol=0.05e-9)
    r = pygeomag.GeoMag().calculate(glat=LAT0, glon=LON0, alt=ALT0 / 1000.0, time=YEAR0)
    assert np.linalg.norm(b) == pytest.approx(r.f * 1e-9, rel=1e-12)
    d, i = magfield.declination_inclination(LAT0, LON0, ALT0, YEAR0)
    assert math.degrees(d) == pytest.approx(r.d, abs=1e-9)
    assert math.degrees(i) == pytest.approx(r.i, abs=1e-9)
    assert np.hypot(b[0], b[1]) * math.cos(d) == pytest.approx(b[0], rel=1e-12)
    assert 20e-6 < np.linalg.norm(b) < 70e-6 and 0 < i < math.pi / 2  # mid-latitude, northern


def test_field_ned_vectorised_equals_pointwise():
    lat = np.array([47.95, 48.0, 48.02])
    lon = np.array([47.8, 47.9, 47.96])
    b = magfield.field_ned(lat, lon, 1500.0, YEAR0, interpolate=False)
    assert b.shape == (3, 3)
    for k in range(3):
        np.testing.assert_array_equal(b[k], magfield.field_ned(lat[k], lon[k], 1500.0, YEAR0))


def test_track_interpolation_error_and_chunking():
    rng = np.random.default_rng(7)
    n, dt, v = 12000, 1.0, 30.0  # 360 km of wandering track
    hd = np.cumsum(rng.normal(0.0, 0.05, n))
    lat = LAT0 + np.cumsum(v * dt * np.cos(hd)) / 111.2e3
    lon = LON0 + np.cumsum(v * dt * np.sin(hd)) / (111.2e3 * math.cos(math.radians(LAT0)))
    alt = 1000.0 + 3000.0 * np.sin(np.arange(n) / 2000.0)
    yr = YEAR0 + np.arange(n) * dt / (365.25 * 86400)
    tf = magfield.TrackField(2000.0)
    b = tf(lat, lon, alt, yr)
    sub = np.arange(0, n, 53)
    exact = magfield.field_ned(lat[sub], lon[sub], alt[sub], yr[sub], interpolate=False)
    assert np.max(np.abs(b[sub] - exact)) < 0.05e-9  # documented bound: ≲ 0.03 nT at 2 km
    assert tf.n_evaluations < 9 * 400  # far fewer WMM calls than points
    # the simulated magnetometer's spacing (10 km): remainder bound ½|∇²B|δ² ≈ 0.8 nT
    sim_spacing = inspect.signature(aux.Magnetometer).parameters["field_spacing_m"].default
    tf10 = magfield.TrackField(sim_spacing)
    assert np.max(np.abs(tf10(lat, lon, alt, yr)[sub] - exact)) < 0.5 * 1.5e-8 * sim_spacing**2 * 1e-9
    tf2 = magfield.TrackField(2000.0)
    cuts = [0, 1, 999, 1000, 4321, n]
    chunked = np.concatenate([tf2(lat[a:b_], lon[a:b_], alt[a:b_], yr[a:b_]) for a, b_ in zip(cuts[:-1], cuts[1:])])
    np.testing.assert_array_equal(chunked, b)


# ======================================================================================
# magnetometer
# ======================================================================================


def _ideal_mag(**kw):
    base = dict(noise_ut=0.0, resolution_ut=0.0, hard_iron_sigma_ut=0.0, soft_iron_sigma=0.0, range_ut=None)
    base.update(kw)
    return MagnetometerConfig(**base)


def test_magnetometer_level_north_gives_wmm_declination_inclination():
    t = np.arange(0.0, 2.0, 0.01)
    m = aux.Magnetometer(_ideal_mag(), np.random.default_rng(0), decimal_year0=YEAR0)
    out = m.step(_static_truth(t, alt=ALT0))
    assert out["t"].size == 100  # 50 Hz on a 100 Hz grid
    r = pygeomag.GeoMag().calculate(glat=LAT0, glon=LON0, alt=ALT0 / 1000.0, time=YEAR0)
    d = np.degrees(np.arctan2(out["mag_y"], out["mag_x"]))
    i = np.degrees(np.arctan2(out["mag_z"], np.hypot(out["mag_x"], out["mag_y"])))
    np.testing.assert_allclose(d, r.d, atol=1e-6)
    np.testing.assert_allclose(i, r.i, atol=1e-6)
    np.testing.assert_allclose(np.sqrt(out["mag_x"] ** 2 + out["mag_y"] ** 2 + out["mag_z"] ** 2), r.f / 1000.0, rtol=1e-9)


def test_magnetometer_any_attitude_rotates_back_to_wmm():
    rng = np.random.default_rng(3)
    n = 500
    t = np.arange(n) * 0.02
    rot = Rotation.random(n, random_state=11)
    xyzw = rot.as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])  # scalar first, body→NED
    truth = TruthChunk(t=t, lat=np.full(n, np.radians(LAT0)), lon=np.full(n, np.radians(LON0)),
                       alt=np.full(n, ALT0), vel_ned=np.zeros((n, 3)), q=q)
    m = aux.Magnetometer(_ideal_mag(), rng, decimal_year0=YEAR0)
    out = m.step(truth)
    body = np.column_stack([out["mag_x"], out["mag_y"], out["mag_z"]]) * 1e-6
    ned = rot.apply(body)  # scipy: body vector → NED with q_b→n
    d, i = magfield.declination_inclination_from_ned(ned)
    r = pygeomag.GeoMag().calculate(glat=LAT0, glon=LON0, alt=ALT0 / 1000.0, time=YEAR0)
    np.testing.assert_allclose(np.degrees(d), r.d, atol=1e-6)
    np.testing.assert_allclose(np.degrees(i), r.i, atol=1e-6)


def test_magnetometer_iron_noise_quantisation():
    n = 60000
    t = np.arange(n) * 0.02
    rot = Rotation.from_euler("ZYX", np.column_stack([np.linspace(0, 6, n), 0.2 * np.sin(t), 0.3 * np.cos(t)]))
    xyzw = rot.as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    truth = TruthChunk(t=t, lat=np.full(n, np.radians(LAT0)), lon=np.full(n, np.radians(LON0)),
                       alt=np.full(n, ALT0), vel_ned=np.zeros((n, 3)), q=q)
    S = ((1.02, 0.01, -0.005), (0.01, 0.98, 0.003), (-0.005, 0.003, 1.01))
    hard = (12.0, -7.5, 3.0)
    sigma = np.array([0.32, 0.32, 0.35])
    lsb = 0.0146
    cfg = MagnetometerConfig(rate_hz=50.0, noise_ut=tuple(sigma), hard_iron_ut=hard, soft_iron=S,
                             resolution_ut=lsb)
    out = aux.Magnetometer(cfg, np.random.default_rng(5), decimal_year0=YEAR0).step(truth)
    meas = np.column_stack([out["mag_x"], out["mag_y"], out["mag_z"]])
    b_ned = magfield.field_ned(LAT0, LON0, ALT0, YEAR0) * 1e6  # µT
    expected = rot.inv().apply(b_ned) @ np.array(S).T + np.array(hard)
    res = meas - expected
    k = meas.shape[0]
    assert k == n
    assert np.all(np.abs(res.mean(axis=0)) < 5 * sigma / math.sqrt(k))
    sd = res.std(axis=0)
    assert np.all(np.abs(sd / np.sqrt(sigma**2 + lsb**2 / 12) - 1) < 5 / math.sqrt(2 * k))
    np.testing.assert_allclose(meas / lsb, np.round(meas / lsb), atol=1e-6)


# ======================================================================================
# barometer
# ======================================================================================


def _climb_truth(rate_hz=50.0, h0=0.0, h1=10000.0, v_up=5.0, undulation=0.0, **kw):
    t = np.arange(0.0, (h1 - h0) / v_up + 1e-9, 1.0 / rate_hz)
    return _static_truth(t, alt=h0 + v_up * t + undulation, **kw)


def _dh_dp(h_m):
    """Independent sensitivity of geometric height to pressure, m/Pa: −1/(ρ g(h))."""
    ref = Atmosphere(h_m)
    r0 = 6356766.0
    return -1.0 / (ref.density * 9.80665 * (r0 / (r0 + h_m)) ** 2)


def test_barometer_inverts_to_true_altitude_within_error_budget():
    cfg = aux.load_aux_config("default").barometer
    truth = _climb_truth()
    b = aux.Barometer(cfg, np.random.default_rng(42))
    out = b.step(truth)
    t = out["t"]
    h_true = np.interp(t, truth.t, truth.alt)
    h_est = baro.altitude_from_pressure(out["baro_p"])  # the nav knows the take-off QNH
    # budget in pressure: bias + temperature effect + 5σ noise + ½ LSB + 5σ weather drift
    t_sensor = Atmosphere(h_true).temperature[:] - 273.15 + cfg.housing_offset_c
    sig_w = cfg.weather_sigma_hpa * 100.0 * np.sqrt(1.0 - np.exp(-2.0 * t / (cfg.weather_tau_h * 3600.0)))
    dp = (abs(b.bias_pa) + abs(cfg.temp_coeff_pa_per_k) * np.abs(t_sensor - cfg.t_ref_c)
          + 5 * cfg.noise_pa + cfg.resolution_pa / 2 + 5 * sig_w)
    bound = 1.02 * dp * np.abs(_dh_dp(h_true))
    err = h_est - h_true
    assert np.all(np.abs(err) <= bound)
    assert np.max(np.abs(err)) < 200.0  # and the budget itself is a sane size (< 2 % at 10 km)


def test_barometer_bias_sign_magnitude_and_undulation():
    cfg = BarometerConfig(noise_pa=0.0, bias_pa=100.0, weather_model="none", resolution_pa=0.0,
                          temp_coeff_pa_per_k=0.0)
    atm = aux.AtmosphereConfig(geoid_undulation_m=25.0)
    truth = _climb_truth(rate_hz=10.0, undulation=25.0)
    out = aux.Barometer(cfg, np.random.default_rng(1), atmosphere=atm).step(truth)
    h_msl_true = np.interp(out["t"], truth.t, truth.alt) - 25.0
    err = baro.altitude_from_pressure(out["baro_p"]) - h_msl_true
    np.testing.assert_allclose(err, 100.0 * _dh_dp(h_msl_true), rtol=0.01)  # +p bias → lower
    assert np.all(err < 0)


def test_barometer_noise_temperature_effect_and_temperature_sensor():
    cfg = BarometerConfig(noise_pa=1.5, weather_model="none", resolution_pa=0.0, temp_coeff_pa_per_k=2.0,
                          t_ref_c=25.0, temp_noise_c=0.0, temp_resolution_c=0.0)
    n = 50000
    t = np.arange(n) * 0.02
    truth = _static_truth(t, alt=2000.0, temp_c=np.full(n, 45.0))
    out = aux.Barometer(cfg, np.random.default_rng(2)).step(truth)
    p_ref = Atmosphere(2000.0).pressure[0]  # standard day, independent ISA
    res = out["baro_p"] - p_ref
    assert abs(res.mean() - 2.0 * (45.0 - 25.0)) < 5 * 1.5 / math.sqrt(n)
    assert abs(res.std() / 1.5 - 1) < 5 / math.sqrt(2 * n)
    np.testing.assert_array_equal(out["baro_t"], 45.0)
    # without a temperature truth: ISA air temperature + housing offset
    cfg2 = _with(cfg, housing_offset_c=5.0)
    out2 = aux.Barometer(cfg2, np.random.default_rng(2)).step(_static_truth(t[:100], alt=2000.0))
    np.testing.assert_allclose(out2["baro_t"], Atmosphere(2000.0).temperature[0] - 273.15 + 5.0, atol=1e-9)


def test_barometer_weather_random_walk_rate():
    cfg = BarometerConfig(rate_hz=2.0, noise_pa=0.0, weather_model="random_walk",
                          weather_rw_hpa_per_sqrt_h=1.0, resolution_pa=0.0)
    n = 40000
    truth = _static_truth(np.arange(n) * 0.5, alt=500.0)
    b = aux.Barometer(cfg, np.random.default_rng(9))
    b.step(truth)
    p0 = b.last_truth["p0"]
    assert p0[0] == pytest.approx(101325.0, abs=1e-9)  # starts at the scenario's QNH
    inc = np.diff(p0)  # iid N(0, q²·Δt), q = 100 Pa/√h = 1.667 Pa/√s, Δt = 0.5 s
    assert abs(inc.std() / (100.0 / 60.0 * math.sqrt(0.5)) - 1) < 5 / math.sqrt(2 * inc.size)


# ======================================================================================
# GNSS
# ======================================================================================


def _ar1_tolerances(phi, n, lag):
    """5σ tolerances of the sample std (relative) and of the lag autocorrelation (AR(1))."""
    rel_sd = 0.5 * math.sqrt(2 * (1 + phi**2) / ((1 - phi**2) * n))
    var_r = ((1 + phi**2) * (1 - phi ** (2 * lag)) / (1 - phi**2) - 2 * lag * phi ** (2 * lag)) / n
    return 5 * rel_sd, 5 * math.sqrt(var_r)


def _acf(x, lag):
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_gnss_gauss_markov_statistics():
    rate, tau = 10.0, 10.0
    sig = np.array([2.0, 3.0, 4.0])
    white = np.array([0.5, 0.0, 1.0])
    vsig = np.array([0.05, 0.05, 0.1])
    cfg = GnssConfig(rate_hz=rate, pos_sigma_m=tuple(sig), pos_tau_s=tau, pos_white_m=tuple(white),
                     vel_sigma_mps=tuple(vsig), vel_tau_s=tau, vel_white_mps=0.0)
    n = 300000
    t = np.arange(n) / rate
    truth = _static_truth(t)
    out = aux.GnssReceiver(cfg, np.random.default_rng(2024)).step(truth)
    assert out["t"].size == n
    e = np.column_stack(pymap3d.geodetic2ned(out["gnss_lat"], out["gnss_lon"], out["gnss_alt"], LAT0, LON0, ALT0))
    v = np.column_stack([out["gnss_vn"], out["gnss_ve"], out["gnss_vd"]])
    lag = int(tau * rate)
    phi = math.exp(-1.0 / (tau * rate))
    tol_sd, tol_r = _ar1_tolerances(phi, n, lag)
    for j in range(3):
        total = math.hypot(sig[j], white[j])
        assert abs(e[:, j].std() / total - 1) < tol_sd
        assert abs(_acf(e[:, j], lag) - math.exp(-1) * sig[j] ** 2 / total**2) < tol_r
        assert abs(v[:, j].std() / vsig[j] - 1) < tol_sd
        assert abs(_acf(v[:, j], lag) - math.exp(-1)) < tol_r
        assert abs(e[:, j].mean()) < 5 * sig[j] * math.sqrt((1 + phi) / ((1 - phi) * n)) + 5 * white[j] / math.sqrt(n)


def test_gnss_outages_exactly_nan():
    windows = [(100.0, 150.0), (300.05, 300.35), (599.9, 700.0)]
    cfg = GnssConfig(rate_hz=10.0)
    t = np.arange(0.0, 650.0, 0.01)
    out = aux.GnssReceiver(cfg, np.random.default_rng(1), outages=windows).step(_static_truth(t))
    ts = out["t"]
    expected = np.zeros(ts.size, bool)
    for a, b in windows:
        expected |= (ts >= a - 1e-9) & (ts <= b + 1e-9)
    assert expected.sum() > 500
    for c in aux.GnssReceiver.columns:
        np.testing.assert_array_equal(np.isnan(out[c]), expected)


def test_gnss_latency_reports_delayed_truth():
    cfg = GnssConfig(rate_hz=5.0, pos_sigma_m=0.0, pos_white_m=0.0, vel_sigma_mps=0.0, vel_white_mps=0.0,
                     latency_s=0.35)
    n = 3000
    t = np.arange(n) * 0.01
    lat = np.radians(LAT0) + 1e-6 * t  # linear motion: interpolation is exact
    v = np.column_stack([3.0 + 0.1 * t, np.zeros(n), -0.5 * np.ones(n)])
    truth = TruthChunk(t=t, lat=lat, lon=np.full(n, np.radians(LON0)), alt=100.0 + 2.0 * t, vel_ned=v,
                       q=np.tile([1.0, 0, 0, 0], (n, 1)))
    def run(cuts):
        g = aux.GnssReceiver(cfg, np.random.default_rng(0))
        parts = [g.step(TruthChunk(t=truth.t[a:b], lat=truth.lat[a:b], lon=truth.lon[a:b], alt=truth.alt[a:b],
                                   vel_ned=truth.vel_ned[a:b], q=truth.q[a:b]))
                 for a, b in zip(cuts[:-1], cuts[1:])]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    out = run([0, 1234, 1300, n])
    # chunks shorter than the latency (the kept history then spans chunks) and one chunk:
    # the same fixes bit for bit
    for cuts in ([0, 1234, 1250, 1262, 1263, 1300, n], [0, n], [0, 7, 20, 21, 900, n]):
        other = run(cuts)
        for k in out:
            np.testing.assert_array_equal(other[k], out[k], err_msg=f"{k} {cuts}")
    ts = out["t"]
    early = ts < 0.35 - 1e-9
    assert early.sum() == 2 and np.all(np.isnan(out["gnss_lat"][early]))
    td = ts[~early] - 0.35
    np.testing.assert_allclose(out["gnss_lat"][~early], np.degrees(np.radians(LAT0) + 1e-6 * td), rtol=0, atol=1e-10)
    np.testing.assert_allclose(out["gnss_alt"][~early], 100.0 + 2.0 * td, atol=1e-9)
    np.testing.assert_allclose(out["gnss_vn"][~early], 3.0 + 0.1 * td, atol=1e-12)


# ======================================================================================
# airspeed, schedule, reproducibility, presets
# ======================================================================================


def test_airspeed_air_relative_speed_scale_and_noise():
    n = 40000
    t = np.arange(n) * 0.05
    v = np.column_stack([25.0 + np.sin(t / 50), 3.0 * np.ones(n), -1.0 * np.ones(n)])
    wind = np.array([-5.0, 4.0, 0.0])
    truth = TruthChunk(t=t, lat=np.full(n, np.radians(LAT0)), lon=np.full(n, np.radians(LON0)),
                       alt=np.full(n, 500.0), vel_ned=v, q=np.tile([1.0, 0, 0, 0], (n, 1)), wind_ned=wind)
    tas = np.linalg.norm(v - wind, axis=1)
    cfg = AirspeedConfig(rate_hz=20.0, noise_mps=0.0, scale_factor_error=0.03)
    out = aux.Airspeed(cfg, np.random.default_rng(0)).step(truth)
    np.testing.assert_allclose(out["airspeed"], 1.03 * tas, rtol=1e-12)
    out2 = aux.Airspeed(_with(cfg, noise_mps=0.4, scale_factor_error=0.0), np.random.default_rng(1)).step(truth)
    r = out2["airspeed"] - tas
    assert abs(r.std() / 0.4 - 1) < 5 / math.sqrt(2 * n) and abs(r.mean()) < 5 * 0.4 / math.sqrt(n)


def test_sample_schedule_rates_and_counters():
    t = np.arange(0.0, 10.0, 0.01)  # 100 Hz truth
    for rate, expect in [(50.0, 500), (40.0, 400), (1.0, 10), (200.0, 1000)]:
        cfg = AirspeedConfig(rate_hz=rate, noise_mps=0.0)
        out = aux.Airspeed(cfg, np.random.default_rng(0)).step(_static_truth(t))
        assert out["t"].size == expect
        assert np.all(np.isin(out["t"], t))  # every sample is a truth/log epoch
        if rate <= 100.0:
            np.testing.assert_array_equal(out["counter"], np.arange(expect))
            nominal = np.arange(expect) / rate
            assert np.all((out["t"] - nominal >= -1e-9) & (out["t"] - nominal < 0.01))


def _flight_truth(n=12000, dt=0.01):
    t = np.arange(n) * dt
    hd = 0.3 * np.sin(t / 20)
    vn, ve = 30 * np.cos(hd), 30 * np.sin(hd)
    lat = np.radians(LAT0) + np.cumsum(vn) * dt / 6.37e6
    lon = np.radians(LON0) + np.cumsum(ve) * dt / (6.37e6 * math.cos(math.radians(LAT0)))
    q = np.column_stack([np.cos(hd / 2), np.zeros(n), np.zeros(n), np.sin(hd / 2)])
    return TruthChunk(t=t, lat=lat, lon=lon, alt=800.0 + 2 * t, vel_ned=np.column_stack([vn, ve, -2 * np.ones(n)]),
                      q=q, wind_ned=np.array([3.0, -2.0, 0.0]))


def _run(cfg, seed, truth, cuts):
    s = AuxSensors(cfg, np.random.default_rng(seed), decimal_year0=YEAR0)
    parts = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        parts.append(s.step(TruthChunk(t=truth.t[a:b], lat=truth.lat[a:b], lon=truth.lon[a:b], alt=truth.alt[a:b],
                                       vel_ned=truth.vel_ned[a:b], q=truth.q[a:b], wind_ned=truth.wind_ned[a:b])))
    return {name: {k: np.concatenate([p[name][k] for p in parts]) for k in parts[0][name]} for name in parts[0]}


def test_seeded_reproducibility_and_chunk_invariance():
    base = aux.load_aux_config("default")
    cfg = _with(base, gnss=_with(base.gnss, latency_s=0.2, outages=[(30.0, 45.0)]).model_dump())
    truth = _flight_truth()
    n = len(truth)
    one = _run(cfg, 123, truth, [0, n])
    again = _run(cfg, 123, truth, [0, n])
    chunked = _run(cfg, 123, truth, [0, 1, 777, 778, 5000, 9999, n])
    other = _run(cfg, 124, truth, [0, n])
    assert set(one) == {"magnetometer", "barometer", "gnss", "airspeed"}
    for name in one:
        for k in one[name]:
            np.testing.assert_array_equal(one[name][k], again[name][k])
            np.testing.assert_array_equal(one[name][k], chunked[name][k])
    assert not np.allclose(one["barometer"]["baro_p"], other["barometer"]["baro_p"])
    assert not np.allclose(one["magnetometer"]["mag_x"], other["magnetometer"]["mag_x"])
    # placing on the log grid: NaN where no sample
    cols = aux.to_log_columns(truth.t, one["gnss"])
    assert np.isfinite(cols["gnss_lat"]).sum() == np.isfinite(one["gnss"]["gnss_lat"]).sum()
    assert cols["gnss_lat"].size == n


def test_shipped_presets_load():
    for name in ("default", "low-cost"):
        cfg = aux.load_aux_config(name)
        assert isinstance(cfg, AuxConfig) and cfg.barometer is not None and cfg.gnss is not None
    assert aux.load_aux_config("low-cost").airspeed is None


@pytest.mark.parametrize(
    "text, key, reason",
    [
        ("[magnetometer]\nnoise_ut = [0.3, -0.1, 0.3]\n", "magnetometer.noise_ut.1", "greater than or equal to 0"),
        ("[barometer]\nrate_hz = 0\n", "barometer.rate_hz", "greater than 0"),
        ("[gnss]\noutages = [[10.0, 5.0]]\n", "gnss.outages", "t_end"),
        ("[gnss]\nsigma_typo = 1.0\n", "gnss.sigma_typo", "Extra inputs are not permitted"),
        ("[barometer]\nweather_model = \"sunny\"\n", "barometer.weather_model", "gauss_markov"),
        ("[magnetometer]\nsoft_iron = [[1,0,0],[0,1,0],[0,0,-1]]\n", "magnetometer.soft_iron", "proper"),
    ],
)
def test_invalid_preset_refused_naming_file_key_reason(tmp_path, text, key, reason):
    p = tmp_path / "bad-aux.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        aux.load_aux_config(p)
    msg = str(ei.value)
    assert str(p) in msg and f"'{key}'" in msg and reason in msg


def test_unparsable_or_missing_preset(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[gnss\nrate_hz = 5")
    with pytest.raises(ConfigError, match="not valid TOML"):
        aux.load_aux_config(p)
    with pytest.raises(ConfigError, match="unknown aiding preset"):
        aux.load_aux_config("no-such-preset")


def test_schedule_and_log_positions_match_numpy():
    """The merge kernels of _Schedule.select and to_log_columns against np.searchsorted /
    np.unique on jittered grids (independent truth: NumPy)."""
    from redins.sim.aiding import _log_positions, _schedule_kernel

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.002, 0.03, 5000))
    for period, n0 in ((0.02, 0), (0.2, 3), (0.013, 10), (0.5, 0)):
        t0 = float(t[0])
        k_max = int(np.floor((t[-1] - t0) / period + 1e-6))
        ks = np.arange(n0, k_max + 1, dtype=np.int64)
        ref = np.searchsorted(t, t0 + ks * period - 1e-6 * period, side="left")
        ref_u, first = np.unique(ref, return_index=True)
        idx, kk, step = _schedule_kernel(t, t0, period, n0, k_max, 1e-6 * period)
        np.testing.assert_array_equal(idx, ref_u)
        np.testing.assert_array_equal(kk, ks[first])
        d = np.unique(np.diff(ref_u))
        assert step == (d[0] if d.size == 1 else -1)
    # an even grid: the step the selection's rows are sliced with
    te = np.arange(1, 3001) * 0.01
    for period, want in ((0.02, 2), (0.01, 1), (0.05, 5), (0.03, 3), (0.025, -1)):
        k_max = int(np.floor((te[-1] - te[0]) / period + 1e-6))
        idx, _, step = _schedule_kernel(te, float(te[0]), period, 0, k_max, 1e-6 * period)
        assert step == want, period
        if step > 0:
            np.testing.assert_array_equal(np.arange(te.size)[slice(idx[0], idx[-1] + 1, step)], idx)
    sub = np.sort(rng.choice(t, 700, replace=False))
    pos, ok = _log_positions(t, sub)
    assert ok
    np.testing.assert_array_equal(pos, np.searchsorted(t, sub))
    # the step to_log_columns slices with: even spacing only
    from redins.sim.aiding import _even_step

    for p_, want in (([3, 5, 7, 9], 2), ([4], 1), ([1, 2, 4], -1), ([], -1), ([2, 2], -1), ([0, 3, 6, 10], -1)):
        assert _even_step(np.array(p_, dtype=np.int64)) == want, p_
    assert not _log_positions(t, np.array([t[3] + 1e-4]))[1]
    assert not _log_positions(t, np.array([np.nan]))[1]
    assert not _log_positions(t, np.array([t[-1] + 1.0]))[1]


def test_isa_single_layer_path_equals_the_per_sample_layer_formula():
    """pressure/temperature_from_altitude take a shortcut when every altitude is in one
    layer: it must give the general formula's values bit for bit, in every layer, across
    a boundary (general path), with NaN and for non-standard p0, T0."""
    from redins.core import baro

    rng = np.random.default_rng(11)

    def reference(h, p0, T0):  # the layer formulas, sample by sample, on Python floats
        out_p, out_t = [], []
        Tb, pb = baro._layer_bases(p0, T0)
        for x in h:
            H = baro.R0_GEOPOTENTIAL * x / (baro.R0_GEOPOTENTIAL + x)
            i = int(np.clip(np.searchsorted(baro._H_BASE, H, side="right") - 1, 0, 2))
            a = baro._DTDH[i]
            dH = H - baro._H_BASE[i]
            if a == 0.0:
                out_p.append(pb[i] * np.exp(-baro.G0 * dH / (baro.R_AIR * Tb[i])))
            else:
                out_p.append(pb[i] * np.power((Tb[i] + a * dH) / Tb[i], -baro.G0 / (a * baro.R_AIR)))
            out_t.append(Tb[i] + a * dH)
        return np.array(out_p), np.array(out_t)

    for lo, hi in ((-4000.0, 10990.0), (11100.0, 19900.0), (20100.0, 31000.0), (500.0, 15000.0),
                   (10999.0, 11001.0)):
        for p0, T0 in ((101325.0, 288.15), (99000.0, 300.0)):
            h = rng.uniform(lo, hi, 400)
            rp, rt = reference(h, p0, T0)
            np.testing.assert_allclose(baro.pressure_from_altitude(h, p0, T0), rp, rtol=2e-16, atol=0)
            np.testing.assert_allclose(baro.temperature_from_altitude(h, T0), rt, rtol=2e-16, atol=0)
            # bit for bit the general path's values: forced by one altitude in another layer
            other = 25000.0 if hi < 20000.0 else 0.0
            both = baro.pressure_from_altitude(np.append(h, other), p0, T0)
            np.testing.assert_array_equal(baro.pressure_from_altitude(h, p0, T0), both[:-1])
            both_t = baro.temperature_from_altitude(np.append(h, other), T0)
            np.testing.assert_array_equal(baro.temperature_from_altitude(h, T0), both_t[:-1])
    h = np.array([100.0, np.nan, 12000.0])
    p = baro.pressure_from_altitude(h)
    assert np.isnan(p[1]) and p[0] == baro.pressure_from_altitude(100.0) and p[2] == baro.pressure_from_altitude(12000.0)


def test_isa_inverse_single_layer_path_equals_the_general_path():
    """altitude_from_pressure takes a shortcut when every pressure is in one layer: bit
    for bit the general path's values (forced by one pressure in another layer), in every
    layer, geometric and geopotential, for non-standard p0, T0; NaN takes the general path."""
    from redins.core import baro

    rng = np.random.default_rng(12)
    for p0, T0 in ((101325.0, 288.15), (99000.0, 300.0)):
        _, pb = baro._layer_bases(p0, T0)
        lo, hi = baro.pressure_range(p0, T0)
        edges = [hi, pb[1], pb[2], lo]  # layer 0: (pb[1], hi], layer 1: (pb[2], pb[1]], layer 2
        for j in range(3):
            p = rng.uniform(edges[j + 1] * 1.0001, edges[j] * 0.9999, 300)
            assert baro._single_pressure_layer(p, pb) == j
            other = edges[3] * 1.01 if j < 2 else edges[0] * 0.99
            for geo in (False, True):
                one = baro.altitude_from_pressure(p, p0, T0, geopotential=geo)
                both = baro.altitude_from_pressure(np.append(p, other), p0, T0, geopotential=geo)
                np.testing.assert_array_equal(one, both[:-1])
                # and it inverts the forward model
                h = baro.pressure_from_altitude(one, p0, T0, geopotential=geo)
                np.testing.assert_allclose(h, p, rtol=1e-12)
    p = np.array([90000.0, np.nan, 95000.0])
    assert baro._single_pressure_layer(p, baro._layer_bases(101325.0, 288.15)[1]) == -1
    h = baro.altitude_from_pressure(p)
    assert np.isnan(h[1]) and h[0] == baro.altitude_from_pressure(np.array([90000.0, 80000.0, 70000.0]))[0]


def test_isa_inverse_of_one_sample_equals_the_array_path():
    """altitude_from_pressure on one or two samples (the real-time chain's float path)
    equals the array path to round-off in every layer, geometric and geopotential, and
    refuses the same inputs; and it inverts pressure_from_altitude."""
    from redins.core import baro

    lo, hi = baro.pressure_range()
    p = np.random.default_rng(5).uniform(lo, hi, 3000)
    for geo in (False, True):
        vec = baro.altitude_from_pressure(p, geopotential=geo)
        one = np.array([baro.altitude_from_pressure(float(x), geopotential=geo) for x in p])
        two = baro.altitude_from_pressure(p[:2], geopotential=geo)
        assert np.max(np.abs(one - vec)) < 1e-9 and np.max(np.abs(two - vec[:2])) < 1e-9
    h = np.array([-300.0, 5000.0, 15000.0, 30000.0])
    back = [baro.altitude_from_pressure(float(baro.pressure_from_altitude(x))) for x in h]
    assert np.allclose(back, h, atol=1e-6)
    assert math.isnan(baro.altitude_from_pressure(math.nan))
    for bad in (0.0, -5.0, lo * 0.5, hi * 1.5):
        with pytest.raises(ValueError):
            baro.altitude_from_pressure(bad)


# ======================================================================================
# the one truth type
# ======================================================================================


def test_one_truth_type_shared_by_trajectory_and_aiding():
    """sim.aiding's TruthChunk is the trajectory's (sim.truth): one set of field names;
    shapes are checked, a (3,) wind is broadcast, unknown fields stay None through
    slice and concatenate."""
    from redins.sim import truth as sim_truth

    assert TruthChunk is sim_truth.TruthChunk
    t = np.arange(5) * 0.01
    tr = _static_truth(t, wind_ned=np.array([3.0, -2.0, 0.0]))
    assert tr.wind_ned.shape == (5, 3) and np.all(tr.wind_ned[:, 0] == 3.0)
    assert tr.euler is None and tr.f_b is None and tr.temp_c is None
    both = TruthChunk.concatenate([tr.slice(0, 2), tr.slice(2, 5)])
    assert np.array_equal(both.t, t) and both.euler is None and both.wind_ned.shape == (5, 3)
    with pytest.raises(ValueError, match="vel_ned"):
        TruthChunk(t=t, lat=tr.lat, lon=tr.lon, alt=tr.alt, vel_ned=np.zeros((4, 3)), q=tr.q)
    with pytest.raises(ValueError, match="strictly increasing"):
        TruthChunk(t=t[::-1], lat=tr.lat, lon=tr.lon, alt=tr.alt, vel_ned=tr.vel_ned, q=tr.q)
