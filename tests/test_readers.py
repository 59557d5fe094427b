"""Readers of real logs (PX4 ULog, ArduPilot DataFlash, mapped CSV), resampling, and the
chain on real data against the logs' own solutions.

The real logs are read from ../shared/data (relative to the project root) and the tests
that need them skip with a message where that folder is absent. Independent truths used:
WGS84 normal gravity and the WMM at the log's position, the autopilot's own estimates
(its attitude, its accelerometer-bias estimate, its own corrected sensor output and baro
altitude), and for the synthetic tests exact integrals of known signals.
"""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from conftest import require
from redins.core import earth
from redins.nav.reallog import read_any, load_any_log
from redins.io.readers.resample import epoch_grid, mean_over_epochs, place_samples, timing_report

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PX4_SAMPLE = DATA / "px4-sample.ulg"
PX4_VTOL = DATA / "px4-vtol-static.ulg"
ARDUPLANE = DATA / "arduplane-test.bin"


_READER_EXTRA = {".ulg": "pyulog", ".bin": "pymavlink"}  # the optional modules that read them


def need(path: Path):
    """Skip unless the sample log is there and the extra that reads it is installed."""
    if not path.exists():
        pytest.skip(f"real sample log {path} not available (the shared data folder {DATA} is absent)")
    if path.suffix in _READER_EXTRA:
        require(_READER_EXTRA[path.suffix])


# pyulog's sample log has no GNSS. Its magnetometer fixes where it was recorded: the
# measured field (47.9 µT, inclination 63°, checked below against the WMM) is Zurich's,
# where PX4/pyulog are developed. The position enters gravity, Earth rate and the WMM.
ZURICH = dict(lat=47.38, lon=8.54, alt=410.0)


def _rest_mean(real, t0, t1, cols="accel"):
    sel = (real.t > t0) & (real.t <= t1)
    return np.nanmean(getattr(real, cols)[sel], axis=0)


# --------------------------------------------------------------------------------------
# resampling (synthetic, exact)
# --------------------------------------------------------------------------------------

def test_interval_samples_integral_preserved_with_jitter_and_gap():
    rng = np.random.default_rng(0)
    dt = 0.004 + rng.uniform(-4e-4, 4e-4, 3000)
    dt[1500] = 0.06  # a 60 ms logger gap (> 3 × median): not covered
    t = 0.1 + np.cumsum(dt)
    w = np.sin(0.7 * t) + 0.3  # mean rate over each sample interval (any values)
    edges = epoch_grid(t[0] - dt[0], t[-1], 200.0)
    mean, cov = mean_over_epochs(t, w, edges, kind="interval", dt_first=dt[0])
    ok = np.isfinite(mean)
    # the integral over fully covered epochs equals the integral of the piecewise-constant
    # rate over the same span, computed independently sample by sample
    lo, hi = edges[:-1][ok & (cov > 0.999)], edges[1:][ok & (cov > 0.999)]
    starts = t - dt
    for a, b, m in list(zip(lo, hi, mean[ok & (cov > 0.999)]))[::37]:
        ov = np.clip(np.minimum(t, b) - np.maximum(starts, a), 0, None)
        assert m == pytest.approx(np.sum(w * ov) / (b - a), rel=1e-9, abs=1e-12)
    # epochs inside the gap are NaN, not interpolated
    gap = (edges[1:] > t[1499] + 0.002) & (edges[:-1] < t[1500] - 0.02)
    assert gap.sum() >= 5 and np.all(np.isnan(mean[gap]))
    rep = timing_report(t, "x")
    assert rep.rate_hz == pytest.approx(250.0, rel=0.01) and rep.n_gaps == 1
    assert rep.max_gap_s == pytest.approx(0.06) and 1e-4 < rep.jitter_std_s < 4e-4


def test_point_samples_exact_for_linear_signal():
    t = np.sort(np.random.default_rng(1).uniform(0, 10, 700))
    x = 2.0 + 0.5 * t  # linear: its trapezoidal integral is exact
    edges = epoch_grid(t[0], t[-1], 20.0)
    mean, _ = mean_over_epochs(t, x, edges, kind="point", max_gap=np.inf)  # random spacing: no gap rule
    mid = 0.5 * (edges[:-1] + edges[1:])
    ok = np.isfinite(mean)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(mean[ok], 2.0 + 0.5 * mid[ok], rtol=1e-12)


def test_place_samples():
    edges = np.arange(0, 1.01, 0.1)
    v = place_samples(np.array([0.05, 0.31, 0.35, 0.999]), np.array([1.0, 2.0, 3.0, 4.0]), edges)
    assert v[1] == 1.0 and v[4] == 3.0 and v[10] == 4.0 and np.isnan(v[2]) and np.isnan(v[0])


# --------------------------------------------------------------------------------------
# mapping TOML (synthetic)
# --------------------------------------------------------------------------------------

def test_mapped_csv_units_and_frame(tmp_path):
    n = 2000
    t_us = (np.arange(n) * 5000 + 123).astype(np.int64)  # 200 Hz, µs
    w_frd = np.array([0.1, -0.2, 0.3])  # rad/s body FRD
    f_frd = np.array([0.5, 0.2, -9.7])  # m/s²
    m_frd = np.array([20.0, -3.0, 42.0])  # µT
    flu = np.diag([1.0, -1.0, -1.0])
    df = pd.DataFrame({"ts": t_us,
                       **{f"g{a}": np.full(n, math.degrees(v)) for a, v in zip("xyz", flu @ w_frd)},
                       **{f"a{a}": np.full(n, v / 9.80665) for a, v in zip("xyz", flu @ f_frd)},
                       **{f"m{a}": np.full(n, v / 100.0) for a, v in zip("xyz", flu @ m_frd)},
                       "p": np.full(n, 1013.25)})
    log = tmp_path / "other.csv"
    df.to_csv(log, index=False)
    mp = tmp_path / "other.mapping.toml"
    mp.write_text('''[time]\ncolumn = "ts"\nunit = "us"\nsamples = "point"\n
[[imu]]\ngyro = ["gx", "gy", "gz"]\ngyro_unit = "deg/s"\naccel = ["ax", "ay", "az"]\naccel_unit = "g"\nframe = "FLU"\n
[aux]\nmag = {columns = ["mx", "my", "mz"], unit = "gauss", frame = "FLU"}\nbaro_p = {column = "p", unit = "hPa"}\n
[initial]\nlat = 10.0\nlon = 20.0\n''')
    real = read_any(log)
    assert real.gyro.shape[1] == 3 and real.rate_hz == pytest.approx(200.0)
    np.testing.assert_allclose(np.nanmean(real.gyro[1:], 0) @ real.h_gyro, w_frd, rtol=1e-9)  # H = I here
    np.testing.assert_allclose(real.h_gyro, flu.T, atol=1e-12)
    # the block's LS estimate in the body frame is the FRD truth
    fb = np.linalg.lstsq(real.h_accel, np.nanmean(real.accel[1:], 0), rcond=None)[0]
    np.testing.assert_allclose(fb, f_frd, rtol=1e-9)
    mag = np.array([np.nanmean(real.aux[c]) for c in ("mag_x", "mag_y", "mag_z")])
    np.testing.assert_allclose(mag, m_frd, rtol=1e-9)
    assert np.nanmean(real.aux["baro_p"]) == pytest.approx(101325.0)
    sl, ref = load_any_log(log)
    assert ref is None and sl.sidecar.initial.lat == 10.0 and sl.h_accel.shape == (3, 3)
    mp.write_text(mp.read_text().replace('gyro_unit = "deg/s"', 'gyro_unit = "m/s"'))
    from redins.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"other\.mapping\.toml: key 'imu\.0\.gyro_unit': unit 'm/s' is a speed"):
        read_any(log)


def test_mapped_single_axis_channels_skewed(tmp_path):
    """Four single-axis channels with their axes (a skewed redundant block) in mrad/s and mg."""
    n = 400
    c = 1.0 / math.sqrt(3.0)
    H = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [c, c, c]])
    w = np.array([0.1, 0.2, -0.3])
    f = np.array([0.3, -0.1, -9.8])
    df = pd.DataFrame({"t": np.arange(n) * 0.01, **{f"w{k}": np.full(n, 1e3 * H[k] @ w) for k in range(4)},
                       **{f"a{k}": np.full(n, H[k] @ f / 9.80665e-3) for k in range(4)}})
    df.to_parquet(tmp_path / "skew.parquet")
    ax = lambda k: "[" + ", ".join(repr(float(x)) for x in H[k]) + "]"  # noqa: E731
    toml = '[time]\ncolumn = "t"\n' + "".join(
        f'[[gyro]]\ncolumn = "w{k}"\nunit = "mrad/s"\naxis = {ax(k)}\n' for k in range(4)) + "".join(
        f'[[accel]]\ncolumn = "a{k}"\nunit = "mg"\naxis = {ax(k)}\n' for k in range(4))
    (tmp_path / "skew.mapping.toml").write_text(toml)
    real = read_any(tmp_path / "skew.parquet", lat=0.0, lon=0.0)
    assert real.gyro.shape[1] == 4 and real.h_accel.shape == (4, 3)
    np.testing.assert_allclose(real.h_gyro, H, atol=1e-15)
    np.testing.assert_allclose(np.linalg.lstsq(H, np.nanmean(real.gyro[1:], 0), rcond=None)[0], w, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.lstsq(H, np.nanmean(real.accel[1:], 0), rcond=None)[0], f, rtol=1e-9)
    assert [i.columns for i in real.instances] == [[0, 1, 2], [3], [0, 1, 2], [3]]


# --------------------------------------------------------------------------------------
# PX4 ULog: px4-sample.ulg (AUAV-X2.1, hand-tilted, no GNSS)
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sample():
    need(PX4_SAMPLE)
    return read_any(PX4_SAMPLE, **ZURICH)


def test_px4_sample_counts_rates_units(sample):
    r = sample
    print("\n" + r.summary())
    assert r.meta["imu_source"] == "combined" and r.gyro.shape[1] == 3
    g, a = r.instances[0].timing, r.instances[1].timing
    assert g.n == 17070 and a.n == 17070
    assert g.rate_hz == pytest.approx(250.0, rel=0.01) and r.rate_hz == pytest.approx(250.0)
    assert 60.0 < g.span_s < 70.0
    # at rest from 8 s to the end (PX4's attitude is constant there)
    f = _rest_mean(r, 8.0, 68.0)
    w = _rest_mean(r, 8.0, 68.0, "gyro")
    gloc = earth.gravity(math.radians(ZURICH["lat"]), ZURICH["alt"])
    b = np.array(r.meta["autopilot_accel_bias"]["sensor_combined"]["bias_body"])
    dev_raw = np.linalg.norm(f) / gloc - 1
    dev_cor = np.linalg.norm(f - b) / gloc - 1
    print(f"resting |f| = {np.linalg.norm(f):.4f} m/s² ({100 * dev_raw:+.2f} % of local gravity {gloc:.4f}); "
          f"minus PX4's own accelerometer-bias estimate {b}: {100 * dev_cor:+.2f} %; gyro bias "
          f"{np.degrees(np.linalg.norm(w)):.3f} °/s")
    assert abs(dev_cor) < 0.01
    assert 1e-4 < np.linalg.norm(w) < 0.02  # rad/s: a calibrated consumer MEMS gyro's residual
    # magnetometer: gauss → µT, and the field is the WMM's at the assumed position
    from redins.nav.align import level
    from redins.core.magfield import field_ned
    from redins.core.rotations import euler_to_dcm

    sel = (r.t > 8.0) & (r.t <= 68.0)
    m = np.array([np.nanmean(r.aux[c][sel]) for c in ("mag_x", "mag_y", "mag_z")])
    roll, pitch = level(f)
    bn = np.asarray(euler_to_dcm(roll, pitch, 0.0)) @ m
    incl = math.degrees(math.atan2(bn[2], math.hypot(bn[0], bn[1])))
    wmm = np.asarray(field_ned(ZURICH["lat"], ZURICH["lon"], ZURICH["alt"], 2016.5, allow_outside_lifespan=True))
    wmm_incl = math.degrees(math.atan2(wmm[2], math.hypot(wmm[0], wmm[1])))
    print(f"magnetometer {np.linalg.norm(m):.1f} µT, inclination {incl:.1f}° (WMM Zurich {1e6 * np.linalg.norm(wmm):.1f} "
          f"µT, {wmm_incl:.1f}°)")
    assert abs(incl - wmm_incl) < 2.0
    assert abs(np.linalg.norm(m) / (1e6 * np.linalg.norm(wmm)) - 1) < 0.05


def test_load_any_log_passes_the_user_position_to_the_reader():
    """The entry point of `redins nav`: the sidecar/override position reaches the reader
    (initial state and, when asked for, the stationary pseudo-fixes are built there); a
    log without GNSS runs as an attitude and heading reference (levelling + magnetometer)."""
    need(PX4_SAMPLE)
    user = {"initial": {"lat": 47.38, "lon": 8.54, "alt": 410.0}}
    sl, ref = load_any_log(PX4_SAMPLE, overrides=user)
    nav = sl.sidecar.nav.model_dump()
    assert sl.sidecar.initial.lat == 47.38 and nav["preset"] == "consumer"
    assert "gnss_lat" not in sl.aux and set(nav["aids"]) == {"mag", "level"}
    assert ref is not None and {"roll", "pitch", "heading", "qw"} <= set(ref.columns)
    sl, _ = load_any_log(PX4_SAMPLE, overrides=user, stationary_aid=True)
    fix = sl.aux["gnss_lat"][np.isfinite(sl.aux["gnss_lat"])]
    assert fix.size > 300 and np.all(fix == 47.38)
    assert "aids" not in sl.sidecar.nav.model_dump()


def test_px4_sample_ahrs_against_vehicle_attitude(sample, tmp_path):
    """The chain (via redins.cli.nav.run_nav) on the hand-tilted board: roll and pitch against
    PX4's own vehicle_attitude."""
    from redins.cli.realdata import run_compare

    real, nav, err, stats, paths = run_compare(PX4_SAMPLE, tmp_path, dict(ZURICH))
    s = {k: stats[k] for k in ("roll", "pitch", "heading")}
    print("\npx4-sample AHRS vs PX4 vehicle_attitude: " + "; ".join(
        f"{k} RMS {v['rms']:.3f}° (95 % {v['p95']:.3f}°)" for k, v in s.items()))
    assert len(nav) == real.t.size - 1 and s["roll"]["n"] > 17000
    assert s["roll"]["rms"] < 1.0 and s["pitch"]["rms"] < 1.0
    # the board really moved: PX4's roll spans ±20°, so this is not a static comparison
    assert real.reference["roll"].max() - real.reference["roll"].min() > 30.0
    assert paths["figure"].stat().st_size > 20_000


# --------------------------------------------------------------------------------------
# PX4 ULog: px4-vtol-static.ulg (CubeOrange, 3 IMUs, GNSS)
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def vtol():
    need(PX4_VTOL)
    return read_any(PX4_VTOL, source="instances")


def test_vtol_three_instances_one_block(vtol):
    r = vtol
    print("\n" + r.summary())
    gy = [i for i in r.instances if i.kind == "gyro"]
    ac = [i for i in r.instances if i.kind == "accel"]
    assert [i.device_id for i in gy] == [2424842, 3670050, 2621474] == [i.device_id for i in ac]
    assert r.gyro.shape[1] == 9 and r.accel.shape[1] == 9 and r.h_gyro.shape == (9, 3)
    # mounting: SENS_BOARD_ROT = 4 (yaw 180°) then the level offsets SENS_BOARD_X/Y_OFF
    # (0.763°, −2.938°), as ZYX Euler rotations — built here independently with SciPy
    R = Rotation.from_euler("ZYX", [0.0, -2.9375879764556885, 0.7631901502609253], degrees=True).as_matrix() \
        @ Rotation.from_euler("z", 180, degrees=True).as_matrix()
    for i in gy:
        np.testing.assert_allclose(r.h_gyro[i.columns], R.T, atol=1e-6)
        assert i.calibration is not None and i.timing.n == 6  # this log has the instances at 1 Hz
    sl, ref = load_any_log(PX4_VTOL, source="instances")
    assert sl.h_accel.shape == (9, 3) and np.allclose(sl.mount, np.eye(3)) and ref is not None


def test_vtol_instance_frames_match_px4_own_output(vtol):
    """Instance 0 through our rotation + PX4's CAL_ACC0 offsets/scales equals PX4's own
    corrected output of the same device (sensor_combined) over the same span."""
    rc = read_any(PX4_VTOL, source="combined")
    a0 = [i for i in vtol.instances if i.kind == "accel"][0]
    f0 = _rest_mean(vtol, vtol.t[0], vtol.t[-1])[a0.columns] @ a0.rotation.T
    fc = _rest_mean(rc, vtol.t[0], vtol.t[-1])
    print(f"\ninstance 0 (ours) {f0.round(3)} vs sensor_combined (PX4) {fc.round(3)} m/s²")
    np.testing.assert_allclose(f0, fc, atol=0.05)


def test_vtol_units_gravity_gnss_baro(vtol):
    lat, alt = vtol.initial["lat"], vtol.initial["alt"]
    assert lat == pytest.approx(63.417, abs=1e-3) and vtol.initial["lon"] == pytest.approx(10.408, abs=1e-3)
    gloc = earth.gravity(math.radians(lat), alt)
    raw = read_any(PX4_VTOL, source="instances", px4_calibration=False)
    devs = []
    for k in range(3):
        devs.append(np.linalg.norm(_rest_mean(raw, raw.t[0], raw.t[-1])[3 * k:3 * k + 3]) / gloc - 1)
    rc = read_any(PX4_VTOL, source="combined")
    fc = _rest_mean(rc, rc.t[0], rc.t[-1])
    b = np.array(rc.meta["autopilot_accel_bias"]["device 2424842"]["bias_body"])
    dev_c = np.linalg.norm(fc) / gloc - 1
    dev_cb = np.linalg.norm(fc - b) / gloc - 1
    print(f"\nlocal gravity {gloc:.4f} m/s²; raw instances |f| {100 * np.array(devs).round(4)} %; PX4-calibrated "
          f"{100 * dev_c:+.2f} % (its CAL_ACC*_ZSCALE ≈ 0.975-0.98), minus PX4's EKF accel bias {b.round(3)}: "
          f"{100 * dev_cb:+.2f} %")
    assert np.all(np.abs(devs) < 0.01)
    assert abs(dev_cb) < 0.01
    w = [np.linalg.norm(_rest_mean(vtol, vtol.t[0], vtol.t[-1], "gyro")[3 * k:3 * k + 3]) for k in range(3)]
    print(f"gyro bias after PX4's CAL_GYRO offsets: {np.degrees(w).round(3)} °/s")
    assert np.all(np.array(w) < 0.02)
    # GNSS: 5 Hz, ellipsoidal − MSL = the geoid undulation near Trondheim (≈ 40 m)
    assert vtol.meta["aux_sources"]["undulation_m"] == pytest.approx(40.0, abs=5.0)
    gps = vtol.meta["aux_timing"]["gnss_lat"]
    assert "5.00 Hz" in gps
    # barometer in Pa: its ISA altitude equals PX4's own baro_alt_meter (same ISA, QNH 1013.25)
    ULog = require("pyulog").ULog

    from redins.core.baro import altitude_from_pressure

    d = ULog(str(PX4_VTOL), ["vehicle_air_data"]).get_dataset("vehicle_air_data").data
    p = vtol.aux["baro_p"][np.isfinite(vtol.aux["baro_p"])]
    assert 9e4 < p.mean() < 1.1e5
    np.testing.assert_allclose(altitude_from_pressure(np.asarray(d["baro_pressure_pa"], float)),
                               np.asarray(d["baro_alt_meter"], float), atol=0.5)


def test_vtol_static_levelling_nine_axes(vtol):
    """Static levelling of the fused 9-axis block against PX4's estimate over the same span."""
    ref = vtol.reference
    s = (ref["t"] > vtol.t[0]) & (ref["t"] <= vtol.t[-1])
    d_roll = vtol.initial["roll"] - ref["roll"][s].mean()
    d_pitch = vtol.initial["pitch"] - ref["pitch"][s].mean()
    print(f"\n9-axis levelling: roll {vtol.initial['roll']:.3f}°, pitch {vtol.initial['pitch']:.3f}° vs PX4 "
          f"{ref['roll'][s].mean():.3f}°, {ref['pitch'][s].mean():.3f}° (Δ {d_roll:+.3f}°, {d_pitch:+.3f}°); "
          f"{vtol.meta['initial_method']}")
    assert "static levelling" in vtol.meta["initial_method"]
    assert abs(d_roll) < 0.5 and abs(d_pitch) < 0.5


def test_vtol_nine_axis_chain_runs(vtol, tmp_path):
    """The same chain fuses the 9-axis block (INS/GNSS mode: the log has GNSS)."""
    from redins.cli.realdata import run_compare

    real, nav, err, stats, _ = run_compare(PX4_VTOL, tmp_path, {"source": "instances"})
    assert real.has_gnss and real.gyro.shape[1] == 9 and "sigma_n" in nav.columns
    print(f"\n9-axis chain vs PX4: roll RMS {stats['roll']['rms']:.3f}°, pitch RMS {stats['pitch']['rms']:.3f}°, "
          f"heading RMS {stats['heading']['rms']:.2f}° (PX4's own heading is still converging in this 6.5 s log)")
    assert stats["roll"]["rms"] < 0.5 and stats["pitch"]["rms"] < 0.5


# --------------------------------------------------------------------------------------
# ArduPilot DataFlash: arduplane-test.bin
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plane():
    need(ARDUPLANE)
    return read_any(ARDUPLANE)


def test_dataflash_instances_units(plane):
    r = plane
    print("\n" + r.summary())
    assert [i.name for i in r.instances if i.kind == "gyro"] == ["IMU", "IMU2"]
    assert r.gyro.shape[1] == 6 and all(i.timing.n == 45 for i in r.instances)
    assert 40.0 < r.instances[0].timing.rate_hz < 55.0
    lat, alt = r.initial["lat"], r.initial["alt"]
    assert lat == pytest.approx(-35.3626, abs=1e-3) and r.initial["lon"] == pytest.approx(149.1653, abs=1e-3)
    gloc = earth.gravity(math.radians(lat), alt)
    b = r.meta["autopilot_accel_bias"]
    acc = [i for i in r.instances if i.kind == "accel"]
    for k, name in enumerate(("IMU", "IMU2")):
        f = np.nanmean(r.accel[1:, acc[k].columns], axis=0) @ acc[k].rotation.T
        dev = np.linalg.norm(f) / gloc - 1
        devb = np.linalg.norm(f - np.array(b[name]["bias_body"])) / gloc - 1
        print(f"{name}: |f| {100 * dev:+.2f} % of gravity; minus ArduPilot's EKF z-bias ({b[name]['source']}): "
              f"{100 * devb:+.2f} %")
        assert abs(devb) < 0.01
    # magnetometer milligauss → µT: the WMM's total field at the site
    from redins.core.magfield import field_ned

    m = np.array([np.nanmean(r.aux[c]) for c in ("mag_x", "mag_y", "mag_z")])
    wmm = 1e6 * np.linalg.norm(field_ned(lat, r.initial["lon"], alt, 2018.0, allow_outside_lifespan=True))
    print(f"magnetometer {np.linalg.norm(m):.1f} µT (WMM {wmm:.1f} µT)")
    assert abs(np.linalg.norm(m) / wmm - 1) < 0.10
    assert np.nanmean(r.aux["baro_p"]) == pytest.approx(94144.0, abs=50.0)  # the log's GND_ABS_PRESS 94144.5 Pa
    assert r.reference is not None and len(r.reference) == 24


def test_dataflash_trim_mounting_matches_att(plane):
    """IMU data are in the board frame; ATT is the vehicle's attitude (board minus the AHRS
    trim): the levelled mean specific force of the block matches ATT's mean roll/pitch."""
    from redins.nav.align import level
    from redins.nav.reallog import fused_body as _fused_body

    _, f = _fused_body(plane.gyro, plane.accel, plane.h_gyro, plane.h_accel)
    roll, pitch = (math.degrees(v) for v in level(np.nanmean(f[1:], axis=0)))
    ref = plane.reference
    print(f"\nlevelled block roll {roll:.2f}°, pitch {pitch:.2f}° vs ATT {ref['roll'].mean():.2f}°, "
          f"{ref['pitch'].mean():.2f}° (trim {np.degrees(plane.meta['ahrs_trim_rad']).round(2)}°)")
    assert abs(roll - ref["roll"].mean()) < 0.5 and abs(pitch - ref["pitch"].mean()) < 0.5
    # without the trim the roll would be off by its 2.76°
    assert abs(np.degrees(plane.meta["ahrs_trim_rad"][0])) > 2.0
