"""Unit sanity checks (redins.nav.sanity): each common unit mistake of a log made elsewhere
gets its own one-line message; none navigates silently. The truths: the SI values of a
resting, slowly turning block at a known place (gravity, Earth field, ISA pressure), and
the same numbers in the wrong unit."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from redins.core import earth
from redins.cli.app import app
from redins.io.logio import write_sidecar

LAT, LON, ALT = 48.0, 11.0, 500.0


def _log(tmp_path, n=3000, **mistake):
    rng = np.random.default_rng(1)
    g = earth.gravity(math.radians(LAT), ALT)
    t = np.arange(n + 1) * 0.01
    cols = {"t": t}
    w = 0.001 * rng.standard_normal((n + 1, 3)) + [0.0, 0.0, 0.02]
    f = 0.01 * rng.standard_normal((n + 1, 3)) + [0.0, 0.0, -g]
    for k in range(3):
        cols[f"gyro_{k + 1}"] = w[:, k]
        cols[f"accel_{k + 1}"] = f[:, k]
    fix = np.zeros(n + 1, bool)
    fix[20::20] = True
    for c, v in (("gnss_lat", LAT), ("gnss_lon", LON), ("gnss_alt", ALT)):
        col = np.full(n + 1, np.nan)
        col[fix] = v
        cols[c] = col
    cols["mag_x"], cols["mag_y"], cols["mag_z"] = 21.0, 0.5, 43.0  # µT
    cols["baro_p"] = 95461.0  # Pa, ISA at 500 m
    df = pd.DataFrame(cols)
    for c, fct in mistake.items():
        if c == "t":
            df["t"] = df["t"] * fct
        elif c in ("gyro", "accel"):
            for k in range(3):
                df[f"{c}_{k + 1}"] *= fct
        elif c == "latlon":
            df["gnss_lat"] = np.radians(df["gnss_lat"])
            df["gnss_lon"] = np.radians(df["gnss_lon"])
        elif c == "mag":
            for a in "xyz":
                df[f"mag_{a}"] *= fct
        else:
            df[c] *= fct
    p = tmp_path / "log.csv"
    df.to_csv(p, index=False)
    write_sidecar(p, {"initial": {"lat": LAT, "lon": LON, "alt": ALT}})
    return p


def _nav(p, *extra):
    return CliRunner().invoke(app, ["nav", str(p), "--out", str(p.with_name("nav.csv")), *extra])


def test_a_log_in_si_units_passes(tmp_path):
    res = _nav(_log(tmp_path))
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("mistake, words", [
    ({"t": 1e3}, ["column 't'", "that is ms, not s", "100 Hz"]),
    ({"t": 1e6}, ["column 't'", "that is µs, not s"]),
    ({"gyro": 180.0 / math.pi}, ["gyro columns", "deg/s, not rad/s"]),
    ({"accel": 1.0 / 9.80665}, ["accel columns", "that is g, not m/s²"]),
    ({"accel": 1000.0 / 9.80665}, ["accel columns", "that is mg, not m/s²"]),
    ({"latlon": 1.0}, ["gnss_lat/gnss_lon", "radians, not degrees", "48.0000°"]),
    ({"mag": 0.01}, ["mag_x/y/z", "gauss, not µT"]),
    ({"mag": 1000.0}, ["mag_x/y/z", "nT, not µT"]),
    ({"baro_p": 0.01}, ["baro_p", "hPa, not Pa"]),
])
def test_each_unit_mistake_gets_its_message(tmp_path, capsys, mistake, words):
    import sys

    from redins.cli.app import main

    p = _log(tmp_path, **mistake)
    old = sys.argv
    sys.argv = ["redins", "nav", str(p), "--out", str(p.with_name("nav.csv"))]
    try:
        with pytest.raises(SystemExit) as exc:
            main()
    finally:
        sys.argv = old
    assert exc.value.code == 2
    cap = capsys.readouterr()
    out = " ".join((cap.out + cap.err).split())
    assert "error:" in out and "Traceback" not in out
    for w in words:
        assert w in out, (w, out)
    assert not (tmp_path / "nav.csv").exists()  # nothing navigated


def test_radians_without_an_initial_position_are_still_named(tmp_path):
    from redins.io.logio import read_log
    from redins.nav.sanity import check_units
    from redins.core.errors import LogFormatError

    p = _log(tmp_path, latlon=1.0)
    log = read_log(p)
    with pytest.raises(LogFormatError, match="radians, not degrees"):
        check_units(log, lat0=None)


def test_the_checks_can_be_switched_off(tmp_path):
    res = _nav(_log(tmp_path, baro_p=0.01), "--no-unit-checks", "--aid", "gnss")
    assert res.exit_code == 0, res.output
