"""The shipped foreign data set (bench/data/navego_synth.npz, NaveGo's synthetic INS/GNSS
set): its content as documented, and redins on its first 120 s against NaveGo's own
reference (the independent truth), through the same code as bench/foreign.py."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _foreign():
    spec = importlib.util.spec_from_file_location("bench_foreign", BENCH / "foreign.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def data():
    p = BENCH / "data" / "navego_synth.npz"
    if not p.exists():
        pytest.skip(f"{p} absent")
    return dict(np.load(p))


def test_shipped_data_is_what_source_md_says(data):
    assert data["imu_t"].size == 43724 and abs(data["imu_t"][1] - data["imu_t"][0] - 0.01) < 1e-9
    assert data["gnss_t"].size == 2187 and np.allclose(np.diff(data["gnss_t"]), 0.2)
    np.testing.assert_allclose(data["gnss_stdm"], [5.0, 5.0, 10.0])
    assert math.degrees(data["ref_lat"][0]) == pytest.approx(-32.83, abs=0.01)
    # the reference's velocity is the derivative of its position (NaveGo's own consistency)
    from redins.core import earth

    rm, rn = earth.radii_array(data["ref_lat"])
    vn = np.gradient(data["ref_lat"], data["ref_t"]) * (rm + data["ref_h"])
    assert np.sqrt(np.mean((vn[5:-5] - data["ref_vel"][5:-5, 0]) ** 2)) < 0.05


@pytest.mark.parametrize("given, bound", [(True, 1.0), (False, 1.5)])
def test_redins_on_the_first_120_s_against_navegos_reference(data, tmp_path, given, bound):
    fo = _foreign()
    cut = {k: v for k, v in data.items()}
    n = int(np.searchsorted(data["imu_t"], 120.0 + 1e-6))
    for k in list(cut):
        if k.startswith(("imu1_wb", "imu1_fb", "imu2_wb", "imu2_fb")) or k == "imu_t":
            cut[k] = data[k][:n]
    g = data["gnss_t"] <= 120.0
    for k in ("gnss_t", "gnss_lat", "gnss_lon", "gnss_h", "gnss_vel"):
        cut[k] = data[k][g]
    r = data["ref_t"] <= 120.0
    for k in ("ref_t", "ref_lat", "ref_lon", "ref_h", "ref_roll", "ref_pitch", "ref_yaw", "ref_vel"):
        cut[k] = data[k][r]
    nav, wall, rep = fo.run_redins(cut, "imu2", tmp_path, given=given, gap=False)
    s = fo.score(nav, cut, vel_cols=("vn", "ve", "vd"), gap=False)
    src = {a["aid"]: a for a in rep["aids"]}["gnss_pos"]["source"]
    print(f"\nADIS16488, first 120 s, noise {'given' if given else 'estimated'} ({src}): position RMS "
          f"{np.round(s['pos'], 3)} m, velocity {np.round(s['vel'], 4)} m/s, attitude {np.round(s['att'], 3)}°")
    assert max(s["pos"]) < bound


def test_estimated_noise_navigates_as_the_given_noise(data, tmp_path):
    """Nothing said about the GNSS noise: the log is navigated twice and the second pass
    starts the noise estimator where the first ended, so the first minute's heading (found
    only in the car's first acceleration, then coasted along a straight road) is as good
    as with the noise given: within 1.3× in heading and 1.1× in position against NaveGo's
    reference, ADIS16488, first 120 s. (One pass from the wide prior: 3.8× and 1.55×.)"""
    fo = _foreign()
    cut = fo.first_seconds(data, 120.0)
    runs = {}
    for given in (True, False):
        nav, _w, rep = fo.run_redins(cut, "imu2", tmp_path, given=given, gap=False)
        runs[given] = fo.score(nav, cut, vel_cols=("vn", "ve", "vd"), gap=False)
        src = {a["aid"]: a for a in rep["aids"]}["gnss_pos"]["source"]
        assert ("second pass" in src) is (not given), src
    g, e = runs[True], runs[False]
    print(f"\nheading RMS given {g['att'][2]:.3f}°, estimated {e['att'][2]:.3f}°; position {np.round(g['pos'], 3)} / "
          f"{np.round(e['pos'], 3)} m")
    assert e["att"][2] <= 1.3 * g["att"][2]
    assert np.all(np.asarray(e["pos"]) <= 1.1 * np.asarray(g["pos"]))


def _drive():
    p = BENCH / "data" / "rtklib_drive.npz"
    if not p.exists():
        pytest.skip(f"{p} absent")
    spec = importlib.util.spec_from_file_location("bench_foreign_drive", BENCH / "foreign_drive.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod, mod.load(p)


def test_real_drive_data_is_what_source_md_says():
    """rtklibexplorer's drive_0708 as documented: 100 Hz IMU over the RTK span, the RTK at 4 Hz;
    at rest (the first 10 s, RTK speed < 5 cm/s) the body-frame specific force of the author's
    mounting is normal gravity at the RTK position (WGS-84 Somigliana), pointing up (−z in
    forward-right-down), and the gyros read the Earth rate scale (< 0.5 °/s, low-cost bias)."""
    from redins.core import earth

    fd, d = _drive()
    assert d["gnss_t"].size == 2197 and np.allclose(np.diff(d["gnss_t"]), 0.25)
    assert int((d["gnss_q"] == 1).sum()) == 2189
    dt = np.diff(d["imu_t"])
    assert abs(np.median(dt) - 0.01) < 2e-4 and dt.min() > 0
    rest = d["imu_t"] < d["imu_t"][0] + 10.0
    k = d["gnss_t"] < 10.0
    assert np.hypot(d["gnss_vel_ned"][k, 0], d["gnss_vel_ned"][k, 1]).max() < 0.05
    f = d["f_b"][rest].mean(axis=0)
    g = earth.gravity(math.radians(float(d["gnss_lat"][0])), float(d["gnss_h"][0]))
    assert np.linalg.norm(f) == pytest.approx(g, rel=0.02)
    assert -f[2] / np.linalg.norm(f) > 0.999  # level within 2.6°: the author's mounting is right
    assert np.abs(d["w_b"][rest].mean(axis=0)).max() < math.radians(0.5)
    gaps = fd.outages(d)
    assert len(gaps) == 9 and all(b - a == 15.0 for a, b in gaps)
