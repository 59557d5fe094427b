"""Convert the foreign data sets of ``bench/foreign.py`` into the compact files shipped in
``bench/data/`` (run once by a maintainer; the benchmark and the tests only read the
result — nothing is downloaded at test or bench time).

NaveGo synthetic INS/GNSS set (R. Gonzalez et al., github.com/rodralez/NaveGo,
``examples/synthetic-data``, LGPL-3.0): a 437 s car-like trajectory, reference at 200 Hz,
ADIS16405-class (imu1) and ADIS16488-class (imu2) IMUs at 200 Hz, GNSS at 5 Hz
(σ 5/5/10 m, 0.05 m/s). Kept: the IMUs as 100 Hz epoch means (the mean of the two 200 Hz
samples of each epoch, float32), the GNSS fixes, the reference at 10 Hz, the generator's
sensor figures. Usage::

    python bench/foreign_data.py /path/to/NaveGo/examples/synthetic-data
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


if __name__ == "__main__":
    src = Path(sys.argv[1])
    print(convert_navego(src, Path(__file__).parent / "data" / "navego_synth.npz"))
