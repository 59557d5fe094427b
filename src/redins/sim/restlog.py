"""A generic log of a 4 + 4 pyramid block at rest: what ``redins warm`` navigates when it is
given no log of the user's, and what the start-up benchmarks time.

Numbers from closed forms only (no simulator kernels, so writing it costs no compilation):
the earth's rate and gravity projected on each sensor axis (``core.earth``), white noise,
and, with ``aids=True``, a 1 Hz GNSS fix of the resting position, the ISA pressure of its
altitude (``core.baro``) and the WMM field in the body frame (``core.magfield``), each with
white noise. Columns and sidecar follow ``shared/CONVENTIONS.md`` (generic log).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from redins.core import baro, earth, lazy, magfield, rotations as rot
from redins.geometry import axes as geometry
from redins.io.logio import write_sidecar

pd = lazy.module("pandas")

LAT, LON, ALT = 48.0, 47.9, 500.0
"""Position of the resting block: deg, deg, m (ellipsoidal)."""

ATTITUDE = (0.01, -0.02, 0.5)
"""Roll, pitch, heading of the block, rad."""


def rest_log(path: Path, seconds: float, rate: float = 100.0, aids: bool = False, seed: int = 1) -> Path:
    """Write a Parquet log of ``seconds`` at ``rate`` Hz (and its sidecar) to ``path``.

    Parameters
    ----------
    path : Path
        The Parquet file to write (its ``.toml`` sidecar beside it).
    seconds, rate : float
        Length, s, and IMU rate, Hz.
    aids : bool
        Add 1 Hz GNSS (position and velocity), 10 Hz barometer and 10 Hz magnetometer.
    seed : int
        Seed of the noise.

    Returns
    -------
    Path
        ``path``.
    """
    m = int(round(rate * seconds))
    h = geometry.axes("pyramid")
    mount = geometry.mounting_matrix("upright")
    lat = math.radians(LAT)
    c = rot.quat_to_dcm(rot.euler_to_quat(*ATTITUDE))
    w_i = mount.T @ c.T @ earth.earth_rate_ned(lat)
    f_i = mount.T @ c.T @ np.array([0, 0, -earth.gravity(lat, ALT)])
    rng = np.random.default_rng(seed)
    t = np.arange(m + 1) / rate
    cols = {"t": t}
    for k in range(4):
        cols[f"gyro_{k + 1}"] = h[k] @ w_i + rng.normal(0, 1e-3, m + 1)
        cols[f"accel_{k + 1}"] = h[k] @ f_i + rng.normal(0, 1e-2, m + 1)
    if aids:
        _add_aids(cols, t, rate, c, rng)
    pd.DataFrame(cols).to_parquet(path)
    write_sidecar(path, {"geometry": {"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"},
                         "initial": {"lat": LAT, "lon": LON, "alt": ALT, "roll": math.degrees(ATTITUDE[0]),
                                     "pitch": math.degrees(ATTITUDE[1]), "heading": math.degrees(ATTITUDE[2])},
                         "nav": {"baro_tau": 30.0}})
    return path


def _add_aids(cols: dict, t: np.ndarray, rate: float, c: np.ndarray, rng) -> None:
    """GNSS at 1 Hz, barometer and magnetometer at 10 Hz (NaN between samples)."""
    n = t.size
    every = lambda hz: (np.arange(n) % max(1, int(round(rate / hz)))) == 0  # noqa: E731
    nan = np.full(n, np.nan)
    g = every(1.0)
    deg_per_m = 1.0 / 111_320.0
    for name, mean, sd in (("gnss_lat", LAT, 1.5 * deg_per_m), ("gnss_lon", LON, 1.5 * deg_per_m / math.cos(math.radians(LAT))),
                           ("gnss_alt", ALT, 3.0), ("gnss_vn", 0.0, 0.05), ("gnss_ve", 0.0, 0.05), ("gnss_vd", 0.0, 0.05)):
        col = nan.copy()
        col[g] = mean + rng.normal(0, sd, int(g.sum()))
        cols[name] = col
    s = every(10.0)
    p = nan.copy()
    p[s] = float(baro.pressure_from_altitude(ALT)) + rng.normal(0, 3.0, int(s.sum()))
    cols["baro_p"] = p
    b_body = c.T @ magfield.field_ned(LAT, LON, ALT, 2026.0) * 1e6  # µT, body FRD
    for k, name in enumerate(("mag_x", "mag_y", "mag_z")):
        col = nan.copy()
        col[s] = b_body[k] + rng.normal(0, 0.3, int(s.sum()))
        cols[name] = col
