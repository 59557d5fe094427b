"""Convert the foreign data sets of ``bench/foreign.py`` into the compact files shipped in
``bench/data/`` (run once by a maintainer; the benchmark and the tests only read the
result — nothing is downloaded at test or bench time).

NaveGo synthetic INS/GNSS set (R. Gonzalez et al., github.com/rodralez/NaveGo,
``examples/synthetic-data``, LGPL-3.0): a 437 s car-like trajectory, reference at 200 Hz,
ADIS16405-class (imu1) and ADIS16488-class (imu2) IMUs at 200 Hz, GNSS at 5 Hz
(σ 5/5/10 m, 0.05 m/s). Kept: the IMUs as 100 Hz epoch means (the mean of the two 200 Hz
samples of each epoch, float32), the GNSS fixes, the reference at 10 Hz, the generator's
sensor figures.

rtklibexplorer GNSS_IMU vehicle data (T. Everett, github.com/rtklibexplorer/GNSS_IMU,
``data/drive_0708``, BSD-3-Clause): 9 min of a roof-mounted low-cost IMU at 100 Hz on a car
(accelerometer in g, gyro in deg/s, millisecond ticks with an RTKLIB time-tag file) and the
RTKLIB RTK solution at 4 Hz (position σ ≈ 1 cm, velocity). Kept: the IMU samples unchanged
(float32), their GPST times computed as the author's ``convert_imu_file.py`` does (tag start +
ticks stretched to the tag's end, plus the author's logging delay ``imu_t_off``), the RTK
epochs (time, lat, lon, h, Q, σ N/E/U, velocity N/E/U, σ velocity). Usage::

    python bench/foreign_data.py navego /path/to/NaveGo/examples/synthetic-data
    python bench/foreign_data.py rtklib-drive /path/to/GNSS_IMU/data/drive_0708
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def _load(d: Path, name: str):
    import scipy.io as sio

    return sio.loadmat(d / f"{name}.mat", squeeze_me=True, struct_as_record=False)[name]


def convert_navego(src: Path, out: Path) -> Path:
    ref, gnss = _load(src, "ref"), _load(src, "gnss")
    arrays = {}
    n = (ref.t.size - 1) // 2
    arrays["imu_t"] = ref.t[2:2 * n + 1:2].astype(np.float64)  # epoch end times, 100 Hz
    for key in ("imu1", "imu2"):
        s = _load(src, key)
        for q in ("wb", "fb"):
            v = np.asarray(getattr(s, q), float)
            arrays[f"{key}_{q}"] = (0.5 * (v[1:2 * n:2] + v[2:2 * n + 1:2])).astype(np.float32)
        for f in ("arw", "vrw", "gb_sta", "ab_sta", "gb_dyn", "ab_dyn", "gb_corr", "ab_corr", "ini_align_err"):
            arrays[f"{key}_{f}"] = np.asarray(getattr(s, f), float)
    sel = slice(0, None, 20)  # 10 Hz reference
    for f in ("t", "lat", "lon", "h", "roll", "pitch", "yaw"):
        arrays[f"ref_{f}"] = np.asarray(getattr(ref, f), float)[sel]
    arrays["ref_vel"] = np.asarray(ref.vel, float)[sel]
    arrays["ref0"] = np.array([ref.t[0], ref.lat[0], ref.lon[0], ref.h[0], *ref.vel[0], ref.roll[0], ref.pitch[0],
                               ref.yaw[0]])
    for f in ("t", "lat", "lon", "h"):
        arrays[f"gnss_{f}"] = np.asarray(getattr(gnss, f), float)
    arrays["gnss_vel"] = np.asarray(gnss.vel, float)
    arrays["gnss_stdm"] = np.asarray(gnss.stdm, float)
    arrays["gnss_stdv"] = np.asarray(gnss.stdv, float)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    return out


IMU_T_OFF = -0.125  # s, the author's logging delay of the IMU time stamps (drive_config.py)


def _tag_times(tag: Path) -> tuple[float, float]:
    """GPST start and end (s) of an RTKLIB ``.tag`` file: header 60 bytes, tick frequency,
    time (u32 s) + fraction (f64 s), then (tick ms, file position) pairs; the last tick is
    the end."""
    import struct

    raw = tag.read_bytes()
    t_int = struct.unpack_from("<I", raw, 64)[0]
    t_frac = struct.unpack_from("<d", raw, 68)[0]
    body = raw[76:]
    last_tick = struct.unpack_from("<I", body, (len(body) // 8 - 1) * 8)[0]
    start = t_int + t_frac
    return start, start + last_tick / 1000.0


def convert_rtklib_drive(src: Path, out: Path) -> Path:
    import datetime as dt

    imu = np.genfromtxt(src / "imu_1934.csv", delimiter=",", skip_header=1, skip_footer=1)
    start, end = _tag_times(src / "imu_1934.csv.tag")
    sec = (imu[:, 6] - imu[0, 6]) / 1000.0
    t_imu = start + sec * (end - start) / (sec[-1] - sec[0]) + IMU_T_OFF
    pos = np.genfromtxt(src / "gnss_1934_sf.pos", dtype=str, comments="%")
    t_g = np.array([dt.datetime.strptime(f"{a} {b}", "%Y/%m/%d %H:%M:%S.%f").replace(
        tzinfo=dt.timezone.utc).timestamp() for a, b in pos[:, :2]])
    num = pos[:, 2:].astype(float)
    t0 = float(t_g[0])
    arrays = {"t0_gpst": np.array([t0]), "imu_t": t_imu - t0,
              "imu_acc_g": imu[:, 0:3].astype(np.float32), "imu_gyro_dps": imu[:, 3:6].astype(np.float32),
              "gnss_t": t_g - t0, "gnss_lat": num[:, 0], "gnss_lon": num[:, 1], "gnss_h": num[:, 2],
              "gnss_q": num[:, 3].astype(np.int8), "gnss_sd_neu": num[:, 5:8], "gnss_vel_neu": num[:, 13:16],
              "gnss_sdv_neu": num[:, 16:19]}
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    return out


if __name__ == "__main__":
    kind, src = sys.argv[1], Path(sys.argv[2])
    data = Path(__file__).parent / "data"
    if kind == "navego":
        print(convert_navego(src, data / "navego_synth.npz"))
    elif kind == "rtklib-drive":
        print(convert_rtklib_drive(src, data / "rtklib_drive.npz"))
    else:
        raise SystemExit(f"error: unknown data set {kind!r}; known: navego, rtklib-drive")
