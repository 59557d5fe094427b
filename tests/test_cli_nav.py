"""`redins nav` round trip on small generated logs, and refusals of malformed input."""

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from redins.core import earth, rotations as rot
from redins.cli.app import app
from redins.io.logio import write_sidecar

LAT, LON, ALT = 48.0, 47.9, 300.0
runner = CliRunner()

# the paper's pyramid, eq. 3 (independent of redins.geometry.axes)
A, B = math.radians(28.7), math.radians(45.0)
H_PYR = np.array([[math.cos(A) * math.cos(B), math.cos(A) * math.sin(B), math.sin(A)],
                  [-math.cos(A) * math.cos(B), math.cos(A) * math.sin(B), math.sin(A)],
                  [-math.cos(A) * math.cos(B), -math.cos(A) * math.sin(B), math.sin(A)],
                  [math.cos(A) * math.cos(B), -math.cos(A) * math.sin(B), math.sin(A)]])
UPRIGHT = np.diag([1.0, -1.0, -1.0])  # v_body = C v_instrument


def _static_log(tmp_path, h, mount, n=6000, rate=100.0, fmt="csv", roll=2.0, pitch=-1.0, heading=30.0):
    """A resting block: exact Earth-rate and gravity readings projected on each axis."""
    q = rot.euler_to_quat(math.radians(roll), math.radians(pitch), math.radians(heading))
    c_bn = rot.quat_to_dcm(q)
    lat = math.radians(LAT)
    w_b = c_bn.T @ earth.earth_rate_ned(lat)
    f_b = c_bn.T @ np.array([0.0, 0.0, -earth.gravity(lat, ALT)])
    w_i, f_i = mount.T @ w_b, mount.T @ f_b
    t = np.arange(n + 1) / rate
    cols = {"t": t}
    for k in range(h.shape[0]):
        cols[f"gyro_{k + 1}"] = np.full(n + 1, h[k] @ w_i)
        cols[f"accel_{k + 1}"] = np.full(n + 1, h[k] @ f_i)
    path = tmp_path / f"log.{fmt}"
    df = pd.DataFrame(cols)
    if fmt == "csv":
        df.to_csv(path, index=False, float_format="%.17g")
    else:
        df.to_parquet(path)
    return path, q


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_nav_roundtrip_pyramid_static(tmp_path, fmt):
    path, q = _static_log(tmp_path, H_PYR, UPRIGHT, fmt=fmt)
    write_sidecar(path, {"geometry": {"gyro": "pyramid", "accel": "pyramid", "alpha_deg": 28.7,
                                      "beta_deg": 45.0, "mounting": "upright"},
                         "initial": {"lat": LAT, "lon": LON, "alt": ALT, "roll": 2.0, "pitch": -1.0,
                                     "heading": 30.0}})
    out = tmp_path / f"nav.{fmt}"
    res = runner.invoke(app, ["nav", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    nav = pd.read_csv(out) if fmt == "csv" else pd.read_parquet(out)
    for col in ("t", "lat", "lon", "alt", "vn", "ve", "vd", "roll", "pitch", "heading",
                "qw", "qx", "qy", "qz", "fdi"):
        assert col in nav.columns
    assert len(nav) == 6000
    # 60 s at rest: position within mm, attitude unchanged, heading in [0, 360)
    dn = (nav["lat"].to_numpy() - LAT) * 111_000
    assert np.abs(dn).max() < 0.01
    assert abs(nav["roll"].iat[-1] - 2.0) < 1e-5
    assert abs(nav["pitch"].iat[-1] + 1.0) < 1e-5
    assert abs(nav["heading"].iat[-1] - 30.0) < 1e-5
    assert (nav["fdi"] == 0).all()


def test_nav_orthogonal_same_path_and_options(tmp_path):
    path, q = _static_log(tmp_path, np.eye(3), np.eye(3), n=2000)
    out = tmp_path / "nav.csv"
    # no sidecar: N = 3 means an orthogonal IMU; initial state from options
    res = runner.invoke(app, ["nav", str(path), "--out", str(out), "--lat", str(LAT), "--lon", str(LON),
                              "--alt", str(ALT), "--roll", "2", "--pitch", "-1", "--heading", "30"])
    assert res.exit_code == 0, res.output
    nav = pd.read_csv(out)
    assert abs(nav["heading"].iat[-1] - 30.0) < 1e-5
    assert abs(nav["alt"].iat[-1] - ALT) < 1e-3


def test_nav_align_levels_from_data(tmp_path):
    path, q = _static_log(tmp_path, H_PYR, UPRIGHT, n=2000, roll=4.0, pitch=-2.5)
    write_sidecar(path, {"geometry": {"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"},
                         "initial": {"lat": LAT, "lon": LON, "alt": ALT, "heading": 30.0, "align": True}})
    out = tmp_path / "nav.csv"
    res = runner.invoke(app, ["nav", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    nav = pd.read_csv(out)
    assert abs(nav["roll"].iat[0] - 4.0) < 1e-6
    assert abs(nav["pitch"].iat[0] + 2.5) < 1e-6


def _expect_error(args, *fragments):
    from redins.cli.app import main
    import sys
    old = sys.argv
    sys.argv = ["redins", *args]
    try:
        with pytest.raises(SystemExit) as exc:
            main()
    finally:
        sys.argv = old
    assert exc.value.code == 2
    return exc


def test_nav_refuses_malformed_inputs(tmp_path, capsys):
    path, _ = _static_log(tmp_path, H_PYR, UPRIGHT, n=50)
    df = pd.read_csv(path)
    sc = {"geometry": {"gyro": "pyramid", "accel": "pyramid"},
          "initial": {"lat": LAT, "lon": LON}}
    out = str(tmp_path / "o.csv")

    bad = tmp_path / "nonmono.csv"
    d2 = df.copy()
    d2.loc[10, "t"] = d2.loc[9, "t"]
    d2.to_csv(bad, index=False)
    write_sidecar(bad, sc)
    _expect_error(["nav", str(bad), "--out", out])
    err = capsys.readouterr().err
    assert "nonmono.csv" in err and "'t'" in err and "strictly increasing" in err

    bad = tmp_path / "text.csv"
    d2 = df.copy().astype({"gyro_2": object})
    d2.loc[3, "gyro_2"] = "abc"
    d2.to_csv(bad, index=False)
    write_sidecar(bad, sc)
    _expect_error(["nav", str(bad), "--out", out])
    err = capsys.readouterr().err
    assert "text.csv" in err and "gyro_2" in err and "non-numeric" in err

    bad = tmp_path / "gap.csv"
    df.drop(columns=["gyro_2"]).to_csv(bad, index=False)
    write_sidecar(bad, sc)
    _expect_error(["nav", str(bad), "--out", out])
    err = capsys.readouterr().err
    assert "gap.csv" in err and "gyro_" in err

    bad = tmp_path / "badsc.csv"
    df.to_csv(bad, index=False)
    write_sidecar(bad, {"geometry": {"gyro": "pyramid", "accel": "pyramid"},
                        "initial": {"lat": 123.0, "lon": LON}})
    _expect_error(["nav", str(bad), "--out", out])
    err = capsys.readouterr().err
    assert "badsc.toml" in err and "initial.lat" in err

    bad = tmp_path / "noinit.csv"
    df.to_csv(bad, index=False)
    write_sidecar(bad, {"geometry": {"gyro": "pyramid", "accel": "pyramid"}})
    _expect_error(["nav", str(bad), "--out", out])
    err = capsys.readouterr().err
    assert "noinit.toml" in err and "initial" in err

    bad = tmp_path / "broken.toml.csv"
    df.to_csv(bad, index=False)
    bad.with_suffix(".toml").write_text("geometry = [unclosed")
    _expect_error(["nav", str(bad), "--out", out])
    err = capsys.readouterr().err
    assert "broken.toml" in err and "TOML" in err

    _expect_error(["nav", str(tmp_path / "missing.csv"), "--out", out])
    assert "missing.csv" in capsys.readouterr().err


def test_nav_align_heading_from_magnetometer(tmp_path):
    """Static levelling plus magnetometer heading (WMM declination at the site): the
    aligned heading is the true 30° within the declination model's change over a year."""
    from datetime import datetime, timezone

    from redins.core.magfield import decimal_year, field_ned

    path, q = _static_log(tmp_path, H_PYR, UPRIGHT, n=2000, roll=3.0, pitch=-2.0, heading=30.0)
    df = pd.read_csv(path)
    b_ned = field_ned(LAT, LON, ALT, decimal_year(datetime.now(timezone.utc))) * 1e6  # µT
    b_body = rot.quat_to_dcm(q).T @ b_ned
    for i, c in enumerate(("mag_x", "mag_y", "mag_z")):
        df[c] = b_body[i]
    df.to_csv(path, index=False, float_format="%.17g")
    write_sidecar(path, {"geometry": {"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"},
                         "initial": {"lat": LAT, "lon": LON, "alt": ALT, "heading": 0.0, "align": True}})
    out = tmp_path / "nav.csv"
    res = runner.invoke(app, ["nav", str(path), "--out", str(out), "--aid", "none"])
    assert res.exit_code == 0, res.output
    nav = pd.read_csv(out)
    assert abs(nav["heading"].iat[0] - 30.0) < 0.1
    assert abs(nav["roll"].iat[0] - 3.0) < 1e-6
