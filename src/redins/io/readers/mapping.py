"""CSV/Parquet logs of any layout → :class:`redins.io.readers.RealLog`, by a column-mapping TOML.

The mapping names the columns, their units and the frame of each IMU triad (or the axis of
each single-axis channel); everything is converted here, once, to the generic log's SI
units and body frame FRD. Example (``docs/real-data.md`` has the full key list)::
    [time]
    column = "timestamp"       # sample time
    unit = "us"                # s | ms | us | ns
    samples = "point"          # point | interval (see redins.io.readers.resample)

    [[imu]]                    # one table per 3-axis instance (K tables → 3·K axes)
    gyro = ["gx", "gy", "gz"]
    gyro_unit = "deg/s"        # rad/s | deg/s | mrad/s
    accel = ["ax", "ay", "az"]
    accel_unit = "g"           # m/s2 | g | mg
    frame = "FLU"              # FRD | FLU | a 3×3 rotation R (v_body = R·v_sensor)
    temperature = "temp"       # optional, °C

    [[gyro]]                   # alternatively: single-axis channels with their axes
    column = "w1"
    unit = "rad/s"
    axis = [0.77, 0.42, -0.48] # sensitivity axis in the body frame FRD

    [aux]                      # optional aiding columns: {column, unit}
    mag = {columns = ["mx", "my", "mz"], unit = "gauss", frame = "FLU"}
    baro_p = {column = "p", unit = "hPa"}
    gnss_lat = {column = "lat", unit = "deg"}      # deg | rad | 1e-7deg
    gnss_alt = {column = "alt", unit = "m"}
    airspeed = {column = "tas", unit = "m/s"}

    [reference]                # optional: the log's own solution
    roll = {column = "roll", unit = "deg"}
    pitch = {column = "pitch", unit = "deg"}
    heading = {column = "yaw", unit = "deg"}

Frames: "FRD" is the identity; "FLU" (x forward, y left, z up, ROS REP-103) is
diag(1, −1, −1); a matrix R maps the triad's frame into the body: v_body = R·v_sensor.
A single-axis channel's reading is z = axisᵀ·x_body.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from redins.core.config import load_toml
from redins.core.errors import ConfigError, LogFormatError
from redins.core.rotations import euler_to_quat_array
from redins.geometry.axes import mounting_matrix
from redins.io.logio import read_table
from redins.io.readers.base import RealLog, build_log
from redins.core import lazy

pd = lazy.module("pandas")

__all__ = ["read_mapped", "UNITS"]

_D2R = np.pi / 180.0
G0 = 9.80665

#: unit name → (quantity, factor to SI)
UNITS: dict[str, tuple[str, float]] = {
    "s": ("time", 1.0), "ms": ("time", 1e-3), "us": ("time", 1e-6), "ns": ("time", 1e-9),
    "rad/s": ("rate", 1.0), "deg/s": ("rate", _D2R), "mrad/s": ("rate", 1e-3),
    "m/s2": ("accel", 1.0), "m/s^2": ("accel", 1.0), "g": ("accel", G0), "mg": ("accel", 1e-3 * G0),
    "ut": ("mag", 1.0), "nt": ("mag", 1e-3), "t": ("mag", 1e6), "gauss": ("mag", 100.0), "mgauss": ("mag", 0.1),
    "pa": ("pressure", 1.0), "hpa": ("pressure", 100.0), "mbar": ("pressure", 100.0), "kpa": ("pressure", 1e3),
    "deg": ("angle", 1.0), "rad": ("angle", 1.0 / _D2R), "1e-7deg": ("angle", 1e-7),
    "m": ("length", 1.0), "mm": ("length", 1e-3), "cm": ("length", 1e-2),
    "m/s": ("speed", 1.0), "km/h": ("speed", 1.0 / 3.6), "knots": ("speed", 1852.0 / 3600.0),
    "degc": ("temperature", 1.0),
}

# generic column → quantity it must have (angles of lat/lon/att stay in degrees in the generic log)
_AUX_KIND = {"baro_p": "pressure", "baro_t": "temperature", "gnss_lat": "angle", "gnss_lon": "angle",
             "gnss_alt": "length", "gnss_vn": "speed", "gnss_ve": "speed", "gnss_vd": "speed", "airspeed": "speed",
             "gnss_hacc": "length", "gnss_vacc": "length", "gnss_sacc": "speed"}
_DEFAULT = {"pressure": "pa", "temperature": "degc", "angle": "deg", "length": "m", "speed": "m/s"}
_REF_KIND = {"roll": "angle", "pitch": "angle", "heading": "angle", "lat": "angle", "lon": "angle",
             "alt": "length", "vn": "speed", "ve": "speed", "vd": "speed"}


def _unit(src, key, unit, kind) -> float:
    u = str(unit).strip().lower().replace("°", "deg").replace("µ", "u")
    if u not in UNITS:
        raise ConfigError(f"{src}: key '{key}': unknown unit '{unit}' (known: {', '.join(sorted(UNITS))})")
    q, f = UNITS[u]
    if q != kind:
        raise ConfigError(f"{src}: key '{key}': unit '{unit}' is a {q} unit, this column needs a {kind} unit")
    return f


def _frame(src, key, spec) -> np.ndarray:
    if spec is None or (isinstance(spec, str) and spec.upper() == "FRD"):
        return np.eye(3)
    if isinstance(spec, str) and spec.upper() == "FLU":
        return np.diag([1.0, -1.0, -1.0])
    if isinstance(spec, str):
        raise ConfigError(f"{src}: key '{key}': frame '{spec}' unknown (FRD, FLU or a 3×3 rotation matrix)")

    try:
        return mounting_matrix(spec)
    except ConfigError as exc:
        raise ConfigError(f"{src}: key '{key}': {exc}") from None


def _col(df, src, key, name) -> np.ndarray:
    if name not in df.columns:
        raise LogFormatError(f"{src}: key '{key}': column '{name}' is not in the log (columns: "
                             f"{', '.join(map(str, df.columns[:20]))}{' …' if len(df.columns) > 20 else ''})")
    try:
        return df[name].to_numpy(dtype=float)
    except (TypeError, ValueError):
        raise LogFormatError(f"{src}: column '{name}' holds non-numeric values") from None


def read_mapped(path, mapping, *, rate_hz: float | None = None, **build_opts) -> RealLog:
    """Read a CSV/Parquet log described by a mapping TOML (module docstring).

    Parameters
    ----------
    path : str or Path
        The CSV/Parquet log.
    mapping : str or Path
        The mapping TOML (columns, units, frames).
    rate_hz : float, optional
        Epoch rate, Hz.
    **build_opts
        Passed to :func:`redins.io.readers.build_log`.

    Returns
    -------
    RealLog
        The log in SI units on one epoch grid.
    """
    p = Path(path)
    mp = Path(mapping)
    m: dict[str, Any] = load_toml(mp)
    src = str(mp)
    known = {"time", "imu", "gyro", "accel", "aux", "reference", "initial", "meta"}
    bad = [k for k in m if k not in known]
    if bad:
        raise ConfigError(f"{src}: key '{bad[0]}': unknown table (known: {', '.join(sorted(known))})")
    df = read_table(p)
    tm = m.get("time")
    if not isinstance(tm, dict) or "column" not in tm:
        raise ConfigError(f"{src}: key 'time.column': missing (the sample-time column)")
    t_raw = _col(df, src, "time.column", tm["column"]) * _unit(src, "time.unit", tm.get("unit", "s"), "time")
    kind = tm.get("samples", "point")
    if kind not in ("point", "interval"):
        raise ConfigError(f"{src}: key 'time.samples': '{kind}' must be 'point' or 'interval'")
    t0 = float(np.nanmin(t_raw))
    t = t_raw - t0
    streams = []
    for i, imu in enumerate(m.get("imu", [])):
        R = _frame(src, f"imu.{i}.frame", imu.get("frame"))
        temp = _col(df, src, f"imu.{i}.temperature", imu["temperature"]) if "temperature" in imu else None
        for k, unit_kind, default in (("gyro", "rate", "rad/s"), ("accel", "accel", "m/s2")):
            cols = imu.get(k)
            if cols is None:
                continue
            if not (isinstance(cols, list) and len(cols) == 3):
                raise ConfigError(f"{src}: key 'imu.{i}.{k}': give three column names [x, y, z]")
            f = _unit(src, f"imu.{i}.{k}_unit", imu.get(f"{k}_unit", default), unit_kind)
            v = np.column_stack([_col(df, src, f"imu.{i}.{k}", c) for c in cols]) * f
            streams.append(dict(kind=k, name=f"imu[{i}].{k}", index=i, device_id=None, t=t, v=v, sample_kind=kind,
                                dt_first=None, R=R, calibration=None, temp=temp, note=f"mapped, frame {imu.get('frame', 'FRD')}"))
    for k, unit_kind, default in (("gyro", "rate", "rad/s"), ("accel", "accel", "m/s2")):
        chans = m.get(k, [])
        if not chans:
            continue
        # single-axis channels: group them into one stream whose "rotation" has the axes as rows
        vals, axes = [], []
        for j, ch in enumerate(chans):
            if "axis" not in ch or "column" not in ch:
                raise ConfigError(f"{src}: key '{k}.{j}': needs column and axis")
            a = np.asarray(ch["axis"], float)
            if a.shape != (3,) or not np.linalg.norm(a) > 0:
                raise ConfigError(f"{src}: key '{k}.{j}.axis': must be a non-zero [x, y, z]")
            axes.append(a / np.linalg.norm(a))
            vals.append(_col(df, src, f"{k}.{j}.column", ch["column"])
                        * _unit(src, f"{k}.{j}.unit", ch.get("unit", default), unit_kind))
        v = np.column_stack(vals)
        H = np.vstack(axes)
        for c0 in range(0, H.shape[0], 3):  # streams of up to 3 channels (Instance = 3 columns)
            Hs = H[c0:c0 + 3]
            vs = v[:, c0:c0 + 3]
            if Hs.shape[0] < 3:  # pad: a stream holds 3 columns; the padding is NaN and dropped below
                pad = 3 - Hs.shape[0]
                Hs = np.vstack([Hs, np.eye(3)[:pad]])
                vs = np.hstack([vs, np.full((vs.shape[0], pad), np.nan)])
            streams.append(dict(kind=k, name=f"{k}[{c0 + 1}..{c0 + 3}]", index=c0 // 3, device_id=None, t=t, v=vs,
                                sample_kind=kind, dt_first=None, R=Hs.T, calibration=None, temp=None,
                                note="mapped single-axis channels", n_real=min(3, H.shape[0] - c0)))
    if not streams:
        raise ConfigError(f"{src}: no IMU channels: give [[imu]] tables or [[gyro]]/[[accel]] channels")
    aux: dict = {}
    for key, spec in (m.get("aux") or {}).items():
        if key == "mag":
            cols = spec.get("columns")
            if not (isinstance(cols, list) and len(cols) == 3):
                raise ConfigError(f"{src}: key 'aux.mag.columns': give three column names")
            f = _unit(src, "aux.mag.unit", spec.get("unit", "uT"), "mag")
            R = _frame(src, "aux.mag.frame", spec.get("frame"))
            mv = np.column_stack([_col(df, src, "aux.mag.columns", c) for c in cols]) * f
            aux["mag"] = (t, mv @ R.T)
            continue
        if key not in _AUX_KIND:
            raise ConfigError(f"{src}: key 'aux.{key}': unknown (mag, {', '.join(_AUX_KIND)})")
        f = _unit(src, f"aux.{key}.unit", spec.get("unit", _DEFAULT[_AUX_KIND[key]]), _AUX_KIND[key])
        aux[key] = (t, _col(df, src, f"aux.{key}.column", spec["column"]) * f)
    ref = None
    if m.get("reference"):
        cols = {"t": t}
        for key, spec in m["reference"].items():
            if key not in _REF_KIND:
                raise ConfigError(f"{src}: key 'reference.{key}': unknown (known: {', '.join(_REF_KIND)})")
            cols[key] = _col(df, src, f"reference.{key}.column", spec["column"]) * _unit(
                src, f"reference.{key}.unit", spec.get("unit", _DEFAULT[_REF_KIND[key]]), _REF_KIND[key])
        if not all(k in cols for k in ("roll", "pitch", "heading")):
            raise ConfigError(f"{src}: key 'reference': needs roll, pitch and heading")
        for k in _REF_KIND:
            cols.setdefault(k, np.full(t.size, np.nan))
        hd = (cols["heading"] + 180.0) % 360.0 - 180.0
        q = euler_to_quat_array(np.radians(cols["roll"]), np.radians(cols["pitch"]), np.radians(hd))
        cols["heading"] = np.mod(cols["heading"], 360.0)
        cols.update(qw=q[:, 0], qx=q[:, 1], qy=q[:, 2], qz=q[:, 3])
        ref = pd.DataFrame(cols).dropna(subset=["roll"]).sort_values("t").drop_duplicates("t")
    meta = {"format": "mapped", "mapping": src, "imu_source": "mapping", "t0_s": t0}
    ini = m.get("initial", {})
    for k in ("lat", "lon", "alt"):
        if k in ini:
            build_opts.setdefault(k, float(ini[k]))
    log = build_log(p, streams, aux, ref, meta, [], rate_hz=rate_hz, **build_opts)
    return _drop_padding(log, streams)


def _drop_padding(log: RealLog, streams) -> RealLog:
    """Remove the NaN padding columns of single-axis channel groups."""
    keep = {"gyro": [], "accel": []}
    for ins, s in zip(log.instances, streams):
        n = s.get("n_real", 3)
        keep[ins.kind].extend(ins.columns[:n])
    if all(len(keep[k]) == getattr(log, k).shape[1] for k in keep):
        return log
    log.gyro = log.gyro[:, keep["gyro"]]
    log.accel = log.accel[:, keep["accel"]]
    log.h_gyro = log.h_gyro[keep["gyro"]]
    log.h_accel = log.h_accel[keep["accel"]]
    for ins in log.instances:  # renumber the block columns of each stream
        new = {old: j for j, old in enumerate(keep[ins.kind])}
        ins.columns = [new[c] for c in ins.columns if c in new]
    return log
