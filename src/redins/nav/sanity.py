"""Unit sanity checks of a sensor log before it is navigated.

The generic log is SI (``shared/CONVENTIONS.md``): t in s, gyro in rad/s, accel in m/s²,
GNSS latitude/longitude in degrees, magnetometer in µT, pressure in Pa. The commonest
mistakes of a log made elsewhere — time stamps in ms or µs, gyros in deg/s, accelerometers
in g or mg, latitude/longitude in radians, a magnetometer in gauss or nT, pressure in hPa —
each give numbers far from anything physical in the right unit, and each is refused here
with one line naming the column, what it read, the unit it looks like and the fix. None
navigates silently (a wrong unit gives kilometres of error, not a warning sign).

The statistics are medians over the whole log (robust to a few bad samples and to
manoeuvres): a vehicle's median rotation rate is far below 2 rad/s, its median specific
force within a few m/s² of g.
"""

from __future__ import annotations

import math

import numpy as np

from redins.core.median import median
from redins.core.errors import LogFormatError
from redins.nav.fusion import ls_fuse

__all__ = ["check_units"]

_G = 9.80665


def _row_norms(x: np.ndarray) -> np.ndarray:
    """(m,) Euclidean norm of each row of x (m, k): the squares summed left to right, the
    same numbers as ``np.linalg.norm(x, axis=1)`` without its slow reduction over a short
    axis (≈ 8× faster on a 1 h log at 100 Hz)."""
    s = x[:, 0] * x[:, 0]
    for k in range(1, x.shape[1]):
        s += x[:, k] * x[:, k]
    return np.sqrt(s)


def _finite_rows(x: np.ndarray) -> np.ndarray:
    """(m,) bool: every value of the row of x (m, k) is finite (``np.isfinite(x).all(axis=1)``,
    column by column)."""
    ok = np.isfinite(x[:, 0])
    for k in range(1, x.shape[1]):
        ok &= np.isfinite(x[:, k])
    return ok


def _median_norm(x: np.ndarray) -> float:
    n = _row_norms(x)
    n = n[np.isfinite(n)]
    return float(median(n)) if n.size else math.nan


def _fused(readings: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(m,3) least-squares vector of N single-axis readings with axes h (N,3)."""
    v, _ = ls_fuse(np.ascontiguousarray(readings, dtype=float), np.ascontiguousarray(h, dtype=float))
    return v


def _time_problem(t: np.ndarray) -> str | None:
    dt = np.diff(t)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    if dt.size < 10:
        return None
    med = float(median(dt))
    span = float(t[-1] - t[0])
    # an IMU log sampled slower than 2 Hz over more than two days is a log in ms or µs
    if med >= 0.5 and (span > 2 * 86400.0 or t.size >= 1000):
        unit, f = ("µs", 1e-6) if med >= 500.0 else ("ms", 1e-3)
        return (f"column 't': median step {med:g} over a span of {span:g} — that is {unit}, not s (an IMU at "
                f"{1.0 / (med * f):.0f} Hz over {span * f:.0f} s); the generic log takes seconds: divide by "
                f"{1.0 / f:g}, or give [time] unit = \"{'us' if unit == 'µs' else 'ms'}\" in a mapping")
    return None


def _at_rest(f: np.ndarray) -> bool:
    """The specific force is steady (each axis' spread below 0.1 m/s²): no manoeuvre."""
    ok = _finite_rows(f)
    # column by column: a contiguous std each (np.std(f[ok], axis=0) reduces over the short
    # axis, 10× slower; the sums are in another order, last-bit differences against 0.1)
    return bool(ok.sum() > 10 and all(np.std(f[:, k][ok]) < 0.1 for k in range(f.shape[1])))


def _gyro_problem(w: np.ndarray, f: np.ndarray) -> str | None:
    med = _median_norm(w)
    # a vehicle's median turn rate is well below 0.5 rad/s (29°/s); at rest, a gyro's
    # bias is below 0.1 rad/s (5.7°/s) even uncalibrated — in deg/s both are 57× larger
    rest = _at_rest(f)
    if med > 0.5 or (rest and med > 0.1):
        why = (f"the block is at rest (steady specific force) and no gyro bias is {med:.3g} rad/s" if rest and med <= 0.5
               else f"no vehicle turns at a median {med:.3g} rad/s")
        return (f"gyro columns: median rotation rate {med:.3g} — that is deg/s, not rad/s ({math.radians(med):.3g} "
                f"rad/s; {why}); multiply by π/180, or give gyro_unit = \"deg/s\" in a mapping")
    return None


def _accel_problem(f: np.ndarray) -> str | None:
    med = _median_norm(f)
    if not math.isfinite(med):
        return None
    if 0.3 < med < 3.0:
        return (f"accel columns: median specific force {med:.3g} — that is g, not m/s² (gravity alone is "
                f"9.8 m/s²); multiply by 9.80665, or give accel_unit = \"g\" in a mapping")
    if 300.0 < med < 3000.0:
        return (f"accel columns: median specific force {med:.4g} — that is mg, not m/s²; multiply by "
                f"0.00980665, or give accel_unit = \"mg\" in a mapping")
    if med < 0.3 or med > 100.0:
        return (f"accel columns: median specific force {med:.3g} m/s² — not gravity (9.8 m/s²) in any "
                f"common unit; check the columns and their unit")
    return None


def _latlon_problem(lat: np.ndarray, lon: np.ndarray, lat0: float | None) -> str | None:
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return None
    la, lo = lat[ok], lon[ok]
    if np.abs(la).max() > 90.0 or np.abs(lo).max() > 360.0:
        return (f"columns gnss_lat/gnss_lon: values up to {np.abs(la).max():.4g}/{np.abs(lo).max():.4g} — beyond "
                f"±90°/360°: in 1e-7 deg? The generic log takes degrees")
    small = np.abs(la).max() <= math.pi / 2 and np.abs(lo).max() <= math.pi
    if not small:
        return None
    mla, mlo = float(median(la)), float(median(lo))
    if lat0 is not None and abs(lat0 - float(la[0])) < 1e-9:
        lat0 = None  # the initial latitude was taken from these very fixes: no second opinion
    as_deg = f"{math.degrees(mla):.4f}°, {math.degrees(mlo):.4f}°"
    if lat0 is not None and abs(lat0 - math.degrees(mla)) < 1.0 and abs(lat0 - mla) > 1.0:
        return (f"columns gnss_lat/gnss_lon: median {mla:.6f}, {mlo:.6f} — radians, not degrees (the initial "
                f"latitude {lat0:g}° is their value in degrees: {as_deg}); multiply by 180/π, or give "
                f"unit = \"rad\" in a mapping")
    if lat0 is None and max(abs(mla), abs(mlo)) > 0.02:
        return (f"columns gnss_lat/gnss_lon: median {mla:.6f}, {mlo:.6f} — within ±π/2, ±π: radians, not "
                f"degrees? (in degrees: {as_deg}); multiply by 180/π, or give the initial latitude/longitude "
                f"(--lat/--lon, [initial]) if the vehicle really is at {mla:.4f}°, {mlo:.4f}°")
    return None


def _mag_problem(m: np.ndarray) -> str | None:
    med = _median_norm(m)
    if not math.isfinite(med):
        return None
    for lo, hi, unit, fix in ((0.1, 1.0, "gauss", "multiply by 100"), (1000.0, 100000.0, "nT", "divide by 1000"),
                              (100.0, 1000.0, "milligauss", "multiply by 0.1")):
        if lo < med < hi:
            return (f"columns mag_x/y/z: median field {med:.4g} — that is {unit}, not µT (the Earth's field is "
                    f"20-70 µT); {fix}, or give the unit in a mapping")
    return None


def _baro_problem(p: np.ndarray) -> str | None:
    v = p[np.isfinite(p)]
    if not v.size:
        return None
    med = float(median(v))
    if 100.0 < med < 1200.0:
        return (f"column baro_p: median {med:.5g} — that is hPa, not Pa; multiply by 100, or give "
                f"unit = \"hPa\" in a mapping")
    if 10.0 < med < 120.0:
        return f"column baro_p: median {med:.4g} — that is kPa, not Pa; multiply by 1000"
    return None


def check_units(log, lat0: float | None = None) -> None:
    """Refuse a log whose numbers are in a wrong unit (``LogFormatError``, one line naming
    the file, the column, what it read and the fix).

    ``log``: a :class:`redins.io.logio.SensorLog` (t s, gyro rad/s, accel m/s², aux columns
    in the generic units); ``lat0``: the initial latitude in degrees when the user gave
    one (it tells radians apart from a real position near 0°, 0°)."""
    aux = log.aux
    checks = [_time_problem(np.asarray(log.t, float))]
    g = np.asarray(log.gyro[1:], float)
    a = np.asarray(log.accel[1:], float)
    f_i = _fused(a, log.h_accel)
    checks.append(_accel_problem(f_i))
    checks.append(_gyro_problem(_fused(g, log.h_gyro), f_i))
    if "gnss_lat" in aux and "gnss_lon" in aux:
        checks.append(_latlon_problem(np.asarray(aux["gnss_lat"], float), np.asarray(aux["gnss_lon"], float), lat0))
    if all(c in aux for c in ("mag_x", "mag_y", "mag_z")):
        checks.append(_mag_problem(np.column_stack([aux[c] for c in ("mag_x", "mag_y", "mag_z")])))
    if "baro_p" in aux:
        checks.append(_baro_problem(np.asarray(aux["baro_p"], float)))
    for c in checks:
        if c:
            raise LogFormatError(f"{log.path}: {c}")
