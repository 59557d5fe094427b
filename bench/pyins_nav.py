"""pyins on a generic redins log: the script a pyins user writes for what ``redins nav``
does on a plain IMU log (read the table, fuse the redundant block to body axes, integrate
the strapdown equations, write the trajectory). The yardstick of bench/run.py's
``nav_cli_vs_pyins``.

pyins has no redundant-sensor fusion, so the N readings are reduced to body-axis rates
and specific forces by the least-squares pseudo-inverse of the sidecar's axes (numpy,
one line); everything else is pyins's own API (``strapdown.compute_increments_from_imu``,
``strapdown.Integrator``).

Usage: ``python bench/pyins_nav.py LOG.parquet OUT.parquet`` (the sidecar LOG.toml gives
the geometry and the initial state; pyramid/upright geometry as bench/run.py writes it).
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
from pyins import strapdown

from redins.geometry import axes as geometry


def main(log: str, out: str) -> None:
    side = tomllib.loads(Path(log).with_suffix(".toml").read_text())
    geo, ini = side["geometry"], side["initial"]
    df = pd.read_parquet(log)
    h_g, h_a = geometry.axes(geo["gyro"]), geometry.axes(geo["accel"])
    mount = geometry.mounting_matrix(geo.get("mounting", "identity"))
    g = df[[c for c in df.columns if c.startswith("gyro_")]].to_numpy()
    a = df[[c for c in df.columns if c.startswith("accel_")]].to_numpy()
    w = g @ np.linalg.pinv(h_g).T @ mount.T  # instrument → body axes
    f = a @ np.linalg.pinv(h_a).T @ mount.T
    t = df["t"].to_numpy()
    imu = pd.DataFrame({"gyro_x": w[:, 0], "gyro_y": w[:, 1], "gyro_z": w[:, 2],
                        "accel_x": f[:, 0], "accel_y": f[:, 1], "accel_z": f[:, 2]}, index=t)
    inc = strapdown.compute_increments_from_imu(imu.iloc[1:], "rate")
    pva = pd.Series({"lat": ini["lat"], "lon": ini["lon"], "alt": ini["alt"], "VN": ini.get("vn", 0.0),
                     "VE": ini.get("ve", 0.0), "VD": ini.get("vd", 0.0), "roll": ini.get("roll", 0.0),
                     "pitch": ini.get("pitch", 0.0), "heading": ini.get("heading", 0.0) % 360.0}, name=t[0])
    traj = strapdown.Integrator(pva).integrate(inc)
    traj.reset_index(names="t").to_parquet(out)


if __name__ == "__main__":
    main(*sys.argv[1:3])
